"""``hotrod diagnose LOG``: what the SOPDT gets wrong, the named cause, the extended model and its gain."""

from __future__ import annotations

from hotrod_nlp.commands.common import (integer, Progress, add_log_arguments, add_output_arguments, emit_json,
                                        load_checked_log, print_checks, with_data_warnings)
from hotrod_nlp.commands.notices import print_fit_notices
from hotrod_nlp.diagnosis.causes import cause_ids
from hotrod_nlp.diagnosis.diagnose import MAX_FITS, diagnose
from hotrod_nlp.errors import OptionError
from hotrod_nlp.ident import shooting
from hotrod_nlp.ident.models import SOPDT
from hotrod_nlp.workflows.defaults import DEFAULT_IC, accepts

__all__ = ["add_arguments", "run", "add_ic_argument", "IC_HELP"]

#: The help of ``--ic`` on every command that fits through the pipeline (``hotrod fit`` has its own).
IC_HELP = ("initial state of the fits: steady state at the first CV (default), estimated (free), at rest "
           "at the first PV, or auto (steady unless the data contradict it, then free); free or auto when the "
           "record starts in a transient")


def _causes(text):
    """The cause ids of ``--causes`` (comma-separated), refused when one is not a registered cause."""
    ids = [c.strip() for c in text.split(",") if c.strip()]
    known = cause_ids()
    if not ids:
        raise OptionError(f"--causes {text!r}: no cause id given (fix: name one or more of {', '.join(known)}, "
                          "comma-separated, or leave the option out for all)")
    bad = [c for c in ids if c not in known]
    if bad:
        raise OptionError(f"--causes: unknown cause id(s) {', '.join(bad)}; choose from {', '.join(known)}")
    return tuple(ids)


def add_ic_argument(parser):
    """``--ic`` with the fit's initial conditions (:data:`hotrod_nlp.ident.shooting.IC_CHOICES`: the
    transcription's and ``auto``); the default stays ``steady``, the start the Hot Rod's outputs came from."""
    parser.add_argument("--ic", default=DEFAULT_IC, choices=shooting.IC_CHOICES, help=IC_HELP)


def add_arguments(parser):
    """LOG and the log options, --ic, --causes, --max-fits, --json, --quiet."""
    add_log_arguments(parser)
    add_ic_argument(parser)
    parser.add_argument("--causes", default=",".join(cause_ids()), metavar="ID[,ID...]",
                        help="comma-separated cause ids to consider (default all: " + ", ".join(cause_ids()) + ")")
    parser.add_argument("--max-fits", type=integer(1), default=MAX_FITS, metavar="K",
                        help=f"fit the K best-ranked candidates fully (default {MAX_FITS})")
    add_output_arguments(parser)


def run(args) -> int:
    """Diagnose the log; print the diagnosis (or its JSON with the data checks); exit status 0.

    The text begins with the notices of the baseline fit's untrustworthy warnings
    (:func:`hotrod_nlp.commands.notices.print_fit_notices`), then the data checks.
    """
    causes = _causes(args.causes)
    log, checks = load_checked_log(args)
    progress = Progress(quiet=args.quiet, prefix="hotrod diagnose")
    options = {}
    if args.ic != DEFAULT_IC:  # the default call is the one the Hot Rod's outputs came from
        if accepts(diagnose, "ic"):
            options["ic"] = args.ic
        else:  # the diagnosis cannot set its own fits' initial state yet: give it the baseline at least
            progress(f"fitting the baseline SOPDT with ic={args.ic}")
            options["baseline"] = shooting.fit(log, SOPDT, ic=args.ic, progress=progress)
    result = diagnose(log, causes=causes, progress=progress, max_fits=args.max_fits, **options)
    if args.json:
        emit_json(with_data_warnings(result.to_dict(), log, checks))
    else:
        print_fit_notices(result.baseline_fit)
        print_checks(checks)
        print(result.summary())
    return 0
