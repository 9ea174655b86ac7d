"""Behaviour check for refactors: every CLI output on the Hot Rod, before and after.

Issue 16 asks that a restructuring change no result: every JSON output on the
Hot Rod log is byte-identical before and after, except for timing fields.  This
script runs the ``hotrod`` commands of :data:`CASES` on one source tree, in fresh
processes, and normalises what they print and write:

- keys that hold wall or CPU times (:data:`TIMING_KEYS`) get the value ``"<timing>"``;
- the temporary output folder's path becomes ``<out>``;
- everything else is kept as printed (key order and float digits included).

Usage (from the repository root)::

    python -m benchmarks.json_identity --against e7f0527     # a git revision, checked out in a worktree
    python -m benchmarks.json_identity --write DIR           # this tree's normalised outputs, one file per case
    python -m benchmarks.json_identity --against-dir DIR     # compare with outputs written earlier
    python -m benchmarks.json_identity --quick --against HEAD  # without the demo and the batch

Exit status 0 when every case matches, 1 otherwise (the first differing lines
of each case are printed), 2 when the Hot Rod log is missing.
"""

from __future__ import annotations

import argparse
import csv
import difflib
import io
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["CASES", "TIMING_KEYS", "run_cases", "normalise", "main"]

ROOT = Path(__file__).resolve().parents[1]
LOG = (ROOT / ".." / "shared" / "hotrod" / "Hotrod.txt").resolve()

#: Keys whose values are wall or CPU times, or which name the process that ran: they differ
#: between any two runs and are blanked before comparing.
TIMING_KEYS = frozenset({"seconds", "cpu_seconds", "stage_seconds", "finished_at", "started_at", "worker",
                         "wall_seconds", "build_seconds", "solve_seconds", "run_id", "rate"})

#: name -> (argv after ``hotrod``, files under the output folder to compare as well).
#: ``{log}``, ``{out}`` and ``{manifest}`` are filled in per run.
CASES: dict[str, tuple[list[str], list[str]]] = {
    "seed": (["seed", "{log}", "--json"], []),
    "arx": (["arx", "{log}", "--json"], []),
    "arx_auto": (["arx", "{log}", "--auto", "--json"], []),
    "fit": (["fit", "{log}", "--json"], []),
    "diagnose": (["diagnose", "{log}", "--json"], []),
    "tune": (["tune", "{log}", "--json"], []),
    "report": (["report", "{log}", "-o", "{out}", "--format", "md", "--json"], ["report.md"]),
    "demo": (["demo", "-o", "{out}", "--format", "md", "--json"], ["report.md"]),
    "batch": (["batch", "{manifest}", "-o", "{out}", "--workers", "0", "--json"],
              ["loops/hotrod.json", "summary.csv"]),
    # refusals: the one line on stderr and the exit status are behaviour too
    "missing_log": (["fit", "{out}/no_such_log.txt", "--json"], []),
    "bad_option": (["seed", "{log}", "--lam", "-1", "--json"], []),
}
#: Cases left out by ``--quick`` (the slow whole-pipeline ones).
SLOW_CASES = ("demo", "batch", "report")

_RUNNER = "import sys; from hotrod_nlp.cli import main; sys.exit(main(sys.argv[1:]))"


def _blank_timing(obj):
    if isinstance(obj, dict):
        return {k: ("<timing>" if k in TIMING_KEYS else _blank_timing(v)) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_blank_timing(v) for v in obj]
    return obj


#: Lines of text outputs (markdown) that report durations: the report's stage times.
_TIMING_LINE = re.compile(r"^Time per stage")


def _mask_timing_lines(text: str) -> str:
    return "\n".join("<timing line>" if _TIMING_LINE.search(line) else line for line in text.splitlines())


def normalise(text: str, out_dir: str) -> str:
    """``text`` with the output folder (and its temporary parent) replaced and, when it is JSON, timings blanked."""
    text = text.replace(out_dir, "<out>").replace(os.path.dirname(out_dir), "<tmp>")
    try:
        doc = json.loads(text)
    except ValueError:
        if text.startswith("rank,"):  # the batch summary CSV: blank the timing columns
            rows = list(csv.reader(io.StringIO(text)))
            blank = [j for j, name in enumerate(rows[0]) if name in TIMING_KEYS]
            return "\n".join(",".join("<timing>" if j in blank and i else cell for j, cell in enumerate(row))
                             for i, row in enumerate(rows))
        # markdown: only lines that report a duration differ between runs
        return _mask_timing_lines(text)
    return json.dumps(_blank_timing(doc), indent=2, ensure_ascii=False)


def _run_case(tree: Path, name: str, argv: list[str], files: list[str]) -> str:
    with tempfile.TemporaryDirectory(prefix=f"identity_{name}_") as tmp:
        out = os.path.join(tmp, "out")
        manifest = os.path.join(tmp, "loops.csv")
        with open(manifest, "w", encoding="utf-8") as fh:
            fh.write(f"id,log\nhotrod,{LOG}\n")
        args = [a.format(log=LOG, out=out, manifest=manifest) for a in argv]
        env = dict(os.environ, PYTHONPATH=str(tree), MPLBACKEND="Agg", OPENBLAS_NUM_THREADS="1")
        proc = subprocess.run([sys.executable, "-c", _RUNNER, *args], cwd=tmp, env=env,
                              capture_output=True, text=True)
        parts = [f"exit {proc.returncode}", "--- stdout", normalise(proc.stdout, out)]
        if proc.returncode != 0:
            parts += ["--- stderr", normalise(proc.stderr, out)]
        for rel in files:
            path = Path(out) / rel
            parts += [f"--- {rel}", normalise(path.read_text(encoding="utf-8"), out) if path.exists() else "<missing>"]
        return "\n".join(parts) + "\n"


def run_cases(tree: Path, names) -> dict[str, str]:
    """Normalised output of each case in ``names``, run on the source tree ``tree``."""
    results = {}
    for name in names:
        argv, files = CASES[name]
        print(f"[identity] {tree.name}: {name}", file=sys.stderr, flush=True)
        results[name] = _run_case(tree, name, argv, files)
    return results


def _worktree(rev: str) -> tuple[Path, str]:
    tmp = tempfile.mkdtemp(prefix="identity_rev_")
    path = Path(tmp) / "tree"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(path), rev], check=True,
                   capture_output=True)
    return path, tmp


def _compare(before: dict[str, str], after: dict[str, str]) -> int:
    failed = 0
    for name in after:
        # masked again on both sides, so outputs written by an older --write compare with today's rule
        before[name], after[name] = _mask_timing_lines(before.get(name) or ""), _mask_timing_lines(after[name])
        if before[name] == after[name]:
            print(f"same      {name}")
            continue
        failed += 1
        print(f"DIFFERENT {name}")
        diff = difflib.unified_diff(before[name].splitlines(), after[name].splitlines(),
                                    "before", "after", lineterm="", n=1)
        for line in list(diff)[:40]:
            print("    " + line)
    print(f"{len(after) - failed} of {len(after)} cases identical")
    return 1 if failed else 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--against", metavar="REV", help="git revision to compare this tree with")
    group.add_argument("--against-dir", metavar="DIR", help="folder written earlier by --write")
    group.add_argument("--write", metavar="DIR", help="write this tree's normalised outputs to DIR")
    parser.add_argument("--quick", action="store_true", help=f"skip {', '.join(SLOW_CASES)}")
    parser.add_argument("--only", nargs="+", choices=sorted(CASES), help="run only these cases")
    args = parser.parse_args(argv)
    if not LOG.exists():
        print(f"json_identity: the Hot Rod log is not at {LOG}", file=sys.stderr)
        return 2
    names = args.only or [n for n in CASES if not (args.quick and n in SLOW_CASES)]
    after = run_cases(ROOT, names)
    if args.write:
        folder = Path(args.write)
        folder.mkdir(parents=True, exist_ok=True)
        for name, text in after.items():
            (folder / f"{name}.txt").write_text(text, encoding="utf-8")
        return 0
    if args.against_dir:
        folder = Path(args.against_dir)
        before = {n: (folder / f"{n}.txt").read_text(encoding="utf-8") if (folder / f"{n}.txt").exists() else ""
                  for n in names}
        return _compare(before, after)
    tree, tmp = _worktree(args.against)
    try:
        before = run_cases(tree, names)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True)
    return _compare(before, after)


if __name__ == "__main__":
    sys.exit(main())
