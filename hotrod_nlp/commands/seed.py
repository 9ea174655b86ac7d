"""``hotrod seed``: the seed worksheet recomputed from a log (keys documented in docs/arx.md)."""

from __future__ import annotations

__all__ = ["add_arguments", "run"]


def add_arguments(parser):
    from hotrod_nlp.commands.common import add_log_arguments, add_output_arguments

    add_log_arguments(parser)
    parser.add_argument("--T", type=int, default=19, metavar="N",
                        help="decimation: ARX sample time in log samples (worksheet: 19)")
    parser.add_argument("--d", type=int, default=12, metavar="N",
                        help="dead time: PV shift in log samples (worksheet: 12)")
    parser.add_argument("--lam", type=float, default=1.0, metavar="MIN",
                        help="closed-loop time constant lambda in minutes (worksheet: 1)")
    parser.add_argument("--update", type=float, default=None, metavar="S",
                        help="PID update / simulation period in seconds (default: the log's sample period)")
    parser.add_argument("--input-span", type=float, default=500.0, metavar="PV",
                        help="PV span of 16384 input counts for the RS500 gain (worksheet: 500)")
    add_output_arguments(parser)


def run(args) -> int:
    from hotrod_nlp.ident.arx import seed_worksheet
    from hotrod_nlp.commands.common import Progress, emit_json, load_log, with_data_warnings

    progress = Progress(args.quiet or args.json)
    log = load_log(args)
    progress(f"{log.source}: {log.n} samples; worksheet at T = {args.T}, d = {args.d}, lambda = {args.lam:g} min")
    result = seed_worksheet(log, T=args.T, d=args.d, lam=args.lam, update=args.update,
                            input_span=args.input_span)
    if args.json:
        emit_json(with_data_warnings(result.to_dict(), log))
    else:
        print(result.summary())
    return 0
