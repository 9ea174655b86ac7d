r"""The report: figures and tables of one :class:`hotrod_nlp.workflows.pipeline.Analysis`, as HTML or markdown.

One document tells the whole story of a log, in the order an engineer reads it:

=================  ===========================================================================
section id         contents
=================  ===========================================================================
``overview``       the log, the named cause, the tuned PID in one paragraph; stages not run
``data``           CV and PV against time, the automated ARX model and the CasADi (multiple-
                   shooting) model simulated from the CV alone (figure ``data_model.png``)
``residuals``      the simulation error against time with the noise floor
                   :math:`\max(\hat\sigma^2, q^2/12)`, its autocorrelation and its cross-
                   correlation with the delayed CV moves, with their 99 % bounds
                   (``residuals.png``)
``diagnosis``      every residual test (:mod:`hotrod_nlp.diagnosis.residuals`) next to the plot of its
                   evidence (``finding_<test>.png``) and the diagnosis' verdict
``validation``     the extended model against the baseline SOPDT on the validation half of
                   the record: both fitted on the first half only, simulated on the second
                   (``validation.png``)
``closed_loop``    the tuned loop's setpoint step (PV, setpoint, CV with its limits) against
                   the baseline tunings (``closed_loop.png``)
``parameters``     fitted parameters with standard errors (SOPDT, extended model, ARX, seed)
``candidates``     the diagnosis' candidate table with its gains over the baseline
``pid``            the PID settings (tuned and baselines) and the closed-loop metrics
``plc``            the settings for the RSLogix 500 PID, Logix PID and PIDE instructions
=================  ===========================================================================

Every figure is a PNG of a fixed pixel size (:data:`FIGURE_SIZES`, figure inches x
:data:`DPI`), drawn on matplotlib's Agg canvas without pyplot (no display, no
global state) and written atomically beside the report.  The HTML embeds the
same bytes as ``data:`` URIs, so ``report.html`` is self-contained; the markdown
report links the PNG files.

The evidence plots recompute, from the log and the fitted simulation, the
quantities each residual test measures (the definitions are in
:mod:`hotrod_nlp.diagnosis.residuals`; the bounds are taken from the findings themselves).
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = [
    "SECTIONS",
    "FIGURE_SIZES",
    "DPI",
    "Figure",
    "Report",
    "make_figures",
    "write_report",
    "check_output",
    "validation_split",
]

#: Section ids of the report, in order (the ``id`` attributes of the HTML sections).
SECTIONS = ("overview", "data", "residuals", "diagnosis", "validation", "closed_loop",
            "parameters", "candidates", "pid", "plc")

#: Dots per inch of every figure.
DPI = 100
#: Figure size in inches by kind; the PNG is ``(width * DPI, height * DPI)`` pixels.
FIGURE_SIZES = {
    "data_model": (10.0, 6.5),
    "residuals": (10.0, 8.0),
    "finding": (6.0, 3.2),
    "validation": (10.0, 6.0),
    "closed_loop": (10.0, 6.5),
}

_COLOURS = {"data": "0.55", "arx": "tab:orange", "fit": "tab:blue", "extended": "tab:green",
            "tuned": "tab:blue", "bound": "tab:red", "sp": "black"}
_BASELINE_COLOURS = ("tab:orange", "tab:purple", "tab:brown", "tab:olive", "tab:cyan")


@dataclass(frozen=True)
class Figure:
    """One figure of the report: ``name`` (file stem), ``section``, ``caption``, ``png`` bytes, pixel size."""

    name: str
    section: str
    title: str
    caption: str
    png: bytes = field(repr=False)
    width: int = 0
    height: int = 0

    @property
    def filename(self) -> str:
        return f"{self.name}.png"

    def data_uri(self) -> str:
        return "data:image/png;base64," + base64.b64encode(self.png).decode("ascii")


@dataclass(frozen=True)
class Report:
    """What :func:`write_report` wrote: the report path, the figure paths, the format and the section ids."""

    path: str
    figures: tuple
    format: str
    sections: tuple
    notes: tuple = ()

    def to_dict(self) -> dict:
        """JSON of ``hotrod report --json``: ``report``, ``figures``, ``format``, ``sections`` (+ ``notes``)."""
        return {"report": self.path, "figures": list(self.figures), "format": self.format,
                "sections": list(self.sections), "notes": list(self.notes)}

    def summary(self) -> str:
        lines = [f"report: {self.path} ({self.format}, {len(self.figures)} figures, "
                 f"sections {', '.join(self.sections)})"]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


# ----------------------------------------------------------------------------- drawing helpers


def _new_figure(kind, nrows=1, ncols=1, **kw):
    """A matplotlib Figure on an Agg canvas (no pyplot: no display, no global figure list)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure as MplFigure

    fig = MplFigure(figsize=FIGURE_SIZES[kind], dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def _png(fig) -> tuple[bytes, int, int]:
    buf = io.BytesIO()
    # no bbox_inches="tight": the pixel size must stay the figure size x DPI
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    w, h = fig.canvas.get_width_height()
    return buf.getvalue(), int(w), int(h)


def _units(log):
    u = dict(getattr(log, "units", {}) or {})
    return {"time": u.get("time") or "s", "cv": u.get("cv") or "%", "pv": u.get("pv") or ""}


def _label(name, unit):
    return f"{name} ({unit})" if unit else name


def _fmt(x, digits=4):
    if x is None:
        return "–"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(x):
        return "–" if math.isnan(x) else ("∞" if x > 0 else "−∞")
    return f"{x:.{digits}g}"


def _acf(x, max_lag):
    x = np.asarray(x, float) - np.mean(x)
    denom = float(np.dot(x, x)) or 1.0
    n = x.size
    return np.array([float(np.dot(x[: n - k], x[k:])) / denom for k in range(max_lag + 1)])


def _horizon(analysis):
    """Correlation horizon in samples, as the residual tests choose it (sum of the lags, capped at n/4)."""
    log, fit = analysis.log, analysis.fit
    h = float(log.sample_period)
    lag = sum(fit.params.get(k, 0.0) for k in ("tau1", "tau2", "tau3"))
    horizon = lag if lag > 0 else (log.time[-1] - log.time[0]) / 20.0
    return int(min(max(3, round(horizon / h)), log.n // 4))


def _delayed_moves(analysis):
    log, fit = analysis.log, analysis.fit
    n = log.n
    shift = min(int(round(fit.params["dead_time"] / log.sample_period)), n)
    cv = np.asarray(log.cv, float)
    du = np.diff(cv, prepend=cv[0])
    du = np.concatenate([np.zeros(shift), du[: n - shift]])
    cv_delayed = np.concatenate([np.full(shift, cv[0]), cv[: n - shift]])
    return du, cv_delayed, shift


def _ccf(e, du, max_lag):
    ec, uc = e - e.mean(), du - du.mean()
    scale = math.sqrt(float(np.dot(ec, ec)) * float(np.dot(uc, uc))) or 1.0
    n = e.size
    return np.array([float(np.dot(ec[k:], uc[: n - k])) / scale for k in range(max_lag + 1)])


def _bin_means(e, variable, bins=6):
    v = np.asarray(variable, float)
    edges = np.unique(np.quantile(v, np.linspace(0, 1, bins + 1)))
    if edges.size < 3:
        return np.zeros(0), np.zeros(0)
    idx = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, edges.size - 2)
    keep = [b for b in range(edges.size - 1) if np.any(idx == b)]
    return (np.array([v[idx == b].mean() for b in keep]), np.array([e[idx == b].mean() for b in keep]))


def _thin(n, most=4000):
    """Indices for a scatter plot of at most ``most`` points (evenly spaced)."""
    return np.unique(np.linspace(0, n - 1, min(n, most)).astype(int))


def _finding(analysis, test):
    d = analysis.diagnosis
    findings = d.findings if d is not None else ()
    return next((f for f in findings if f.test == test), None)


def _noise_levels(analysis):
    """(floor, q, sigma2, mse) of the baseline fit: from the diagnosis when it ran, else recomputed."""
    from hotrod_nlp.diagnosis.residuals import noise_floor

    d = analysis.diagnosis
    if d is not None and d.noise_floor:
        nf = d.noise_floor
        return nf["floor"], nf["resolution"], nf["noise_variance"], float(analysis.fit.mse)
    floor, q, sigma2 = noise_floor(analysis.log.pv, analysis.fit.residuals)
    return floor, q, sigma2, float(analysis.fit.mse)


# ----------------------------------------------------------------------------- the figures


def _figure_data_model(analysis) -> Figure:
    log, units = analysis.log, _units(analysis.log)
    t = np.asarray(log.time, float)
    fig, ax = _new_figure("data_model", 2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1.2]})
    top, bottom = ax[0, 0], ax[1, 0]
    top.plot(t, log.pv, color=_COLOURS["data"], lw=1.0, drawstyle="steps-post", label="PV (logged)")
    parts = []
    arx = analysis.arx
    if arx is not None and arx.best.simulated is not None:
        b = arx.best
        top.plot(t, b.simulated, color=_COLOURS["arx"], lw=1.3, ls="--",
                 label=f"ARX T={b.T}, d={b.d} simulated (MSE {b.mse_1s:.3g})")
        parts.append("the automated ARX search's best model")
    if analysis.fit is not None:
        f = analysis.fit
        top.plot(t, f.fitted, color=_COLOURS["fit"], lw=1.5,
                 label=f"{f.model.name.upper()} multiple shooting (MSE {f.mse:.3g})"
                       + ("" if f.success else " — FAILED"))
        parts.append(f"the {f.model.name.upper()} fitted by multiple shooting")
    top.set_ylabel(_label("PV", units["pv"]))
    top.legend(loc="best", fontsize=9)
    top.grid(alpha=0.3)
    top.set_title(f"{Path(str(log.source)).name}: data and models simulated from the CV alone")
    bottom.plot(t, log.cv, color="black", lw=1.2, drawstyle="steps-post")
    bottom.set_ylabel(_label("CV", units["cv"]))
    bottom.set_xlabel(_label("time", units["time"]))
    bottom.grid(alpha=0.3)
    png, w, h = _png(fig)
    caption = ("Logged PV (grey steps) and CV (bottom). Overlaid: " + (" and ".join(parts) or "no model")
               + ", each driven by the logged CV only (free-run simulation, not one-step prediction).")
    return Figure("data_model", "data", "Data and models", caption, png, w, h)


def _figure_residuals(analysis) -> Figure:
    log, fit, units = analysis.log, analysis.fit, _units(analysis.log)
    t = np.asarray(log.time, float)
    e = np.asarray(fit.residuals, float)
    floor, q, sigma2, mse = _noise_levels(analysis)
    h = float(log.sample_period)
    max_lag = _horizon(analysis)
    fig, ax = _new_figure("residuals", 3, 1)
    a0, a1, a2 = ax[0, 0], ax[1, 0], ax[2, 0]
    sq = f" {units['pv']}²" if units["pv"] else ""
    a0.plot(t, e, color=_COLOURS["fit"], lw=0.8, label=f"PV − model (MSE {mse:.3g}{sq})")
    a0.axhspan(-math.sqrt(floor), math.sqrt(floor), color="tab:green", alpha=0.25,
               label=f"± √floor, floor = max(σ̂², q²/12) = {floor:.3g}")
    if q > 0:
        a0.axhline(math.sqrt(q * q / 12), color="tab:green", ls=":", lw=1, label=f"√(q²/12), q = {q:g}")
        a0.axhline(-math.sqrt(q * q / 12), color="tab:green", ls=":", lw=1)
    if np.isfinite(sigma2):
        a0.axhline(math.sqrt(max(sigma2, 0)), color="tab:red", ls="--", lw=1, label=f"σ̂ (noise estimate) = "
                   f"{math.sqrt(max(sigma2, 0)):.3g}")
        a0.axhline(-math.sqrt(max(sigma2, 0)), color="tab:red", ls="--", lw=1)
    a0.set_xlabel(_label("time", units["time"]))
    a0.set_ylabel(_label("error", units["pv"]))
    a0.legend(loc="best", fontsize=8)
    a0.grid(alpha=0.3)
    a0.set_title("Simulation error and the noise floor")

    lags = np.arange(max_lag + 1) * h
    rho = _acf(e, max_lag)
    f_acf = _finding(analysis, "autocorrelation")
    from hotrod_nlp.diagnosis.residuals import Z99

    bound = f_acf.threshold if f_acf is not None else Z99 / math.sqrt(e.size)
    a1.vlines(lags, 0, rho, color=_COLOURS["fit"], lw=1)
    a1.axhspan(-bound, bound, color=_COLOURS["bound"], alpha=0.2, label=f"99 % white bound ±{bound:.3g}")
    a1.set_ylabel("autocorrelation")
    a1.set_xlabel(_label("lag", units["time"]))
    a1.legend(loc="upper right", fontsize=8)
    a1.grid(alpha=0.3)

    du, _, _ = _delayed_moves(analysis)
    if np.any(du != 0):
        ccf = _ccf(e, du, max_lag)
        f_ccf = _finding(analysis, "cross_correlation")
        if f_ccf is not None:
            bound_u = f_ccf.threshold
        else:
            rho_u = _acf(du, max_lag)
            n_eff = e.size / max(1.0 + 2.0 * float(np.sum(rho[1:] * rho_u[1:])), 1e-9)
            bound_u = Z99 / math.sqrt(max(n_eff, 1.0))
        a2.vlines(lags, 0, ccf, color="tab:purple", lw=1)
        a2.axhspan(-bound_u, bound_u, color=_COLOURS["bound"], alpha=0.2,
                   label=f"99 % bound (Bartlett) ±{bound_u:.3g}")
        a2.legend(loc="upper right", fontsize=8)
    a2.set_ylabel("cross-corr. with CV moves")
    a2.set_xlabel(_label("lag after the delayed CV move", units["time"]))
    a2.grid(alpha=0.3)
    png, w, h = _png(fig)
    caption = (f"Top: simulation error of the {fit.model.name.upper()} fit with the noise floor no model can beat "
               f"(floor {floor:.3g}, q²/12 = {q * q / 12:.3g}, σ̂² = {sigma2:.3g}). Middle: its autocorrelation; "
               "bottom: its cross-correlation with the CV moves delayed by the fitted dead time; shaded: the 99 % "
               "bounds of a white error.")
    return Figure("residuals", "residuals", "Residuals", caption, png, w, h)


def _evidence(ax, analysis, finding):
    """Draw the evidence of one residual test on ``ax``; returns a caption."""
    log, fit, units = analysis.log, analysis.fit, _units(analysis.log)
    t = np.asarray(log.time, float)
    pv = np.asarray(log.pv, float)
    e = np.asarray(fit.residuals, float)
    fitted = np.asarray(fit.fitted, float)
    h = float(log.sample_period)
    test = finding.test
    pu, cu, tu = units["pv"], units["cv"], units["time"]
    if test == "resolution":
        k = int(np.argmax(np.abs(np.gradient(fitted))))
        a, b = max(0, k - 60), min(log.n, k + 60)
        ax.plot(t[a:b], pv[a:b], color=_COLOURS["data"], drawstyle="steps-post", label="PV (logged)")
        ax.plot(t[a:b], fitted[a:b], color=_COLOURS["fit"], label="model")
        ax.set_xlabel(_label("time", tu))
        ax.set_ylabel(_label("PV", pu))
        ax.legend(fontsize=7)
        return "120 samples around the fastest PV change: the logged PV moves in whole steps of q."
    if test == "noise":
        d = np.diff(e)
        lim = max(float(np.quantile(np.abs(d), 0.995)), 1e-9)
        ax.hist(d, bins=np.linspace(-lim, lim, 41), color=_COLOURS["fit"], alpha=0.7, density=True,
                label="Δe (first differences)")
        s = math.sqrt(max(2 * finding.statistic, 1e-18))
        x = np.linspace(-lim, lim, 200)
        ax.plot(x, np.exp(-0.5 * (x / s) ** 2) / (s * math.sqrt(2 * math.pi)), color="black",
                label=f"normal, var 2σ̂² (σ̂² = {finding.statistic:.3g})")
        ax.set_xlabel(_label("Δe", pu))
        ax.legend(fontsize=7)
        return "First differences of the error remove the slow model error and keep the white noise: var(Δe)/2 = σ̂²."
    if test == "noise_floor":
        floor, q, sigma2, mse = _noise_levels(analysis)
        names = ["model MSE", "floor", "q²/12", "σ̂²"]
        values = [mse, floor, q * q / 12, sigma2]
        colours = [_COLOURS["fit"], "tab:green", "tab:green", "tab:red"]
        keep = [i for i, v in enumerate(values) if np.isfinite(v) and v > 0]
        ax.barh([names[i] for i in keep], [values[i] for i in keep], color=[colours[i] for i in keep])
        ax.set_xscale("log")
        ax.axvline(finding.threshold * floor, color="black", ls="--", lw=1,
                   label=f"{finding.threshold:g} x floor")
        ax.set_xlabel(_label("variance", f"{pu}²" if pu else ""))
        ax.legend(fontsize=7)
        return f"The model's MSE is {finding.statistic:.3g} x the floor (threshold {finding.threshold:g})."
    if test == "autocorrelation":
        max_lag = _horizon(analysis)
        rho = _acf(e, max_lag)
        ax.vlines(np.arange(max_lag + 1) * h, 0, rho, color=_COLOURS["fit"])
        ax.axhspan(-finding.threshold, finding.threshold, color=_COLOURS["bound"], alpha=0.2, label="99 % bound")
        ax.set_xlabel(_label("lag", tu))
        ax.set_ylabel("autocorrelation")
        ax.legend(fontsize=7)
        return f"Largest autocorrelation {finding.statistic:.3g} against the white bound {finding.threshold:.3g}."
    if test == "cross_correlation":
        du, _, _ = _delayed_moves(analysis)
        max_lag = _horizon(analysis)
        ccf = _ccf(e, du, max_lag)
        ax.vlines(np.arange(max_lag + 1) * h, 0, ccf, color="tab:purple")
        ax.axhspan(-finding.threshold, finding.threshold, color=_COLOURS["bound"], alpha=0.2, label="99 % bound")
        ax.set_xlabel(_label("lag after the delayed CV move", tu))
        ax.set_ylabel("cross-correlation")
        ax.legend(fontsize=7)
        return f"Largest cross-correlation {finding.statistic:.3g} against the bound {finding.threshold:.3g}."
    if test in ("pv_level", "cv_level", "trend"):
        _, cv_delayed, _ = _delayed_moves(analysis)
        variable, name, unit = {"pv_level": (fitted, "model PV", pu), "cv_level": (cv_delayed, "delayed CV", cu),
                                "trend": (t, "time", tu)}[test]
        idx = _thin(log.n)
        ax.scatter(variable[idx], e[idx], s=2, color=_COLOURS["data"], alpha=0.5, label="error")
        centres, means = _bin_means(e, variable)
        ax.plot(centres, means, "o-", color=_COLOURS["bound"], label="bin means")
        ax.axhline(0, color="black", lw=0.8)
        ax.set_xlabel(_label(name, unit))
        ax.set_ylabel(_label("error", pu))
        ax.legend(fontsize=7)
        return (f"Error against {name}: the bin means explain {finding.statistic:.0%} of its variance "
                f"(threshold {finding.threshold:.0%}); a right model has them at zero.")
    if test == "direction":
        slope = np.gradient(fitted, t)
        moving = np.abs(slope) > 1e-3 * (np.ptp(fitted) / max(t[-1] - t[0], h))
        heat, cool = (slope > 0) & moving, (slope < 0) & moving
        groups = [("heating", heat, "tab:red"), ("cooling", cool, "tab:blue"), ("steady", ~moving, "0.5")]
        lim = max(float(np.quantile(np.abs(e), 0.995)), 1e-9)
        bins = np.linspace(-lim, lim, 41)
        for name, mask, colour in groups:
            if mask.any():
                ax.hist(e[mask], bins=bins, alpha=0.5, color=colour, density=True,
                        label=f"{name}: mean {e[mask].mean():+.3g}")
        ax.set_xlabel(_label("error", pu))
        ax.legend(fontsize=7)
        return "Error while the model PV rises (heating), falls (cooling) or holds."
    if test == "reversals":
        cv = np.asarray(log.cv, float)
        _, _, shift = _delayed_moves(analysis)
        moves = np.flatnonzero(np.abs(np.diff(cv)) > 1e-9) + 1
        window = max(1, _horizon(analysis))
        xs, vals, colours = [], [], []
        if moves.size >= 3:
            signs = np.sign(cv[moves] - cv[moves - 1])
            for j in range(1, moves.size):
                a = moves[j] + shift
                b = min(a + window, log.n, (moves[j + 1] + shift) if j + 1 < moves.size else log.n)
                if b > a:
                    xs.append(t[moves[j]])
                    vals.append(float(np.mean(e[a:b]) * signs[j]))
                    colours.append("tab:red" if signs[j] != signs[j - 1] else "tab:blue")
        if xs:
            width = 0.6 * (np.min(np.diff(xs)) if len(xs) > 1 else 1.0)
            ax.bar(xs, vals, width=width, color=colours)
            from matplotlib.patches import Patch

            ax.legend(handles=[Patch(color="tab:red", label="after a reversal"),
                               Patch(color="tab:blue", label="same direction")], fontsize=7)
        else:
            ax.text(0.5, 0.5, "no reversals in the record", ha="center", va="center", transform=ax.transAxes)
        ax.axhline(0, color="black", lw=0.8)
        ax.set_xlabel(_label("time of the CV move", tu))
        ax.set_ylabel(_label("mean error x sign of move", pu))
        return "Mean error after each CV move, signed by the move: backlash makes moves after a reversal fall short."
    ax.plot(t, e, color=_COLOURS["fit"], lw=0.8)
    ax.set_xlabel(_label("time", tu))
    ax.set_ylabel(_label("error", pu))
    return "Simulation error against time."


def _figure_finding(analysis, finding) -> Figure:
    fig, ax = _new_figure("finding")
    a = ax[0, 0]
    caption = _evidence(a, analysis, finding)
    a.grid(alpha=0.3)
    a.set_title(f"{finding.test} [{finding.verdict}]", fontsize=10)
    png, w, h = _png(fig)
    return Figure(f"finding_{finding.test}", "diagnosis", finding.test, caption, png, w, h)


def validation_split(n: int) -> int:
    """First sample of the validation half: the diagnosis splits the record in time at ``n // 2``."""
    return n // 2


def _validation_fits(analysis, progress):
    """Baseline and extended model fitted on the first half only (weights 0 on the second half).

    The diagnosis keeps its first fold's fits (``baseline_validation_fit`` and each
    candidate's ``validation_fit``) and the figure shows those; when they are absent
    (a candidate that did not reach validation) the first fold is refitted here with
    the same public pieces (same start, same weights).
    """
    from hotrod_nlp.diagnosis.diagnose import fit_candidate
    from hotrod_nlp.ident.models import SOPDT
    from hotrod_nlp.ident.shooting import fit

    d, log = analysis.diagnosis, analysis.log
    winner = d.candidate(d.cause) if d.cause != "none" else None
    if winner is None and d.candidates:
        winner = min(d.candidates, key=lambda c: c.aic)
    split = validation_split(log.n)
    # the diagnosis keeps its first fold's fits: show exactly what it measured
    kept = getattr(winner, "validation_fit", None) if winner is not None else None
    if getattr(d, "baseline_validation_fit", None) is not None and (winner is None or kept is not None):
        return split, d.baseline_validation_fit, winner, kept
    w = np.zeros(log.n)
    w[:split] = 1.0
    progress("report: validation figure (baseline fitted on the first half)")
    base = fit(log, SOPDT, start=dict(analysis.fit.params), weights=w)
    ext = None
    if winner is not None:
        progress(f"report: validation figure ({winner.cause} fitted on the first half)")
        ext, _, _ = fit_candidate(log, winner.cause, dict(winner.params), weights=w)
    return split, base, winner, ext


def _figure_validation(analysis, progress) -> Figure | None:
    log, units = analysis.log, _units(analysis.log)
    split, base, winner, ext = _validation_fits(analysis, progress)
    t = np.asarray(log.time, float)
    pv = np.asarray(log.pv, float)
    sl = slice(split, log.n)
    fig, ax = _new_figure("validation", 2, 1, sharex=True, gridspec_kw={"height_ratios": [2.2, 1]})
    top, bottom = ax[0, 0], ax[1, 0]
    top.plot(t[sl], pv[sl], color=_COLOURS["data"], drawstyle="steps-post", label="PV (logged, not fitted)")
    mse_b = float(np.mean((pv[sl] - base.fitted[sl]) ** 2))
    top.plot(t[sl], base.fitted[sl], color=_COLOURS["fit"], lw=1.4,
             label=f"baseline SOPDT (validation MSE {mse_b:.3g})" + ("" if base.success else " — FAILED"))
    bottom.plot(t[sl], pv[sl] - base.fitted[sl], color=_COLOURS["fit"], lw=0.8, label="baseline error")
    caption = (f"Validation half (samples {split}..{log.n - 1}): every model here was fitted on the first half "
               f"only (t < {t[split]:g} {units['time']}) and simulated over the whole record from the CV; ")
    if ext is not None:
        mse_e = float(np.mean((pv[sl] - ext.fitted[sl]) ** 2))
        top.plot(t[sl], ext.fitted[sl], color=_COLOURS["extended"], lw=1.4, ls="--",
                 label=f"extended: {winner.cause} (validation MSE {mse_e:.3g})" + ("" if ext.success else " — FAILED"))
        bottom.plot(t[sl], pv[sl] - ext.fitted[sl], color=_COLOURS["extended"], lw=0.8,
                    label=f"{winner.cause} error")
        caption += (f"the extended model ({winner.cause}) has validation MSE {mse_e:.3g} against the baseline's "
                    f"{mse_b:.3g} on this fold.")
    else:
        caption += "no candidate extension was fitted."
    top.set_ylabel(_label("PV", units["pv"]))
    top.legend(fontsize=8, loc="best")
    top.grid(alpha=0.3)
    top.set_title("Out of sample: fitted on the first half, shown on the second")
    bottom.axhline(0, color="black", lw=0.8)
    bottom.set_ylabel(_label("error", units["pv"]))
    bottom.set_xlabel(_label("time", units["time"]))
    bottom.legend(fontsize=8, loc="best")
    bottom.grid(alpha=0.3)
    png, w, h = _png(fig)
    return Figure("validation", "validation", "Validation", caption, png, w, h)


def _figure_closed_loop(analysis) -> Figure:
    tuning, units = analysis.tuning, _units(analysis.log)
    scale = float(getattr(tuning, "time_unit_s", 1.0) or 1.0)
    fig, ax = _new_figure("closed_loop", 2, 1, sharex=True, gridspec_kw={"height_ratios": [1.6, 1]})
    top, bottom = ax[0, 0], ax[1, 0]
    runs = [(f"tuned: λ = {tuning.lambda_min:.3g} min", tuning.best, _COLOURS["tuned"], 2.0, "-")]
    runs += [(b.name, b, _BASELINE_COLOURS[i % len(_BASELINE_COLOURS)], 1.1, "--")
             for i, b in enumerate(tuning.baselines)]
    for label, cand, colour, lw, ls in runs:
        r = cand.closed_loop
        t = np.asarray(r.time, float) * scale
        top.plot(t, r.pv, color=colour, lw=lw, ls=ls, label=f"{label} (IAE {r.iae:.4g})")
        bottom.plot(t, r.cv, color=colour, lw=lw, ls=ls, drawstyle="steps-post")
    r0 = tuning.best.closed_loop
    top.plot(np.asarray(r0.time, float) * scale, r0.sp, color=_COLOURS["sp"], lw=1.0, ls=":", label="setpoint")
    lo, hi = tuning.limits["cv_limits"]
    for v in (lo, hi):
        bottom.axhline(v, color=_COLOURS["bound"], lw=1.0, ls=":")
    bottom.text(0.99, 0.02, f"CV limits {lo:g}–{hi:g} {units['cv']}", transform=bottom.transAxes, ha="right",
                va="bottom", fontsize=8, color=_COLOURS["bound"])
    top.set_ylabel(_label("PV", units["pv"]))
    top.legend(fontsize=8, loc="lower right")
    top.grid(alpha=0.3)
    top.set_title(f"Setpoint step {tuning.start_pv:g} → {tuning.setpoint:g} on the identified model")
    bottom.set_ylabel(_label("CV", units["cv"]))
    bottom.set_xlabel("time (s)")
    bottom.grid(alpha=0.3)
    png, w, h = _png(fig)
    caption = (f"Closed loop simulated on the fitted {analysis.fit.model.name.upper()}: the optimised λ "
               f"(active constraint: {tuning.active_constraint}"
               + ("" if tuning.feasible else "; no λ met every constraint, least violation shown")
               + ") against the baseline tunings, with the CV clamped to its limits.")
    return Figure("closed_loop", "closed_loop", "Closed loop", caption, png, w, h)


def make_figures(analysis, *, progress: Callable[[str], None] | None = None, validation: bool = True) -> tuple:
    """Every figure the analysis supports, as :class:`Figure` objects (nothing written).

    ``validation=False`` skips the validation figure (it refits two models on half the record).
    """
    say = progress or (lambda message: None)
    out = []
    say("report: figures")
    out.append(_figure_data_model(analysis))
    if analysis.fit is not None:
        out.append(_figure_residuals(analysis))
    if analysis.diagnosis is not None and analysis.fit is not None:
        out += [_figure_finding(analysis, f) for f in analysis.diagnosis.findings]
        if validation:
            fig = _figure_validation(analysis, say)
            if fig is not None:
                out.append(fig)
    if analysis.tuning is not None:
        out.append(_figure_closed_loop(analysis))
    return tuple(out)


# ----------------------------------------------------------------------------- tables


def _param_unit(name, units):
    pu, cu, tu = units["pv"], units["cv"], units["time"]
    return {"gain": f"{pu}/{cu}" if pu else f"1/{cu}", "tau1": tu, "tau2": tu, "tau3": tu, "dead_time": tu,
            "ambient": pu, "loss_quadratic": f"1/{pu}" if pu else "", "cv_exponent": "", "backlash_width": cu,
            "cv_saturation": cu, "ambient_rate": f"{pu}/{tu}", "tau1_cool": tu}.get(name, "")


def _tables(analysis):
    """``{section: [(title, header, rows, note)]}`` for the table sections."""
    units = _units(analysis.log)
    tables = {s: [] for s in ("parameters", "candidates", "pid", "plc")}
    fit = analysis.fit
    if fit is not None:
        names = list(fit.model.parameter_names) + ["dead_time"]
        rows = [[n, _fmt(fit.params[n], 6), _fmt(fit.stderr.get(n), 3), _fmt(fit.stderr_white.get(n), 3),
                 _param_unit(n, units)] for n in names]
        tables["parameters"].append((
            f"{fit.model.name.upper()} by multiple shooting ({'converged' if fit.success else 'FAILED'}: "
            f"{fit.solver.status}, {fit.solver.iterations} iterations)",
            ["parameter", "value", "std. error", "std. error (Gauss-Newton, white)", "unit"], rows,
            f"MSE {fit.mse:.4g} over {fit.n} samples. Standard errors are autocorrelation-robust (see docs/fit.md);"
            " the Gauss-Newton column assumes a white error."
            + "".join(f" Warning [{i}]: {t}" for i, t in fit.warnings)))
    d = analysis.diagnosis
    if d is not None and d.cause != "none":
        c = d.candidate(d.cause)
        rows = [[n, _fmt(v, 6), _fmt(c.stderr.get(n), 3), _param_unit(n, units)] for n, v in c.params.items()]
        tables["parameters"].append((f"extended model: {c.cause}", ["parameter", "value", "std. error", "unit"],
                                     rows, f"MSE {c.mse:.4g}, validation MSE {_fmt(c.validation_mse)}."))
    if analysis.arx is not None:
        b = analysis.arx.best
        rows = [["T", str(b.T), "samples"], ["d", str(b.d), "samples"], ["gain", _fmt(b.gain, 6), _param_unit("gain", units)],
                ["tau (fast, slow)", ", ".join(_fmt(x, 6) for x in b.tau), units["time"]],
                ["ambient", _fmt(b.ambient, 6), units["pv"]], ["implied dead time", _fmt(b.dead_time, 4), units["time"]],
                ["worksheet ISE (decimated)", _fmt(b.ise, 6), ""], ["mse_1s (whole record)", _fmt(b.mse_1s, 6), ""]]
        tables["parameters"].append(("ARX, T and d chosen automatically (criterion mse_1s)",
                                     ["quantity", "value", "unit"], rows, analysis.arx.rule))
    if analysis.seed is not None:
        s = analysis.seed
        a = s.arx
        rows = [["theta", ", ".join(_fmt(x, 7) for x in a.theta)], ["ISE", _fmt(a.ise, 7)],
                ["gain G", _fmt(a.gain, 6)], ["tau (s)", ", ".join(_fmt(x, 7) for x in a.tau)],
                ["ambient Ta", _fmt(a.ambient, 7)],
                [f"PID at λ = {s.lam:g} min", f"K {_fmt(s.pid.k, 7)}, Ti {_fmt(s.pid.ti, 7)} min, "
                                              f"Td {_fmt(s.pid.td, 7)} min"],
                ["ISE of the 1 s simulation", _fmt(s.ise_1s, 7)], ["RS500 Kc", _fmt(s.rs500_kc, 7)]]
        tables["parameters"].append((f"the seed worksheet as written (T = {a.T}, d = {a.d})", ["quantity", "value"],
                                     rows, "" if a.physical else f"not physical: {a.problem}"))
    if d is not None:
        from hotrod_nlp.diagnosis.diagnose import EFFECT_PARAMETER

        b = d.baseline
        val_b = b.get("validation_mse")
        rows = [["sopdt (baseline)", "–", _fmt(b["mse"]), "1", _fmt(val_b), "1" if val_b else "–", "0", "–", "–",
                 "baseline"]]
        for c in d.candidates:
            name = EFFECT_PARAMETER[c.cause]
            vr = c.validation_mse / val_b if (c.validation_mse is not None and val_b) else None
            rows.append([c.cause, _fmt(c.score, 3), _fmt(c.mse), _fmt(c.mse / b["mse"] if b["mse"] else None, 3),
                         _fmt(c.validation_mse), _fmt(vr, 3), _fmt(c.aic - b["aic"], 5),
                         f"{name} = {_fmt(c.params.get(name))} ± {_fmt(c.stderr.get(name), 2)}",
                         "yes" if c.significant else "no", c.reason])
        note = (f"Named cause: {d.cause}. " + d.explanation
                + (f" Experiment that would separate them: {d.suggested_experiment}" if d.suggested_experiment else ""))
        tables["candidates"].append((
            "candidate extensions (ranked cheaply, the best fitted fully, validated on held-out halves)",
            ["model", "rank score", "MSE", "MSE ratio", "validation MSE", "validation ratio", "ΔAIC", "effect",
             "significant", "verdict"], rows, note))
        not_fitted = [f"{c} ({_fmt(s, 3)})" for c, s in d.ranking if d.candidate(c) is None]
        if not_fitted:
            tables["candidates"].append(("ranked but not fitted (remaining error fraction)", ["candidates"],
                                         [[", ".join(not_fitted)]], ""))
    t = analysis.tuning
    if t is not None:
        rows = []
        for cand in (t.best,) + tuple(t.baselines):
            r = cand.closed_loop
            rows.append([cand.name, _fmt(cand.lambda_min), _fmt(cand.pid.kc, 5), _fmt(cand.pid.ti_min, 5),
                         _fmt(cand.pid.td_min, 5), _fmt(r.iae, 5), _fmt(r.overshoot_pct, 3), _fmt(r.max_cv, 4),
                         _fmt(r.min_cv, 4), _fmt(r.saturated_s, 3), _fmt(cand.ms, 3), ", ".join(cand.violates) or "–"])
        tables["pid"].append((
            f"PID (ideal form, Kc in {units['cv']} per {units['pv'] or 'PV unit'}, times in minutes)",
            ["tuning", "λ (min)", "Kc", "Ti (min)", "Td (min)", "IAE", "overshoot %", "CV max", "CV min",
             "saturated (s)", "Ms", "violates"], rows,
            f"Setpoint step {t.start_pv:g} → {t.setpoint:g}; λ valid up to {t.lambda_max_min:.4g} min; active "
            f"constraint: {t.active_constraint}" + ("" if t.feasible else " (no λ meets every constraint)")
            + ". See docs/tune.md."))
    plc = analysis.plc
    if plc:
        rs = plc["rs500"]
        rows = [["RSLogix 500 PID", "Kc (unitless)", _fmt(rs["kc"], 6)], ["", "Ti (min/repeat)", _fmt(rs["ti_min"], 6)],
                ["", "Td (min)", _fmt(rs["td_min"], 6)], ["", "loop update (s)", _fmt(rs["update_s"], 4)],
                ["", "words (RG = 1)", ", ".join(f"{k} {v}" for k, v in rs["words_rg1"].items())],
                ["", "in range", _fmt(rs["in_range"])]]
        for key, title in (("logix_pid", "Logix PID"), ("logix_pide", "Logix PIDE")):
            block = plc.get(key) or {}
            for form in ("dependent", "independent"):
                for name, value in (block.get(form) or {}).items():
                    rows.append([f"{title} ({form})", name, _fmt(value, 6)])
        rows.append(["control action", "", str(plc.get("action", ""))])
        tables["plc"].append(("PLC instruction settings", ["instruction", "setting", "value"], rows,
                              f"PV span {plc.get('pv_span')} (PV units per 16384 counts for the RS500). See docs/tune.md."))
    return tables


# ----------------------------------------------------------------------------- text


_TITLES = {"overview": "Overview", "data": "Data and models", "residuals": "What the model gets wrong: residuals",
           "diagnosis": "Diagnosis: findings and their evidence", "validation": "Extended model out of sample",
           "closed_loop": "Tuned closed loop", "parameters": "Parameters", "candidates": "Candidate models",
           "pid": "PID settings", "plc": "PLC settings"}

_STAGE_OF = {"residuals": "fit", "diagnosis": "diagnosis", "validation": "diagnosis", "closed_loop": "tuning",
             "candidates": "diagnosis", "pid": "tuning", "plc": "tuning"}


def _overview(analysis) -> list[str]:
    log = analysis.log
    units = _units(log)
    out = [f"Log {log.source}: {log.n} samples at {log.sample_period:g} {units['time']}, CV "
           f"{np.min(log.cv):g}–{np.max(log.cv):g} {units['cv']}, PV {np.min(log.pv):g}–{np.max(log.pv):g} "
           f"{units['pv']}."]
    if analysis.fit is not None:
        f = analysis.fit
        p = f.params
        out.append(f"{f.model.name.upper()} ({'converged' if f.success else 'did NOT converge'}): gain "
                   f"{_fmt(p.get('gain'))}, tau1 {_fmt(p.get('tau1'))}, tau2 {_fmt(p.get('tau2'))}, dead time "
                   f"{_fmt(p.get('dead_time'))} {units['time']}, ambient {_fmt(p.get('ambient'))}; MSE {f.mse:.4g}.")
    d = analysis.diagnosis
    if d is not None:
        out.append(f"Diagnosis: cause = {d.cause}. {d.explanation}")
    t = analysis.tuning
    if t is not None:
        out.append(f"Tuned PID: Kc {t.pid.kc:.4g}, Ti {t.pid.ti_min:.4g} min, Td {t.pid.td_min:.4g} min at "
                   f"λ = {t.lambda_min:.4g} min (active constraint {t.active_constraint}).")
    if analysis.plc:
        rs = analysis.plc["rs500"]
        out.append(f"RS500 PID: Kc {rs['kc']:.4g}, Ti {rs['ti_min']:.4g} min/repeat, Td {rs['td_min']:.4g} min, "
                   f"update {rs['update_s']:g} s.")
    for stage, reason in analysis.errors.items():
        out.append(f"Stage {stage} not run or failed: {reason}")
    if analysis.seconds:
        out.append("Time per stage: " + ", ".join(f"{k} {v:.2f} s" for k, v in analysis.seconds.items()) + ".")
    return out


def _missing(analysis, section):
    stage = _STAGE_OF.get(section)
    if stage is None or getattr(analysis, stage, None) is not None:
        return None
    reason = analysis.errors.get(stage)
    if reason is None and stage == "diagnosis" and analysis.fit is not None and analysis.fit.success:
        reason = "the diagnosis was not run (--no-diagnose, or no converged fit to diagnose)"
    return f"Not available: the {stage} stage did not run" + (f" ({reason})." if reason else ".")


# ----------------------------------------------------------------------------- writers


_CSS = """body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1080px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;
margin-top:2em}figure{margin:1em 0}figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.9em;color:#444}table{border-collapse:collapse;margin:.6em 0;font-size:.9em}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:left;vertical-align:top}th{background:#f4f4f4}
.finding{display:flex;gap:1em;align-items:flex-start;border-top:1px solid #eee;padding:.6em 0}
.finding figure{flex:0 0 600px;margin:0}.finding .text{flex:1}.fail{color:#b00020;font-weight:bold}
.pass{color:#1b5e20;font-weight:bold}.info{color:#555;font-weight:bold}.note{color:#555;font-size:.9em}"""


def _html_table(title, header, rows, note):
    e = html.escape
    out = [f"<h3>{e(title)}</h3>", "<table>", "<tr>" + "".join(f"<th>{e(h)}</th>" for h in header) + "</tr>"]
    out += ["<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in row) + "</tr>" for row in rows]
    out.append("</table>")
    if note:
        out.append(f'<p class="note">{e(note)}</p>')
    return "\n".join(out)


def _html_figure(fig):
    e = html.escape
    return (f'<figure id="fig-{e(fig.name)}"><img src="{fig.data_uri()}" width="{fig.width}" height="{fig.height}" '
            f'alt="{e(fig.title)}"><figcaption>{e(fig.caption)}</figcaption></figure>')


def _render_html(analysis, figures, tables, title):
    e = html.escape
    by_section = {}
    for f in figures:
        by_section.setdefault(f.section, []).append(f)
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f"<title>{e(title)}</title>", f"<style>{_CSS}</style></head><body>", f"<h1>{e(title)}</h1>",
             "<nav><p>" + " · ".join(f'<a href="#{s}">{e(_TITLES[s])}</a>' for s in SECTIONS) + "</p></nav>"]
    for section in SECTIONS:
        parts.append(f'<section id="{section}">')
        parts.append(f"<h2>{e(_TITLES[section])}</h2>")
        missing = _missing(analysis, section)
        if missing:
            parts.append(f'<p class="note">{e(missing)}</p>')
        if section == "overview":
            parts += [f"<p>{e(p)}</p>" for p in _overview(analysis)]
        elif section == "diagnosis" and analysis.diagnosis is not None:
            d = analysis.diagnosis
            figs = {f.name: f for f in by_section.get("diagnosis", [])}
            parts.append(f"<p><strong>Named cause: {e(d.cause)}</strong>. {e(d.explanation)}</p>")
            for finding in d.findings:
                fig = figs.get(f"finding_{finding.test}")
                parts.append(f'<div class="finding" id="finding-{e(finding.test)}">')
                if fig is not None:
                    parts.append(_html_figure(fig))
                parts.append(f'<div class="text"><p><span class="{e(finding.verdict)}">{e(finding.verdict)}</span> '
                             f"<code>{e(finding.test)}</code></p><p>{e(finding.text)}</p>"
                             f'<p class="note">statistic {e(_fmt(finding.statistic))}, threshold '
                             f"{e(_fmt(finding.threshold))}</p></div></div>")
        else:
            parts += [_html_figure(f) for f in by_section.get(section, [])]
        for table in tables.get(section, []):
            parts.append(_html_table(*table))
        parts.append("</section>")
    parts.append('<p class="note">Written by hotrod_nlp (hotrod report). Method: docs/method.md.</p>')
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def _md_cell(text):
    return str(text).replace("|", "\\|").replace("\n", " ")


def _md_table(title, header, rows, note):
    out = [f"### {title}", "", "| " + " | ".join(_md_cell(h) for h in header) + " |",
           "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows]
    if note:
        out += ["", note]
    return "\n".join(out) + "\n"


def _md_figure(fig):
    return f"![{fig.title}]({fig.filename})\n\n*{fig.caption}*\n"


def _render_md(analysis, figures, tables, title):
    by_section = {}
    for f in figures:
        by_section.setdefault(f.section, []).append(f)
    parts = [f"# {title}", ""]
    for section in SECTIONS:
        parts += [f'<a id="{section}"></a>', "", f"## {_TITLES[section]}", ""]
        missing = _missing(analysis, section)
        if missing:
            parts += [missing, ""]
        if section == "overview":
            for p in _overview(analysis):
                parts += [p, ""]
        elif section == "diagnosis" and analysis.diagnosis is not None:
            d = analysis.diagnosis
            figs = {f.name: f for f in by_section.get("diagnosis", [])}
            parts += [f"**Named cause: {d.cause}.** {d.explanation}", ""]
            for finding in d.findings:
                parts += [f"#### `{finding.test}` — {finding.verdict}", "", finding.text, "",
                          f"statistic {_fmt(finding.statistic)}, threshold {_fmt(finding.threshold)}", ""]
                fig = figs.get(f"finding_{finding.test}")
                if fig is not None:
                    parts.append(_md_figure(fig))
        else:
            parts += [_md_figure(f) for f in by_section.get(section, [])]
        for table in tables.get(section, []):
            parts.append(_md_table(*table))
    return "\n".join(parts) + "\n"


def check_output(out_dir, format: str = "html") -> Path:
    """Refuse a bad output folder or format before any work is done; returns the folder as a Path."""
    from hotrod_nlp.errors import OptionError

    if format not in ("html", "md"):
        raise OptionError(f"unknown report format {format!r} (fix: --format html or --format md)")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise OptionError(f"{out_dir} exists and is not a folder (fix: choose another -o DIR)")
    return out_dir


def write_report(analysis, out_dir, *, format: str = "html", title: str | None = None,
                 progress: Callable[[str], None] | None = None, validation: bool = True,
                 figures: tuple | None = None) -> Report:
    """Write the report of ``analysis`` to ``out_dir``: the PNG figures and ``report.html`` or ``report.md``.

    Parameters
    ----------
    analysis : hotrod_nlp.workflows.pipeline.Analysis
    out_dir : path
        Created if needed; files in it are replaced atomically.
    format : {"html", "md"}
        HTML embeds the figures (self-contained); markdown links the PNGs.
    title : str, optional
        Default: "hotrod report: <log name>".
    progress : callable, optional
        One line per step (the CLI prints it on stderr).
    validation : bool
        Draw the validation figure (refits the baseline and the extended model on half the record).
    figures : tuple of Figure, optional
        Figures already made by :func:`make_figures` (e.g. to write both formats from one set).

    Returns
    -------
    Report
    """
    from hotrod_nlp.io import write_atomic

    out_dir = check_output(out_dir, format)
    title = title or f"hotrod report: {Path(str(analysis.log.source)).name}"
    if figures is None:
        figures = make_figures(analysis, progress=progress, validation=validation)
    paths = []
    for fig in figures:
        paths.append(str(write_atomic(out_dir / fig.filename, fig.png)))
    tables = _tables(analysis)
    if format == "html":
        text = _render_html(analysis, figures, tables, title)
    else:
        text = _render_md(analysis, figures, tables, title)
    path = write_atomic(out_dir / f"report.{format}", text)
    notes = tuple(m for m in (_missing(analysis, s) for s in SECTIONS) if m)
    return Report(path=str(path), figures=tuple(paths), format=format, sections=SECTIONS,
                  notes=tuple(dict.fromkeys(notes)))
