"""Scaling of the whole ``hotrod fit`` command with the record length (issue 13, "Scaling").

Run from the repository root::

    python -m benchmarks.bench_scale            # Hot Rod + N = 10 000, 86 400, 1 000 000; writes results/scale.md
    python -m benchmarks.bench_scale --quick    # Hot Rod + N = 2 000, 10 000 (smoke run, a minute)
    python -m benchmarks.bench_scale --sizes 10000 86400 --timeout 600 --output /tmp/scale.md

For each record, in ONE run so the ratios are side by side on the same (shared) machine:

* **whole process**: ``python -m hotrod_nlp.cli fit LOG --json`` as a child process, its wall
  time, CPU time (user + system, from ``os.wait4``) and peak resident memory (the child's own
  ``VmHWM``, polled from ``/proc``), interpreter start and imports included -- what a user waits for;
* **ratio** of that wall time to the Hot Rod's (N = 1318) in the same run.  Targets (issue 13):
  N = 86 400 at most 6x the N = 1318 time, and N = 10^6 finishing with peak memory at most 2 GB.
  The verdict on the first is the median ratio of ``--ratio-pairs`` (5) pairs of runs made one
  after the other (Hot Rod, then N = 86 400, alternating), each pair's ratio taken within the pair;
* **load + checks**: ``read_log`` and ``check_log`` alone in a child (how much of the whole is
  reading the file);
* **least_squares baseline**: :func:`benchmarks.baselines.fit_least_squares_exact` on the same
  data in a child, started from the automated ARX's ``continuous_start()`` as in
  ``benchmarks/bench_fit.py`` (the ARX search is timed apart: it is not the baseline's cost);
* **accuracy** of the fit (and of the baseline) against the generated truth: gain, tau1, tau2
  in %, dead time in seconds (tau1 >= tau2 on both sides).

The generated logs are :func:`problems.sopdt.sopdt_problem_of_length` (the Hot Rod plant: gain
3.78, tau1 169.5 s, tau2 45 s, dead time 20.3 s, whole-degree PV, noise 0.2 °F, a reversal
staircase with 700 s holds) written as Hot-Rod-like text by
:func:`problems.sopdt.write_hotrod_text` into a temporary folder that is removed afterwards
(never into the repository).  Every child has a time limit (``--timeout``, 900 s) and a memory
limit (``--max-rss-gb``, 8 GB, polled from ``/proc``, so that a blow-up does not take the shared
machine down); a child stopped by either is recorded as such, not as a result.  Children run
with single-threaded BLAS (``OPENBLAS_NUM_THREADS=1``), as the other benchmarks.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time as _clock
from dataclasses import dataclass, field
from pathlib import Path

from benchmarks.machine import machine_line

__all__ = ["main", "run_child", "ChildRun", "SIZES", "QUICK_SIZES"]

REPO = Path(__file__).resolve().parents[1]
HOTROD = Path(os.environ.get("HOTROD_SHARED", REPO.parent / "shared")) / "hotrod" / "Hotrod.txt"
RESULTS = REPO / "benchmarks" / "results" / "scale.md"
#: Generated record lengths of the full run (samples at 1 s): a few hours, a day, eleven days.
SIZES = (10_000, 86_400, 1_000_000)
#: ``--quick``: small records only (the table's layout and every column, in a minute).
QUICK_SIZES = (2_000, 10_000)
#: Default limit of every child, seconds (issue 13: give each N a timeout; record it as such).
TIMEOUT = 900.0
#: Default memory limit of every child, GB of resident memory (the machine is shared: 23 GB, no swap).
MAX_RSS_GB = 8.0
#: How often a running child's memory and clock are looked at, seconds.
POLL_SECONDS = 0.05
#: Targets of issue 13: N = 86 400 within this many times the N = 1318 wall time ...
TARGET_RATIO_N = 86_400
TARGET_RATIO = 6.0
#: ... and N = 10^6 finishing within this peak memory (GB).
TARGET_MEMORY_N = 1_000_000
TARGET_MEMORY_GB = 2.0
#: Interleaved pairs of whole ``hotrod fit`` runs (Hot Rod, then N = 86 400) behind the ratio's verdict:
#: on a shared machine one run of each can be 2x off; the median of the pairs' ratios is not.
RATIO_PAIRS = 5
#: The environment of every child: single-threaded BLAS, no GUI backend, the repository importable.
CHILD_ENVIRONMENT = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
                         MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join(
                             p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p))


def cached_bytecode_environment(folder) -> dict:
    """:data:`CHILD_ENVIRONMENT` with Python's bytecode cache on, kept in ``folder`` (not in the repository).

    An installed package has its ``.pyc`` files (pip compiles them); a tree run with
    ``PYTHONDONTWRITEBYTECODE=1`` compiles every module of hotrod_nlp from source at each start
    (about 0.1-0.2 s of a ``hotrod fit``).  The timed rows use the cache, as a user's install
    does; one extra Hot Rod row is measured without it.
    """
    env = {k: v for k, v in CHILD_ENVIRONMENT.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(folder)
    return env
PARAMETERS = ("gain", "tau1", "tau2", "dead_time", "ambient")

# read_log + check_log alone, timed inside the child (argv: LOG).
_LOAD_CHILD = r"""
import json, sys, time
from hotrod_nlp.io import read_log
from hotrod_nlp.diagnosis.checks import check_log
t0 = time.perf_counter()
log = read_log(sys.argv[1])
t1 = time.perf_counter()
checks = check_log(log)
t2 = time.perf_counter()
print(json.dumps({"n": log.n, "read_s": t1 - t0, "check_s": t2 - t1, "checks": [c.id for c in checks]}))
"""

#: The baseline's start is the automated ARX of the first this many samples (all of a shorter record): the
#: ARX search's cost grows faster than the record (86 400 samples: 23 s and 1.8 GB on this machine), and
#: only the least_squares optimiser is the baseline's cost; its start only has to be as good as bench_fit's.
ARX_START_SAMPLES = 10_000

# The least_squares + exact ZOH baseline, started as bench_fit starts it (argv: LOG, ARX samples); called
# twice: the first call in a fresh process pays its first-use costs, the second is the warm time bench_fit reports.
_BASELINE_CHILD = r"""
import json, sys, time
from benchmarks import baselines
from hotrod_nlp.ident.arx_search import search_arx
from hotrod_nlp.io import log_from_arrays, read_log
log = read_log(sys.argv[1])
m = min(log.n, int(sys.argv[2]))
head = log if m == log.n else log_from_arrays(log.time[:m], log.cv[:m], log.pv[:m], source=log.source)
t = time.perf_counter()
import scipy.optimize  # fit_least_squares_exact imports it inside: timed apart
import_s = time.perf_counter() - t
t0 = time.perf_counter()
start = search_arx(head).best.continuous_start()
t1 = time.perf_counter()
fit = baselines.fit_least_squares_exact(log.time, log.cv, log.pv, start)
t2 = time.perf_counter()
fit = baselines.fit_least_squares_exact(log.time, log.cv, log.pv, start)
t3 = time.perf_counter()
print(json.dumps({"import_s": import_s, "arx_samples": m, "arx_s": t1 - t0, "ls_first_s": t2 - t1, "ls_s": t3 - t2,
                  "params": {k: float(v) for k, v in fit.params.items()},
                  "mse": float(fit.mse), "success": bool(fit.success), "nfev": int(fit.nfev)}))
"""


@dataclass(frozen=True)
class ChildRun:
    """One child process: its clock, CPU, peak memory and how it ended.

    Attributes
    ----------
    wall, cpu : float
        Seconds from start to exit (or to the stop), and user + system CPU seconds of the child.
    rss_mb : float
        Peak resident memory of the child, MB: its ``VmHWM`` polled every :data:`POLL_SECONDS` (else ``ru_maxrss``).
    status : int or None
        Exit status; None when the child was stopped.
    stopped : str or None
        ``"timeout"`` or ``"memory"`` when it was stopped, else None.
    stdout, stderr : str
        What it wrote.
    """

    wall: float
    cpu: float
    rss_mb: float
    status: int | None
    stopped: str | None
    stdout: str = ""
    stderr: str = field(default="", repr=False)

    @property
    def ok(self) -> bool:
        return self.stopped is None and self.status == 0

    def json(self):
        """The child's stdout as JSON, or None when it wrote none (failed, stopped)."""
        try:
            return json.loads(self.stdout)
        except ValueError:
            return None

    def summary(self) -> str:
        end = f"stopped ({self.stopped})" if self.stopped else f"exit {self.status}"
        return f"{self.wall:.2f} s wall, {self.cpu:.2f} s CPU, {self.rss_mb:.0f} MB peak, {end}"

    def to_dict(self) -> dict:
        return {"wall": self.wall, "cpu": self.cpu, "rss_mb": self.rss_mb, "status": self.status,
                "stopped": self.stopped}


def _memory_mb(pid) -> tuple:
    """(resident, peak resident) memory of a running process, MB, from /proc (0 where it does not say).

    The peak (``VmHWM``) is the process's own since its ``exec``; ``ru_maxrss`` from ``wait4`` is not:
    it starts from the parent's resident size at the fork, which is why this process keeps small.
    """
    rss = peak = 0.0
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                rss = float(line.split()[1]) / 1024.0
            elif line.startswith("VmHWM:"):
                peak = float(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return rss, peak


def run_child(argv, *, timeout=TIMEOUT, max_rss_gb=MAX_RSS_GB, cwd=REPO, env=None) -> ChildRun:
    """Run ``argv`` to its end, or stop it at ``timeout`` seconds or ``max_rss_gb`` of resident memory.

    The child's own resource use comes from ``os.wait4`` (not RUSAGE_CHILDREN, which keeps the
    largest child so far); stdout and stderr go to temporary files, so a large output cannot block it.
    """
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        began = _clock.perf_counter()
        child = subprocess.Popen(argv, stdout=out, stderr=err, env=CHILD_ENVIRONMENT if env is None else env,
                                 cwd=cwd)
        stopped, polled, peak = None, 0.0, 0.0
        while True:
            pid, status, usage = os.wait4(child.pid, os.WNOHANG)
            if pid:
                break
            rss, hwm = _memory_mb(child.pid)
            polled, peak = max(polled, rss), max(peak, hwm)
            if _clock.perf_counter() - began > timeout:
                stopped = "timeout"
            elif polled > 1024.0 * max_rss_gb:
                stopped = "memory"
            if stopped:
                child.kill()
                pid, status, usage = os.wait4(child.pid, 0)
                break
            _clock.sleep(POLL_SECONDS)
        wall = _clock.perf_counter() - began
        child.returncode = os.waitstatus_to_exitcode(status)  # reaped here: keep Popen from waiting again
        out.seek(0)
        err.seek(0)
        # the polled peak where there is one (it misses at most the last poll interval); else ru_maxrss,
        # which is at least this process's own size at the fork (see _memory_mb)
        rss = max(peak, polled) if peak > 0 else usage.ru_maxrss / 1024.0
        return ChildRun(wall=wall, cpu=usage.ru_utime + usage.ru_stime, rss_mb=rss,
                        status=None if stopped else child.returncode, stopped=stopped,
                        stdout=out.read().decode("utf-8", "replace"), stderr=err.read().decode("utf-8", "replace"))


def _ordered(params):
    """The parameters with tau1 >= tau2 (the two lags are interchangeable in the model)."""
    p = {k: float(params[k]) for k in PARAMETERS if k in params}
    if "tau2" in p and p["tau2"] > p["tau1"]:
        p["tau1"], p["tau2"] = p["tau2"], p["tau1"]
    return p


def _errors(params, truth):
    """Estimate minus truth: % for gain, tau1, tau2; seconds for the dead time."""
    if not params or not truth:
        return None
    p, t = _ordered(params), _ordered(truth)
    return {"gain": 100.0 * (p["gain"] / t["gain"] - 1.0), "tau1": 100.0 * (p["tau1"] / t["tau1"] - 1.0),
            "tau2": 100.0 * (p["tau2"] / t["tau2"] - 1.0), "dead_time": p["dead_time"] - t["dead_time"]}


# Writes one generated log (argv: N, path) and prints its truth: run in a child, so that this process
# stays small (a child's ru_maxrss starts from its parent's resident size at the fork).
_WRITE_CHILD = r"""
import json, sys
from problems.sopdt import sopdt_problem_of_length, write_hotrod_text
problem = sopdt_problem_of_length(int(sys.argv[1]))
write_hotrod_text(sys.argv[2], problem)
print(json.dumps({k: problem.truth[k] for k in ("gain", "tau1", "tau2", "dead_time", "ambient")}))
"""


def _records(sizes, folder):
    """(label, path, n, truth or None) of the Hot Rod (when present) and of each generated length."""
    records = []
    if HOTROD.is_file():
        records.append(("Hot Rod", HOTROD, 1318, None))
    for n in sizes:
        path = Path(folder) / f"sopdt_n{n}.txt"
        done = run_child([sys.executable, "-c", _WRITE_CHILD, str(int(n)), str(path)], timeout=TIMEOUT)
        if not done.ok:
            raise RuntimeError(f"could not write the N = {n} log: {done.summary()}: {done.stderr[-400:]}")
        records.append((f"generated N = {n:,}", path, int(n), done.json()))
    return records


def measure(record, *, timeout, max_rss_gb, env=None, baseline=True, progress=print) -> dict:
    """Every measurement of one record (a row of the tables); ``env``: the children's environment."""
    label, path, n, truth = record
    python = sys.executable
    row = {"label": label, "n": n, "truth": truth, "path": str(path)}
    progress(f"{label}: hotrod fit")
    fit = run_child([python, "-m", "hotrod_nlp.cli", "fit", str(path), "--json"], timeout=timeout,
                    max_rss_gb=max_rss_gb, env=env)
    row["fit"] = fit
    out = fit.json() if fit.stopped is None else None
    row["fit_json"] = out
    row["fit_errors"] = _errors(out.get("params"), truth) if out and truth else None
    progress(f"{label}: {fit.summary()}; load + checks")
    row["load"] = run_child([python, "-c", _LOAD_CHILD, str(path)], timeout=timeout, max_rss_gb=max_rss_gb, env=env)
    if baseline:
        progress(f"{label}: least_squares baseline")
        ls = run_child([python, "-c", _BASELINE_CHILD, str(path), str(ARX_START_SAMPLES)], timeout=timeout,
                       max_rss_gb=max_rss_gb, env=env)
        row["baseline"] = ls
        out_ls = ls.json() if ls.ok else None
        row["baseline_json"] = out_ls
        row["baseline_errors"] = _errors(out_ls["params"], truth) if out_ls and truth else None
    return row


# ----------------------------------------------------------------------------- the report


def _f(x, fmt):
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def _outcome(run: ChildRun, limit_s, limit_gb) -> str:
    if run.stopped == "timeout":
        return f"TIMEOUT (stopped at {limit_s:g} s)"
    if run.stopped == "memory":
        return f"MEMORY (stopped above {limit_gb:g} GB)"
    if run.status != 0:
        tail = (run.stderr.strip().splitlines() or [""])[-1]
        return f"exit {run.status}: {tail[:120]}"
    return "ok"


def _fit_cell(row):
    """(solver success, MSE, solver seconds and iterations, shooting nodes) from the fit's JSON."""
    out = row["fit_json"]
    if not out:
        return "—", "—", "—", "—"
    solver = out.get("solver", {})
    success = "yes" if solver.get("success") else f"NO ({solver.get('status')})"
    seconds = solver.get("seconds")
    ipopt = f"{seconds:.2f} ({solver.get('iterations')} it.)" if isinstance(seconds, (int, float)) else "—"
    nodes = (out.get("transcription") or {}).get("nodes")
    return success, _f(out.get("mse"), ".4f"), ipopt, "—" if nodes is None else f"{nodes:,}"


def _whole_table(rows, base, limit_s, limit_gb):
    lines = ["| record | N | wall s | CPU s | peak RSS MB | wall / Hot Rod | CPU / Hot Rod | outcome | "
             "solver success | MSE | solver s (iterations) | shooting nodes | read_log s | check_log s | "
             "load + checks peak MB |",
             "|---|---:|---:|---:|---:|---:|---:|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        fit, load = r["fit"], r["load"]
        ratio = fit.wall / base.wall if base is not None and base.ok and fit.ok else None
        cpu_ratio = fit.cpu / base.cpu if base is not None and base.ok and fit.ok else None
        success, mse, ipopt, nodes = _fit_cell(r)
        lj = load.json() if load.ok else None
        lines.append(f"| {r['label']} | {r['n']:,} | {fit.wall:.2f} | {fit.cpu:.2f} | {fit.rss_mb:.0f} | "
                     f"{_f(ratio, '.2f')} | {_f(cpu_ratio, '.2f')} | {_outcome(fit, limit_s, limit_gb)} | "
                     f"{success} | {mse} | {ipopt} | {nodes} | {_f(lj and lj['read_s'], '.3f')} | "
                     f"{_f(lj and lj['check_s'], '.3f')} | {load.rss_mb:.0f} |")
    return lines


def _baseline_table(rows, limit_s, limit_gb):
    lines = ["| record | N | hotrod fit wall s | least_squares s (warm) | least_squares s (first call) | "
             "import scipy.optimize s | ARX start s | baseline child wall s | hotrod fit / least_squares (warm) | "
             "baseline MSE | fit MSE | baseline outcome |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        ls = r.get("baseline")
        if ls is None:
            continue
        lj, fit = r["baseline_json"], r["fit"]
        ratio = fit.wall / lj["ls_s"] if lj and fit.ok and lj["ls_s"] > 0 else None
        out = r["fit_json"] or {}
        lines.append(f"| {r['label']} | {r['n']:,} | {_f(fit.wall if fit.ok else None, '.2f')} | "
                     f"{_f(lj and lj['ls_s'], '.3f')} | {_f(lj and lj['ls_first_s'], '.3f')} | "
                     f"{_f(lj and lj['import_s'], '.2f')} | {_f(lj and lj['arx_s'], '.2f')} | {ls.wall:.2f} | "
                     f"{_f(ratio, '.1f')} | {_f(lj and lj['mse'], '.4f')} | {_f(out.get('mse'), '.4f')} | "
                     f"{_outcome(ls, limit_s, limit_gb)} |")
    return lines


def _accuracy_table(rows):
    lines = ["| record | method | gain % | tau1 % | tau2 % | dead time s | gain | tau1 | tau2 | dead time |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        if not r["truth"]:
            continue
        t = _ordered(r["truth"])
        lines.append(f"| {r['label']} | truth | | | | | {t['gain']:.4g} | {t['tau1']:.4g} | {t['tau2']:.4g} | "
                     f"{t['dead_time']:.4g} |")
        fit_params = (r["fit_json"] or {}).get("params")
        base_params = (r.get("baseline_json") or {}).get("params")
        for method, params, errors in (("hotrod fit", fit_params, r["fit_errors"]),
                                       ("least_squares", base_params, r.get("baseline_errors"))):
            if not params or not errors:
                lines.append(f"| {r['label']} | {method} | — | — | — | — | — | — | — | — |")
                continue
            p = _ordered(params)
            lines.append(f"| {r['label']} | {method} | {errors['gain']:+.3f} | {errors['tau1']:+.3f} | "
                         f"{errors['tau2']:+.3f} | {errors['dead_time']:+.3f} | {p['gain']:.4g} | {p['tau1']:.4g} | "
                         f"{p['tau2']:.4g} | {p['dead_time']:.4g} |")
    return lines


def _pair_ratios(pairs, measure: str = "wall") -> list:
    """The ratio N = 86 400 / Hot Rod of ``measure`` ("wall" or "cpu") of each pair whose two runs finished."""
    return [getattr(day, measure) / getattr(hot, measure) for hot, day in pairs if hot.ok and day.ok]


def _median(values):
    """The median of ``values``, None for none."""
    return statistics.median(values) if values else None


def _pairs_table(pairs) -> list:
    lines = ["| pair | Hot Rod wall s | Hot Rod CPU s | N = 86,400 wall s | N = 86,400 CPU s | wall ratio | CPU ratio |",
             "|---:|---:|---:|---:|---:|---:|---:|"]
    for k, (hot, day) in enumerate(pairs, start=1):
        ok = hot.ok and day.ok
        lines.append(f"| {k} | {hot.wall:.2f} | {hot.cpu:.2f} | {day.wall:.2f} | {day.cpu:.2f} | "
                     f"{_f(day.wall / hot.wall if ok else None, '.2f')} | {_f(day.cpu / hot.cpu if ok else None, '.2f')} |")
    walls, cpus = _pair_ratios(pairs), _pair_ratios(pairs, "cpu")
    lines.append(f"| median | {_f(_median([h.wall for h, _ in pairs]), '.2f')} | {_f(_median([h.cpu for h, _ in pairs]), '.2f')} | "
                 f"{_f(_median([d.wall for _, d in pairs]), '.2f')} | {_f(_median([d.cpu for _, d in pairs]), '.2f')} | "
                 f"{_f(_median(walls), '.2f')} | {_f(_median(cpus), '.2f')} |")
    return lines


def _verdicts(rows, base, pairs=()):
    lines = []
    by_n = {r["n"]: r for r in rows if r["truth"]}
    day = by_n.get(TARGET_RATIO_N)
    ratios = _pair_ratios(pairs)
    if ratios:
        ratio = _median(ratios)
        lines.append(f"- N = {TARGET_RATIO_N:,} takes {ratio:.2f}x the N = 1318 wall time, the median of "
                     f"{len(ratios)} interleaved pairs ({min(ratios):.2f}-{max(ratios):.2f}x; target <= "
                     f"{TARGET_RATIO:g}x): {'met' if ratio <= TARGET_RATIO else 'NOT met'}.")
    elif day is not None and base is not None:
        if base.ok and day["fit"].ok:
            ratio = day["fit"].wall / base.wall
            lines.append(f"- N = {TARGET_RATIO_N:,} takes {ratio:.2f}x the N = 1318 wall time (target <= "
                         f"{TARGET_RATIO:g}x): {'met' if ratio <= TARGET_RATIO else 'NOT met'}.")
        else:
            lines.append(f"- N = {TARGET_RATIO_N:,}: no ratio (the fit did not finish: "
                         f"{day['fit'].summary()}): NOT met.")
    big = by_n.get(TARGET_MEMORY_N)
    if big is not None:
        fit = big["fit"]
        gb = fit.rss_mb / 1024.0
        done = fit.ok
        lines.append(f"- N = {TARGET_MEMORY_N:,}: {'finished' if done else 'did not finish'} ({fit.summary()}), "
                     f"peak {gb:.2f} GB (target: finishes within {TARGET_MEMORY_GB:g} GB): "
                     f"{'met' if done and gb <= TARGET_MEMORY_GB else 'NOT met'}.")
    return lines


def _git(*args) -> str:
    try:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def _code_state() -> tuple:
    """(short HEAD, number of hotrod_nlp/ files changed in the working tree)."""
    head = _git("rev-parse", "--short", "HEAD") or "unknown"
    dirty = _git("status", "--porcelain", "--untracked-files=no", "--", "hotrod_nlp")
    return head, len(dirty.splitlines()) if dirty else 0


def _commit_line(start: tuple, end: tuple) -> str:
    """Which code the children ran: the commit at the start and at the end of the run."""
    def state(head, changed):
        return (f"`{head}` with uncommitted changes in {changed} file(s) of hotrod_nlp/" if changed
                else f"`{head}` (hotrod_nlp/ clean)")
    if start == end:
        return f"Code measured: commit {state(*start)}, the same at the start and at the end of the run."
    return (f"Code measured: commit {state(*start)} at the start and {state(*end)} at the end of the run (each "
            "child ran the tree as it was when it started).")


def _load_average() -> str:
    return ", ".join(f"{x:.2f}" for x in os.getloadavg())


def report(rows, *, command, load_start, limit_s, limit_gb, elapsed, code_start=None, pairs=()) -> str:
    """The markdown of ``results/scale.md``."""
    base = next((r["fit"] for r in rows if r["n"] == 1318 and r["truth"] is None), None)
    lines = ["# Scaling: the whole `hotrod fit` against the record length (`benchmarks/bench_scale.py`)", "",
             f"Made by `{command}` on {_dt.date.today().isoformat()} ({_dt.datetime.now(_dt.timezone.utc):%H:%M} "
             "UTC), every record in this one run, side by side.", "",
             f"Machine: {machine_line()}; load average {load_start} at the start and {_load_average()} at the end "
             "(2 cores shared with other jobs: times are noisy, the ratios measured side by side are what to read).",
             "", _commit_line(code_start or _code_state(), _code_state()), "",
             "Records: the real Hot Rod log (`../shared/hotrod/Hotrod.txt`, N = 1318 at 1 s) and "
             "`problems.sopdt.sopdt_problem_of_length(N)` written as Hot-Rod-like text into a temporary folder "
             "(the Hot Rod plant: gain 3.78 °F/%, tau1 169.5 s, tau2 45 s, dead time 20.3 s, whole-degree PV, "
             "noise 0.2 °F; a reversal staircase with 700 s holds, cycled).  Every child process had a limit of "
             f"{limit_s:g} s and {limit_gb:g} GB of resident memory; a child stopped by one is marked TIMEOUT or "
             "MEMORY, never given as a result.", "",
             "Targets (issue 13): whole-process `hotrod fit` on N = 86 400 within 6x its time on N = 1318; "
             "N = 10^6 finishes with peak memory <= 2 GB.", ""]
    lines += _verdicts(rows, base, pairs) + [""]
    if pairs:
        lines += ["## The ratio, from interleaved pairs", "",
                  "Whole `python -m hotrod_nlp.cli fit LOG --json` children, the Hot Rod and then the generated "
                  f"N = {TARGET_RATIO_N:,} log, pair after pair after the tables' runs below (bytecode cache on); each "
                  "pair's ratio is taken within the pair, so a slow minute of the shared machine moves both of "
                  "its runs.", ""]
        lines += _pairs_table(pairs) + [""]
    lines += ["## Whole process: `python -m hotrod_nlp.cli fit LOG --json`", "",
              "Wall and CPU (user + system) of the child, interpreter start and imports included; peak RSS is the "
              "child's own high-water mark (`VmHWM` polled from /proc every 0.05 s; `ru_maxrss` would include this "
              "process's size at the fork).  'solver s' and 'shooting nodes' are the fit's own JSON "
              "(`solver.seconds`, `transcription.nodes`).  `read_log` / `check_log`: the same file read and "
              "checked alone in another child (their share of the whole).  Python's bytecode cache is on (in a "
              "temporary folder, filled by one untimed Hot Rod run first), as in an installed package; the last "
              "row is the Hot Rod again "
              "without it (`PYTHONDONTWRITEBYTECODE=1`, as the development environment runs: every module of "
              "hotrod_nlp compiled from source at start-up).", ""]
    lines += _whole_table(rows, base, limit_s, limit_gb) + [""]
    lines += ["## Beside the `least_squares` + exact ZOH baseline", "",
              "`benchmarks.baselines.fit_least_squares_exact(time, cv, pv, start)` on the same data in its own "
              "child, started from `search_arx(log).best.continuous_start()` as `benchmarks/bench_fit.py` starts "
              f"it (on the first {ARX_START_SAMPLES:,} samples of a longer record: the ARX search grows faster than "
              "the record, and only the optimiser is the baseline's cost); 'least_squares s' times the optimiser "
              "alone, warm (its second call in the child, as bench_fit's medians) and first call (its first-use "
              "costs included; importing scipy.optimize is timed apart), 'ARX start s' the start, 'baseline child "
              "wall s' the whole child (interpreter, reading, ARX, two fits).  The ratio compares the whole "
              "`hotrod fit` process with the warm optimiser alone: the issue's 'least_squares + exact ZOH' "
              "reference.", ""]
    lines += _baseline_table(rows, limit_s, limit_gb) + [""]
    lines += ["## Accuracy against the generated truth", "",
              "Estimate minus truth: % for gain and the time constants, seconds for the dead time (tau1 >= tau2 "
              "on both sides).  The noise (0.2 °F) and the whole-degree rounding set how close either can get.", ""]
    lines += _accuracy_table(rows) + [""]
    lines += [f"Benchmark wall time {elapsed:.0f} s.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_scale", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="Hot Rod + N = 2 000 and 10 000 only")
    parser.add_argument("--sizes", type=int, nargs="+", default=None, help="generated record lengths")
    parser.add_argument("--timeout", type=float, default=TIMEOUT, help="seconds per child (default 900)")
    parser.add_argument("--max-rss-gb", type=float, default=MAX_RSS_GB, help="memory limit per child (default 8)")
    parser.add_argument("--no-baseline", action="store_true", help="skip the least_squares baseline")
    parser.add_argument("--ratio-pairs", type=int, default=RATIO_PAIRS,
                        help=f"interleaved Hot Rod / N = {TARGET_RATIO_N:,} pairs behind the ratio (default {RATIO_PAIRS}; 0: none)")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    sizes = args.sizes or (QUICK_SIZES if args.quick else SIZES)
    command = "python -m benchmarks.bench_scale" + (" " + " ".join(argv if argv is not None else sys.argv[1:])
                                                    if (argv if argv is not None else sys.argv[1:]) else "")
    load_start = _load_average()
    code_start = _code_state()
    began = _clock.perf_counter()

    def progress(text):
        print(f"[bench_scale {(_clock.perf_counter() - began):7.1f} s] {text}", file=sys.stderr, flush=True)

    if not HOTROD.is_file():
        print(f"bench_scale: {HOTROD} not found; no N = 1318 row, so no ratios", file=sys.stderr)
    rows = []
    with tempfile.TemporaryDirectory(prefix="hotrod_scale_") as folder:
        progress("writing the generated logs")
        records = _records(sizes, folder)
        env = cached_bytecode_environment(Path(folder) / "pycache")
        if HOTROD.is_file():
            progress("warm-up (fills the bytecode cache; not timed)")
            run_child([sys.executable, "-m", "hotrod_nlp.cli", "fit", str(HOTROD), "--json"], timeout=args.timeout,
                      max_rss_gb=args.max_rss_gb, env=env)
        for record in records:
            rows.append(measure(record, timeout=args.timeout, max_rss_gb=args.max_rss_gb, env=env,
                                baseline=not args.no_baseline, progress=progress))
        pairs = []
        day = next((r for r in records if r[2] == TARGET_RATIO_N and r[3] is not None), None)
        if HOTROD.is_file() and day is not None:
            for k in range(args.ratio_pairs):
                progress(f"ratio pair {k + 1} of {args.ratio_pairs}")
                pairs.append(tuple(run_child([sys.executable, "-m", "hotrod_nlp.cli", "fit", str(path), "--json"],
                                             timeout=args.timeout, max_rss_gb=args.max_rss_gb, env=env)
                                   for path in (HOTROD, day[1])))
        if HOTROD.is_file():
            label, path, n, truth = records[0]
            uncached = dict(CHILD_ENVIRONMENT, PYTHONDONTWRITEBYTECODE="1")
            uncached.pop("PYTHONPYCACHEPREFIX", None)
            rows.append(measure((f"{label}, no bytecode cache", path, n, truth), timeout=args.timeout,
                                max_rss_gb=args.max_rss_gb, env=uncached, baseline=False, progress=progress))
    text = report(rows, command=command, load_start=load_start, limit_s=args.timeout, limit_gb=args.max_rss_gb,
                  elapsed=_clock.perf_counter() - began, code_start=code_start, pairs=pairs)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text, encoding="utf-8")
    progress(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
