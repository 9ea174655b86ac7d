"""The pipeline (hotrod_nlp.workflows.pipeline.analyse): stages, and the tuned PID checked on the named extension."""

from __future__ import annotations

import numpy as np
import pytest

from hotrod_nlp.workflows.pipeline import analyse


@pytest.fixture(scope="module")
def loss_problem():
    from problems.hidden import hidden_problem

    return hidden_problem("nonlinear_loss", 0)


@pytest.fixture(scope="module")
def analysis(loss_problem):
    return analyse(loss_problem.log, max_fits=2)


def test_every_stage_ran(analysis):
    assert analysis.errors == {}
    for stage in ("seed", "arx", "fit", "diagnosis", "tuning"):
        assert getattr(analysis, stage) is not None, stage


def test_tuned_pid_is_checked_on_the_named_extension(analysis, loss_problem):
    # the diagnosis names the generator's hidden effect (ground truth of the problem) ...
    assert analysis.diagnosis.cause == loss_problem.cause == "nonlinear_loss"
    loop = analysis.extended_loop
    assert loop is not None
    start, setpoint = analysis.setpoint
    # ... and the same PID, run on that model, keeps the CV inside its clamp and, having integral
    # action, ends at the setpoint (zero steady-state error; 0.5 °F allows the slow final approach)
    assert np.all((loop.cv >= 0.0 - 1e-9) & (loop.cv <= 100.0 + 1e-9))
    assert loop.pv[-1] == pytest.approx(setpoint, abs=0.5)
    assert loop.pv[0] == pytest.approx(start, abs=1e-6)  # starts from steady state at the start PV


def test_to_dict_holds_every_stage_and_is_json(analysis):
    import json

    from hotrod_nlp.io import to_jsonable

    doc = analysis.to_dict()
    assert list(doc) == ["log", "checks", "seed", "arx", "fit", "diagnosis", "tuning", "plc", "setpoint",
                         "extended_loop", "errors", "seconds"]
    assert doc["log"]["n"] == analysis.log.n
    assert doc["setpoint"] == {"start_pv": analysis.setpoint[0], "setpoint": analysis.setpoint[1]}
    assert doc["diagnosis"]["cause"] == "nonlinear_loss"
    assert doc["extended_loop"]["iae"] == analysis.extended_loop.iae
    assert set(doc["seconds"]) >= {"checks", "seed", "arx", "fit", "diagnosis", "tuning", "extended_loop"}
    json.dumps(to_jsonable(doc), allow_nan=False)
