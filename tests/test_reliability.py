"""Reliability across the pipeline (issue 7 items 2-4): solver trouble, non-finite numbers, safe outputs,
and the pipeline-level fault catalogue run through ``hotrod fit LOG --json``.

Documented behaviour (docs/reliability.md):

- ``hotrod fit`` exits 0 with a converged fit (warnings, if any, in the JSON ``warnings`` list as
  ``{"id", "severity", "text"}``), 3 when IPOPT did not converge (0 with ``--allow-failure``; the JSON
  still says ``"success": false`` and carries ``not_converged``), and 2 with one line on stderr for a
  user error (bad log, nothing to identify);
- no NaN or infinity is ever printed (JSON has ``null`` instead; the text summary says "not determined");
- outputs are written atomically and never over an input of the run.

Every case is a small generated log whose truth is known (the analytic SOPDT step response below, or
the independent simulator :mod:`problems.plant`), so each asserted id follows from how the log was made.
"""

from __future__ import annotations

import errno
import functools
import json
import math
import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from hotrod_nlp.io import outputs
from hotrod_nlp.cli import _quick_exit_is_safe, main
from hotrod_nlp.io import log_from_arrays
from hotrod_nlp.errors import HotrodError, OptionError
from problems.plant import VirtualHotRod, simulate_plant, staircase

#: small plant of the generated logs: lags 30 s and 8 s, dead time 4 s, gain 3.78 °F/% (the worksheet's)
TAU = (30.0, 8.0)
DEAD = 4.0
GAIN = 3.78
N = 400
STEP_AT = 40


def step_response(t, t_step, cv0, cv1, *, pv0=114.0, tau=TAU, dead=DEAD, gain=GAIN):
    """Analytic SOPDT step response pv0 + G dcv (1 - (a e^{-s/a} - b e^{-s/b}) / (a - b)), s = t - t_step - dead
    (Seborg, Edgar & Mellichamp, *Process Dynamics and Control*, ch. 6: two lags in series)."""
    s = np.clip(np.asarray(t, float) - t_step - dead, 0.0, None)
    a, b = tau
    return pv0 + gain * (cv1 - cv0) * (1.0 - (a * np.exp(-s / a) - b * np.exp(-s / b)) / (a - b))


def _write_log(path: Path, time, cv, pv) -> Path:
    lines = ["time,CO,PV"] + [f"{t:.10g},{c:.10g},{p:.10g}" for t, c, p in zip(time, cv, pv)]
    path.write_text("\n".join(lines) + "\n")
    return path


# ---- logs of the catalogue (each returns time, cv, pv) ----------------------------------------------------

def _t(n=N):
    return np.arange(float(n))


def log_clean_step():
    t = _t()
    return t, np.where(t >= STEP_AT, 80.0, 10.0), np.round(step_response(t, STEP_AT, 10, 80))


def log_no_excitation():
    t = _t()
    return t, np.full(N, 40.0), 114.0 + np.round(np.sin(t / 7))


def log_step_too_small():
    # a 1 % step moves the whole-degree PV by 3.78 °F: ratio 3.8 < 10 x resolution 1 °F
    t = _t()
    return t, np.where(t >= STEP_AT, 11.0, 10.0), np.round(step_response(t, STEP_AT, 10, 11))


def log_record_too_short():
    # the step comes 40 s before the end: less than 3 x the ~35 s 63 % rise time
    t = _t()
    return t, np.where(t >= N - 40, 80.0, 10.0), np.round(step_response(t, N - 40, 10, 80))


def log_cv_at_limits():
    t = _t()
    return t, np.where(t >= STEP_AT, 100.0, 10.0), np.round(step_response(t, STEP_AT, 10, 100))


def log_pv_frozen():
    # the sensor freezes at t = 150 s; a CV move at t = 250 s gets no response
    t = _t()
    cv = np.where(t >= STEP_AT, 80.0, 10.0) - np.where(t >= 250, 30.0, 0.0)
    pv = np.round(step_response(t, STEP_AT, 10, 80) + step_response(t, 250, 0, -30, pv0=0.0))
    pv[150:] = pv[150]
    return t, cv, pv


def log_compression_steps():
    # a historian with a 3 °F deadband stores a new value only when the PV has moved more than 3 °F
    # (the worksheet's slower lags 169.5 s and 45 s, so the PV is held for several samples between jumps)
    t = _t(1318)
    exact = step_response(t, 86, 10, 80, tau=(169.5, 45.0), dead=20.0)
    held, last = np.empty_like(exact), exact[0]
    for i, value in enumerate(exact):
        if abs(value - last) > 3.0:
            last = value
        held[i] = last
    return t, np.where(t >= 86, 80.0, 10.0), np.round(held, 2)


def log_closed_loop(n=900):
    """A discrete PI loop on a first-order heater (gain 3.8, tau 60 s); setpoint 150 -> 250 at t = 200 s:
    the CV follows the PV's noise with the opposite sign of the gain."""
    rng = np.random.default_rng(1)
    pv, cv = np.zeros(n), np.zeros(n)
    x, integral = 114.0, 0.0
    for i in range(n):
        pv[i] = x + rng.normal(0, 0.5)
        error = (250.0 if i > 200 else 150.0) - pv[i]
        integral += error / 60.0
        cv[i] = np.clip(0.5 * (error + integral), 0, 100)
        x += (3.8 * cv[i] + 76.0 - x) / 60.0
    return _t(n), cv, pv


def log_units_implausible():
    # the CV logged in raw 12-bit counts (0..4095) instead of percent
    t, cv, pv = log_clean_step()
    return t, cv * 40.95, pv


def _plant_log(plant, n=500, levels=(15.0, 70.0, 35.0, 85.0), hold=140, seed=1):
    t = _t(n)
    cv = staircase(n, list(levels), hold, lead=40)
    _, pv = simulate_plant(plant, t, cv, rng=seed)
    return t, cv, np.asarray(pv, float)


def log_tau_equal():
    # two equal lags: only their sum and product are determined
    return _plant_log(VirtualHotRod(gain=3.0, tau1=20.0, tau2=20.0, dead_time=4.3, ambient=70.0, noise_sd=0.2,
                                    resolution=0.0))


def log_short_record():
    # 60 samples of a 30 s + 8 s plant, one 55 % step at 40 s: the gain and the slow lag trade off
    t, cv, pv = _plant_log(VirtualHotRod(gain=3.0, tau1=30.0, tau2=8.0, dead_time=4.3, ambient=70.0, noise_sd=0.2,
                                         resolution=0.0))
    return t[:60], cv[:60], pv[:60]


def log_pv_noise():
    # a staircase CV and a PV that is pure noise around 100 °F: there is no response to identify
    t = _t(500)
    return t, staircase(500, [15.0, 70.0, 35.0, 85.0], 140, lead=40), 100.0 + np.random.default_rng(5).normal(0, 1, 500)


def log_pv_leads_cv():
    # a plant without dead time whose CV column is stamped 3 s late (the PV seems to move before the CV):
    # the best dead time would be -3 s, so the fit ends on the bound dead_time = 0
    t, cv, pv = _plant_log(VirtualHotRod(gain=3.0, tau1=30.0, tau2=8.0, dead_time=0.0, ambient=70.0, noise_sd=0.2,
                                         resolution=0.0))
    late = np.concatenate([np.full(3, cv[0]), cv[:-3]])
    return t, late, pv


# ---- running the CLI in this process ------------------------------------------------------------------------

def run_cli(capsys, argv):
    """``hotrod ARGV`` in-process: (status, stdout, stderr).  An exception escaping main is a traceback."""
    try:
        status = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse
        status = exc.code
    except BaseException as exc:  # noqa: BLE001 - the point: nothing may escape the CLI
        captured = capsys.readouterr()
        pytest.fail(f"hotrod {' '.join(map(str, argv))} raised {type(exc).__name__}: {exc} (a traceback)\n"
                    f"{captured.err}")
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    return status, captured.out, captured.err


NON_FINITE = re.compile(r"\b(nan|inf|infinity)\b", re.IGNORECASE)


def assert_no_non_finite(text: str):
    """No NaN/Infinity token in printed output (JSON or text)."""
    assert not NON_FINITE.search(text), NON_FINITE.search(text).group(0)


def load_json(out: str) -> dict:
    def refuse(name):
        raise AssertionError(f"non-finite JSON constant {name}")

    return json.loads(out, parse_constant=refuse)


def warning_ids(doc) -> list:
    return [w["id"] for w in doc.get("warnings", [])]


# ---- item 2: solver trouble (library level) ----------------------------------------------------------------

def test_iteration_limit_marks_the_fit_unsuccessful():
    from hotrod_nlp.ident import shooting

    t, cv, pv = _plant_log(VirtualHotRod(gain=3.0, tau1=30.0, tau2=8.0, dead_time=4.3, ambient=70.0, noise_sd=0.2,
                                         resolution=0.0))
    result = shooting.fit(log_from_arrays(t, cv, pv), max_iter=2)
    # two IPOPT iterations cannot reach tol 1e-9 from the ARX start (a converged fit takes > 10)
    assert result.success is False
    assert result.solver.status == "Maximum_Iterations_Exceeded"
    assert result.warnings[0][0] == "not_converged"
    assert "NOT a fit" in result.summary() and "FAILED" in result.summary()
    doc = result.to_dict()
    assert doc["solver"]["success"] is False
    assert doc["warnings"][0] == {"id": "not_converged", "severity": "error", "text": result.warnings[0][1]}


def test_equal_lags_are_warned():
    from hotrod_nlp.ident import shooting

    result = shooting.fit(log_from_arrays(*log_tau_equal()))
    assert result.success
    ids = [w[0] for w in result.warnings]
    assert "tau_equal" in ids
    # truth tau1 = tau2 = 20 s: the sum is still determined (2 % of 40 s: noise 0.2 °F on a 165 °F response)
    assert result.params["tau1"] + result.params["tau2"] == pytest.approx(40.0, rel=0.02)


def test_dead_time_at_its_bound_is_warned():
    from hotrod_nlp.ident import shooting
    from hotrod_nlp.io import to_jsonable

    result = shooting.fit(log_from_arrays(*log_pv_leads_cv()))
    # truth: dead time -3 s, outside the bound; the fit stops on the bound 0 and says so
    assert result.params["dead_time"] == pytest.approx(0.0, abs=1e-6)
    assert "dead_time_at_bound" in [w[0] for w in result.warnings]
    # a parameter on its bound has no standard error: printed as null / "not determined", never nan
    assert math.isnan(result.stderr["dead_time"])
    assert to_jsonable(result.to_dict())["stderr"]["dead_time"] is None
    assert "not determined" in result.summary()
    assert_no_non_finite(result.summary())


def test_short_record_is_not_identifiable():
    from hotrod_nlp.ident import shooting

    result = shooting.fit(log_from_arrays(*log_short_record()))
    ids = [w[0] for w in result.warnings]
    # 20 s of response after a 4 s delay against a 30 s lag: gain and tau1 are not separately determined,
    # so the numbers (truth: gain 3, tau1 30 s) come with a warning that says so, never alone: either
    # the covariance is singular (not_identifiable) or the gain's standard error spans zero (no_response;
    # from the SRIVC start the fit reaches gain 2.73 +- 1.86, MSE 0.0292, below the ARX start's 0.0296)
    assert ({"not_identifiable", "no_response"} & set(ids)) and "record_short" in ids
    assert "high_correlation" in ids


# ---- item 2 at the CLI: exit codes, one line, no NaN ----------------------------------------------------------

def test_cli_fit_not_converged_exits_3_unless_allowed(tmp_path, capsys, monkeypatch):
    from hotrod_nlp.ident import shooting

    monkeypatch.setattr(shooting, "fit", functools.partial(shooting.fit, max_iter=2))
    path = _write_log(tmp_path / "steps.csv", *_plant_log(VirtualHotRod(gain=3.0, tau1=30.0, tau2=8.0,
                                                                          dead_time=4.3, noise_sd=0.2,
                                                                          resolution=0.0)))
    status, out, err = run_cli(capsys, ["fit", path, "--json"])
    assert status == 3
    assert len(err.strip().splitlines()) == 1 and "did not converge" in err and "--allow-failure" in err
    doc = load_json(out)
    assert doc["solver"]["success"] is False and warning_ids(doc)[0] == "not_converged"
    assert_no_non_finite(out)
    status, out, err = run_cli(capsys, ["fit", path, "--json", "--allow-failure"])
    assert status == 0 and load_json(out)["solver"]["success"] is False
    status, out, err = run_cli(capsys, ["fit", path, "--quiet"])  # the text summary: FAILED, no nan
    assert status == 3 and "FAILED" in out
    assert_no_non_finite(out)


def test_hotrod_outputs_have_no_non_finite_numbers(hotrod_path, capsys):
    # seed, arx --auto and fit on the real log: every number printed is finite (emit_json maps NaN to null)
    for argv in (["seed", hotrod_path, "--json"], ["arx", hotrod_path, "--auto", "--json"],
                 ["fit", hotrod_path, "--json"], ["fit", hotrod_path, "--quiet"]):
        status, out, err = run_cli(capsys, argv)
        assert status == 0, (argv, err)
        assert_no_non_finite(out)
        if "--json" in argv:
            doc = load_json(out)
            assert all(set(w) == {"id", "severity", "text"} for w in doc["warnings"])


@pytest.mark.slow
def test_hotrod_tune_output_has_no_non_finite_numbers(hotrod_path, capsys):
    status, out, err = run_cli(capsys, ["tune", hotrod_path, "--json"])
    assert status in (0, 1), err  # 1: no lambda meets every constraint (still printed, flagged)
    load_json(out)
    assert_no_non_finite(out)


# ---- item 4: the pipeline-level fault catalogue --------------------------------------------------------------

# (case id, log builder, extra CLI args, exit status, warning ids that must be in the JSON, stderr fragment)
PIPELINE = [
    ("no_excitation", log_no_excitation, [], 2, [], "CV never changes"),
    ("step_too_small", log_step_too_small, [], 0, ["step_too_small"], None),
    ("record_too_short", log_record_too_short, [], 0, ["record_too_short"], None),
    ("cv_at_limits", log_cv_at_limits, [], 0, ["cv_at_limits"], None),
    pytest.param("pv_frozen", log_pv_frozen, [], 0, ["pv_frozen"], None, marks=pytest.mark.slow, id="pv_frozen"),
    ("compression_steps", log_compression_steps, [], 0, ["compression_steps"], None),
    ("closed_loop", log_closed_loop, [], 0, ["closed_loop"], None),
    ("units_implausible", log_units_implausible, [], 0, ["units_implausible"], None),
    ("tau_equal", log_tau_equal, [], 0, ["tau_equal"], None),
    ("dead_time_at_bound", log_pv_leads_cv, [], 0, ["dead_time_at_bound"], None),
    ("short_record", log_short_record, [], 0, ["record_short", "record_too_short"], None),
    # no response to identify: the data check says the step is lost in the noise, and the fit
    # converges without a traceback (it used to ask arx for an absurd dead-time array)
    ("pv_pure_noise", log_pv_noise, [], 0, ["step_too_small"], None),
]
PIPELINE_IDS = [c.id if hasattr(c, "id") else c[0] for c in PIPELINE]


@pytest.mark.parametrize("name, builder, extra, status, ids, fragment",
                         [c for c in PIPELINE], ids=PIPELINE_IDS)
def test_pipeline_catalogue(tmp_path, capsys, name, builder, extra, status, ids, fragment):
    path = _write_log(tmp_path / f"{name}.csv", *builder())
    got, out, err = run_cli(capsys, ["fit", path, "--json", *extra])
    assert got == status, err
    if status == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and fragment in lines[0] and str(path) in lines[0]
        assert out == ""
        return
    doc = load_json(out)
    assert_no_non_finite(out)
    for wid in ids:
        assert wid in warning_ids(doc), (wid, warning_ids(doc))
    assert all(set(w) == {"id", "severity", "text"} for w in doc["warnings"])


def test_clean_log_has_no_data_warnings(tmp_path, capsys):
    # the control case of the catalogue: a clean step test gives none of the data-check ids
    from hotrod_nlp.diagnosis.checks import CHECK_IDS

    path = _write_log(tmp_path / "clean.csv", *log_clean_step())
    status, out, _ = run_cli(capsys, ["fit", path, "--json"])
    assert status == 0
    doc = load_json(out)
    assert not set(warning_ids(doc)) & set(CHECK_IDS)
    assert doc["params"]["gain"] == pytest.approx(GAIN, rel=0.01)  # analytic truth 3.78, whole-degree PV


# ---- item 3: outputs written atomically, never over an input ------------------------------------------------

def _leftovers(folder: Path):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_write_atomic_replaces(tmp_path):
    target = tmp_path / "out" / "result.json"
    outputs.write_atomic(target, "first\n")
    outputs.write_atomic(target, b"second\n")
    assert target.read_bytes() == b"second\n"
    assert _leftovers(target.parent) == []
    # a new file gets the mode an ordinary open() would give (0666 less the umask), not mkstemp's 0600
    umask = os.umask(0)
    os.umask(umask)
    assert (target.stat().st_mode & 0o777) == (0o666 & ~umask)


def test_write_atomic_keeps_the_mode_of_the_file_it_replaces(tmp_path):
    target = tmp_path / "summary.csv"
    target.write_text("old\n")
    target.chmod(0o640)
    outputs.write_atomic(target, "new\n")
    assert target.read_text() == "new\n" and (target.stat().st_mode & 0o777) == 0o640


def test_write_atomic_crash_keeps_old_file(tmp_path, monkeypatch):
    target = tmp_path / "result.json"
    target.write_text("old\n")

    def crash(src, dst):
        raise OSError("simulated crash between write and rename")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="simulated crash"):
        outputs.write_atomic(target, "new, never seen\n")
    assert target.read_text() == "old\n"
    assert _leftovers(tmp_path) == []


def test_write_atomic_interrupt_mid_write_keeps_old_file(tmp_path, monkeypatch):
    # KeyboardInterrupt while the data are written (fsync): old file intact, temporary file removed
    target = tmp_path / "result.json"
    target.write_text("old\n")

    def interrupted(fd):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "fsync", interrupted)
    with pytest.raises(KeyboardInterrupt):
        outputs.write_atomic(target, "x" * 100000)
    assert target.read_text() == "old\n"
    assert _leftovers(tmp_path) == []


def test_write_atomic_refuses_a_protected_input(tmp_path):
    log = tmp_path / "Hotrod.txt"
    log.write_text("time\tCO\tPV\n")
    with pytest.raises(OptionError, match="it is an input of this run") as info:
        outputs.write_atomic(tmp_path / "." / "Hotrod.txt", "overwrite", protect=[log])
    assert isinstance(info.value, HotrodError) and "\n" not in str(info.value)
    assert log.read_text() == "time\tCO\tPV\n"
    assert _leftovers(tmp_path) == []


def test_write_atomic_refuses_protected_and_links(tmp_path):
    log = tmp_path / "plant.csv"
    log.write_text("data\n")
    with pytest.raises(OptionError):
        outputs.write_atomic(log, "x", protect=[log])
    link = tmp_path / "alias.csv"
    os.link(log, link)  # another name of the same file
    with pytest.raises(OptionError):
        outputs.write_atomic(link, "x", protect=[log])
    symlink = tmp_path / "sym.csv"
    symlink.symlink_to(log)
    with pytest.raises(OptionError):
        outputs.write_atomic(symlink, "x", protect=outputs.ProtectedFiles.of([log]))
    assert log.read_text() == "data\n"


def test_a_logs_source_protects_it(tmp_path):
    from hotrod_nlp.io import read_log

    path = _write_log(tmp_path / "report.md", *log_clean_step())
    log = read_log(path)
    with pytest.raises(OptionError):
        outputs.write_atomic(path, "report text", protect=[log.source])


def test_cli_report_refuses_to_write_over_its_input(tmp_path, capsys):
    import importlib.util

    if importlib.util.find_spec("hotrod_nlp.commands.report") is None:
        pytest.skip("hotrod report does not exist yet")
    # the log is named like the report the command would write into the same folder
    path = _write_log(tmp_path / "report.md", *log_clean_step())
    before = path.read_bytes()
    status, out, err = run_cli(capsys, ["report", path, "-o", tmp_path, "--format", "md", "--no-diagnose",
                                        "--no-validation", "--quiet"])
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "input" in lines[0]
    assert path.read_bytes() == before
    assert _leftovers(tmp_path) == []


# ---- issue 15: the promises that broke under a hostile test ---------------------------------------------------
#
# Each test below asserts the exit status, that no traceback escapes, and that nothing reads as a
# success where the input cannot support one.  The outcomes are those documented in docs/reliability.md
# ("Issue 15" in the fault catalogue); test_catalogue_matches_the_docs ties the two together.

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs" / "reliability.md"
#: Words that would announce a result on stdout: a fit, a report path, a tuned PID.
SUCCESS_WORDS = ("converged", "gain", "report", "Kc")


def log_pv_frozen_whole():
    # the sensor is stuck for the whole record while the CV steps 10 -> 80 %: check pv_frozen, severity error
    t = _t()
    return t, np.where(t >= STEP_AT, 80.0, 10.0), np.full(N, 150.0)


def log_long_gap():
    # 200 s of the clean step, nothing for 9800 s, then 200 s more: filling the gap would invent 96 %
    t, cv, pv = log_clean_step()
    keep = np.r_[0:200, 200:400]
    time = np.concatenate([t[:200], t[200:400] + 9800.0])
    return time, cv[keep], pv[keep]


def _one_line(err: str) -> str:
    """The one stderr line of a refusal (progress lines ``[hotrod ...]`` aside)."""
    lines = [line for line in err.strip().splitlines() if not line.startswith("[hotrod")]
    assert len(lines) == 1, lines
    assert "Traceback" not in err
    return lines[0]


def _no_success(out: str):
    assert not any(word in out for word in SUCCESS_WORDS), out


def _hotrod(argv, *, stdout=subprocess.PIPE, shell_suffix=None, cwd=None):
    """``hotrod ARGV`` in a fresh process: (status, stdout, stderr); file descriptors as the shell gives them."""
    # the program as installed (the console script's entry point, with its quick exit)
    cmd = [sys.executable, "-c", "from hotrod_nlp.cli import console_main; console_main()", *map(str, argv)]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if shell_suffix is not None:  # e.g. ">&-": a closed stdout
        line = " ".join(f"'{c}'" for c in cmd) + " " + shell_suffix
        done = subprocess.run(["bash", "-c", line], stderr=subprocess.PIPE, text=True, env=env, cwd=cwd)
        return done.returncode, "", done.stderr
    done = subprocess.run(cmd, stdout=stdout, stderr=subprocess.PIPE, text=True, env=env, cwd=cwd)
    return done.returncode, done.stdout or "", done.stderr


def _unwritable_dir(tmp_path) -> Path:
    """A folder that cannot be written: a read-only one, or (as root, who may write anywhere) one under /sys."""
    if os.geteuid() == 0:
        return Path("/sys/hotrod_unwritable/out")
    folder = tmp_path / "read_only"
    folder.mkdir()
    folder.chmod(0o500)
    return folder / "out"


# -- 1. error-level data checks stop every command that fits

FITTING_COMMANDS = [
    ("fit", ["fit", "{log}"]),
    ("fit_json", ["fit", "{log}", "--json"]),
    ("seed", ["seed", "{log}"]),
    ("arx", ["arx", "{log}", "--auto"]),
    ("diagnose", ["diagnose", "{log}"]),
    ("tune", ["tune", "{log}"]),
    ("report", ["report", "{log}", "-o", "{out}", "--no-diagnose", "--no-validation"]),
]


@pytest.mark.parametrize("name, argv", FITTING_COMMANDS, ids=[c[0] for c in FITTING_COMMANDS])
def test_error_check_refuses_every_fitting_command(tmp_path, capsys, name, argv):
    # docs/data.md: pv_frozen over the whole record has severity error ("nothing can be identified")
    path = _write_log(tmp_path / "frozen.csv", *log_pv_frozen_whole())
    out_dir = tmp_path / "report"
    status, out, err = run_cli(capsys, [a.format(log=path, out=out_dir) for a in argv])
    assert status == 2
    line = _one_line(err)
    assert "pv_frozen" in line and str(path) in line and "fix:" in line
    assert out == ""
    assert not out_dir.exists()  # refused before any output was made


def test_batch_loop_with_an_error_check_is_incomplete(tmp_path):
    from hotrod_nlp.workflows.batch import LoopSpec, run_batch

    path = _write_log(tmp_path / "frozen.csv", *log_pv_frozen_whole())
    result = run_batch([LoopSpec(id="frozen", log=str(path))], tmp_path / "out", workers=0, diagnose=False)
    doc = result.results[0]
    assert doc["status"] == "incomplete" and doc["fit"] is None and doc["tuning"] is None
    assert "pv_frozen" in doc["error"] and doc["error_stage"] == "fit"
    assert [c["id"] for c in doc["checks"]] == ["pv_frozen"]


# -- 2. file system and streams: one line, 2 for a bad path given, 1 for an I/O failure during the run

def test_report_on_an_unwritable_folder_is_refused_before_the_work(tmp_path, capsys):
    path = _write_log(tmp_path / "clean.csv", *log_clean_step())
    target = _unwritable_dir(tmp_path)
    status, out, err = run_cli(capsys, ["report", path, "-o", target, "--no-diagnose", "--quiet"])
    assert status == 2
    line = _one_line(err)
    assert "cannot write" in line and str(target) in line and "-o" in line
    assert "[hotrod report]" not in err and out == ""  # no stage ran


def test_report_into_a_path_through_a_file_is_refused(tmp_path, capsys):
    path = _write_log(tmp_path / "clean.csv", *log_clean_step())
    (tmp_path / "afile").write_text("not a folder\n")
    status, out, err = run_cli(capsys, ["report", path, "-o", tmp_path / "afile" / "sub", "--quiet"])
    assert status == 2
    assert "afile" in _one_line(err) and "which is a file" in err and out == ""


def test_report_out_of_space_leaves_the_old_report_whole(tmp_path, capsys, monkeypatch):
    # ENOSPC while report.md is written (after the figures): a new folder gets no figure without its report,
    # and a folder with a previous report keeps it, byte for byte
    path = _write_log(tmp_path / "clean.csv", *log_clean_step())
    old_dir = tmp_path / "old"

    def argv(folder):
        return ["report", path, "-o", folder, "--format", "md", "--no-diagnose", "--no-validation", "--quiet"]

    assert run_cli(capsys, argv(old_dir))[0] == 0
    before = {p.name: p.read_bytes() for p in old_dir.iterdir()}
    assert "report.md" in before and "data_model.png" in before
    real_write = outputs.write_atomic

    def full_disk(target, data, **kw):
        if Path(target).name.startswith("report."):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(target, data, **kw)

    monkeypatch.setattr(outputs, "write_atomic", full_disk)
    for folder in (tmp_path / "new", old_dir):
        status, out, err = run_cli(capsys, argv(folder))
        assert status == 1
        assert "No space left on device" in _one_line(err) and out == ""
    assert sorted(p.name for p in (tmp_path / "new").iterdir()) == [".hotrod.lock"]
    assert {p.name: p.read_bytes() for p in old_dir.iterdir()} == before


def test_a_killed_reports_staging_folder_is_removed(tmp_path, capsys):
    # a run killed between staging and moving leaves .hotrod-staging.XXXX; the next run (holding the lock) removes it
    path = _write_log(tmp_path / "clean.csv", *log_clean_step())
    out_dir = tmp_path / "rep"
    stale = out_dir / ".hotrod-staging.killed"
    stale.mkdir(parents=True)
    (stale / "data_model.png").write_bytes(b"half a figure")
    status, _, err = run_cli(capsys, ["report", path, "-o", out_dir, "--format", "md", "--no-diagnose",
                                      "--no-validation", "--quiet"])
    assert status == 0, err
    assert not stale.exists() and (out_dir / "report.md").exists()
    assert not [p for p in out_dir.iterdir() if p.name.startswith(".hotrod-staging")]


def test_batch_output_equal_to_the_manifest_is_refused(tmp_path, capsys):
    _write_log(tmp_path / "clean.csv", *log_clean_step())
    manifest = tmp_path / "m.csv"
    manifest.write_text("id,log\nclean,clean.csv\n")
    before = manifest.read_bytes()
    status, out, err = run_cli(capsys, ["batch", manifest, "-o", manifest, "--workers", "0", "--quiet"])
    assert status == 2
    assert "not a folder" in _one_line(err) and out == ""
    assert manifest.read_bytes() == before


def test_batch_on_an_unwritable_folder_is_refused(tmp_path, capsys):
    _write_log(tmp_path / "clean.csv", *log_clean_step())
    manifest = tmp_path / "m.csv"
    manifest.write_text("id,log\nclean,clean.csv\n")
    target = _unwritable_dir(tmp_path)
    status, out, err = run_cli(capsys, ["batch", manifest, "-o", target, "--workers", "0", "--quiet"])
    assert status == 2
    assert "cannot write" in _one_line(err) and out == ""


def test_json_to_a_full_device_is_one_line_exit_1(tmp_path):
    path = _write_log(tmp_path / "clean.csv", *log_clean_step())
    with open("/dev/full", "w") as full:
        for extra in (["--json"], []):
            status, _, err = _hotrod(["arx", path, "--T", "2", "--d", "4", *extra], stdout=full)
            assert status == 1, err
            assert "No space left on device" in _one_line(err)
            assert "Exception ignored" not in err


def test_the_program_keeps_its_output_and_runs_the_exit_handlers(tmp_path, capsys):
    # Truth: the same command run in this process by main(), which never exits: the program's quick
    # exit (cli.console_main) must print the same JSON through a pipe and run what atexit holds.
    path = _write_log(tmp_path / "clean.csv", *log_clean_step())
    argv = ["arx", path, "--T", "2", "--d", "4", "--json"]
    status, out, _ = run_cli(capsys, argv)
    probe = ("import atexit, sys; from hotrod_nlp.cli import console_main; "
             "atexit.register(lambda: sys.stderr.write('handler ran\\n')); console_main()")
    done = subprocess.run([sys.executable, "-c", probe, *map(str, argv)], capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert (done.returncode, status) == (0, 0), done.stderr
    assert json.loads(done.stdout) == json.loads(out)
    assert done.stderr.splitlines() == ["handler ran"]


def test_the_quick_exit_waits_for_a_running_thread():
    # Truth: threading's own rule -- a normal exit joins every live non-daemon thread, so the quick exit
    # (which would kill it) must not be taken while one runs, and is taken again once it has ended.
    if not _quick_exit_is_safe():
        pytest.skip("this test process already runs a non-daemon thread of its own")
    release = threading.Event()
    worker = threading.Thread(target=release.wait)
    worker.start()
    try:
        assert not _quick_exit_is_safe()
    finally:
        release.set()
        worker.join()
    assert _quick_exit_is_safe()


def test_closed_stdout_is_refused_in_one_line(tmp_path):
    path = _write_log(tmp_path / "clean.csv", *log_clean_step())
    status, _, err = _hotrod(["arx", path, "--T", "2", "--d", "4", "--json"], shell_suffix=">&-")
    assert status == 2
    assert "standard output is closed" in _one_line(err)


# -- 3. option validation: finite, in range, one line naming the option and the range

OPTION_CASES = [
    ("tune_setpoint_nan", ["tune", "{log}", "--setpoint", "nan"], "--setpoint", "finite number"),
    ("tune_setpoint_inf", ["tune", "{log}", "--setpoint", "inf"], "--setpoint", "finite number"),
    ("tune_max_saturated_nan", ["tune", "{log}", "--max-saturated", "nan"], "--max-saturated", ">= 0"),
    ("tune_pv_quantum_0", ["tune", "{log}", "--pv-quantum", "0"], "--pv-quantum", "> 0"),
    ("tune_pv_quantum_nan", ["tune", "{log}", "--pv-quantum", "nan"], "--pv-quantum", "> 0"),
    ("seed_lam_0", ["seed", "{log}", "--lam", "0"], "--lam", "> 0"),
    ("seed_lam_nan", ["seed", "{log}", "--lam", "nan"], "--lam", "> 0"),
    ("seed_update_nan", ["seed", "{log}", "--update", "nan"], "--update", "> 0"),
    ("seed_input_span_0", ["seed", "{log}", "--input-span", "0"], "--input-span", "> 0"),
    # 400 samples, MIN_REGRESSION_ROWS = 10 decimated rows per T: T at most 40
    ("arx_T_max_huge", ["arx", "{log}", "--auto", "--T-max", "100000"], "--T-max", "at most 40"),
    ("diagnose_causes_empty", ["diagnose", "{log}", "--causes", ""], "--causes", "no cause id"),
    ("arx_top_negative", ["arx", "{log}", "--auto", "--top", "-1"], "--top", ">= 1"),
    ("split_gaps_without_max_gap", ["fit", "{log}", "--split-gaps"], "--split-gaps", "--max-gap"),
    ("max_gap_inf", ["fit", "{log}", "--max-gap", "inf"], "--max-gap", "> 0"),
    ("report_update_0", ["report", "{log}", "-o", "{out}", "--update", "0"], "--update", "> 0"),
    ("batch_workers_negative", ["batch", "{log}", "-o", "{out}", "--workers", "-1"], "--workers", ">= 0"),
    ("demo_seed_negative", ["demo", "-o", "{out}", "--seed", "-2"], "--seed", ">= 0"),
]


@pytest.mark.parametrize("name, argv, option, allowed", OPTION_CASES, ids=[c[0] for c in OPTION_CASES])
def test_bad_option_values_are_one_line(tmp_path, capsys, name, argv, option, allowed):
    path = _write_log(tmp_path / "clean.csv", *log_clean_step())
    status, out, err = run_cli(capsys, [a.format(log=path, out=tmp_path / "out") for a in argv])
    assert status == 2
    line = _one_line(err)
    assert option in line and allowed in line, line
    assert out == "" and not (tmp_path / "out").exists()
    if name == "split_gaps_without_max_gap":
        assert "split the record" not in line  # the loader's fix would tell the user to do what they did


def test_every_numeric_option_is_validated():
    # no command may take a bare int/float option: each goes through commands.common.number / integer
    from hotrod_nlp.cli import COMMANDS, build_parser

    unchecked = []
    for name in COMMANDS:
        sub = build_parser(only=name)._subparsers._group_actions[0].choices[name]
        unchecked += [f"{name} {a.option_strings[0]}" for a in sub._actions if a.type in (int, float)]
    assert unchecked == []


def test_filling_most_of_the_record_is_refused(tmp_path, capsys):
    from hotrod_nlp.workflows.filling import MAX_FILLED_FRACTION

    path = _write_log(tmp_path / "gap.csv", *log_long_gap())
    status, out, err = run_cli(capsys, ["fit", path, "--max-gap", "20000", "--json"])
    assert status == 2
    line = _one_line(err)
    # 9799 of the 10200 grid samples are filled: 96 % of the CV and PV values
    assert "invented 96%" in line and f"{MAX_FILLED_FRACTION:.0%}" in line and str(path) in line
    assert out == ""
    # the fix the message gives: a small --max-gap with --split-gaps keeps a live 200-sample segment, filled nowhere
    status, out, err = run_cli(capsys, ["fit", path, "--max-gap", "5", "--split-gaps", "--json"])
    assert status == 0, err
    doc = load_json(out)
    assert any("split" in note for note in doc["log_notes"]) and doc["params"]["gain"] == pytest.approx(GAIN, rel=0.02)


def test_a_batch_loop_mostly_filled_fails(tmp_path):
    from hotrod_nlp.workflows.batch import run_batch

    _write_log(tmp_path / "gap.csv", *log_long_gap())
    (tmp_path / "m.csv").write_text("id,log,max_gap\ngap,gap.csv,20000\n")
    doc = run_batch(tmp_path / "m.csv", tmp_path / "out", workers=0, diagnose=False).results[0]
    assert doc["status"] == "failed" and doc["fit"] is None and doc["error_stage"] == "load"
    assert "invented 96%" in doc["error"] and "split_gaps = true" in doc["error"]


# -- 4. data checks in the human output and the report

@pytest.mark.parametrize("builder, check", [(log_units_implausible, "units_implausible"),
                                            (log_step_too_small, "step_too_small"),
                                            (log_record_too_short, "record_too_short")],
                         ids=["units_implausible", "step_too_small", "record_too_short"])
def test_text_fit_prints_the_data_checks_first(tmp_path, capsys, builder, check):
    path = _write_log(tmp_path / f"{check}.csv", *builder())
    status, out, _ = run_cli(capsys, ["fit", path, "--quiet"])
    assert status == 0
    assert out.splitlines()[0].startswith(f"data check warning [{check}]: ")
    status, out_json, _ = run_cli(capsys, ["fit", path, "--json"])
    assert check in warning_ids(load_json(out_json))  # and the JSON keeps them where they were


def test_report_shows_the_data_checks(tmp_path, capsys):
    path = _write_log(tmp_path / "late.csv", *log_record_too_short())
    status, out, _ = run_cli(capsys, ["report", path, "-o", tmp_path / "r", "--format", "md", "--no-diagnose",
                                      "--no-validation", "--quiet"])
    assert status == 0
    assert out.splitlines()[0].startswith("data check warning [record_too_short]")
    text = (tmp_path / "r" / "report.md").read_text()
    overview = text.split("## Overview")[1].split("\n## ")[0]
    assert "Data check warning [record_too_short]:" in overview


# -- 5. stream hygiene

def test_solver_output_never_reaches_stdout(tmp_path):
    # PV x 1e200: OSQP refuses the data and prints "ERROR in validate_data" on descriptor 1
    t, cv, pv = log_clean_step()
    path = _write_log(tmp_path / "huge.csv", t, cv, pv * 1e200)
    status, out, err = _hotrod(["fit", path, "--json"])
    assert status == 3  # the fit fails, and says so
    doc = load_json(out)  # stdout is exactly one JSON document
    assert doc["solver"]["success"] is False
    assert "ERROR in" not in out and "Traceback" not in err
    # numpy's RuntimeWarnings: one summary line, not one line per operation
    assert "RuntimeWarning" not in err
    assert len([line for line in err.splitlines() if "numeric warning" in line]) <= 1


def test_numeric_warnings_become_one_line():
    from hotrod_nlp.io import numeric_warnings_counted

    with numeric_warnings_counted() as found:
        for _ in range(5):
            np.array([1e308]) * 10.0
    assert found.count == 5 and "overflow" in found.example
    assert found.line("hotrod fit").startswith("hotrod fit: warning: 5 numeric warning(s)")


# -- 6. optional parts

def test_batch_without_dask_names_the_extra(tmp_path, capsys, monkeypatch):
    _write_log(tmp_path / "clean.csv", *log_clean_step())
    manifest = tmp_path / "m.csv"
    manifest.write_text("id,log\nclean,clean.csv\n")
    for module in ("dask", "dask.distributed"):
        monkeypatch.setitem(sys.modules, module, None)  # import raises ImportError, as when not installed
    status, out, err = run_cli(capsys, ["batch", manifest, "-o", tmp_path / "out", "--workers", "2", "--quiet"])
    assert status == 2
    line = _one_line(err)
    assert "hotrod_nlp[batch]" in line and "--workers 0" in line and out == ""


# -- 7. concurrent writers

def test_a_second_writer_is_refused(tmp_path, capsys):
    path = _write_log(tmp_path / "clean.csv", *log_clean_step())
    manifest = tmp_path / "m.csv"
    manifest.write_text("id,log\nclean,clean.csv\n")
    out_dir = tmp_path / "shared"
    out_dir.mkdir()
    with outputs.output_lock(out_dir):  # the first run, still writing
        for argv in (["report", path, "-o", out_dir, "--no-diagnose", "--no-validation", "--quiet"],
                     ["batch", manifest, "-o", out_dir, "--workers", "0", "--quiet"]):
            status, out, err = run_cli(capsys, argv)
            assert status == 2
            assert "another hotrod run" in _one_line(err) and out == ""
    assert sorted(p.name for p in out_dir.iterdir()) == [".hotrod.lock"]  # nothing computed, nothing written
    status, _, err = run_cli(capsys, ["report", path, "-o", out_dir, "--no-diagnose", "--no-validation", "--quiet"])
    assert status == 0, err  # the lock is released with the first run


# -- 7b. issue 11: a report that never crashes, fit warnings carried forward (docs/reliability.md, "Issue 11")

#: numpy's message when the closed loop of a fit with a 4e11 s lag was sized (issue 11's cooling loop).
TIB_MESSAGE = "Unable to allocate 16.8 TiB for an array with shape (2305843009213693,) and data type float64"
#: hotrod report's exit status when the report was written but a part of it failed (docs/cli.md).
EXIT_PART_FAILED = 3

#: A slow heater (problems.plant, its own simulator): lags 5e4 s and 1e4 s, dead time 2500 s, sampled every
#: 500 s: a sound fit, whose closed-loop horizon 6 x (5e4 + 1e4 + 2500) s = 3.75e5 s is 3.75e5 updates of 1 s.
SLOW = {"gain": 3.0, "tau1": 5e4, "tau2": 1e4, "dead_time": 2500.0, "period": 500.0}
SLOW_HORIZON = 6 * (SLOW["tau1"] + SLOW["tau2"] + SLOW["dead_time"])


def log_slow_heater():
    plant = VirtualHotRod(gain=SLOW["gain"], tau1=SLOW["tau1"], tau2=SLOW["tau2"], dead_time=SLOW["dead_time"],
                          ambient=70.0, noise_sd=0.2, resolution=0.0)
    t = _t(600) * SLOW["period"]
    cv = staircase(600, [15.0, 70.0, 35.0, 85.0], 150, lead=30)
    _, pv = simulate_plant(plant, t, cv, rng=1)
    return t, cv, np.asarray(pv, float)


def log_unresolved_lag():
    """A heater whose lag (1e6 s) is 1800 x the record (550 s after the step): the PV only ramps, so the data
    fix the slope gain / tau1 (2e-6 /s per %) and neither alone (``no_response`` or ``not_identifiable``)."""
    t = _t(600)
    cv = np.where(t >= 50, 60.0, 20.0)
    s = np.clip(t - 55.0, 0.0, None)
    pv = 100 + 2.0 * 40 * (1 - np.exp(-s / 1e6)) + np.random.default_rng(1).normal(0, 0.002, t.size)
    return t, cv, pv


def _report_argv(path, out, *extra):
    return ["report", path, "-o", out, "--format", "md", "--no-diagnose", "--no-validation", *extra]


def test_report_stage_that_raises_is_shown_failed(tmp_path, capsys, monkeypatch):
    from hotrod_nlp.workflows import pipeline

    def out_of_memory(*args, **kwargs):
        raise MemoryError(TIB_MESSAGE)

    monkeypatch.setattr(pipeline, "tune_loop", out_of_memory)  # the tuning stage's one call (workflows.tuning)
    path = _write_log(tmp_path / "step.csv", *log_clean_step())
    out = tmp_path / "rep"
    status, stdout, err = run_cli(capsys, _report_argv(path, out, "--quiet"))
    # the documented contract (docs/cli.md): the report is written, the failure shown, exit 3, no traceback
    assert status == EXIT_PART_FAILED
    lines = stdout.strip().splitlines()
    assert f"hotrod report: stage tuning failed: MemoryError: {TIB_MESSAGE}" in lines
    assert lines[-1] == str(out / "report.md")
    assert _one_line(err) == f"hotrod report: 1 part(s) failed and are shown as failed in {out / 'report.md'}"
    text = (out / "report.md").read_text(encoding="utf-8")
    assert "Stage tuning failed: MemoryError: Unable to allocate 16.8 TiB" in text
    assert "Not available: the tuning stage did not run (failed: MemoryError" in text
    # every other part is there: the figures of the stages that ran, none of the failed one
    assert sorted(p.name for p in out.glob("*.png")) == ["data_model.png", "residuals.png"]


def test_report_figure_that_raises_is_shown_failed(tmp_path, capsys, monkeypatch):
    from hotrod_nlp.report import figures

    def overflow(*args, **kwargs):
        raise FloatingPointError("overflow encountered in multiply")

    monkeypatch.setattr(figures, "_figure_data_model", overflow)
    path = _write_log(tmp_path / "step.csv", *log_clean_step())
    out = tmp_path / "rep"
    status, stdout, err = run_cli(capsys, _report_argv(path, out, "--json"))
    assert status == EXIT_PART_FAILED
    doc = load_json(stdout)
    assert doc["failed"] == {"figure data_model": "failed: FloatingPointError: overflow encountered in multiply"}
    names = {Path(f).name for f in doc["figures"]}
    assert "residuals.png" in names and "data_model.png" not in names
    assert not (out / "data_model.png").exists()
    text = (out / "report.md").read_text(encoding="utf-8")
    assert "Figure Data and models failed: FloatingPointError: overflow encountered in multiply" in text
    assert "residuals.png" in text


def test_report_on_a_slow_fit_refuses_the_tuning_in_one_line(tmp_path, capsys):
    path = _write_log(tmp_path / "slow.csv", *log_slow_heater())
    out = tmp_path / "rep"
    status, stdout, err = run_cli(capsys, _report_argv(path, out, "--update", "1", "--json"))
    # a refusal of the stage (a user error of this log's scale), not a failure: exit 0, no "failed" key
    assert status == 0 and "failed" not in load_json(stdout)
    text = (out / "report.md").read_text(encoding="utf-8")
    found = re.search(r"Stage tuning not run or failed: closed-loop horizon \S+ is (\S+) PID updates of 1 ", text)
    assert found, text[:2000]
    # truth: 6 x the generator's lags + dead time, in updates of 1 s; 1 % is ~20 standard errors of the fit
    assert float(found.group(1)) == pytest.approx(SLOW_HORIZON, rel=0.01)
    assert sorted(p.name for p in out.glob("*.png")) == ["data_model.png", "residuals.png"]


@pytest.mark.slow
def test_report_update_defaults_to_the_sample_period(tmp_path, capsys):
    path = _write_log(tmp_path / "slow.csv", *log_slow_heater())
    out = tmp_path / "rep"
    status, stdout, err = run_cli(capsys, _report_argv(path, out))
    assert status == 0
    # truth: the generated log's period, 500 s; the user is told on stderr
    assert "[hotrod report] PID update period 500 s: the log's sample period" in err
    text = (out / "report.md").read_text(encoding="utf-8")
    assert re.search(r"RS500 PID: .*, update 500 s\.", text)


def _notices(text):
    return [line for line in text.splitlines() if line.startswith("NOTICE: the fit this rests on was flagged")]


def test_report_carries_the_fits_untrustworthy_warnings(tmp_path, capsys):
    path = _write_log(tmp_path / "ramp.csv", *log_unresolved_lag())
    out = tmp_path / "rep"
    # --update 0.01: any lag that explains a 550 s ramp is >> 550 s, so the closed loop (6 x the lags) is
    # > 2e5 updates and the tuning is refused at once instead of simulating for a minute
    status, stdout, err = run_cli(capsys, _report_argv(path, out, "--quiet", "--update", "0.01"))
    assert status == 0
    notices = _notices(stdout)
    # truth (log_unresolved_lag): the data determine gain / tau1, not the gain: the fit is flagged
    assert any(("[no_response]" in n) or ("[not_identifiable]" in n) for n in notices), stdout
    assert stdout.splitlines()[: len(notices)] == notices  # at the top of the output
    # the report's overview begins with the same lines
    text = (out / "report.md").read_text(encoding="utf-8")
    overview = text.split("## Overview", 1)[1].split("## ", 1)[0]
    assert _notices(overview) == notices
    assert overview.strip().startswith(notices[0])


@pytest.mark.slow
def test_diagnose_carries_the_fits_untrustworthy_warnings(tmp_path, capsys):
    path = _write_log(tmp_path / "ramp.csv", *log_unresolved_lag())
    status, stdout, err = run_cli(capsys, ["diagnose", path, "--causes", "extra_lag", "--max-fits", "1", "--quiet"])
    assert status == 0
    notices = _notices(stdout)
    assert any(("[no_response]" in n) or ("[not_identifiable]" in n) for n in notices), stdout
    assert stdout.splitlines()[: len(notices)] == notices
    # the JSON keeps its keys: the warnings are in the baseline fit's JSON as before, no NOTICE text
    status, stdout, err = run_cli(capsys, ["diagnose", path, "--causes", "extra_lag", "--max-fits", "1", "--json",
                                           "--quiet"])
    assert status == 0 and "NOTICE" not in stdout


# -- 8. the catalogue in docs/reliability.md and the tests that check it

#: case id of a docs/reliability.md pipeline-catalogue row -> the test (``name`` or ``name[param id]``) here.
CATALOGUE = {
    **{case: f"test_pipeline_catalogue[{case}]" for case in PIPELINE_IDS},
    "clean_step": "test_clean_log_has_no_data_warnings",
    "not_converged": "test_cli_fit_not_converged_exits_3_unless_allowed",
    "outputs_replace": "test_write_atomic_replaces",
    "outputs_crash_before_rename": "test_write_atomic_crash_keeps_old_file",
    "outputs_interrupt_mid_write": "test_write_atomic_interrupt_mid_write_keeps_old_file",
    "outputs_registered_input": "test_write_atomic_refuses_a_protected_input",
    "outputs_links": "test_write_atomic_refuses_protected_and_links",
    "outputs_read_log_registers": "test_a_logs_source_protects_it",
    "report_over_input": "test_cli_report_refuses_to_write_over_its_input",
    **{f"error_check_{name}": f"test_error_check_refuses_every_fitting_command[{name}]"
       for name, _ in FITTING_COMMANDS},
    "error_check_batch": "test_batch_loop_with_an_error_check_is_incomplete",
    "report_unwritable": "test_report_on_an_unwritable_folder_is_refused_before_the_work",
    "report_through_a_file": "test_report_into_a_path_through_a_file_is_refused",
    "report_disk_full": "test_report_out_of_space_leaves_the_old_report_whole",
    "report_stale_staging": "test_a_killed_reports_staging_folder_is_removed",
    "batch_out_is_manifest": "test_batch_output_equal_to_the_manifest_is_refused",
    "batch_unwritable": "test_batch_on_an_unwritable_folder_is_refused",
    "stdout_full": "test_json_to_a_full_device_is_one_line_exit_1",
    "stdout_closed": "test_closed_stdout_is_refused_in_one_line",
    **{f"option_{name}": f"test_bad_option_values_are_one_line[{name}]" for name, *_ in OPTION_CASES},
    "options_all_validated": "test_every_numeric_option_is_validated",
    "max_gap_fills_most": "test_filling_most_of_the_record_is_refused",
    "max_gap_fills_most_batch": "test_a_batch_loop_mostly_filled_fails",
    "checks_in_text": "test_text_fit_prints_the_data_checks_first",
    "checks_in_report": "test_report_shows_the_data_checks",
    "solver_stdout": "test_solver_output_never_reaches_stdout",
    "numeric_warnings": "test_numeric_warnings_become_one_line",
    "batch_without_dask": "test_batch_without_dask_names_the_extra",
    "second_writer": "test_a_second_writer_is_refused",
    "report_stage_raises": "test_report_stage_that_raises_is_shown_failed",
    "report_figure_raises": "test_report_figure_that_raises_is_shown_failed",
    "report_tuning_horizon": "test_report_on_a_slow_fit_refuses_the_tuning_in_one_line",
    "report_update_default": "test_report_update_defaults_to_the_sample_period",
    "notices_in_report": "test_report_carries_the_fits_untrustworthy_warnings",
    "notices_in_diagnose": "test_diagnose_carries_the_fits_untrustworthy_warnings",
}

#: A case row of the pipeline tables in docs/reliability.md: ``| `case_id` | ...``.
_DOC_ROW = re.compile(r"^\| `([A-Za-z0-9_]+)` \|", re.MULTILINE)


def _pipeline_doc_rows() -> list:
    """Case ids of the rows under "### Pipeline", "### Issue 15" and "### Issue 11" of docs/reliability.md (the
    loader's catalogue is tests/test_faults.py's)."""
    text = DOCS.read_text(encoding="utf-8")
    sections = re.split(r"^### ", text, flags=re.MULTILINE)
    ours = [s for s in sections if s.startswith(("Pipeline", "Issue 15", "Issue 11"))]
    assert len(ours) == 3, "docs/reliability.md lost its pipeline, issue-15 or issue-11 catalogue heading"
    return [case for s in ours for case in _DOC_ROW.findall(s)]


def _collected_test_ids() -> set:
    """``name`` and ``name[param id]`` of every test function of this module."""
    ids = set()
    module = sys.modules[__name__]
    for name, func in vars(module).items():
        if not (name.startswith("test_") and callable(func)):
            continue
        ids.add(name)
        for mark in getattr(func, "pytestmark", []):
            if mark.name == "parametrize":
                given = mark.kwargs.get("ids")
                values = mark.args[1]
                given = given if given is not None else [getattr(v, "id", None) or (v[0] if isinstance(v, tuple) else v)
                                                         for v in values]
                ids.update(f"{name}[{i}]" for i in given)
    return ids


def test_catalogue_matches_the_docs():
    # every documented pipeline case has a test here, and every case tested here is documented
    rows = _pipeline_doc_rows()
    assert len(rows) == len(set(rows)), "a case is documented twice"
    assert sorted(set(rows) - set(CATALOGUE)) == [], "documented without a test"
    assert sorted(set(CATALOGUE) - set(rows)) == [], "tested but not in docs/reliability.md"
    tests = _collected_test_ids()
    assert sorted(t for t in CATALOGUE.values() if t not in tests) == [], "the catalogue names a missing test"


# ---- issue 15 item 1 through the CLI: an offset, scaled or mirrored Hot Rod PV (docs/reliability.md, the fit) ----

#: PV transformations and their analytic effect on (gain, ambient): y = a PV + b maps G -> a G, Ta -> a Ta + b
#: and leaves the lags and the dead time alone.
PV_TRANSFORMS = {"pv_plus_1e12": (1.0, 1e12), "pv_times_1e-300": (1e-300, 0.0), "pv_mirrored": (-1.0, 228.0)}
def _write_exact_log(path: Path, time, cv, pv) -> Path:
    """A log with every float's shortest exact repr (PV + 1e12 keeps its last digits)."""
    lines = ["time,CO,PV"] + [f"{t!r},{c!r},{p!r}" for t, c, p in zip(time.tolist(), cv.tolist(), pv.tolist())]
    path.write_text("\n".join(lines) + "\n")
    return path


#: Relative agreement with the untransformed fit: IPOPT's tolerance (1e-9) on a problem the normalisation makes
#: the same, plus the data's own rounding at 1e12 (2**-53 * 1e12 / 0.2 °F noise ~ 1e-5).
PV_TRANSFORM_RTOL = 1e-4


@pytest.fixture(scope="module")
def plain_hotrod_fit(hotrod_log, tmp_path_factory):
    """``hotrod fit plain.csv --json --quiet`` on the untransformed Hot Rod log, once for the three transforms:
    (exit status, the JSON document)."""
    import contextlib
    import io

    plain = _write_exact_log(tmp_path_factory.mktemp("plain") / "plain.csv", hotrod_log.time, hotrod_log.cv,
                             hotrod_log.pv)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(["fit", str(plain), "--json", "--quiet"])
    assert "Traceback" not in err.getvalue()
    return status, json.loads(out.getvalue())


@pytest.mark.parametrize("case", PV_TRANSFORMS)
def test_cli_fit_of_a_transformed_hotrod_pv(tmp_path, capsys, hotrod_log, plain_hotrod_fit, case):
    scale, offset = PV_TRANSFORMS[case]
    moved = _write_exact_log(tmp_path / f"{case}.csv", hotrod_log.time, hotrod_log.cv, scale * hotrod_log.pv + offset)
    status, base = plain_hotrod_fit
    status_moved, out_moved, _ = run_cli(capsys, ["fit", moved, "--json", "--quiet"])
    got = json.loads(out_moved)
    assert status == status_moved == 0 and got["solver"]["success"]
    p, q = base["params"], got["params"]
    # truth: the transformation's analytic effect on the parameters (PV_TRANSFORMS)
    assert q["gain"] == pytest.approx(scale * p["gain"], rel=PV_TRANSFORM_RTOL)
    assert q["ambient"] == pytest.approx(scale * p["ambient"] + offset, rel=PV_TRANSFORM_RTOL)
    for name in ("tau1", "tau2", "dead_time"):
        assert q[name] == pytest.approx(p[name], rel=PV_TRANSFORM_RTOL), name
    # the uncertainty scales with the PV (its relative size is the data's, not the offset's)
    assert got["stderr"]["gain"] == pytest.approx(abs(scale) * base["stderr"]["gain"], rel=1e-2)
