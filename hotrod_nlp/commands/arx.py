"""``hotrod arx``: the worksheet's ARX fit at given T/d, or the T/d search (``--auto``).

Keys of ``--json`` are documented in docs/arx.md.
"""

from __future__ import annotations

from hotrod_nlp.commands.common import (Progress, add_log_arguments, add_output_arguments, emit_json, load_log,
                                        with_data_warnings)
from hotrod_nlp.errors import OptionError
from hotrod_nlp.ident.arx import fit_arx
from hotrod_nlp.ident.arx_search import default_search_ranges, search_arx

__all__ = ["add_arguments", "run"]


def add_arguments(parser):
    """LOG and the log options, --T/--d or --auto (with --T-max, --d-max, --top), --no-fallback, --json, --quiet."""
    add_log_arguments(parser)
    parser.add_argument("--T", type=int, default=None, metavar="N", help="decimation in log samples")
    parser.add_argument("--d", type=int, default=None, metavar="N", help="PV shift (dead time) in log samples")
    parser.add_argument("--auto", action="store_true",
                        help="search T and d, ranked by mse_1s (the model simulated at the log's rate)")
    parser.add_argument("--T-max", type=int, default=None, metavar="N",
                        help="with --auto: largest T to try (default: 10-90%% rise time / 10)")
    parser.add_argument("--d-max", type=int, default=None, metavar="N",
                        help="with --auto: largest d to try (default: the apparent dead time)")
    parser.add_argument("--no-fallback", action="store_true",
                        help="report a non-physical least-squares fit as it is (default: fall back "
                             "to the constrained fit)")
    parser.add_argument("--top", type=int, default=10, metavar="N",
                        help="with --auto and without --json: rows of the candidate table to print")
    add_output_arguments(parser)


def run(args) -> int:
    """The ARX fit at --T/--d, or the T/d search with --auto; print it (or its JSON); exit status 0."""
    if args.auto and (args.T is not None or args.d is not None):
        raise OptionError("give either --auto or both --T and --d, not both")
    if not args.auto and (args.T is None or args.d is None):
        raise OptionError("give both --T N and --d N, or --auto to search them")
    progress = Progress(args.quiet or args.json)
    log = load_log(args)
    if not args.auto:
        result = fit_arx(log, args.T, args.d, fallback=not args.no_fallback)
        if args.json:
            emit_json(with_data_warnings(result.to_dict(), log))
        else:
            print(result.summary())
        return 0
    T_values, d_values, _ = default_search_ranges(log)
    if args.T_max is not None:
        if args.T_max < 1:
            raise OptionError(f"option --T-max = {args.T_max} must be >= 1")
        T_values = list(range(1, args.T_max + 1))
    if args.d_max is not None:
        if args.d_max < 0:
            raise OptionError(f"option --d-max = {args.d_max} must be >= 0")
        d_values = list(range(0, args.d_max + 1))
    given = args.T_max is not None or args.d_max is not None
    progress(f"{log.source}: {log.n} samples; searching T = 1..{max(T_values)}, d = 0..{max(d_values)}")
    search = search_arx(log, T_values if given else None, d_values if given else None)
    if args.json:
        emit_json(with_data_warnings(search.to_dict(), log))
    else:
        print(search.summary(args.top))
    return 0
