"""Loading and checking large logs: ``read_log`` and ``check_log`` from 10^3 to 2 x 10^6 rows (issue 15 item 7).

Usage (from the repository root)::

    git worktree add --detach /tmp/hotrod_io_old <REV-before>   # the old code, once
    python -m benchmarks.bench_io --old-dir /tmp/hotrod_io_old  # writes benchmarks/results/io.md
    python -m benchmarks.bench_io --quick                       # 10^3..10^5 rows, this tree only
    git archive REV hotrod_nlp | tar -x -C DIR                  # or an exported tree (no worktree), then
    python -m benchmarks.bench_io --old-dir DIR --old-rev REV

Each log is a Hot Rod-style TSV (quoted header, CRLF, two decimals, as
``../shared/hotrod/Hotrod.txt``), made of the real log's CV and PV repeated end to end (a
synthetic step response when the real log is absent) with the time running on (the table
gives each file's size; 2 million rows are about 50 MB, the issue's were 35 MB).  Every
measurement runs in a fresh interpreter (``python -c``) with the tree under test first on
``sys.path``, so the old and the new code never share a process, and peak memory is that
process's ``ru_maxrss``.  Times are the child's CPU time (``time.process_time``): on a 2-core
machine shared with other jobs the wall clock measures the load as much as the code.  The old
and new code must read the same data (time, CV, PV and the loader's notes, compared by hash:
"same data") and return the same check ids and texts ("same checks").
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
HOTROD = ROOT.parent / "shared" / "hotrod" / "Hotrod.txt"
RESULTS = ROOT / "benchmarks" / "results" / "io.md"
#: Row counts of the full run; ``--quick`` stops at 10^5.
SIZES = (10 ** 3, 10 ** 4, 10 ** 5, 10 ** 6, 2 * 10 ** 6)
QUICK_SIZES = (10 ** 3, 10 ** 4, 10 ** 5)
#: Measurements per cell (the median is reported) up to REPEAT_MAX_ROWS rows; one above.
REPEATS = 3
REPEAT_MAX_ROWS = 10 ** 6
#: A child that runs longer than this is stopped and reported as such (seconds).
CHILD_TIMEOUT = 900.0
#: The synthetic step response when the real log is absent: Hot Rod-like gain, time constant, step row.
_SYNTHETIC = {"gain": 3.78, "tau": 170.0, "step_row": 86, "rows": 1318, "cv0": 10.0, "cv1": 80.0, "pv0": 114.0}

_CHILD = r"""
import hashlib, json, resource, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
from hotrod_nlp.io import read_log
from hotrod_nlp.diagnosis.checks import check_log
t0 = time.process_time()
log = read_log(sys.argv[2])
t1 = time.process_time()
checks = check_log(log)
t2 = time.process_time()
data = hashlib.sha1(np.concatenate([log.time, log.cv, log.pv]).tobytes() + repr(log.notes).encode()).hexdigest()
print(json.dumps({"n": log.n, "read_s": t1 - t0, "check_s": t2 - t1,
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                  "checks": [[c.id, c.text] for c in checks], "data": data}))
"""


def _pattern():
    """One block of (CV, PV): the real log's, or a synthetic step response."""
    if HOTROD.exists():
        data = np.loadtxt(HOTROD, skiprows=1)
        return data[:, 1], data[:, 2]
    s = _SYNTHETIC
    k = np.arange(s["rows"], dtype=float)
    cv = np.where(k < s["step_row"], s["cv0"], s["cv1"])
    rise = 1.0 - np.exp(-np.maximum(k - s["step_row"], 0.0) / s["tau"])
    return cv, np.round(s["pv0"] + s["gain"] * (s["cv1"] - s["cv0"]) * rise)


def write_log(path: Path, n: int) -> None:
    """A Hot Rod-style TSV log of ``n`` rows at ``path``."""
    cv_block, pv_block = _pattern()
    reps = -(-n // cv_block.size)
    cv, pv = np.tile(cv_block, reps)[:n], np.tile(pv_block, reps)[:n]
    table = np.column_stack((np.arange(n, dtype=float), cv, pv))
    with open(path, "w", newline="") as fh:
        fh.write('"time"\t"CO"\t"PV"\r\n')
        np.savetxt(fh, table, fmt="%.2f", delimiter="\t", newline="\r\n")


def measure(tree: Path, log: Path) -> dict:
    """Load and check ``log`` with the code of ``tree`` in a fresh interpreter."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONPATH=str(tree))
    try:
        done = subprocess.run([sys.executable, "-c", _CHILD, str(tree), str(log)], capture_output=True, text=True,
                              env=env, timeout=CHILD_TIMEOUT, check=False)
    except subprocess.TimeoutExpired:
        return {"error": f"stopped after {CHILD_TIMEOUT:g} s"}
    if done.returncode != 0:
        return {"error": (done.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(done.stdout.strip().splitlines()[-1])


def measure_median(tree: Path, log: Path, repeats: int) -> dict:
    """:func:`measure` ``repeats`` times; the median of each time and the largest RSS."""
    runs = [measure(tree, log) for _ in range(repeats)]
    failed = [r for r in runs if "error" in r]
    if failed:
        return failed[0]
    out = dict(runs[0])
    for key in ("read_s", "check_s"):
        out[key] = float(np.median([r[key] for r in runs]))
    out["rss_mb"] = max(r["rss_mb"] for r in runs)
    return out


def _cell(result, key, fmt):
    return result["error"] if "error" in result else format(result[key], fmt)


def _ratio(old, new, key):
    if old is None or "error" in old or "error" in new or new[key] <= 0:
        return "—"
    return f"{old[key] / new[key]:.1f}x"


def _table(rows, with_old: bool) -> list:
    head = "| rows | MB | read_log CPU (s) | check_log CPU (s) | peak RSS (MB) |"
    rule = "|---:|---:|---:|---:|---:|"
    if with_old:
        head += (" old read_log CPU (s) | old check_log CPU (s) | old peak RSS (MB) | read speed-up | check speed-up |"
                 " same data | same checks |")
        rule += "---:|---:|---:|---:|---:|:---:|:---:|"
    lines = [head, rule]
    for n, size_mb, new, old in rows:
        line = (f"| {n:,} | {size_mb:.1f} | {_cell(new, 'read_s', '.3f')} | {_cell(new, 'check_s', '.3f')} | "
                f"{_cell(new, 'rss_mb', '.0f')} |")
        if with_old:
            failed = "error" in old or "error" in new
            same = "—" if failed else ("yes" if old["checks"] == new["checks"] else "NO")
            data = "—" if failed or "data" not in old else ("yes" if old["data"] == new["data"] else "NO")
            line += (f" {_cell(old, 'read_s', '.3f')} | {_cell(old, 'check_s', '.3f')} | {_cell(old, 'rss_mb', '.0f')}"
                     f" | {_ratio(old, new, 'read_s')} | {_ratio(old, new, 'check_s')} | {data} | {same} |")
        lines.append(line)
    return lines


def _check_differences(rows) -> list:
    """One line per size whose old and new checks differ: the ids each returned."""
    out = []
    for n, _, new, old in rows:
        if old is None or "error" in old or "error" in new or old["checks"] == new["checks"]:
            continue
        ids_old, ids_new = [c[0] for c in old["checks"]], [c[0] for c in new["checks"]]
        out.append(f"- {n:,} rows: checks differ: old {', '.join(ids_old) or 'none'}; new {', '.join(ids_new) or 'none'}.")
    return ["", "Checks that differ between the old and the new code:", ""] + out if out else []


def _growth(rows) -> list:
    """The exponent of time against rows between the two largest sizes (1 is linear)."""
    ok = [(n, r) for n, _, r, _ in rows if "error" not in r]
    if len(ok) < 2:
        return []
    (n1, a), (n2, b) = ok[-2], ok[-1]
    total = [np.log((b["read_s"] + b["check_s"]) / (a["read_s"] + a["check_s"])) / np.log(n2 / n1)]
    return [f"Growth of load + check time from {n1:,} to {n2:,} rows: N^{total[0]:.2f} (1.00 is linear)."]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old-dir", type=Path, default=None,
                        help="a checkout of the code before the change (git worktree), measured side by side")
    parser.add_argument("--old-rev", default=None,
                        help="the commit the --old-dir code is from, for the table (default: git rev-parse in it; "
                             "give it for an exported tree, e.g. git archive REV hotrod_nlp | tar -x -C DIR)")
    parser.add_argument("--quick", action="store_true", help="10^3..10^5 rows only")
    parser.add_argument("--output", type=Path, default=RESULTS, help="the markdown file to write")
    args = parser.parse_args(argv)
    sizes = QUICK_SIZES if args.quick else SIZES
    rows = []
    start_load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_io_") as tmp:
        for n in sizes:
            path = Path(tmp) / f"log_{n}.txt"
            write_log(path, n)
            size_mb = path.stat().st_size / 2 ** 20
            repeats = REPEATS if n <= REPEAT_MAX_ROWS else 1
            new = measure_median(ROOT, path, repeats)
            old = measure_median(args.old_dir, path, repeats) if args.old_dir else None
            rows.append((n, size_mb, new, old))
            print(f"[bench_io] {n:,} rows: new {new}"[:300], file=sys.stderr, flush=True)
            if old is not None:
                print(f"[bench_io] {n:,} rows: old {old}"[:300], file=sys.stderr, flush=True)
            path.unlink()
    load = os.getloadavg()[0]
    text = ["# Loading and checking large logs (`benchmarks/bench_io.py`)", "",
            f"`python -m benchmarks.bench_io{' --old-dir ' + str(args.old_dir) if args.old_dir else ''}"
            f"{' --old-rev ' + args.old_rev if args.old_rev else ''}"
            f"{' --quick' if args.quick else ''}` on {platform.machine()} Python {platform.python_version()}, "
            f"load average {start_load:.2f} at the start and {load:.2f} at the end (2 cores shared with other jobs). "
            f"One fresh interpreter per measurement, its CPU time (the load inflates wall times), the median of "
            f"{REPEATS} up to {REPEAT_MAX_ROWS:,} rows (one above); logs as `Hotrod.txt` (TSV, CRLF, two decimals), "
            "its CV and PV repeated.", ""]
    if args.old_dir:
        rev = args.old_rev or subprocess.run(["git", "-C", str(args.old_dir), "rev-parse", "--short", "HEAD"],
                                             capture_output=True, text=True, check=False).stdout.strip() or "unknown"
        text += [f"Old code: `{args.old_dir}` at {rev}; new code: this tree.", ""]
    text += _table(rows, args.old_dir is not None) + [""] + _growth(rows) + _check_differences(rows)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text("\n".join(text) + "\n", encoding="utf-8")
    print("\n".join(text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
