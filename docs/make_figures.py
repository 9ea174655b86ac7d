"""Make the figures and numbers of docs/hotrod-case-study.md from the real Hot Rod log.

Usage (from the repository root; the log stays outside the repository)::

    python docs/make_figures.py [../shared/hotrod/Hotrod.txt] [--max-fits K]

``--max-fits K`` is the diagnosis' number of fully fitted candidates (default: the
diagnosis' own default, 3, as ``hotrod report`` uses).

Writes ``docs/figures/hotrod_<figure>.png`` -- the same figures ``hotrod report``
draws -- and prints the numbers the case study quotes as markdown, so the page
can be checked against a fresh run.  Only our own outputs are written; the log
itself is never copied.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_LOG = HERE.parent.parent / "shared" / "hotrod" / "Hotrod.txt"
#: Figures of the report that the case study shows (file stems of hotrod_nlp.report).
SHOWN = ("data_model", "residuals", "finding_pv_level", "finding_autocorrelation", "validation", "closed_loop")


def main(argv=None) -> int:
    from hotrod_nlp.io import read_log, write_atomic
    from hotrod_nlp.workflows.pipeline import analyse
    from hotrod_nlp.report import make_figures

    import argparse

    parser = argparse.ArgumentParser(description="figures and numbers of docs/hotrod-case-study.md")
    parser.add_argument("log", nargs="?", default=str(DEFAULT_LOG))
    parser.add_argument("--max-fits", type=int, default=None)
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    path = Path(args.log)
    log = read_log(path)
    say = lambda m: print(f"[make_figures] {m}", file=sys.stderr, flush=True)  # noqa: E731
    t0 = time.perf_counter()
    analysis = analyse(log, max_fits=args.max_fits, progress=say)
    figures = {f.name: f for f in make_figures(analysis, progress=say)}
    seconds = time.perf_counter() - t0
    out = HERE / "figures"
    for name in SHOWN:
        if name in figures:
            write_atomic(out / f"hotrod_{name}.png", figures[name].png, protect=(path,))
            say(f"wrote {out / f'hotrod_{name}.png'} ({figures[name].width} x {figures[name].height})")
    print(numbers(analysis, seconds))
    return 0


def numbers(analysis, seconds) -> str:
    """The case study's numbers, as markdown lines."""
    s, a, f, d, t = analysis.seed, analysis.arx, analysis.fit, analysis.diagnosis, analysis.tuning
    lines = ["| quantity | value |", "|---|---|"]
    if s is not None:
        lines += [f"| worksheet ARX (T=19, d=12): ISE | {s.arx.ise:.6f} |",
                  f"| worksheet 1 s simulation ISE (d = 12) | {s.ise_1s:.6f} |",
                  f"| dead time the 1 s simulation needed | {s.best_delay_1s} s (ISE {s.ise_1s_by_delay[s.best_delay_1s]:.6f}) |"]
    if a is not None:
        b = a.best
        lines += [f"| automated ARX: T, d | {b.T}, {b.d} |", f"| automated ARX: mse_1s | {b.mse_1s:.4f} |",
                  f"| automated ARX: gain, tau | {b.gain:.4f}, {b.tau[1]:.2f} / {b.tau[0]:.2f} s |"]
    if f is not None:
        p, e = f.params, f.stderr
        lines += [f"| SOPDT {k} | {p[k]:.4f} ± {e.get(k, float('nan')):.3g} |"
                  for k in ("gain", "tau1", "tau2", "dead_time", "ambient")]
        lines += [f"| SOPDT MSE | {f.mse:.4f} |", f"| SOPDT solver | {f.solver.status}, {f.solver.iterations} it |"]
    if d is not None:
        nf = d.noise_floor
        lines += [f"| noise floor, q²/12, σ̂² | {nf['floor']:.4f}, {nf['quantisation_variance']:.4f}, "
                  f"{nf['noise_variance']:.4f} |",
                  f"| failing residual tests | {', '.join(x.test for x in d.findings if x.verdict == 'fail') or 'none'} |",
                  f"| diagnosis cause | {d.cause} |",
                  f"| indistinguishable | {', '.join(d.indistinguishable) or '-'} |"]
        for c in d.candidates:
            lines.append(f"| candidate {c.cause}: MSE, validation MSE | {c.mse:.4f}, "
                         f"{'-' if c.validation_mse is None else f'{c.validation_mse:.4f}'} |")
        lines.append(f"| baseline validation MSE | {d.baseline.get('validation_mse')} |")
    if t is not None:
        lines += [f"| tuned lambda | {t.lambda_min:.4f} min ({t.active_constraint}) |",
                  f"| tuned PID Kc, Ti, Td | {t.pid.kc:.4f} %/°F, {t.pid.ti_min:.4f} min, {t.pid.td_min:.4f} min |",
                  f"| RS500 Kc, Ti, Td | {analysis.plc['rs500']['kc']:.4f}, {analysis.plc['rs500']['ti_min']:.4f}, "
                  f"{analysis.plc['rs500']['td_min']:.4f} |"]
    lines.append(f"| stage seconds | " + ", ".join(f"{k} {v:.1f}" for k, v in analysis.seconds.items())
                 + f"; total with figures {seconds:.1f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
