"""The cause registry: a new cause is one declaration, and every stage then knows it.

The toy cause here is a sensor with a quadratic characteristic, PV = x + c (x - Ta)^2, which no
registered cause models.  Its data come from the independent virtual plant (problems.plant: clean
SOPDT, SciPy matrix exponential) with the curve applied to the plant's noise-free PV in numpy, so
the truth c is known from an implementation that shares no code with the extension's model.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from hotrod_nlp.cli import main
from hotrod_nlp.diagnosis import causes
from hotrod_nlp.diagnosis.causes import Cause, registered, with_cv
from hotrod_nlp.diagnosis.causes.backlash import play
from hotrod_nlp.diagnosis.causes.heater_sensor import heater_sensor_extension, lag
from hotrod_nlp.diagnosis.diagnose import diagnose
from hotrod_nlp.diagnosis.residuals import residual_tests
from hotrod_nlp.diagnosis.reuse import FitMemo
from hotrod_nlp.ident.models import SOPDT, Parameter
from hotrod_nlp.ident.shooting import fit
from hotrod_nlp.io import log_from_arrays
from problems.plant import VirtualHotRod, simulate_plant, staircase

TRUE_CURVE = 2e-4    # 1/°F: 100 °F above ambient reads 2 °F high, 300 °F above it 18 °F
NOISE_SD = 0.2       # °F, the Hot Rod's
EFFECT_RTOL = 0.2    # the issue-4 target for a fitted effect, kept for the toy


def _toy_cause() -> Cause:
    """The whole declaration of the toy cause: model, effect, start, trials, texts."""
    curve = Parameter("sensor_curve", "1/pv", lower=-0.01, upper=0.01, scale=1e-3, default=0.0,
                      description="quadratic sensor characteristic")
    model = replace(heater_sensor_extension(
        "sensor_curve", curve,
        lambda x, u, p, t: [lag(x[0], p["gain"] * u + p["ambient"], p["tau1"]), lag(x[1], x[0], p["tau2"])],
        "SOPDT read through a quadratic sensor"),
        output=lambda x, p: x[1] + p["sensor_curve"] * (x[1] - p["ambient"]) ** 2)
    return Cause(id="sensor_curve", model=model, effect=curve, null_effect=lambda bp, cv: 0.0,
                 trials=lambda bp, cv, duration: [5e-4, 1e-3, 2e-3, -1e-3],
                 explanation="the sensor reads high in proportion to the square of the rise",
                 experiment="a reference thermometer beside the sensor at several levels",
                 signature=("pv_level",))


def _toy_log():
    plant = VirtualHotRod(noise_sd=0.0, resolution=0.0, sample_period=2.0)
    n = 1800
    time = np.arange(n) * 2.0
    cv = staircase(n, levels=(10, 40, 70, 25, 55, 85, 30), hold=200, lead=60)
    pv_true, _ = simulate_plant(plant, time, cv)
    rise = pv_true - plant.ambient
    pv = pv_true + TRUE_CURVE * rise**2 + NOISE_SD * np.random.default_rng(3).standard_normal(n)
    return log_from_arrays(time, cv, pv, names=("time", "CO", "PV"), source="toy sensor curve")


def test_register_and_unregister():
    toy = _toy_cause()
    assert "sensor_curve" not in causes.cause_ids()
    with registered(toy):
        assert causes.cause_ids()[-1] == "sensor_curve" and causes.effect_parameter("sensor_curve") == "sensor_curve"
        with pytest.raises(ValueError):
            causes.register(toy)  # ids are unique
    assert "sensor_curve" not in causes.cause_ids()


def test_a_toy_cause_is_one_declaration():
    # nothing but the declaration above: the diagnosis ranks, fits, validates and names the toy cause
    log = _toy_log()
    with registered(_toy_cause()):
        d = diagnose(log, causes=("sensor_curve", "extra_lag", "ambient_drift"), max_fits=2)
        assert d.cause == "sensor_curve", d.summary()
        fitted = d.candidate("sensor_curve").params["sensor_curve"]
        # truth: the curve applied to the independent plant's PV
        assert fitted == pytest.approx(TRUE_CURVE, rel=EFFECT_RTOL), d.summary()
        # validated out of sample: the extension beats the SOPDT on held-out halves (decision rule, 0.8)
        assert d.gain["validation_mse_ratio"] <= 0.8


def test_the_cli_accepts_a_registered_cause(tmp_path, capsys):
    log = _toy_log()
    path = tmp_path / "toy.csv"
    path.write_text("time,CO,PV\n" + "\n".join(f"{t:g},{c:g},{p:.4f}" for t, c, p in zip(log.time, log.cv, log.pv)))
    with registered(_toy_cause()):
        status = main(["diagnose", str(path), "--causes", "sensor_curve,ambient_drift", "--max-fits", "1",
                       "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    assert status == 0
    assert out["cause"] == "sensor_curve" and [c["cause"] for c in out["candidates"]] == ["sensor_curve"]


def test_signatures_name_registered_residual_tests():
    # a signature names residual tests by id; a misspelt or removed test would silently point nowhere
    tests = {t.id for t in residual_tests()}
    for cause_id in causes.cause_ids():
        assert causes.get(cause_id).signature and set(causes.get(cause_id).signature) <= tests, cause_id


#: Relative agreement of two IPOPT optima of one NLP from different starts (issue 13: speed changes may move
#: parameters by the solver tolerance only, "say 1e-6 relative").
SAME_OPTIMUM_RTOL = 1e-6


def test_the_memo_answers_a_width_zero_play_with_the_baseline():
    # truth: a play of width 0 is the identity on the CV (backlash.play), so the outer search's fit at its
    # lower bound solves the baseline's own NLP, and the memo (diagnosis.reuse) answers it with the baseline
    # fit; a fresh solve of that NLP from the start the search used before the memo (the previous width's
    # solution, here the baseline 2 % off) must reach the same optimum to the solver tolerance
    plant = VirtualHotRod(noise_sd=NOISE_SD, resolution=1.0, sample_period=2.0)
    time = np.arange(900) * 2.0
    cv = staircase(900, levels=(10, 60, 30, 80), hold=200, lead=60)
    log = log_from_arrays(time, cv, simulate_plant(plant, time, cv, rng=np.random.default_rng(5))[0],
                          names=("time", "CO", "PV"))
    # started at the plant's own values (no ARX start needed: any start that reaches the optimum will do)
    base = fit(log, start={k: getattr(plant, k) for k in ("gain", "tau1", "tau2", "ambient", "dead_time")})
    memo = FitMemo()
    memo.seed(log, base)
    widthless = with_cv(log, play(log.cv, 0.0))
    start = {k: 1.02 * v for k, v in base.params.items()}
    kept = memo.fit(widthless, SOPDT, start=start)
    assert (memo.hits, memo.solved) == (1, 0)
    fresh = fit(widthless, SOPDT, start=start)
    assert fresh.success
    for name, value in fresh.params.items():
        assert kept.params[name] == pytest.approx(value, rel=SAME_OPTIMUM_RTOL), name
    assert kept.mse == pytest.approx(fresh.mse, rel=SAME_OPTIMUM_RTOL)
    # a play of 2 % is another problem: solved, not answered from the memo
    assert memo.fit(with_cv(log, play(log.cv, 2.0)), SOPDT, start=start).mse > kept.mse
    assert (memo.hits, memo.solved) == (1, 1)
