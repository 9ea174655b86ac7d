r"""The exact-path closed loop (:func:`hotrod_nlp.tuning.closed_loop._run_loop`, ``method="exact"``) as a
small C function, compiled once per machine where a C compiler is present.

Why: the tuning simulates the closed loop a few hundred times per loop (456 runs on the Hot Rod), and
on the exact linear path each run is about 1400 updates of a dozen float operations that the Python
loop spends ~2.5 µs each on.  The same operations in C take nanoseconds, so one run costs the call.

The same numbers, bit for bit: the C loop performs the Python loop's IEEE-754 double operations, one
by one, in the same order (each sum left to right, with the Python loop's leading ``0 +`` where it
has one: two states written out without it, one and three states with it), and the PV rounding
``quantum * round(y / quantum)`` is ``quantum * (nearbyint(z) + 0.0)`` (round half to even under the
default rounding mode, as Python's ``round``; the ``+ 0.0`` makes a rounded -0.0 the integer 0 that
Python's ``round`` returns).  It is compiled with ``-O2 -fno-fast-math -ffp-contract=off``, so the
compiler neither reorders nor fuses them (no FMA).  ``tests/test_closed_loop.py`` compares the two
loops bit for bit on the plants and PIDs the tuning runs.

Where the Python loop raises (a PV that is not finite under PV rounding: ``round`` of NaN or
infinity), the C function returns the update at which it stopped and the caller runs the Python
loop, which raises as before.

The RK4 path's loop (:func:`~hotrod_nlp.tuning.closed_loop._run_compiled_loop`, any model) is one
CasADi function per update, ``pid_plant_update``, which CasADi's virtual machine evaluates 256
updates per call.  :func:`compile_update` generates that very function's C code with CasADi's code
generator (the same expression graph, its constants printed to 17 digits, ``fmin``/``fmax``/``floor``/
``fmod`` from the C library as the virtual machine uses them) and compiles it, with a loop over the
updates, under the same flags; :func:`rk4_loop` runs it.  Measured on the Hot Rod's SOPDT with a
quadratic loss (1401 updates, 10 RK4 sub-steps): 13.5 ms in the virtual machine, 1.1 ms compiled,
the four arrays identical bit for bit.  Its constants are the plant's parameters, so each plant
compiles its own (0.2-0.8 s of ``cc``): the closed loop compiles a plant's update only after it has
run :data:`~hotrod_nlp.tuning.closed_loop.NATIVE_AFTER_RUNS` times in the virtual machine, and the
library is cached on disk like the exact loop's, by a hash of its source (the same fit in another
process finds it).

Fallback and cache: :mod:`hotrod_nlp.compiled` (the rules every compiled path shares).  Without a C
compiler, when compiling fails, or with ``HOTROD_NO_NATIVE=1`` in the environment, :func:`exact_loop`
is None and the Python loop runs.  The shared library is cached in ``$HOTROD_CACHE`` (default
``~/.cache/hotrod_nlp``), named by a hash of its source, the flags and the platform.
"""

from __future__ import annotations

import ctypes

import casadi as ca
import numpy as np

from hotrod_nlp import compiled

__all__ = ["exact_loop", "native_available", "compile_update", "rk4_loop", "CompiledUpdate", "NATIVE_STATES",
           "C_FLAGS"]

#: State counts the C loop serves: the ones whose Python sums it reproduces exactly (FOPDT, the SOPDT
#: family and the integrating model, SOPDT3); other plants run the Python loop.
NATIVE_STATES = (1, 2, 3)
#: Compiler flags: optimised, but IEEE-exact (no reassociation, no fused multiply-add).
C_FLAGS = compiled.ieee_flags("-O2")

_SOURCE = r"""
#include <math.h>

/* One closed-loop run of hotrod_nlp.tuning.closed_loop._run_loop (method "exact"), operation for
   operation.  pid: kc, b, ki, d_decay, d_gain, back, lo, hi, quantum, integral0, and the flags
   weighted, conditional, quantized.  Returns -1 when the run completed, else the update k at which
   the PV rounding met a value Python's round() refuses (the caller then runs the Python loop). */
static double pv_of(int n, const double *c, double y0, const double *x) {
    if (n == 2) return c[0] * x[0] + c[1] * x[1] + y0;
    double s = 0.0 + c[0] * x[0];
    for (int j = 1; j < n; j++) s = s + c[j] * x[j];
    return s + y0;
}

long hotrod_exact_loop(int n, int m, long n_steps, const double *a, const double *bo, const double *bn,
                       const double *cc, const double *cout, double y0, const double *x0, double u0,
                       const double *pid, int weighted, int conditional, int quantized,
                       const double *sp, const double *load,
                       double *pv, double *pvm, double *cv, double *vout, double *hist) {
    double kc = pid[0], b = pid[1], ki = pid[2], d_decay = pid[3], d_gain = pid[4], back = pid[5];
    double lo = pid[6], hi = pid[7], quantum = pid[8], integral = pid[9];
    double x[3], xn[3];
    for (int i = 0; i < n; i++) x[i] = x0[i];
    for (long i = 0; i <= m; i++) hist[i] = u0;
    double deriv = 0.0;
    double y = pv_of(n, cout, y0, x);
    double y_prev_meas = y;
    if (quantized) {
        double z = y / quantum;
        if (!isfinite(z)) return 0;
        y_prev_meas = quantum * (nearbyint(z) + 0.0);
    }
    for (long k = 0; k <= n_steps; k++) {
        if (k) y = pv_of(n, cout, y0, x);
        double ym = y;
        if (quantized) {
            double z = y / quantum;
            if (!isfinite(z)) return k;
            ym = quantum * (nearbyint(z) + 0.0);
        }
        pv[k] = y;
        pvm[k] = ym;
        double e = sp[k] - ym;
        double prop = weighted ? kc * (b * sp[k] - ym) : kc * e;
        deriv = d_decay * deriv - d_gain * (ym - y_prev_meas);
        y_prev_meas = ym;
        double increment = ki * e;
        double v = prop + integral + increment + deriv;
        if (conditional && ((v > hi && increment > 0) || (v < lo && increment < 0))) {
            v = prop + integral + deriv;
        } else {
            integral += increment;
        }
        double u = lo > v ? lo : v;
        if (hi < u) u = hi;
        if (back != 0.0) integral += back * (u - v);
        cv[k] = u;
        vout[k] = v;
        if (k == n_steps) break;
        hist[m + 1 + k] = u;
        double u_old = hist[k] + load[k], u_new = hist[k + 1] + load[k];
        for (int i = 0; i < n; i++) {
            const double *ai = a + i * n;
            double s;
            if (n == 2) {
                s = ai[0] * x[0] + ai[1] * x[1];
            } else {
                s = 0.0 + ai[0] * x[0];
                for (int j = 1; j < n; j++) s = s + ai[j] * x[j];
            }
            xn[i] = s + bo[i] * u_old + bn[i] * u_new + cc[i];
        }
        for (int i = 0; i < n; i++) x[i] = xn[i];
    }
    return -1;
}
"""

_D = ctypes.POINTER(ctypes.c_double)
_ARGTYPES = [ctypes.c_int, ctypes.c_int, ctypes.c_long, _D, _D, _D, _D, _D, ctypes.c_double, _D, ctypes.c_double,
             _D, ctypes.c_int, ctypes.c_int, ctypes.c_int, _D, _D, _D, _D, _D, _D, _D]


def _library(stem: str, source: str, symbol: str, argtypes, restype):
    """``symbol`` of ``source`` compiled to a cached shared library, or None (module docstring: fallback)."""
    found = compiled.functions(stem, source, C_FLAGS, ((symbol, argtypes, restype),))
    return None if found is None else found[0]


def _load():
    """The compiled ``hotrod_exact_loop``, or None (module docstring: fallback)."""
    return _library("closed_loop", _SOURCE, "hotrod_exact_loop", _ARGTYPES, ctypes.c_long)


_FUNC: list = []   # [function or None] once looked up


def _function():
    return compiled.once(_FUNC, _load)


def native_available() -> bool:
    """Whether the compiled loop is in use in this process (module docstring: fallback)."""
    return _function() is not None


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_D)


def exact_loop(linear_step, c_out, y0: float, x0, u0: float, m: int, numbers: dict, integral0: float,
               sp: np.ndarray, loads: np.ndarray):
    """``(pv, pv_measured, cv, cv_unclamped)`` of one exact-path run, or None when the C loop is not
    available or stopped (the caller then runs the Python loop).

    ``linear_step`` is ``(Ad, b_old, b_new, c)`` of the exact transition
    :math:`x^+ = A_d x + b_{old} u_{old} + b_{new} u_{new} + c`, ``c_out``/``y0`` the output
    :math:`y = c^T x + y_0`, ``numbers`` the PID's :func:`~hotrod_nlp.tuning.closed_loop._pid_numbers`,
    ``integral0`` the bumpless integral at the start."""
    func = _function()
    n = len(c_out)
    if func is None or n not in NATIVE_STATES:
        return None
    quantum = numbers["quantum"]
    if quantum is not None and quantum == 0:
        return None   # the Python loop's division raises: let it
    ad, bo, bn, cc = (np.ascontiguousarray(v, dtype=float) for v in linear_step)
    cout = np.ascontiguousarray(c_out, dtype=float)
    x = np.ascontiguousarray(x0, dtype=float)
    b = numbers["b"]
    pid = np.array([numbers["kc"], b, numbers["ki"], numbers["d_decay"], numbers["d_gain"], numbers["back"],
                    numbers["lo"], numbers["hi"], 1.0 if quantum is None else quantum, integral0], dtype=float)
    sp = np.ascontiguousarray(sp, dtype=float)
    loads = np.ascontiguousarray(loads, dtype=float)
    size = sp.size
    out = np.empty((4, size))
    hist = np.empty(m + size + 1)
    stopped = func(n, m, size - 1, _ptr(ad), _ptr(bo), _ptr(bn), _ptr(cc), _ptr(cout), float(y0), _ptr(x),
                   float(u0), _ptr(pid), int(b != 1.0), int(bool(numbers["conditional"])), int(quantum is not None),
                   _ptr(sp), _ptr(loads), _ptr(out[0]), _ptr(out[1]), _ptr(out[2]), _ptr(out[3]), _ptr(hist))
    if stopped != -1:
        return None
    return out[0].copy(), out[1].copy(), out[2].copy(), out[3].copy()


# ----------------------------------------------------------------------------------------- the RK4 loop

#: The loop over the updates, appended to CasADi's generated ``pid_plant_update``: the state out of one
#: update is the state into the next, as the virtual machine's ``mapaccum`` chains them.
_RK4_DRIVER = r"""
long hotrod_rk4_loop(long n, long ns, const casadi_real *state0, const casadi_real *inputs,
                     const casadi_real *numbers, casadi_real *out, casadi_real *st, casadi_real *st2,
                     casadi_real *w, casadi_int *iw) {
    const casadi_real *arg[3];
    casadi_real *res[2];
    for (long i = 0; i < ns; i++) st[i] = state0[i];
    for (long k = 0; k < n; k++) {
        arg[0] = st; arg[1] = inputs + 3 * k; arg[2] = numbers;
        res[0] = st2; res[1] = out + 4 * k;
        if (pid_plant_update(arg, res, iw, w, 0)) return k;
        casadi_real *tmp = st; st = st2; st2 = tmp;
    }
    return -1;
}
"""

_RK4_ARGTYPES = [ctypes.c_long, ctypes.c_long, _D, _D, _D, _D, _D, _D, _D, ctypes.c_void_p]


class CompiledUpdate:
    """``pid_plant_update`` compiled (:func:`compile_update`): the C function and its work sizes."""

    def __init__(self, func, n_state: int, n_out: int, sz_w: int, sz_iw: int):
        self.func, self.n_state, self.n_out, self.sz_w, self.sz_iw = func, n_state, n_out, sz_w, sz_iw


def compile_update(function) -> CompiledUpdate | None:
    """The closed loop's one-update :class:`casadi.Function` (``pid_plant_update``: ``(state, inputs[3],
    numbers) -> (state+, outputs[4])``) as C, compiled with the loop over the updates; None without a
    compiler or when generating or compiling fails."""
    if function.name() != "pid_plant_update" or function.size1_in(1) != 3 or function.size1_out(1) != 4:
        return None
    try:
        gen = ca.CodeGenerator("hotrod_rk4", {"with_header": False, "casadi_real": "double",
                                             "casadi_int": "long long"})
        gen.add(function)
        source = gen.dump() + _RK4_DRIVER
    except RuntimeError:
        return None
    func = _library("closed_loop_rk4", source, "hotrod_rk4_loop", _RK4_ARGTYPES, ctypes.c_long)
    if func is None:
        return None
    return CompiledUpdate(func, function.size1_in(0), function.size1_out(1), function.sz_w(), function.sz_iw())


def rk4_loop(compiled: CompiledUpdate, state0: np.ndarray, inputs: np.ndarray, numbers: np.ndarray):
    """The four output rows ``(pv, pv_measured, cv, cv_unclamped)`` of ``inputs.shape[1]`` updates from
    ``state0`` (``inputs``: rows SP, load, t; ``numbers``: the PID's number vector), or None when the
    generated function reported an error (the caller then runs the virtual machine)."""
    n = inputs.shape[1]
    state0 = np.ascontiguousarray(state0, dtype=float)
    if state0.size != compiled.n_state:
        return None
    columns = np.ascontiguousarray(np.asarray(inputs, dtype=float).T)     # update k's (SP, load, t) together
    numbers = np.ascontiguousarray(numbers, dtype=float)
    out = np.empty((n, compiled.n_out))
    st, st2 = np.empty(compiled.n_state), np.empty(compiled.n_state)
    w = np.empty(max(compiled.sz_w, 1))
    iw = np.zeros(max(compiled.sz_iw, 1), dtype=np.int64)
    stopped = compiled.func(n, compiled.n_state, _ptr(state0), _ptr(columns), _ptr(numbers), _ptr(out), _ptr(st),
                            _ptr(st2), _ptr(w), iw.ctypes.data)
    if stopped != -1:
        return None
    return tuple(np.ascontiguousarray(out[:, i]) for i in range(4))
