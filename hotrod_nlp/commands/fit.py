"""``hotrod fit LOG``: continuous-time model with fractional dead time, by multiple shooting."""

from __future__ import annotations

import sys

from hotrod_nlp.commands.common import (Progress, add_log_arguments, add_output_arguments, emit_json, load_log,
                                        with_data_warnings)

__all__ = ["add_arguments", "run"]


def add_arguments(parser):
    add_log_arguments(parser)
    parser.add_argument("--model", default="sopdt", choices=("fopdt", "sopdt", "sopdt3"),
                        help="model structure (default sopdt)")
    parser.add_argument("--ic", default="steady", choices=("steady", "free", "rest"),
                        help="initial condition: steady state at the first CV (default), estimated, or at rest at the first PV")
    parser.add_argument("--hold", default="zoh", choices=("zoh", "linear"),
                        help="CV between samples: zero-order hold (default, as a PLC output) or linear interpolation")
    parser.add_argument("--allow-failure", action="store_true",
                        help="exit 0 even when the solver did not converge (the result is still marked unsuccessful)")
    add_output_arguments(parser)


def run(args) -> int:
    from hotrod_nlp.ident.models import get_model
    from hotrod_nlp.ident.shooting import fit

    log = load_log(args)
    progress = Progress(quiet=args.quiet or args.json)
    result = fit(log, get_model(args.model), hold=args.hold, ic=args.ic, progress=progress)
    if args.json:
        emit_json(with_data_warnings(result.to_dict(), log))
    else:
        print(result.summary())
    if not result.success and not args.allow_failure:
        print(f"hotrod fit: the solver did not converge ({result.solver.status}); pass --allow-failure to accept",
              file=sys.stderr)
        return 3
    return 0
