"""Pieces shared by the subcommands: log-selection options, JSON on stdout, progress."""

from __future__ import annotations

import json
import sys

from hotrod_nlp.diagnosis.checks import check_log
from hotrod_nlp.io import read_log, to_jsonable

__all__ = ["add_log_arguments", "load_log", "emit_json", "Progress", "add_output_arguments",
           "with_data_warnings"]


def _column(value):
    """A column given on the command line: a 0-based index if it is an integer, else a name."""
    try:
        return int(value)
    except ValueError:
        return value


def add_log_arguments(parser, *, log_required=True):
    """LOG plus --time/--cv/--pv column choice and --resample."""
    parser.add_argument("log", metavar="LOG", nargs=None if log_required else "?",
                        help="trend log: CSV/TSV with a header, or the worksheet's Mathcad-style export")
    parser.add_argument("--time", type=_column, default=None, metavar="COL",
                        help="time column, by name or 0-based index (default: detected)")
    parser.add_argument("--cv", type=_column, default=None, metavar="COL",
                        help="controller output column, by name or 0-based index (default: detected)")
    parser.add_argument("--pv", type=_column, default=None, metavar="COL",
                        help="process value column, by name or 0-based index (default: detected)")
    parser.add_argument("--resample", type=float, default=None, metavar="S",
                        help="resample a non-uniform log to a period of S seconds (CV by zero-order hold, PV linearly)")
    parser.add_argument("--time-unit", default=None, metavar="UNIT",
                        help="unit of a numeric time column: ms, s, min, h (default: from the header, else s)")
    parser.add_argument("--decimal", choices=[".", ","], default=None, help="decimal mark (default: detected)")
    parser.add_argument("--delimiter", default=None, metavar="C", help="column separator (default: detected)")
    parser.add_argument("--mask-bad-cells", action="store_true",
                        help="treat status text / blank / NaN cells as gaps instead of refusing the log")
    parser.add_argument("--mask-sentinels", action="store_true", help="treat 32767 / -32768 as gaps")
    parser.add_argument("--max-gap", type=float, default=None, metavar="S",
                        help="fill gaps up to S seconds (PV linearly, CV held)")
    parser.add_argument("--split-gaps", action="store_true",
                        help="split at longer gaps and keep the longest segment")


def add_output_arguments(parser):
    """--json (only JSON on stdout) and --quiet (no progress on stderr)."""
    parser.add_argument("--json", action="store_true", help="print only JSON on stdout")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def load_log(args):
    """The log ``args.log`` read with the options of :func:`add_log_arguments`.

    Its :attr:`~hotrod_nlp.io.Log.source` is ``args.log``: the writers protect it, so no
    output is written over the input.
    """
    return read_log(args.log, time=args.time, cv=args.cv, pv=args.pv, resample=args.resample,
                    time_unit=args.time_unit, decimal=args.decimal, delimiter=args.delimiter,
                    mask_bad_cells=args.mask_bad_cells, mask_sentinels=args.mask_sentinels,
                    max_gap=args.max_gap, gap="split" if args.split_gaps else "interpolate")


def with_data_warnings(out: dict, log) -> dict:
    """Add the data checks of :func:`hotrod_nlp.diagnosis.checks.check_log` to ``out["warnings"]``.

    Every entry of the ``warnings`` list has the keys ``id``, ``severity`` and ``text``
    (docs/data.md lists the data-check ids; docs/cli.md the fit's).  Loader notes (what the
    loader repaired or resampled) go to ``out["log_notes"]``.
    """
    warnings = [dict(w, severity=w.get("severity", "warning")) for w in out.get("warnings", [])
                if isinstance(w, dict)]
    warnings += [c.to_dict() for c in check_log(log)]
    out = dict(out)
    out["warnings"] = warnings
    out["log_notes"] = list(getattr(log, "notes", ()) or ())
    return out


def emit_json(obj, stream=None):
    """``obj`` as indented JSON on ``stream`` (default stdout); numpy values converted, NaN and inf as null."""
    stream = sys.stdout if stream is None else stream
    json.dump(to_jsonable(obj), stream, indent=2, allow_nan=False)
    stream.write("\n")
    stream.flush()


class Progress:
    """Progress lines on stderr, silent when quiet (``--quiet``)."""

    def __init__(self, quiet=False, prefix="hotrod"):
        self.quiet = quiet
        self.prefix = prefix

    def __call__(self, message):
        if not self.quiet:
            print(f"[{self.prefix}] {message}", file=sys.stderr, flush=True)
