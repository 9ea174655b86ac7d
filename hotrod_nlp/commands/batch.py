"""``hotrod batch MANIFEST -o DIR``: the whole pipeline on every loop of a manifest (locally or on Dask).

Exit status: 0 when every loop has a result (ok, or incomplete: the fit could not
run on that log), 1 when at least one loop failed (its error is in its result
file and the summary), 2 for a bad manifest or option.
"""

from __future__ import annotations

import os

from hotrod_nlp.commands.common import Progress, add_output_arguments, emit_json, integer
from hotrod_nlp.workflows.batch import run_batch

__all__ = ["add_arguments", "run"]

#: Exit status when at least one loop failed (its error is in its result file and the summary).
EXIT_LOOP_FAILED = 1


def add_arguments(parser):
    """MANIFEST, -o/--out, --scheduler, --workers, --no-diagnose, --force, --json, --quiet."""
    parser.add_argument("manifest", metavar="MANIFEST",
                        help="CSV or TOML file listing the loops (log paths relative to it; see docs/batch.md)")
    parser.add_argument("-o", "--out", required=True, metavar="DIR",
                        help="output folder: loops/<id>.json, summary.csv, summary.html, batch.json")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="address of a running Dask scheduler (e.g. tcp://host:8786); default: a local cluster")
    parser.add_argument("--workers", type=integer(0), default=None, metavar="N",
                        help="local worker processes (one thread each; default: the number of cores); 0 runs the "
                             "loops one after another in this process")
    parser.add_argument("--no-diagnose", action="store_true",
                        help="skip the diagnosis for loops whose manifest entry does not set 'diagnose'")
    parser.add_argument("--force", action="store_true", help="recompute every loop, even unchanged ones")
    add_output_arguments(parser)


def run(args) -> int:
    """Run the batch; print its summary (or its JSON); exit status 0, or 1 when a loop failed."""
    workers = (os.cpu_count() or 1) if args.workers is None else args.workers
    progress = Progress(quiet=args.quiet, prefix="hotrod batch")
    result = run_batch(args.manifest, args.out, workers=workers, scheduler=args.scheduler,
                       diagnose=not args.no_diagnose, force=args.force, progress=progress)
    if args.json:
        emit_json(result.to_dict())
    else:
        print(result.summary())
    return EXIT_LOOP_FAILED if result.failed else 0
