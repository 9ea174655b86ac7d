"""The fit's element kernels compiled to C (hotrod_nlp.ident.kernels): the same fit as the virtual machine.

Truths: CasADi's virtual machine evaluating the very SX kernels the C code is generated from (a second
evaluator of the same expression graph: gcc-compiled code against CasADi's interpreter), and the
generated problem's ground truth (problems.sopdt: an independent simulator that shares no code with
hotrod_nlp).  The problems are short SOPDT records fitted with nodes every 2 samples, whose kernels
compile in about a second (the Hot Rod's, 16 samples per node, take about 25 s: docs/fit.md).
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
import pytest

from hotrod_nlp import compiled
from hotrod_nlp.ident import kernels, shooting
from hotrod_nlp.ident.models import MODELS
from hotrod_nlp.ident.transcription import problem_cache
from problems.sopdt import sopdt_problem

needs_cc = pytest.mark.skipif(compiled.compiler() is None, reason="no C compiler here: the virtual machine runs")

#: The NLP shape these tests compile: small kernels (two samples per shooting interval).
NODE_SPACING = 2


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A private, empty library cache and fresh NLP builds (the problem cache does not key on the mode)."""
    monkeypatch.setenv("HOTROD_CACHE", str(tmp_path))
    monkeypatch.delenv("HOTROD_NO_NATIVE", raising=False)
    problem_cache.clear()
    yield tmp_path
    problem_cache.clear()


def _fit(log, monkeypatch, mode):
    monkeypatch.setenv("HOTROD_FIT_KERNELS", mode)
    problem_cache.clear()
    return shooting.fit(log, MODELS["sopdt"], ic="steady", node_spacing=NODE_SPACING)


def _libraries(folder):
    return sorted(folder.glob("fit_kernels_*.so"))


@needs_cc
def test_compiled_kernels_give_the_virtual_machines_fit(cache, monkeypatch):
    problem = sopdt_problem(0, n=800)
    reference = _fit(problem.log, monkeypatch, "off")
    fast = _fit(problem.log, monkeypatch, "now")
    assert reference.compiled_kernels == 0 and fast.compiled_kernels > 0
    assert len(_libraries(cache)) == 1
    assert fast.success and reference.success
    for name, value in reference.params.items():
        # the same operations in the same order (no fast-math, no contraction): round-off only
        assert fast.params[name] == pytest.approx(value, rel=1e-9), name
    assert fast.mse == pytest.approx(reference.mse, rel=1e-12)
    truth = problem.truth
    # the generated truth, at this record's noise (0.2 degF over 800 samples; benchmarks/results/fit.md
    # shows errors below 0.2 % in gain and 1 % in tau2 on 3500 samples of the same family)
    assert fast.params["gain"] == pytest.approx(truth["gain"], rel=0.01)
    assert fast.params["tau1"] == pytest.approx(truth["tau1"], rel=0.03)
    assert fast.params["tau2"] == pytest.approx(truth["tau2"], rel=0.05)
    assert abs(fast.params["dead_time"] - truth["dead_time"]) < 1.0          # within one sample
    assert fast.to_dict()["transcription"]["compiled_kernels"] == fast.compiled_kernels


@needs_cc
def test_auto_uses_a_cached_library_and_never_compiles_for_a_short_record(cache, monkeypatch):
    problem = sopdt_problem(1, n=700)
    assert problem.log.n < kernels.BACKGROUND_MIN_SAMPLES
    first = _fit(problem.log, monkeypatch, "auto")
    assert first.compiled_kernels == 0 and _libraries(cache) == []           # nothing cached, nothing started
    assert list(cache.glob("*.lock")) == []
    _fit(problem.log, monkeypatch, "now")                                       # builds the library
    again = _fit(problem.log, monkeypatch, "auto")
    assert again.compiled_kernels > 0
    for name, value in first.params.items():
        assert again.params[name] == pytest.approx(value, rel=1e-9), name    # round-off only (see above)


@needs_cc
def test_a_long_record_compiles_in_the_background_for_the_next_fit(cache, monkeypatch):
    problem = sopdt_problem(2, n=700)
    monkeypatch.setattr(kernels, "BACKGROUND_MIN_SAMPLES", 500)                 # this record counts as long
    began = time.perf_counter()
    first = _fit(problem.log, monkeypatch, "auto")
    assert first.compiled_kernels == 0                                          # this fit did not wait
    deadline = time.monotonic() + 120
    while not _libraries(cache) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert len(_libraries(cache)) == 1, f"no library after {time.perf_counter() - began:.0f} s"
    while list(cache.glob("*.lock")) and time.monotonic() < deadline:         # the script removes its lock
        time.sleep(0.1)
    assert list(cache.glob("*.c")) == [] and list(cache.glob("*.lock")) == []
    later = _fit(problem.log, monkeypatch, "auto")
    assert later.compiled_kernels > 0
    for name, value in first.params.items():
        assert later.params[name] == pytest.approx(value, rel=1e-9), name    # round-off only (see above)


@needs_cc
def test_a_kernel_that_disagrees_is_refused(cache):
    x = ca.SX.sym("x", 2)
    right = ca.Function("hotrod_fit_k0", [x], [x[0] ** 2 * x[1]])
    wrong = ca.Function("hotrod_fit_k0", [x], [x[0] ** 2 * x[1] * (1 + 1e-6)])   # off by 1e-6, above CHECK_RTOL
    rng = np.random.default_rng(0)
    for function, agrees in ((right, True), (wrong, False)):
        gen = ca.CodeGenerator("check", {"with_header": False})
        gen.add(function)
        path = compiled.library("fit_kernels_check", gen.dump(), kernels.KERNEL_FLAGS)
        assert path is not None
        assert kernels._agrees(ca.external("hotrod_fit_k0", str(path)), right, rng) is agrees


def test_without_native_code_the_kernels_stay_in_the_virtual_machine(monkeypatch):
    monkeypatch.setenv("HOTROD_NO_NATIVE", "1")
    monkeypatch.setenv("HOTROD_FIT_KERNELS", "now")
    assert kernels.kernel_mode() == "off"
    assert kernels.kernel_compiler(10**6) is None
    monkeypatch.delenv("HOTROD_NO_NATIVE")
    monkeypatch.setenv("HOTROD_FIT_KERNELS", "sometimes")
    expected = "off" if compiled.compiler() is None else "auto"               # an unknown value is the default
    assert kernels.kernel_mode() == expected
    with pytest.raises(ValueError):
        kernels.kernel_compiler(100, mode="sometimes")
