"""Benchmark the CasADi multiple-shooting fit against the usual script methods (issue 3 item 9).

Run from the repository root::

    python -m benchmarks.bench_fit            # full run, writes benchmarks/results/fit.md
    python -m benchmarks.bench_fit --quick    # fewer problems and repeats (smoke run)

All methods run in ONE process, side by side, so the speed ratios are
meaningful on a noisy shared machine; each timing is the median of
``--repeats`` runs (3 by default).  Methods:

* seed ARX at the worksheet's T = 19, d = 12 (``hotrod_nlp.ident.arx.fit_arx``);
* automated ARX (``hotrod_nlp.ident.arx_search.search_arx``);
* Nelder--Mead + odeint (:func:`benchmarks.baselines.fit_nelder_mead_odeint`,
  2 x 1000 evaluations, the scripts' linear ``interp1d`` input);
* ``least_squares`` + exact ZOH simulator
  (:func:`benchmarks.baselines.fit_least_squares_exact`);
* the CasADi fit ``hotrod_nlp.ident.shooting.fit(log)`` (ARX start, integer-delay
  search, IPOPT), timed as a whole.

The two scipy baselines start from the automated ARX's continuous-time start
(the same start the CasADi fit computes for itself), so all three optimisers
begin from the same point.  MSE is over every logged sample, each method
simulating its own model at the full sample rate.

Last, the whole commands of issue 13's targets on the Hot Rod, each as a subprocess
(:data:`CLI_TARGETS`): ``hotrod fit`` (``--ic auto`` and ``--ic steady``), ``hotrod diagnose`` and
``hotrod demo``.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import importlib
import json
import math
import os

# Every method runs with single-threaded BLAS: the matrices are small, and multi-threaded
# OpenBLAS on a loaded 2-core machine spins (a 3 x 3 expm took 17 ms instead of 10 us).
# Set before numpy is imported; the CLI timing below runs with the caller's own environment.
CALLER_ENVIRONMENT = dict(os.environ)
for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")
import platform
import statistics
import subprocess
import sys
import tempfile
import time as _clock
from pathlib import Path

import numpy as np

from benchmarks import baselines
from benchmarks.machine import cpu_model
from hotrod_nlp.ident import shooting, transcription
from hotrod_nlp.ident.arx import fit_arx
from hotrod_nlp.ident.arx_search import search_arx
from hotrod_nlp.io import log_from_arrays, read_log

__all__ = ["main"]

REPO = Path(__file__).resolve().parents[1]
HOTROD = Path(os.environ.get("HOTROD_SHARED", REPO.parent / "shared")) / "hotrod" / "Hotrod.txt"
RESULTS = REPO / "benchmarks" / "results" / "fit.md"
NAMES = baselines.PARAMETERS

TARGETS = (
    "Targets (issue 3): Hot Rod SOPDT ZOH MSE <= 0.195 °F² over all 1318 samples and dead time 19.5-21.5 s; "
    "the full fit <= 0.25 s wall; >= 50x faster than Nelder-Mead + odeint; no slower than least_squares."
)


def _optional(module):
    try:
        return importlib.import_module(module), None
    except Exception as exc:  # report why a method is missing instead of crashing the benchmark
        return None, f"{type(exc).__name__}: {exc}"


def _timed(function, repeats):
    """(last result, median seconds, all seconds) of ``repeats`` calls."""
    seconds, result = [], None
    for _ in range(repeats):
        began = _clock.perf_counter()
        result = function()
        seconds.append(_clock.perf_counter() - began)
    return result, statistics.median(seconds), seconds


def _ordered(params):
    p = {k: float(params[k]) for k in NAMES}
    if p["tau2"] > p["tau1"]:
        p["tau1"], p["tau2"] = p["tau2"], p["tau1"]
    return p


# ----------------------------------------------------------------------------- problems


def _generated_problems(count, quick):
    """Generated SOPDT problems with known truth: problems.sopdt when it exists."""
    sopdt, why = _optional("problems.sopdt")
    if sopdt is not None:
        out = []
        for seed in range(count):
            problem = sopdt.sopdt_problem(seed)
            out.append((problem.name, problem.log, dict(problem.truth), problem.description))
        return out, "problems.sopdt.sopdt_problem(seed)"
    return [_own_problem(seed) for seed in range(count)], f"own generator (problems.sopdt unavailable: {why})"


def _own_problem(seed, n=2400, noise_sd=0.2, resolution=1.0, sample_period=1.0):
    """Fallback generator: staircase CV, exact ZOH simulation, noise, whole-unit quantisation."""
    rng = np.random.default_rng(1000 + seed)
    truth = dict(gain=rng.uniform(2.0, 5.0), tau1=rng.uniform(120, 240), tau2=rng.uniform(20, 60),
                 dead_time=rng.uniform(5, 30), ambient=rng.uniform(60, 90))
    time_ = np.arange(n) * sample_period
    cv = _staircase(n, rng)
    pv = baselines.simulate_exact(time_, cv, truth) + rng.normal(0, noise_sd, n)
    if resolution:
        pv = np.round(pv / resolution) * resolution
    truth.update(noise_sd=noise_sd, resolution=resolution, sample_period=sample_period)
    log = log_from_arrays(time_, cv, pv, units={"time": "s", "cv": "%", "pv": "°F"}, source=f"bench-sopdt-{seed}")
    return (f"bench-sopdt-{seed}", log, truth, f"staircase, noise {noise_sd}, q {resolution}, h {sample_period}")


def _staircase(n, rng, hold=None):
    hold = hold or max(n // 8, 50)
    levels = rng.permutation([15.0, 35.0, 55.0, 75.0, 45.0, 25.0, 65.0, 30.0])
    cv = np.full(n, 10.0)
    for i, level in enumerate(levels):
        cv[min(60 + i * hold, n):] = level
    return cv


def _problem_of_length(n):
    sopdt, _ = _optional("problems.sopdt")
    if sopdt is not None and hasattr(sopdt, "sopdt_problem_of_length"):
        problem = sopdt.sopdt_problem_of_length(n)
        return problem.log, dict(problem.truth), "problems.sopdt.sopdt_problem_of_length"
    _, log, truth, _ = _own_problem(7, n=n)
    return log, truth, "own generator"


# ----------------------------------------------------------------------------- methods


def _warm_up():
    """Import and exercise the scipy pieces once, so no timed call pays for first-use costs
    (the CasADi fit gets the same courtesy: its NLP-building first call is reported separately)."""
    time_ = np.arange(60.0)
    cv = np.where(time_ < 10, 10.0, 50.0)
    truth = dict(gain=2.0, tau1=8.0, tau2=3.0, dead_time=2.5, ambient=70.0)
    pv = baselines.simulate_exact(time_, cv, truth)
    baselines.simulate_odeint(time_, cv, truth)
    baselines.fit_least_squares_exact(time_, cv, pv, dict(truth, gain=2.2))
    baselines.fit_nelder_mead_odeint(time_, cv, pv, dict(truth, gain=2.2), maxiter=20, restarts=1)


#: The CasADi fits compared, side by side: the default (the first), the issue-3 transcription (a node at
#: every sample, one solve per integer delay) and the Gauss-Newton Hessian (docs/fit.md).
#: (label, fit options, kernel mode, start from the baselines' start): the default first (its row is the
#: CasADi reference of the ratios), the element kernels compiled to C (``HOTROD_FIT_KERNELS=now``: the first
#: call compiles them unless the cache has them) or in CasADi's virtual machine (``off``); "same start"
#: rows time ``fit(log, start=...)`` from the very start the scipy baselines get (their time excludes it).
CASADI_VARIANTS = (
    ("CasADi multiple shooting (compiled kernels)", {}, "now", False),
    ("CasADi, compiled kernels, the baselines' start", {}, "now", True),
    ("CasADi, virtual machine (no compiled kernels)", {}, "off", False),
    ("CasADi, virtual machine, the baselines' start", {}, "off", True),
    ("CasADi, node every sample, integer-delay search (issue 3; virtual machine)",
     {"node_spacing": 1, "delay_window": 1}, "off", False),
    ("CasADi, Gauss-Newton Hessian (virtual machine)", {"hessian": "gauss-newton"}, "off", False),
)


@contextlib.contextmanager
def kernel_mode(mode):
    """``HOTROD_FIT_KERNELS=mode`` for the NLPs built inside (the problem cache is emptied on entry and
    exit: it does not key on the mode)."""
    saved = os.environ.get("HOTROD_FIT_KERNELS")
    os.environ["HOTROD_FIT_KERNELS"] = mode
    transcription.problem_cache.clear()
    try:
        yield
    finally:
        transcription.problem_cache.clear()
        if saved is None:
            os.environ.pop("HOTROD_FIT_KERNELS", None)
        else:
            os.environ["HOTROD_FIT_KERNELS"] = saved


def run_methods(log, truth, *, repeats, nm_repeats):
    """Every method on one log; rows of dicts."""
    rows = []
    time_, cv, pv = (np.asarray(a, float) for a in (log.time, log.cv, log.pv))
    seed, t_seed, _ = _timed(lambda: fit_arx(log, 19, 12), repeats)
    rows.append(_arx_row("seed ARX (T=19, d=12)", seed, t_seed))
    search, t_search, _ = _timed(lambda: search_arx(log), repeats)
    best = search.best
    rows.append(_arx_row(f"automated ARX (T={best.T}, d={best.d})", best, t_search))
    start = _ordered(best.continuous_start())
    start_note = "automated ARX continuous_start()"

    nm, t_nm, _ = _timed(lambda: baselines.fit_nelder_mead_odeint(time_, cv, pv, start), nm_repeats)
    rows.append(dict(method="Nelder-Mead + odeint (2 x 1000 ev.)", params=nm.params, mse=nm.mse, seconds=t_nm,
                     ok=nm.converged, note=f"{nm.evaluations} evaluations, "
                     + ("converged" if nm.converged else "not converged")))
    ls, t_ls, _ = _timed(lambda: baselines.fit_least_squares_exact(time_, cv, pv, start), repeats)
    rows.append(dict(method="least_squares + exact ZOH", params=ls.params, mse=ls.mse, seconds=t_ls,
                     ok=ls.success, note=f"{ls.nfev} evaluations, status {ls.status}"))
    for label, options, mode, same_start in CASADI_VARIANTS:
        options = dict(options, start=start) if same_start else options
        with kernel_mode(mode):
            cold_began = _clock.perf_counter()
            shooting.fit(log, **options)                    # first call builds the NLP for this length
            cold = _clock.perf_counter() - cold_began
            fit, t_fit, _ = _timed(lambda: shooting.fit(log, **options), repeats)
        key = fit.problem_key
        rows.append(dict(method=label, params=_ordered(fit.params), mse=fit.mse,
                         seconds=t_fit, ok=bool(fit.success),
                         note=f"{fit.solver.status}, nodes every {key.node_spacing} samples, delay window "
                              f"{key.delay_window}, {fit.solver.attempts} IPOPT solves (ending at integer delays "
                              f"{', '.join(str(m) for m, *_ in fit.delay_search)}), "
                              f"{fit.solver.iterations} it., IPOPT {fit.solver.seconds:.3f} s, "
                              f"{fit.compiled_kernels} compiled kernels, first call (NLP build) {cold:.3f} s"))
    for row in rows:
        row["errors"] = _errors(row["params"], truth, log.sample_period) if truth else None
    return rows, start, start_note


def _arx_row(label, result, seconds):
    params, ok = None, bool(getattr(result, "physical", True))
    try:
        params = _ordered(result.continuous_start())
    except Exception as exc:  # a non-physical ARX has no continuous equivalent; say so
        ok = False
        label += f" ({type(exc).__name__})"
    return dict(method=label, params=params, mse=float(result.mse_1s), seconds=seconds, ok=ok,
                note="mse_1s (continuous equivalent at the log's rate)")


def _errors(params, truth, period):
    if params is None:
        return None
    t = _ordered(truth)
    return {
        "gain": 100 * (params["gain"] / t["gain"] - 1),
        "tau1": 100 * (params["tau1"] / t["tau1"] - 1),
        "tau2": 100 * (params["tau2"] / t["tau2"] - 1),
        "dead_time": (params["dead_time"] - t["dead_time"]) / period,
        "ambient": params["ambient"] - t["ambient"],
    }


# ----------------------------------------------------------------------------- scaling and CLI


def scaling_table(lengths, *, repeats, single_from=100_000):
    """CasADi fit cost against N; from ``single_from`` samples on, one (first) call only."""
    rows = []
    for n in lengths:
        log, truth, source = _problem_of_length(n)
        began = _clock.perf_counter()
        fit = shooting.fit(log)
        cold = _clock.perf_counter() - began
        warm = None
        if n < single_from:
            fit, warm, _ = _timed(lambda: shooting.fit(log), repeats)
        time_, cv, pv = (np.asarray(a, float) for a in (log.time, log.cv, log.pv))
        start = _ordered(search_arx(log).best.continuous_start())
        ls, t_ls, _ = _timed(lambda: baselines.fit_least_squares_exact(time_, cv, pv, start), repeats)
        rows.append(dict(n=n, cold=cold, warm=warm, ipopt=fit.solver.seconds, iterations=fit.solver.iterations,
                         success=bool(fit.success), mse=fit.mse, ls=t_ls, ls_ok=ls.success, source=source,
                         dead_err=_errors(_ordered(fit.params), truth, log.sample_period)["dead_time"]))
    return rows


#: The transcriptions compared at one long record, each in its own process (peak memory is the
#: process's): the issue-3 one, the delay window alone, and the default (window and node spacing).
TRANSCRIPTIONS = (
    ("issue 3: a node every sample, integer-delay search", {"node_spacing": 1, "delay_window": 1}),
    ("a node every sample, one NLP over the delay", {"node_spacing": 1}),
    ("default: nodes every L samples, one NLP over the delay", {}),
)

# The child that fits one transcription: CPU seconds of the fit and the process's peak memory (VmHWM).
_TRANSCRIPTION_CHILD = """
import json, sys, time
from problems.sopdt import sopdt_problem_of_length
from hotrod_nlp.ident import shooting
n, options = int(sys.argv[1]), json.loads(sys.argv[2])
problem = sopdt_problem_of_length(n)
start = shooting._arx_start(problem.log, shooting.SOPDT)
began = time.process_time()
fit = shooting.fit(problem.log, start=start, **options)
cpu = time.process_time() - began
peak = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:"))
print(json.dumps(dict(cpu=cpu, peak_mb=peak / 1024, spacing=fit.problem_key.node_spacing, window=fit.delay_window,
                      solves=fit.solver.attempts, iterations=fit.solver.iterations, ok=bool(fit.success),
                      dead_time=fit.params["dead_time"], mse=fit.mse)))
"""


def transcription_table(n):
    """Each of :data:`TRANSCRIPTIONS` on ``problems.sopdt.sopdt_problem_of_length(n)`` from the same
    start, in a fresh process (the fit's CPU seconds, the process's peak memory)."""
    rows = []
    for label, options in TRANSCRIPTIONS:
        done = subprocess.run([sys.executable, "-c", _TRANSCRIPTION_CHILD, str(n), json.dumps(options)],
                              capture_output=True, text=True, env=CALLER_ENVIRONMENT, cwd=REPO)
        row = json.loads(done.stdout.strip().splitlines()[-1]) if done.returncode == 0 else None
        rows.append(dict(label=label, result=row, error=None if row else (done.stderr.strip().splitlines() or ["?"])[-1]))
    return rows


def cli_wall(arguments, repeats, fresh_folder=False):
    """Wall seconds of ``hotrod ARGUMENTS`` as a subprocess, with a bytecode cache (in a temporary
    folder: this machine sets PYTHONDONTWRITEBYTECODE, and an installed package has its bytecode), one
    untimed run first to fill it; ``fresh_folder``: each run in an empty temporary folder (``hotrod
    demo`` writes its report there)."""
    exe = Path(sys.executable).with_name("hotrod")
    return dict(process_wall([str(exe), *map(str, arguments)], repeats, fresh_folder),
                command="hotrod " + " ".join(map(str, arguments)))


def process_wall(command, repeats, fresh_folder=False):
    """Wall seconds of the process ``command`` as :func:`cli_wall` times it."""
    seconds, status, tail = [], None, ""
    with tempfile.TemporaryDirectory() as cache:
        env = {k: v for k, v in CALLER_ENVIRONMENT.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env["PYTHONPYCACHEPREFIX"] = cache
        for run in range(repeats + 1):
            with tempfile.TemporaryDirectory() as folder:
                began = _clock.perf_counter()
                done = subprocess.run(command, capture_output=True, text=True, env=env,
                                      cwd=folder if fresh_folder else None)
                if run:   # the first run fills the bytecode cache
                    seconds.append(_clock.perf_counter() - began)
            status, tail = done.returncode, (done.stderr or "").strip().splitlines()[-1:] or [""]
    return dict(command=" ".join(map(str, command)), median=statistics.median(seconds),
                all=seconds, status=status, stderr=tail[0] if status else "")


#: The whole commands timed (issue 13's targets): arguments, the target in seconds, each run in a
#: fresh folder.
CLI_TARGETS = (
    (("fit", HOTROD, "--json"), 0.3, False),
    (("fit", HOTROD, "--json", "--ic", "steady"), 0.3, False),
    (("diagnose", HOTROD, "--json"), 1.5, False),
    (("demo",), 8.0, True),
)


# ----------------------------------------------------------------------------- report


def _f(x, fmt):
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def _method_table(rows, truth, casadi_seconds):
    out = []
    ls = next((r["seconds"] for r in rows if r["method"].startswith("least_squares")), None)
    if truth:
        out.append("| method | MSE | gain err % | tau1 err % | tau2 err % | dead time err (samples) | ambient err | "
                   "wall s (median) | time / CasADi | time / least_squares | ok | note |")
    else:
        out.append("| method | MSE | gain | tau1 | tau2 | dead_time | ambient | wall s (median) | time / CasADi | "
                   "time / least_squares | ok | note |")
    out.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        ratio = r["seconds"] / casadi_seconds if casadi_seconds else None
        ls_ratio = r["seconds"] / ls if ls else None
        if truth:
            e = r["errors"] or {}
            cells = [_f(e.get("gain"), "+.2f"), _f(e.get("tau1"), "+.2f"), _f(e.get("tau2"), "+.2f"),
                     _f(e.get("dead_time"), "+.3f"), _f(e.get("ambient"), "+.3f")]
        else:
            p = r["params"] or {}
            cells = [_f(p.get("gain"), ".4f"), _f(p.get("tau1"), ".2f"), _f(p.get("tau2"), ".2f"),
                     _f(p.get("dead_time"), ".3f"), _f(p.get("ambient"), ".3f")]
        out.append(f"| {r['method']} | {r['mse']:.4f} | " + " | ".join(cells)
                   + f" | {r['seconds']:.4f} | {_f(ratio, '.2f')} | {_f(ls_ratio, '.1f')} | {'yes' if r['ok'] else 'NO'} "
                   f"| {r['note']} |")
    return out


def _machine():
    cpu = cpu_model()
    versions = []
    for name in ("numpy", "scipy", "casadi"):
        mod, _ = _optional(name)
        versions.append(f"{name} {getattr(mod, '__version__', '?')}")
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return (f"{platform.platform()}; {cpu}; {os.cpu_count()} cores (shared with other jobs; load average {load} "
            f"at the end); Python {platform.python_version()}; " + ", ".join(versions))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_fit", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1 generated problem, 1 repeat, N up to 1e4")
    parser.add_argument("--repeats", type=int, default=None, help="timing repeats (default 3; 1 with --quick)")
    parser.add_argument("--problems", type=int, default=None, help="generated problems (default 3; 1 with --quick)")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    repeats = args.repeats or (1 if args.quick else 3)
    count = args.problems or (1 if args.quick else 3)
    lengths = (1_000, 10_000) if args.quick else (1_000, 10_000, 100_000)
    command = "python -m benchmarks.bench_fit" + (" --quick" if args.quick else "")
    began = _clock.perf_counter()

    lines = ["# Fit benchmark: CasADi multiple shooting vs the usual script methods", "",
             f"Made by `{command}` on {_dt.date.today().isoformat()} (all methods in one run, side by side; "
             f"wall times are medians of {repeats} runs, Nelder-Mead + odeint {'1 run' if repeats == 1 else '3 runs on Hot Rod, 1 run on the generated problems'}).",
             "", "Machine: @MACHINE@.", "", TARGETS, ""]

    def log_progress(text):
        print(f"[bench_fit {(_clock.perf_counter() - began):6.1f} s] {text}", file=sys.stderr, flush=True)

    _warm_up()
    # Hot Rod
    hotrod_summary = None
    if HOTROD.is_file():
        log_progress("Hot Rod")
        log = read_log(HOTROD)
        rows, start, start_note = run_methods(log, None, repeats=repeats, nm_repeats=repeats)
        casadi = next((r for r in rows if r["method"].startswith("CasADi")), None)
        lines += [f"## Hot Rod (`{HOTROD}`, {log.n} samples at {log.sample_period:g} s)", "",
                  f"Start for the scipy baselines: {start_note}: "
                  + ", ".join(f"{k} {v:.4g}" for k, v in start.items()) + ".", ""]
        lines += _method_table(rows, None, casadi and casadi["seconds"])
        lines.append("")
        if casadi:
            nm = next(r for r in rows if r["method"].startswith("Nelder"))
            ls = next(r for r in rows if r["method"].startswith("least_squares"))
            old = next(r for r in rows if "(issue 3" in r["method"])
            same = next(r for r in rows if r["method"] == "CasADi, compiled kernels, the baselines' start")
            vm = next(r for r in rows if r["method"] == "CasADi, virtual machine (no compiled kernels)")
            p = casadi["params"]
            hotrod_summary = dict(mse=casadi["mse"], dead_time=p["dead_time"], seconds=casadi["seconds"],
                                  nm_ratio=nm["seconds"] / casadi["seconds"], ls_ratio=ls["seconds"] / casadi["seconds"],
                                  ok=casadi["ok"])
            lines += [
                "Against the targets (CasADi fit, measured above):", "",
                f"- MSE {casadi['mse']:.4f} °F² (target <= 0.195): {'met' if casadi['mse'] <= 0.195 else 'NOT met'}; "
                f"dead time {p['dead_time']:.3f} s (target 19.5-21.5): "
                f"{'met' if 19.5 <= p['dead_time'] <= 21.5 else 'NOT met'}; solver success: {casadi['ok']}.",
                f"- full fit {casadi['seconds']:.3f} s wall, warm (target <= 0.25 s): "
                f"{'met' if casadi['seconds'] <= 0.25 else 'NOT met'}; {casadi['note']}.",
                f"- Nelder-Mead + odeint takes {hotrod_summary['nm_ratio']:.1f}x the CasADi time (target >= 50x): "
                f"{'met' if hotrod_summary['nm_ratio'] >= 50 else 'NOT met'}.",
                f"- least_squares + exact ZOH takes {hotrod_summary['ls_ratio']:.2f}x the CasADi time "
                f"(target: CasADi no slower, ratio >= 1): {'met' if hotrod_summary['ls_ratio'] >= 1 else 'NOT met'}.",
                f"- issue 13: the CasADi fit takes {1 / hotrod_summary['ls_ratio']:.1f}x the least_squares + exact ZOH "
                f"time (target <= 3x): {'met' if hotrod_summary['ls_ratio'] >= 1 / 3 else 'NOT met'}, its own start "
                f"included; from the baselines' start (the least_squares time excludes it) "
                f"{same['seconds'] / ls['seconds']:.1f}x: {'met' if same['seconds'] <= 3 * ls['seconds'] else 'NOT met'}. "
                f"In the virtual machine (no compiled kernels) the fit takes {vm['seconds'] / casadi['seconds']:.2f}x the "
                f"compiled one's time; the issue-3 transcription (a node every sample, one solve per integer delay, "
                f"virtual machine) {old['seconds'] / casadi['seconds']:.2f}x.",
                "",
            ]
    else:
        lines += [f"## Hot Rod", "", f"Skipped: {HOTROD} not found (the shared data lives outside the repository).", ""]
        print(f"bench_fit: {HOTROD} not found; skipping the Hot Rod rows", file=sys.stderr)

    # generated problems
    problems, source = _generated_problems(count, args.quick)
    lines += ["## Generated SOPDT problems (known truth)", "",
              f"Source: {source}.  Errors: relative % for gain and time constants, samples for the dead time, "
              "°F for the ambient (estimate minus truth; tau1 >= tau2 on both sides).", ""]
    for name, log, truth, description in problems:
        log_progress(name)
        rows, start, start_note = run_methods(log, truth, repeats=repeats, nm_repeats=1)
        casadi = next((r for r in rows if r["method"].startswith("CasADi")), None)
        t = _ordered(truth)
        lines += [f"### {name}: {description}", "",
                  f"{log.n} samples at {log.sample_period:g} s; truth " + ", ".join(f"{k} {v:.4g}" for k, v in t.items())
                  + f"; start: {start_note}.", ""]
        lines += _method_table(rows, truth, casadi and casadi["seconds"])
        lines.append("")

    # scaling
    log_progress("scaling " + ", ".join(str(n) for n in lengths))
    scale = scaling_table(lengths, repeats=repeats)
    lines += ["## Cost against record length N (CasADi fit; least_squares alongside)", "",
              f"Problems: {scale[0]['source']}.  'first call' is the whole fit(log) in a process that has not "
              "built the NLP for that length yet (build included); 'warm' is the median of later calls "
              f"(not repeated at N >= 100,000: one call takes minutes).  Exponent: log(t2/t1)/log(N2/N1) of the "
              "IPOPT time against the previous row (1 = linear).", "",
              "| N | first call s | warm s | IPOPT s | IPOPT s / iteration | iterations | exponent | success | MSE | "
              "dead time err (samples) | least_squares s |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    previous = None
    for r in scale:
        exponent = (math.log(r["ipopt"] / previous["ipopt"]) / math.log(r["n"] / previous["n"])) if previous else None
        lines.append(f"| {r['n']:,} | {r['cold']:.3f} | {_f(r['warm'], '.3f')} | {r['ipopt']:.3f} | "
                     f"{r['ipopt'] / max(r['iterations'], 1):.4f} | {r['iterations']} | {_f(exponent, '.2f')} | "
                     f"{'yes' if r['success'] else 'NO'} | {r['mse']:.4f} | {r['dead_err']:+.3f} | "
                     f"{r['ls']:.3f}{'' if r['ls_ok'] else ' (failed)'} |")
        previous = r
    lines.append("")

    # transcriptions at one long record
    long_n = 20_000 if args.quick else 100_000
    log_progress(f"transcriptions at N = {long_n}")
    lines += [f"## The transcriptions side by side at N = {long_n:,} (issue 13)", "",
              f"`problems.sopdt.sopdt_problem_of_length({long_n})`, every fit from the same ARX/SRIVC start, each "
              "in its own process: the fit's CPU seconds and the process's peak memory (VmHWM).", "",
              "| transcription | node spacing | delay window | solves | iterations | fit CPU s | peak MB | dead time | MSE |",
              "|---|---|---|---|---|---|---|---|---|"]
    for row in transcription_table(long_n):
        r = row["result"]
        if r is None:
            lines.append(f"| {row['label']} | FAILED: {row['error']} | | | | | | | |")
            continue
        lines.append(f"| {row['label']} | {r['spacing']} | {r['window']} | {r['solves']} | {r['iterations']} | "
                     f"{r['cpu']:.1f} | {r['peak_mb']:.0f} | {r['dead_time']:.6f} | {r['mse']:.8f} |")
    lines.append("")

    # CLI
    if HOTROD.is_file():
        log_progress("CLI")
        lines += ["## Whole command, interpreter start included", "",
                  "As a subprocess, with a bytecode cache (one untimed run fills it), the fit's kernels compiled "
                  "(the cache filled by the rows above, or once by `HOTROD_FIT_KERNELS=now`).  `--ic auto` (the "
                  "default) solves a second, free-initial-state fit only when the steady fit's prediction of its F "
                  "statistic reaches FREE_FIT_SCREEN_F (not on the Hot Rod: F 0.59); `--ic steady` makes one fit; "
                  "`hotrod demo` runs in an empty folder each time (it writes its report there).", ""]
        floor = process_wall([sys.executable, "-c", "import numpy, casadi"], repeats)
        lines.append(f"- the floor, `python -c \"import numpy, casadi\"` (the interpreter and the two packages "
                     f"every fit needs; issue 13 counted 0.12 s for their imports): median {floor['median']:.3f} s "
                     "of " + ", ".join(f"{s:.3f}" for s in floor["all"]) + ".")
        for arguments, target, fresh in CLI_TARGETS:
            cli = cli_wall(arguments, repeats, fresh)
            verdict = (("met" if cli["median"] <= target else "NOT met") if cli["status"] == 0
                       else f"FAILED (exit {cli['status']}: {cli['stderr']})")
            lines.append(f"- `{cli['command']}`: median {cli['median']:.3f} s of "
                         + ", ".join(f"{s:.3f}" for s in cli["all"]) + f" (issue-13 target <= {target:g} s): {verdict}.")
        lines.append("")

    lines += [f"Benchmark wall time {(_clock.perf_counter() - began):.0f} s.", ""]
    text = "\n".join(lines).replace("@MACHINE@", _machine())
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
