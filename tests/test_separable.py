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


@pytest.fixture(params=[(SOPDT, "steady", "zoh"), (SOPDT, "free", "linear"), (NONLINEAR_LOSS, "rest", "zoh")],
                ids=["sopdt-steady-zoh", "sopdt-free-linear", "loss-rest-zoh"])
def built(request, monkeypatch):
    model, ic, hold = request.param
    captured = {}
    original = separable.SeparableNLP.__init__

    def keep(self, *args, **kwargs):
        original(self, *args, **kwargs)
        captured["nlp"] = self

    monkeypatch.setattr(separable.SeparableNLP, "__init__", keep)
    shooting.ShootingProblem(model, 15, ic=ic, hold=hold)  # a fresh (uncached) small problem
    return captured["nlp"]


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
