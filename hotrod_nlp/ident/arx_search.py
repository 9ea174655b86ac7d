r"""The automated T/d search of the worksheet's ARX fit (``hotrod arx --auto``, the fit's start).

The worksheet fixes the decimation ``T = 19`` and the PV shift ``d = 12``; its ISE cannot
choose them, because it is averaged over different points for each ``T``.
:func:`search_arx` fits every (T, d) of a grid (default :func:`default_search_ranges`,
from the step response's apparent dead time and rise, :func:`step_features`) and ranks
them by ``mse_1s``: the continuous-time equivalent of each fit simulated at the log's own
rate over the whole record (:mod:`hotrod_nlp.ident.arx`, docs/arx.md).  The regressions
of one T are solved as batches (:func:`_batch_lstsq`), and the free runs and whole-record
simulations of all candidates are one recursion each (the ``_grid_*`` functions), so the
default grid costs tens of milliseconds.  When no least-squares model is physical, the
:data:`CONSTRAINED_SEARCH_COUNT` candidates of smallest ISE are refitted by the constrained QP.

Where a C compiler is present, the design matrices, the free runs and the mode recursion of
the whole-record simulations (Python-level loops over the samples in numpy) are small C
kernels compiled once per machine and cached (:mod:`hotrod_nlp.compiled`, loaded once per
process).  They perform the numpy path's double operations in the same order, with
IEEE-exact flags (no reassociation, no fused multiply-add), and leave the sums over the
samples to numpy, so the search's numbers are the same to the bit either way; without a
compiler, with ``HOTROD_NO_NATIVE=1`` or after a failed compile the numpy path runs
(:func:`native_available`).  At N = 86 400 the fit's start grid takes 0.14 s of CPU instead of
0.70 s, and at N = 10^6 the search no longer raises the process's peak memory (docs/arx.md, "The
search").
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np

from hotrod_nlp import compiled
from hotrod_nlp.errors import FitError, OptionError
from hotrod_nlp.ident.arx import (MIN_REGRESSION_ROWS, REPEATED_POLE_SPLIT, REPEATED_RATE_RTOL, ArxData, ArxResult,
                                  fit_arx_constrained_data, fit_arx_data, whole_samples)
from hotrod_nlp.io import median, require_excitation, unique

__all__ = ["ArxCandidate", "ArxSearch", "search_arx", "search_arx_checked", "detect_gain_sign", "step_features",
           "default_search_ranges", "native_available", "CONSTRAINED_SEARCH_COUNT", "NO_STEP_GRID",
           "POINTS_ACROSS_RISE"]

#: Candidates (smallest worksheet ISE) refitted by the QP when no least-squares fit is physical.
CONSTRAINED_SEARCH_COUNT = 8
#: Without a usable step response the grid is T = 1..NO_STEP_GRID, d = 0..NO_STEP_GRID.
NO_STEP_GRID = 20
#: The largest default T leaves at least this many decimated samples across the 10-90 % rise.
POINTS_ACROSS_RISE = 10
# step_features: the final PV is the median of the last 1/_FINAL_FRACTION_DIVISOR of the record;
# a response counts when it exceeds _RESPONSE_BANDS noise bands; the rise runs from _RISE_FROM
# to _RISE_TO of the change.
_FINAL_FRACTION_DIVISOR = 20
_RESPONSE_BANDS = 2.0
_RISE_FROM, _RISE_TO = 0.1, 0.9
# _batch_lstsq: a diagonal of R below this fraction of the largest makes the regression rank deficient.
_RANK_RTOL = 1e-10
# _grid_regressions: the designs of one T are formed and factorised in chunks of shifts of at most
# this many entries (2**20 doubles, 8 MB: one regression of 175 000 rows).  Measured at N = 86 400 on
# the start's grid: 0.13-0.16 s as for the whole batch (8 x 86 400 x 6 doubles, 33 MB, and twice that
# inside the QR), peak memory 84 MB instead of 115 MB
_DESIGN_ENTRIES = 2 ** 20
# the C kernels' compiler flags: optimised, but IEEE-exact (no reassociation, no fused multiply-add),
# so that each kernel performs the numpy path's double operations in the same order (bit for bit)
_C_FLAGS = compiled.ieee_flags("-O2")
# the search's C kernels (_load_native): its design matrices, its free runs and its whole-record
# simulations (the numpy path's Python-level loops over the samples).  Each performs the operations of
# the numpy path it replaces, in its order; the sums over samples stay numpy's (np.sum over an array of
# the same shape and layout), as numpy's summation order is its own.
_C_SOURCE = r"""
#include <math.h>

/* The augmented, column-scaled design [Phi / scale | y] of one T (b candidates, rows regression rows,
   C order (b, rows, 6)) and the column scales (b, 5): _grid_regressions' numpy path, entry for entry.
   Two passes over the samples: the scales (np.max(np.abs(.)), NaN kept), then the scaled rows. */
static void design_row(long n, long T, long d, long npts, long j, const double *cv, const double *pv,
                       double *r) {
    const double v = (j + 2 < npts) ? 1.0 : 0.0;            /* the valid mask as a double */
    long k0 = j * T + d, k1 = k0 + T, k2 = k1 + T;
    if (k0 > n - 1) k0 = n - 1;
    if (k1 > n - 1) k1 = n - 1;
    if (k2 > n - 1) k2 = n - 1;
    r[0] = pv[k1] * v; r[1] = pv[k0] * v;
    r[2] = cv[(j + 1) * T] * v; r[3] = cv[j * T] * v; r[4] = 1.0 * v;
    r[5] = pv[k2] * v;
}

void hotrod_arx_design(long n, long b, long rows, long T, const long *d, const long *npts,
                       const double *cv, const double *pv, double *M, double *scale) {
    for (long i = 0; i < b; ++i) {
        double s[5] = {0.0, 0.0, 0.0, 0.0, 0.0}, r[6];
        int nan[5] = {0, 0, 0, 0, 0};
        for (long j = 0; j < rows; ++j) {
            design_row(n, T, d[i], npts[i], j, cv, pv, r);
            for (long c = 0; c < 5; ++c) {
                const double a = fabs(r[c]);
                nan[c] |= isnan(a);
                s[c] = a > s[c] ? a : s[c];
            }
        }
        for (long c = 0; c < 5; ++c) {
            if (nan[c]) s[c] = NAN;                              /* numpy's max of a NaN column */
            scale[i * 5 + c] = s[c] == 0.0 ? 1.0 : s[c];
        }
        double *Mi = M + i * rows * 6;
        for (long j = 0; j < rows; ++j) {
            design_row(n, T, d[i], npts[i], j, cv, pv, r);
            for (long c = 0; c < 5; ++c) Mi[j * 6 + c] = r[c] / scale[i * 5 + c];
            Mi[j * 6 + 5] = r[5];
        }
    }
}

/* The squared free-run errors (K, b) of b candidates (zero from each one's own length m on):
   _grid_free_run_ise's recursion est[k] = a1 est[k-1] + a2 est[k-2] + ((b1 CV[k-1] + b2 CV[k-2]) + c).
   est (2 b) holds the last two estimates of each candidate; points outer, so sq is written row by row. */
void hotrod_arx_free_run(long n, long b, long K, const long *T, const long *d, const long *m,
                         const double *theta, const double *cv, const double *pv, double *est, double *sq) {
    double *e0 = est, *e1 = est + b;
    for (long i = 0; i < b; ++i) { e0[i] = pv[d[i]]; e1[i] = pv[T[i] + d[i]]; }   /* est starts as PV */
    for (long k = 0; k < K; ++k) {
        double *row = sq + k * b;
        for (long i = 0; i < b; ++i) {
            const long t = T[i];
            if (k >= m[i]) { row[i] = 0.0; continue; }
            double e2;
            if (k < 2) {
                e2 = k ? e1[i] : e0[i];
            } else {
                const double *th = theta + 5 * i;
                double drive = th[2] * cv[(k - 1) * t] + th[3] * cv[(k - 2) * t];
                drive = drive + th[4];
                e2 = th[0] * e1[i];
                e2 = e2 + th[1] * e0[i];
                e2 = e2 + drive;
                e0[i] = e1[i]; e1[i] = e2;
            }
            const double err = pv[k * t + d[i]] - e2;
            row[i] = err * err;
        }
    }
}

/* The squared errors of every candidate's whole-record simulation, P candidates in G groups, group g
   those whose output is shifted by shifts[g] whole samples; group g is the candidates
   cols[starts[g] .. starts[g+1]) (base in the same order), its errors the C-order (n, size) block at
   sq + n starts[g].  Per sample k: the delay-free responses Z[k] of the candidates' two first-order
   modes (j and P + j), _grid_mse_1s' recursion x = p x + (g0 du[k-1] + g1 du[k-2]), or + g01 du[k-1]
   while du is constant (x, 2 P, zero on entry), kept in a ring of R rows (R > every shift below n);
   then e = pv[k] - (base + Z[k - shift]) (base alone before the shift). */
void hotrod_arx_sim_errors(long n, long P, long G, long R, const long *starts, const long *shifts,
                           const long *cols, const double *base, const double *p, const double *g0,
                           const double *g1, const double *g01, const double *du, const double *pv,
                           double *x, double *ring, double *sq) {
    const long P2 = 2 * P;
    double prev = 0.0;
    for (long j = 0; j < P; ++j) ring[j] = 0.0;                  /* Z[0]: at rest */
    for (long k = 0; k < n; ++k) {
        if (k > 0) {
            const double cur = du[k - 1];
            double *row = ring + (k % R) * P;
            if (cur == prev) {
                if (cur != 0.0)
                    for (long j = 0; j < P2; ++j) x[j] = x[j] * p[j] + g01[j] * cur;
                else
                    for (long j = 0; j < P2; ++j) x[j] = x[j] * p[j];
            } else {
                for (long j = 0; j < P2; ++j) x[j] = x[j] * p[j] + (g0[j] * cur + g1[j] * prev);
            }
            for (long j = 0; j < P; ++j) row[j] = x[j] + x[P + j];
            prev = cur;
        }
        for (long g = 0; g < G; ++g) {
            const long lo = starts[g], size = starts[g + 1] - lo;
            double *out = sq + n * lo + k * size;
            if (k < shifts[g]) {
                for (long q = 0; q < size; ++q) { double e = pv[k] - base[lo + q]; out[q] = e * e; }
            } else {
                const double *z = ring + ((k - shifts[g]) % R) * P;
                for (long q = 0; q < size; ++q) {
                    double e = pv[k] - (base[lo + q] + z[cols[lo + q]]);
                    out[q] = e * e;
                }
            }
        }
    }
}
"""
# [(design, free run, simulation errors) compiled functions, or None] once looked up (first use)
_NATIVE: list = []
# the C type of the kernels' index arrays (C long)
_LONG = np.dtype(ctypes.c_long)


def _load_native():
    """The compiled ``(design, free run, simulation errors)`` kernels of :data:`_C_SOURCE`, or None (no
    compiler, ``HOTROD_NO_NATIVE=1``, a failed compile: the numpy paths run, with the same results)."""
    names = ("hotrod_arx_design", "hotrod_arx_free_run", "hotrod_arx_sim_errors")
    return compiled.functions("arx_search", _C_SOURCE, _C_FLAGS, tuple(
        (name, [ctypes.c_long] * longs + [ctypes.c_void_p] * pointers, None)
        for name, longs, pointers in zip(names, (4, 3, 4), (6, 8, 13))))


def _native():
    """The compiled kernels (looked up once per process), or None."""
    return compiled.once(_NATIVE, _load_native)


def native_available() -> bool:
    """Whether the search runs its compiled C kernels in this process (else the numpy paths, same results)."""
    return _native() is not None


def _ptr(a) -> int:
    """The data address of a C-contiguous array, for the kernels."""
    return a.ctypes.data


def step_features(log) -> dict | None:
    """Apparent dead time and 10-90 % rise time (samples) of the response to the first CV change.

    The PV noise band is the larger of the PV's spread before the change and
    half its resolution (smallest non-zero PV step; 0.5 °F for whole degrees).
    The apparent dead time is the first sample after the change outside that
    band; the rise runs from 10 % to 90 % of the change between the pre-change
    median and the median of the last 5 % of the record.  ``None`` when there
    is no CV change or no PV response beyond twice the band.
    """
    cv, pv = np.asarray(log.cv), np.asarray(log.pv)
    changes = np.flatnonzero(np.diff(cv)) + 1
    if changes.size == 0:
        return None
    j0 = int(changes[0])
    pre = pv[:j0]
    base = median(pre)
    steps = np.abs(np.diff(pv))
    steps = steps[steps > 0]
    band = max(float(np.max(np.abs(pre - base))), 0.5 * float(steps.min()) if steps.size else 0.0)
    final = median(pv[-max(1, pv.size // _FINAL_FRACTION_DIVISOR):])
    total = final - base
    if abs(total) <= _RESPONSE_BANDS * band or abs(total) == 0.0:
        return None
    after = pv[j0:]
    out = np.flatnonzero(np.abs(after - base) > band)
    frac = (after - base) / total
    i10, i90 = np.flatnonzero(frac >= _RISE_FROM), np.flatnonzero(frac >= _RISE_TO)
    if out.size == 0 or i10.size == 0 or i90.size == 0:
        return None
    return {"change_index": j0, "band": band, "dead_time": int(out[0]),
            "rise_10_90": int(i90[0] - i10[0]), "pv_change": total}


def default_search_ranges(log) -> tuple[list, list, str]:
    """The (T, d) grid :func:`search_arx` tries by default, and the rule in words.

    * ``T = 1 .. rise/10``: at least ten decimated samples across the 10-90 %
      rise, so the second-order model sees the S-shaped response;
    * ``d = 0 .. apparent dead time``: a shift beyond the first visible PV
      movement would ask the model to answer before it is driven (the fit's
      fraction-of-a-step term and the decimation lag cover the rest);
    * both clipped so every fit keeps ``MIN_REGRESSION_ROWS`` rows.

    Without a usable step response (no CV change, no PV response) the grid is
    ``T = 1 .. 20``, ``d = 0 .. 20``.
    """
    f = step_features(log)
    if f is None:
        T_max, d_max = NO_STEP_GRID, NO_STEP_GRID
        rule = f"no clear step response: T = 1..{NO_STEP_GRID}, d = 0..{NO_STEP_GRID}"
    else:
        T_max = max(1, f["rise_10_90"] // POINTS_ACROSS_RISE)
        d_max = f["dead_time"]
        rule = (f"T = 1..rise/10 = {T_max} (10-90 % rise {f['rise_10_90']} samples), "
                f"d = 0..apparent dead time = {d_max} samples")
    span = MIN_REGRESSION_ROWS + 1
    d_max = max(0, min(d_max, log.n - 1 - span))
    T_max = max(1, min(T_max, (log.n - 1 - d_max) // span))
    return list(range(1, T_max + 1)), list(range(0, d_max + 1)), rule


@dataclass(frozen=True)
class ArxCandidate:
    """One (T, d) of the search: the worksheet's ISE and the comparable ``mse_1s``."""

    T: int
    d: int
    ise: float
    mse_1s: float
    physical: bool
    gain: float
    tau1: float
    tau2: float
    dead_time: float
    ambient: float
    method: str = "lstsq"

    def to_dict(self) -> dict:
        return {"T": self.T, "d": self.d, "ise": self.ise, "mse_1s": self.mse_1s, "physical": self.physical,
                "gain": self.gain, "tau1": self.tau1, "tau2": self.tau2, "dead_time": self.dead_time,
                "ambient": self.ambient, "method": self.method}


@dataclass(frozen=True, eq=False)
class ArxSearch:
    """Result of :func:`search_arx`.

    Attributes
    ----------
    best : ArxResult
        ``fit_arx`` at the (T, d) that minimises ``criterion``.
    criterion : str
        ``"mse_1s"``.
    candidates : tuple of ArxCandidate
        Every (T, d) tried, in (T, d) order; non-physical ones have NaN
        ``mse_1s`` and are not ranked.
    ise_minimiser : ArxCandidate
        The candidate with the smallest worksheet ISE (shown to explain why
        that ISE cannot rank different T).
    rule : str
        How the ranges were chosen.
    """

    best: ArxResult
    criterion: str
    candidates: tuple
    ise_minimiser: ArxCandidate
    rule: str

    def ranked(self, count: int | None = None) -> list:
        ok = [c for c in self.candidates if c.physical and np.isfinite(c.mse_1s)]
        ok.sort(key=lambda c: c.mse_1s)
        return ok if count is None else ok[:count]

    def to_dict(self) -> dict:
        out = self.best.to_dict()
        out.update({"criterion": self.criterion, "rule": self.rule,
                    "n_candidates": len(self.candidates),
                    "n_physical": sum(c.physical for c in self.candidates),
                    "ise_minimiser": self.ise_minimiser.to_dict(),
                    "candidates": [c.to_dict() for c in self.candidates]})
        return out

    def summary(self, count: int = 10) -> str:
        b, m = self.best, self.ise_minimiser
        lines = [f"T/d search over {len(self.candidates)} candidates ({self.rule}), criterion {self.criterion}",
                 f"{'T':>4} {'d':>4} {'mse_1s':>10} {'ISE':>10} {'gain':>8} {'tau1':>9} {'tau2':>8} {'dead':>7}"]
        for c in self.ranked(count):
            lines.append(f"{c.T:4d} {c.d:4d} {c.mse_1s:10.5f} {c.ise:10.5f} {c.gain:8.4f} "
                         f"{c.tau1:9.3f} {c.tau2:8.3f} {c.dead_time:7.2f}")
        lines.append(f"chosen: T = {b.T}, d = {b.d}, mse_1s = {b.mse_1s:.6f}")
        lines.append(f"the worksheet's ISE would pick T = {m.T}, d = {m.d} (ISE {m.ise:.6f}) whose "
                     + (f"mse_1s is {m.mse_1s:.6f}" if np.isfinite(m.mse_1s) else "model is not physical"))
        return b.summary() + "\n" + "\n".join(lines)


def _design(cv, pv, T: int, ds, npts, rows: int) -> tuple:
    r"""``(M, scale)``: the augmented design :math:`[\Phi / s\,|\,y]` of the regressions of one ``T``
    (one per shift in ``ds``, zero rows padding the shorter ones) and its column scales :math:`s`
    (each column's largest magnitude, 1 for a zero column), shape ``(len(ds), 1, 5)``.  ``rows`` is the
    regressions' common number of rows, that of the T's longest (its smallest shift), so that a
    regression's matrix, and with it its QR, is the same whichever chunk of shifts it is formed in.

    Row :math:`j` of shift :math:`d` is :math:`[y_{j+1}, y_j, u_{j+1}, u_j, 1 \,|\, y_{j+2}]` with
    :math:`y_k = PV[kT + d]`, :math:`u_k = CV[kT]` (docs/arx.md).  From the compiled kernel when there is
    one (the same entries, without the numpy path's intermediate stacks), else numpy.
    """
    n = pv.size
    funcs = _native()
    if funcs is not None:
        M, scale = np.empty((ds.size, rows, 6)), np.empty((ds.size, 1, 5))
        d, m = np.ascontiguousarray(ds, dtype=_LONG), np.ascontiguousarray(npts, dtype=_LONG)
        funcs[0](n, ds.size, rows, int(T), _ptr(d), _ptr(m), _ptr(cv), _ptr(pv), _ptr(M), _ptr(scale))
        return M, scale
    k = np.arange(rows + 2)
    PV = pv[np.minimum(k[None, :] * T + ds[:, None], n - 1)]
    CV = cv[k * T]
    valid = (np.arange(rows)[None, :] + 2) < npts[:, None]
    Phi = np.empty((ds.size, rows, 5))
    Phi[:, :, 0], Phi[:, :, 1] = PV[:, 1:-1], PV[:, :-2]
    Phi[:, :, 2], Phi[:, :, 3], Phi[:, :, 4] = CV[1:-1], CV[:-2], 1.0
    Phi *= valid[:, :, None]
    scale = np.max(np.abs(Phi), axis=1, keepdims=True)
    scale[scale == 0] = 1.0
    return np.concatenate([Phi / scale, (PV[:, 2:] * valid)[..., None]], axis=2), scale


def _batch_lstsq(M, scale):
    r"""Least squares for a stack of problems (zero rows pad the shorter ones), from their augmented,
    column-scaled designs ``M`` :math:`= [\Phi / s\,|\,y]` and scales ``s`` (:func:`_design`).

    QR of the augmented matrix (``mode="r"``: Q is never formed): its R is
    :math:`[[R, Q^T y], [0, r]]`, so :math:`R\theta = Q^T y` is solved with the triangle alone.
    Columns are scaled to unit maximum first, and the solution scaled back.
    """
    R = np.linalg.qr(M, mode="r")
    Rt, qty = R[:, :5, :5], R[:, :5, 5]
    diag = np.abs(np.diagonal(Rt, axis1=1, axis2=2))
    ok = np.all(diag > _RANK_RTOL * np.max(diag, axis=1, keepdims=True), axis=1)
    Rt = np.where(ok[:, None, None], Rt, np.eye(5))   # keep the batch solvable; flagged rank deficient
    v = np.linalg.solve(Rt, qty[..., None])[..., 0]
    return v / scale[:, 0, :], ok


def _zoh_shape_array(p_fast, p_slow):
    """Vectorised :func:`hotrod_nlp.ident.arx._zoh_shape` (distinct poles; a repeated pole is split
    by REPEATED_RATE_RTOL relative)."""
    a, b = -np.log(p_fast), -np.log(p_slow)
    b = np.where(np.abs(b - a) <= REPEATED_RATE_RTOL * np.maximum(a, b), a * (1 - REPEATED_RATE_RTOL), b)
    A = (b * (1 - p_fast) - a * (1 - p_slow)) / (b - a)
    B = (a * p_fast * (1 - p_slow) - b * p_slow * (1 - p_fast)) / (b - a)
    return B / (A + B)


def _grid_regressions(cv, pv, T_values, d_values):
    """theta, rank flags, T, d, number of decimated points for every feasible (T, d)."""
    n = pv.size
    span = MIN_REGRESSION_ROWS + 1
    thetas, oks, Ts, ds_all, npts_all = [], [], [], [], []
    for T in T_values:
        ds = np.array([x for x in d_values if (n - 1 - x) // T >= span], dtype=int)
        if ds.size == 0:
            continue
        npts = (n - 1 - ds) // T + 1
        rows = int(npts.max()) - 2
        # chunks of shifts, so that the designs' memory stays bounded on long records (the QR of each
        # regression is its own LAPACK call either way: the same numbers)
        step = max(1, _DESIGN_ENTRIES // (6 * rows))
        for lo in range(0, ds.size, step):
            theta, ok = _batch_lstsq(*_design(cv, pv, T, ds[lo:lo + step], npts[lo:lo + step], rows))
            thetas.append(theta)
            oks.append(ok)
        Ts.append(np.full(ds.size, T))
        ds_all.append(ds)
        npts_all.append(npts)
    if not thetas:
        return None
    return (np.concatenate(thetas), np.concatenate(oks), np.concatenate(Ts), np.concatenate(ds_all),
            np.concatenate(npts_all))


def _grid_free_run_ise(cv, pv, theta, Ts, ds, npts):
    """The worksheet's ISE for every candidate at once.

    Candidates are grouped in bands of similar record length (within a factor
    of 2); each band runs one recursion vectorised over its candidates, so the
    number of Python-level steps is about twice the longest record.
    """
    n = pv.size
    ise = np.empty(npts.size)
    order = np.argsort(-npts, kind="stable")
    start = 0
    while start < order.size:
        longest = npts[order[start]]
        stop = start + int(np.searchsorted(-npts[order[start:]], -(longest // 2), side="right"))
        idx = order[start:stop]
        sq = _free_run_squares(cv, pv, theta[idx], Ts[idx], ds[idx], npts[idx], int(longest))
        ise[idx] = np.sum(sq, axis=0) / npts[idx]
        start = stop
    return ise


def _free_run_squares(cv, pv, theta, T, d, m, longest: int):
    """The squared free-run errors ``(longest, candidates)`` of a band of candidates, zero from each
    one's own length ``m`` on (:func:`_grid_free_run_ise`): compiled, or one numpy recursion vectorised
    over the band (the same double operations in the same order)."""
    n = pv.size
    funcs = _native()
    if funcs is not None:
        sq, state = np.empty((longest, T.size)), np.empty(2 * T.size)
        th = np.ascontiguousarray(theta, dtype=float)
        T, d, m = (np.ascontiguousarray(a, dtype=_LONG) for a in (T, d, m))
        funcs[1](n, T.size, longest, _ptr(T), _ptr(d), _ptr(m), _ptr(th), _ptr(cv), _ptr(pv), _ptr(state),
                 _ptr(sq))
        return sq
    k = np.arange(longest)[:, None]                     # (points, candidates)
    CV = cv[np.minimum(k * T[None, :], n - 1)]
    PV = pv[np.minimum(k * T[None, :] + d[None, :], n - 1)]
    a1, a2, b1, b2, c = theta.T
    drive = b1 * CV[1:-1] + b2 * CV[:-2] + c
    est = PV.copy()
    tmp = np.empty(T.size)
    with np.errstate(over="ignore", invalid="ignore"):
        for j in range(longest - 2):
            row = est[j + 2]
            np.multiply(a1, est[j + 1], out=row)
            np.multiply(a2, est[j], out=tmp)
            row += tmp
            row += drive[j]
        err = np.where(k < m[None, :], PV - est, 0.0)
        return err * err


def _grid_mse_1s(cv, pv, gain, tau1, tau2, dead, ambient, h):
    """mse_1s of :func:`simulate_sopdt` for every physical candidate at once (exact ZOH sampling).

    Each candidate is two first-order modes (partial fractions); the modes of all
    candidates are one state vector stepped together.  The integer part of the
    delay shifts the output, the fractional part is in the input weights.
    """
    n = pv.size
    P = gain.size
    tau2 = np.where(tau1 - tau2 <= REPEATED_POLE_SPLIT * tau1, tau1 * (1 - REPEATED_POLE_SPLIT), tau2)
    steps = dead / h
    m = np.floor(steps).astype(int)
    phi = steps - m
    p = np.concatenate([np.exp(-h / tau1), np.exp(-h / tau2)])
    K = np.concatenate([gain * tau1 / (tau1 - tau2), -gain * tau2 / (tau1 - tau2)])
    pf = p ** (1 - np.concatenate([phi, phi]))
    g0, g1 = K * (1 - pf), K * (pf - p)           # weights of u[k-m] and u[k-m-1] in x[k+1]
    du = cv - cv[0]
    base = ambient + gain * cv[0]
    shifts = unique(m)
    groups = [np.flatnonzero(m == shift) for shift in shifts]
    funcs = _native()
    if funcs is not None:
        return _compiled_sse(funcs[2], pv, du, p, g0, g1, base, shifts, groups) / n
    Z = _mode_responses(du, p, g0, g1, P)
    sse = np.empty(P)
    for shift, cols in zip(shifts, groups):
        model = np.broadcast_to(base[cols], (n, cols.size)).copy()
        if shift < n:
            model[shift:] += Z[: n - shift, cols]
        e = pv[:, None] - model
        sse[cols] = np.sum(e * e, axis=0)
    return sse / n


def _compiled_sse(kernel, pv, du, p, g0, g1, base, shifts, groups):
    """The sums of squared errors of :func:`_grid_mse_1s`' candidates from the compiled kernel: every
    group's squared errors (the numpy path's ``e * e``) in one pass over the samples, each group a C-order
    ``(n, size)`` block of one buffer, summed by numpy as the numpy path sums them."""
    n, P = pv.size, base.size
    cols = np.ascontiguousarray(np.concatenate(groups), dtype=_LONG)
    starts = np.ascontiguousarray(np.cumsum([0] + [g.size for g in groups]), dtype=_LONG)
    shift_c, b = np.ascontiguousarray(shifts, dtype=_LONG), np.ascontiguousarray(base[cols])
    below = shifts[shifts < n]
    ring_rows = int(below.max()) + 1 if below.size else 1          # Z[k - shift] for every shift < n
    p, g0, g1 = (np.ascontiguousarray(a, dtype=float) for a in (p, g0, g1))
    g01 = g0 + g1
    state, ring, buffer = np.zeros(2 * P), np.empty(ring_rows * P), np.empty(n * P)
    kernel(n, P, shifts.size, ring_rows, _ptr(starts), _ptr(shift_c), _ptr(cols), _ptr(b), _ptr(p), _ptr(g0),
           _ptr(g1), _ptr(g01), _ptr(du), _ptr(pv), _ptr(state), _ptr(ring), _ptr(buffer))
    sse = np.empty(P)
    for lo, hi, group in zip(starts[:-1], starts[1:], groups):
        sse[group] = np.sum(buffer[n * lo:n * hi].reshape(n, hi - lo), axis=0)
    return sse


def _mode_responses(du, p, g0, g1, P: int):
    """The delay-free responses ``Z`` ``(n, P)`` of :func:`_grid_mse_1s`' candidates (their two modes
    ``j`` and ``P + j`` summed) by the numpy path: one recursion vectorised over the modes (the compiled
    kernel of :func:`_compiled_sse` does the same double operations in the same order)."""
    n = du.size
    g01 = g0 + g1
    x = np.zeros(2 * P)
    Z = np.zeros((n, P))                          # delay-free response, modes summed
    steady = None                                 # (value, g01 * value) while du is constant
    prev = 0.0                                    # du before the record
    for i in range(n - 1):
        # x[i+1] = p x[i] + g0 du[i] + g1 du[i-1]  (delay-free; the shift comes below)
        x *= p
        cur = du[i]
        if cur == prev:
            if cur != 0.0:
                if steady is None or steady[0] != cur:
                    steady = (cur, g01 * cur)
                x += steady[1]
        else:
            x += g0 * cur + g1 * prev
        np.add(x[:P], x[P:], out=Z[i + 1])
        prev = cur
    return Z


def search_arx(log, T_values=None, d_values=None, *, gain_sign: float | None = None) -> ArxSearch:
    """Search T and d: rank every ARX fit by ``mse_1s``, comparable across T.

    Parameters
    ----------
    log : Log
    T_values, d_values : iterable of int, optional
        Grid to try; default :func:`default_search_ranges`.  Pairs that leave
        fewer than ``MIN_REGRESSION_ROWS`` regression rows are skipped.
    gain_sign : {+1, -1} or None
        Expected sign of the static gain; other candidates are not physical.  None (the default):
        the sign the data show (:func:`detect_gain_sign`, from the same grid of fits).

    Returns
    -------
    ArxSearch
        When no least-squares candidate is physical, the ``CONSTRAINED_SEARCH_COUNT``
        candidates with the smallest worksheet ISE are refitted by
        :func:`hotrod_nlp.ident.arx.fit_arx_constrained` and ranked (``method="constrained"`` in the
        table, said in ``rule``); :class:`FitError` when none of those is physical either.

    Notes
    -----
    The regressions of one T are solved together (batched QR); the free-run
    ISE and the whole-record simulation (the same exact ZOH sampling as
    :func:`hotrod_nlp.ident.arx.simulate_sopdt`) run as one recursion vectorised over all
    candidates, so the default grid on Hotrod.txt (897 candidates) takes a few
    tens of milliseconds (measured in docs/arx.md).
    """
    require_excitation(log)
    return search_arx_checked(log, T_values, d_values, gain_sign=gain_sign)


def search_arx_checked(log, T_values=None, d_values=None, *, gain_sign: float | None = None) -> ArxSearch:
    """:func:`search_arx` on a log its caller has checked with ``require_excitation`` (the fit's start)."""
    T_values, d_values, rule = _search_grid(log, T_values, d_values)
    cv, pv = np.ascontiguousarray(log.cv, dtype=float), np.ascontiguousarray(log.pv, dtype=float)
    n, h = pv.size, float(log.sample_period)
    grid = _grid_regressions(cv, pv, T_values, d_values)
    if grid is None:
        raise OptionError(f"no (T, d) pair of the search leaves {MIN_REGRESSION_ROWS} regression rows in "
                          f"{n} samples (fix: smaller T or d values)")
    theta, ok, Ts, ds, npts = grid
    ise = np.where(ok, _grid_free_run_ise(cv, pv, theta, Ts, ds, npts), np.nan)
    if gain_sign is None:
        gain_sign, continuous = _sign_of_grid(cv, pv, h, grid)
    else:
        continuous = _grid_continuous(cv, pv, h, grid, gain_sign)
    physical, gain, tau1, tau2, dead, ambient, mse = continuous
    candidates = tuple(ArxCandidate(*row) for row in zip(
        Ts.tolist(), ds.tolist(), ise.tolist(), mse.tolist(), physical.tolist(), gain.tolist(),
        tau1.tolist(), tau2.tolist(), dead.tolist(), ambient.tolist()))
    finite = np.isfinite(mse)
    by_ise = candidates[int(np.nanargmin(np.where(np.isfinite(ise), ise, np.inf)))]
    if not finite.any():
        candidates, refitted = _rank_constrained(log, candidates, ise, mse, Ts, ds, gain_sign)
        finite = np.isfinite(mse)
        if not finite.any():
            raise FitError(f"none of the {Ts.size} (T, d) candidates gives a physical ARX model, not even "
                           "constrained (fix: a log with a cleaner step)")
        rule += (f"; no least-squares fit was physical: the constrained QP ranked the "
                 f"{refitted} candidates of smallest ISE")
    chosen = candidates[int(np.nanargmin(np.where(finite, mse, np.inf)))]
    # every candidate's (T, d) fits the log (the grid keeps only those)
    best = fit_arx_data(ArxData.at(log, chosen.T, chosen.d), gain_sign=gain_sign)
    return ArxSearch(best=best, criterion="mse_1s", candidates=candidates, ise_minimiser=by_ise, rule=rule)


def detect_gain_sign(log, T_values=None, d_values=None) -> float:
    """The sign of the static gain the data show: ``-1.0`` for a reverse-acting process, else ``+1.0``.

    The least-squares ARX fits of the grid do not depend on the expected sign (the regression is
    linear in the PV, so PV -> -PV turns every fit's gain and ambient round and keeps its poles);
    only which of them are physical does.  The sign is the one whose best physical candidate has
    the smaller ``mse_1s``; ``+1`` when no candidate of either sign is physical (the search then
    refits the constrained QP with a positive gain, as before) or on a tie.  ``log`` is checked
    by the caller (``require_excitation``), as for :func:`search_arx_checked`.

    Parameters
    ----------
    log : Log
    T_values, d_values : iterable of int, optional
        The grid (default :func:`default_search_ranges`), as for :func:`search_arx`.
    """
    T_values, d_values, _ = _search_grid(log, T_values, d_values)
    cv, pv = np.ascontiguousarray(log.cv, dtype=float), np.ascontiguousarray(log.pv, dtype=float)
    grid = _grid_regressions(cv, pv, T_values, d_values)
    if grid is None:
        return 1.0
    return _sign_of_grid(cv, pv, float(log.sample_period), grid)[0]


def _sign_of_grid(cv, pv, h, grid) -> tuple:
    """``(sign, continuous equivalents for that sign)`` of a grid of least-squares fits: the sign whose
    best physical candidate has the smaller ``mse_1s`` (``+1`` on a tie or when neither has one)."""
    continuous = {sign: _grid_continuous(cv, pv, h, grid, sign) for sign in (1.0, -1.0)}
    best = {}
    for sign, results in continuous.items():
        mse = results[-1]
        best[sign] = float(np.min(mse[np.isfinite(mse)])) if np.isfinite(mse).any() else np.inf
    sign = -1.0 if best[-1.0] < best[1.0] else 1.0
    return sign, continuous[sign]


def _search_grid(log, T_values, d_values) -> tuple:
    """``(T_values, d_values, rule)``: the grid asked for (default :func:`default_search_ranges`),
    sorted and checked; :class:`OptionError` for values that are not whole or out of range."""
    default_T, default_d, rule = default_search_ranges(log)
    if T_values is not None or d_values is not None:
        rule = "given grid"
    T_values = sorted({whole_samples(t, "--T") for t in (default_T if T_values is None else T_values)})
    d_values = sorted({whole_samples(x, "--d") for x in (default_d if d_values is None else d_values)})
    if not T_values or T_values[0] < 1:
        raise OptionError("option --T: search values must be whole numbers >= 1")
    if not d_values or d_values[0] < 0:
        raise OptionError("option --d: search values must be whole numbers >= 0")
    return T_values, d_values, rule


def _grid_continuous(cv, pv, h, grid, gain_sign) -> tuple:
    """``(physical, gain, tau1, tau2, dead_time, ambient, mse_1s)`` for every candidate of ``grid``
    (NaN where not physical): the continuous-time equivalent of each fit and its mse_1s."""
    theta, ok, Ts, ds, npts = grid
    a1, a2, b1, b2, c = theta.T
    disc = a1 * a1 + 4 * a2
    root = np.sqrt(np.maximum(disc, 0.0))
    p_lo, p_hi = 0.5 * (a1 - root), 0.5 * (a1 + root)
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = (b1 + b2) / (1 - a1 - a2)
        physical = ok & (disc >= 0) & (p_lo > 0) & (p_hi < 1) & (gain * gain_sign > 0)
    nan = np.full(Ts.size, np.nan)
    tau1, tau2, dead, ambient, mse = nan.copy(), nan.copy(), nan.copy(), nan.copy(), nan.copy()
    if physical.any():
        P = physical
        Tp = Ts[P]
        tau2[P] = -Tp * h / np.log(p_lo[P])
        tau1[P] = -Tp * h / np.log(p_hi[P])
        ambient[P] = c[P] / (1 - a1[P] - a2[P])
        # decimation lag of the CV changes inside each candidate's record (see arx._decimation_lag)
        changes = np.flatnonzero(np.diff(cv)) + 1
        w = np.abs(cv[changes] - cv[changes - 1])
        inside = changes[None, :] <= ((npts[P] - 1) * Tp)[:, None]
        wsum = (inside * w).sum(axis=1)
        lag = (inside * w * ((-changes[None, :]) % Tp[:, None])).sum(axis=1) / np.where(wsum > 0, wsum, 1.0)
        shape = b2[P] / (b1[P] + b2[P]) - _zoh_shape_array(p_lo[P], p_hi[P])
        dead[P] = np.maximum(0.0, ds[P] + Tp * shape + lag) * h
        mse[P] = _grid_mse_1s(cv, pv, gain[P], tau1[P], tau2[P], dead[P], ambient[P], h)
    gain = np.where(physical, gain, np.nan)
    return physical, gain, tau1, tau2, dead, ambient, mse


def _rank_constrained(log, candidates, ise, mse, Ts, ds, gain_sign) -> tuple:
    """No least-squares model is physical: fit the constrained QP for the candidates with the
    smallest worksheet ISE (a QP costs ~0.1 s, so not for the whole grid) and rank those.

    Fills ``mse`` in place; returns ``(candidates, number refitted)``.
    """
    order = np.argsort(np.where(np.isfinite(ise), ise, np.inf), kind="stable")[:CONSTRAINED_SEARCH_COUNT]
    candidates = list(candidates)
    for i in order:
        # a grid candidate's (T, d) fits the log: no checks again
        con = fit_arx_constrained_data(ArxData.at(log, int(Ts[i]), int(ds[i])), gain_sign=gain_sign)
        if con.physical:
            mse[i] = con.mse_1s
            candidates[i] = ArxCandidate(int(Ts[i]), int(ds[i]), con.ise, con.mse_1s, True, con.gain,
                                         con.tau[1], con.tau[0], con.dead_time, con.ambient, "constrained")
    return tuple(candidates), order.size
