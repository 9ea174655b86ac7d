r"""The simplified refined instrumental variable method for continuous-time models (SRIVC).

A start for the shooting fit that works on any excitation: step tests, PRBS, closed-loop
routine data and short moves.  The worksheet's ARX fit (:mod:`hotrod_nlp.ident.arx`) minimises
the one-step *equation* error of a decimated model, which weights the high frequencies of the
noise and is biased whenever the excitation is not a clean slow staircase (issue 11 measured
gain errors of up to 18 % on PRBS-like inputs).  SRIVC estimates the continuous-time transfer
function directly and converges to the *output-error* (simulation-error) optimum, the criterion
the shooting fit itself minimises.

Model
-----
For a dead time :math:`\theta` (fixed inside one SRIVC run) and the CV held between samples
(zero-order hold, ZOH),

.. math::

    \mathrm{PV}(t) = c + \frac{B(p)}{A(p)}\,\tilde u(t-\theta) + e(t),
    \qquad A(p) = p^n + a_1 p^{n-1} + \dots + a_n,\quad B(p) = b_0,

with :math:`p = d/dt`, :math:`\tilde u = u - u_0` the CV's deviation from its first value,
:math:`c` the PV level of the steady state at :math:`u_0` (the record starts at rest, as the
fit's default ``ic="steady"``) and :math:`e` the measurement noise.  ``n = 2`` is the SOPDT
(:math:`a_1 = (\tau_1+\tau_2)/(\tau_1\tau_2)`, :math:`a_2 = 1/(\tau_1\tau_2)`, gain
:math:`G = b_0/a_2`), ``n = 1`` the FOPDT (:math:`a_1 = 1/\tau_1`, :math:`G = b_0/a_1`); the
ambient of the fit's models is :math:`T_a = c - G u_0`.

Iteration (Young & Jakeman 1980; Young 2011, ch. 8; Garnier & Wang 2008, ch. 4)
--------------------------------------------------------------------------------
Given the estimate :math:`\hat A_j, \hat b_{0,j}, \hat c_j` of iteration ``j``:

1. *Prefilter* every signal by :math:`f(p) = 1/\hat A_j(p)` and form its derivatives
   :math:`y_f^{(i)} = p^i/\hat A_j(p)\,(\mathrm{PV} - \hat c_j)`,
   :math:`u_f = 1/\hat A_j(p)\,\tilde u(t-\theta)`.  The prefilter is what makes the
   linear-in-the-parameters equation
   :math:`y_f^{(n)} = -a_1 y_f^{(n-1)} - \dots - a_n y_f + b_0 u_f + \delta` equivalent, at
   convergence, to the output error :math:`\mathrm{PV} - \hat c - (B/A)\tilde u`; ``δ``
   absorbs the change of the level ``c`` (its regressor is :math:`(A/\hat A_j)\,H = H`, the unit
   step at the record's start, exactly because :math:`A = \hat A_j` at the fixed point).
2. *Instrument*: the noise-free model output :math:`\hat x = (\hat b_{0,j}/\hat A_j)\,\tilde u`,
   prefiltered the same way, replaces the noisy PV in the instrument vector
   :math:`\zeta = [-\hat x_f^{(n-1)}, \dots, -\hat x_f, u_f, 1]`.  It is correlated with the
   regressors but not with the noise, so the estimate is consistent.
3. Solve :math:`(\sum \zeta \varphi^\top)\,\vartheta = \sum \zeta\, y_f^{(n)}` (column-scaled,
   :func:`numpy.linalg.lstsq`), set :math:`\hat c_{j+1} = \hat c_j + \delta` and repeat until
   the relative change of :math:`\vartheta` is below :data:`TOLERANCE`.

The first iteration uses the state-variable filter :math:`\hat A_0 = (p + 1/\tau_0)^n` and
least squares (the PV itself as instrument).  After convergence ``b0`` and ``c`` are refitted
by linear least squares on the simulated output (for fixed poles and delay the output error is
linear in them), so the reported gain and ambient are the output-error optimum for those poles.

Exact sampling
--------------
Every signal that comes from the CV is filtered *exactly*: the ZOH input delayed by
:math:`\theta = (m + \varphi) h` switches from :math:`u_{k-m-1}` to :math:`u_{k-m}` at
:math:`\varphi h` inside each sample interval, so the filter's state (controllable canonical
form of :math:`1/\hat A`, or of :math:`1/\hat A^2` for the instrument) samples to
:math:`x_{k+1} = \Phi x_k + \Gamma_1 u_{k-m-1} + \Gamma_0 u_{k-m}`, with the integrals from one
matrix exponential (Van Loan 1978).  The PV, a sampled continuous signal, is filtered with
linear interpolation between samples (first-order hold).  Each discrete filter runs as its state
recursion.  Where a C compiler is present the recursions are a small C library compiled once per
machine and cached (:mod:`hotrod_nlp.compiled`): one pass over the samples per iteration runs the
prefilter of the CV, of the PV and of the free response and the instrument's filter, and sums the
regression's products (:func:`_normal_equations`), and another reduces the output-error refit to
the triangular factor of its least-squares problem, block by block (:func:`_output_error_qr`).  A
run with a load (the one-pass kernels have no load regressors) runs its filters in C
(:func:`_filter`) and assembles its regressions in numpy.  Without a compiler or with
``HOTROD_NO_NATIVE=1`` the filters are numpy drives run every sample at once by a doubling scan
(:func:`_doubling_scan`): the same numbers to round-off (``tests/test_srivc.py``; the Hot Rod's
start moves by 2e-10 relative between the two).  The matrix exponentials of one iteration are one
batched evaluation.  The module imports numpy only (``scipy.signal`` alone costs about 1 s of CPU
to import, more than the rest of ``hotrod fit``).

Dead time
---------
The dead time is real-valued.  An outer 1-D search runs SRIVC on a grid of
:data:`DELAY_GRID_POINTS` dead times from 0 to the search's maximum (warm-starting each run from
its neighbour's :math:`\hat A`), keeps the one of smallest simulated-output MSE and refines it
by Brent's method (parabolic interpolation safeguarded by golden section; Brent 1973, ch. 5)
between its grid neighbours, to :data:`DELAY_REFINE_TOLERANCE` samples.  The grid stops early
when the answer is already determined: a model that starts at rest is flat until its delayed
inputs first move, so the spread of the PV over that prefix bounds its MSE from below, and the
bound grows with the delay (:func:`_prefix_bound`); once the bound at the previous grid delay
exceeds the best MSE so far, no longer delay can win (the Hot Rod: 5 grid runs instead of 25,
the same result).  With ``ic="free"`` there is no such bound and every grid delay is run: over the
prefix the model is its level plus the free response of a stable A, two decaying exponentials or
an oscillation damped as slowly as :data:`STABILITY_MARGIN` allows, which can follow the PV there,
so the prefix's spread bounds nothing.
The grid's runs only rank its delays and start the refinement, so they stop at
:data:`GRID_TOLERANCE`; every refinement run, and a grid run that stays the best, converges to
:data:`TOLERANCE`.

Closed loop.  With a discrete-time controller the CV depends only on past noise, and with a dead
time the instrument is uncorrelated with the current noise: SRIVC stays consistent in closed loop
for white measurement noise (González, Pan, Rojas & Welsh, "Consistency analysis of refined
instrumental variable methods for continuous-time system identification in closed-loop", 2024).
An unmeasured load is not in this model; it biases the start as it biases any output-error fit
without a load model.

References: Young & Jakeman, "Refined instrumental variable methods of recursive time-series
analysis, Part III: extensions", Int. J. Control 31 (1980); Young, *Recursive Estimation and
Time-Series Analysis*, 2nd ed. (2011), ch. 8; Garnier & Wang (eds.), *Identification of
Continuous-time Models from Sampled Data* (2008), ch. 4; Van Loan, "Computing integrals
involving the matrix exponential", IEEE TAC 23 (1978).
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass, replace

import numpy as np

from hotrod_nlp import compiled
from hotrod_nlp.errors import OptionError
from hotrod_nlp.io import require_excitation

__all__ = ["SrivcResult", "srivc", "srivc_at_delay", "state_scan", "native_scan_available", "continuous_start",
           "start_values", "choose_start", "MAX_ITERATIONS", "TOLERANCE", "GRID_TOLERANCE", "DELAY_GRID_POINTS",
           "DELAY_REFINE_TOLERANCE", "MAX_DELAY_FRACTION", "NATIVE_SCAN_STATES", "START_LAG_FRACTION",
           "START_LAG_SAMPLES", "STABILITY_MARGIN", "START_PREFERENCE_RATIO", "AUTO_LOAD_DIVISORS", "SUPPORTED_MODELS",
           "OWN_OPTIMUM_MODELS"]

#: SRIVC iterations at one dead time before it is declared not converged.
MAX_ITERATIONS = 40
#: Converged when the parameter vector moves less than this (relative, largest component).
TOLERANCE = 1e-7
#: ... except the runs of the delay grid, which only rank the grid's dead times and start the
#: refinement: they stop at this change (their MSE is then within about 1e-8 of the converged one,
#: as it is stationary at the fixed point); a grid run that stays the best is converged to TOLERANCE
GRID_TOLERANCE = 1e-4
#: Dead times of the outer grid (0 .. the maximum, evenly spaced).
DELAY_GRID_POINTS = 25
#: The refinement of the dead time (Brent's method) stops when the bracket around the best dead
#: time is this many samples wide (0.004: the Hot Rod's and six generated problems' MSE at or below
#: that of the golden-section search to 0.02 samples it replaced, in 31 runs instead of 43).
DELAY_REFINE_TOLERANCE = 0.004
#: The largest dead time searched, as a share of the record (a delay over a quarter of the record
#: leaves too little response after it to estimate the lags).
MAX_DELAY_FRACTION = 0.25
#: The state-variable filter of the first iteration has the time constant tau_0 = this share of
#: the record (at least START_LAG_SAMPLES samples): slow enough to pass the process's band.
START_LAG_FRACTION = 0.02
#: ... and at least this many samples.
START_LAG_SAMPLES = 5.0
#: A prefilter whose polynomial has a root with real part >= -this / record length is unstable
#: (the iteration has diverged).
STABILITY_MARGIN = 1e-3
# the grid stops when the prefix bound exceeds the best MSE by more than this (relative): round-off
# of the two sums can never end it early
_BOUND_MARGIN = 1e-9
# Brent's refinement stops after this many steps whatever the bracket (it needs about 6 on the
# Hot Rod and the generated problems; golden section alone would need 22 from a grid bracket)
_BRENT_MAX_STEPS = 60
# Brent's golden-section step: the share (3 - sqrt 5)/2 of the longer side of the bracket
_GOLDEN = (3.0 - math.sqrt(5.0)) / 2.0
# state_scan: once every entry of a power Phi^d of the state matrix is below this, the terms older than
# 2d samples add less than 1e-22 times the filter's own gain over them (far below round-off, even
# with the companion states' different scales), so the scan stops: on long records with a lag of
# 170 samples, after 14 passes instead of 17 at N = 86 400
_SCAN_FLOOR = 1e-22
#: State sizes the compiled recursion of :func:`state_scan` serves (SRIVC's filters have 1 to 4 states:
#: the prefilter 1/A and the instrument's 1/A^2 of a SOPDT); larger ones run the numpy scan.
NATIVE_SCAN_STATES = 4
# the C recursion's compiler flags: optimised, but IEEE-exact (no reassociation, no fused multiply-add),
# as the closed loop's (tuning/native.py), at -O3, which unrolls the loops over the states (measured on
# 3 rows of 86 400 samples: 2.0 / 3.8 ns per row and sample with 3 / 4 states, against 8.4 / 13 at -O2;
# the one-pass normal equations 0.6 ms against 1.2-1.5 ms per iteration).  The library compiles once
# per machine in about 0.9 s of CPU (gcc 12), then loads from the cache
_C_FLAGS = compiled.ieee_flags("-O3")
# _expm: scale until the norm is below this, then a Taylor series of _TAYLOR_TERMS terms.
_EXPM_NORM = 0.5
_TAYLOR_TERMS = 14
# the series' coefficients 1/k!, k = 0 .. 15 (zero beyond _TAYLOR_TERMS), as four blocks of four
_TAYLOR_BLOCKS = np.array([1.0 / math.factorial(k) if k <= _TAYLOR_TERMS else 0.0 for k in range(16)]).reshape(4, 4)
# the regression's columns are scaled to unit maximum; a column below this is zero
_COLUMN_FLOOR = 1e-300

#: :func:`choose_start` takes SRIVC's start over the ARX start when SRIVC's simulated MSE times this
#: factor is lower.  Until session 9 it was 1.25, so that the Hot Rod (ARX 0.219, SRIVC 0.1936, ratio
#: 1.13) kept its ARX start and every output bit for bit; now the fit's first solve starts warm from a
#: converged SRIVC start of the model itself (shooting._start_is_optimum): on the Hot Rod 3 IPOPT
#: iterations instead of 7, the same optimum to 9 digits (docs/fit.md), so the better start is taken.
START_PREFERENCE_RATIO = 1.0

#: ``load_segment="auto"``: no load, or segments of the record divided by each of these; the choice
#: is the smallest BIC (Schwarz 1978), N ln(MSE) + k ln(N), k the estimated quantities (the poles,
#: b0, the level, the dead time and one step per segment).  On 8 PI loops without a load it kept
#: "no load" 7 times (once record/4, gain error 0.1 %); on 8 with a load step it chose record/32 and
#: the gain within 1.3 %.
AUTO_LOAD_DIVISORS = (32, 16, 8, 4)

#: The fit models SRIVC gives a start for, and the SRIVC order each uses.
SUPPORTED_MODELS = {"fopdt": 1, "sopdt": 2, "sopdt3": 2}
#: The fit models SRIVC estimates as they are, so that its converged start is that model's own
#: simulated-output optimum (the Hot Rod: MSE 0.19364773924 against the fit's 0.19364773923); the
#: SOPDT3's start splits the SOPDT's faster lag, no optimum of its own.
OWN_OPTIMUM_MODELS = ("fopdt", "sopdt")


# --------------------------------------------------------------------------- exact filtering

def _expm_many(mats) -> list:
    """Matrix exponentials of small square matrices (sizes may differ), in one batched evaluation.

    Each matrix is padded with zero rows and columns to the largest size (the exponential of
    ``diag(M, 0)`` is ``diag(e^M, I)``, so the leading block is exactly ``e^M``), then the stack
    is scaled by ``2^s`` until every norm is below :data:`_EXPM_NORM` and its 14-term Taylor
    series (evaluated by Paterson & Stockmeyer's 1973 scheme) squared ``s`` times.  With ``||M / 2^s|| < 0.5`` the series is exact to round-off
    (the remainder is below ``0.5^15 / 15! = 2e-17``); the matrices here are at most 6 x 6.
    """
    sizes = [M.shape[0] for M in mats]
    size = max(sizes)
    A = np.zeros((len(mats), size, size))
    for j, M in enumerate(mats):
        A[j, :sizes[j], :sizes[j]] = M
    out = _expm_stack(A)
    return [out[j, :sizes[j], :sizes[j]] for j in range(len(mats))]


def _expm_stack(A: np.ndarray) -> np.ndarray:
    """The exponential of every matrix of the stack ``A`` (``(k, size, size)``) as :func:`_expm_many`."""
    size = A.shape[-1]
    norm = float(np.max(np.sum(np.abs(A), axis=2))) if size else 0.0
    s = max(0, int(math.ceil(math.log2(norm / _EXPM_NORM)))) if norm > _EXPM_NORM else 0
    A = A / (2.0 ** s)
    # Paterson-Stockmeyer: sum_k A^k/k! = B_0 + A^4 (B_1 + A^4 (B_2 + A^4 B_3)), B_j the blocks of
    # four terms in I, A, A^2, A^3 (6 products instead of 14)
    powers = np.empty((4,) + A.shape)
    powers[0] = np.eye(size)
    powers[1] = A
    powers[2] = A @ A
    powers[3] = powers[2] @ A
    blocks = (_TAYLOR_BLOCKS @ powers.reshape(4, -1)).reshape(powers.shape)
    A4 = powers[2] @ powers[2]
    out = blocks[3]
    for j in (2, 1, 0):
        out = out @ A4 + blocks[j]
    for _ in range(s):
        out = out @ out
    return out


def _expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential of one small matrix (:func:`_expm_many`)."""
    return _expm_many([np.asarray(M, dtype=float)])[0]


def state_scan(Phi: np.ndarray, drive: np.ndarray) -> np.ndarray:
    r"""All states of :math:`s_k = \Phi s_{k-1} + c_k` (:math:`s_{-1} = 0`) along the last axis.

    ``drive`` holds :math:`c` with shape ``(..., n, N)``, any leading batch shape.  Where the C
    recursion is compiled (:func:`native_scan_available`; up to :data:`NATIVE_SCAN_STATES` states) it
    runs the recursion sample by sample, as written; otherwise :func:`_doubling_scan`, the same states
    to round-off (``tests/test_srivc.py`` checks both against a plain loop to 1e-12 relative).
    """
    P = np.ascontiguousarray(Phi, dtype=float)
    c = np.ascontiguousarray(drive, dtype=float)
    n = P.shape[0] if P.ndim == 2 else 0
    func = _scan_function() if 1 <= n <= NATIVE_SCAN_STATES and c.ndim >= 2 and c.shape[-2] == n else None
    if func is None:
        return _doubling_scan(P, c)
    s = np.empty_like(c)
    func(c.size // max(1, n * c.shape[-1]), n, c.shape[-1], P.ctypes.data, c.ctypes.data, s.ctypes.data)
    return s


def _doubling_scan(P: np.ndarray, drive: np.ndarray, copy: bool = True) -> np.ndarray:
    r""":func:`state_scan` in numpy, every sample at once: the fallback without the C recursion.

    A doubling (Hillis & Steele 1986) scan: after the pass with offset :math:`d` every :math:`s_k`
    holds :math:`\sum_{j=k-2d+1}^{k} \Phi^{k-j} c_j`, so :math:`\lceil \log_2 N \rceil` vectorised
    passes give the recursion exactly (in place of ``N`` Python steps, and without ``scipy.signal``,
    whose import costs more than a whole ``hotrod fit``).  The scan stops early when every entry of
    the power of :math:`\Phi` is below :data:`_SCAN_FLOOR` (the rest would add only below round-off).
    ``copy`` False scans a float array ``drive`` in place.
    """
    s = np.array(drive, dtype=float) if copy else drive
    P = np.asarray(P, dtype=float)
    n_samples = s.shape[-1]
    d = 1
    while d < n_samples:
        s[..., d:] += P @ s[..., :-d]
        P = P @ P
        if np.abs(P).max() < _SCAN_FLOOR:
            break
        d *= 2
    return s


# The C recursion of state_scan: for each batch row, x = Phi x + c_k sample by sample (each state's sum
# left to right, then the drive added), written to s.  One function per state size (the loops over the
# states then unroll), and the rows of a batch advanced together, SCAN_GROUP at a time (their recursions
# are independent, so the processor overlaps them instead of waiting on one chain of additions).
_SCAN_SOURCE = r"""
#include <math.h>
#define SCAN_GROUP 4
#define SCAN_N(NN) \
static void scan_##NN(long batch, long N, const double *Phi, const double *c, double *s) { \
    double P[NN * NN]; \
    for (int q = 0; q < NN * NN; q++) P[q] = Phi[q]; \
    for (long b0 = 0; b0 < batch; b0 += SCAN_GROUP) { \
        long g = batch - b0 < SCAN_GROUP ? batch - b0 : SCAN_GROUP; \
        double x[SCAN_GROUP][NN]; \
        for (long r = 0; r < g; r++) for (int i = 0; i < NN; i++) x[r][i] = 0.0; \
        for (long k = 0; k < N; k++) { \
            for (long r = 0; r < g; r++) { \
                const double *cb = c + (b0 + r) * NN * N; \
                double *sb = s + (b0 + r) * NN * N; \
                double xn[NN]; \
                for (int i = 0; i < NN; i++) { \
                    double t = P[i * NN] * x[r][0]; \
                    for (int j = 1; j < NN; j++) t = t + P[i * NN + j] * x[r][j]; \
                    xn[i] = t + cb[i * N + k]; \
                } \
                for (int i = 0; i < NN; i++) { x[r][i] = xn[i]; sb[i * N + k] = xn[i]; } \
            } \
        } \
    } \
}
SCAN_N(1)
SCAN_N(2)
SCAN_N(3)
SCAN_N(4)

/* s_k = Phi s_(k-1) + c_k, s_(-1) = 0, for batch rows of n states and n_samples samples each
   (c and s: batch x n x n_samples, C order; Phi: n x n, C order); n from 1 to %(states)d. */
void hotrod_state_scan(long batch, long n, long n_samples, const double *Phi, const double *c, double *s) {
    switch (n) {
    case 1: scan_1(batch, n_samples, Phi, c, s); break;
    case 2: scan_2(batch, n_samples, Phi, c, s); break;
    case 3: scan_3(batch, n_samples, Phi, c, s); break;
    case 4: scan_4(batch, n_samples, Phi, c, s); break;
    }
}

/* The same recursion with the drive made from one signal per row, v (rows x (FILTER_PAD + n_samples),
   FILTER_PAD zeros before the record): c_0 = z, and c_k = a v_(k-p) + b v_(k-q) for k >= 1 (p, q at
   most FILTER_PAD), the products and the sum as in the numpy drives; only the first `keep` states
   of a row are written.  gains: rows x 3 x n (a, b, z); lags: rows x 3 (p, q, keep). */
#define FILTER_PAD 2
#define FILTER_N(NN) \
static void filter_##NN(long rows, long N, const double *Phi, const double *gains, const long *lags, \
                        const double *v, double *s) { \
    double P[NN * NN]; \
    for (int q = 0; q < NN * NN; q++) P[q] = Phi[q]; \
    for (long r0 = 0; r0 < rows; r0 += SCAN_GROUP) { \
        long g = rows - r0 < SCAN_GROUP ? rows - r0 : SCAN_GROUP; \
        double x[SCAN_GROUP][NN], a[SCAN_GROUP][NN], b[SCAN_GROUP][NN]; \
        const double *vp[SCAN_GROUP], *vq[SCAN_GROUP]; \
        double *sr[SCAN_GROUP]; \
        long keep[SCAN_GROUP]; \
        if (N < 1) return; \
        for (long r = 0; r < g; r++) { \
            const double *gr = gains + (r0 + r) * 3 * NN; \
            const long *lr = lags + 3 * (r0 + r); \
            for (int i = 0; i < NN; i++) { a[r][i] = gr[i]; b[r][i] = gr[NN + i]; } \
            vp[r] = v + (r0 + r) * (N + FILTER_PAD) + FILTER_PAD - lr[0]; \
            vq[r] = v + (r0 + r) * (N + FILTER_PAD) + FILTER_PAD - lr[1]; \
            keep[r] = lr[2]; \
            sr[r] = s + (r0 + r) * NN * N; \
            for (int i = 0; i < NN; i++) { \
                double t = P[i * NN] * 0.0; \
                for (int j = 1; j < NN; j++) t = t + P[i * NN + j] * 0.0; \
                x[r][i] = t + gr[2 * NN + i]; \
            } \
            for (int i = 0; i < keep[r]; i++) sr[r][i * N] = x[r][i]; \
        } \
        for (long k = 1; k < N; k++) { \
            for (long r = 0; r < g; r++) { \
                double up = vp[r][k], uq = vq[r][k]; \
                double xn[NN]; \
                for (int i = 0; i < NN; i++) { \
                    double t = P[i * NN] * x[r][0]; \
                    for (int j = 1; j < NN; j++) t = t + P[i * NN + j] * x[r][j]; \
                    xn[i] = t + (a[r][i] * up + b[r][i] * uq); \
                } \
                for (int i = 0; i < NN; i++) x[r][i] = xn[i]; \
                for (int i = 0; i < keep[r]; i++) sr[r][i * N + k] = xn[i]; \
            } \
        } \
    } \
}
FILTER_N(1)
FILTER_N(2)
FILTER_N(3)
FILTER_N(4)

/* rows x n x n_samples states s of the drives above (the states beyond a row's `keep` left as they
   are); n from 1 to %(states)d. */
void hotrod_filter(long rows, long n, long n_samples, const double *Phi, const double *gains, const long *lags,
                   const double *v, double *s) {
    switch (n) {
    case 1: filter_1(rows, n_samples, Phi, gains, lags, v, s); break;
    case 2: filter_2(rows, n_samples, Phi, gains, lags, v, s); break;
    case 3: filter_3(rows, n_samples, Phi, gains, lags, v, s); break;
    case 4: filter_4(rows, n_samples, Phi, gains, lags, v, s); break;
    }
}

/* One SRIVC iteration's normal equations without a load (hotrod_nlp.ident.srivc._normal_equations),
   in one pass over the samples: the prefilter 1/A (ORD states) of the delayed CV w held between
   samples (xz) and of y = PV - level linear between samples (xf), its free response (xi, with FREE),
   the instrument 1/A^2 (2 ORD states) of b0 w from the start z (xs, with IV); then the regressors
   phi = (-xf[ORD-1] .. -xf[0], xz[0], 1, xi[0] .. xi[ORD-1]), the instruments zeta (the same with xs
   for xf, with IV; phi itself without), the target t = y - a . xf, and the sums M = sum zeta phi^T,
   r = sum zeta t and scale_j = max |phi_j|, summed in blocks of NE_BLOCK samples.
   par: P1 (ORD x ORD), zoh0, zoh1, foh0, foh1, a (ORD each), g (ORD), P2 (2 ORD x 2 ORD), zoh0, zoh1,
   z (2 ORD each), b0.  out: M (np x np), r (np), scale (np), np = ORD + 2 (+ ORD with FREE). */
#define NE_BLOCK 256
#define NORMAL_N(ORD, FREE) \
static void normal_##ORD##_##FREE(long N, const double *par, const double *w, const double *y, double *out, \
                                  const int IV) { \
    enum { NP = ORD + 2 + (FREE ? ORD : 0), N2 = 2 * ORD }; \
    const double *P1 = par, *zoh0 = P1 + ORD * ORD, *zoh1 = zoh0 + ORD, *foh0 = zoh1 + ORD; \
    const double *foh1 = foh0 + ORD, *ac = foh1 + ORD, *g = ac + ORD, *P2 = g + ORD; \
    const double *zoh0b = P2 + N2 * N2, *zoh1b = zoh0b + N2, *z2 = zoh1b + N2; \
    double b0 = z2[N2]; \
    double xz[ORD], xf[ORD], xi[ORD], xs[N2], M[NP][NP], r[NP], sc[NP]; \
    for (int i = 0; i < ORD; i++) { xz[i] = 0.0; xf[i] = 0.0; xi[i] = 0.0; } \
    for (int i = 0; i < N2; i++) xs[i] = 0.0; \
    for (int i = 0; i < NP; i++) { r[i] = 0.0; sc[i] = 0.0; for (int j = 0; j < NP; j++) M[i][j] = 0.0; } \
    for (long k0 = 0; k0 < N; k0 += NE_BLOCK) { \
        long k1 = k0 + NE_BLOCK < N ? k0 + NE_BLOCK : N; \
        double Mb[NP][NP], rb[NP]; \
        for (int i = 0; i < NP; i++) { rb[i] = 0.0; for (int j = 0; j < NP; j++) Mb[i][j] = 0.0; } \
        for (long k = k0; k < k1; k++) { \
            double w1 = k >= 1 ? w[k - 1] : 0.0, w2 = k >= 2 ? w[k - 2] : 0.0; \
            double nz[ORD], nf[ORD], ni[ORD], ns[N2], phi[NP], zeta[NP]; \
            for (int i = 0; i < ORD; i++) { \
                double tz = P1[i * ORD] * xz[0], tf = P1[i * ORD] * xf[0], ti = P1[i * ORD] * xi[0]; \
                for (int j = 1; j < ORD; j++) { \
                    tz = tz + P1[i * ORD + j] * xz[j]; \
                    tf = tf + P1[i * ORD + j] * xf[j]; \
                    ti = ti + P1[i * ORD + j] * xi[j]; \
                } \
                nz[i] = tz + (zoh0[i] * w1 + zoh1[i] * w2); \
                nf[i] = k >= 1 ? tf + (foh0[i] * y[k - 1] + foh1[i] * y[k]) : tf + 0.0; \
                ni[i] = k == 0 ? ti + g[i] : ti + 0.0; \
            } \
            if (IV) { \
                double v1 = b0 * w1, v2 = b0 * w2; \
                for (int i = 0; i < N2; i++) { \
                    double t = P2[i * N2] * xs[0]; \
                    for (int j = 1; j < N2; j++) t = t + P2[i * N2 + j] * xs[j]; \
                    ns[i] = k == 0 ? t + z2[i] : t + (zoh0b[i] * v1 + zoh1b[i] * v2); \
                } \
                for (int i = 0; i < N2; i++) xs[i] = ns[i]; \
            } \
            for (int i = 0; i < ORD; i++) { xz[i] = nz[i]; xf[i] = nf[i]; xi[i] = ni[i]; } \
            double t = ac[0] * xf[0]; \
            for (int i = 1; i < ORD; i++) t = t + ac[i] * xf[i]; \
            t = y[k] - t; \
            for (int i = 0; i < ORD; i++) { \
                phi[i] = -xf[ORD - 1 - i]; \
                zeta[i] = IV ? -xs[ORD - 1 - i] : phi[i]; \
            } \
            phi[ORD] = zeta[ORD] = xz[0]; \
            phi[ORD + 1] = zeta[ORD + 1] = 1.0; \
            if (FREE) for (int i = 0; i < ORD; i++) phi[ORD + 2 + i] = zeta[ORD + 2 + i] = xi[i]; \
            for (int i = 0; i < NP; i++) { \
                for (int j = 0; j < NP; j++) Mb[i][j] = Mb[i][j] + zeta[i] * phi[j]; \
                rb[i] = rb[i] + zeta[i] * t; \
                double mag = fabs(phi[i]); \
                if (mag > sc[i]) sc[i] = mag; \
            } \
        } \
        for (int i = 0; i < NP; i++) { \
            r[i] = r[i] + rb[i]; \
            for (int j = 0; j < NP; j++) M[i][j] = M[i][j] + Mb[i][j]; \
        } \
    } \
    for (int i = 0; i < NP; i++) { \
        for (int j = 0; j < NP; j++) out[i * NP + j] = M[i][j]; \
        out[NP * NP + i] = r[i]; \
        out[NP * NP + NP + i] = sc[i]; \
    } \
}
NORMAL_N(1, 0)
NORMAL_N(1, 1)
NORMAL_N(2, 0)
NORMAL_N(2, 1)

/* the normal equations of an order 1 or 2 SRIVC iteration (above); free, iv: 0 or 1 */
void hotrod_srivc_normal(long order, long free, long iv, long n_samples, const double *par, const double *w,
                         const double *y, double *out) {
    long key = 4 * order + 2 * free + iv;
    switch (key) {
    case 4: normal_1_0(n_samples, par, w, y, out, 0); break;
    case 5: normal_1_0(n_samples, par, w, y, out, 1); break;
    case 6: normal_1_1(n_samples, par, w, y, out, 0); break;
    case 7: normal_1_1(n_samples, par, w, y, out, 1); break;
    case 8: normal_2_0(n_samples, par, w, y, out, 0); break;
    case 9: normal_2_0(n_samples, par, w, y, out, 1); break;
    case 10: normal_2_1(n_samples, par, w, y, out, 0); break;
    case 11: normal_2_1(n_samples, par, w, y, out, 1); break;
    }
}

/* The output-error refit without a load (hotrod_nlp.ident.srivc._output_error_qr): the rows
   a_k = (xz[0], 1, xi[0] .. xi[ORD-1] with FREE, PV_k) of the prefilter 1/A's response to the delayed
   CV w held between samples (xz, from rest) and of its free response (xi), reduced one block of
   OE_BLOCK rows at a time to the upper-triangular R of the QR factorisation of their whole stack
   (Householder reflections of [R; block], column by column: R's rows below the diagonal are zero,
   so each reflection acts on one row of R and the block).  par: P1 (ORD x ORD), zoh0, zoh1, g (ORD
   each).  out: R (nc x nc, row-major), nc = 3 (+ ORD with FREE). */
#define OE_BLOCK 256
__attribute__((noinline)) static void oe_reduce(int nc, double *R, double *B, long m) {
    /* B: nc columns of m rows each (column-major: B[l * OE_BLOCK + i]); sums in four interleaved parts */
    long m4 = m - (m & 3), i;
    for (int j = 0; j < nc; j++) {
        double *bj = B + j * OE_BLOCK, s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
        for (i = 0; i < m4; i += 4) {
            s0 = s0 + bj[i] * bj[i]; s1 = s1 + bj[i + 1] * bj[i + 1];
            s2 = s2 + bj[i + 2] * bj[i + 2]; s3 = s3 + bj[i + 3] * bj[i + 3];
        }
        for (i = m4; i < m; i++) s0 = s0 + bj[i] * bj[i];
        double sigma = (s0 + s1) + (s2 + s3);
        if (sigma == 0.0) continue;
        double x0 = R[j * nc + j], norm = sqrt(x0 * x0 + sigma);
        double alpha = x0 > 0.0 ? -norm : norm, v0 = x0 - alpha, vtv = v0 * v0 + sigma;
        for (int l = j + 1; l < nc; l++) {
            double *bl = B + l * OE_BLOCK, d0 = 0.0, d1 = 0.0, d2 = 0.0, d3 = 0.0;
            for (i = 0; i < m4; i += 4) {
                d0 = d0 + bj[i] * bl[i]; d1 = d1 + bj[i + 1] * bl[i + 1];
                d2 = d2 + bj[i + 2] * bl[i + 2]; d3 = d3 + bj[i + 3] * bl[i + 3];
            }
            for (i = m4; i < m; i++) d0 = d0 + bj[i] * bl[i];
            double f = 2.0 * (v0 * R[j * nc + l] + ((d0 + d1) + (d2 + d3))) / vtv;
            R[j * nc + l] = R[j * nc + l] - f * v0;
            for (i = 0; i < m; i++) bl[i] = bl[i] - f * bj[i];
        }
        R[j * nc + j] = alpha;
    }
}
#define OE_N(ORD, FREE) \
static void oe_##ORD##_##FREE(long N, const double *par, const double *w, const double *pv, double *R) { \
    enum { NC = 3 + (FREE ? ORD : 0) }; \
    const double *P1 = par, *zoh0 = P1 + ORD * ORD, *zoh1 = zoh0 + ORD, *g = zoh1 + ORD; \
    double xz[ORD], xi[ORD], B[NC * OE_BLOCK]; \
    for (int i = 0; i < ORD; i++) { xz[i] = 0.0; xi[i] = 0.0; } \
    for (int i = 0; i < NC * NC; i++) R[i] = 0.0; \
    long m = 0; \
    for (long k = 0; k < N; k++) { \
        double w1 = k >= 1 ? w[k - 1] : 0.0, w2 = k >= 2 ? w[k - 2] : 0.0, nz[ORD], ni[ORD]; \
        for (int i = 0; i < ORD; i++) { \
            double tz = P1[i * ORD] * xz[0], ti = P1[i * ORD] * xi[0]; \
            for (int j = 1; j < ORD; j++) { tz = tz + P1[i * ORD + j] * xz[j]; ti = ti + P1[i * ORD + j] * xi[j]; } \
            nz[i] = tz + (zoh0[i] * w1 + zoh1[i] * w2); \
            ni[i] = k == 0 ? ti + g[i] : ti + 0.0; \
        } \
        for (int i = 0; i < ORD; i++) { xz[i] = nz[i]; xi[i] = ni[i]; } \
        B[m] = xz[0]; \
        B[OE_BLOCK + m] = 1.0; \
        if (FREE) for (int i = 0; i < ORD; i++) B[(2 + i) * OE_BLOCK + m] = xi[i]; \
        B[(NC - 1) * OE_BLOCK + m] = pv[k]; \
        if (++m == OE_BLOCK) { oe_reduce(NC, R, B, m); m = 0; } \
    } \
    if (m) oe_reduce(NC, R, B, m); \
}
OE_N(1, 0)
OE_N(1, 1)
OE_N(2, 0)
OE_N(2, 1)

/* R of the output-error refit of an order 1 or 2 model (above); free: 0 or 1 */
void hotrod_srivc_output_error(long order, long free, long n_samples, const double *par, const double *w,
                               const double *pv, double *R) {
    switch (2 * order + free) {
    case 2: oe_1_0(n_samples, par, w, pv, R); break;
    case 3: oe_1_1(n_samples, par, w, pv, R); break;
    case 4: oe_2_0(n_samples, par, w, pv, R); break;
    case 5: oe_2_1(n_samples, par, w, pv, R); break;
    }
}
""" % {"states": NATIVE_SCAN_STATES}

# [(scan, filter, normal equations, output error) compiled functions, or None] once looked up (the first
# use in the process)
_SCAN: list = []


def _load_scan():
    """The compiled ``(hotrod_state_scan, hotrod_filter, hotrod_srivc_normal, hotrod_srivc_output_error)``,
    or None (no compiler, ``HOTROD_NO_NATIVE=1``, a failed compile)."""
    long, pointer = ctypes.c_long, ctypes.c_void_p
    return compiled.functions("srivc_scan", _SCAN_SOURCE, _C_FLAGS, (
        ("hotrod_state_scan", [long] * 3 + [pointer] * 3, None),
        ("hotrod_filter", [long] * 3 + [pointer] * 5, None),
        ("hotrod_srivc_normal", [long] * 4 + [pointer] * 4, None),
        ("hotrod_srivc_output_error", [long] * 3 + [pointer] * 4, None)))


def _native():
    return compiled.once(_SCAN, _load_scan)


def _scan_function():
    """The compiled state scan, or None."""
    funcs = _native()
    return None if funcs is None else funcs[0]


def native_scan_available() -> bool:
    """Whether :func:`state_scan` runs the compiled C recursion in this process."""
    return _scan_function() is not None


@dataclass(frozen=True)
class _Discrete:
    r"""The exact sampled state recursion of ``1/poly(p)`` (companion state ``[f, p f, ...]``) for one
    sample period and one delay fraction :math:`\varphi`.

    :math:`x_{k+1} = \Phi x_k + \Gamma^{y}_0 y_k + \Gamma^{y}_1 y_{k+1}` for a signal ``y`` linear
    between samples (the PV); :math:`x_{k+1} = \Phi x_k + \Gamma^{u}_0 u_{k-m} + \Gamma^{u}_1 u_{k-m-1}`
    for the ZOH input delayed by :math:`(m + \varphi) h`; :math:`x_k = \Phi^k g` for the free
    response (the impulse responses of :math:`p^q/\mathrm{poly}`).
    """

    Phi: np.ndarray
    foh0: np.ndarray
    foh1: np.ndarray
    zoh0: np.ndarray
    zoh1: np.ndarray
    g: np.ndarray
    F: np.ndarray               # the continuous companion matrix (Phi = e^(F h))


def _discretise_many(polys, h: float, phi: float) -> list:
    r""":class:`_Discrete` of each ``poly`` (monic), from one batched matrix exponential.

    Per polynomial three Van Loan (1978) block exponentials: ``[[F h, g h, 0], [0, 0, 1], [0, 0, 0]]``
    gives :math:`\Phi`, :math:`\Gamma_0 = \int_0^h e^{Fs}g\,ds` and the FOH's ramp integral
    :math:`\Gamma_1`; ``[[F tau, g tau], [0, 0]]`` at :math:`\tau = \varphi h` and
    :math:`(1-\varphi) h` gives :math:`e^{F\tau}` and :math:`\Gamma(\tau)`.  Over
    :math:`[t_k, t_{k+1})` the input delayed by :math:`(m+\varphi)h` is :math:`u_{k-m-1}` for
    :math:`\varphi h`, then :math:`u_{k-m}`, so
    :math:`x_{k+1} = \Phi x_k + e^{F(1-\varphi)h}\Gamma(\varphi h)\,u_{k-m-1} + \Gamma((1-\varphi)h)\,u_{k-m}`;
    with the PV linear between samples
    :math:`x_{k+1} = \Phi x_k + (\Gamma_0 - \Gamma_1) y_k + \Gamma_1 y_{k+1}`.
    """
    polys = [np.asarray(poly, dtype=float) for poly in polys]
    size = max(poly.size for poly in polys) + 1
    taus = np.array([h, phi * h, (1.0 - phi) * h])[:, None, None]
    A = np.zeros((3 * len(polys), size, size))
    companions = []
    for j, poly in enumerate(polys):
        # [[F, g], [0, 0]] (F the companion: ones above the diagonal, -poly reversed in its last row;
        # g = e_n) times each tau, zero-padded to one size (see _expm_many), and the FOH's ramp row
        n = poly.size - 1
        base = np.zeros((size, size))
        base[:n, 1:n + 1] = np.eye(n)
        base[n - 1, :n] = -poly[1:][::-1]
        A[3 * j: 3 * j + 3] = base * taus
        A[3 * j, n, n + 1] = 1.0
        companions.append(base[:n, :n])
    exps = _expm_stack(A)
    out = []
    for j, poly in enumerate(polys):
        n = poly.size - 1
        g = np.zeros(n)
        g[-1] = 1.0
        E, early, late = exps[3 * j: 3 * j + 3]
        gamma0, gamma1 = E[:n, n], E[:n, n + 1]
        out.append(_Discrete(Phi=E[:n, :n].copy(), foh0=gamma0 - gamma1, foh1=gamma1.copy(),
                             zoh0=late[:n, n].copy(), zoh1=late[:n, :n] @ early[:n, n], g=g,
                             F=companions[j]))
    return out


def _foh_drive(d: _Discrete, y: np.ndarray) -> np.ndarray:
    """The :func:`state_scan` drive ``(n, N)`` of ``y`` linear between samples: ``c_k`` is the input of
    ``x_k`` (``c_0 = 0``: zero initial state)."""
    c = np.zeros((d.g.size, y.size))
    c[:, 1:] = d.foh0[:, None] * y[None, :-1] + d.foh1[:, None] * y[None, 1:]
    return c


def _zoh_drive(d: _Discrete, w: np.ndarray) -> np.ndarray:
    """The :func:`state_scan` drive ``(rows, n, N)`` of the whole-sample-shifted inputs ``w`` (rows) held
    between samples and delayed by the fraction of ``d`` (``w`` before the record is zero)."""
    c = np.zeros((w.shape[0], d.g.size, w.shape[1]))
    c[:, :, 1] = d.zoh0[None, :] * w[:, :1]
    c[:, :, 2:] = d.zoh0[None, :, None] * w[:, None, 1:-1] + d.zoh1[None, :, None] * w[:, None, :-2]
    return c


def _impulse_drive(d: _Discrete, n_samples: int) -> np.ndarray:
    """The :func:`state_scan` drive ``(n, N)`` whose states are the free response ``x_k = Phi^k g``."""
    c = np.zeros((d.g.size, n_samples))
    c[:, 0] = d.g
    return c


# hotrod_filter's lags (p, q) of each kind of row: c_k = a v_(k-p) + b v_(k-q) for k >= 1, c_0 = z
_ZOH_LAGS = (1, 2)          # a = zoh0, b = zoh1: the input held over the interval, delayed by phi h
_FOH_LAGS = (1, 0)          # a = foh0, b = foh1: the signal linear between samples
_IMPULSE_LAGS = (0, 0)      # a = b = 0 (v zero), z = g: x_k = Phi^k g
# the zero samples before the record in hotrod_filter's signals (the largest lag)
_FILTER_PAD = 2


def _filter(d: _Discrete, w: np.ndarray, y: np.ndarray | None = None, impulse: bool = False, *,
            start: np.ndarray | None = None, keep: int | None = None) -> np.ndarray:
    """The states ``(rows, n, N)`` of the filter ``d`` driven by each row of ``w`` held between samples
    (:func:`_zoh_drive`; from the state ``start`` at the first sample, default zero), then by ``y``
    linear between samples (:func:`_foh_drive`, if given), then its free response
    (:func:`_impulse_drive`, if ``impulse``).  Of the rows of ``w`` only the first ``keep`` states
    (default all) are defined.

    With the C recursion the drives are formed inside it, sample by sample (the same products and
    sums as the numpy drives, without their ``rows x n x N`` arrays); otherwise the numpy drives
    are built and scanned by :func:`_doubling_scan`.
    """
    n, n_samples = d.g.size, w.shape[1]
    n_w = w.shape[0]
    funcs = _native() if 1 <= n <= NATIVE_SCAN_STATES and n_samples else None
    if funcs is None:
        parts = [_zoh_drive(d, w)] + ([_foh_drive(d, y)[None]] if y is not None else []) + (
            [_impulse_drive(d, n_samples)[None]] if impulse else [])
        drive = np.concatenate(parts)
        if start is not None:
            drive[:n_w, :, 0] = start
        return _doubling_scan(d.Phi, drive, copy=False)
    rows = n_w + (y is not None) + bool(impulse)
    v = np.zeros((rows, _FILTER_PAD + n_samples))
    gains = np.zeros((rows, 3, n))
    lags = np.zeros((rows, 3), dtype=np.dtype(ctypes.c_long))
    v[:n_w, _FILTER_PAD:] = w
    gains[:n_w, 0], gains[:n_w, 1] = d.zoh0, d.zoh1
    if start is not None:
        gains[:n_w, 2] = start
    lags[:n_w] = _ZOH_LAGS + (n if keep is None else keep,)
    row = n_w
    if y is not None:
        v[row, _FILTER_PAD:], gains[row, 0], gains[row, 1], lags[row] = y, d.foh0, d.foh1, _FOH_LAGS + (n,)
        row += 1
    if impulse:
        gains[row, 2], lags[row] = d.g, _IMPULSE_LAGS + (n,)
    P = np.ascontiguousarray(d.Phi, dtype=float)
    s = np.empty((rows, n, n_samples))
    funcs[1](rows, n, n_samples, P.ctypes.data, gains.ctypes.data, lags.ctypes.data, v.ctypes.data, s.ctypes.data)
    return s


@dataclass(frozen=True)
class _Run:
    """SRIVC at one dead time: the polynomial, b0, the level c, the MSE and how it ended."""

    poly: np.ndarray
    b0: float
    level: float
    mse: float
    iterations: int
    converged: bool
    dead_time: float
    load: tuple                 # the load's steps (% CV), one per segment after the first
    warm: tuple = ()            # (level, b0 and the load coefficients, initial state): a neighbour's start


def _stable(poly: np.ndarray, length: float) -> bool:
    """Every root of ``poly`` has a real part below ``-STABILITY_MARGIN / length``.

    Degrees 1 and 2 by Routh-Hurwitz on the shifted polynomial (``p = q - sigma``: its roots are in
    the left half-plane exactly when its coefficients are positive), higher degrees by their roots.
    """
    if not np.all(np.isfinite(poly)):
        return False
    sigma = STABILITY_MARGIN / length
    if poly.size == 2:
        return bool(poly[1] > sigma)
    if poly.size == 3:
        a1, a2 = float(poly[1]), float(poly[2])
        return bool(a1 - 2.0 * sigma > 0.0 and sigma * sigma - a1 * sigma + a2 > 0.0)
    return bool(np.all(np.real(np.roots(poly)) < -sigma))


def _solve(Z: np.ndarray, Phi: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``(Z^T Phi) v = Z^T y`` by least squares, columns scaled to unit maximum; ``Z`` and ``Phi``
    are stored transposed, one regressor per row (contiguous, which makes the products cheap).
    ``Phi`` is scaled in place unless it is ``Z`` (the caller's array, built for this solve)."""
    scale = np.maximum(Phi.max(axis=1), -Phi.min(axis=1))          # max |Phi| per row, without |Phi|
    scale = np.where(scale > _COLUMN_FLOOR, scale, 1.0)
    if Phi is Z:
        scaled = Phi / scale[:, None]
    else:
        scaled = Phi
        scaled /= scale[:, None]
    v = np.linalg.lstsq(Z @ scaled.T, Z @ y, rcond=None)[0]
    return v / scale


def _normal_equations(ws, d: _Discrete, dd: _Discrete | None, poly, level: float, b0: float | None, start,
                      m: int, order: int):
    r"""``(M, r, scale)`` of one SRIVC iteration without a load, from the compiled one-pass kernel, or
    None where it does not serve (no compiler, a load, an order above 2).

    ``M = Z^T Phi`` and ``r = Z^T y_f^{(n)}`` unscaled, ``scale`` the largest magnitude of each
    regressor: the products :func:`_solve` forms from the regressors and instruments that
    :meth:`_Workspace.filtered`, :func:`_instrument` and :func:`_regressors` build, computed in one
    pass over the samples without the ``(rows, N)`` arrays (the same recursions and regressors; the
    sums in blocks of 256 samples; ``tests/test_srivc.py`` compares it with them).  ``b0`` None is the
    first, least-squares, pass (``Z = Phi``); ``start`` the instrument's initial state (:func:`_instrument`).
    """
    funcs = _native()
    if funcs is None or ws.starts or order not in (1, 2):
        return None
    n2 = 2 * order
    iv = b0 is not None
    par = np.zeros(order * order + 6 * order + n2 * n2 + 3 * n2 + 1)
    parts = [d.Phi.ravel(), d.zoh0, d.zoh1, d.foh0, d.foh1, poly[1:][::-1], d.g]
    if iv:
        parts += [dd.Phi.ravel(), dd.zoh0, dd.zoh1, np.zeros(n2) if start is None else start, [b0]]
    flat = np.concatenate([np.asarray(q, dtype=float).ravel() for q in parts])
    par[:flat.size] = flat
    n_p = order + 2 + (order if ws.free else 0)
    out = np.empty(n_p * n_p + 2 * n_p)
    w = np.ascontiguousarray(ws.shifted(m)[0])
    y = np.ascontiguousarray(ws.pv - level)
    funcs[2](order, int(ws.free), int(iv), w.size, par.ctypes.data, w.ctypes.data, y.ctypes.data, out.ctypes.data)
    return out[:n_p * n_p].reshape(n_p, n_p), out[n_p * n_p:n_p * n_p + n_p], out[n_p * n_p + n_p:]


def _solve_normal(M: np.ndarray, r: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """:func:`_solve` from the unscaled products ``M = Z^T Phi``, ``r = Z^T y`` and the regressors'
    largest magnitudes (:func:`_normal_equations`): the same column scaling, applied to the products."""
    if not (np.all(np.isfinite(M)) and np.all(np.isfinite(r))):
        return np.full(r.size, np.nan)
    scale = np.where(scale > _COLUMN_FLOOR, scale, 1.0)
    v = np.linalg.lstsq(M / scale[None, :], r, rcond=None)[0]
    return v / scale


def _regressors(filtered: np.ndarray, order: int, tail) -> np.ndarray:
    """The rows ``-filtered[order-1], .., -filtered[0]``, then the rows of each array of ``tail``, as
    one new array (the regression's regressors or instruments, one per row)."""
    out = np.empty((order + sum(t.shape[0] for t in tail), filtered.shape[-1]))
    np.negative(filtered[order - 1::-1], out=out[:order])
    row = order
    for t in tail:
        out[row:row + t.shape[0]] = t
        row += t.shape[0]
    return out


def _load_inputs(n: int, starts) -> np.ndarray:
    """Unit steps at the samples ``starts`` (rows): the inputs of a piecewise-constant load."""
    steps = np.zeros((len(starts), n))
    for row, k in enumerate(starts):
        steps[row, k:] = 1.0
    return steps


def _split_delay(dead_time: float, h: float) -> tuple[int, float]:
    """``(m, phi)``: the dead time as ``(m + phi) h``, ``m`` whole samples, ``0 <= phi < 1``."""
    steps = max(0.0, dead_time) / h
    m = int(math.floor(steps))
    return m, steps - m


#: Filtered PV signals kept per workspace (the first iteration of every run at a dead time starts
#: from a shared polynomial and level, so its PV filter is reused; each entry is (n+1) x N floats).
_PV_CACHE_ENTRIES = 4
#: Shifted inputs kept per workspace (the iterations of one run share one shift; each entry is
#: (1 + load segments) x N floats, so a long record with loads keeps only a few).
_SHIFT_CACHE_ENTRIES = 4


class _Workspace:
    """The signals of one SRIVC search and what is reused between its runs.

    ``inputs`` holds the CV's deviation, then each load segment's unit step (rows; ``starts`` their
    first samples).  Kept: the
    sampled filters per (polynomial, delay fraction), the inputs shifted by whole samples, and the
    PV filtered by a polynomial from a level (the first iteration of every run).  Everything kept
    is a pure function of its key, so the results are those of recomputing it.
    """

    def __init__(self, u, pv, h, starts, free):
        self.u, self.pv, self.h, self.free = u, pv, float(h), bool(free)
        self.starts = list(starts)
        self.inputs = np.vstack([u[None, :], _load_inputs(u.size, self.starts)])
        self.step = np.ones(u.size)
        self.length = self.h * u.size
        self._discrete: dict = {}
        self._shifted: dict = {}
        self._basis: dict = {}
        self._pv: dict = {}

    def discrete(self, polys, phi: float) -> list:
        """:class:`_Discrete` of each polynomial at the delay fraction ``phi`` (one batched exponential
        for those not kept yet)."""
        keys = [(np.asarray(p, dtype=float).tobytes(), phi) for p in polys]
        missing = [i for i, k in enumerate(keys) if k not in self._discrete]
        if missing:
            for i, d in zip(missing, _discretise_many([polys[i] for i in missing], self.h, phi)):
                self._discrete[keys[i]] = d
        return [self._discrete[k] for k in keys]

    def shifted(self, m: int) -> np.ndarray:
        """The inputs delayed by ``m`` whole samples (zero before the record: they are deviations)."""
        if m not in self._shifted:
            n_samples = self.u.size
            w = np.zeros_like(self.inputs)
            if m < n_samples:
                w[:, m:] = self.inputs[:, : n_samples - m]
            self._keep(self._shifted, m, w)
        return self._shifted[m]

    @staticmethod
    def _keep(cache: dict, key, value, entries: int = _SHIFT_CACHE_ENTRIES) -> None:
        """Store ``value`` in ``cache``, dropping the oldest entry beyond ``entries``."""
        if len(cache) >= entries:
            cache.pop(next(iter(cache)))
        cache[key] = value

    def basis(self, m: int) -> np.ndarray:
        """The signals filtered for the inputs, delayed by ``m`` whole samples: the CV's deviation and,
        with load segments, one unit step from the record's start (every segment's step is a shift
        of it, and so is its filtered response: the filters are linear, time-invariant and start
        at rest)."""
        if m not in self._basis:
            self._keep(self._basis, m, self.shifted(m)[:1] if not self.starts else np.vstack(
                [self.shifted(m)[:1], _load_inputs(self.u.size, [min(m, self.u.size)])]))
        return self._basis[m]

    def expand(self, filtered: np.ndarray) -> np.ndarray:
        """The filtered inputs (one row each: the CV, then every load segment) from the filtered
        :meth:`basis` (the CV, the step from the start)."""
        if not self.starts:
            return filtered[:1]
        out = np.zeros((1 + len(self.starts), filtered.shape[-1]))
        out[0] = filtered[0]
        for row, k in enumerate(self.starts, start=1):
            out[row, k:] = filtered[1, :filtered.shape[-1] - k]
        return out

    def filtered(self, poly, level: float, d: _Discrete, m: int) -> tuple:
        r"""``(yf, uf, free)``: the prefilter ``1/poly`` (:class:`_Discrete` ``d``, :func:`_filter`) of
        ``PV - level`` linear between samples, of the delayed inputs ``w`` and (``free``) its free
        response: ``yf`` the states and n-th
        derivative of the PV (``n + 1`` rows, the last ``y - poly[1:] . x``), ``uf`` one row per
        input, ``free`` the free response's ``n`` rows (None without ``free``); zero initial state.
        ``yf`` is kept per (polynomial, level): every run's first iteration starts from the same."""
        key = (poly.tobytes(), level)
        yf = self._pv.get(key)
        w = self.basis(m)
        n_in = w.shape[0]
        y = self.pv - level
        states = _filter(d, w, y if yf is None else None, self.free)
        if yf is None:
            x = states[n_in]
            yf = np.concatenate([x, (y - poly[1:][::-1] @ x)[None]])
            self._keep(self._pv, key, yf, _PV_CACHE_ENTRIES)
        return yf, self.expand(states[:n_in, 0]), states[-1] if self.free else None


def _output_error_qr(ws: _Workspace, d: _Discrete, m: int):
    r"""``(coef, mse)`` of the output-error refit without a load, from the compiled one-pass QR, or None
    where it does not serve (no compiler, a load, an order above 2).

    The columns of :func:`_output_error_linear` (the prefiltered delayed CV, the level and with
    ``free`` the free response) and the PV, ``[A | y]``, are reduced block by block to the triangular
    factor ``R`` of their QR factorisation without forming them (``hotrod_srivc_output_error``).  With
    :math:`R = [[R_A, c], [0, \delta]]`, :math:`\min \lVert A x - y \rVert^2` is
    :math:`\min \lVert R_A x - c \rVert^2 + \delta^2`: :func:`numpy.linalg.lstsq` on ``R_A`` (its
    singular values are ``A``'s, so the cut-off ``eps max(N, k)`` that lstsq applies to ``A`` is
    passed) gives the same solution, and the mean of the squared error is
    :math:`(\lVert R_A x - c \rVert^2 + \delta^2) / N`.
    """
    funcs = _native()
    order = d.g.size
    if funcs is None or ws.starts or order not in (1, 2):
        return None
    nc = 3 + (order if ws.free else 0)
    par = np.concatenate([d.Phi.ravel(), d.zoh0, d.zoh1, d.g])
    R = np.empty((nc, nc))
    w, pv = np.ascontiguousarray(ws.shifted(m)[0]), np.ascontiguousarray(ws.pv, dtype=float)
    funcs[3](order, int(ws.free), w.size, par.ctypes.data, w.ctypes.data, pv.ctypes.data, R.ctypes.data)
    if not np.all(np.isfinite(R)):
        return None
    k = nc - 1
    coef = np.linalg.lstsq(R[:k, :k], R[:k, k], rcond=np.finfo(float).eps * max(w.size, k))[0]
    rest = R[:k, :k] @ coef - R[:k, k]
    return coef, float((rest @ rest + R[k, k] * R[k, k]) / w.size)


def _output_error_linear(ws: _Workspace, poly, dead_time) -> tuple:
    """``(b0, load coefficients, level, initial-state coefficients, mse)``: for fixed poles and delay
    the simulated output is linear in b0, the load steps, the level and (``free``) the initial
    state's free response, so least squares gives their output-error optimum (:func:`_output_error_qr`
    where it serves)."""
    m, phi = _split_delay(dead_time, ws.h)
    d, = ws.discrete([poly], phi)
    fast = _output_error_qr(ws, d, m)
    if fast is not None:
        coef, mse = fast
        return float(coef[0]), coef[1:1].copy(), float(coef[1]), coef[2:].copy(), mse
    w = ws.basis(m)
    states = _filter(d, w, impulse=ws.free, keep=1)
    inputs = ws.expand(states[:w.shape[0], 0])
    k = inputs.shape[0]
    # the columns (inputs, level, free response) stored as rows: A is their transpose, in the column
    # order LAPACK works in (lstsq then copies it without strides)
    columns = np.empty((k + 1 + (d.g.size if ws.free else 0), ws.u.size))
    columns[:k] = inputs
    columns[k] = 1.0
    if ws.free:
        columns[k + 1:] = states[-1]
    A = columns.T
    coef, *_ = np.linalg.lstsq(A, ws.pv, rcond=None)
    err = ws.pv - A @ coef
    return float(coef[0]), coef[1:k].copy(), float(coef[k]), coef[k + 1:].copy(), float(np.mean(err * err))


def _free_start(dd: _Discrete, ic) -> np.ndarray | None:
    r"""The instrument's initial state for the free response's coefficients ``ic`` (None without them).

    The free part :math:`\sum_q c_q x_k[i + q]`, :math:`x_k = \Phi^k g` the impulse states of
    :math:`1/A^2`, is state ``i`` of :math:`\Phi^k z` with :math:`z = \sum_q c_q F^q g`: ``F`` (the
    companion matrix, :math:`\Phi = e^{F h}`) commutes with :math:`\Phi` and shifts the states,
    :math:`(F x)[i] = x[i + 1]` below the last (``i + q <= 2 order - 2`` here), so the ZOH row
    started from :math:`x_0 = z` (its drive is 0 at ``k = 0``) carries it, with no extra row.
    """
    if ic is None or not ic.size:
        return None
    start = np.zeros(dd.g.size)
    power = dd.g
    for c in ic:
        start = start + c * power
        power = dd.F @ power
    return start


def _instrument(weights, w, ic, dd: _Discrete, order, start=None) -> np.ndarray:
    """The prefiltered noise-free model output's derivatives 0 .. order-1 (rows): ``p^i / A^2`` of the
    model's input (exact ZOH; ``w`` the inputs shifted by whole samples, ``dd`` the filters of ``A^2``)
    plus, with a free initial state, ``sum_q c_q p^(i+q) / A^2`` impulses (:func:`_free_start`;
    ``start`` its result when the caller has it)."""
    if start is None:
        start = _free_start(dd, ic)
    return _filter(dd, (weights @ w)[None, :], start=start, keep=order)[0, :order]


def _iteration_solve(ws: _Workspace, order, poly, level, weights, ic, d: _Discrete, dd, m: int, w) -> np.ndarray:
    """One SRIVC iteration's parameter vector (module docstring, steps 1-3): from the compiled one-pass
    normal equations where they serve (:func:`_normal_equations`), else from the filtered signals."""
    start = _free_start(dd, ic) if weights is not None else None
    normal = _normal_equations(ws, d, dd, poly, level, None if weights is None else float(weights[0]), start,
                               m, order)
    if normal is not None:
        return _solve_normal(*normal)
    yf, uf, free = ws.filtered(poly, level, d, m)
    tail = [uf, ws.step[None, :]] + ([free] if ws.free else [])
    # the regressors, one per row: -y_f^(n-1) .. -y_f, the inputs' u_f, the level's step, the free response
    Phi = _regressors(yf, order, tail)
    # first pass: least squares (the PV as its own instrument); then the instrument, the model's own
    # output prefiltered by 1/A (module docstring)
    Z = Phi if weights is None else _regressors(_instrument(weights, w, ic, dd, order, start), order, tail)
    return _solve(Z, Phi, yf[order])


def _iterate(ws: _Workspace, order, dead_time, poly0, max_iter, warm=(), tolerance: float = TOLERANCE) -> _Run:
    """SRIVC at one dead time from the prefilter polynomial ``poly0`` (see the module docstring) on
    the signals of ``ws`` (the CV and the load segments' unit steps as inputs; ``ws.free``: the
    record may start in a transient, the initial state's free response is estimated).  ``warm``:
    a converged neighbour's ``_Run.warm``; the first iteration then uses the instrument of that
    model instead of least squares.  ``tolerance``: the relative parameter change that ends it
    (:data:`TOLERANCE`; the delay grid's runs stop at :data:`GRID_TOLERANCE`)."""
    m, phi = _split_delay(dead_time, ws.h)
    w = ws.shifted(m)
    poly = np.asarray(poly0, dtype=float)
    level = float(ws.pv[0])
    weights, ic = None, None                        # b0 and the load coefficients; the initial state's
    if warm:
        level, weights, ic = warm
    converged = False
    theta_old = None
    it = 0
    n_in = w.shape[0]
    for it in range(1, max_iter + 1):
        if weights is None:
            d, dd = ws.discrete([poly], phi)[0], None
        else:
            d, dd = ws.discrete([poly, np.convolve(poly, poly)], phi)
        theta = _iteration_solve(ws, order, poly, level, weights, ic, d, dd, m, w)
        if not np.all(np.isfinite(theta)):
            break
        new_poly = np.concatenate([[1.0], theta[:order]])
        weights = theta[order:order + n_in].copy()
        level = level + float(theta[order + n_in])
        ic = theta[order + n_in + 1:].copy()
        if not _stable(new_poly, ws.length):
            break
        poly = new_poly
        core = theta[:order + 1]
        if theta_old is not None:
            change = np.max(np.abs(core - theta_old) / np.maximum(np.abs(core), 1e-300))
            if change < tolerance:
                converged = True
                break
        theta_old = core
    if not _stable(poly, ws.length) or weights is None:
        return _Run(poly, float("nan"), float("nan"), float("inf"), it, False, dead_time, ())
    b0, load, level, initial, mse = _output_error_linear(ws, poly, dead_time)
    return _Run(poly, b0, level, mse, it, converged, dead_time, tuple((load / b0).tolist()) if b0 else (),
                (level, np.concatenate([[b0], load]), initial) if converged else ())


# --------------------------------------------------------------------------- the result

@dataclass(frozen=True)
class SrivcResult:
    """SRIVC's estimate of a FOPDT (``order=1``) or SOPDT (``order=2``) with its dead time.

    Attributes
    ----------
    order : int
        1 (FOPDT) or 2 (SOPDT).
    gain, tau1, tau2, dead_time, ambient : float
        In the log's units; ``tau1 >= tau2``; ``tau2`` is 0 for ``order=1``.  A SOPDT whose
        denominator has complex roots (underdamped) is reported with
        ``tau1 = tau2 = 1/sqrt(a2)`` and ``real_poles = False``.  ``ambient`` is the PV at CV 0
        with the load of the first segment.
    real_poles : bool
    mse : float
        Mean squared simulated-output error over the record (the model from rest at the first CV).
    iterations : int
        SRIVC iterations at the chosen dead time.
    converged : bool
        The iteration at the chosen dead time converged (parameter change below TOLERANCE).
    delay_evaluations : int
        SRIVC runs of the dead-time search (grid delays that provably cannot beat the best run are
        not run: see the module docstring, "Dead time").
    delay_max : float
        Largest dead time searched.
    load_segment : float or None
        Length of the load's constant segments (None: no load estimated).
    load_steps : tuple of (time, size)
        The load's change (in % CV, at the plant input) at the start of each segment after the first.
    load_candidates : tuple of (segment or None, BIC)
        With ``load_segment="auto"``: every segment length tried and its BIC; empty otherwise.
    ic : str
        ``"steady"`` (the record starts at rest) or ``"free"`` (the initial state estimated).
    n, sample_period : int, float
    """

    order: int
    gain: float
    tau1: float
    tau2: float
    dead_time: float
    ambient: float
    real_poles: bool
    mse: float
    iterations: int
    converged: bool
    delay_evaluations: int
    delay_max: float
    n: int
    sample_period: float
    load_segment: float | None = None
    load_steps: tuple = ()
    load_candidates: tuple = ()
    ic: str = "steady"

    @property
    def model(self) -> str:
        """``"fopdt"`` or ``"sopdt"``."""
        return "fopdt" if self.order == 1 else "sopdt"

    def to_dict(self) -> dict:
        return {"method": "srivc", "model": self.model, "gain": self.gain, "tau1": self.tau1, "tau2": self.tau2,
                "dead_time": self.dead_time, "ambient": self.ambient, "real_poles": self.real_poles,
                "mse": self.mse, "iterations": self.iterations, "converged": self.converged,
                "delay_evaluations": self.delay_evaluations, "delay_max": self.delay_max,
                "n": self.n, "sample_period": self.sample_period, "load_segment": self.load_segment,
                "load_steps": [{"time": t, "size": v} for t, v in self.load_steps],
                "load_candidates": [{"segment": seg, "bic": b} for seg, b in self.load_candidates],
                "ic": self.ic}

    def summary(self) -> str:
        state = "converged" if self.converged else "NOT converged"
        lags = f"tau1 {self.tau1:.6g}" + ("" if self.order == 1 else f", tau2 {self.tau2:.6g}"
                                          + ("" if self.real_poles else " (complex poles)"))
        text = (f"SRIVC {self.model}: gain {self.gain:.6g}, {lags}, dead time {self.dead_time:.6g}, "
                f"ambient {self.ambient:.6g}; simulated MSE {self.mse:.6g} ({state} in {self.iterations} "
                f"iterations; dead time searched 0..{self.delay_max:.6g} in {self.delay_evaluations} runs)")
        if self.load_candidates:
            text += f"; load chosen by BIC among {len(self.load_candidates)} segment lengths"
        if self.load_segment is not None:
            text += (f"; load on {self.load_segment:g}-long segments, steps "
                     + ", ".join(f"{v:+.3g} at {t:g}" for t, v in self.load_steps))
        return text


def _result(run: _Run, order: int, u0: float, evaluations: int, delay_max: float, log,
            load_segment, starts) -> SrivcResult:
    """The physical parameters of a run (see the module docstring for the maps)."""
    poly = run.poly
    gain = run.b0 / poly[-1]
    real = True
    if order == 1:
        tau1, tau2 = 1.0 / poly[1], 0.0
    else:
        a1, a2 = poly[1], poly[2]
        disc = a1 * a1 - 4.0 * a2
        if disc >= 0.0:
            root = math.sqrt(disc)
            # roots -(a1 -+ root)/2; tau = -1/root, the slower first
            tau1 = 2.0 / (a1 - root) if a1 - root > 0 else math.inf
            tau2 = 2.0 / (a1 + root)
        else:
            real = False
            tau1 = tau2 = 1.0 / math.sqrt(a2)
    time = np.asarray(log.time, dtype=float)
    steps = tuple((float(time[k]), float(v)) for k, v in zip(starts, run.load)) if run.load else ()
    return SrivcResult(order=order, gain=float(gain), tau1=float(tau1), tau2=float(tau2),
                       dead_time=float(run.dead_time), ambient=float(run.level - gain * u0), real_poles=real,
                       mse=run.mse, iterations=run.iterations, converged=run.converged,
                       delay_evaluations=evaluations, delay_max=float(delay_max), n=log.n,
                       sample_period=float(log.sample_period),
                       load_segment=None if load_segment is None else float(load_segment), load_steps=steps)


def _start_poly(order: int, tau0: float) -> np.ndarray:
    """The state-variable filter ``(p + 1/tau0)^order`` (monic)."""
    return np.poly(np.full(order, -1.0 / tau0))


def _signals(log):
    cv = np.asarray(log.cv, dtype=float)
    return cv - cv[0], np.asarray(log.pv, dtype=float), float(log.sample_period), float(cv[0])


def _start_lag(log) -> float:
    h = float(log.sample_period)
    return max(START_LAG_FRACTION * h * log.n, START_LAG_SAMPLES * h)


def _segment_starts(log, load_segment) -> list:
    """First sample of every load segment after the first (segments of ``load_segment`` from the start)."""
    if load_segment is None:
        return []
    if not (math.isfinite(load_segment) and load_segment > 0):
        raise OptionError(f"load segment {load_segment!r}: must be a positive time")
    h = float(log.sample_period)
    every = max(1, int(round(float(load_segment) / h)))
    return list(range(every, log.n, every))


def _check_order(order):
    if order not in (1, 2):
        raise OptionError(f"SRIVC order {order!r}: 1 (FOPDT) or 2 (SOPDT)")


def srivc_at_delay(log, dead_time: float, order: int = 2, *, load_segment: float | None = None,
                   ic: str = "steady", max_iter: int = MAX_ITERATIONS) -> SrivcResult:
    """SRIVC at a given dead time (no delay search); options as :func:`srivc`."""
    require_excitation(log)
    _check_order(order)
    u, pv, h, u0 = _signals(log)
    starts = _segment_starts(log, load_segment)
    ws = _Workspace(u, pv, h, starts, _free(ic))
    run = _iterate(ws, order, float(dead_time), _start_poly(order, _start_lag(log)), max_iter)
    return replace(_result(run, order, u0, 1, float(dead_time), log, load_segment, starts), ic=ic)


def srivc(log, order: int = 2, *, dead_time_max: float | None = None, load_segment=None, ic: str = "steady",
          max_iter: int = MAX_ITERATIONS) -> SrivcResult:
    r"""SRIVC with the dead time searched (see the module docstring).

    Parameters
    ----------
    log : Log
    order : {1, 2}
        FOPDT or SOPDT.
    dead_time_max : float, optional
        Largest dead time searched (the log's time unit); default :data:`MAX_DELAY_FRACTION` of
        the record.
    load_segment : float or "auto", optional
        Estimate an unmeasured piecewise-constant load at the plant input, constant on segments of
        this length from the record's start (as ``shooting.fit(load=...)``): one more regressor,
        the prefiltered delayed unit step, per segment after the first.  ``"auto"``: no load or
        the record divided by each of :data:`AUTO_LOAD_DIVISORS`, by the smallest BIC.  Default:
        no load.
    ic : {"steady", "free"}
        ``"steady"``: the record starts at rest at its first CV (the fit's default).  ``"free"``: it
        may start in a transient; the initial state's free response (the impulse responses of
        :math:`p^q/\hat A`, ``q < n``, one coefficient each) joins the regressors, the instrument and
        the output-error refit, as the fit's ``ic="free"`` estimates the initial states.
    max_iter : int
        SRIVC iterations per dead time.

    Returns
    -------
    SrivcResult
        The dead time of smallest simulated MSE among the runs that kept a stable prefilter;
        ``converged`` False (and ``mse`` inf) when none did.
    """
    require_excitation(log)
    _check_order(order)
    if isinstance(load_segment, str):
        if load_segment != "auto":
            raise OptionError(f"load segment {load_segment!r}: a time, 'auto' or None")
        return _auto_load(log, order, dead_time_max, max_iter, _free(ic))
    return _srivc(log, order, dead_time_max, load_segment, max_iter, _free(ic))


def _free(ic: str) -> bool:
    """``ic="free"`` as a flag; :class:`OptionError` for anything but "steady" or "free"."""
    if ic not in ("steady", "free"):
        raise OptionError(f"SRIVC ic {ic!r}: 'steady' (the record starts at rest) or 'free'")
    return ic == "free"


def _bic(res: SrivcResult) -> float:
    """Schwarz's criterion of a result: N ln(MSE) + k ln(N) (see AUTO_LOAD_DIVISORS)."""
    k = res.order + 3 + len(res.load_steps) + (res.order if res.ic == "free" else 0)
    return res.n * math.log(max(res.mse, 1e-300)) + k * math.log(res.n)


def _auto_load(log, order, dead_time_max, max_iter, free) -> SrivcResult:
    """``load_segment="auto"``: the smallest BIC over no load and the AUTO_LOAD_DIVISORS segments."""
    duration = log.n * float(log.sample_period)
    tried = []
    for segment in (None,) + tuple(duration / k for k in AUTO_LOAD_DIVISORS):
        res = _srivc(log, order, dead_time_max, segment, max_iter, free)
        tried.append((res, _bic(res) if math.isfinite(res.mse) else math.inf))
    best = min(tried, key=lambda t: t[1])[0]
    return replace(best, load_candidates=tuple((r.load_segment, b) for r, b in tried))


def _srivc(log, order, dead_time_max, load_segment, max_iter, free=False) -> SrivcResult:
    """:func:`srivc` at one load segment (None: no load)."""
    u, pv, h, u0 = _signals(log)
    n = log.n
    top = MAX_DELAY_FRACTION * n * h if dead_time_max is None else float(dead_time_max)
    top = max(0.0, min(top, (n - 1) * h))
    starts = _segment_starts(log, load_segment)
    ws = _Workspace(u, pv, h, starts, free)
    start = _start_poly(order, _start_lag(log))
    runs: dict[float, _Run] = {}

    def run_at(theta, poly0, warm=(), tolerance=TOLERANCE):
        if theta not in runs:
            r = _iterate(ws, order, theta, poly0, max_iter, warm, tolerance)
            if not r.converged and not np.array_equal(poly0, start):
                again = _iterate(ws, order, theta, start, max_iter, (), tolerance)
                r = again if again.mse < r.mse else r
            runs[theta] = r
        return runs[theta]

    grid = np.linspace(0.0, top, DELAY_GRID_POINTS) if top > 0 else np.array([0.0])
    poly = start
    first = _first_response_sample(u, starts)
    for j, theta in enumerate(grid):
        if j and not free and _prefix_bound(pv, first, _split_delay(float(grid[j - 1]), h)[0]) > \
                min(r.mse for r in runs.values()) * (1.0 + _BOUND_MARGIN):
            # the grid's previous delay already cannot fit better than the best run (the model
            # is flat over the prefix; see _prefix_bound), so neither can this or any longer one;
            # the previous one was run, so the best run's two grid neighbours are known as before
            break
        r = run_at(float(theta), poly, tolerance=GRID_TOLERANCE)
        if np.isfinite(r.mse):
            poly = r.poly
    coarse = set(runs)                              # the grid's runs, converged to GRID_TOLERANCE
    best = min(runs.values(), key=lambda r: r.mse)
    if np.isfinite(best.mse) and grid.size > 1:
        best = _refine_delay(run_at, runs, grid, best, h)
    if best.dead_time in coarse and best.converged:
        # the best is a grid run: converge it to TOLERANCE from where it stopped (if that fails, it
        # is reported as not converged: ``converged`` always means TOLERANCE)
        fine = _iterate(ws, order, best.dead_time, best.poly, max_iter, best.warm)
        if fine.converged or fine.mse < best.mse:
            best = replace(fine, iterations=best.iterations + fine.iterations)
        else:
            best = replace(best, converged=False)
    return replace(_result(best, order, u0, len(runs), top, log, load_segment, starts),
                   ic="free" if free else "steady")


def _first_response_sample(u: np.ndarray, starts) -> int:
    """The first sample at which an input of the model (the CV's deviation, a load segment's step)
    is not zero (``u.size`` if none is)."""
    moved = np.flatnonzero(u != 0.0)
    first = int(moved[0]) if moved.size else u.size
    return min([first] + list(starts))


def _prefix_bound(pv: np.ndarray, first: int, m: int) -> float:
    r"""A lower bound of the simulated MSE of *any* model with a dead time of at least ``m`` whole
    samples that starts at rest (``ic="steady"``): its inputs are zero before sample ``first``, so
    the delayed filter's state is exactly zero up to sample ``first + m`` and the model there is
    its level alone; the error over those samples is at least their spread around their mean,
    :math:`\mathrm{MSE} \ge rac{1}{N}\sum_{k \le \mathrm{first}+m} (\mathrm{PV}_k - \overline{\mathrm{PV}})^2`.
    It grows with ``m``, so once it exceeds the best MSE found no longer delay can win.
    """
    prefix = pv[:min(pv.size, first + m + 1)]
    return float(np.sum((prefix - prefix.mean()) ** 2)) / pv.size


def _refine_delay(run_at, runs: dict, grid, best: _Run, h: float) -> _Run:
    r"""Brent's minimisation (Brent 1973, ch. 5) of the simulated MSE over the dead time between the
    grid neighbours of ``best``: parabolic interpolation through the three best points so far,
    safeguarded by golden-section steps, until the bracket around the best point is
    :data:`DELAY_REFINE_TOLERANCE` samples wide.  The MSE is smooth in the real-valued delay, so
    the parabola converges in about 6 runs on the Hot Rod, where a golden-section search to a
    bracket five times wider took 18.  The first parabola goes through ``best`` and its two grid
    neighbours, whose runs are known; every new run starts from the polynomial of the run nearest
    in dead time; the dead times tried lie on a lattice of a quarter of the tolerance.
    """
    i = int(np.argmin(np.abs(grid - best.dead_time)))
    a, b = float(grid[max(i - 1, 0)]), float(grid[min(i + 1, grid.size - 1)])
    tol = DELAY_REFINE_TOLERANCE * h / 4.0            # Brent's bracket ends at most 4 tol wide
    x, fx = best.dead_time, best.mse
    origin = x
    known = sorted((r for r in (runs.get(a), runs.get(b)) if r is not None and r is not best and math.isfinite(r.mse)),
                   key=lambda r: r.mse)
    w, fw = (known[0].dead_time, known[0].mse) if known else (x, fx)
    v, fv = (known[1].dead_time, known[1].mse) if len(known) > 1 else (w, fw)
    step = prev = b - a                               # the last two steps (a parabola must shrink them)
    for _ in range(_BRENT_MAX_STEPS):
        if abs(x - 0.5 * (a + b)) <= 2.0 * tol - 0.5 * (b - a):
            break
        middle = 0.5 * (a + b)
        d = None
        if len({x, w, v}) == 3:
            r1, r2 = (x - w) * (fx - fv), (x - v) * (fx - fw)
            p, q = (x - v) * r2 - (x - w) * r1, 2.0 * (r2 - r1)
            p, q = (-p, -q) if q > 0 else (p, q)
            q = -q
            if q > 0 and abs(p) < abs(0.5 * q * prev) and q * (a - x) < p < q * (b - x):
                d = p / q                              # the parabola's vertex, inside and shrinking
                if (x + d) - a < 2.0 * tol or b - (x + d) < 2.0 * tol:
                    d = tol if x < middle else -tol
        if d is None:
            prev = (a - x) if x >= middle else (b - x)
            d = _GOLDEN * prev
        else:
            prev = step
        step = d
        # on a lattice of tol from the grid's best: the dead times tried follow from comparisons of
        # the MSE, not from its last digits (a mirrored PV gives the same delays, as golden section did)
        u = origin + round((x + (d if abs(d) >= tol else math.copysign(tol, d)) - origin) / tol) * tol
        nearest = min((r for r in runs.values() if math.isfinite(r.mse)), key=lambda r: abs(r.dead_time - u))
        fu_run = run_at(u, nearest.poly, nearest.warm)
        fu = fu_run.mse
        if fu <= fx:
            if u >= x:
                a = x
            else:
                b = x
            v, fv, w, fw, x, fx = w, fw, x, fx, u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv, w, fw = w, fw, u, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu
    return min((r for r in runs.values() if a <= r.dead_time <= b or r is best), key=lambda r: r.mse)


def start_values(res: SrivcResult, model) -> dict | None:
    """``res`` as start values of ``model`` (a Model or its name), or None (see :func:`continuous_start`)."""
    name = getattr(model, "name", model)
    order = SUPPORTED_MODELS.get(name)
    if order is None or order != res.order:
        return None
    if not res.converged or not res.real_poles or not math.isfinite(res.tau1) or not math.isfinite(res.mse):
        return None
    start = {"gain": res.gain, "tau1": res.tau1, "dead_time": res.dead_time, "ambient": res.ambient}
    if order == 2:
        start["tau2"] = res.tau2
    if name == "sopdt3":
        # a third lag starts as a quarter of the faster lag, as the ARX start splits it
        start["tau3"] = res.tau2 / 4
        start["tau2"] = res.tau2 * 0.75
    return start


def continuous_start(log, model, *, load_segment=None, ic: str = "steady") -> dict | None:
    """Start values for :func:`hotrod_nlp.ident.shooting.fit` from SRIVC, in the model's parameter names.

    ``model`` is a :class:`~hotrod_nlp.ident.models.Model` (or its name).  FOPDT: SRIVC of order 1;
    SOPDT: order 2; SOPDT3: the SOPDT with its faster lag split as the ARX start splits it (a
    quarter to ``tau3``).  ``None`` for any other model, when SRIVC does not converge, or when its
    SOPDT has complex poles (no two real lags to start from).  The dict holds ``gain``, the lags,
    ``ambient`` and ``dead_time``.
    """
    name = getattr(model, "name", model)
    order = SUPPORTED_MODELS.get(name)
    if order is None:
        return None
    return start_values(srivc(log, order, load_segment=load_segment, ic=ic), name)


def choose_start(log, model, arx_start: dict | None, arx_mse: float, *, load_segment=None,
                 ic: str = "steady") -> tuple:
    """The fit's start: the ARX start unless SRIVC's simulated MSE is lower by more than
    :data:`START_PREFERENCE_RATIO`.

    Returns ``(start, source, srivc_result)`` with ``source`` ``"arx"`` or ``"srivc"``;
    ``srivc_result`` is None for a model SRIVC does not cover.  ``arx_mse`` is the ARX start's
    ``mse_1s`` (inf when the ARX search found nothing physical and the start is a crude one).
    """
    name = getattr(model, "name", model)
    order = SUPPORTED_MODELS.get(name)
    if order is None:
        return arx_start, "arx", None
    res = srivc(log, order, load_segment=load_segment, ic=ic)
    start = start_values(res, name)
    if start is not None and (arx_start is None or res.mse * START_PREFERENCE_RATIO < arx_mse):
        return start, "srivc", res
    return arx_start, "arx", res
