r"""The fit's element kernels compiled to C: the same exact derivatives, evaluated about 3x faster.

Why.  A fit's time is CasADi's virtual machine evaluating the element kernels of
:mod:`hotrod_nlp.ident.separable` -- each shooting interval's residuals, continuity, their Jacobian
and Hessian blocks -- at about 2.5 ns per instruction; on the Hot Rod one interval's Hessian block
is 33 673 instructions, and the Hessian is 65 % of the solve.  The same expression graph written as
C by CasADi's code generator and compiled with ``-O1`` runs the Hot Rod's IPOPT solve in 0.034 s
instead of 0.115 s (docs/fit.md, "The transcription chosen", item 5).

What is compiled.  The kernels mapped over at least :data:`MIN_INSTANCES` instances (the intervals
of full length): the record's last, shorter interval, the initial condition and the inequalities
stay in the virtual machine, where they cost nothing.  Kernels do not depend on the record's length
nor on the initial condition, so one library serves every log of the same model shape (model, hold,
RK4 steps, node spacing, delay window, Hessian), and the steady and free fits of ``ic="auto"``.  A value kernel carries its reverse derivative, which
the objective's gradient and IPOPT's final multipliers take through it.

When (``HOTROD_FIT_KERNELS`` in the environment):

* ``auto`` (the default): a library in the cache (:mod:`hotrod_nlp.compiled`) is used at any record
  length.  A fit of at least :data:`BACKGROUND_MIN_SAMPLES` samples that finds none starts its
  compile in the background (a detached ``cc``: about 5 s for the SOPDT's kernels, 10-15 s for a
  model without an affine map) and evaluates in
  the virtual machine meanwhile; later fits of the same shape, in this process or another, use it.
  Shorter records never start a compile: their whole fit costs less than the compile.
* ``now``: compile in the foreground when the library is missing (benchmarks; tests).
* ``off``: never compile, never load.

``HOTROD_NO_NATIVE=1`` or no C compiler: ``off``.

Checked before use.  Each compiled value kernel is evaluated once beside its SX function at a fixed
pseudo-random point, and every kernel's sizes are checked; a difference beyond :data:`CHECK_RTOL`
(or a size that differs) drops the whole library for this NLP, which then runs in the virtual
machine.  The derivative kernels are not derived at all when the library is found (0.05 s of
``ca.hessian`` per Hot Rod NLP): the library's name hashes what they are derived from.  The
generated C performs the virtual machine's operations in its order, compiled without fast-math or
contraction, so a fit agrees with the virtual machine's to round-off (bit for bit on the Hot Rod;
tests/test_kernels.py asserts 1e-9).

The cache key is the kernels' value functions (serialised), the derivation code of
:mod:`~hotrod_nlp.ident.separable` (its code objects), each kernel's kind, Hessian recipe and sizes, CasADi's version
and the flags: deriving the derivative kernels and generating the C text (0.15 s for the SOPDT) are
left for when a compile is needed.
"""

from __future__ import annotations

import hashlib
import os
import types

import casadi as ca
import numpy as np

from hotrod_nlp import compiled
from hotrod_nlp.ident import separable

__all__ = ["MODES", "MIN_INSTANCES", "BACKGROUND_MIN_SAMPLES", "KERNEL_FLAGS", "kernel_mode", "kernel_compiler",
           "KernelCompiler"]

#: ``HOTROD_FIT_KERNELS`` values (module docstring, "When").
MODES = ("auto", "now", "off")
#: Fewest instances for a kernel to be compiled: below it the virtual machine's cost is negligible
#: (the Hot Rod's 82 full intervals are above; its last interval, 1 instance, is below).
MIN_INSTANCES = 32
#: Fewest samples for which ``auto`` starts a background compile (a day of 10 s data is 8 640): a fit
#: of 20 000 samples spends about 1.5 s evaluating kernels in the virtual machine, so the compile
#: (5-15 s of one core) pays back within a few fits of that shape.
BACKGROUND_MIN_SAMPLES = 20_000
#: Flags: ``-O1`` is 3.4x faster than the virtual machine on the Hot Rod's Hessian kernel, ``-O2`` no
#: faster and slower to compile, ``-O0`` 1.3x; IEEE-exact (no reassociation, no fused multiply-add).
KERNEL_FLAGS = compiled.ieee_flags("-O1")
#: Seconds a foreground compile (``now``) may take before the virtual machine is used instead.
FOREGROUND_TIMEOUT_S = 300
#: Relative (and, below 1, absolute) difference allowed between a compiled kernel and its SX function
#: at the check point: round-off of a few thousand operations, far below any fit's tolerance.
CHECK_RTOL = 1e-9
_STEM = "fit_kernels"
_ENVIRONMENT = "HOTROD_FIT_KERNELS"


def kernel_mode() -> str:
    """The mode in force: ``HOTROD_FIT_KERNELS`` (default ``auto``), ``off`` without a C compiler or
    with ``HOTROD_NO_NATIVE=1``; an unknown value is ``auto``."""
    if not compiled.native_enabled() or compiled.compiler() is None:
        return "off"
    mode = os.environ.get(_ENVIRONMENT, "auto").strip().lower()
    return mode if mode in MODES else "auto"


def _name(i: int) -> str:
    return f"hotrod_fit_k{i}"


#: Most kernel sets whose fingerprint is kept (the oldest dropped first): as many as the element
#: functions kept (transcription.ELEMENT_FUNCTIONS_KEPT).
FINGERPRINTS_KEPT = 64
# (kind, recipe, sizes, id(function), id(residual)) of each kernel -> (the functions, the key): the
# steady and free NLPs of one log share their interval kernels, so the second pays no serialisation
_FINGERPRINTS: dict = {}


def _fingerprint(kernels) -> str:
    """The cache key of ``kernels`` (module docstring): what determines their generated C -- without
    deriving the derivative kernels (a cached library then never needs them).  Kept per set of
    element functions (their serialisation is most of the cost: 5-10 ms per Hot Rod NLP)."""
    identity = tuple((k.kind, k.recipe, k.sizes(), id(k.element.function), id(k.element.residual)) for k in kernels)
    found = _FINGERPRINTS.get(identity)
    if found is None:
        held = tuple((k.element.function, k.element.residual) for k in kernels)   # their ids stay theirs
        found = _FINGERPRINTS[identity] = (held, _digest(kernels))
        while len(_FINGERPRINTS) > FINGERPRINTS_KEPT:
            _FINGERPRINTS.pop(next(iter(_FINGERPRINTS)))
    return found[1]


def _digest(kernels) -> str:
    """:func:`_fingerprint`'s hash of ``kernels``."""
    digest = hashlib.sha256()
    digest.update(ca.__version__.encode())
    digest.update(_code_text(separable._derive_jacobian.__code__).encode())
    digest.update(_code_text(separable._derive_block.__code__).encode())
    serialised: dict = {}
    for k in kernels:
        e = k.element
        for function in (e.function, e.residual):
            if function is not None and id(function) not in serialised:
                serialised[id(function)] = hashlib.sha256(function.serialize().encode()).hexdigest()
        residual = serialised.get(id(e.residual), "") if e.residual is not None else ""
        digest.update(f"{k.kind}|{k.recipe}|{k.sizes()}|{serialised[id(e.function)]}|{residual}\n".encode())
    return digest.hexdigest()


def _code_text(code: types.CodeType) -> str:
    """What a function computes, as text: its bytecode, names and constants, nested code included (the
    source itself through ``inspect.getsource`` tokenised the module: 5-9 ms of every ``hotrod fit``'s
    first NLP).  Not ``marshal.dumps``, whose bytes depend on reference counts."""
    consts = [_code_text(c) if isinstance(c, types.CodeType) else repr(c) for c in code.co_consts]
    return "|".join([code.co_code.hex(), repr(code.co_names), repr(code.co_varnames), *consts])


def _source(kernels) -> str:
    """The C text of ``kernels``, renamed ``hotrod_fit_k<i>``, value kernels with their reverse."""
    gen = ca.CodeGenerator("hotrod_fit_kernels", {"with_header": False})
    for i, k in enumerate(kernels):
        f = k.function
        symbols = f.sx_in()
        renamed = ca.Function(_name(i), symbols, f.call(symbols))
        gen.add(renamed)
        if k.kind == "value":
            gen.add(renamed.reverse(1))
    return gen.dump()


class _CheckPoints:
    """Deterministic check points in [0.5, 1.5) for :func:`_agrees` (the fractional parts of multiples
    of the golden ratio; ``numpy.random`` would cost its import, 8 ms, in every ``hotrod fit``)."""

    def __init__(self):
        self.count = 0

    def uniform(self, low: float, high: float, shape) -> np.ndarray:
        count = int(np.prod(shape))
        k = self.count + 1 + np.arange(count)
        self.count += count
        return (low + (high - low) * np.modf(k * 0.6180339887498949)[0]).reshape(shape)


def _agrees(external: ca.Function, reference: ca.Function, rng) -> bool:
    """Whether ``external`` has ``reference``'s signature and values at one pseudo-random point."""
    if external.n_in() != reference.n_in() or external.n_out() != reference.n_out():
        return False
    for j in range(reference.n_in()):
        if external.sparsity_in(j) != reference.sparsity_in(j):
            return False
    for j in range(reference.n_out()):
        if external.sparsity_out(j) != reference.sparsity_out(j):
            return False
    point = [rng.uniform(0.5, 1.5, reference.size_in(j)) for j in range(reference.n_in())]
    got, want = external.call(point), reference.call(point)
    for a, b in zip(got, want):
        a, b = np.asarray(a, float), np.asarray(b, float)
        if not np.allclose(a, b, rtol=CHECK_RTOL, atol=CHECK_RTOL, equal_nan=True):
            return False
    return True


def _has_sizes(external: ca.Function, kernel) -> bool:
    """Whether ``external`` takes and returns what ``kernel`` does (dense, :meth:`Kernel.sizes`)."""
    ins, out = kernel.sizes()
    return (external.n_in() == len(ins) and external.n_out() == 1
            and all(external.size_in(j) == (n, 1) for j, n in enumerate(ins)) and external.size_out(0) == out)


def _load(path, kernels) -> list | None:
    """The compiled kernels of the library at ``path``, or None if any is missing or disagrees.

    Value kernels are evaluated beside their SX functions; derivative kernels are checked for their
    sizes only (deriving them to compare would cost what the cache saves; the library's name already
    hashes what they are derived from)."""
    rng = _CheckPoints()
    out = []
    for i, k in enumerate(kernels):
        try:
            external = ca.external(_name(i), str(path))
        except RuntimeError:
            return None
        if not _has_sizes(external, k):
            return None
        if k.kind == "value" and not _agrees(external, k.function, rng):
            return None
        out.append(external)
    return out


class KernelCompiler:
    """The ``compile_kernels`` hook of :class:`~hotrod_nlp.ident.separable.SeparableNLP` for a record of
    ``n_samples`` in ``mode`` (module docstring); ``compiled`` counts the kernels it replaced."""

    def __init__(self, n_samples: int, mode: str):
        self.n_samples, self.mode, self.compiled = int(n_samples), mode, 0

    def __call__(self, kernels) -> list:
        chosen = [i for i, k in enumerate(kernels) if k.instances >= MIN_INSTANCES]
        loaded = None
        if chosen:
            picked = [kernels[i] for i in chosen]
            path = compiled.library(_STEM, lambda: _source(picked), KERNEL_FLAGS, key=_fingerprint(picked),
                                    compile_now=self.mode == "now",
                                    background=self.mode == "auto" and self.n_samples >= BACKGROUND_MIN_SAMPLES,
                                    timeout=FOREGROUND_TIMEOUT_S)
            loaded = _load(path, picked) if path is not None else None
        replaced = dict(zip(chosen, loaded)) if loaded is not None else {}
        self.compiled = len(replaced)
        # the SX function only where no compiled one replaces it: a derivative kernel found compiled is
        # never derived
        return [replaced[i] if i in replaced else k.function for i, k in enumerate(kernels)]


def kernel_compiler(n_samples: int, mode: str | None = None) -> KernelCompiler | None:
    """The hook for a record of ``n_samples`` (:class:`KernelCompiler`), or None in mode ``off``."""
    mode = kernel_mode() if mode is None else mode
    if mode not in MODES:
        raise ValueError(f"kernel mode {mode!r}: one of {', '.join(MODES)}")
    return None if mode == "off" else KernelCompiler(n_samples, mode)
