"""The interval map's affine form (integrate.affine_coefficients) and the simulator that runs on it.

The truth is the RK4 interval map itself (two RK4 pieces split at the delayed switch), evaluated
at random points or step by step by its accumulated map: the coefficients are its symbolic
Jacobians, another computation of the same map.
"""

from __future__ import annotations

import numpy as np
import pytest

from hotrod_nlp.diagnosis.causes.ambient_drift import AMBIENT_DRIFT
from hotrod_nlp.diagnosis.causes.extra_lag import CAUSE as EXTRA_LAG
from hotrod_nlp.diagnosis.causes.nonlinear_loss import CAUSE as NONLINEAR_LOSS
from hotrod_nlp.ident import integrate, transcription
from hotrod_nlp.ident.models import FOPDT, SOPDT

LINEAR = [SOPDT, FOPDT, EXTRA_LAG.model, AMBIENT_DRIFT]


def _random_point(rng, nx, npar, inputs):
    """A point of a map's domain: states, parameters 1-200, fraction, inputs, time, h."""
    return (rng.uniform(50, 150, nx), rng.uniform(1, 200, npar), rng.uniform(0, 1), rng.uniform(0, 100, inputs),
            rng.uniform(0, 1000), rng.uniform(0.5, 2))


@pytest.mark.parametrize("model", LINEAR, ids=lambda m: m.name)
@pytest.mark.parametrize("hold", ["zoh", "linear"])
def test_affine_coefficients_reproduce_the_transcriptions_rk4_map(model, hold):
    prob = transcription.ShootingProblem(model, 40, hold=hold)
    affine = integrate.affine_coefficients(prob.F, (model, hold, prob.substeps), inputs=3)
    assert affine is not None   # a linear lag model (ambient_drift: affine in t as well)
    rng = np.random.default_rng(7)
    for _ in range(5):
        x, p, fraction, u, t, h = _random_point(rng, prob.nx, prob.np, 3)
        M, N, c = (np.array(v) for v in affine(p, fraction, h))
        expected = np.array(prob.F(x, p, fraction, u[0], u[1], u[2], t, h)).ravel()
        # the same affine map evaluated in another order: rounding only (states 50-150)
        np.testing.assert_allclose(M @ x + N @ np.append(u, t) + c.ravel(), expected, rtol=0, atol=1e-10)


@pytest.mark.parametrize("model", LINEAR, ids=lambda m: m.name)
def test_affine_coefficients_reproduce_this_modules_rk4_map(model):
    F = integrate._step_functions(model, 1)[0]
    affine = integrate.affine_coefficients(F, (model, 1))
    rng = np.random.default_rng(8)
    for _ in range(5):
        x, p, fraction, u, t, h = _random_point(rng, len(model.states), len(model.parameters), 2)
        M, N, c = (np.array(v) for v in affine(p, fraction, h))
        expected = np.array(F(x, p, fraction, u[0], u[1], t, h)).ravel()
        np.testing.assert_allclose(M @ x + N @ np.append(u, t) + c.ravel(), expected, rtol=0, atol=1e-10)


def test_a_map_not_affine_in_the_state_has_no_affine_form():
    """nonlinear_loss's loss is quadratic in the heater state."""
    model = NONLINEAR_LOSS.model
    assert integrate.affine_coefficients(integrate._step_functions(model, 1)[0], (model, 1)) is None


@pytest.mark.parametrize("model", [SOPDT, AMBIENT_DRIFT], ids=lambda m: m.name)
def test_simulate_output_on_the_affine_map_is_the_rk4_simulation(model):
    """simulate_output runs an affine model as the recursion on its coefficients; the truth is the
    accumulated RK4 map over the record, the path a non-affine model takes."""
    n = 900
    rng = np.random.default_rng(2)
    cv = np.repeat(rng.uniform(10, 70, n // 150 + 1), 150)[:n]
    params = dict(gain=3.0, tau1=150.0, tau2=35.0, ambient=70.0, dead_time=12.3)
    if model is AMBIENT_DRIFT:
        params["ambient_rate"] = 0.003
    fast = integrate.simulate_output(model, params, cv, 1.0, 1)
    # the RK4 path by hand: the accumulated map from the same steady start
    sim, newton = integrate._simulator(model, n, 1), integrate._step_functions(model, 1)[1]
    x = np.full(2, params["ambient"] + params["gain"] * cv[0])
    pvec = np.array([params[k] for k in model.parameter_names])
    for _ in range(30):
        r, jac = newton(x, cv[0], pvec, 0.0)
        x = x + np.linalg.solve(np.array(jac), -np.array(r).ravel())
    u_before, u_at, _ = integrate.delayed_inputs(cv, 12)
    X = np.array(sim(x, np.tile(pvec[:, None], n - 1), np.full((1, n - 1), 0.3), u_before[None, :], u_at[None, :],
                     np.arange(n - 1)[None, :] * 1.0, np.ones((1, n - 1))))
    slow = np.concatenate([[x[-1]], X[-1]])
    # the same map evaluated in another order: rounding only (PV ~100-300 °F)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-9)
