"""Where the NLP uses the interval map's affine form (integrate.affine_coefficients).

The truth is the RK4 interval map itself (``ShootingProblem.F``, two RK4 pieces split at the delayed
switch), evaluated at random points: the coefficients are its symbolic Jacobians, another
computation of the same map.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from hotrod_nlp.diagnosis.causes.ambient_drift import AMBIENT_DRIFT
from hotrod_nlp.diagnosis.causes.nonlinear_loss import CAUSE as NONLINEAR_LOSS
from hotrod_nlp.ident import shooting, transcription
from hotrod_nlp.ident.models import SOPDT
from hotrod_nlp.io import log_from_arrays


def _problem(model, n=40, **options):
    return transcription.ShootingProblem(model, n, **options)


def test_a_map_not_affine_in_the_state_keeps_the_rk4_chain():
    """nonlinear_loss's loss is quadratic in the heater state: no affine form (tests/test_integrate.py)."""
    assert _problem(NONLINEAR_LOSS.model)._affine is None
    assert _problem(SOPDT)._affine is not None


@pytest.mark.parametrize("model", [SOPDT, AMBIENT_DRIFT, NONLINEAR_LOSS.model], ids=lambda m: m.name)
def test_spaced_nodes_reproduce_the_sample_by_sample_map(model):
    """The NLP's states between nodes 16 samples apart (the affine chain for the SOPDT and the
    drifting ambient, RK4 for nonlinear_loss) against the one-sample map run over the record outside the NLP."""
    n = 200
    rng = np.random.default_rng(3)
    cv = np.repeat(rng.uniform(10, 70, n // 25), 25)
    plain = transcription.ShootingProblem(model, n)
    spaced = transcription.ShootingProblem(model, n, node_spacing=16, delay_window=8)
    assert spaced.node_spacing - 1 >= transcription.AFFINE_MIN_STEPS   # the affine path is taken where it exists
    p = np.array([par.default if par.default is not None else 1.0 for par in model.parameters])
    p[:4] = [3.0, 100.0, 20.0, 70.0]
    if model is AMBIENT_DRIFT:
        p[4] = 0.01   # a drift that moves the states (the default is none)
    x0 = np.full(2, 3.0 * cv[0] + 70.0)
    m, fraction = 5, 0.37
    X = plain.simulate_states(x0, p, fraction, cv, m + 3, 1.0)
    log = log_from_arrays(np.arange(n) * 1.0, cv, plain.output(X, p))
    data = shooting._prepare(log, None)
    P = spaced.parameter_vector(data, m, np.ones(len(p)))
    w = spaced.decision_vector(p, 3 + fraction, (X - data.x_offset) / data.x_scale)
    states = data.x_offset + data.x_scale * spaced.states_of(w, P)
    # the same map in another order (the SOPDT's) or the same operations (nonlinear_loss): rounding only
    np.testing.assert_allclose(states, X, rtol=0, atol=1e-9)


def test_a_fit_after_its_solvers_are_released_is_the_same_fit(hotrod_log, monkeypatch):
    """release_solvers (long records drop IPOPT's memory before the covariance) and a re-solve of the
    same NLP: the solvers are rebuilt with the same options, so the fit is the same to the last bit
    (truth: the fit made before any release, in this process)."""
    before = shooting.fit(hotrod_log)
    monkeypatch.setattr(shooting, "RELEASE_SOLVERS_SAMPLES", 0)
    released = shooting.fit(hotrod_log)
    prob = shooting.problem_cache.get(released.problem_key)
    assert not prob._solvers            # released before the covariance
    again = shooting.fit(hotrod_log)    # rebuilds them
    for r in (released, again):
        assert r.params == before.params and r.stderr == before.stderr and r.mse == before.mse


def test_without_the_lagrangian_gradient_function_ipopt_returns_the_same_solution(hotrod_log, monkeypatch):
    """``no_nlp_grad`` (nlpsol builds no gradient of the Lagrangian; 0.2 s at 86 400 samples): the fit
    reads only IPOPT's own solution and multipliers, so the whole fit -- its delay search re-solving
    warm from those multipliers included -- is the same to the last bit (truth: nlpsol with
    CasADi's default, the function built)."""
    assert transcription._ipopt_options(100, 10)["no_nlp_grad"] is True
    shooting.problem_cache.clear()
    # one-sample delay windows from a dead time four samples short: the search re-solves warm from
    # each solution's multipliers
    start = {"gain": 3.78, "tau1": 170.0, "tau2": 41.0, "ambient": 76.4, "dead_time": 16.0}
    without = shooting.fit(hotrod_log, delay_window=1, start=start)
    original = transcription._ipopt_options
    monkeypatch.setattr(transcription, "_ipopt_options", lambda n, m: {**original(n, m), "no_nlp_grad": False})
    shooting.problem_cache.clear()
    built = shooting.fit(hotrod_log, delay_window=1, start=start)
    shooting.problem_cache.clear()   # no NLP with the test's solvers left for another test
    assert len(built.delay_search) > 1   # warm re-solves were made
    assert built.params == without.params and built.stderr == without.stderr and built.mse == without.mse


def test_a_solve_through_the_buffer_interface_is_the_solvers_own_call(hotrod_log):
    """ShootingProblem.solve (numpy arrays read and written in place) against the same solver called
    with the arrays (CasADi's conversions): the same iterate, multipliers and statistics to the
    last bit, cold and warm from the first solve's multipliers."""
    fit = shooting.fit(hotrod_log)
    prob = shooting.problem_cache.get(fit.problem_key)
    rng = np.random.default_rng(3)
    x0 = rng.uniform(-0.5, 0.5, prob.n_w)
    x0[:prob.np + 1] = 1.0   # scaled parameters at their start, the fraction inside its window
    P = rng.uniform(0.5, 1.5, prob.n_P)
    bounds = dict(lbx=np.r_[np.full(prob.np, 0.1), 0.0, np.full(prob.n_w - prob.np - 1, -np.inf)],
                  ubx=np.r_[np.full(prob.np, 10.0), 1.0, np.full(prob.n_w - prob.np - 1, np.inf)],
                  lbg=np.r_[np.zeros(prob.n_eq), np.zeros(prob.n_ineq)],
                  ubg=np.r_[np.zeros(prob.n_eq), np.full(prob.n_ineq, np.inf)])
    got, stats = prob.solve(50, x0=x0, p=P, **bounds)
    solver = prob.solver(50)
    expected = solver(x0=x0, p=P, **bounds)
    for name in ("x", "f", "g", "lam_x", "lam_g"):
        assert np.array_equal(got[name], np.array(expected[name]).ravel()), name
    assert stats["iter_count"] == solver.stats()["iter_count"] and stats["return_status"] == solver.stats()["return_status"]
    warm, _ = prob.solve(50, warm=True, x0=got["x"], lam_x0=got["lam_x"], lam_g0=got["lam_g"], p=P, **bounds)
    expected = prob.solver(50, warm=True)(x0=got["x"], lam_x0=got["lam_x"], lam_g0=got["lam_g"], p=P, **bounds)
    assert np.array_equal(warm["x"], np.array(expected["x"]).ravel())


@pytest.mark.parametrize("model", [SOPDT, AMBIENT_DRIFT], ids=lambda m: m.name)
def test_simulate_states_on_the_affine_map_is_the_rk4_simulation(model):
    """simulate_states runs an affine model as the recursion on its coefficients (srivc.state_scan);
    the truth is the same simulation by the RK4 map, sample by sample (the path non-affine models take),
    over more than one piece of SIMULATE_CHUNK samples."""
    n = transcription.SIMULATE_CHUNK + 700
    rng = np.random.default_rng(5)
    cv = np.repeat(rng.uniform(10, 70, n // 300 + 1), 300)[:n]
    prob = _problem(model, n)
    p = np.array([3.0, 170.0, 40.0, 76.0] + ([0.002] if model is AMBIENT_DRIFT else []))
    x0 = np.full(2, 3.0 * cv[0] + 76.0)
    fast = prob.simulate_states(x0, p, 0.3, cv, 20, 1.0, t0=50.0)
    prob._affine = None   # the RK4 path
    slow = prob.simulate_states(x0, p, 0.3, cv, 20, 1.0, t0=50.0)
    # the same map evaluated in another order: rounding only (states ~100-300 °F)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-9)


def _own_chain_functions(problem, length):
    """The residual, trajectory and continuity functions of an interval of ``length`` samples, each on a
    chain of its own (its own symbols, :meth:`_run` of its own steps): how they were built before the
    interval's chain was shared."""
    npar, nx = problem.np, problem.nx
    z, d, d_u, shared, p = problem._interval_symbols(length, length - 1, True)
    states = problem._run(z[npar + 1:], p, z[npar], d_u, shared, length - 1)
    resid = ca.vertcat(*[(problem.y_fn(shared[1] + shared[2] * x, p) - d[i]) / shared[2]
                         for i, x in enumerate(states)])
    residual = ca.Function("residual", [z, d], [ca.sqrt(d[length: 2 * length]) * resid * shared[2]])
    z, d, d_u, shared, p = problem._interval_symbols(length, length - 1, False)
    states = problem._run(z[npar + 1:], p, z[npar], d_u, shared, length - 1)
    trajectory = ca.Function("trajectory", [z, d], [ca.vertcat(*states)])
    z, d, d_u, shared, p = problem._interval_symbols(length, length, False)
    z_next = ca.SX.sym("z_next", nx)
    x_end = problem._run(z[npar + 1:], p, z[npar], d_u, shared, length)[-1]
    continuity = ca.Function("continuity", [ca.vertcat(z, z_next), d], [x_end - z_next])
    return residual, trajectory, continuity


@pytest.mark.parametrize("spacing, window", [(3, 2), (4, 3), (5, 1), (16, 8)])
def test_the_shared_interval_chain_gives_each_function_its_own_numbers(spacing, window):
    # Truth: each function on a chain of its own (_own_chain_functions, the construction before the chain
    # was shared), to the last bit, at a point of every input; spacing 4 is the length whose residual
    # chain (3 steps, RK4) and continuity chain (4, affine: AFFINE_MIN_STEPS) run different maps.  The
    # drifting ambient's right-hand side reads the time, so every data column (PV, weight, delayed CV,
    # times, scales) reaches an output.
    problem = transcription.ShootingProblem(AMBIENT_DRIFT, 60, node_spacing=spacing, delay_window=window)
    shared = (problem._residual_functions(spacing)[2], problem._trajectory_function(spacing),
              problem._continuity_function(spacing))
    rng = np.random.default_rng(spacing)
    for mine, own in zip(shared, _own_chain_functions(problem, spacing)):
        assert [mine.size_in(j) for j in range(2)] == [own.size_in(j) for j in range(2)]
        point = [rng.uniform(0.5, 1.5, own.size_in(j)) for j in range(2)]
        np.testing.assert_array_equal(np.asarray(mine(*point)), np.asarray(own(*point)))   # tolerance 0: bit for bit
