"""SRIVC, the continuous-time start for any excitation (issue 11, item 6).

Truths: the generating plants of ``problems/`` (``problems.plant`` for open-loop PRBS, pulse and
step records, ``problems.closed_loop`` for a PI in automatic), which share no code with
``hotrod_nlp.ident``; the Hot Rod's known output-error optimum (issue 11: gain 3.7755, MSE 0.1936,
the shooting fit's result); analytic identities (the matrix exponential, the PV mirror).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hotrod_nlp.errors import OptionError
from hotrod_nlp.ident import srivc
from problems.closed_loop import closed_loop_problem
from problems.plant import VirtualHotRod, prbs, simulate_log, simulate_plant, step

#: The Hot Rod's output-error optimum (issue 11, "Done when": gain -3.7755 +- 0.1 % mirrored, MSE 0.1936;
#: the SOPDT shooting fit prints gain 3.77551, MSE 0.193648).
HOTROD_GAIN, HOTROD_MSE = 3.7755, 0.193648


def _floor(log, pv_true):
    """The noise floor of the simulated-output MSE: the true model's own MSE, mean (PV - PV_true)^2
    (noise and quantisation as drawn; q^2/12 only holds when the PV sweeps the quantisation grid)."""
    return float(np.mean((np.asarray(log.pv) - pv_true) ** 2))


@pytest.fixture(scope="module")
def hotrod_srivc(hotrod_log):
    """SRIVC's SOPDT of the Hot Rod (computed once for the module)."""
    return srivc.srivc(hotrod_log)


def _open_loop(plant, cv, seed):
    """``(log, truth, floor)`` of the virtual plant on ``cv`` (noise seeded by ``seed``)."""
    log, truth = simulate_log(plant, cv, rng=np.random.default_rng(seed))
    pv_true = simulate_plant(plant, np.asarray(log.time), np.asarray(log.cv))[0]
    return log, truth, _floor(log, pv_true)


def test_expm_matches_analytic_exponentials():
    # exp of diag(a, b) is diag(e^a, e^b); exp of [[0, w], [-w, 0]] is the rotation by w (analytic)
    D = srivc._expm(np.diag([-3.0, 0.25]))
    assert D == pytest.approx(np.diag([math.exp(-3.0), math.exp(0.25)]), rel=1e-14, abs=1e-15)
    w = 7.5                                          # norm > 0.5: scaling and squaring is exercised
    R = srivc._expm(np.array([[0.0, w], [-w, 0.0]]))
    assert R == pytest.approx(np.array([[math.cos(w), math.sin(w)], [-math.sin(w), math.cos(w)]]), abs=1e-12)


def test_noise_free_prbs_recovers_the_plant():
    # noise-free PRBS through the exact virtual plant (fractional dead time 20.3 s): SRIVC's fixed
    # point is the truth up to the first-order-hold interpolation of the PV in its prefilter
    # (measured 6e-5 relative on tau2); tolerance 1e-4 relative, dead time 0.01 s
    plant = VirtualHotRod(noise_sd=0.0, resolution=0.0)
    log, truth = simulate_log(plant, prbs(2000, 20, 70, min_hold=60, seed=0))
    r = srivc.srivc(log)
    assert r.converged and r.real_poles
    for key in ("gain", "tau1", "tau2", "ambient"):
        assert getattr(r, key) == pytest.approx(truth[key], rel=1e-4), key
    assert r.dead_time == pytest.approx(truth["dead_time"], abs=0.01)
    assert r.mse < 1e-6                              # against 0.04 + 1/12 with noise: at round-off level


def test_prbs_with_noise_and_quantisation():
    # PRBS of the Hot Rod plant (noise 0.2, whole degrees): gain within 1 % and tau1 within 3 % of
    # the plant (the spread of the estimate on 4000 samples is ~0.1 %, measured over seeds 0-2),
    # MSE within 2 % of the true model's (the fit can only gain from fitting the noise)
    log, truth, floor = _open_loop(VirtualHotRod(), prbs(4000, 20, 70, min_hold=60, seed=1), 1)
    r = srivc.srivc(log)
    assert r.converged
    assert r.gain == pytest.approx(truth["gain"], rel=0.01)
    assert r.tau1 == pytest.approx(truth["tau1"], rel=0.03)
    assert r.dead_time == pytest.approx(truth["dead_time"], abs=1.0)      # within a sample
    assert r.mse < 1.02 * floor


@pytest.mark.slow
def test_short_pulse():
    # a single 15 % pulse of half a time constant (short-move data): gain within 3 %, tau1 within 5 %,
    # dead time within 2 samples (the pulse carries little low-frequency information; measured
    # +0.7 % .. +1.7 % on three random plants), MSE within 2 % of the true model's
    cv = np.full(1100, 30.0)
    cv[170:255] = 45.0
    log, truth, floor = _open_loop(VirtualHotRod(noise_sd=0.2), cv, 4)
    r = srivc.srivc(log)
    assert r.converged
    assert r.gain == pytest.approx(truth["gain"], rel=0.03)
    assert r.tau1 == pytest.approx(truth["tau1"], rel=0.05)
    assert r.dead_time == pytest.approx(truth["dead_time"], abs=2.0)
    assert r.mse < 1.02 * floor


@pytest.mark.slow
def test_small_step_fopdt_order_one():
    # a 10 % step on a plant whose second lag is tiny (tau2 0.5 s, below the 1 s sample): the FOPDT
    # (order 1) gives the plant's gain within 2 % and tau1 within 3 %, and the dead time plus the
    # tiny lag within 2 samples (a lag of 0.5 s acts as 0.5 s of extra delay; with whole-degree
    # quantisation of a 38 degree step the output-error optimum's delay is 0.8-1.2 s late on seeds 0-3)
    plant = VirtualHotRod(tau2=0.5, noise_sd=0.1)
    log, truth = simulate_log(plant, step(900, 30.0, 40.0, 100), rng=np.random.default_rng(2))
    r = srivc.srivc(log, 1)
    assert r.converged and r.model == "fopdt" and r.tau2 == 0.0
    assert r.gain == pytest.approx(truth["gain"], rel=0.02)
    assert r.tau1 == pytest.approx(truth["tau1"], rel=0.03)
    assert r.dead_time == pytest.approx(truth["dead_time"] + truth["tau2"], abs=2.0)


def test_hotrod_reaches_the_output_error_optimum(hotrod_srivc):
    # SRIVC converges to the output-error optimum of the shooting fit (issue 11: gain 3.7755 +- 0.1 %,
    # MSE 0.1936); the MSE may not be below the optimum by more than round-off, nor above it by 1e-4
    r = hotrod_srivc
    assert r.converged and r.real_poles
    assert r.gain == pytest.approx(HOTROD_GAIN, rel=1e-3)
    assert HOTROD_MSE * (1 - 1e-5) <= r.mse <= HOTROD_MSE * (1 + 1e-4)


def test_mirrored_hotrod_is_exactly_mirrored(hotrod_log, hotrod_srivc):
    # PV -> 228 - PV: the regression is linear in the PV, so the poles and delay are unchanged and
    # the gain and level change sign (identity; tolerance: round-off, 1e-9 relative)
    a = hotrod_srivc
    m = srivc.srivc(hotrod_log.with_arrays(pv=228.0 - np.asarray(hotrod_log.pv)))
    assert m.gain == pytest.approx(-a.gain, rel=1e-9)
    assert (m.tau1, m.tau2, m.dead_time) == pytest.approx((a.tau1, a.tau2, a.dead_time), rel=1e-9)
    assert m.ambient == pytest.approx(228.0 - a.ambient, rel=1e-9)
    assert m.mse == pytest.approx(a.mse, rel=1e-9)


@pytest.mark.parametrize("sign", [1, pytest.param(-1, marks=pytest.mark.slow)])
def test_closed_loop_without_load(sign):
    # a PI in automatic (discrete controller, dead time): SRIVC is consistent with white noise
    # (Gonzalez et al. 2024); the closed-loop tolerances (gain 5 %, tau1 15 %, dead time
    # 2 samples) tightened to gain 1 %, tau1 3 % (measured within 0.03 % on 12 seeds)
    p = closed_loop_problem(None, 0, gain_sign=sign, load_fraction=0.0, n=2000)
    t = p.truth
    r = srivc.srivc(p.log)
    assert r.converged and r.gain * sign > 0
    assert r.gain == pytest.approx(t["gain"], rel=0.01)
    assert r.tau1 == pytest.approx(t["tau1"], rel=0.03)
    assert r.dead_time == pytest.approx(t["dead_time"], abs=2 * t["sample_period"])
    assert r.mse < 1.02 * _floor(p.log, p.pv_true)


@pytest.mark.slow
def test_closed_loop_with_a_load_step():
    # the same loop with its unmeasured load step (5-15 % of the PV range): with a piecewise-constant
    # load on 1/8-record segments SRIVC meets the tolerances (gain 5 %, tau1 15 %, dead time
    # 2 samples; measured within 2.6 % / 2 % on 12 problems); without the load term it is biased
    p = closed_loop_problem(None, 3)
    t = p.truth
    duration = p.log.n * p.log.sample_period
    r = srivc.srivc(p.log, load_segment=duration / 8)
    assert r.converged
    assert r.gain == pytest.approx(t["gain"], rel=0.05)
    assert r.tau1 == pytest.approx(t["tau1"], rel=0.15)
    assert r.dead_time == pytest.approx(t["dead_time"], abs=2 * t["sample_period"])
    # the estimated load: the segment after the true load time carries the step, its size within
    # 10 % of the truth (measured 2 %); the other steps are below 15 % of it (measured 8 %: the
    # segment before the load also absorbs part of the setpoint response's misfit)
    true = t["loads"][0]
    after = [v for tm, v in r.load_steps if tm > true["time_s"]]
    assert after[0] == pytest.approx(true["size_cv"], rel=0.10)
    others = [abs(v) for tm, v in r.load_steps if tm != min(tm for tm, _ in r.load_steps if tm > true["time_s"])]
    assert max(others) < 0.15 * abs(true["size_cv"])
    assert len(r.load_steps) == 7 and r.load_segment == pytest.approx(duration / 8)


def test_continuous_start_names(hotrod_log, hotrod_srivc):
    s = srivc.start_values(hotrod_srivc, "sopdt")
    assert set(s) == {"gain", "tau1", "tau2", "ambient", "dead_time"} and s["tau1"] >= s["tau2"] > 0
    assert s["gain"] == hotrod_srivc.gain and s["dead_time"] == hotrod_srivc.dead_time
    s3 = srivc.start_values(hotrod_srivc, "sopdt3")
    # the third lag takes a quarter of the faster lag (as the ARX start splits it): the sum is kept
    assert s3["tau2"] + s3["tau3"] == pytest.approx(s["tau2"], rel=1e-12) and s3["tau3"] == pytest.approx(s["tau2"] / 4)
    assert srivc.continuous_start(hotrod_log, "integrating") is None       # not an SRIVC structure
    assert srivc.start_values(hotrod_srivc, "fopdt") is None               # an order-2 result
    with pytest.raises(OptionError):
        srivc.srivc(hotrod_log, 3)


def test_choose_start_takes_the_start_of_lower_mse(hotrod_log):
    # Truth: the two MSEs compared.  The Hot Rod's coarse-grid ARX start simulates to 0.219 and SRIVC's
    # to 0.1936 (HOTROD_MSE, the shooting fit's optimum, rel 1e-4), so SRIVC's start is taken; an ARX
    # start that simulated better than SRIVC's converged estimate would be kept
    arx_start = {"gain": 3.78, "tau1": 170.0, "tau2": 43.0, "dead_time": 19.0, "ambient": 76.2}
    start, source, res = srivc.choose_start(hotrod_log, "sopdt", arx_start, 0.219)
    assert res.mse == pytest.approx(HOTROD_MSE, rel=1e-4)
    assert source == "srivc" and start["gain"] == pytest.approx(HOTROD_GAIN, rel=1e-3)
    start, source, _ = srivc.choose_start(hotrod_log, "sopdt", arx_start, 0.999 * res.mse)
    assert source == "arx" and start is arx_start


def test_result_dict_and_summary(hotrod_log):
    r = srivc.srivc(hotrod_log, 1)
    d = r.to_dict()
    assert d["method"] == "srivc" and d["model"] == "fopdt" and d["load_steps"] == []
    assert d["gain"] == r.gain and d["mse"] == r.mse and d["converged"] is True
    assert "SRIVC fopdt" in r.summary() and "converged" in r.summary()


@pytest.mark.slow
@pytest.mark.parametrize("load", [0.0, None])
def test_load_segment_auto(load):
    # load_segment="auto" chooses by BIC: on a PI loop without a load it keeps "no load" (truth: the
    # generator's load_fraction 0), with the generator's load step it estimates one, and the gain is
    # within 2 % of the truth either way (measured 0.02 % and 1.1 %)
    p = closed_loop_problem(None, 0, load_fraction=load)
    r = srivc.srivc(p.log, load_segment="auto")
    assert len(r.load_candidates) == 1 + len(srivc.AUTO_LOAD_DIVISORS)
    assert (r.load_segment is None) == (load == 0.0)
    assert r.gain == pytest.approx(p.truth["gain"], rel=0.02)
    assert "chosen by BIC" in r.summary()


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_transient_start_with_a_free_initial_state(seed):
    # a PI loop whose record starts in the middle of a transient (problems.closed_loop,
    # transient=True, no load): the steady start is wrong (measured gain +24 % and -54 %); with
    # ic="free" the initial state's free response is estimated and SRIVC meets the closed-loop
    # tolerances tightened as without a transient (gain 1 %, tau1 3 %, dead time 2 samples; measured
    # within 0.07 %), its MSE within 2 % of the true model's
    p = closed_loop_problem(None, seed, transient=True, load_fraction=0.0)
    t = p.truth
    r = srivc.srivc(p.log, ic="free")
    assert r.converged and r.ic == "free"
    assert r.gain == pytest.approx(t["gain"], rel=0.01)
    assert r.tau1 == pytest.approx(t["tau1"], rel=0.03)
    assert r.dead_time == pytest.approx(t["dead_time"], abs=2 * t["sample_period"])
    assert r.mse < 1.02 * _floor(p.log, p.pv_true)
    with pytest.raises(OptionError):
        srivc.srivc(p.log, ic="rest")


def test_scan_is_the_state_recursion():
    # the doubling scan that runs every prefilter must equal the recursion it stands for,
    # s_k = Phi s_(k-1) + c_k, run here sample by sample (the definition; independent of the scan).
    # Phi: the exact sampled double pole of 1/(p + 0.01)^2 at h = 1 (repeated poles, the instrument's
    # case) and a 4-state prefilter; tolerance 1e-12 relative: round-off of 11 passes over 1318 samples
    rng = np.random.default_rng(3)
    for poly in (np.poly([-0.01, -0.01]), np.convolve(np.poly([-1 / 170, -1 / 41]), np.poly([-1 / 170, -1 / 41]))):
        d, = srivc._discretise_many([poly], 1.0, 0.3)
        drive = rng.normal(size=(2, poly.size - 1, 1318))
        loop = np.zeros_like(drive)
        state = np.zeros(drive.shape[:2])
        for k in range(drive.shape[-1]):
            state = state @ d.Phi.T + drive[..., k]
            loop[..., k] = state
        assert srivc.state_scan(d.Phi, drive) == pytest.approx(loop, rel=1e-12, abs=1e-12 * np.max(np.abs(loop)))


def test_prefix_bound_is_below_every_long_delay(hotrod_log):
    # the delay grid stops on _prefix_bound: a model starting at rest is flat until its delayed input
    # moves, so no fit at a dead time of m samples or more can have a smaller MSE (an inequality, the
    # truth here); checked on SRIVC at four dead times beyond the Hot Rod's 20 s, where the bound
    # rises from 0.2 to 30 (it must never exceed the MSE actually reached)
    u, pv, h, _ = srivc._signals(hotrod_log)
    first = srivc._first_response_sample(u, [])
    for theta in (41.0, 55.0, 70.0, 95.0):
        bound = srivc._prefix_bound(pv, first, int(theta / h))
        assert 0.0 < bound <= srivc.srivc_at_delay(hotrod_log, theta).mse


def _stable_phi(rng, n):
    """A random n x n state matrix with spectral radius 0.97 (a stable sampled filter)."""
    A = rng.normal(size=(n, n))
    return 0.97 * A / np.max(np.abs(np.linalg.eigvals(A)))


def _loop_scan(Phi, drive):
    """s_k = Phi s_(k-1) + c_k from s_(-1) = 0, one sample at a time (the definition, written out)."""
    flat = drive.reshape(-1, drive.shape[-2], drive.shape[-1])
    out = np.zeros_like(flat)
    for b in range(flat.shape[0]):
        state = np.zeros(flat.shape[1])
        for k in range(flat.shape[2]):
            state = Phi @ state + flat[b, :, k]
            out[b, :, k] = state
    return out.reshape(drive.shape)


# (state size, batch shape) of the scans compared with the loop: SRIVC's filters have 1 to 4 states
# and batches of one to a few rows; a 2-D batch checks the leading axes are walked in C order
_SCAN_CASES = [(1, ()), (2, (3,)), (3, (2, 2)), (4, (5,)), (6, (2,))]


@pytest.fixture(params=[True, False], ids=["compiled", "numpy"])
def scan_path(request, monkeypatch):
    """The compiled C recursion (skipped where no compiler is present), or the numpy fallback it keeps
    (no compiler, HOTROD_NO_NATIVE=1, a failed compile; forced here by marking the library absent)."""
    if request.param and not srivc.native_scan_available():
        pytest.skip("no C compiler here: the numpy path runs (the other case)")
    if not request.param:
        monkeypatch.setattr(srivc, "_SCAN", [None])
    return request.param


def test_both_scans_are_the_sequential_recursion(scan_path):
    # the compiled C recursion (where a compiler is present) and the numpy doubling scan (its fallback:
    # no compiler, HOTROD_NO_NATIVE=1, a failed compile; forced here by marking the library absent)
    # against the recursion run sample by sample in Python (the definition): random stable Phi of 1 to
    # 4 states and 6 (beyond the compiled sizes: always numpy), random drives; tolerance 1e-12
    # relative to the largest state: round-off of the doubling scan's 9 passes over 400 samples
    rng = np.random.default_rng(11)
    for n, batch in _SCAN_CASES:
        Phi = _stable_phi(rng, n)
        drive = rng.normal(size=batch + (n, 400))
        loop = _loop_scan(Phi, drive)
        assert srivc.state_scan(Phi, drive) == pytest.approx(loop, rel=1e-12, abs=1e-12 * np.max(np.abs(loop))), n


def test_without_a_compiler_the_numpy_scan_runs(monkeypatch, hotrod_log, hotrod_srivc):
    # HOTROD_NO_NATIVE=1 (as without cc) switches the compiled recursion off, and SRIVC on the Hot Rod
    # gives the compiled path's result (the reference, computed in this process before the switch) to
    # 1e-9 relative: the two scans differ by round-off (1e-15), the iteration stops at TOLERANCE 1e-7
    monkeypatch.setenv("HOTROD_NO_NATIVE", "1")
    monkeypatch.setattr(srivc, "_SCAN", [])          # looked up again under the new environment
    assert srivc.native_scan_available() is False
    r = srivc.srivc(hotrod_log)
    for key in ("gain", "tau1", "tau2", "dead_time", "ambient", "mse"):
        assert getattr(r, key) == pytest.approx(getattr(hotrod_srivc, key), rel=1e-9), key


def _loop_filter(d, w, y, n_samples, start):
    """The exact sampled filter ``d`` run sample by sample (the recursions of srivc._Discrete's
    docstring, written out): each row of ``w`` held between samples and delayed by the fraction of
    ``d`` (x_k = Phi x_(k-1) + zoh0 w_(k-1) + zoh1 w_(k-2)) from x_0 = ``start``, ``y`` linear between
    samples (x_k = Phi x_(k-1) + foh0 y_(k-1) + foh1 y_k) from rest, and the free response x_k = Phi^k g."""
    out = []
    for row in range(w.shape[0] + 2):
        state, states = np.zeros(d.g.size), np.zeros((d.g.size, n_samples))
        for k in range(n_samples):
            if k == 0 and row < w.shape[0]:
                state = start.copy()
                states[:, 0] = state
                continue
            if row < w.shape[0]:
                c = (d.zoh0 * w[row, k - 1] if k >= 1 else 0.0) + (d.zoh1 * w[row, k - 2] if k >= 2 else 0.0)
            elif row == w.shape[0]:
                c = d.foh0 * y[k - 1] + d.foh1 * y[k] if k >= 1 else 0.0
            else:
                c = d.g if k == 0 else 0.0
            state = d.Phi @ state + c
            states[:, k] = state
        out.append(states)
    return np.array(out)


def test_filters_are_the_sampled_recursions(scan_path):
    # srivc._filter (the drives formed inside the C recursion, or built in numpy and scanned) against
    # the recursions run sample by sample in Python: the prefilter 1/A of a FOPDT and a SOPDT and the
    # instrument's 1/A^2 (4 states), at a delay fraction of 0.3, on two random inputs (from a random
    # state) and a random PV; tolerance 1e-12 relative to the largest state (round-off of the doubling
    # scan over 300 samples).  keep=1 defines the inputs' first state only: the same numbers there
    rng = np.random.default_rng(5)
    lags = np.poly([-1 / 40, -1 / 9])
    for poly in (np.poly([-1 / 30]), lags, np.convolve(lags, lags)):
        d, = srivc._discretise_many([poly], 1.0, 0.3)
        w, y, start = rng.normal(size=(2, 300)), rng.normal(size=300), rng.normal(size=poly.size - 1)
        loop = _loop_filter(d, w, y, 300, start)
        tol = dict(rel=1e-12, abs=1e-12 * np.max(np.abs(loop)))
        assert srivc._filter(d, w, y, impulse=True, start=start) == pytest.approx(loop, **tol), poly.size - 1
        assert srivc._filter(d, w, start=start, keep=1)[:, 0] == pytest.approx(loop[:2, 0], **tol)


def test_instrument_with_a_free_initial_state():
    # the instrument of ic="free" (the model output prefiltered by 1/A^2, p^i/A^2 of the input plus
    # sum_q c_q p^(i+q)/A^2 of the impulse) is run as one ZOH row started from z = sum_q c_q F^q g;
    # truth: the two parts run separately sample by sample and summed as the formula says
    # (_loop_filter); tolerance 1e-12 relative to the largest value (round-off over 300 samples)
    rng = np.random.default_rng(8)
    lags = np.poly([-1 / 40, -1 / 9])
    dd, = srivc._discretise_many([np.convolve(lags, lags)], 1.0, 0.6)
    w, ic, weights = rng.normal(size=(1, 300)), np.array([2.5, -40.0]), np.array([0.7])
    loop = _loop_filter(dd, weights[0] * w, np.zeros(300), 300, np.zeros(4))
    truth = np.array([loop[0, i] + sum(c * loop[2, i + q] for q, c in enumerate(ic)) for i in range(2)])
    got = srivc._instrument(weights, w, ic, dd, 2)
    assert got == pytest.approx(truth, rel=1e-12, abs=1e-12 * np.max(np.abs(truth)))


@pytest.mark.parametrize("order", [1, 2])
def test_one_pass_normal_equations_are_the_regression(order):
    # srivc._normal_equations (one compiled pass over the samples) against the regression written out
    # from the recursions run sample by sample (_loop_filter): regressors -y_f^(n-1) .. -y_f, u_f, 1
    # and (ic="free") the free response; instruments the same with the instrument's derivatives (the
    # model output through 1/A^2 plus sum_q c_q p^(i+q)/A^2 of the impulse) or the regressors
    # themselves; target y_f^(n) = y - a . y_f (the module docstring's steps 1-3).  Least squares and
    # instrument, steady and free; tolerance 1e-12 relative to the largest entry (sums of 300 samples)
    if not srivc.native_scan_available():
        pytest.skip("no C compiler here: the regression is built in numpy (tested through SRIVC's results)")
    rng = np.random.default_rng(order)
    n_samples, level, b0 = 300, 0.4, 1.7
    u = np.concatenate([np.zeros(7), rng.normal(size=n_samples - 7)])
    pv = rng.normal(size=n_samples) + 3.0
    poly = np.poly([-1 / 30]) if order == 1 else np.poly([-1 / 40, -1 / 9])
    for free in (False, True):
        ws = srivc._Workspace(u, pv, 1.0, [], free)
        d, dd = ws.discrete([poly, np.convolve(poly, poly)], 0.3)
        y = pv - level
        rows = _loop_filter(d, u[None], y, n_samples, np.zeros(order))
        yf, uf, imp = rows[1], rows[0, 0], rows[2]
        phi = np.vstack([-yf[::-1], uf, np.ones(n_samples)] + ([imp] if free else []))
        target = y - poly[1:][::-1] @ yf
        ic = rng.normal(size=order) if free else None
        model = _loop_filter(dd, b0 * u[None], y, n_samples, np.zeros(2 * order))
        xs = model[0, :order] + (sum(c * model[2, q:q + order] for q, c in enumerate(ic)) if free else 0.0)
        zeta = np.vstack([-xs[::-1], phi[order:]])
        for weights, instruments in ((None, phi), (b0, zeta)):
            start = srivc._free_start(dd, ic) if weights is not None else None
            M, r, scale = srivc._normal_equations(ws, d, dd, poly, level, weights, start, 0, order)
            assert M == pytest.approx(instruments @ phi.T, rel=1e-12, abs=1e-12 * np.max(np.abs(M)))
            assert r == pytest.approx(instruments @ target, rel=1e-12, abs=1e-12 * np.max(np.abs(r)))
            assert scale == pytest.approx(np.max(np.abs(phi), axis=1), rel=1e-12)


@pytest.mark.parametrize("order", [1, 2])
def test_one_pass_output_error_is_least_squares(order):
    # srivc._output_error_qr (the output-error refit reduced block by block to a QR factor in C)
    # against numpy.linalg.lstsq on the columns written out from the recursions run sample by sample
    # (_loop_filter: the prefiltered delayed CV, the level, with ic="free" the free response) and
    # the PV: coefficients and mean squared error to 1e-10 relative (the two factorisations'
    # round-off on 700 samples, conditioned by the slow lags), steady and free; a CV that never moves
    # makes A rank-deficient, where both give the minimum-norm solution (b0 = 0) and the same MSE
    if not srivc.native_scan_available():
        pytest.skip("no C compiler here: the refit is numpy's lstsq (tested through SRIVC's results)")
    rng = np.random.default_rng(10 + order)
    n_samples = 700                                  # more than two of the kernel's 256-row blocks
    poly = np.poly([-1 / 30]) if order == 1 else np.poly([-1 / 40, -1 / 9])
    for u in (np.concatenate([np.zeros(9), rng.normal(size=n_samples - 9)]), np.zeros(n_samples)):
        pv = 50.0 + rng.normal(size=n_samples) + np.cumsum(u) * 0.01
        for free in (False, True):
            ws = srivc._Workspace(u, pv, 1.0, [], free)
            d, = ws.discrete([poly], 0.3)
            rows = _loop_filter(d, u[None], np.zeros(n_samples), n_samples, np.zeros(order))
            A = np.column_stack([rows[0, 0], np.ones(n_samples)] + ([rows[2].T] if free else []))
            coef = np.linalg.lstsq(A, pv, rcond=None)[0]
            mse = float(np.mean((pv - A @ coef) ** 2))
            got, got_mse = srivc._output_error_qr(ws, d, 0)
            assert got == pytest.approx(coef, rel=1e-10, abs=1e-10 * np.max(np.abs(coef)))
            assert got_mse == pytest.approx(mse, rel=1e-10)
