r"""Data checks before fitting: is there anything to identify in this log, and can it be trusted?

:func:`check_log` looks for the ways a PLC trend log quietly spoils an
identification -- no or too little excitation, a record cut off before the
process settles, a clipped or stuck signal, historian compression, closed-loop
data, signals in the wrong units -- and returns one :class:`Check` per finding.
The ``id`` of each check is an interface (the ``warnings`` list of the JSON
outputs); the thresholds are the module constants below, documented in
``docs/data.md``.

The estimates used are deliberately crude and robust:

- PV noise ``sigma`` from the median absolute deviation of second differences,
  ``sigma = 1.4826 * MAD(d2) / sqrt(6)`` (a linear trend cancels in ``d2`` and
  white noise of variance s^2 gives ``var(d2) = 6 s^2``);
- PV resolution ``q``: :func:`hotrod_nlp.diagnosis.noise.pv_resolution`, the one estimator the
  residual tests use too (1 for whole degrees);
- a "significant" CV change: a sample-to-sample change larger than
  :data:`CV_CHANGE_FRACTION` of the CV range and 3 times the CV noise.

Closed-loop data (``closed_loop``) are recognised two ways.  The CV's fast reaction to PV noise
(the correlation of CV moves with simultaneous or earlier PV moves, of the sign opposite to the
process gain), and the *controller law*: a controller in automatic in velocity form moves its
output by a linear filter of the control error,

.. math::

    \Delta u_k = c + \sum_{j=0}^{J} a_j\, E_{k-j} + \sum_{j=1}^{J} b_j\, \Delta u_{k-j},
    \qquad E = \mathrm{SP} - \mathrm{PV},

which spans the P, I and D terms of a PID (:math:`K_c(\Delta E_k + \tfrac{h}{T_i} E_k +
\tfrac{T_d}{h}\Delta^2 E_k)`), a scan or two of delay and a controller update slower than the log
(the :math:`b_j`).  The statistic is the *partial* :math:`R^2` of the errors: the share of the
variance of the CV moves left by their own past (:math:`c + \sum b_j \Delta u_{k-j}` alone) that
the errors explain -- a Granger-causality test of PV on CV, so a smooth open-loop CV (a sine, a
slow random walk) whose moves the PV's past only repeats is not taken for feedback.  The integral term reads the error's
*level*, i.e. the whole past of the PV over the loop's integral time: a CV that follows the PV an
hour later is this term.  With an SP column the law is fitted to SP - PV; without one the setpoint
is taken constant (absorbed in :math:`c`).  An open-loop step or PRBS program holds its CV between
moves on most samples: its moves have no spread (:data:`CLOSED_LOOP_SCALE_QUANTILE`) and no law is
fitted.  Setpoint kicks are single large moves: the moves beyond :data:`CLOSED_LOOP_TRIM` scales are
left out, and so are samples at a CV limit (the clamp stops the law).  The loop is closed when the law explains at least
:data:`CLOSED_LOOP_R2` of the variance of the CV moves (Åström & Hägglund, *Advanced PID
Control*, 2006, sec. 3.5, velocity form; Söderström & Stoica, *System Identification*, 1989,
sec. 10.2, detecting feedback).  A lagged cross-correlation over an hour-long window was not used:
any periodic open-loop program (alternating steps) correlates with the PV at the lag of its period
just as feedback does.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Callable

import numpy as np

from hotrod_nlp.diagnosis.noise import pv_resolution
from hotrod_nlp.io import median

__all__ = [
    "white_noise_sd",
    "Check",
    "LogFacts",
    "DataCheck",
    "data_check",
    "data_checks",
    "check_log",
    "controller_law",
    "CHECK_IDS",
    "STEP_NOISE_RATIO",
    "STEP_SMOOTH_MAX_SAMPLES",
    "SETTLE_TAUS",
    "SETTLE_DRIFT",
    "LIMIT_FRACTION",
    "FROZEN_FRACTION",
    "COMPRESSION_MIN_STEPS",
    "CLOSED_LOOP_RHO",
    "CLOSED_LOOP_R2",
    "CLOSED_LOOP_LAW_LAGS",
    "CLOSED_LOOP_TRIM",
    "UNITS_MARGIN",
]


#: step_too_small: the PV's response (range of the smoothed PV) must exceed this many times max(noise, resolution).
STEP_NOISE_RATIO = 10.0
#: step_too_small: the PV is smoothed over n/50 samples, but at most this many.  The moving mean takes the
#: white noise down by sqrt(width) (200 samples: 14x); a window longer than the CV's holds averages the
#: response itself away: on a day of 1 s data n/50 is 29 minutes, and on 10^6 samples of the Hot Rod plant
#: with 700 s holds the smoothed range fell to 4.9 noise levels instead of 258 (issue 13).
STEP_SMOOTH_MAX_SAMPLES = 200
#: record_too_short: the record after the last CV change must last this many dominant time constants.
SETTLE_TAUS = 3.0
#: record_too_short (no tau given): PV still moving more than this fraction of its total change over the
#: last 20 % of the time after the last CV change.
SETTLE_DRIFT = 0.05
#: cv_at_limits: longest stretch with the CV at a limit, as a fraction of the record.
LIMIT_FRACTION = 0.10
#: pv_frozen: a constant-PV stretch after a CV move longer than this fraction of the record (and 20 samples).
FROZEN_FRACTION = 0.20
#: compression_steps: at least this many hold-then-jump steps.
COMPRESSION_MIN_STEPS = 10
#: closed_loop: cross-correlation of CV changes with simultaneous or earlier PV changes, of the sign opposite
#: to the process gain, above max(this, 3/sqrt(n)).
CLOSED_LOOP_RHO = 0.2
#: closed_loop (controller law): the errors must explain at least this fraction of the variance of the CV
#: moves left by their own past (partial R²).  Under open loop (a CV independent of the PV's noise) the
#: fraction is about (CLOSED_LOOP_LAW_LAGS + 1) / n, below 0.03 for n >= 200; a PI on a noisy PV logged at
#: its own scan gives 0.9 or more, a PID updating every 45 s logged every 30 s about 0.2 (tests/test_checks.py).
CLOSED_LOOP_R2 = 0.15
#: closed_loop (controller law): errors E_k .. E_{k-J} in the law, J = this (a PID's three terms plus two
#: scans of delay or of a controller update slower than the log).
CLOSED_LOOP_LAW_LAGS = 4
#: closed_loop (controller law): the scale of the CV moves is this quantile of their distance from the median
#: move; 0 means the CV holds on more than this share of the samples (a step or PRBS program, not a
#: controller in automatic, which moves its output on most scans) and the law is not fitted.  Not the
#: median: on a PV quantised coarsely the proportional kicks come on a minority of the scans.
CLOSED_LOOP_SCALE_QUANTILE = 0.9
#: closed_loop (controller law): CV moves farther than this many scales from the median move are left out
#: (setpoint kicks, an operator's step).
CLOSED_LOOP_TRIM = 5.0
#: closed_loop (controller law): fewest samples left to fit the law on.
CLOSED_LOOP_MIN_SAMPLES = 50
#: units_implausible: CV more than this fraction of the span outside cv_limits (-5..105 % for 0..100 %).
UNITS_MARGIN = 0.05
#: CV_CHANGE_FRACTION: a CV change counts when larger than this fraction of the CV range.
CV_CHANGE_FRACTION = 0.05
#: cv_at_limits: a CV within this fraction of the span of a limit is at it.
LIMIT_TOLERANCE = 0.005
#: units_implausible: a sample period outside [MIN_PERIOD, MAX_PERIOD] seconds suggests a wrong time unit.
MAX_PERIOD = 3600.0
MIN_PERIOD = 1e-4

_ABSOLUTE_ZERO = {"°f": -459.67, "degf": -459.67, "f": -459.67, "°c": -273.15, "degc": -273.15, "c": -273.15,
                  "k": 0.0}


@dataclass(frozen=True)
class Check:
    """One finding of :func:`check_log`.

    Attributes
    ----------
    id : str
        One of :data:`CHECK_IDS` (stable: scripts match on it).
    severity : str
        ``"warning"`` (the fit can go on, but read the text) or ``"error"``
        (nothing sound can be identified from this log as it is).
    text : str
        What was found, with the numbers, and what to do.
    """

    id: str
    severity: str
    text: str

    def summary(self) -> str:
        return f"{self.severity}: {self.id}: {self.text}"

    def to_dict(self) -> dict:
        return {"id": self.id, "severity": self.severity, "text": self.text}


def white_noise_sd(x) -> float:
    """Robust white-noise standard deviation from second differences (see module docstring)."""
    if x.size < 5:
        return 0.0
    d2 = np.diff(x, 2)
    return float(1.4826 * median(np.abs(d2 - median(d2))) / np.sqrt(6.0))


def _runs(flags) -> np.ndarray:
    """(start, stop) of the runs of True, in order, as a (k, 2) integer array (k = 0 when there are none).

    An array, not a list of pairs: a whole-degree PV holds its value in a run every few samples, a
    third of a million runs on a million samples.
    """
    edges = np.diff(np.concatenate(([0], np.asarray(flags).astype(np.int8), [0])))
    return np.column_stack((np.flatnonzero(edges == 1), np.flatnonzero(edges == -1))).astype(np.int64)


def _smooth(x, width):
    """The moving average of ``width`` samples over the full windows (``np.convolve(..., 'valid')``), in O(n).

    A cumulative sum of the deviations from the first sample: the same values as the
    convolution to rounding (relative 1e-12 on a whole-degree PV), in time and memory
    independent of ``width`` -- the direct convolution with ``width = n / 50`` was O(n^2).
    """
    if width <= 1 or x.size < width:
        return x
    base = float(x[0])
    total = np.concatenate(([0.0], np.cumsum(x - base)))
    return (total[width:] - total[:-width]) / width + base


def _cv_change_indices(cv):
    """Sample indices i where the CV changes significantly from i-1 to i."""
    span = float(np.ptp(cv))
    if span <= 0:
        return np.array([], dtype=int)
    threshold = max(CV_CHANGE_FRACTION * span, 3.0 * white_noise_sd(cv))
    return np.flatnonzero(np.abs(np.diff(cv)) > threshold) + 1


@dataclass(frozen=True, eq=False)
class LogFacts:
    """What every data check reads: the record and the estimates derived from it, each computed once."""

    time: np.ndarray
    cv: np.ndarray
    pv: np.ndarray
    cv_limits: tuple
    tau: float | None
    units: dict
    sp: np.ndarray | None = None
    dropouts: int = 0

    @property
    def n(self) -> int:
        return self.time.size

    @property
    def span(self) -> float:
        lo, hi = self.cv_limits
        return hi - lo if hi > lo else 100.0

    @cached_property
    def excited(self) -> bool:
        return float(np.ptp(self.cv)) > 1e-9 * max(1.0, float(np.max(np.abs(self.cv))))

    @cached_property
    def noise(self) -> float:
        return white_noise_sd(self.pv)

    @cached_property
    def resolution(self) -> float:
        return pv_resolution(self.pv)

    @cached_property
    def level(self) -> float:
        """The smallest PV change that means anything: max(noise, resolution)."""
        return max(self.noise, self.resolution)

    @cached_property
    def changes(self) -> np.ndarray:
        return _cv_change_indices(self.cv)

    @property
    def period(self) -> float:
        return float((self.time[-1] - self.time[0]) / (self.n - 1))


@dataclass(frozen=True)
class DataCheck:
    """One registered data check: ``run(facts) -> list of Check`` (empty when the log passes)."""

    id: str
    run: Callable[[LogFacts], list]
    description: str


_CHECKS: dict[str, DataCheck] = {}


def data_check(check_id: str, description: str):
    """Register the decorated ``function(facts) -> list[Check]`` as the data check ``check_id``."""
    def register(function):
        _CHECKS[check_id] = DataCheck(check_id, function, description)
        return function
    return register


def data_checks() -> tuple[DataCheck, ...]:
    """Every registered data check, in the order :func:`check_log` runs them."""
    return tuple(_CHECKS.values())


def check_log(log, *, tau=None, cv_limits=(0.0, 100.0)) -> tuple:
    """Run every data check on ``log``; return the findings as a tuple of :class:`Check`.

    Parameters
    ----------
    log : hotrod_nlp.io.Log
    tau : float, optional
        Dominant time constant in seconds, if known (e.g. from a previous fit);
        otherwise record_too_short estimates it crudely as the 63 % rise time
        after the last CV change.
    cv_limits : (float, float)
        The CV's range (default 0..100 %): the limits for cv_at_limits and the
        span for units_implausible.

    Returns
    -------
    tuple of Check
        Empty when the log looks fit for identification.  Ids: :data:`CHECK_IDS`.
    """
    t = np.asarray(log.time, dtype=float)
    if t.size < 3:
        return ()
    facts = LogFacts(time=t, cv=np.asarray(log.cv, dtype=float), pv=np.asarray(log.pv, dtype=float),
                     cv_limits=(float(cv_limits[0]), float(cv_limits[1])), tau=tau,
                     units=dict(getattr(log, "units", {}) or {}),
                     sp=None if getattr(log, "sp", None) is None else np.asarray(log.sp, dtype=float),
                     dropouts=int(getattr(log, "dropouts", 0) or 0))
    return tuple(found for check in data_checks() for found in check.run(facts))


# ----------------------------------------------------------------------------- the checks


@data_check("no_excitation", "the CV never changes")
def _no_excitation(f: LogFacts) -> list:
    if f.excited:
        return []
    return [Check("no_excitation", "error",
                  f"CV never changes (constant {f.cv[0]:g}): there is nothing to identify; "
                  "use a log with a step or other change in the controller output")]


@data_check("step_too_small", "the PV response is small against its noise and resolution")
def _step_too_small(f: LogFacts) -> list:
    if not (f.excited and float(np.ptp(f.pv)) > 0):
        return []
    response = float(np.ptp(_smooth(f.pv, max(3, min(f.n // 50, STEP_SMOOTH_MAX_SAMPLES)))))
    level = f.level
    if level > 0 and response < STEP_NOISE_RATIO * level:
        return [Check("step_too_small", "warning",
                      f"the PV moves {response:.3g} against noise {f.noise:.3g} and resolution "
                      f"{f.resolution:.3g} (ratio {response / level:.1f} < {STEP_NOISE_RATIO:g}): "
                      "make a larger CV step")]
    return []


@data_check("record_too_short", "the record ends before the PV settles after the last CV change")
def _record_too_short(f: LogFacts) -> list:
    changes = f.changes
    if not (f.excited and changes.size):
        return []
    t, last = f.time, int(changes[-1])
    after = float(t[-1] - t[last])
    if f.tau is not None and f.tau > 0:
        if after < SETTLE_TAUS * f.tau:
            return [Check("record_too_short", "warning",
                          f"the record ends {after:g} s after the last CV change at t = {t[last]:g} s, "
                          f"less than {SETTLE_TAUS:g} x tau = {SETTLE_TAUS * f.tau:g} s: record until the "
                          "PV settles")]
        return []
    return _settling_check(t, f.pv, last, after, f.level)


@data_check("cv_at_limits", "the CV sits at a limit for a long stretch")
def _cv_at_limits(f: LogFacts) -> list:
    if not f.excited:
        return []
    lo, hi = f.cv_limits
    tol = LIMIT_TOLERANCE * f.span
    for limit, at in ((lo, np.abs(f.cv - lo) <= tol), (hi, np.abs(f.cv - hi) <= tol)):
        runs = _runs(at)
        if not runs.size:
            continue
        a, b = (int(x) for x in runs[int(np.argmax(runs[:, 1] - runs[:, 0]))])  # the first longest, as max()
        if b - a >= max(5, LIMIT_FRACTION * f.n):
            return [Check("cv_at_limits", "warning",
                          f"the CV sits at its limit {limit:g} from t = {f.time[a]:g} to {f.time[b - 1]:g} s "
                          f"({(b - a) / f.n:.0%} of the record): a clipped output hides what the loop "
                          "demanded; identify from the part inside the limits")]
    return []


@data_check("pv_frozen", "the PV stays constant although the CV moves")
def _pv_frozen(f: LogFacts) -> list:
    return _frozen_check(f.time, f.cv, f.pv, f.n) if f.excited else []


@data_check("compression_steps", "historian compression stair-steps in the PV")
def _compression_steps(f: LogFacts) -> list:
    return _compression_check(f.time, f.pv, f.resolution)


@data_check("closed_loop", "CV changes oppose PV changes, or the CV follows a controller law: the loop was closed")
def _closed_loop(f: LogFacts) -> list:
    return _controller_law_check(f) or _closed_loop_check(f.cv, f.pv, f.n)


@data_check("units_implausible", "signals outside what their units allow")
def _units_implausible(f: LogFacts) -> list:
    found = []
    lo, hi = f.cv_limits
    cv, pv = f.cv, f.pv
    margin = UNITS_MARGIN * f.span
    if cv.min() < lo - margin or cv.max() > hi + margin:
        found.append(Check("units_implausible", "warning",
                           f"the CV spans {cv.min():g}..{cv.max():g}, outside {lo - margin:g}..{hi + margin:g} "
                           f"for a {lo:g}..{hi:g} output: raw counts or engineering units? Scale the CV to "
                           "percent, or pass its limits (cv_limits)"))
    unit = f.units.get("pv")
    zero = _ABSOLUTE_ZERO.get(str(unit).strip().lower()) if unit else None
    if zero is not None and pv.min() < zero:
        found.append(Check("units_implausible", "warning",
                           f"the PV reaches {pv.min():g} {unit}, below absolute zero ({zero:g} {unit}): "
                           "wrong unit or a sentinel value"))
    if f.period > MAX_PERIOD or f.period < MIN_PERIOD:
        found.append(Check("units_implausible", "warning",
                           f"the sample period is {f.period:g} s: was the time column in another unit "
                           "(e.g. milliseconds read as seconds)? Pass time_unit"))
    return found


@data_check("pv_dropouts", "PV samples the loader masked as dropouts")
def _pv_dropouts(f: LogFacts) -> list:
    if f.dropouts <= 0:
        return []
    return [Check("pv_dropouts", "warning",
                  f"{f.dropouts} PV sample(s) were dropouts (0 or a sentinel far outside their neighbours) and were "
                  "masked and filled from their neighbours before fitting; check the transmitter and the historian "
                  "tag, or read with --keep-dropouts to see them")]


def _settling_check(t, pv, last, after, level):
    """record_too_short without a known tau: 63 % rise time and end-of-record drift."""
    seg_t = t[last:] - t[last]
    seg = pv[last:]
    if seg.size < 10:
        return [Check("record_too_short", "warning",
                      f"only {seg.size} samples after the last CV change at t = {t[last]:g} s: record until the "
                      "PV settles")]
    start = float(np.mean(pv[max(0, last - 3):last + 1]))
    tail = max(3, seg.size // 20)
    final = float(np.mean(seg[-tail:]))
    delta = final - start
    if abs(delta) <= 3.0 * level:
        return []
    progress = (seg - start) / delta
    crossed = np.flatnonzero(progress >= 0.632)
    tau_est = float(seg_t[crossed[0]]) if crossed.size else after
    window = seg_t >= 0.8 * seg_t[-1]
    if window.sum() >= 3:
        slope = np.polyfit(seg_t[window], seg[window], 1)[0]
        drift = abs(slope * (seg_t[-1] - seg_t[window][0]) / delta)
    else:
        drift = 0.0
    if after < SETTLE_TAUS * tau_est or drift > SETTLE_DRIFT:
        return [Check("record_too_short", "warning",
                      f"the record ends {after:g} s after the last CV change at t = {t[last]:g} s; the PV took "
                      f"~{tau_est:g} s to reach 63 % of its change (needs {SETTLE_TAUS:g} x that) and still moved "
                      f"{drift:.0%} of it in the last 20 %: record until the PV settles")]
    return []


def _frozen_check(t, cv, pv, n):
    if np.ptp(pv) == 0:
        return [Check("pv_frozen", "error",
                      f"the PV is constant ({pv[0]:g}) over the whole record while the CV moves: a stuck sensor, "
                      "a wrong column or a frozen historian tag; nothing can be identified")]
    min_len = max(20, FROZEN_FRACTION * n)
    cv_span = float(np.ptp(cv))
    threshold = max(CV_CHANGE_FRACTION * cv_span, 3.0 * white_noise_sd(cv))
    same = np.concatenate(([False], np.diff(pv) == 0))  # sample i equals sample i-1
    runs = _runs(same)
    runs[:, 0] -= 1  # the run of equal values starts one sample earlier
    # only the runs long enough are looked at (in order): a whole-degree PV has a run every few samples
    for a, b in runs[runs[:, 1] - runs[:, 0] >= min_len].tolist():
        moved = np.flatnonzero(np.abs(cv[a:b] - cv[a]) > threshold)
        if moved.size and b - (a + moved[0]) >= min_len:
            c = a + int(moved[0])
            return [Check("pv_frozen", "warning",
                          f"the PV stays at {pv[a]:g} from t = {t[a]:g} to {t[b - 1]:g} s although the CV moved at "
                          f"t = {t[c]:g} s: a stuck sensor or frozen tag; fit only the part where the PV is live")]
    return []


def _compression_check(t, pv, resolution):
    step = np.diff(pv)
    moving = np.flatnonzero(step != 0)
    if moving.size < COMPRESSION_MIN_STEPS:
        return []
    # A "stair step": a jump after the PV was held for at least 3 samples (2 zero differences).
    held_before = np.zeros(moving.size, dtype=bool)
    late = moving >= 2
    held_before[late] = (step[moving[late] - 1] == 0) & (step[moving[late] - 2] == 0)
    steps = int(held_before.sum())
    if steps < COMPRESSION_MIN_STEPS or steps < 0.5 * moving.size:
        return []
    jumps = np.abs(step[moving[held_before]])
    typical = median(jumps)
    # Whole-degree logging also holds and jumps, but by one resolution step; compression jumps by its deadband.
    if resolution > 0 and typical < 3.0 * resolution:
        return []
    return [Check("compression_steps", "warning",
                  f"the PV is held and then jumps {steps} times (typical jump {typical:.3g}, resolution "
                  f"{resolution:.3g}): historian compression stair-steps; export the raw samples or disable "
                  "compression for the tag")]


def _closed_loop_check(cv, pv, n):
    dcv = np.diff(cv)
    dpv = np.diff(pv)
    if np.count_nonzero(dcv) < 10 or np.count_nonzero(dpv) < 10:
        return []
    dcv = dcv - dcv.mean()
    dpv = dpv - dpv.mean()
    norm = float(np.linalg.norm(dcv) * np.linalg.norm(dpv))
    if norm == 0:
        return []
    max_lag = max(1, min(20, dcv.size // 10))
    # lead[k] = corr(dCV[t], dPV[t - k]), k = 0..K: the CV moving with or after a PV move (lag 0 and the
    # negative lags of the CV -> PV cross-correlation); follow[k] = corr(dCV[t], dPV[t + k]): the plant's
    # response, whose sign is the sign of the process gain.  A controller opposes the PV (negative
    # feedback), so closed-loop data show CV moves of the *opposite* sign to the gain with or after PV
    # moves; an open-loop CV does not follow the PV at all.
    lead = np.array([float(np.dot(dcv[k:], dpv[:dpv.size - k])) / norm for k in range(0, max_lag + 1)])
    follow = np.array([float(np.dot(dcv[:-k], dpv[k:])) / norm for k in range(1, max_lag + 1)])
    gain_sign = float(np.sign(follow.sum()))
    threshold = max(CLOSED_LOOP_RHO, 3.0 / np.sqrt(n))
    opposing = -gain_sign * lead if gain_sign != 0 else np.abs(np.concatenate(([0.0], lead[1:])))
    k = int(np.argmax(opposing))
    if opposing[k] > threshold:
        return [Check("closed_loop", "warning",
                      f"CV changes oppose PV changes (correlation {lead[k]:+.2f} at lag {k} samples, against a "
                      f"process gain of sign {gain_sign:+.0f}; threshold {threshold:.2f}): closed-loop data; an "
                      "open-loop fit is biased by the controller's feedback -- put the loop in manual for the step "
                      "test")]
    return []


def controller_law(cv, pv, sp=None, cv_limits=None):
    r"""Fit the velocity-form controller law (module docstring) to a record.

    Returns ``(r2, coefficients, samples)``: the partial R² of the errors (the fraction of the
    variance of the CV moves, after their own past, that the errors explain), the coefficients :math:`(c, a_0, \dots, a_J)` on :math:`E = \mathrm{SP} - \mathrm{PV}`
    (or on :math:`-\mathrm{PV}` without a setpoint), and the samples it was fitted on; ``None`` when
    the CV holds between moves (no robust spread of its moves) or too few samples are left.
    """
    cv, pv = np.asarray(cv, float), np.asarray(pv, float)
    error = -pv if sp is None else np.asarray(sp, float) - pv
    lags = CLOSED_LOOP_LAW_LAGS
    n = cv.size
    if n < CLOSED_LOOP_MIN_SAMPLES + lags + 1:
        return None
    k = np.arange(lags + 1, n)
    moves = cv[k] - cv[k - 1]
    lo, hi = (float(np.min(cv)), float(np.max(cv))) if cv_limits is None else cv_limits
    tol = LIMIT_TOLERANCE * max(hi - lo, 1e-12)
    inside = (np.abs(cv - lo) > tol) & (np.abs(cv - hi) > tol)
    keep = inside[k] & inside[k - 1]
    centre = median(moves[keep]) if keep.any() else 0.0
    deviation = float(np.quantile(np.abs(moves[keep] - centre), CLOSED_LOOP_SCALE_QUANTILE)) if keep.any() else 0.0
    if deviation <= 0:
        return None
    keep &= np.abs(moves - centre) <= CLOSED_LOOP_TRIM * deviation
    own = [cv[k - j] - cv[k - j - 1] for j in range(1, lags + 1)]
    regressors = np.column_stack([np.ones(k.size)] + [error[k - j] for j in range(lags + 1)] + own)
    keep &= np.all(np.isfinite(regressors), axis=1)
    if keep.sum() < CLOSED_LOOP_MIN_SAMPLES:
        return None
    y, X = moves[keep], regressors[keep]
    own_only = np.column_stack([np.ones(y.size)] + [o[keep] for o in own])
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    coef_own, *_ = np.linalg.lstsq(own_only, y, rcond=None)
    residual, residual_own = y - X @ coef, y - own_only @ coef_own
    unexplained = float(residual_own @ residual_own)
    if unexplained <= 0:
        return None
    return 1.0 - float(residual @ residual) / unexplained, coef[: lags + 2], int(keep.sum())


def _controller_law_check(f: LogFacts) -> list:
    sp = f.sp if f.sp is not None and np.any(np.isfinite(f.sp)) and np.nanstd(f.sp) > 0 else None
    law = controller_law(f.cv, f.pv, sp)
    if law is None or law[0] < CLOSED_LOOP_R2:
        return []
    r2, coef, used = law
    integral = float(np.sum(coef[1:]))
    action = ("reverse acting (the CV rises while the PV is below the setpoint)" if integral > 0
              else "direct acting (the CV rises while the PV is above the setpoint)")
    against = "SP - PV (the SP column)" if sp is not None else "the PV (a constant setpoint)"
    return [Check("closed_loop", "warning",
                  f"the CV moves follow a controller law on {against}: a linear law of the last "
                  f"{CLOSED_LOOP_LAW_LAGS + 1} errors explains {r2:.0%} of their variance beyond their own past over "
                  f"{used} samples "
                  f"(threshold {CLOSED_LOOP_R2:.0%}), {action}: closed-loop data; an open-loop fit is biased by "
                  "the controller's feedback -- fit with an unmeasured-load model, or put the loop in manual for a "
                  "step test")]


#: Every id :func:`check_log` can return, in the order it checks them.
CHECK_IDS = tuple(_CHECKS)
