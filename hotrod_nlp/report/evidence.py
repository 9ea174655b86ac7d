"""The evidence of each residual finding, drawn as the residual test declares it.

A residual test of :mod:`hotrod_nlp.diagnosis.residuals` returns its finding with an
:class:`~hotrod_nlp.diagnosis.residuals.Evidence`: a ``kind`` and the data of its figure (the
statistic's own arrays, bounds and bins).  The report recomputes nothing: it draws that data
with the drawer registered for the kind (:data:`DRAWERS`), so a new residual test that declares
an existing kind needs no edit here, and a new kind is one drawer.

:func:`findings_of` gives the findings of an analysis: the diagnosis' when it ran, else the same
registered tests run on the fit.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from hotrod_nlp.diagnosis.residuals import fit_findings
from hotrod_nlp.report.canvas import COLOURS, Figure, new_figure, png_bytes
from hotrod_nlp.report.formatting import axis_label, log_units

__all__ = ["DRAWERS", "findings_of", "finding", "draw_evidence", "figure_finding"]

#: At most this many points in a scatter plot.
MOST_POINTS = 4000
#: Histogram bins of the error plots, and the quantile of |value| that bounds them.
HISTOGRAM_BINS = 41
HISTOGRAM_QUANTILE = 0.995
#: Points of the normal density drawn over a histogram.
DENSITY_POINTS = 200
#: Bar width as a fraction of the shortest spacing between bars.
BAR_FILL = 0.6


def findings_of(analysis) -> tuple:
    """The residual findings of ``analysis``: the diagnosis' own, else the registered tests on its fit."""
    if analysis.diagnosis is not None:
        return tuple(analysis.diagnosis.findings)
    if analysis.fit is None:
        return ()
    return tuple(fit_findings(analysis.log, analysis.fit))


def finding(findings, test: str):
    """The finding of residual test ``test`` in ``findings``, or None."""
    return next((f for f in findings if f.test == test), None)


def _thin(n, most=MOST_POINTS):
    """Indices for a scatter plot of at most ``most`` points (evenly spaced)."""
    return np.unique(np.linspace(0, n - 1, min(n, most)).astype(int))


def _histogram_bins(values):
    lim = max(float(np.quantile(np.abs(values), HISTOGRAM_QUANTILE)), 1e-9) if np.size(values) else 1.0
    return lim, np.linspace(-lim, lim, HISTOGRAM_BINS)


# ----------------------------------------------------------------------------- one drawer per kind


def _draw_window(ax, data, units, finding):
    ax.plot(data["time"], data["pv"], color=COLOURS["data"], drawstyle="steps-post", label="PV (logged)")
    ax.plot(data["time"], data["model"], color=COLOURS["fit"], label="model")
    ax.set_xlabel(axis_label("time", units["time"]))
    ax.set_ylabel(axis_label("PV", units["pv"]))
    ax.legend(fontsize=7)


def _draw_difference_histogram(ax, data, units, finding):
    d, sigma2 = data["differences"], data["noise"]
    lim, bins = _histogram_bins(d)
    ax.hist(d, bins=bins, color=COLOURS["fit"], alpha=0.7, density=True, label="Δe (first differences)")
    sd = math.sqrt(max(2 * sigma2, 1e-18))
    x = np.linspace(-lim, lim, DENSITY_POINTS)
    ax.plot(x, np.exp(-0.5 * (x / sd) ** 2) / (sd * math.sqrt(2 * math.pi)), color="black",
            label=f"normal, var 2σ̂² (σ̂² = {sigma2:.3g})")
    ax.set_xlabel(axis_label("Δe", units["pv"]))
    ax.legend(fontsize=7)


def _draw_variance_levels(ax, data, units, finding):
    names = ["model MSE", "floor", "q²/12", "σ̂²"]
    values = [data["mse"], data["floor"], data["quantisation"], data["noise"]]
    colours = [COLOURS["fit"], "tab:green", "tab:green", "tab:red"]
    keep = [i for i, v in enumerate(values) if np.isfinite(v) and v > 0]
    ax.barh([names[i] for i in keep], [values[i] for i in keep], color=[colours[i] for i in keep])
    ax.set_xscale("log")
    ax.axvline(finding.threshold * data["floor"], color="black", ls="--", lw=1, label=f"{finding.threshold:g} x floor")
    pu = units["pv"]
    ax.set_xlabel(axis_label("variance", f"{pu}²" if pu else ""))
    ax.legend(fontsize=7)


def _draw_correlation(ax, data, units, finding, colour=None):
    colour = colour or (COLOURS["fit"] if finding.test == "autocorrelation" else "tab:purple")
    ax.vlines(data["lag"], 0, data["value"], color=colour)
    ax.axhspan(-data["bound"], data["bound"], color=COLOURS["bound"], alpha=0.2, label="99 % bound")
    ax.set_xlabel(axis_label(data["xlabel"], units["time"]))
    ax.set_ylabel(data["ylabel"])
    ax.legend(fontsize=7)


def _draw_binned(ax, data, units, finding):
    variable, e = data["variable"], data["error"]
    idx = _thin(variable.size)
    ax.scatter(variable[idx], e[idx], s=2, color=COLOURS["data"], alpha=0.5, label="error")
    ax.plot(data["centres"], data["means"], "o-", color=COLOURS["bound"], label="bin means")
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xlabel(axis_label(data["name"], units.get(data["unit_role"], "")))
    ax.set_ylabel(axis_label("error", units["pv"]))
    ax.legend(fontsize=7)


def _draw_grouped_histogram(ax, data, units, finding):
    e = data["error"]
    _, bins = _histogram_bins(e)
    for name, mask, colour in data["groups"]:
        if mask.any():
            ax.hist(e[mask], bins=bins, alpha=0.5, color=colour, density=True, label=f"{name}: mean {e[mask].mean():+.3g}")
    ax.set_xlabel(axis_label("error", units["pv"]))
    ax.legend(fontsize=7)


def _draw_signed_bars(ax, data, units, finding):
    xs, vals, reversal = data["time"], data["value"], data["reversal"]
    if xs.size:
        width = BAR_FILL * (np.min(np.diff(xs)) if xs.size > 1 else 1.0)
        ax.bar(xs, vals, width=width, color=np.where(reversal, "tab:red", "tab:blue"))
        # lazy: matplotlib is heavy; it is loaded by the time a figure is drawn (report.canvas)
        from matplotlib.patches import Patch

        ax.legend(handles=[Patch(color="tab:red", label="after a reversal"),
                           Patch(color="tab:blue", label="same direction")], fontsize=7)
    else:
        ax.text(0.5, 0.5, "no reversals in the record", ha="center", va="center", transform=ax.transAxes)
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xlabel(axis_label("time of the CV move", units["time"]))
    ax.set_ylabel(axis_label("mean error x sign of move", units["pv"]))


#: Evidence kind -> drawer ``(ax, data, units, finding)``.
DRAWERS: dict[str, Callable] = {
    "window": _draw_window,
    "difference_histogram": _draw_difference_histogram,
    "variance_levels": _draw_variance_levels,
    "correlation": _draw_correlation,
    "binned": _draw_binned,
    "grouped_histogram": _draw_grouped_histogram,
    "signed_bars": _draw_signed_bars,
}


def _draw_error(ax, analysis):
    """A finding without evidence: the simulation error against time."""
    units = log_units(analysis.log)
    ax.plot(np.asarray(analysis.log.time, float), np.asarray(analysis.fit.residuals, float), color=COLOURS["fit"],
            lw=0.8)
    ax.set_xlabel(axis_label("time", units["time"]))
    ax.set_ylabel(axis_label("error", units["pv"]))
    return "Simulation error against time."


def draw_evidence(ax, analysis, finding):
    """Draw the evidence the residual test declared for ``finding`` on ``ax``; returns its caption."""
    evidence = finding.evidence
    if evidence is None or evidence.kind not in DRAWERS:
        return _draw_error(ax, analysis)
    DRAWERS[evidence.kind](ax, evidence.data, log_units(analysis.log), finding)
    return evidence.caption


def figure_finding(analysis, finding) -> Figure:
    """The finding's figure, ``finding_<test>.png`` of the diagnosis section."""
    fig, ax = new_figure("finding")
    a = ax[0, 0]
    caption = draw_evidence(a, analysis, finding)
    a.grid(alpha=0.3)
    a.set_title(f"{finding.test} [{finding.verdict}]", fontsize=10)
    png, w, h = png_bytes(fig)
    return Figure(f"finding_{finding.test}", "diagnosis", finding.test, caption, png, w, h)
