"""The element-assembled derivatives (hotrod_nlp.ident.separable) against CasADi's own automatic
differentiation of the same NLP expressions: they must agree to rounding."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import hotrod_nlp.ident.separable as separable
from hotrod_nlp.ident import shooting
from hotrod_nlp.diagnosis.causes.nonlinear_loss import NONLINEAR_LOSS
from hotrod_nlp.ident.models import SOPDT


# the spaced ones pair each interval's residuals and continuity in one Hessian block (HessianPair),
# the SOPDT's on the affine chain (4 steps), nonlinear_loss's on RK4
@pytest.fixture(params=[(SOPDT, "steady", "zoh", 1), (SOPDT, "free", "linear", 1), (NONLINEAR_LOSS, "rest", "zoh", 1),
                        (SOPDT, "steady", "zoh", 4), (NONLINEAR_LOSS, "free", "zoh", 4)],
                ids=["sopdt-steady-zoh", "sopdt-free-linear", "loss-rest-zoh", "sopdt-spaced", "loss-spaced"])
def built(request, monkeypatch):
    model, ic, hold, spacing = request.param
    captured = {}
    original = separable.SeparableNLP.__init__

    def keep(self, *args, **kwargs):
        original(self, *args, **kwargs)
        captured["nlp"] = self

    monkeypatch.setattr(separable.SeparableNLP, "__init__", keep)
    # a fresh (uncached) small problem; spaced: intervals of 4, 4, 4 and 2 samples, a 3-sample delay window
    shooting.ShootingProblem(model, 15, ic=ic, hold=hold, node_spacing=spacing, delay_window=3 if spacing > 1 else 1)
    nlp = captured["nlp"]
    assert len(nlp.pairs) == (2 if spacing > 1 else 1)   # one pair per interval length
    return nlp


def test_jacobian_and_hessian_match_automatic_differentiation(built):
    nlp = built
    rng = np.random.default_rng(7)
    w = rng.uniform(0.5, 1.5, nlp.n_var)
    P = rng.uniform(0.5, 1.5, nlp.n_par)
    lam_f, lam_g = 0.7, rng.normal(size=nlp.n_g)
    auto_jac = ca.Function("auto_jac", [nlp.w, nlp.P], [ca.jacobian(nlp.g, nlp.w)])
    lagrangian = lam_f * nlp.f + ca.dot(ca.DM(lam_g), nlp.g)
    auto_hess = ca.Function("auto_hess", [nlp.w, nlp.P], [ca.triu(ca.hessian(lagrangian, nlp.w)[0])])
    _, jac = nlp.jac_g(w, P)
    hess = nlp.hess_lag(w, P, lam_f, lam_g)
    J_auto, H_auto = np.array(ca.densify(auto_jac(w, P))), np.array(ca.densify(auto_hess(w, P)))
    # same derivatives, assembled differently: equal up to floating-point rounding
    np.testing.assert_allclose(np.array(ca.densify(jac)), J_auto, rtol=1e-10, atol=1e-10 * np.abs(J_auto).max())
    np.testing.assert_allclose(np.array(ca.densify(hess)), H_auto, rtol=1e-10, atol=1e-10 * np.abs(H_auto).max())
    # and the declared sparsity covers every nonzero CasADi finds
    assert np.all((np.abs(H_auto) > 0) <= (np.array(ca.densify(ca.DM(hess.sparsity(), 1))) > 0))


def test_jacobian_times_is_casadi_sparse_product_to_the_last_bit(built):
    # truth: CasADi's own product mtimes(J, V) of the MX-assembled sparse Jacobian (stack_and_jacobian,
    # evaluated by CasADi) and of the Jacobian CasADi's AD derives from the stacked values; the
    # element-by-element product must be the first to the last bit and the second to rounding
    nlp = built
    rng = np.random.default_rng(11)
    w = rng.uniform(0.5, 1.5, nlp.n_var)
    P = rng.uniform(0.5, 1.5, nlp.n_par)
    V = rng.normal(size=(nlp.n_var, 4))
    V[rng.uniform(size=V.shape) < 0.3] = 0.0   # a dense V with zero entries, as the covariance's
    # the covariance's residual elements and the constraints, stacked: several kinds of element
    elements = list(nlp.extra_jacobians) + list(nlp.constraints)
    n_rows = sum(e.instances * e.size_out for e in elements)
    values, jac = nlp.stack_and_jacobian(elements, n_rows)
    assembled = ca.Function("assembled", [nlp.w, nlp.P], [jac])(w, P)
    expected = np.array(ca.mtimes(assembled, ca.DM(V)))
    got = nlp.jacobian_times(elements, n_rows, w, P, V)
    assert np.array_equal(got, expected)
    auto = np.array(ca.Function("auto", [nlp.w, nlp.P], [ca.jacobian(values, nlp.w)])(w, P)) @ V
    np.testing.assert_allclose(got, auto, rtol=1e-10, atol=1e-10 * np.abs(auto).max())


def test_buffered_function_is_the_plain_call_and_keeps_one_buffer_per_thread():
    # truth: the same CasADi function called with DM conversions; each thread evaluates many different
    # inputs through one shared BufferedFunction, which must give every thread its own buffer (an
    # evaluation's memory): with one buffer shared, a thread could evaluate another's inputs
    import threading

    x, d = ca.SX.sym("x", 3), ca.SX.sym("d", 2)
    mapped = ca.Function("f", [x, d], [ca.vertcat(ca.sin(x[0]) * d[0], x[1] * x[2] + d[1])]).map(50)
    buffered = separable.BufferedFunction(mapped)
    rng = np.random.default_rng(2)
    cases = [(rng.normal(size=(3, 50)), rng.normal(size=(2, 50))) for _ in range(40)]
    expected = [np.array(mapped(z, dd)).ravel(order="F") for z, dd in cases]
    got = {}
    both_running = threading.Barrier(2)   # two live threads: two thread identities

    def work(offset):
        both_running.wait()
        for j in range(offset, len(cases), 2):
            z, dd = cases[j]
            got[j] = buffered(z.ravel(order="F"), dd.ravel(order="F"))[0][0]

    threads = [threading.Thread(target=work, args=(k,)) for k in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(buffered._buffers) == 2
    assert all(np.array_equal(got[j], expected[j]) for j in range(len(cases)))
    with pytest.raises(ValueError, match="nonzeros"):
        buffered(np.zeros(3), np.zeros(100))


# The assembly's own pieces against independent sums: numpy's, and CasADi's own triplet sparsity.

@pytest.mark.parametrize("max_count", [1, 3, 40], ids=["single", "states-like", "parameters-like"])
def test_sum_duplicates_adds_every_contribution_in_position_order(max_count):
    rng = np.random.default_rng(11)
    n_target, n_source = 300, 20000
    counts = rng.integers(1, max_count + 1, n_target)
    target = np.repeat(np.arange(n_target), counts)
    position = rng.permutation(n_source)[:target.size]
    shuffle = rng.permutation(target.size)            # contributions in no particular order
    target, position = target[shuffle], position[shuffle]
    values = rng.normal(size=n_source) * 10.0 ** rng.integers(-8, 8, n_source)
    blocks = [ca.MX.sym("a", 1000), ca.MX.sym("b", n_source - 1000)]
    summed = ca.Function("summed", blocks, [separable._sum_duplicates(blocks, target, position, n_target)])
    got = np.array(summed(values[:1000], values[1000:])).ravel()
    # truth: a plain loop adding each entry's contributions from 0.0 in increasing position, the
    # order of the summing matrix this replaced (its product runs column by column); the same
    # additions in the same order, so equal to the last bit (tolerance 0)
    expected = np.zeros(n_target)
    for c in np.argsort(position, kind="stable"):
        expected[target[c]] += values[position[c]]
    np.testing.assert_array_equal(got, expected)
    # and, independently, numpy's unordered sum agrees to rounding (1e-12 of the largest term)
    unordered = np.bincount(target, weights=values[position], minlength=n_target)
    np.testing.assert_allclose(got, unordered, rtol=0, atol=1e-12 * np.abs(values).max())


def test_compressed_column_sparsity_equals_casadi_triplet():
    rng = np.random.default_rng(5)
    rows, cols = rng.integers(0, 500, 3000), rng.integers(0, 400, 3000)
    key = np.unique(cols * 500 + rows)                # distinct entries, by column then row
    cols, rows = np.divmod(key, 500)
    ours = separable._compressed_column(500, 400, rows, cols)
    # truth: CasADi's own triplet constructor on the same entries (which sorts them itself)
    reference = ca.Sparsity.triplet(500, 400, rows.tolist(), cols.tolist())
    assert ours == reference
    assert ours.nnz() == key.size



def test_pick_takes_the_entries_of_several_blocks_without_concatenating_them():
    rng = np.random.default_rng(9)
    # a row (an element with one output), a column, matrices (mapped kernels' outputs), an empty one
    shapes = [(1, 30), (500, 1), (7, 1), (0, 3), (8, 15)]
    values = [rng.normal(size=shape) for shape in shapes]
    sizes = [r * c for r, c in shapes]
    positions = rng.choice(sum(sizes), 400, replace=False)
    blocks = [ca.MX.sym(f"b{i}", *shape) for i, shape in enumerate(shapes)]
    picked = ca.Function("picked", blocks, [separable._pick(blocks, positions)])
    got = np.array(picked(*values)).ravel()
    # truth: numpy's indexing of the blocks' entries, each block read column-major, concatenated;
    # entries are copied, so exactly equal
    flat = np.concatenate([v.ravel(order="F") for v in values])
    np.testing.assert_array_equal(got, flat[positions])


def test_a_hessian_pair_must_line_up(built):
    """A pair whose element does not take the constraint's variables is refused before any assembly."""
    pair = built.pairs[0]
    wrong = separable.Element(pair.element.function, pair.element.var_index[:, ::-1], pair.element.data_index)
    with pytest.raises(ValueError, match="Hessian pair"):
        separable.HessianPair(pair.objective, pair.constraint, wrong).check()
