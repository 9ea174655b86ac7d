"""Benchmark the plant-wide batch: loops per second against the number of Dask workers (issue 8 item 5).

Run from the repository root::

    python -m benchmarks.bench_batch            # full run, writes benchmarks/results/batch.md
    python -m benchmarks.bench_batch --quick    # 3 loops, no diagnosis, no file written (smoke run)

One process runs the same generated batch on a ``LocalCluster`` of 1 and of 2
single-threaded worker processes, side by side (each into a fresh output folder,
so nothing is skipped), first without and then with the diagnosis.  The loops are
virtual-plant logs (``problems.hidden``), one per hidden cause, all of the same
length so that each worker builds the SOPDT NLP once and re-solves it (the
``nlp_built`` column counts the builds).  The rate is loops per second of wall
time of :func:`hotrod_nlp.workflows.batch.run_batch` including the cluster's start-up;
the per-loop cost is each loop's own ``seconds`` (in its worker).

The 5,000-loop estimate is computed from the measured per-loop cost; its
assumptions are printed with it.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import statistics
import sys
import tempfile
import time as _clock
from pathlib import Path

__all__ = ["main"]

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "batch.md"
CAUSES = ("none", "backlash", "saturation", "ambient_drift", "nonlinear_loss", "asymmetric_dynamics",
          "extra_lag", "input_nonlinearity")


def _write_log(path, log):
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("time,CO,PV\n")
        for t, c, p in zip(log.time, log.cv, log.pv):
            fh.write(f"{t:.10g},{c:.10g},{p:.10g}\n")


def make_batch(folder: Path, causes, duration: float, sample_period: float, name="plant") -> Path:
    """Write one log per cause (unless already there) and a TOML manifest; returns the manifest's path."""
    from problems.hidden import hidden_problem

    lines = []
    for i, cause in enumerate(causes):
        if not (folder / f"{cause}.csv").exists():
            problem = hidden_problem(cause, i, sample_period=sample_period, duration=duration)
            _write_log(folder / f"{cause}.csv", problem.log)
        lines += ["[[loop]]", f'id = "{cause}"', f'log = "{cause}.csv"', ""]
    manifest = folder / f"{name}.toml"
    manifest.write_text("\n".join(lines), encoding="utf-8")
    return manifest


def _nlp_build_seconds(n: int) -> float:
    """Wall seconds to build one SOPDT shooting NLP of n samples (what a worker pays once per length)."""
    from hotrod_nlp.ident.models import SOPDT
    from hotrod_nlp.ident.shooting import ShootingProblem
    from hotrod_nlp.ident.transcription import DEFAULT_MAX_ITER

    t0 = _clock.perf_counter()
    ShootingProblem(SOPDT, n, max_iter=DEFAULT_MAX_ITER)   # the NLP and its cold solver
    return _clock.perf_counter() - t0


def _run(manifest, out, workers, diagnose):
    from hotrod_nlp.workflows.batch import run_batch

    load = os.getloadavg()[0]
    result = run_batch(manifest, out, workers=workers, diagnose=diagnose)
    per_loop = [d["seconds"] for d in result.results]
    cpu = [d["cpu_seconds"] for d in result.results]
    return {"workers": workers, "diagnose": diagnose, "wall": result.seconds, "rate": result.rate,
            "loops": len(result.computed), "failed": len(result.failed),
            "ok": sum(d["status"] == "ok" for d in result.results),
            "median": statistics.median(per_loop), "mean": statistics.fmean(per_loop), "sum": sum(per_loop),
            "cpu_mean": statistics.fmean(cpu), "cpu_sum": sum(cpu),
            "nlp_built": sum(d["nlp_built"] for d in result.results),
            "workers_seen": len({d["worker"] for d in result.results}), "load_before": load,
            "load_after": os.getloadavg()[0],
            "causes": {d["loop_id"]: (d.get("diagnosis") or {}).get("cause") for d in result.results}}


def _estimate(row, off_row, speedup, n_samples, build_s):
    """Text of the 5,000-loop estimate from measured rows (1 worker; diagnosis on, and off)."""
    loops, cores, efficiency = 5000, 64, 0.9
    per_loop = row["cpu_mean"]
    cpu_h = loops * per_loop / 3600.0
    wall_h = loops * per_loop / (cores * efficiency) / 3600.0
    off_h = loops * off_row["cpu_mean"] / (cores * efficiency) / 3600.0
    lengths = 20
    builds_min = lengths * build_s * cores / 60.0
    return "\n".join([
        f"- measured: {per_loop:.1f} CPU s per loop (mean over the batch, one worker, diagnosis on, "
        f"{n_samples} samples a loop; {row['mean']:.1f} s wall on this shared machine); the CPU time is the "
        f"cost on an unloaded core, which a cluster worker has; measured 2-worker speed-up here "
        f"{speedup:.2f} (depressed by the other jobs on the 2 cores); loops are independent, so the cluster "
        f"is assumed {efficiency:.0%} efficient (stragglers at the end, start-up);",
        f"- {loops} loops = {cpu_h:.1f} core-hours of pipeline; on a cluster of {cores} single-threaded Dask "
        f"workers (e.g. 8 nodes x 8 cores) that is about **{wall_h:.1f} h** wall, or "
        f"{wall_h * cores / 16:.1f} h on 16 workers;",
        f"- NLP builds: {build_s:.2f} s per build; if the historian export has {lengths} distinct record "
        f"lengths, every worker builds each once: {lengths} x {build_s:.2f} s x {cores} workers = "
        f"{builds_min:.1f} worker-minutes in all, {builds_min / 60.0 / cpu_h:.1%} of the total (the diagnosis "
        "builds its extended models' NLPs the same way, once per model and length per worker);",
        "- assumptions: loops like these (1 h records, 1 800 samples at 2 s, one hidden effect each); the cost "
        "grows about linearly with the record length and with how many candidate extensions the diagnosis "
        "fits (a loop whose SOPDT already fits stops early); Dask's scheduling overhead (~1 ms a task) and "
        "the result traffic (~20 kB JSON a loop) are negligible against seconds per loop; logs on a shared "
        "file system; the client writes the 5,000 result files (one atomic write each).",
        f"- without the diagnosis (identification and tuning only, {off_row['cpu_mean']:.1f} CPU s a loop) "
        f"the audit takes about {off_h:.2f} h on {cores} workers.",
    ])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="3 loops, no diagnosis, nothing written")
    parser.add_argument("--duration", type=float, default=3600.0, help="record length in seconds (default 3600)")
    parser.add_argument("--sample-period", type=float, default=2.0, help="sample period in seconds (default 2)")
    parser.add_argument("--diagnose-loops", type=int, default=4,
                        help="loops in the diagnosis-on runs (the first causes; default 4: the diagnosis costs "
                             "10-50 s a loop)")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    causes = CAUSES[:3] if args.quick else CAUSES
    modes = (False,) if args.quick else (False, True)
    n_samples = int(round(args.duration / args.sample_period))
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
        tmp = Path(tmp)
        manifests = {False: make_batch(tmp, causes, args.duration, args.sample_period),
                     True: make_batch(tmp, causes[:args.diagnose_loops], args.duration, args.sample_period, "diag")}
        build_s = _nlp_build_seconds(n_samples)
        for diagnose in modes:
            for workers in (1, 2):
                row = _run(manifests[diagnose], tmp / f"out-{workers}-{diagnose}", workers, diagnose)
                rows.append(row)
                print(f"workers {workers}, diagnose {'on' if diagnose else 'off'}: {row['loops']} loops in "
                      f"{row['wall']:.1f} s = {row['rate']:.3f} loops/s; per loop median {row['median']:.1f} s, "
                      f"CPU mean {row['cpu_mean']:.1f} s; "
                      f"NLP builds {row['nlp_built']}; load {row['load_before']:.1f}->{row['load_after']:.1f}",
                      file=sys.stderr, flush=True)
    table = ["| diagnosis | workers | loops | wall s | loops/s | speed-up | per-loop wall s (median / mean) | "
             "per-loop CPU s (mean) | NLP builds | load avg (before -> after) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    speedups = {}
    for row in rows:
        base = next(r for r in rows if r["diagnose"] == row["diagnose"] and r["workers"] == 1)
        speedup = row["rate"] / base["rate"]
        speedups[(row["diagnose"], row["workers"])] = speedup
        table.append(f"| {'on' if row['diagnose'] else 'off'} | {row['workers']} | {row['loops']} | "
                     f"{row['wall']:.1f} | {row['rate']:.3f} | {speedup:.2f} | {row['median']:.1f} / "
                     f"{row['mean']:.1f} | {row['cpu_mean']:.1f} | {row['nlp_built']} | {row['load_before']:.1f} -> {row['load_after']:.1f} |")
    lines = [f"# Batch benchmark ({_dt.date.today().isoformat()})", "",
             "Command: `python -m benchmarks.bench_batch` (from the repository root)" +
             (" --quick" if args.quick else ""), "",
             f"Machine: {platform.platform()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
             "shared with other jobs (load average in the table).", "",
             f"Batch: {len(causes)} virtual-plant loops, one per hidden cause ({', '.join(causes)}; the runs with "
             f"the diagnosis take the first {min(args.diagnose_loops, len(causes))}), "
             f"{args.duration:g} s at {args.sample_period:g} s = {n_samples} samples each; LocalCluster of "
             "single-threaded worker processes; wall time includes the cluster's start-up.", "",
             *table, "",
             f"One SOPDT shooting NLP of {n_samples} samples takes {build_s:.2f} s to build (in this process).", ""]
    if not args.quick:
        on1 = next(r for r in rows if r["diagnose"] and r["workers"] == 1)
        lines += ["Causes named by the diagnosis (2 workers): " + ", ".join(
            f"{k} -> {v}" for k, v in next(r for r in rows if r["diagnose"] and r["workers"] == 2)["causes"].items()),
            "", "## Estimate: a 5,000-loop audit on a cluster", "",
            _estimate(on1, next(r for r in rows if not r["diagnose"] and r["workers"] == 1), speedups[(True, 2)],
                      n_samples, build_s), ""]
    text = "\n".join(lines)
    print(text)
    if not args.quick:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
