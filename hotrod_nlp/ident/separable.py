r"""Partially separable NLPs: exact sparse derivatives assembled from small element functions.

A multiple-shooting NLP is a sum of many small, identical pieces: one
continuity constraint per sample interval, one squared residual per sample.
Letting CasADi differentiate the whole expression graph works, but building
the Hessian of the Lagrangian that way needs a sparsity colouring of the whole
N x N pattern, whose cost grows faster than N (seconds at N = 8000).  Here each
piece is an *element*: a small SX function of the few decision variables it
touches,

.. math::  r_e(z_e;\ d_e), \qquad z_e = w[I_e],\ d_e = P[D_e],

mapped over its instances.  The constraint Jacobian and the Hessian of the
Lagrangian

.. math::  \nabla^2_{ww} \Big(\sigma f + \sum_i \lambda_i g_i\Big)
           = \sum_e E_e^\top\, \nabla^2_{zz}(\lambda_e^\top r_e)\, E_e

are the elements' small dense derivative blocks (differentiated once,
symbolically, evaluated by ``map``) gathered into a global sparsity pattern
that is known in advance: the Jacobian's entries by one gather (:func:`_pick`),
the Hessian's, where instances share an entry, by a few layers of gathers and
a summing matrix over the parameters' contributions (:func:`_sum_duplicates`).
The derivatives are exact; only their assembly differs, and it costs O(N) to
build and evaluate.  Each element's functions (values, Jacobian block, Hessian
block) are :class:`Kernel` declarations, derived once per element function and
only on first use; the ``compile_kernels`` hook may evaluate them compiled to C
instead (:mod:`hotrod_nlp.ident.kernels`), with the same numbers.  An objective element and a
constraint element that evaluate the same chain (a shooting interval's residuals and its continuity)
may give their Hessian as one block, of a :class:`HessianPair` function that computes both at once.

Memory at a million samples is set by what CasADi keeps per entry: an index
per gathered entry, a row index per entry of every distinct dense shape of an
intermediate (so no ``vec()`` copies of the blocks), and a working vector with
a slot per node (so no concatenation of the blocks).  Index arrays reach
CasADi as int64 buffers, never as Python lists (:func:`_ints`).
This is the partially separable structure of Griewank & Toint, "On the
unconstrained optimization of partially separable functions" (1982).
"""

from __future__ import annotations

import ctypes
import threading
from collections import OrderedDict
from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["BufferedFunction", "Element", "HessianPair", "Kernel", "SeparableNLP", "release_free_memory", "RELEASE_MIN_VARIABLES",
           "MAX_SUM_LAYERS", "LAYER_MIN_SHARE"]


@dataclass
class Element:
    r"""One kind of NLP piece, mapped over its instances.

    Attributes
    ----------
    function : casadi.Function
        SX function ``(z, d) -> r``: ``z`` the decision variables the piece
        touches (column, length nz), ``d`` its data (column), ``r`` its values
        (column, length m; m = 1 for an objective term).
    var_index : ndarray of int, shape (instances, nz)
        Positions of ``z`` in the global decision vector, one row per instance;
        a row must not repeat a position.
    data_index : ndarray of int, shape (instances, nd)
        Positions of ``d`` in the global NLP parameter vector.
    residual : casadi.Function, optional
        For an objective element that is a sum of squares, ``(z, d) -> e`` with
        ``function = e'e``: its Gauss-Newton Hessian :math:`2 J_e^\top J_e` needs only
        first derivatives (``SeparableNLP(hessian="gauss-newton")``).
    """

    function: ca.Function
    var_index: np.ndarray
    data_index: np.ndarray
    residual: ca.Function | None = None

    @property
    def instances(self) -> int:
        return int(self.var_index.shape[0])

    @property
    def size_out(self) -> int:
        return int(self.function.size1_out(0))

    @property
    def size_var(self) -> int:
        return int(self.var_index.shape[1])


@dataclass
class HessianPair:
    r"""An objective element and a constraint element over the same instances whose Hessian blocks are
    one block of ``element``: a function ``(z, d) -> (f_e; g_e)`` of the constraint's variables that
    computes both from one evaluation (a shooting interval's residuals and its continuity share the
    chain of states).  Its Hessian kernel is :math:`\nabla^2_{zz}(\lambda_f f_e + \lambda_g^\top g_e)`;
    the values and the Jacobian stay the two elements' own.

    Attributes
    ----------
    objective, constraint : Element
    element : Element
        ``function`` ``(z, d) -> r`` with ``r = (f_e; g_e)`` (length 1 + the constraint's), ``var_index``
        the constraint's, ``data_index`` its own.
    """

    objective: Element
    constraint: Element
    element: Element

    def check(self) -> None:
        """Refuse a pair whose pieces do not line up (ValueError)."""
        o, c, e = self.objective, self.constraint, self.element
        if not (o.instances == c.instances == e.instances and o.size_out == 1
                and e.size_out == 1 + c.size_out and np.array_equal(e.var_index, c.var_index)
                and np.array_equal(o.var_index, c.var_index[:, :o.size_var])):
            raise ValueError("a Hessian pair needs one scalar objective term and a constraint over the same "
                             "instances, the objective's variables the constraint's first ones")


class Kernel:
    r"""One small SX function of an element, evaluated by ``map`` over the element's instances.

    ``kind`` is ``"value"`` (``(z, d) -> r``, the element's own function), ``"jacobian"`` (``(z, d) ->
    dr/dz``, dense, m x nz) or ``"hessian"`` (``(z, d, lam) -> d2(lam'r)/dz2``, dense, nz x nz; for the
    Gauss-Newton Hessian :math:`2\,\lambda\, J_e^\top J_e` of a residual element); ``recipe`` is the
    Hessian's, ``"exact"`` or ``"gauss-newton"`` (empty for the other kinds).  A derivative kernel's SX
    function is derived on first use of :attr:`function` (``ca.hessian`` costs 0.05 s per Hot Rod NLP),
    so a kernel found compiled in the cache (:mod:`hotrod_nlp.ident.kernels`) is never derived.
    """

    def __init__(self, element: Element, kind: str, derive, recipe: str = ""):
        self.element, self.kind, self.recipe = element, kind, recipe
        self._derive, self._function = derive, None

    @property
    def function(self) -> ca.Function:
        """The SX function (derived on first use)."""
        if self._function is None:
            self._function = self._derive()
        return self._function

    @property
    def instances(self) -> int:
        return self.element.instances

    def sizes(self) -> tuple:
        """``(input lengths, output shape)`` of :attr:`function`, known without deriving it."""
        e = self.element
        nz, nd, m = e.size_var, e.function.size1_in(1), e.size_out
        if self.kind == "value":
            return (nz, nd), (m, 1)
        if self.kind == "jacobian":
            return (nz, nd), (m, nz)
        return (nz, nd, m), (nz, nz)


#: Most derived kernels kept (:func:`_derived`): the NLPs of one pipeline run share at most a few
#: dozen element functions (the steady and free fits share every interval kernel).
DERIVED_KERNELS_KEPT = 128

# (kind, id(function), id(residual)) -> (function, residual, derived kernel), least recently used first.
# The functions are held, so their ids stay theirs while the entry lives.
_DERIVED: "OrderedDict[tuple, tuple]" = OrderedDict()


def _derived(kind: str, e: Element, derive) -> ca.Function:
    """``derive(e)``, once per element function: an NLP built from the same SX functions (the free fit
    after the steady one; transcription keeps its element functions per shape) derives each
    Jacobian and Hessian kernel once -- 0.07 s per Hot Rod NLP, mostly ``ca.hessian``."""
    key = (kind, id(e.function), id(e.residual))
    found = _DERIVED.get(key)
    if found is not None:
        _DERIVED.move_to_end(key)
        return found[2]
    kernel = derive(e)
    _DERIVED[key] = (e.function, e.residual, kernel)
    while len(_DERIVED) > DERIVED_KERNELS_KEPT:
        _DERIVED.popitem(last=False)
    return kernel


def _jacobian_kernel(e: Element) -> ca.Function:
    """``(z, d) -> dr/dz`` of element ``e``, dense (derived once per element function)."""
    return _derived("jacobian", e, _derive_jacobian)


def _hessian_kernel(e: Element, gauss_newton: bool) -> ca.Function:
    """``(z, d, lam) -> nabla^2_zz (lam' r)`` of element ``e``, dense; with ``gauss_newton`` the
    Gauss-Newton block of a residual element (zero for an element without a residual form).  Derived
    once per element function."""
    if gauss_newton:
        return _derived("gauss-newton", e, _derive_gauss_newton)
    return _derived("hessian", e, _derive_hessian)


def _derive_jacobian(e: Element) -> ca.Function:
    """``(z, d) -> dr/dz`` of element ``e``, dense."""
    zs = ca.SX.sym("z", e.size_var)
    ds = ca.SX.sym("d", e.function.size1_in(1))
    return ca.Function("element_jac", [zs, ds], [ca.densify(ca.jacobian(e.function(zs, ds), zs))])


def _derive_hessian(e: Element) -> ca.Function:
    """The exact Hessian kernel of ``e`` (:func:`_hessian_kernel`)."""
    return _derive_block(e, gauss_newton=False)


def _derive_gauss_newton(e: Element) -> ca.Function:
    """The Gauss-Newton Hessian kernel of ``e`` (:func:`_hessian_kernel`)."""
    return _derive_block(e, gauss_newton=True)


def _derive_block(e: Element, gauss_newton: bool) -> ca.Function:
    """``(z, d, lam) -> nabla^2_zz (lam' r)`` of element ``e``, dense, or its Gauss-Newton block."""
    nz = e.size_var
    zs = ca.SX.sym("z", nz)
    ds = ca.SX.sym("d", e.function.size1_in(1))
    ls = ca.SX.sym("lam", e.size_out)
    if gauss_newton and e.residual is not None:
        jac = ca.jacobian(e.residual(zs, ds), zs)
        block = 2 * ls[0] * ca.mtimes(jac.T, jac)
    elif gauss_newton:
        block = ca.SX(nz, nz)   # no residual form: a linear term (the load penalty)
    else:
        block = ca.hessian(ca.dot(ls, e.function(zs, ds)), zs)[0]
    return ca.Function("element_hess", [zs, ds, ls], [ca.densify(block)])


#: Decision variables from which an NLP's build hands the C heap's free memory back to the system
#: (:func:`release_free_memory`): about 8 000 samples at 16 per node for a two-state model; below it there
#: is little to hand back.
RELEASE_MIN_VARIABLES = 1_000


def _c_library():
    """The process's own C symbols, for glibc's ``malloc_trim`` (None where they cannot be loaded;
    numpy has imported ctypes already)."""
    try:
        return ctypes.CDLL(None)
    except OSError:
        return None


_LIBC = _c_library()


def release_free_memory() -> None:
    """Hand the C heap's free pages back to the system (glibc ``malloc_trim(0)``; nothing elsewhere).

    Building a large NLP frees as much as it keeps (index arithmetic, CasADi's temporaries), and
    glibc keeps freed pages mapped: measured at 500 000 samples, 226 MB of a 696 MB process after
    the Hessian's assembly, and the previous NLP's pages after the problem cache dropped it.  The
    solve's and the covariance's working memory then come on top of them, so releasing them
    lowers the process's peak by as much."""
    trim = getattr(_LIBC, "malloc_trim", None)
    if trim is not None:
        trim(0)


def _ints(values: np.ndarray) -> memoryview:
    """Integer indices as CasADi takes them without a Python list: a buffer of int64.

    ``.tolist()`` makes one Python int per entry (about 36 bytes each, against 8 here): at a million
    samples the lists of one NLP's index vectors alone were most of a gigabyte for a moment, and the
    freed ints left the heap fragmented.  CasADi reads the buffer as it reads a list (same result)."""
    return memoryview(np.ascontiguousarray(values, dtype=np.int64).ravel())


def _gather(vector: ca.MX, index: np.ndarray) -> ca.MX:
    """vector[index] as a (columns, instances) matrix: one column per instance."""
    if index.shape[1] == 0:
        return ca.MX(0, index.shape[0])
    return ca.reshape(vector[_ints(index.ravel())], index.shape[1], index.shape[0])


def _compressed_column(n_rows: int, n_cols: int, rows: np.ndarray, cols: np.ndarray) -> ca.Sparsity:
    """The sparsity of entries (rows, cols) that are in compressed-column order already (by column, then
    row, none repeated): its column pointers counted here, so CasADi neither sorts nor checks for
    duplicates (``Sparsity.triplet`` does both, on copies)."""
    colind = np.zeros(n_cols + 1, np.int64)
    np.cumsum(np.bincount(cols, minlength=n_cols), out=colind[1:])
    return ca.Sparsity(int(n_rows), int(n_cols), _ints(colind), _ints(rows))


def _take(block: ca.MX, index: np.ndarray) -> ca.MX:
    """``block``'s entries ``index`` (column-major) as a column (indexing a row vector gives a row)."""
    taken = block[_ints(index)]
    return taken if taken.size2() == 1 else taken.T


def _pick(blocks: list, positions: np.ndarray) -> ca.MX:
    """The entries ``positions`` of the blocks' entries one after the other (dense MX matrices, each
    read column-major),
    without concatenating the blocks: gathered from the largest block, the others' entries then
    assigned in place.  A concatenation is a copy of every block in the function's working memory
    (CasADi gives each node its own): for the residuals' Jacobian of the covariance, seven numbers
    per sample, a fifth of that function's memory."""
    if positions.size == 0:
        return ca.MX(0, 1)
    sizes = np.array([int(b.numel()) for b in blocks], np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)])
    owner = np.searchsorted(starts, positions, side="right") - 1
    local = positions - starts[owner]
    big = int(np.argmax(sizes))
    out = _take(blocks[big], np.where(owner == big, local, 0))
    for e, block in enumerate(blocks):
        chosen = np.flatnonzero(owner == e)
        if e != big and chosen.size:
            out[_ints(chosen)] = _take(block, local[chosen])
    return out


#: Most layers of gathers :func:`_sum_duplicates` adds before it leaves the remaining contributions to a
#: constant summing matrix.
MAX_SUM_LAYERS = 8


#: A layer past the first is added only while it reaches at least this share of the entries: the
#: parameters' entries (a few, one contribution per instance) go through the summing matrix instead
#: of a layer each.
LAYER_MIN_SHARE = 1 / 8


def _sum_duplicates(blocks: list, target: np.ndarray, position: np.ndarray, n_target: int) -> ca.MX:
    r"""The vector :math:`t` of ``n_target`` entries with :math:`t_u = \sum_{c:\ target_c = u} s_{position_c}`,
    every entry's contributions added in increasing ``position``, :math:`s` the entries of ``blocks``
    one after the other (dense MX matrices, each read column-major).

    Equivalent to the sparse product :math:`S s` with :math:`S_{u,p} = 1` at each contribution (the
    former summing matrix over every block entry, four words each, and a concatenation of every
    block in the function's working memory), built instead as *layers*: layer 0 is every entry's
    first contribution (:func:`_pick`, no concatenation), layer :math:`\ell` adds the
    :math:`\ell`-th contribution of the entries that have one, in place -- an entry touched by two
    or three element instances, a state's, costs a word or two per layer.  The contributions past
    the last layer (the parameters', one per instance) go through a summing matrix over those alone,
    accumulated onto the layers (``mac``, column by column).  The additions are made in the same
    order as by the product, so the sums are the same to the last bit.
    """
    if n_target == 0:
        return ca.MX(0, 1)
    order = np.lexsort((position, target))
    target, position = target[order], position[order]
    del order
    counts = np.bincount(target, minlength=n_target)
    first = np.zeros(n_target + 1, np.int64)
    np.cumsum(counts, out=first[1:])
    rank = np.arange(target.size) - first[target]   # the contribution's place among its entry's
    total = _pick(blocks, position[first[:-1]])      # every entry has a first contribution
    layer = 1
    while layer < MAX_SUM_LAYERS and np.count_nonzero(counts > layer) >= LAYER_MIN_SHARE * n_target:
        chosen = rank == layer
        entries = _ints(target[chosen])
        total[entries] = total[entries] + _pick(blocks, position[chosen])
        layer += 1
    rest = rank >= layer
    if np.any(rest):
        # one column per left-over contribution, in position order (mac adds column by column)
        r_target, r_position = target[rest], position[rest]
        by_position = np.argsort(r_position, kind="stable")
        r_target, r_position = r_target[by_position], r_position[by_position]
        summing = ca.DM(_compressed_column(n_target, r_target.size, r_target, np.arange(r_target.size)), 1.0)
        total = ca.mac(summing, _pick(blocks, r_position), total)
    return total


class BufferedFunction:
    """A CasADi function evaluated on numpy arrays in place, through its buffer interface
    (``Function.buffer``): the arrays are read and written where they are, without the conversion to
    and from ``DM`` element by element that a call makes (about 0.1 µs an entry: 0.09 s for one
    Jacobian map at 86 400 samples, against 0.003 s for its evaluation).  The same evaluation, so
    the same numbers.  One buffer per thread: a buffer holds one evaluation's memory, which two
    threads must not share (a Dask worker may run several loops at once)."""

    def __init__(self, function: ca.Function):
        self.function = function
        self._buffers: dict = {}

    def __call__(self, *inputs) -> tuple:
        """``(outputs, stats)``: every output's nonzeros, column-major, as a new flat array, and the
        evaluation's statistics; ``inputs`` are the inputs' nonzeros in the same order (anything
        ``numpy.asarray`` takes, flattened as given)."""
        f = self.function
        thread = threading.get_ident()
        if thread not in self._buffers:
            self._buffers[thread] = f.buffer()
        arguments, evaluate = self._buffers[thread]
        kept = [np.ascontiguousarray(np.asarray(x, dtype=float).ravel()) for x in inputs]   # alive while it runs
        for i, array in enumerate(kept):
            if array.size != f.nnz_in(i):
                raise ValueError(f"{f.name()} input {i}: {array.size} numbers for {f.nnz_in(i)} nonzeros")
            arguments.set_arg(i, memoryview(array))
        outputs = [np.empty(f.nnz_out(i)) for i in range(f.n_out())]
        for i, array in enumerate(outputs):
            arguments.set_res(i, memoryview(array))
        evaluate()
        return outputs, arguments.stats()


class SeparableNLP:
    r"""Objective and constraints as sums / stacks of elements, with assembled exact derivatives.

    Parameters
    ----------
    n_var, n_par : int
        Lengths of the decision vector ``w`` and the parameter vector ``P``.
    objective : list of Element
        Scalar elements whose values are summed.
    constraints : list of Element
        Elements whose values are stacked (element by element, instance by
        instance) into ``g``.
    hessian : {"exact", "gauss-newton"}
        The Hessian IPOPT is given: the exact Hessian of the Lagrangian, or the generalised
        Gauss-Newton matrix :math:`2 \sum_e E_e^\top J_e^\top J_e E_e` of the objective's residual
        elements, without the constraints' curvature (Bock 1983; positive semidefinite, and
        exact at a zero-residual optimum).
    extra_jacobians : sequence of Element, optional
        Elements outside the NLP whose Jacobian its owner evaluates with :meth:`jacobian_times` (the
        covariance's residuals): their Jacobian kernels are among :meth:`kernels`, so
        ``compile_kernels`` may compile them too.
    pairs : sequence of HessianPair, optional
        Objective and constraint elements whose Hessian blocks are one block computed from one
        evaluation (:class:`HessianPair`); exact Hessian only.
    compile_kernels : callable, optional
        ``[Kernel] -> [casadi.Function]``: given every kernel of the NLP (each element's values, its
        constraint Jacobian block and its Hessian block, as SX functions), the functions to evaluate
        them with, in the same order -- the kernel itself, or the same function compiled to C
        (:mod:`hotrod_nlp.ident.kernels`).  A compiled value kernel must carry its reverse derivative
        (the objective's gradient is CasADi's reverse mode through it).  Default: the SX functions.
    """

    def __init__(self, n_var: int, n_par: int, objective: list, constraints: list, hessian: str = "exact",
                 compile_kernels=None, pairs: tuple = (), extra_jacobians: tuple = ()):
        if hessian not in ("exact", "gauss-newton"):
            raise ValueError(f"unknown Hessian {hessian!r}")
        self.hessian = hessian
        # the Gauss-Newton Hessian has no constraint blocks to share a chain with
        self.pairs = tuple(pairs) if hessian == "exact" else ()
        self.extra_jacobians = tuple(extra_jacobians)
        for pair in self.pairs:
            pair.check()
        self.n_var, self.n_par = n_var, n_par
        self._large = n_var >= RELEASE_MIN_VARIABLES
        if self._large:
            release_free_memory()   # what an NLP dropped before this one left behind
        self.w = ca.MX.sym("w", n_var)
        self.P = ca.MX.sym("P", n_par)
        self.objective, self.constraints = objective, constraints
        self._gathered = {}
        self._kernels = {}
        self._numeric_maps = {}
        kernels = self.kernels()
        evaluated = compile_kernels(kernels) if compile_kernels is not None else [k.function for k in kernels]
        self._kernels = {(id(k.element), k.kind): f for k, f in zip(kernels, evaluated)}
        self.n_g = sum(e.instances * e.size_out for e in constraints)
        self.f = sum((ca.sum2(self.values(e)) for e in objective), ca.MX(0))
        self.g, jac = self.stack_and_jacobian(constraints, self.n_g)
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", self.n_g)
        hess = self._hessian(lam_f, lam_g)
        self.jac_g = ca.Function("sep_jac_g", [self.w, self.P], [self.g, jac], ["x", "p"], ["g", "jac_g_x"])
        self.hess_lag = ca.Function("sep_hess_lag", [self.w, self.P, lam_f, lam_g], [hess],
                                    ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])

    def kernels(self) -> list:
        """Every :class:`Kernel` of this NLP: each element's values, each constraint element's (and each
        extra element's) Jacobian block and the Hessian blocks -- each element's, or, for a
        :class:`HessianPair`, the pair's one block (in the order the NLP is assembled)."""
        out = [Kernel(e, "value", lambda e=e: e.function) for e in self.objective + self.constraints]
        out += [Kernel(e, "jacobian", lambda e=e: _jacobian_kernel(e))
                for e in self.constraints + list(self.extra_jacobians)]
        gauss_newton = self.hessian == "gauss-newton"
        out += [Kernel(e, "hessian", lambda e=e: _hessian_kernel(e, gauss_newton), self.hessian)
                for e in self._hessian_elements()]
        return out

    def _hessian_elements(self) -> list:
        """The elements whose Hessian blocks make the Hessian: the objective's and the constraints'
        (none with the Gauss-Newton Hessian) not in a pair, then each pair's."""
        paired = {id(e) for pair in self.pairs for e in (pair.objective, pair.constraint)}
        constraints = [] if self.hessian == "gauss-newton" else self.constraints
        return ([e for e in self.objective + constraints if id(e) not in paired]
                + [pair.element for pair in self.pairs])

    def _kernel(self, e: Element, kind: str) -> ca.Function:
        """The function that evaluates ``e``'s kernel ``kind``: this NLP's (perhaps compiled), or, for an
        element that is not part of it, the SX kernel derived here."""
        found = self._kernels.get((id(e), kind))
        if found is not None:
            return found
        if kind == "value":
            return e.function
        return _jacobian_kernel(e) if kind == "jacobian" else _hessian_kernel(e, self.hessian == "gauss-newton")

    def values(self, e: Element) -> ca.MX:
        """The element's values at every instance, one column per instance (MX in ``w`` and ``P``)."""
        return self._kernel(e, "value").map(e.instances)(*self._inputs(e))

    def _inputs(self, e: Element) -> tuple:
        """``(z, d)``: the element's variables and data at every instance, one column per instance.

        Gathered once per index array and shared by every expression of the NLP (the objective, the
        Jacobian, the Hessian, the covariance's Jacobians): each gather holds its index vector, one
        word per entry, and the data of the residual elements are about five per sample."""
        out = []
        for vector, index in ((self.w, e.var_index), (self.P, e.data_index)):
            key = (vector.name(), id(index))
            if key not in self._gathered:
                self._gathered[key] = (index, _gather(vector, index))   # the index kept: its id stays its own
            out.append(self._gathered[key][1])
        return tuple(out)

    def stack_and_jacobian(self, elements, n_rows):
        """Stacked values and their sparse Jacobian with respect to ``w`` (MX expressions)."""
        values, blocks = [], []
        for e in elements:
            z, d = self._inputs(e)
            values.append(ca.vec(self._kernel(e, "value").map(e.instances)(z, d)))
            # (m, nz*k), read column-major by linear indices: no vec() of it, whose column shape would
            # be another dense sparsity pattern (CasADi stores a row index per entry of each shape)
            blocks.append(self._kernel(e, "jacobian").map(e.instances)(z, d))
        if not elements:
            return ca.MX(0, 1), ca.MX(0, self.n_var)
        sp, positions = self._jacobian_layout(elements, n_rows)
        return ca.vertcat(*values), ca.MX(sp, _pick(blocks, positions))

    def _numeric(self, e: Element, kind: str, w, P) -> np.ndarray:
        """The kernel ``kind`` of ``e`` evaluated at every instance on numbers, as the column-major vec of
        its mapped output: its inputs gathered by numpy (one column per instance, as :func:`_gather`'s),
        its map built once per element and evaluated in place (:class:`BufferedFunction`)."""
        key = (id(e), kind)
        if key not in self._numeric_maps:
            self._numeric_maps[key] = (e, BufferedFunction(self._kernel(e, kind).map(e.instances)))   # e kept: its id stays its own
        mapped = self._numeric_maps[key][1]
        # the column-major vec of (inputs, instances) is the row-major one of the gathered (instances, inputs)
        return mapped(w[e.var_index], P[e.data_index])[0][0]

    def values_at(self, e: Element, w, P) -> np.ndarray:
        """:meth:`values` at ``w`` and ``P``, on numbers (no MX function built), as the column-major vec of
        its (outputs, instances) matrix: the same kernel on the same inputs, so the same numbers."""
        return self._numeric(e, "value", np.asarray(w, float).ravel(), np.asarray(P, float).ravel())

    def jacobian_times(self, elements, n_rows, w, P, V: np.ndarray) -> np.ndarray:
        r"""The dense product :math:`J V` of the elements' stacked Jacobian :math:`J` (that of
        :meth:`stack_and_jacobian`) at ``w`` and ``P`` with a dense ``V`` (``n_var`` rows), evaluated
        element instance by instance, with no sparse :math:`J` assembled and no MX function built
        (at 86 400 samples the covariance's residual Jacobian function cost 0.3 s to build for its
        one evaluation).

        The same numbers as CasADi's sparse product ``mtimes(J, DM(V))`` to the last bit: each entry
        :math:`\sum_c J_{rc} V_{cj}` is accumulated from zero over the row's nonzeros in increasing
        column :math:`c`, as ``casadi_mtimes`` does (its terms for the zero entries of a dense ``V``
        column add nothing), from the same kernel values.
        """
        w, P = np.asarray(w, float).ravel(), np.asarray(P, float).ravel()
        V = np.asarray(V, float)
        out = np.zeros((n_rows, V.shape[1]))
        row0 = 0
        for e in elements:
            m, nz, k = e.size_out, e.size_var, e.instances
            # the block's entry (instance i, local variable c, output r) at (i*nz + c)*m + r of its vec
            block = self._numeric(e, "jacobian", w, P).reshape(k, nz, m)
            order = np.argsort(e.var_index, axis=1, kind="stable")   # each instance's columns, increasing
            instances = np.arange(k)
            acc = np.zeros((k, m, V.shape[1]))
            for j in range(nz):
                c = order[:, j]
                acc += block[instances, c, :][:, :, None] * V[e.var_index[instances, c]][:, None, :]
            out[row0:row0 + k * m] = acc.reshape(k * m, V.shape[1])
            row0 += k * m
        return out

    def _jacobian_layout(self, elements, n_rows) -> tuple:
        """``(sparsity, positions)`` of the elements' stacked Jacobian: its nonzeros, in compressed-column
        order, are the entries ``positions`` of the elements' Jacobian blocks read one after the other
        (each column-major)."""
        rows, cols, positions = [], [], []
        row0 = pos0 = 0
        for e in elements:
            m, nz, k = e.size_out, e.size_var, e.instances
            # entry (instance i, local variable c, output r) sits at (i*nz + c)*m + r of the block's vec
            i, c, r = np.meshgrid(np.arange(k), np.arange(nz), np.arange(m), indexing="ij")
            rows.append((row0 + i * m + r).ravel())
            cols.append(e.var_index[i, c].ravel())
            positions.append(pos0 + ((i * nz + c) * m + r).ravel())
            row0 += k * m
            pos0 += k * m * nz
        rows, cols, positions = np.concatenate(rows), np.concatenate(cols), np.concatenate(positions)
        order = np.lexsort((rows, cols))  # compressed-column order of the nonzeros
        sp = _compressed_column(n_rows, self.n_var, rows[order], cols[order])
        return sp, positions[order]

    def _hessian(self, lam_f, lam_g):
        blocks, rows, cols, positions = [], [], [], []
        pos0 = 0
        # each constraint element's multipliers: its rows of g, element by element, instance by instance
        first_row, row = {}, 0
        for e in self.constraints:
            first_row[id(e)] = row
            row += e.instances * e.size_out

        def multipliers_of(e):
            start = first_row[id(e)]
            return ca.reshape(lam_g[start: start + e.size_out * e.instances], e.size_out, e.instances)

        pair_of = {id(pair.element): pair for pair in self.pairs}
        objective = {id(e) for e in self.objective}
        for e in self._hessian_elements():
            nz, k = e.size_var, e.instances
            hess_fn = self._kernel(e, "hessian")
            if id(e) in pair_of:
                # the pair's outputs are (the objective term, the constraint's rows): its multipliers too
                lam = ca.vertcat(ca.repmat(lam_f, 1, k), multipliers_of(pair_of[id(e)].constraint))
            elif id(e) in objective:
                lam = ca.repmat(lam_f, 1, k)
            else:
                lam = multipliers_of(e)
            z, d = self._inputs(e)
            blocks.append(hess_fn.map(k)(z, d, lam))  # (nz, nz*k), read column-major (as the Jacobian's)
            # entry (instance i, a, b) sits at (i*nz + b)*nz + a of that vec
            i, a, b = np.meshgrid(np.arange(k), np.arange(nz), np.arange(nz), indexing="ij")
            ga, gb = e.var_index[i, a].ravel(), e.var_index[i, b].ravel()
            keep = ga <= gb  # the upper triangle of the global Hessian
            rows.append(ga[keep])
            cols.append(gb[keep])
            positions.append(pos0 + ((i * nz + b) * nz + a).ravel()[keep])
            pos0 += k * nz * nz
        rows, cols, positions = np.concatenate(rows), np.concatenate(cols), np.concatenate(positions)
        # unique (row, col) in compressed-column order; entries shared between instances (the
        # parameters appear in every element) are summed (_sum_duplicates)
        key = cols.astype(np.int64) * self.n_var + rows
        del rows, cols
        unique, inverse = np.unique(key, return_inverse=True)
        del key
        u_cols, u_rows = np.divmod(unique, self.n_var)
        nonzeros = _sum_duplicates(blocks, inverse.ravel(), positions, int(unique.size))
        return ca.MX(_compressed_column(self.n_var, self.n_var, u_rows, u_cols), nonzeros)

    def solver(self, name="separable", options=None):
        """IPOPT on this NLP with the assembled Jacobian and Hessian."""
        opts = dict(options or {})
        # The objective gradient is left to CasADi: reverse mode through the mapped residuals is
        # cheap and needs no colouring.
        opts.update({"jac_g": self.jac_g, "hess_lag": self.hess_lag})
        if self._large:
            release_free_memory()   # the build's temporaries, before the solver's memory comes on top
        solver = ca.nlpsol(name, "ipopt", {"x": self.w, "p": self.P, "f": self.f, "g": self.g}, opts)
        if self._large:
            release_free_memory()
        return solver
