"""Closed-loop simulator: exactness of the fractional dead time, generic vs exact path,
anti-windup, load steps, Ms.  Every expected value comes from an independent
computation (scipy.signal / solve_ivp, analytic formulas), stated at each assert."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp

from hotrod_nlp.tuning.closed_loop import PID, compile_plant, load_step, sensitivity_peak, setpoint_step, simulate
from hotrod_nlp.ident.models import SOPDT, Model, Parameter
from hotrod_nlp.tuning.rules import pole_placement_pid

# Close to the Hot Rod's fitted SOPDT (seconds, °F, %); the brief's example plant.
HOTROD = {"gain": 3.78, "tau1": 169.5, "tau2": 45.0, "dead_time": 20.3, "ambient": 76.2}
G, T1, T2, THETA, TA = (HOTROD[k] for k in ("gain", "tau1", "tau2", "dead_time", "ambient"))
U0 = (114.0 - TA) / G  # steady CV at 114 °F: y = G u + Ta


def _worksheet_pid(lam_min=1.0, **kw):
    pp = pole_placement_pid(G, T1 / 60, T2 / 60, lam_min)
    return PID(kc=pp.k, ti=pp.ti * 60, td=pp.td * 60, **kw)


@pytest.fixture(scope="module")
def plant():
    return compile_plant(SOPDT, HOTROD)


def _sopdt_state_space():
    """SOPDT written out by hand: inputs (u, 1) so the ambient enters as a constant input."""
    A = np.array([[-1 / T1, 0.0], [1 / T2, -1 / T2]])
    B = np.array([[G / T1, TA / T1], [0.0, 0.0]])
    C = np.array([[0.0, 1.0]])
    return signal.StateSpace(A, B, C, np.zeros((1, 2)))


def test_linear_path_matches_lsim_replay_with_fractional_dead_time(plant):
    """Replay the CV the loop produced, delayed by 20.3 s, through scipy's exact ZOH lsim on a grid that
    holds every switching instant t_k + 20.3 s: the PV at the update instants must agree."""
    r = setpoint_step(plant, _worksheet_pid(), 250.0, start_pv=114.0, duration=600.0, method="exact")
    assert r.saturated_s > 0  # the run includes clamped stretches
    # uniform 0.1 s grid (lsim needs equal steps) holding every switching instant t_k + 0.3 s
    grid = np.arange(6001) * 0.1
    # u(t - theta) with u = cv_k on [t_k, t_k+1), steady CV before t = 0; 1e-6 guards grid rounding
    idx = np.floor(grid - THETA + 1e-6).astype(int)
    u = np.where(idx < 0, U0, r.cv[np.clip(idx, 0, r.cv.size - 1)])
    _, y, _ = signal.lsim(_sopdt_state_space(), np.column_stack([u, np.ones_like(u)]), grid,
                          X0=[114.0, 114.0], interp=False)
    y_at_updates = np.interp(r.time, grid, y)
    # exact vs exact: only rounding differences (atol 1e-7 °F)
    np.testing.assert_allclose(r.pv, y_at_updates, atol=1e-7)


def test_generic_rk4_path_agrees_with_exact_linear_path(plant):
    # RK4 with 10 sub-steps per 1 s update on lags of 45 s and more: local error ~ (0.1/45)^5, so the
    # two paths must agree to 1e-8 °F over a saturating step (same PID, same fractional delay).
    kw = dict(start_pv=114.0, duration=900.0)
    exact = setpoint_step(plant, _worksheet_pid(), 250.0, method="exact", **kw)
    rk4 = setpoint_step(plant, _worksheet_pid(), 250.0, method="rk4", **kw)
    assert exact.method == "exact" and rk4.method == "rk4"
    np.testing.assert_allclose(rk4.pv, exact.pv, atol=1e-8)
    np.testing.assert_allclose(rk4.cv, exact.cv, atol=1e-7)


def test_unsaturated_loop_matches_continuous_transfer_function():
    """Zero dead time, wide CV limits, fast update: the sampled loop must approach the continuous
    closed loop Y/R = Kc G (Ti s + 1) / (Ti s (t1 s+1)(t2 s+1) + Kc G (Ti Td s^2 + Ti s + 1))
    (P on error, D on PV), whose step response scipy computes independently."""
    params = {**HOTROD, "dead_time": 0.0}
    plant0 = compile_plant(SOPDT, params)
    lam = 60.0  # s
    pp = pole_placement_pid(G, T1, T2, lam)  # seconds throughout
    update = 0.05
    pid = PID(kc=pp.k, ti=pp.ti, td=pp.td, update=update, cv_limits=(-1e9, 1e9))
    r = simulate(plant0, pid, start_pv=114.0, setpoint=250.0, duration=600.0)
    num = pp.k * G * np.array([pp.ti, 1.0])
    den = np.polyadd(pp.ti * np.polymul([T1 * T2, T1 + T2, 1.0], [1.0, 0.0]),
                     pp.k * G * np.array([pp.ti * pp.td, pp.ti, 1.0]))
    _, y = signal.step(signal.TransferFunction(num, den), T=r.time)
    expected = 114.0 + 136.0 * y
    # O(T) discretisation (ZOH adds ~T/2 delay): 0.05 s on a 60 s loop -> below 0.1 °F on a 136 °F step
    np.testing.assert_allclose(r.pv, expected, atol=0.1)
    assert r.saturated_s == 0.0


def test_saturated_stretch_follows_open_loop_response_and_antiwindup_prevents_overshoot(plant):
    """SP 114 -> 300 °F with the CV capped at 62 % (59.2 % is needed at 300 °F): the CV sits at the cap
    for minutes.  While it does, the PV is the analytic SOPDT step response to CV = 62 %; afterwards
    conditional integration and back-calculation must not overshoot, clamp-only must (windup)."""
    kw = dict(start_pv=114.0, setpoint=300.0, duration=3000.0)
    runs = {aw: simulate(plant, _worksheet_pid(cv_limits=(0.0, 62.0), anti_windup=aw), **kw)
            for aw in ("conditional", "back_calculation", "none")}
    cond = runs["conditional"]
    at_cap = np.nonzero(cond.cv < 62.0 - 1e-9)[0][0]          # first update off the cap
    assert cond.time[at_cap] > 200.0                           # a long saturated stretch (280 s)
    t = cond.time[: at_cap + int(THETA) + 1] - THETA           # plant sees the cap from t = theta on
    tt = np.clip(t, 0.0, None)
    step = 1.0 - (T1 * np.exp(-tt / T1) - T2 * np.exp(-tt / T2)) / (T1 - T2)
    expected = 114.0 + G * (62.0 - U0) * step                  # analytic SOPDT step response
    np.testing.assert_allclose(cond.pv[: t.size], expected, atol=1e-7)
    # steady state needs (300-76.2)/3.78 = 59.2 % < 62 %: with anti-windup both settle at 300 °F
    for aw in ("conditional", "back_calculation"):
        assert runs[aw].pv[-1] == pytest.approx(300.0, abs=0.05)
        assert runs[aw].overshoot_pct < 2.0
    # clamp-only: the integral wound up during the stretch (~+260 % by t = 280 s) and unwinds at only
    # Kc/Ti * 10 °F ~ 6 %/min, so after 3000 s the CV is still pinned at the cap and the PV sits at the
    # cap's steady state Ta + G * 62 = 310.56 °F -- overshoot far beyond the anti-windup runs.
    none = runs["none"]
    assert none.pv[-1] == pytest.approx(TA + G * 62.0, abs=0.05)
    assert none.overshoot_pct > runs["conditional"].overshoot_pct + 5.0


def test_load_step_returns_to_setpoint_with_compensating_cv(plant):
    """Integral action: after a -10 % load at the plant input, PV returns to the setpoint and the CV
    settles 10 % above the unloaded steady CV (250 - Ta)/G."""
    r = load_step(plant, _worksheet_pid(), 250.0, size=-10.0, duration=2400.0)
    assert r.pv[0] == pytest.approx(250.0, abs=1e-9)
    assert r.pv[-1] == pytest.approx(250.0, abs=1e-3)
    assert r.cv[-1] == pytest.approx((250.0 - TA) / G + 10.0, abs=1e-3)
    # the first 20.3 s the load acts but nothing has reached the PV yet except through the plant:
    # the deviation is real and negative (PV drops)
    assert r.max_deviation > 1.0 and np.min(r.pv) < 250.0


def test_pv_quantisation_reads_whole_degrees(plant):
    r = setpoint_step(plant, _worksheet_pid(pv_quantum=1.0), 250.0, start_pv=114.0, duration=600.0)
    np.testing.assert_array_equal(r.pv_measured, np.round(r.pv))   # what the PLC reads: whole °F
    assert np.max(np.abs(r.pv_measured - r.pv)) <= 0.5 + 1e-12
    assert np.any(r.pv_measured != r.pv)


def test_ms_matches_hand_written_frequency_response(plant):
    # |1/(1 + C P)| with P = G e^{-s theta}/((t1 s+1)(t2 s+1)) written out here, on a very dense grid.
    pp = pole_placement_pid(G, T1 / 60, T2 / 60, 1.0)
    pid = _worksheet_pid()
    w = np.geomspace(1e-4, 10.0, 400_000)
    s = 1j * w
    P = G * np.exp(-s * THETA) / ((T1 * s + 1) * (T2 * s + 1))
    C = pp.k * (1 + 1 / (pp.ti * 60 * s) + pp.td * 60 * s)
    expected = np.max(np.abs(1 / (1 + C * P)))
    ms, w_peak = sensitivity_peak(plant, pid, 250.0)
    assert ms == pytest.approx(expected, rel=1e-6)
    assert w_peak == pytest.approx(w[np.argmax(np.abs(1 / (1 + C * P)))], rel=1e-3)


def _lossy_rhs(x, u, p, t):
    # heater with a quadratic loss (a nonlinear extension of the SOPDT, as diagnose proposes)
    loss = p["loss"] * (x[0] - p["ambient"]) ** 2
    return [(p["gain"] * u + p["ambient"] - x[0] - loss) / p["tau1"], (x[0] - x[1]) / p["tau2"]]


LOSSY = Model(name="lossy", states=("heater", "sensor"),
              parameters=tuple(Parameter(n, "1") for n in ("gain", "tau1", "tau2", "ambient", "loss")),
              rhs=_lossy_rhs)


def _replay_with_solve_ivp(rhs, params, x0, u0, r):
    """PV at the update instants of ``r``'s CV, delayed by THETA, replayed through ``rhs`` by solve_ivp."""
    def u_delayed(t):
        k = math.floor((t - THETA) / 1.0 + 1e-9)
        return u0 if k < 0 else r.cv[min(k, r.cv.size - 1)]

    # integrate piecewise between the input's switching instants with a tight tolerance
    breaks = np.unique(np.concatenate([r.time, r.time + (THETA - math.floor(THETA))]))
    breaks = breaks[breaks <= r.time[-1]]
    x = np.array(x0, dtype=float)
    pv = {0.0: x[1]}
    for a, b in zip(breaks[:-1], breaks[1:]):
        u = u_delayed(0.5 * (a + b))
        sol = solve_ivp(lambda t, x: rhs(x, u, params, t), (a, b), x, rtol=1e-11, atol=1e-11)
        x = sol.y[:, -1]
        pv[round(b, 9)] = x[1]
    return np.array([pv[round(t, 9)] for t in r.time])


def test_generic_path_on_nonlinear_model_matches_solve_ivp():
    params = {**HOTROD, "loss": 1e-3}
    plant_nl = compile_plant(LOSSY, params)
    assert plant_nl.linear is None
    x0, u0 = plant_nl.steady_state(114.0)
    # the steady state really is one: rhs = 0 and PV = 114
    np.testing.assert_allclose(_lossy_rhs(list(x0), u0, params, 0.0), 0.0, atol=1e-10)
    assert x0[1] == pytest.approx(114.0, abs=1e-10)
    r = setpoint_step(plant_nl, _worksheet_pid(), 250.0, start_pv=114.0, duration=400.0)
    expected = _replay_with_solve_ivp(_lossy_rhs, params, x0, u0, r)
    # RK4 (10 sub-steps per second) vs adaptive RK45 at 1e-11: agree to 1e-6 °F
    np.testing.assert_allclose(r.pv, expected, atol=1e-6)


def _drift_rhs(x, u, p, t):
    # SOPDT whose ambient drifts linearly in time: the right-hand side depends on t
    ambient = p["ambient"] + p["rate"] * t
    return [(p["gain"] * u + ambient - x[0]) / p["tau1"], (x[0] - x[1]) / p["tau2"]]


DRIFT = Model(name="drift", states=("heater", "sensor"),
              parameters=tuple(Parameter(n, "1") for n in ("gain", "tau1", "tau2", "ambient", "rate")),
              rhs=_drift_rhs)


def test_generic_path_on_time_dependent_model_matches_solve_ivp():
    # the RK4 stages see the time of each stage (t_k + i dt + c dt): a drift of 0.02 °F/s over 400 s
    # moves the PV by several °F, and the replay with the true time agrees to 1e-6 °F
    params = {**HOTROD, "rate": 0.02}
    plant_t = compile_plant(DRIFT, params)
    assert plant_t.linear is None
    x0, u0 = plant_t.steady_state(114.0)
    r = setpoint_step(plant_t, _worksheet_pid(), 250.0, start_pv=114.0, duration=400.0)
    expected = _replay_with_solve_ivp(_drift_rhs, params, x0, u0, r)
    np.testing.assert_allclose(r.pv, expected, atol=1e-6)


# -- setpoint weight b (issue 12): P on b*SP - PV, I on the error, D on the PV ---------------------------------


@pytest.mark.parametrize("b", [0.0, 0.4, 1.0])
def test_first_update_after_setpoint_step_is_the_weighted_proportional_kick(plant, b):
    """The plant is at rest at 114 °F (dead time 20.3 s: nothing reaches it yet) when the SP steps to
    250 °F at t = 0, so the first output is by hand v0 = u0 + Kc b (r - y0) + Kc T/Ti (r - y0)
    (bias u0, the bumpless integral, the weighted P kick, one backward-Euler integral increment,
    no derivative: the PV has not moved)."""
    pid = PID(kc=0.3, ti=160.0, td=7.0, update=1.0, cv_limits=(-1e9, 1e9), setpoint_weight=b)
    r = setpoint_step(plant, pid, 250.0, start_pv=114.0, duration=60.0)
    expected = U0 + 0.3 * b * 136.0 + 0.3 * 1.0 / 160.0 * 136.0
    # same arithmetic in a different order: agreement to rounding (1e-12 relative)
    assert r.cv[0] == pytest.approx(expected, rel=1e-12)
    # while the plant is still at rest (t < 20.3 s) only the integral moves: +Kc T/Ti (r - y0) per update
    np.testing.assert_allclose(np.diff(r.cv[:20]), 0.3 / 160.0 * 136.0, rtol=1e-9)


@pytest.mark.parametrize("b", [0.0, 0.5])
def test_weighted_loop_matches_two_degree_of_freedom_transfer_function(b):
    """Zero dead time, wide limits, fast update: the sampled loop approaches the continuous
    Y/R = Kc G (b Ti s + 1) / (Ti s (t1 s+1)(t2 s+1) + Kc G (Ti Td s^2 + Ti s + 1))
    (from U = Kc (b R - Y) + Kc/(Ti s) (R - Y) - Kc Td s Y), computed independently by scipy."""
    plant0 = compile_plant(SOPDT, {**HOTROD, "dead_time": 0.0})
    pp = pole_placement_pid(G, T1, T2, 60.0)  # seconds throughout
    pid = PID(kc=pp.k, ti=pp.ti, td=pp.td, update=0.05, cv_limits=(-1e9, 1e9), setpoint_weight=b)
    r = simulate(plant0, pid, start_pv=114.0, setpoint=250.0, duration=600.0)
    num = np.trim_zeros(pp.k * G * np.array([b * pp.ti, 1.0]), "f")  # b = 0: a constant numerator
    den = np.polyadd(pp.ti * np.polymul([T1 * T2, T1 + T2, 1.0], [1.0, 0.0]),
                     pp.k * G * np.array([pp.ti * pp.td, pp.ti, 1.0]))
    _, y = signal.step(signal.TransferFunction(num, den), T=r.time)
    # O(T) discretisation as in the b = 1 test above: below 0.1 °F on a 136 °F step
    np.testing.assert_allclose(r.pv, 114.0 + 136.0 * y, atol=0.1)


def test_setpoint_weight_leaves_the_load_response_and_ms_unchanged(plant):
    """The feedback path y -> u is Kc (1 + 1/(Ti s) + Td s) whatever b (analytic), so a load step at a
    constant SP and Ms must not depend on b: the runs agree to rounding (the bias absorbs
    Kc (b - 1) SP, a different float sum), Ms exactly."""
    runs = [load_step(plant, _worksheet_pid(setpoint_weight=b), 250.0, size=-10.0, duration=900.0)
            for b in (1.0, 0.3)]
    # rounding of sums of ~100 %-sized terms: 1e-9 °F
    np.testing.assert_allclose(runs[1].pv, runs[0].pv, atol=1e-9)
    # each on a freshly compiled plant, so that the Ms memo (keyed on what C(s) depends on) cannot answer
    ms = [sensitivity_peak(compile_plant(SOPDT, HOTROD), _worksheet_pid(setpoint_weight=b), 250.0)[0]
          for b in (1.0, 0.3)]
    assert ms[1] == ms[0]


def test_setpoint_weight_must_be_finite():
    from hotrod_nlp.errors import OptionError
    with pytest.raises(OptionError, match="setpoint weight"):
        PID(kc=1.0, ti=10.0, setpoint_weight=math.nan)


# -- the compiled RK4 loop (issue 12 item 5) ---------------------------------------------------------------------


@pytest.mark.parametrize("kw", [dict(), dict(pv_quantum=1.0, setpoint_weight=0.8),
                                dict(anti_windup="back_calculation", derivative_filter=3.0, pv_quantum=0.5),
                                dict(anti_windup="none", update=7.3)])
def test_compiled_rk4_loop_is_the_python_loop_bit_for_bit(kw):
    """The RK4 path runs the PID and the plant as one CasADi map; the per-update Python loop (the
    reference, ``compiled=False``) does the same operations in Python floats: every array must be
    identical to the last bit (same IEEE operations in the same order), over a saturating setpoint
    step followed by a load step, on a nonlinear and on a time-dependent model."""
    for plant_nl, ref, fast in _saturating_rk4_runs(kw):
        assert np.max(ref[2]) == 100.0                       # the run saturates
        for a, b in zip(ref, fast):
            np.testing.assert_array_equal(a, b)


def _saturating_rk4_runs(kw):
    """``(plant, reference run, fast run)`` on a nonlinear and on a time-dependent model: a saturating
    setpoint step then a load step, the reference the per-update Python loop (``compiled=False``)."""
    from hotrod_nlp.tuning.closed_loop import _run_loop
    for model, params in ((LOSSY, {**HOTROD, "loss": 1e-3}), (DRIFT, {**HOTROD, "rate": 0.02})):
        plant_nl = compile_plant(model, params)
        pid = _worksheet_pid(**kw)
        time = np.arange(int(round(500 / pid.update)) + 1) * pid.update
        sp = np.full(time.size, 250.0)
        loads = np.where(time >= 250.0, -10.0, 0.0)
        ref = _run_loop(plant_nl, pid, "rk4", 10, 114.0, time, sp, loads, compiled=False)
        yield plant_nl, ref, _run_loop(plant_nl, pid, "rk4", 10, 114.0, time, sp, loads)


def test_compiled_rounding_is_pythons_round_half_even():
    """The compiled PV quantisation rounds like Python's round(): half to even at exact ties (the
    truth is Python's own round), the nearest integer elsewhere, either sign."""
    import casadi as ca
    from hotrod_nlp.tuning.closed_loop import _round_half_even
    z = ca.SX.sym("z")
    f = ca.Function("r", [z], [_round_half_even(z)])
    values = [0.5, 1.5, 2.5, -0.5, -1.5, -2.5, 114.5, 0.49999999999999994, -0.49999999999999994,
              2.5000000000000004, 1e15 + 0.5, -3.2, 7.7, 0.0, -1e-300]
    assert [float(f(v)) for v in values] == [float(round(v)) for v in values]


def _golden_one_point_per_move(f, a, b, iterations):
    """The golden section as the Ms refinement ran it before issue 12: one point per move."""
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = b - ratio * (b - a), a + ratio * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iterations):
        if fc > fd:
            b, d, fd = d, c, fc
            c = b - ratio * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + ratio * (b - a)
            fd = f(d)
    return (fc, c) if fc > fd else (fd, d)


@pytest.mark.parametrize("peak", [-2.3, -1.0001, 0.37, 1.9999])
def test_batched_golden_section_is_the_one_point_loop_bit_for_bit(peak):
    """The Ms refinement evaluates 4 moves per vectorised call (every outcome); replayed, it must pick the
    same points and return the same (max, argmax) to the last bit as the one-point-per-move loop (the
    truth, written out above), for 40 moves (not a multiple of 4 plus 2 points: 42 evaluations)."""
    from hotrod_nlp.tuning.closed_loop import _golden_section_max

    def f1(x):
        return 1.0 / (1.0 + (x - peak) ** 2)

    expected = _golden_one_point_per_move(f1, -2.5, 2.0, 40)
    assert _golden_section_max(lambda xs: [f1(x) for x in xs], -2.5, 2.0, 40) == expected
    # and the refinement found the peak (unimodal): within the 0.618^40 x 4.5 bracket
    assert expected[1] == pytest.approx(peak, abs=1e-7)


def test_three_state_exact_path_agrees_with_rk4():
    """SOPDT3 (the extra_lag extension; its exact step is written out for three states): the matrix
    exponential and RK4 with 10 sub-steps per 1 s on lags of 27 s and more (local error ~(0.1/27)^5)
    must agree to 1e-8 °F over a saturating step, as the SOPDT paths do above."""
    from hotrod_nlp.ident.models import get_model
    params = {"gain": 3.78, "tau1": 172.7, "tau2": 27.04, "tau3": 27.03, "ambient": 76.2, "dead_time": 5.74}
    plant3 = compile_plant(get_model("sopdt3"), params)
    assert plant3.linear is not None and plant3.n_states == 3
    kw = dict(start_pv=114.0, duration=700.0)
    exact = setpoint_step(plant3, _worksheet_pid(), 250.0, method="exact", **kw)
    rk4 = setpoint_step(plant3, _worksheet_pid(), 250.0, method="rk4", **kw)
    assert exact.saturated_s > 0
    np.testing.assert_allclose(rk4.pv, exact.pv, atol=1e-8)


# -- the exact path in C (issue 13: tuning.native) ----------------------------------------------------------------


def _exact_plants():
    from hotrod_nlp.ident.models import FOPDT, INTEGRATING, SOPDT3
    return ((SOPDT, HOTROD), (FOPDT, {"gain": G, "tau1": T1 + T2, "dead_time": THETA, "ambient": TA}),
            (SOPDT3, {**HOTROD, "tau3": 12.5}), (INTEGRATING, {"gain": 0.02, "tau1": 45.0, "dead_time": THETA,
                                                                "cv_balance": 30.0}))


@pytest.mark.parametrize("kw", [dict(), dict(pv_quantum=1.0, setpoint_weight=0.0),
                                dict(anti_windup="back_calculation", derivative_filter=3.0, pv_quantum=0.5,
                                     setpoint_weight=0.6),
                                dict(anti_windup="none", update=7.3, pv_quantum=0.1)])
def test_native_exact_loop_is_the_python_loop_bit_for_bit(kw):
    """Where a C compiler is present the exact path runs its loop in C (hotrod_nlp.tuning.native); the
    Python loop (``compiled=False``) is the reference: every array identical to the last bit, signed zeros
    included (the same IEEE operations in the same order), over a saturating setpoint step, a negative-going
    PV (rounded -0.0 must be Python's 0) and a load step, on one, two and three states."""
    from hotrod_nlp.tuning import native
    from hotrod_nlp.tuning.closed_loop import _run_loop
    if not native.native_available():
        pytest.skip("no C compiler here: the Python loop runs (what this test compares against)")
    for model, params in _exact_plants():
        plant_x = compile_plant(model, params)
        pid = _worksheet_pid(**kw)
        time = np.arange(int(round(900 / pid.update)) + 1) * pid.update
        sp = np.where(time >= 5.0, 250.0, 114.0)
        loads = np.where(time >= 450.0, -60.0, 0.0)
        ref = _run_loop(plant_x, pid, "exact", 10, 114.0, time, sp, loads, compiled=False)
        fast = _run_loop(plant_x, pid, "exact", 10, 114.0, time, sp, loads)
        assert np.max(ref[2]) == 100.0                       # the run saturates
        for a, b in zip(ref, fast):
            assert a.dtype == b.dtype and a.shape == b.shape
            assert a.tobytes() == b.tobytes()                # bit for bit, the sign of zero included


def test_native_loop_refuses_what_python_refuses(plant):
    """A PV that leaves the float range under PV rounding makes Python's round() raise; the C loop stops
    and the Python loop runs, so the same error is raised whichever loop is in use."""
    from hotrod_nlp.tuning.closed_loop import _run_loop
    pid = PID(kc=0.5, ti=200.0, pv_quantum=1.0)
    time = np.arange(200) * 1.0
    sp = np.full(time.size, 250.0)
    for bad in (math.inf, math.nan):            # round(inf): OverflowError, round(nan): ValueError
        loads = np.where(time >= 50.0, bad, 0.0)
        errors = []
        for compiled in (False, True):
            with pytest.raises((OverflowError, ValueError)) as info:
                _run_loop(plant, pid, "exact", 10, 114.0, time, sp, loads, compiled=compiled)
            errors.append((type(info.value), str(info.value)))
        assert errors[0] == errors[1]


def test_without_a_compiler_the_python_loop_runs(monkeypatch):
    """HOTROD_NO_NATIVE=1 (as without cc) leaves the Python loop: the C loop reports itself unused and the
    tuning's runs still come out; a setpoint step on the Hot Rod SOPDT gives the metrics of the C loop to the
    last bit (the reference is the other loop, run in this process before the switch)."""
    from hotrod_nlp.tuning import native
    pid = PID(kc=0.5, ti=200.0, pv_quantum=1.0)
    before = setpoint_step(compile_plant(SOPDT, HOTROD), pid, 250.0, start_pv=114.0)
    monkeypatch.setenv("HOTROD_NO_NATIVE", "1")
    monkeypatch.setattr(native, "_FUNC", [])          # looked up again under the new environment
    assert native.native_available() is False
    after = setpoint_step(compile_plant(SOPDT, HOTROD), pid, 250.0, start_pv=114.0)
    assert (after.iae.hex(), after.overshoot_pct.hex()) == (before.iae.hex(), before.overshoot_pct.hex())
    assert after.pv.tobytes() == before.pv.tobytes()


@pytest.mark.parametrize("kw", [dict(), dict(pv_quantum=1.0, setpoint_weight=0.8),
                                dict(anti_windup="back_calculation", derivative_filter=3.0, pv_quantum=0.5),
                                dict(anti_windup="none", update=7.3)])
def test_native_rk4_loop_is_the_python_loop_bit_for_bit(kw, monkeypatch):
    """The RK4 path's update compiled to C by CasADi's code generator (tuning.native.compile_update, used
    once a plant has run closed_loop.NATIVE_AFTER_RUNS times; here from the first run): every array
    identical to the Python loop's (the reference, ``compiled=False``) to the last bit, on a nonlinear and
    on a time-dependent model, over a saturating setpoint step and a load step."""
    from hotrod_nlp.tuning import closed_loop, native
    if not native.native_available():
        pytest.skip("no C compiler here: the virtual machine runs (tested bit for bit above)")
    monkeypatch.setattr(closed_loop, "NATIVE_AFTER_RUNS", 0)
    for plant_nl, ref, fast in _saturating_rk4_runs(kw):
        assert any(k[0] == "native" and v is not None for k, v in plant_nl._cache.items() if isinstance(k, tuple))
        assert np.max(ref[2]) == 100.0                       # the run saturates
        for a, b in zip(ref, fast):
            assert a.shape == b.shape and a.tobytes() == b.tobytes()


def test_native_cache_keeps_the_most_recently_used_libraries(tmp_path, monkeypatch):
    """The cache folder holds at most compiled.MAX_CACHED_LIBRARIES libraries of one stem: compiling one more
    deletes the least recently used (by file time), never the one just built, nor another stem's; a library
    found again is marked used."""
    import os
    from hotrod_nlp import compiled
    from hotrod_nlp.tuning import native
    cc = compiled.compiler()
    if cc is None:
        pytest.skip("no C compiler here")
    monkeypatch.setattr(compiled, "MAX_CACHED_LIBRARIES", 2)
    old = []
    for i, age in enumerate((300, 200, 100)):          # seconds old: the first is the least recently used
        f = tmp_path / f"closed_loop_old{i}.so"
        f.write_bytes(b"not a library")
        os.utime(f, (f.stat().st_atime - age, f.stat().st_mtime - age))
        old.append(f)
    other = tmp_path / "closed_loop_rk4_old.so"          # another stem: not counted, not deleted
    other.write_bytes(b"not a library")
    os.utime(other, (other.stat().st_atime - 900, other.stat().st_mtime - 900))
    built = compiled.build(cc, tmp_path, "closed_loop_new.so", native._SOURCE, native.C_FLAGS)
    assert built == tmp_path / "closed_loop_new.so" and built.is_file()
    assert sorted(p.name for p in tmp_path.glob("closed_loop*.so")) == [
        "closed_loop_new.so", "closed_loop_old2.so", "closed_loop_rk4_old.so"]
    os.utime(built, (0, 0))                             # found again: its time is renewed
    assert compiled.build(cc, tmp_path, "closed_loop_new.so", native._SOURCE, native.C_FLAGS) == built
    assert built.stat().st_mtime > 1e9
