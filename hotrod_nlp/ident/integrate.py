r"""The one integrator: fixed-step RK4 over the pieces of a sample interval, for every model.

A model is driven by the CV delayed by a real dead time :math:`\theta = (m + \varphi) h`
(:math:`0 \le \varphi < 1`).  With a zero-order hold, sample interval :math:`[t_k, t_{k+1})`
then sees the input :math:`u_{k-m-1}` for its first :math:`\varphi h` and :math:`u_{k-m}`
for the rest: two *pieces*, each integrated by :func:`rk4_piece`.  The multiple-shooting
transcription (:mod:`hotrod_nlp.ident.shooting`) builds its continuity constraints from
this, the diagnosis' linearised ranking simulates candidate extensions with
:func:`simulate_output`, and the closed-loop simulation of :mod:`hotrod_nlp.tuning`
integrates its plant pieces with :func:`rk4_piece` as well, so a model means the same
thing to every stage.

Step size.  RK4's local error grows as :math:`(h/\tau)^5`: one step per piece is plenty
unless a lag is shorter than about two samples; :func:`substeps_for` gives the rule that
the fit and the diagnosis share (at most :data:`MAX_SUBSTEPS`).

Reference: Hairer, Nørsett & Wanner, *Solving Ordinary Differential Equations I*
(2nd ed., 1993), sec. II.1 (the classical Runge-Kutta method).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from hotrod_nlp.ident.models import DEAD_TIME, Model
from hotrod_nlp.ident.srivc import state_scan

__all__ = ["MAX_SUBSTEPS", "rk4_piece", "substeps_for", "delayed_inputs", "affine_coefficients", "affine_run",
           "simulate_output", "clear_simulators"]

#: Largest number of RK4 steps per piece (a lag shorter than h/4 is dead time to the data).
MAX_SUBSTEPS = 8
#: Newton iterations and relative step tolerance of the steady state at the first CV.
_NEWTON_ITERATIONS = 30
_NEWTON_TOLERANCE = 1e-10


def rk4_piece(rhs, x, u_start, u_end, p, t0, duration, substeps):
    """Integrate over one piece of an interval with the input linear from u_start to u_end.

    The input is parametrised by the fraction s of the piece, so a piece of zero
    length (phi = 0 or 1) is simply the identity: no division by the length.
    """
    step = duration / substeps
    for j in range(substeps):
        s0 = j / substeps
        ds = 1.0 / substeps

        def f(xx, s):
            u = u_start + (u_end - u_start) * s
            return ca.vertcat(*rhs(ca.vertsplit(xx), u, p, t0 + s * duration))

        k1 = f(x, s0)
        k2 = f(x + 0.5 * step * k1, s0 + 0.5 * ds)
        k3 = f(x + 0.5 * step * k2, s0 + 0.5 * ds)
        k4 = f(x + step * k3, s0 + ds)
        x = x + step / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def substeps_for(lags, h: float) -> int:
    """RK4 steps per piece for lags ``lags`` at sample period ``h`` (see the module docstring)."""
    return int(min(MAX_SUBSTEPS, max(1, math.ceil(2 * h / max(min(lags), 1e-9)))))


def delayed_inputs(cv, m: int):
    """``(u_before, u_at, u_after)``: ``cv[k-m-1]``, ``cv[k-m]``, ``cv[k-m+1]`` for every interval
    ``k = 0 .. len(cv)-2`` of a record delayed by ``m`` whole samples.

    With a fractional dead time ``(m + phi) h`` interval ``k`` sees ``u_before`` for its first
    ``phi h`` and ``u_at`` for the rest (zero-order hold); ``u_after`` is the next sample, which
    linear interpolation needs.  Before the record the input holds its first value, and indices
    past the end hold the last one.
    """
    n = len(cv)
    k = np.arange(n - 1)

    def at(j):
        return cv[np.clip(j, 0, n - 1)]

    return at(k - m - 1), at(k - m), at(k - m + 1)


# (key, inputs) -> the affine map's coefficient function, or None (not affine).
_AFFINE_MAPS: dict = {}


def affine_coefficients(F: ca.Function, key, inputs: int = 2) -> ca.Function | None:
    """``(p, fraction, h) -> (M, N, c)`` with ``F(x, p, fraction, u_1 .. u_inputs, t, h) = M x + N (u, t) + c``
    for every x, u and t, or None where ``F`` is not affine in (x, u, t); once per ``key``.

    ``F`` is an interval map: this module's (``inputs=2``: u_before, u_at) or the transcription's
    (``inputs=3``: u_before, u_at, u_after).  ``M`` and ``N`` are its symbolic Jacobians (constant
    in x, u and t, checked structurally), ``c`` its value at x = 0, u = 0, t = 0: exact for an
    affine map.  A model whose right-hand side is affine in t (a drifting ambient) has an RK4 map
    affine in t too (its stages are evaluated at t + a h with fixed a)."""
    if (key, inputs) in _AFFINE_MAPS:
        return _AFFINE_MAPS[(key, inputs)]
    nx, npar = F.size1_in(0), F.size1_in(1)
    x, p, v = ca.SX.sym("x", nx), ca.SX.sym("p", npar), ca.SX.sym("v", inputs + 1)   # v = (u..., t)
    fraction, h = ca.SX.sym("fraction"), ca.SX.sym("h")
    x_end = F(x, p, fraction, *ca.vertsplit(v), h)
    M, N = ca.jacobian(x_end, x), ca.jacobian(x_end, v)
    moving = ca.vertcat(x, v)
    affine = not (ca.depends_on(ca.vec(M), moving) or ca.depends_on(ca.vec(N), moving))
    c = ca.substitute(x_end, moving, ca.DM.zeros(nx + inputs + 1))
    found = ca.Function("affine_map", [p, fraction, h], [M, N, c]) if affine else None
    _AFFINE_MAPS[(key, inputs)] = found
    return found


_SIMULATORS: dict = {}


def clear_simulators() -> None:
    """Drop the compiled simulators (they are cached per model, length and step count)."""
    _SIMULATORS.clear()
    _AFFINE_MAPS.clear()


def _step_functions(model: Model, substeps: int):
    """``(F, newton, y)``: the ZOH interval map, the steady-state Newton system and the output map of
    ``model``; cached per (model, substeps), so records of other lengths reuse them."""
    key = (model, substeps)
    if key not in _SIMULATORS:
        nx, npar = len(model.states), len(model.parameters)
        x, p = ca.SX.sym("x", nx), ca.SX.sym("p", npar)
        phi, u_before, u_at, tk, h = (ca.SX.sym(s) for s in ("phi", "u_before", "u_at", "tk", "h"))
        pd = {name: p[i] for i, name in enumerate(model.parameter_names)}
        x_mid = rk4_piece(model.rhs, x, u_before, u_before, pd, tk, phi * h, substeps)
        x_end = rk4_piece(model.rhs, x_mid, u_at, u_at, pd, tk + phi * h, (1 - phi) * h, substeps)
        F = ca.Function("F", [x, p, phi, u_before, u_at, tk, h], [x_end])
        u0, level = ca.SX.sym("u0"), ca.SX.sym("level")
        r = ca.vertcat(*model.rhs(ca.vertsplit(x), u0, pd, 0.0))
        if model.integrating:
            # no steady state: the steady drift at the first CV, the PV level held at ``level``
            r = ca.vertcat(r[:-1] - r[-1], x[-1] - level)
        newton = ca.Function("newton", [x, u0, p, level], [r, ca.jacobian(r, x)])
        y = ca.Function("y", [x, p], [model.y(ca.vertsplit(x), pd)])
        _SIMULATORS[key] = (F, newton, y)
    return _SIMULATORS[key]


def _simulator(model: Model, n: int, substeps: int) -> ca.Function:
    """The ZOH interval map of ``model`` accumulated over ``n - 1`` intervals; cached per (model, n,
    substeps).  Costs no NLP build."""
    key = (model, n, substeps)
    if key not in _SIMULATORS:
        _SIMULATORS[key] = _step_functions(model, substeps)[0].mapaccum("sim", n - 1)
    return _SIMULATORS[key]


def affine_run(coefficients, x0: np.ndarray, v: np.ndarray) -> np.ndarray:
    """States ``x_0 .. x_K`` (columns) of the affine map ``x_k+1 = M x_k + N v_k + c`` from ``x0``, with
    ``coefficients = (M, N, c)`` (:func:`affine_coefficients`) and ``v`` one column per step: one
    compiled recursion (:func:`hotrod_nlp.ident.srivc.state_scan`)."""
    M, N, c = (np.array(a, float) for a in coefficients)
    drive = np.empty((M.shape[0], v.shape[1] + 1))
    drive[:, 0] = np.ravel(x0)
    drive[:, 1:] = N @ v + c
    return state_scan(M, drive)


def simulate_output(model: Model, params, cv, h: float, substeps: int, level: float = 0.0) -> np.ndarray:
    """Simulated PV of ``model`` at ``params`` (dead time included) driven by ``cv`` under a ZOH.

    The state starts at the steady state of the first CV (Newton's method on the
    right-hand side); before the record the input holds its first value.  An integrating
    model (:attr:`Model.integrating`) starts in the steady drift at the first CV with its PV at
    ``level``.
    """
    n = len(cv)
    F, newton, y = _step_functions(model, substeps)
    pvec = np.array([params[k] for k in model.parameter_names], float)
    delay = params[DEAD_TIME] / h
    m = int(math.floor(delay + 1e-12))
    phi = delay - m
    x = np.full(len(model.states), params.get("ambient", 0.0) + params.get("gain", 0.0) * cv[0])
    for _ in range(_NEWTON_ITERATIONS):
        r, jac = newton(x, cv[0], pvec, level)
        try:
            step = np.linalg.solve(np.array(jac), -np.array(r).ravel())
        except np.linalg.LinAlgError:
            break
        x = x + step
        if np.max(np.abs(step)) < _NEWTON_TOLERANCE * (1 + np.max(np.abs(x))):
            break
    k = np.arange(n - 1)
    u_before, u_at, _ = delayed_inputs(cv, m)
    affine = affine_coefficients(F, (model, substeps))
    if affine is not None:
        # an affine map: one compiled recursion on its coefficients (the same map to round-off,
        # without building an accumulated map for this record length)
        X = affine_run(affine(pvec, phi, h), x, np.vstack([u_before, u_at, h * k]))
    else:
        X = _simulator(model, n, substeps)(x, ca.repmat(pvec, 1, n - 1), ca.repmat(phi, 1, n - 1), u_before[None, :],
                u_at[None, :], (h * k)[None, :], ca.repmat(h, 1, n - 1))
        X = np.hstack([x.reshape(-1, 1), np.array(X)])
    if model.output is None:
        return X[-1].copy()   # the PV is the last state (Model.y): the same numbers, no output map
    return np.array(y.map(n)(X, ca.repmat(pvec, 1, n))).ravel()
