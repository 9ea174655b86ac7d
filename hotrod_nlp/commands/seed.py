"""``hotrod seed``: the seed worksheet recomputed from a log (keys documented in docs/arx.md)."""

from __future__ import annotations

from hotrod_nlp.commands.common import (POSITIVE, integer, Progress, add_log_arguments, add_output_arguments, emit_json,
                                        load_checked_log, print_checks, with_data_warnings)
from hotrod_nlp.workflows.worksheet import (WORKSHEET_D, WORKSHEET_INPUT_SPAN, WORKSHEET_LAMBDA_MIN, WORKSHEET_T,
                                            seed_worksheet)

__all__ = ["add_arguments", "run"]


def add_arguments(parser):
    """LOG and the log options, the worksheet's --T, --d, --lam, --update, --input-span, --json, --quiet."""
    add_log_arguments(parser)
    parser.add_argument("--T", type=integer(1), default=WORKSHEET_T, metavar="N",
                        help=f"decimation: ARX sample time in log samples (worksheet: {WORKSHEET_T})")
    parser.add_argument("--d", type=integer(0), default=WORKSHEET_D, metavar="N",
                        help=f"dead time: PV shift in log samples (worksheet: {WORKSHEET_D})")
    parser.add_argument("--lam", type=POSITIVE, default=WORKSHEET_LAMBDA_MIN, metavar="MIN",
                        help=f"closed-loop time constant lambda in minutes (worksheet: {WORKSHEET_LAMBDA_MIN:g})")
    parser.add_argument("--update", type=POSITIVE, default=None, metavar="S",
                        help="PID update / simulation period in seconds (default: the log's sample period)")
    parser.add_argument("--input-span", type=POSITIVE, default=WORKSHEET_INPUT_SPAN, metavar="PV",
                        help=f"PV span of 16384 input counts for the RS500 gain (worksheet: {WORKSHEET_INPUT_SPAN:g})")
    add_output_arguments(parser)


def run(args) -> int:
    """Recompute the worksheet on the log; print its summary (or its JSON with the data checks); exit status 0."""
    progress = Progress(args.quiet or args.json)
    log, checks = load_checked_log(args)
    progress(f"{log.source}: {log.n} samples; worksheet at T = {args.T}, d = {args.d}, lambda = {args.lam:g} min")
    result = seed_worksheet(log, T=args.T, d=args.d, lam=args.lam, update=args.update,
                            input_span=args.input_span)
    if args.json:
        emit_json(with_data_warnings(result.to_dict(), log, checks))
    else:
        print_checks(checks)
        print(result.summary())
    return 0
