"""From the raw series of a file to uniform :class:`~hotrod_nlp.io.log.Log` segments.

A reader hands over time (seconds), CV and PV as read, with the file line of each row.
This module checks the time axis, fits the uniform sample grid (accepting logger jitter
within a tolerance), masks PLC sentinels, and handles missing samples and masked cells:
refused by default, filled up to ``max_gap`` (CV and setpoint held, PV from the nearest
valid sample), or split into segments at longer gaps.  On request it resamples instead
(CV and setpoint held, PV from the nearest sample).  No PV value is ever interpolated: every PV
sample of a :class:`~hotrod_nlp.io.log.Log` is one the file holds, so the PV's logging
resolution (0.01 °C steps, whole degrees) survives filling and resampling.  PV dropouts
(:mod:`hotrod_nlp.io.dropouts`) are masked and filled like gaps.  A gap after which the
logger's stamps restart on another phase of the period (a historian's collector restarted)
is taken as whole periods, the stamps after it moved by at most half a period.  Whatever
it changes is written to the log's notes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hotrod_nlp.errors import LogError
from hotrod_nlp.io.dropouts import find_dropouts
from hotrod_nlp.io.log import MIN_SAMPLES, UNIFORM_TOLERANCE, Log, first_disorder
from hotrod_nlp.io.sample_stats import median, unique

__all__ = ["to_segments", "regularize", "resample", "mask_sentinels", "longest", "gap_runs", "SENTINELS",
           "JITTER_TOLERANCE", "SHORTEST_STEP_FACTOR", "MIN_SINGLE_STEP_SHARE", "MAX_GRID_GROWTH", "MAX_GRID_SLACK",
           "ROUNDING_SLACK", "REPHASE_MIN_PERIODS", "nearest_valid", "held", "Extra"]

#: Values PLCs and historians write for "no valid value" (INT limits of a 16-bit register).
SENTINELS = (32767.0, -32768.0)
#: Largest accepted deviation of a time stamp from the uniform grid, as a fraction of the
#: period.  The worksheet's logger stamps 1 s samples with +-10 ms of jitter (1 %).
JITTER_TOLERANCE = 0.1
#: Intervals up to this multiple of the shortest one are "the shortest intervals", whose median is
#: the period candidate when missing samples make the median interval a multiple of the period.
SHORTEST_STEP_FACTOR = 1.5
#: That shorter candidate must explain at least this share of the intervals as single steps.
MIN_SINGLE_STEP_SHARE = 0.5
#: A sample grid (or resampled record) may have at most MAX_GRID_GROWTH points per row read plus
#: MAX_GRID_SLACK: more means a stray time stamp, not missing samples.
MAX_GRID_GROWTH = 100
MAX_GRID_SLACK = 10000
#: Slack of the comparisons with ``max_gap`` and of the resampling grid against floating-point
#: rounding: a fraction of the period (of a second for the resampler's gap check).
ROUNDING_SLACK = 1e-9
#: An interval off the grid is a gap after which the stamps restart on another phase when it spans at
#: least this many periods (with ``max_gap`` given); a shorter odd interval is non-uniform sampling.
REPHASE_MIN_PERIODS = 2.0

_FIX_RESAMPLE = ("pass --resample S (resample=S) to resample to a period of S seconds (CV held, PV from the "
                 "nearest sample)")
_FIX_GAP = ("pass --max-gap S (max_gap=S) to fill gaps up to S seconds (CV held, PV from the nearest valid "
            "sample), and --split-gaps (gap='split') to split the record at longer gaps")


# ---------------------------------------------------------------------------------------------
# Sentinels and segments


def mask_sentinels(path, lines, values, name, opts):
    """Refuse the :data:`SENTINELS` in ``values``, or with ``opts.mask_sentinels`` make them gaps (NaN).

    Parameters
    ----------
    path : str
        The file (for the error).
    lines : numpy.ndarray
        File line of each value.
    values : numpy.ndarray
        One column (CV or PV).
    name : str
        The column's name.
    opts : hotrod_nlp.io.options.ReadOptions
        ``sentinels`` and ``mask_sentinels`` are used.

    Returns
    -------
    values : numpy.ndarray
        ``values``, or a copy with the sentinels replaced by NaN.
    note : str or None
        What was masked.
    """
    if not opts.sentinels:
        return values, None
    hit = np.isin(values, np.asarray(opts.sentinels, dtype=float))
    if not hit.any():
        return values, None
    i = int(np.flatnonzero(hit)[0])
    if not opts.mask_sentinels:
        raise LogError(f"sentinel value {values[i]:g} (a PLC 'no valid value' marker) in {int(hit.sum())} cell(s)",
                       path=path, line=int(lines[i]), column=name,
                       fix="mask sentinel cells as gaps with --mask-sentinels (mask_sentinels=True) and --max-gap S")
    note = (f"{int(hit.sum())} sentinel cell(s) ({', '.join(f'{s:g}' for s in opts.sentinels)}) in column "
            f"{name!r} masked, first on line {int(lines[i])}")
    values = values.copy()
    values[hit] = np.nan
    return values, note


@dataclass(frozen=True)
class Extra:
    """What a reader hands over besides time, CV and PV: the setpoint, and which PV samples are dropouts.

    Attributes
    ----------
    sp : numpy.ndarray or None
        The setpoint as read (NaN where unknown), or None when the file has none.
    sp_name : str or None
        Its column (or tag) name.
    dropouts : numpy.ndarray of bool or None
        The PV samples masked as dropouts (None: none).
    """

    sp: np.ndarray | None = None
    sp_name: str | None = None
    dropouts: np.ndarray | None = None


def _mask_dropouts(path, lines, pv, opts, notes):
    """``pv`` with its dropouts (:func:`~hotrod_nlp.io.dropouts.find_dropouts`) as NaN, and their flags."""
    if not opts.mask_dropouts:
        return pv, None
    drop = find_dropouts(pv)
    if not drop.any():
        return pv, None
    first = int(np.flatnonzero(drop)[0])
    values = ", ".join(f"{v:g}" for v in unique(pv[drop]))
    notes.append(f"warning: {int(drop.sum())} PV dropout(s) (value {values} far outside the neighbouring samples) "
                 f"masked as gaps and filled from the nearest valid sample, first on line {int(lines[first])} "
                 "(keep them with --keep-dropouts)")
    pv = pv.copy()
    pv[drop] = np.nan
    return pv, drop


def to_segments(path, t, cv, pv, lines, names, units, notes, opts, extra: Extra | None = None) -> list:
    """Mask PV dropouts and sentinels, then :func:`regularize`: the reader's series as Log segments.

    Parameters are those of :func:`regularize`; ``extra`` carries the setpoint (its
    sentinels are masked or refused as the CV's and PV's).
    """
    lines = np.asarray(lines)
    extra = extra or Extra()
    notes = list(notes)
    pv, drop = _mask_dropouts(path, lines, np.asarray(pv, dtype=float), opts, notes)
    cv, cv_note = mask_sentinels(path, lines, cv, names[1], opts)
    pv, pv_note = mask_sentinels(path, lines, pv, names[2], opts)
    sp, sp_note = (None, None) if extra.sp is None else mask_sentinels(path, lines, extra.sp, extra.sp_name, opts)
    masks = [note for note in (cv_note, pv_note, sp_note) if note]
    return regularize(path, t, cv, pv, lines, names, units, notes + masks, opts,
                      Extra(sp, extra.sp_name, drop))


def longest(segments) -> Log:
    """The longest of ``segments`` (the one segment itself, or with a note naming the others)."""
    if len(segments) == 1:
        return segments[0]
    best = max(segments, key=lambda s: s.n)
    kept = (f"kept the longest of {len(segments)} segments ({best.n} samples; others: "
            f"{', '.join(str(s.n) for s in segments if s is not best)})")
    return Log(best.time, best.cv, best.pv, best.names, best.units, best.source, best.notes + (kept,), best.filled,
               sp=best.sp, sp_name=best.sp_name, dropouts=best.dropouts)


def nearest_valid(values) -> np.ndarray:
    """``values`` with each NaN replaced by the nearest valid value (the earlier one on a tie).

    The PV across a gap: a value the file holds, never an interpolated one.
    """
    values = np.asarray(values, dtype=float)
    n = values.size
    idx = np.arange(n)
    ok = ~np.isnan(values)
    prev = np.maximum.accumulate(np.where(ok, idx, -1))
    nxt = np.minimum.accumulate(np.where(ok, idx, n)[::-1])[::-1]
    use_prev = (prev >= 0) & ((nxt >= n) | (idx - prev <= nxt - idx))
    return values[np.clip(np.where(use_prev, prev, nxt), 0, n - 1)]


def held(values) -> np.ndarray:
    """``values`` with each NaN replaced by the latest valid value before it (NaN before the first)."""
    values = np.asarray(values, dtype=float)
    idx = np.arange(values.size)
    last = np.maximum.accumulate(np.where(~np.isnan(values), idx, -1))
    out = values[np.maximum(last, 0)]
    return np.where(last >= 0, out, np.nan)


# ---------------------------------------------------------------------------------------------
# The time axis and the uniform grid


def _require_time_axis(path, t, lines, column) -> None:
    """Refuse fewer than two rows, a duplicated time stamp or time going back."""
    n = t.size
    if n < MIN_SAMPLES:
        raise LogError(f"only {n} data row: a log needs at least {MIN_SAMPLES}", path=path,
                       line=int(lines[0]) if n else None, fix="export a longer record (at least two samples)")
    found = first_disorder(t)
    if found is not None:
        i, repeated = found
        if repeated:
            raise LogError(f"duplicated time stamp (t = {t[i]:g} s also on line {int(lines[i - 1])})", path=path,
                           line=int(lines[i]), column=column,
                           fix="delete the duplicated row, or export with finer time resolution")
        raise LogError(f"time not strictly increasing (t = {t[i]:g} s after {t[i - 1]:g} s)", path=path,
                       line=int(lines[i]), column=column, fix="sort the rows by time or remove the stray rows")


def _misfits(step, period, tol):
    """Each interval in periods (rounded), and whether it is more than ``tol`` periods off a whole number."""
    k = np.rint(step / period)
    return k, (k < 1) | (np.abs(step - k * period) > tol * period)


def _nominal_period(step, tol):
    """The nominal period and each interval's ``(periods, misfit)``.

    The median interval, or -- when missing samples make the median a multiple -- the median
    of the shortest intervals; whichever explains more intervals.  A log with a few gaps still
    has mostly single intervals, so the shorter candidate must explain at least
    :data:`MIN_SINGLE_STEP_SHARE` of the intervals as single steps.
    """
    period = median(step)
    k, off = _misfits(step, period, tol)
    if off.any():
        shortest = median(step[step <= SHORTEST_STEP_FACTOR * step.min()])
        k2, off2 = _misfits(step, shortest, tol)
        if off2.sum() < off.sum() and np.count_nonzero(k2 == 1) >= MIN_SINGLE_STEP_SHARE * k2.size:
            period, k, off = shortest, k2, off2
    return period, k, off


@dataclass(frozen=True)
class _Grid:
    """The uniform sample grid the rows of a file lie on."""

    index: np.ndarray   # grid position of each row
    time: np.ndarray    # time of each grid point (s)
    period: object      # the grid's period (s)
    notes: tuple = ()   # the accepted jitter and the re-phased gaps, when the stamps were replaced by the grid

    @property
    def size(self) -> int:
        return int(self.index[-1]) + 1


def _rephased(path, t, lines, column, tol, rephase):
    """The stamps with the stamps after each gap of :data:`REPHASE_MIN_PERIODS` or more periods that lies off
    the grid moved onto it (by at most half a period), and the note saying so.

    Without ``rephase`` (no ``max_gap``) such a gap is refused, with the options that handle it.
    """
    step = np.diff(t)
    period, k, off = _nominal_period(step, tol)
    gaps = np.flatnonzero(off & (step >= REPHASE_MIN_PERIODS * period))
    if not gaps.size:
        return t, None
    i = int(gaps[0])
    if not rephase:
        raise LogError(f"gap of {step[i]:g} s ({step[i] / period:.3g} periods of {period:g} s) between valid samples, "
                       "after which the stamps lie off the grid before it", path=path, line=int(lines[i + 1]),
                       column=column, fix=_FIX_GAP + ", or --resample S")
    shifts = np.zeros(t.size)
    for g in gaps:
        shifts[g + 1:] += k[g] * period - step[g]
    moved = ", ".join(f"{k[g] * period - step[g]:+.3g} s after line {int(lines[g])}"
                      for g in gaps[:3]) + (" ..." if gaps.size > 3 else "")
    note = (f"{gaps.size} gap(s) after which the stamps restart off the {period:g} s grid taken as whole periods: "
            f"the stamps after them moved by {moved} (CV and PV alike)")
    return t + shifts, note


def _fit_grid(path, t, lines, column, tol, rephase=False) -> _Grid:
    """The uniform grid through the stamps ``t``; refuse stamps off it by more than ``tol`` periods.

    ``rephase`` (a ``max_gap`` was given): a gap after which the stamps restart on another
    phase is taken as whole periods (:func:`_rephased`).
    """
    t, rephase_note = _rephased(path, t, lines, column, tol, rephase)
    step = np.diff(t)
    period0, k, off = _nominal_period(step, tol)
    if off.any():
        i = int(np.flatnonzero(off)[0]) + 1
        raise LogError(f"non-uniform sampling: interval {step[i - 1]:g} s before this row, the period is "
                       f"{period0:g} s", path=path, line=int(lines[i]), column=column, fix=_FIX_RESAMPLE)
    if k.sum() > MAX_GRID_GROWTH * t.size + MAX_GRID_SLACK:
        i = int(np.argmax(k)) + 1
        raise LogError(f"gap of {step[i - 1]:g} s ({int(k[i - 1]) - 1} missing samples at {period0:g} s) is far too "
                       "long to fill", path=path, line=int(lines[i]), column=column,
                       fix="split the record or remove the stray time stamp")
    index = np.concatenate(([0], np.cumsum(k))).astype(np.int64)
    # The period and origin of the grid by least squares over all stamps: a logger whose
    # clock runs slightly slow drifts, and the fit follows it.
    period, origin = np.polyfit(index, t - t[0], 1)  # relative to t[0]: epoch-sized stamps stay well conditioned
    deviation = (t - t[0]) - (origin + period * index)
    worst = float(np.max(np.abs(deviation)))
    if worst > tol * period:
        i = int(np.argmax(np.abs(deviation)))
        raise LogError(f"time stamps drift {worst:g} s from a uniform {period:g} s grid", path=path,
                       line=int(lines[i]), column=column, fix=_FIX_RESAMPLE)
    notes = (rephase_note,) if rephase_note else ()
    exact = worst <= UNIFORM_TOLERANCE * period
    if exact and np.all(k == 1):
        return _Grid(index, t, period, notes)
    # The grid starts at the first stamp (t = 0 stays 0); its period is the fitted one,
    # or, for exactly uniform stamps with missing samples, the end-to-end mean.
    if exact:
        period = (t[-1] - t[0]) / index[-1]
    grid_t = t[0] + period * np.arange(index[-1] + 1)
    if not exact:
        notes += (f"time-stamp jitter up to {worst * 1000:.3g} ms around a uniform {period:.6g} s grid "
                  f"accepted (tolerance {tol:g} of the period); time replaced by the grid",)
    return _Grid(index, grid_t, period, notes)


def _on_grid(grid: _Grid, values):
    """``values`` at their grid points, NaN at the missing ones."""
    full = np.full(grid.size, np.nan)
    full[grid.index] = values
    return full


# ---------------------------------------------------------------------------------------------
# Gaps: missing samples and masked cells


def gap_runs(missing):
    """(start, stop) index pairs of the runs of True in a boolean array."""
    if not missing.any():
        return []
    edges = np.diff(np.concatenate(([0], missing.view(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def _gap_cause(a, b, role, grid, names):
    """What made the gap ``a:b`` of ``role`` ('CV'/'PV'), and the column to name."""
    rows_missing = bool(np.all(np.isin(np.arange(a, b), grid.index, invert=True)))
    cause = "missing samples" if rows_missing else f"masked {role} cells"
    column = names[0] if rows_missing else names[1] if role == "CV" else names[2]
    return cause, column


def _long_gaps(path, runs, grid, grid_lines, names, opts):
    """The inner gaps longer than ``max_gap`` (overlapping CV and PV runs merged), and how many
    values the shorter ones leave to fill; a long gap is refused unless ``gap='split'``."""
    m, period = grid.size, grid.period
    long_runs = []
    filled = 0
    for a, b, role in runs:
        if a == 0 or b == m:
            continue
        span = (b - a + 1) * period
        if span <= opts.max_gap + ROUNDING_SLACK * period:
            filled += b - a
            continue
        if opts.gap != "split":
            what, column = _gap_cause(a, b, role, grid, names)
            raise LogError(f"gap ({what}) of {span:g} s between valid samples exceeds max_gap = "
                           f"{opts.max_gap:g} s", path=path, line=int(grid_lines[a]), column=column,
                           fix="raise --max-gap, or split the record at long gaps (gap='split')")
        if long_runs and a <= long_runs[-1][1]:
            long_runs[-1] = (long_runs[-1][0], max(b, long_runs[-1][1]))
        else:
            long_runs.append((a, b))
    return long_runs, filled


def _segment_bounds(leading, trailing, long_runs):
    """(start, stop) of the segments between the long gaps, within ``leading:trailing``."""
    bounds = []
    start = leading
    for a, b in long_runs:
        bounds.append((start, a))
        start = b
    bounds.append((start, trailing))
    return bounds


def _filled(full_cv, full_pv):
    """Short gaps filled: CV held (what the controller output did between scans), PV from the nearest
    valid sample (a value the file holds: its resolution is kept)."""
    return np.nan_to_num(held(full_cv), nan=float(full_cv[~np.isnan(full_cv)][0])), nearest_valid(full_pv)


def _gap_segments(path, grid, full, grid_lines, names, units, notes, opts) -> list:
    """The Log segments of a grid with gaps (NaN in ``full.cv``/``full.pv``), as ``opts`` asks.

    ``full`` holds the grid's ``cv``, ``pv``, ``sp`` (held already), ``sp_name`` and
    ``drop`` (the dropouts).  A gap made of dropouts only is filled without ``max_gap``.
    """
    m = grid.size
    full_cv, full_pv, drop = full.cv, full.pv, full.drop
    runs = sorted(set((int(a), int(b), role) for role, values in (("CV", full_cv), ("PV", full_pv))
                      for a, b in gap_runs(np.isnan(values))))
    others = [r for r in runs if not (r[2] == "PV" and drop[r[0]:r[1]].all())]
    leading = max([b for a, b, _ in runs if a == 0], default=0)
    trailing = min([a for a, b, _ in runs if b == m], default=m)
    if opts.max_gap is None and others:
        a, b, role = others[0]
        span = (b - a + 1) * grid.period
        cause, column = _gap_cause(a, b, role, grid, names)
        raise LogError(f"gap: {cause}, {b - a} sample(s) ({span:g} s between valid samples)", path=path,
                       line=int(grid_lines[a]), column=column, fix=_FIX_GAP)
    if leading >= trailing:
        raise LogError("no sample has both a valid CV and a valid PV", path=path, fix="check the masked columns")
    long_runs, filled = _long_gaps(path, others, grid, grid_lines, names, opts)
    bounds = _segment_bounds(leading, trailing, long_runs)
    fill_cv, fill_pv = _filled(full_cv, full_pv)
    if leading:
        notes.append(f"first {leading} sample(s) dropped: no valid CV/PV before line {int(grid_lines[leading])}")
    if trailing < m:
        notes.append(f"last {m - trailing} sample(s) dropped: no valid CV/PV after line {int(grid_lines[trailing - 1])}")
    if filled:
        notes.append(f"{filled} missing sample value(s) filled across gaps up to max_gap = {opts.max_gap:g} s "
                     "(CV held, PV from the nearest valid sample)")
    logs = []
    for a, b in bounds:
        if b - a < MIN_SAMPLES:
            continue
        seg_notes = list(notes)
        if len(bounds) > 1:
            seg_notes.append(f"segment of lines {int(grid_lines[a])}..{int(grid_lines[b - 1])}: the record was split "
                             f"at {len(bounds) - 1} gap(s) longer than max_gap = {opts.max_gap:g} s")
        # the values filled inside this segment (long gaps lie between segments, never inside one)
        filled_here = int(np.isnan(full_cv[a:b]).sum() + np.isnan(full_pv[a:b]).sum())
        logs.append(Log(grid.time[a:b], fill_cv[a:b], fill_pv[a:b], names, units, path, tuple(seg_notes),
                        filled_here, sp=None if full.sp is None else full.sp[a:b], sp_name=full.sp_name,
                        dropouts=int(drop[a:b].sum())))
    if not logs:
        raise LogError(f"every segment between gaps is shorter than {MIN_SAMPLES} samples", path=path,
                       line=int(grid_lines[0]), fix="raise --max-gap (max_gap=S) to fill the gaps")
    return logs


@dataclass(frozen=True)
class _OnGrid:
    """The series on the grid: NaN at missing samples and masked cells (the setpoint held already)."""

    cv: np.ndarray
    pv: np.ndarray
    sp: np.ndarray | None
    sp_name: str | None
    drop: np.ndarray


def regularize(path, t, cv, pv, lines, names, units, notes, opts, extra: Extra | None = None) -> list:
    """Validate the time axis, then handle jitter, gaps, masked cells and resampling.

    Parameters
    ----------
    path : str
        The file (for errors and :attr:`Log.source`).
    t, cv, pv : numpy.ndarray
        Time in seconds and the values as read; NaN marks a masked cell.
    lines : numpy.ndarray
        File line of each row.
    names : tuple of str
        Column names (time, CV, PV).
    units : dict
        The Log's units.
    notes : list of str
        What the reader did so far; the notes of this step are appended.
    opts : hotrod_nlp.io.options.ReadOptions
    extra : Extra, optional
        The setpoint (held across gaps and masked cells, NaN before its first valid value)
        and the PV dropouts (NaN in ``pv`` already; filled without ``max_gap``).

    Returns
    -------
    list of Log
        One segment, or with ``gap='split'`` every segment between gaps longer than ``max_gap``.
    """
    extra = extra or Extra()
    _require_time_axis(path, t, lines, names[0])
    drop = np.zeros(t.size, dtype=bool) if extra.dropouts is None else np.asarray(extra.dropouts, dtype=bool)
    if opts.resample is not None:
        return [resample(path, t, cv, pv, lines, names, units, notes, opts, Extra(extra.sp, extra.sp_name, drop))]
    grid = _fit_grid(path, t, lines, names[0], opts.jitter_tolerance, rephase=opts.max_gap is not None)
    notes.extend(grid.notes)
    full = _OnGrid(_on_grid(grid, cv), _on_grid(grid, pv), None if extra.sp is None else held(_on_grid(grid, extra.sp)),
                   extra.sp_name, _on_grid(grid, drop.astype(float)) == 1.0)
    if not (np.isnan(full.cv).any() or np.isnan(full.pv).any()):
        return [Log(grid.time, full.cv, full.pv, names, units, path, tuple(notes), sp=full.sp, sp_name=full.sp_name)]
    # file line of each grid point (the next real row for a missing sample)
    pos = np.searchsorted(grid.index, np.arange(grid.size))
    grid_lines = np.asarray(lines)[np.minimum(pos, t.size - 1)]
    return _gap_segments(path, grid, full, grid_lines, names, units, notes, opts)


# ---------------------------------------------------------------------------------------------
# Resampling


def _longest_interval(path, t, lines, ok_cv, ok_pv, names, opts) -> float:
    """The longest interval between valid CV or PV samples; refuse one longer than ``max_gap``."""
    longest_step = 0.0
    for ok, role in ((ok_cv, "CV"), (ok_pv, "PV")):
        tv = t[ok]
        if tv.size > 1:
            steps = np.diff(tv)
            i = int(np.argmax(steps))
            longest_step = max(longest_step, float(steps[i]))
            if opts.max_gap is not None and steps[i] > opts.max_gap + ROUNDING_SLACK:
                line = int(np.asarray(lines)[ok][i + 1])
                raise LogError(f"gap of {steps[i]:g} s between valid {role} samples exceeds max_gap = "
                               f"{opts.max_gap:g} s", path=path, line=line,
                               column=names[1] if role == "CV" else names[2], fix="raise --max-gap")
    return longest_step


def _held_at(tv, values, grid, slack):
    """The latest of ``values`` (at the times ``tv``) at or before each ``grid`` time (the first before it)."""
    return values[np.maximum(np.searchsorted(tv, grid + slack, side="right") - 1, 0)]


def _nearest_at(tv, values, grid, slack):
    """The value of the sample nearest in time to each ``grid`` time (the earlier one on a tie); ``tv.size >= 2``."""
    j = np.clip(np.searchsorted(tv, grid, side="left"), 1, tv.size - 1)
    earlier = grid - tv[j - 1] <= tv[j] - grid + slack
    return values[np.where(earlier, j - 1, j)]


def resample(path, t, cv, pv, lines, names, units, notes, opts, extra: Extra | None = None) -> Log:
    """Resample to ``opts.resample`` seconds: CV and setpoint by zero-order hold, PV from the nearest sample
    in time; masked cells skipped.

    The PV is never interpolated: each resampled PV is a value the file holds, so its
    logging resolution stays what it was (linear interpolation between 0.01 °C steps
    made the resolution look 1e-4).  The nearest sample is at most half a period from
    the grid point, with no systematic delay (a hold would delay the PV by half a period
    on average).  Parameters are those of :func:`regularize` (``t`` strictly increasing).
    """
    extra = extra or Extra()
    period = float(opts.resample)
    ok_cv, ok_pv = np.isfinite(cv), np.isfinite(pv)
    if ok_cv.sum() < 1 or ok_pv.sum() < MIN_SAMPLES:
        raise LogError(f"too few valid samples to resample: {int(ok_cv.sum())} CV and {int(ok_pv.sum())} PV, "
                       f"at least 1 CV and {MIN_SAMPLES} PV needed", path=path,
                       fix="mask fewer cells (check the masked columns) or export a longer record")
    start = max(t[ok_cv][0], t[ok_pv][0])
    stop = t[ok_pv][-1]
    span = (stop - start) / period
    if span > MAX_GRID_GROWTH * t.size + MAX_GRID_SLACK:
        i = int(np.argmax(np.diff(t))) + 1
        raise LogError(f"resampling {stop - start:g} s at {period:g} s would make {span:.3g} samples out of {t.size}",
                       path=path, line=int(np.asarray(lines)[i]), column=names[0],
                       fix="check the time column for a stray stamp, or pass a larger --resample period")
    count = int(np.floor(span + ROUNDING_SLACK)) + 1
    if count < MIN_SAMPLES:
        raise LogError(f"the record ({stop - start:g} s) is shorter than two resampling periods of {period:g} s",
                       path=path, fix="pass a smaller --resample period")
    grid = start + period * np.arange(count)
    slack = ROUNDING_SLACK * period
    new_cv = _held_at(t[ok_cv], cv[ok_cv], grid, slack)
    new_pv = _nearest_at(t[ok_pv], pv[ok_pv], grid, slack)
    new_sp = None
    if extra.sp is not None:
        ok_sp = np.isfinite(extra.sp)
        new_sp = np.full(count, np.nan)
        if ok_sp.any():
            new_sp = np.where(grid + slack >= t[ok_sp][0], _held_at(t[ok_sp], extra.sp[ok_sp], grid, slack), np.nan)
    longest_step = _longest_interval(path, t, lines, ok_cv, ok_pv, names, opts)
    masked = int((~ok_cv).sum() + (~ok_pv).sum())
    notes.append(f"resampled from {t.size} samples (longest interval {longest_step:g} s) to {count} samples at "
                 f"{period:g} s: CV by zero-order hold, PV from the nearest sample"
                 + (f"; {masked} masked cell(s) skipped" if masked else ""))
    drops = 0 if extra.dropouts is None else int(np.count_nonzero(extra.dropouts))
    return Log(grid, new_cv, new_pv, names, units, path, tuple(notes), sp=new_sp, sp_name=extra.sp_name,
               dropouts=drops)
