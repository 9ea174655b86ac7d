"""``hotrod diagnose LOG``: what the SOPDT gets wrong, the named cause, the extended model and its gain."""

from __future__ import annotations

from hotrod_nlp.commands.common import (Progress, add_log_arguments, add_output_arguments, emit_json, load_log,
                                        with_data_warnings)
from hotrod_nlp.diagnosis.causes import cause_ids

__all__ = ["add_arguments", "run"]



def _causes(text):
    from hotrod_nlp.errors import OptionError

    ids = [c.strip() for c in text.split(",") if c.strip()]
    known = cause_ids()
    bad = [c for c in ids if c not in known]
    if bad:
        raise OptionError(f"--causes: unknown cause id(s) {', '.join(bad)}; choose from {', '.join(known)}")
    return tuple(ids)


def add_arguments(parser):
    add_log_arguments(parser)
    parser.add_argument("--causes", default=",".join(cause_ids()), metavar="ID[,ID...]",
                        help="comma-separated cause ids to consider (default all: " + ", ".join(cause_ids()) + ")")
    parser.add_argument("--max-fits", type=int, default=3, metavar="K",
                        help="fit the K best-ranked candidates fully (default 3)")
    add_output_arguments(parser)


def run(args) -> int:
    from hotrod_nlp.diagnosis.diagnose import diagnose
    from hotrod_nlp.errors import OptionError

    causes = _causes(args.causes)
    if args.max_fits < 1:
        raise OptionError("--max-fits must be at least 1")
    log = load_log(args)
    progress = Progress(quiet=args.quiet, prefix="hotrod diagnose")
    result = diagnose(log, causes=causes, progress=progress, max_fits=args.max_fits)
    if args.json:
        emit_json(with_data_warnings(result.to_dict(), log))
    else:
        print(result.summary())
    return 0
