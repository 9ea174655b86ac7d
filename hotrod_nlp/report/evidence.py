"""The evidence of each residual finding: one small figure per test of :mod:`hotrod_nlp.diagnosis.residuals`.

The plots recompute, from the log and the fitted simulation, the quantities each
residual test measures (the definitions are in :mod:`hotrod_nlp.diagnosis.residuals`;
the bounds are taken from the findings themselves): the autocorrelation and the
cross-correlation with the delayed CV moves over the correlation horizon, the bin
means of the error against a variable, the noise levels.  The residuals figure of
:mod:`hotrod_nlp.report.figures` uses the same statistics.

:func:`draw_evidence` draws one finding on an axes (one drawer per test id, in
:data:`_DRAWERS`); :func:`figure_finding` makes the finding's :class:`Figure`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hotrod_nlp.diagnosis.residuals import noise_floor
from hotrod_nlp.report.canvas import COLOURS, Figure, new_figure, png_bytes
from hotrod_nlp.report.formatting import axis_label, log_units

__all__ = ["acf", "horizon", "delayed_moves", "ccf", "bin_means", "noise_levels", "draw_evidence",
           "figure_finding"]

#: Bins of the error-against-a-variable plots (as the residual tests bin them).
BINS = 6
#: At most this many points in a scatter plot.
MOST_POINTS = 4000
#: Samples either side of the fastest PV change in the resolution plot.
RESOLUTION_WINDOW = 60
#: Histogram bins of the error plots, and the quantile of |value| that bounds them.
HISTOGRAM_BINS = 41
HISTOGRAM_QUANTILE = 0.995
#: A model PV slope below this fraction of (PV range / record length) counts as holding.
STEADY_SLOPE_FRACTION = 1e-3
#: Shortest correlation horizon, samples; and the horizon is at most n / HORIZON_DIVISOR.
MIN_HORIZON = 3
HORIZON_DIVISOR = 4
#: Without fitted lags the horizon is the record's duration over this.
HORIZON_RECORD_DIVISOR = 20.0
#: Smallest CV change that counts as a move.
MOVE_TOLERANCE = 1e-9


# ----------------------------------------------------------------------------- the statistics


def acf(x, max_lag):
    """Autocorrelation of ``x`` at lags 0..``max_lag``."""
    x = np.asarray(x, float) - np.mean(x)
    denom = float(np.dot(x, x)) or 1.0
    n = x.size
    return np.array([float(np.dot(x[: n - k], x[k:])) / denom for k in range(max_lag + 1)])


def horizon(analysis):
    """Correlation horizon in samples, as the residual tests choose it (sum of the lags, capped at n/4)."""
    log, fit = analysis.log, analysis.fit
    h = float(log.sample_period)
    lag = sum(fit.params.get(k, 0.0) for k in ("tau1", "tau2", "tau3"))
    span = lag if lag > 0 else (log.time[-1] - log.time[0]) / HORIZON_RECORD_DIVISOR
    return int(min(max(MIN_HORIZON, round(span / h)), log.n // HORIZON_DIVISOR))


def delayed_moves(analysis):
    """``(du, cv_delayed, shift)``: the CV moves and the CV delayed by the fitted dead time (``shift`` samples)."""
    log, fit = analysis.log, analysis.fit
    n = log.n
    shift = min(int(round(fit.params["dead_time"] / log.sample_period)), n)
    cv = np.asarray(log.cv, float)
    du = np.diff(cv, prepend=cv[0])
    du = np.concatenate([np.zeros(shift), du[: n - shift]])
    cv_delayed = np.concatenate([np.full(shift, cv[0]), cv[: n - shift]])
    return du, cv_delayed, shift


def ccf(e, du, max_lag):
    """Cross-correlation of the error ``e`` with the (delayed) CV moves ``du`` at lags 0..``max_lag``."""
    ec, uc = e - e.mean(), du - du.mean()
    scale = math.sqrt(float(np.dot(ec, ec)) * float(np.dot(uc, uc))) or 1.0
    n = e.size
    return np.array([float(np.dot(ec[k:], uc[: n - k])) / scale for k in range(max_lag + 1)])


def bin_means(e, variable, bins=BINS):
    """``(centres, means)``: the mean of ``variable`` and of ``e`` in each quantile bin of ``variable``."""
    v = np.asarray(variable, float)
    edges = np.unique(np.quantile(v, np.linspace(0, 1, bins + 1)))
    if edges.size < 3:
        return np.zeros(0), np.zeros(0)
    idx = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, edges.size - 2)
    keep = [b for b in range(edges.size - 1) if np.any(idx == b)]
    return (np.array([v[idx == b].mean() for b in keep]), np.array([e[idx == b].mean() for b in keep]))


def _thin(n, most=MOST_POINTS):
    """Indices for a scatter plot of at most ``most`` points (evenly spaced)."""
    return np.unique(np.linspace(0, n - 1, min(n, most)).astype(int))


def noise_levels(analysis):
    """(floor, q, sigma2, mse) of the baseline fit: from the diagnosis when it ran, else recomputed."""
    d = analysis.diagnosis
    if d is not None and d.noise_floor:
        nf = d.noise_floor
        return nf["floor"], nf["resolution"], nf["noise_variance"], float(analysis.fit.mse)
    floor, q, sigma2 = noise_floor(analysis.log.pv, analysis.fit.residuals)
    return floor, q, sigma2, float(analysis.fit.mse)


# ----------------------------------------------------------------------------- one drawer per test


@dataclass(frozen=True)
class _Series:
    """The arrays every drawer reads: time, PV, error, model PV, sample period and the units."""

    t: np.ndarray
    pv: np.ndarray
    e: np.ndarray
    fitted: np.ndarray
    h: float
    pu: str
    cu: str
    tu: str

    @classmethod
    def of(cls, analysis):
        log, fit, units = analysis.log, analysis.fit, log_units(analysis.log)
        return cls(t=np.asarray(log.time, float), pv=np.asarray(log.pv, float), e=np.asarray(fit.residuals, float),
                   fitted=np.asarray(fit.fitted, float), h=float(log.sample_period), pu=units["pv"],
                   cu=units["cv"], tu=units["time"])


def _draw_resolution(ax, analysis, finding, s):
    log = analysis.log
    k = int(np.argmax(np.abs(np.gradient(s.fitted))))
    a, b = max(0, k - RESOLUTION_WINDOW), min(log.n, k + RESOLUTION_WINDOW)
    ax.plot(s.t[a:b], s.pv[a:b], color=COLOURS["data"], drawstyle="steps-post", label="PV (logged)")
    ax.plot(s.t[a:b], s.fitted[a:b], color=COLOURS["fit"], label="model")
    ax.set_xlabel(axis_label("time", s.tu))
    ax.set_ylabel(axis_label("PV", s.pu))
    ax.legend(fontsize=7)
    return "120 samples around the fastest PV change: the logged PV moves in whole steps of q."


def _draw_noise(ax, analysis, finding, s):
    d = np.diff(s.e)
    lim = max(float(np.quantile(np.abs(d), HISTOGRAM_QUANTILE)), 1e-9)
    ax.hist(d, bins=np.linspace(-lim, lim, HISTOGRAM_BINS), color=COLOURS["fit"], alpha=0.7, density=True,
            label="Δe (first differences)")
    sd = math.sqrt(max(2 * finding.statistic, 1e-18))
    x = np.linspace(-lim, lim, 200)
    ax.plot(x, np.exp(-0.5 * (x / sd) ** 2) / (sd * math.sqrt(2 * math.pi)), color="black",
            label=f"normal, var 2σ̂² (σ̂² = {finding.statistic:.3g})")
    ax.set_xlabel(axis_label("Δe", s.pu))
    ax.legend(fontsize=7)
    return "First differences of the error remove the slow model error and keep the white noise: var(Δe)/2 = σ̂²."


def _draw_noise_floor(ax, analysis, finding, s):
    floor, q, sigma2, mse = noise_levels(analysis)
    names = ["model MSE", "floor", "q²/12", "σ̂²"]
    values = [mse, floor, q * q / 12, sigma2]
    colours = [COLOURS["fit"], "tab:green", "tab:green", "tab:red"]
    keep = [i for i, v in enumerate(values) if np.isfinite(v) and v > 0]
    ax.barh([names[i] for i in keep], [values[i] for i in keep], color=[colours[i] for i in keep])
    ax.set_xscale("log")
    ax.axvline(finding.threshold * floor, color="black", ls="--", lw=1,
               label=f"{finding.threshold:g} x floor")
    ax.set_xlabel(axis_label("variance", f"{s.pu}²" if s.pu else ""))
    ax.legend(fontsize=7)
    return f"The model's MSE is {finding.statistic:.3g} x the floor (threshold {finding.threshold:g})."


def _lag_stems(ax, values, finding, s, colour, xlabel, ylabel):
    """Stems of a correlation at lags 0, h, 2h, ... with the finding's 99 % bound shaded."""
    ax.vlines(np.arange(values.size) * s.h, 0, values, color=colour)
    ax.axhspan(-finding.threshold, finding.threshold, color=COLOURS["bound"], alpha=0.2, label="99 % bound")
    ax.set_xlabel(axis_label(xlabel, s.tu))
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7)


def _draw_autocorrelation(ax, analysis, finding, s):
    _lag_stems(ax, acf(s.e, horizon(analysis)), finding, s, COLOURS["fit"], "lag", "autocorrelation")
    return f"Largest autocorrelation {finding.statistic:.3g} against the white bound {finding.threshold:.3g}."


def _draw_cross_correlation(ax, analysis, finding, s):
    du, _, _ = delayed_moves(analysis)
    _lag_stems(ax, ccf(s.e, du, horizon(analysis)), finding, s, "tab:purple", "lag after the delayed CV move",
               "cross-correlation")
    return f"Largest cross-correlation {finding.statistic:.3g} against the bound {finding.threshold:.3g}."


def _draw_level(ax, analysis, finding, s):
    """``pv_level``, ``cv_level`` and ``trend``: the error against the model PV, the delayed CV or time."""
    _, cv_delayed, _ = delayed_moves(analysis)
    variable, name, unit = {"pv_level": (s.fitted, "model PV", s.pu), "cv_level": (cv_delayed, "delayed CV", s.cu),
                            "trend": (s.t, "time", s.tu)}[finding.test]
    idx = _thin(analysis.log.n)
    ax.scatter(variable[idx], s.e[idx], s=2, color=COLOURS["data"], alpha=0.5, label="error")
    centres, means = bin_means(s.e, variable)
    ax.plot(centres, means, "o-", color=COLOURS["bound"], label="bin means")
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xlabel(axis_label(name, unit))
    ax.set_ylabel(axis_label("error", s.pu))
    ax.legend(fontsize=7)
    return (f"Error against {name}: the bin means explain {finding.statistic:.0%} of its variance "
            f"(threshold {finding.threshold:.0%}); a right model has them at zero.")


def _draw_direction(ax, analysis, finding, s):
    t, e, fitted = s.t, s.e, s.fitted
    slope = np.gradient(fitted, t)
    moving = np.abs(slope) > STEADY_SLOPE_FRACTION * (np.ptp(fitted) / max(t[-1] - t[0], s.h))
    heat, cool = (slope > 0) & moving, (slope < 0) & moving
    groups = [("heating", heat, "tab:red"), ("cooling", cool, "tab:blue"), ("steady", ~moving, "0.5")]
    lim = max(float(np.quantile(np.abs(e), HISTOGRAM_QUANTILE)), 1e-9)
    bins = np.linspace(-lim, lim, HISTOGRAM_BINS)
    for name, mask, colour in groups:
        if mask.any():
            ax.hist(e[mask], bins=bins, alpha=0.5, color=colour, density=True,
                    label=f"{name}: mean {e[mask].mean():+.3g}")
    ax.set_xlabel(axis_label("error", s.pu))
    ax.legend(fontsize=7)
    return "Error while the model PV rises (heating), falls (cooling) or holds."


def _signed_errors_after_moves(analysis, s):
    """``(times, mean error x sign of the move, colours)`` after each CV move but the first (red: a reversal)."""
    log = analysis.log
    cv = np.asarray(log.cv, float)
    _, _, shift = delayed_moves(analysis)
    moves = np.flatnonzero(np.abs(np.diff(cv)) > MOVE_TOLERANCE) + 1
    window = max(1, horizon(analysis))
    xs, vals, colours = [], [], []
    if moves.size >= 3:
        signs = np.sign(cv[moves] - cv[moves - 1])
        for j in range(1, moves.size):
            a = moves[j] + shift
            b = min(a + window, log.n, (moves[j + 1] + shift) if j + 1 < moves.size else log.n)
            if b > a:
                xs.append(s.t[moves[j]])
                vals.append(float(np.mean(s.e[a:b]) * signs[j]))
                colours.append("tab:red" if signs[j] != signs[j - 1] else "tab:blue")
    return xs, vals, colours


def _draw_reversals(ax, analysis, finding, s):
    xs, vals, colours = _signed_errors_after_moves(analysis, s)
    if xs:
        width = 0.6 * (np.min(np.diff(xs)) if len(xs) > 1 else 1.0)
        ax.bar(xs, vals, width=width, color=colours)
        # lazy: matplotlib is heavy; it is loaded by the time a figure is drawn (report.canvas)
        from matplotlib.patches import Patch

        ax.legend(handles=[Patch(color="tab:red", label="after a reversal"),
                           Patch(color="tab:blue", label="same direction")], fontsize=7)
    else:
        ax.text(0.5, 0.5, "no reversals in the record", ha="center", va="center", transform=ax.transAxes)
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xlabel(axis_label("time of the CV move", s.tu))
    ax.set_ylabel(axis_label("mean error x sign of move", s.pu))
    return "Mean error after each CV move, signed by the move: backlash makes moves after a reversal fall short."


def _draw_error(ax, analysis, finding, s):
    """A test without its own drawer: the simulation error against time."""
    ax.plot(s.t, s.e, color=COLOURS["fit"], lw=0.8)
    ax.set_xlabel(axis_label("time", s.tu))
    ax.set_ylabel(axis_label("error", s.pu))
    return "Simulation error against time."


#: Residual test id -> drawer ``(ax, analysis, finding, series) -> caption``.
_DRAWERS = {
    "resolution": _draw_resolution,
    "noise": _draw_noise,
    "noise_floor": _draw_noise_floor,
    "autocorrelation": _draw_autocorrelation,
    "cross_correlation": _draw_cross_correlation,
    "pv_level": _draw_level,
    "cv_level": _draw_level,
    "trend": _draw_level,
    "direction": _draw_direction,
    "reversals": _draw_reversals,
}


def draw_evidence(ax, analysis, finding):
    """Draw the evidence of one residual test on ``ax``; returns a caption."""
    draw = _DRAWERS.get(finding.test, _draw_error)
    return draw(ax, analysis, finding, _Series.of(analysis))


def figure_finding(analysis, finding) -> Figure:
    """The finding's figure, ``finding_<test>.png`` of the diagnosis section."""
    fig, ax = new_figure("finding")
    a = ax[0, 0]
    caption = draw_evidence(a, analysis, finding)
    a.grid(alpha=0.3)
    a.set_title(f"{finding.test} [{finding.verdict}]", fontsize=10)
    png, w, h = png_bytes(fig)
    return Figure(f"finding_{finding.test}", "diagnosis", finding.test, caption, png, w, h)
