r"""What a cause is: the declaration the diagnosis, the report, the CLI and the batch iterate over.

A :class:`Cause` holds everything about one physical cause of model error:

- its id and the model that extends the SOPDT by its effect (states, parameters with units,
  bounds and scales, the right-hand side: a :class:`hotrod_nlp.ident.models.Model`);
- the effect parameter, its *null* value (the effect absent, so the extension starts at the
  baseline fit) and the trial magnitudes of the cheap ranking;
- its residual signature: the residual tests whose failure points to it;
- the text that explains it and the experiment that separates it from the others.

Reports and the CLI label a cause by its id.

Effects on the measured CV alone (``cv_transform``, e.g. backlash) are not written into a
right-hand side: the transform is applied exactly to the CV data and an outer bounded 1-D
search on the effect re-solves the SOPDT's cached NLP (see :func:`fit_cv_transform`).

The registry (:func:`register`, :func:`get`, :func:`cause_ids`) keeps the causes in the order
they were registered; that order is the order of ties in the ranking and of the CLI's list.
Adding a cause is one module that builds a :class:`Cause` and calls :func:`register` (see
``docs/architecture.md``); a test may register a toy cause for its duration with
:func:`registered`.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np
from hotrod_nlp.diagnosis.bounded import bounded_minimum
from hotrod_nlp.diagnosis.reuse import FitMemo, memo_fit
from hotrod_nlp.errors import OptionError
from hotrod_nlp.ident.integrate import simulate_output, substeps_for
from hotrod_nlp.ident.models import Model, Parameter
from hotrod_nlp.ident.shooting import fit
from hotrod_nlp.io import log_from_arrays

__all__ = ["Cause", "FitOptions", "register", "unregister", "registered", "get", "cause_ids", "effect_parameter",
           "MIN_LAG_FRACTION", "fit_cv_transform", "with_cv", "NO_OPTIONS"]

#: Smallest extra lag, as a fraction of the lag it follows (tau3 >= 0.1 tau2; tau1_cool >= 0.1 tau1):
#: a shorter lag is indistinguishable from dead time and makes the transcription's fixed-step RK4 stiff.
MIN_LAG_FRACTION = 0.1
#: Relative tolerance of the outer search on a CV-transform effect, as a fraction of the CV span.
CV_TRANSFORM_XATOL = 0.005
#: Upper end of the outer search on a CV-transform effect, as a fraction of the CV span.
CV_TRANSFORM_MAX_FRACTION = 0.25
#: Step of the profile-curvature standard error: this fraction of the estimate, at least ...
PROFILE_STEP_FRACTION = 0.05
#: ... this much (CV units).
PROFILE_STEP_MIN = 0.05


@dataclass(frozen=True, eq=False)
class FitOptions:
    """What every fit of one diagnosis shares besides the model: the initial state and the load.

    ``ic`` is passed to :func:`hotrod_nlp.ident.shooting.fit` when given (None: the fit's default).
    ``cv_offset`` (None, or one value per sample) is the baseline's unmeasured load at the plant
    input, moved earlier by the baseline's integer dead time so that, added to the CV, it reaches
    the process when the load does: every extension, every validation fold and the ranking then
    run with the same load (:func:`hotrod_nlp.diagnosis.diagnose.diagnose`, docs/diagnose.md).
    A ``cv_transform`` (a valve) acts on the CV alone; the load is added after it.
    ``memo`` (a :class:`~hotrod_nlp.diagnosis.reuse.FitMemo`, or None) keeps the diagnosis's solved
    problems: an outer search on a CV transform asks it before it solves one.
    """

    ic: str | None = None
    cv_offset: np.ndarray | None = None
    memo: FitMemo | None = None

    def kwargs(self) -> dict:
        """The keyword arguments of the fit."""
        return {} if self.ic is None else {"ic": self.ic}

    def plant_input(self, cv) -> np.ndarray:
        """The process input for the (transformed) CV ``cv``: the CV plus the load."""
        cv = np.asarray(cv, float)
        return cv if self.cv_offset is None else cv + self.cv_offset

    def log_for(self, log, cv=None):
        """``log`` (with ``cv`` instead of its own, when given) as the fits see it: the load added."""
        if cv is None and self.cv_offset is None:
            return log
        return with_cv(log, self.plant_input(log.cv if cv is None else cv))


#: No options: the fit's defaults, no load (the open-loop diagnosis, as before).
NO_OPTIONS = FitOptions()


def _null_start(cause: "Cause", baseline_params: dict, cv) -> dict:
    return {**baseline_params, cause.effect.name: cause.null_effect(baseline_params, cv)}


@dataclass(frozen=True, eq=False)
class Cause:
    """One cause of model error the diagnosis can name.

    Attributes
    ----------
    id : str
        The cause id (JSON ``cause``, ``--causes``).
    model : Model
        The extension: the SOPDT plus the effect (for a ``cv_transform`` cause, the SOPDT itself).
    effect : Parameter
        The effect's parameter; its name is the key of the effect in ``params`` and in the virtual
        plant's truth (``problems.plant``).
    null_effect : callable
        ``null_effect(baseline_params, cv) -> float``: the effect's start value, at (or next to) the
        SOPDT itself, so the extension's first iterate is the baseline fit.
    trials : callable
        ``trials(baseline_params, cv, duration) -> list``: physically plausible magnitudes for the
        linearised ranking.
    explanation : str
        One sentence on the physics, for texts.
    experiment : str
        The experiment that separates this cause from the others.
    signature : tuple of str
        Residual-test ids (:mod:`hotrod_nlp.diagnosis.residual_tests`) whose failure points here.
    start : callable, optional
        ``start(cause, baseline_params, cv) -> dict``: every start value of the extension's fit
        (default: the baseline's values and the null effect).
    cv_transform : callable, optional
        ``cv_transform(cv, effect) -> cv``: an effect on the measured CV alone, applied exactly to the
        data; the cause is then fitted by :func:`fit_cv_transform`.
    static_curve : bool
        A static gain curve: a single step shows one gain, so one step cannot tell it from the others.
    needs_reversals : bool
        Only CV reversals show the effect (a record without them cannot test it).
    mirror_invariant : bool
        The effect is a magnitude along the process gain, which keeps its value when the PV is
        mirrored (:mod:`hotrod_nlp.diagnosis.mirror`); otherwise it maps by its unit code.
    extra_effects : tuple of Parameter
        Further parameters of a ``cv_transform`` effect (stiction's slip jump): ``cv_transform(cv,
        effect, *extras)``; the ranking calls it with the effect alone (the extras at their defaults).
    fit_transform : callable, optional
        ``fit_transform(cause, log, start, weights, progress, stderr) -> (fit, params, stderr)``: the
        fit of a ``cv_transform`` with extra effects (default :func:`fit_cv_transform` on the effect).
    applies : callable, optional
        ``applies(log) -> bool``: the cause is considered on this record at all (default always), e.g.
        only a record with many reversals can show stiction's two parameters.
    """

    id: str
    model: Model
    effect: Parameter
    null_effect: Callable[[dict, np.ndarray], float]
    trials: Callable[[dict, np.ndarray, float], list]
    explanation: str
    experiment: str
    signature: tuple = ()
    start: Callable[["Cause", dict, np.ndarray], dict] = _null_start
    cv_transform: Callable[[np.ndarray, float], np.ndarray] | None = None
    static_curve: bool = False
    needs_reversals: bool = False
    mirror_invariant: bool = False
    extra_effects: tuple = ()
    fit_transform: Callable | None = None
    applies: Callable | None = None

    @property
    def effect_name(self) -> str:
        return self.effect.name

    # -- the cheap ranking ------------------------------------------------------------------------------
    def simulate(self, baseline_params: dict, effect: float, cv, h: float, options: "FitOptions" = None) -> np.ndarray:
        """PV of the extension at the baseline's parameters with the effect at ``effect`` (no fit)."""
        options = options or NO_OPTIONS
        if self.cv_transform is not None:
            # the effect acts on the CV data; the model (the SOPDT for backlash) runs on the transformed CV
            p, cv = dict(baseline_params), options.plant_input(self.cv_transform(cv, effect))
        else:
            p, cv = {**baseline_params, self.effect.name: effect}, options.plant_input(cv)
        return simulate_output(self.model, p, cv, h, substeps_for([p[k] for k in self.model.lag_names if k in p], h))

    # -- the full fit ---------------------------------------------------------------------------------
    def fit(self, log, baseline_params: dict, *, weights=None, progress=None, options: "FitOptions" = None):
        """Fit the extension on ``log`` started from the baseline; returns ``(fit_result, params, stderr)``."""
        options = options or NO_OPTIONS
        if self.fit_transform is not None:
            return self.fit_transform(self, log, baseline_params, weights, progress, stderr=weights is None,
                                      options=options)
        if self.cv_transform is not None:
            return fit_cv_transform(self, log, baseline_params, weights, progress, stderr=weights is None,
                                    options=options)
        r = fit(options.log_for(log), self.model, start=self.start(self, baseline_params, log.cv), weights=weights,
                progress=progress, **options.kwargs())
        return r, dict(r.params), dict(r.stderr)

    def refit(self, log, params: dict, *, weights, warm=None, options: "FitOptions" = None):
        """Re-solve the extension near a known solution ``params`` (a validation fold).

        A ``cv_transform`` effect is held at its value in ``params`` and the SOPDT refitted on the
        transformed CV: one NLP solve instead of a whole outer search (a documented shortcut: one of the
        parameters is not refitted per fold).
        """
        options = options or NO_OPTIONS
        warm_options = {"warm": warm, "search_delay": False} if warm is not None else {}
        if self.cv_transform is not None:
            shifted = options.log_for(log, self.transform_cv(log.cv, params))
            return fit(shifted, self.model, start=params, weights=weights, **warm_options, **options.kwargs())
        return fit(options.log_for(log), self.model, start=params, weights=weights, **warm_options,
                   **options.kwargs())

    def transform_cv(self, cv, params: dict) -> np.ndarray:
        """The transformed CV of a ``cv_transform`` cause at the effect (and extra effects) in ``params``."""
        extras = [params[p.name] for p in self.extra_effects]
        return self.cv_transform(np.asarray(cv, float), params[self.effect.name], *extras)

    def considered(self, log) -> bool:
        """Whether the diagnosis considers this cause on ``log`` (:attr:`applies`)."""
        return True if self.applies is None else bool(self.applies(log))

    @property
    def closed_loop_model(self) -> Model | None:
        """The model a closed-loop simulation can run, or None when the effect lives outside any
        right-hand side (a ``cv_transform`` acts on the CV the PLC writes, not on the model)."""
        return None if self.cv_transform is not None else self.model


def with_cv(log, cv):
    """``log`` with its CV replaced (same time, PV, names, units and source)."""
    return log_from_arrays(log.time, cv, log.pv, names=log.names, units=dict(log.units), source=log.source)


def fit_cv_transform(cause: Cause, log, start: dict, weights, progress, bounds=None, stderr=True,
                     options: FitOptions = None):
    """Outer bounded search on a CV-transform effect; each evaluation re-solves the cached SOPDT NLP.

    Returns ``(fit_result, params, stderr)`` with the effect in ``params`` and its standard error
    from the profile curvature, :math:`\\mathrm{var}(b) \\approx 2\\sigma^2 / (\\partial^2 \\mathrm{SSE} /
    \\partial b^2)` (Bates & Watts, *Nonlinear Regression Analysis*, 1988, sec. 6.1).
    """
    options = options or NO_OPTIONS
    cv = np.asarray(log.cv, float)
    span = float(np.ptp(cv)) or 1.0
    lo, hi = bounds if bounds else (0.0, CV_TRANSFORM_MAX_FRACTION * span)
    name = cause.effect.name
    cache: dict[float, object] = {}
    warm = {"params": dict(start), "fit": None}

    def evaluate(b):
        b = float(round(b, 6))
        if b not in cache:
            if progress:
                progress(f"fitting {cause.id}: {name} {b:.3g}")
            # each value re-solves the cached SOPDT NLP warm-started from the previous value's
            # solution (parameters, dead time and states), so a step costs a few IPOPT iterations
            # (an identical problem solved before -- the baseline at the lower bound, a width a previous
            # search at the same transform solved -- is taken from the diagnosis's memo, diagnosis.reuse)
            r = memo_fit(options.memo, options.log_for(log, cause.cv_transform(cv, b)), cause.model,
                         start=warm["params"], weights=weights, warm=warm["fit"], **options.kwargs())
            cache[b] = r
            if r.success:
                warm["params"], warm["fit"] = dict(r.params), r
        return cache[b].mse if cache[b].success else float("inf")

    best_x = bounded_minimum(evaluate, lo, hi, CV_TRANSFORM_XATOL * span)
    evaluate(float(round(best_x, 6)))
    evaluate(lo)
    best_b = min(cache, key=lambda b: (not cache[b].success, cache[b].mse))
    r = cache[best_b]
    se = float("nan")
    if stderr and r.success:
        delta = max(PROFILE_STEP_FRACTION * best_b, PROFILE_STEP_MIN)
        n_fit = int(np.sum(weights > 0)) if weights is not None else log.n
        sse = [evaluate(max(best_b + s * delta, 0.0)) * n_fit for s in (-1, 0, 1)]
        curvature = (sse[0] - 2 * sse[1] + sse[2]) / delta**2
        if curvature > 0 and best_b - delta >= 0:
            se = math.sqrt(2 * r.sigma**2 / curvature)
    return r, {**r.params, name: best_b}, {**r.stderr, name: se}


# ----------------------------------------------------------------------------------------- registry

_REGISTRY: dict[str, Cause] = {}


def register(cause: Cause) -> Cause:
    """Add ``cause`` to the registry (its id must be new); returns it."""
    if cause.id in _REGISTRY or cause.id == "none":
        raise ValueError(f"cause id {cause.id!r} is already taken")
    _REGISTRY[cause.id] = cause
    return cause


def unregister(cause_id: str) -> None:
    """Remove a cause from the registry (for tests that registered a toy cause)."""
    _REGISTRY.pop(cause_id, None)


@contextlib.contextmanager
def registered(cause: Cause) -> Iterator[Cause]:
    """``with registered(toy):`` -- the cause is known to every stage inside the block only."""
    register(cause)
    try:
        yield cause
    finally:
        unregister(cause.id)


def cause_ids() -> tuple[str, ...]:
    """Every registered cause id, in registration order (``"none"`` is the verdict, not a cause)."""
    return tuple(_REGISTRY)


def get(cause_id: str) -> Cause:
    """The registered :class:`Cause` of ``cause_id``."""
    try:
        return _REGISTRY[cause_id]
    except KeyError:
        raise OptionError(f"unknown cause {cause_id!r}; choose from {', '.join(_REGISTRY)}") from None


def effect_parameter(cause_id: str) -> str:
    """The name of the effect parameter of ``cause_id``."""
    return get(cause_id).effect.name
