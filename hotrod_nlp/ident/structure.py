r"""Choose the model structure (FOPDT, SOPDT, integrating, ...) by validation error.

The training MSE always falls as a model gains parameters, so it cannot choose between
structures.  :func:`select_structure` fits every candidate on the first part of the record
and scores it on the held-out rest:

* **split**: the first :data:`TRAIN_FRACTION` (70 %) of the samples train, the last 30 %
  validate (``holdout=`` changes it);
* **training**: ``fit(log[:split], model, **options)``, started from SRIVC on the training part
  (:func:`hotrod_nlp.ident.srivc.continuous_start`; the fit's own start for the models SRIVC
  does not cover, also computed from the training part), so no held-out sample reaches the
  estimate;
* **validation**: the trained model is simulated over the *whole* record from its own initial
  state (:meth:`~hotrod_nlp.ident.shooting.FitResult.simulate`).  On the training part this
  is the trained trajectory; on the held-out part it continues from the trained model's state at
  the split, driven by the logged CV only: a free-run prediction, never corrected by the
  held-out PV.  With an unmeasured load (``load=`` in the options) the candidate is fitted on the
  whole record with the held-out samples weighted 0 instead: the fit never sees them, its
  trajectory over them is the same free run from the state at the split, and its load stays at
  the last trained level (a load step on a held-out segment only adds to the penalty).  The validation MSE is the mean squared error of that prediction over the
  held-out samples:

  .. math::  J_v = \frac{1}{N - s} \sum_{k=s}^{N-1} \big(\mathrm{PV}_k - \hat y_k(\hat p_{train})\big)^2 .

* **choice**: the smallest :math:`J_v`; a model with more parameters must beat a simpler one by
  more than :data:`PARSIMONY_RTOL` (relative) to be chosen over it, so two structures that
  predict equally well give the simpler.  The choice and the runner-up are reported with
  their validation and training MSE.
* **integrating on the record's time scale**: a self-regulating fit whose slowest lag exceeds
  :data:`LAG_BEYOND_RECORD` times the record's duration is an integrator in disguise (over the
  record :math:`G/(\tau_1 s + 1) \approx (G/\tau_1)/s`, and only the ratio is determined).  Such a
  candidate is marked ``integrating_like`` and is not chosen over a successful integrating fit,
  whose parameters are the identifiable ones.

Candidates are the names of :data:`hotrod_nlp.ident.models.MODELS`; a name that is not
registered (the integrating model before it exists) is skipped and listed in ``skipped``.  A
candidate whose fit fails (a :class:`~hotrod_nlp.errors.HotrodError`, or IPOPT not converged)
is reported as failed and never chosen.

Reference: Ljung, *System Identification*, 2nd ed. (1999), sec. 16.4 (cross-validation: compare
model structures by their simulation error on fresh data) and sec. 16.5 (parsimony).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hotrod_nlp.errors import FitError, HotrodError, OptionError
from hotrod_nlp.ident import shooting, srivc
from hotrod_nlp.ident.fit_warnings import LAG_BEYOND_RECORD
from hotrod_nlp.ident.models import MODELS

__all__ = ["StructureCandidate", "StructureChoice", "select_structure", "DEFAULT_CANDIDATES", "TRAIN_FRACTION",
           "PARSIMONY_RTOL", "LAG_BEYOND_RECORD", "MOVE_TOLERANCE"]

#: The structures tried by default (``hotrod fit --model auto``).
DEFAULT_CANDIDATES = ("fopdt", "sopdt", "integrating")
#: Share of the record (from its start) the candidates are trained on; the rest validates.
TRAIN_FRACTION = 0.7
#: A model with more parameters is chosen over a simpler one only when its validation MSE is lower
#: by more than this share: a 2 % gain on a few hundred held-out samples is within the spread of
#: the noise's own sample variance (relative sd sqrt(2/N) = 8 % at N = 300).
PARSIMONY_RTOL = 0.02
#: A CV difference larger than this is a move (the training part needs one).
MOVE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class StructureCandidate:
    """One structure's fit on the training part and its score on the held-out part.

    Attributes
    ----------
    model : str
    n_parameters : int
        Estimated quantities: the parameters, the dead time, and the estimated initial states
        (every state with ``ic="free"``; the integrating model's PV level otherwise).
    train_mse : float
        The fit's MSE on the training part (NaN when the fit failed).
    validation_mse : float
        The free-run prediction's MSE on the held-out part (inf when the fit failed).
    success : bool
    error : str or None
        Why the fit failed.
    params : dict
        The trained parameters (empty when failed).
    integrating_like : bool
        A self-regulating fit whose slowest lag exceeds LAG_BEYOND_RECORD record durations.
    """

    model: str
    n_parameters: int
    train_mse: float
    validation_mse: float
    success: bool
    error: str | None
    params: dict
    integrating_like: bool = False

    def to_dict(self) -> dict:
        return {"model": self.model, "n_parameters": self.n_parameters, "train_mse": self.train_mse,
                "validation_mse": self.validation_mse, "success": self.success, "error": self.error,
                "integrating_like": self.integrating_like, "params": dict(self.params)}


@dataclass(frozen=True)
class StructureChoice:
    """Result of :func:`select_structure`.

    Attributes
    ----------
    chosen : StructureCandidate
    runner_up : StructureCandidate or None
        The next best by validation MSE among the fits that succeeded (None with one candidate).
    candidates : tuple of StructureCandidate
        In the order asked for.
    skipped : tuple of str
        Names asked for that no registered model has.
    split_index : int
        First held-out sample.
    split_time : float
        Its time (the log's time axis).
    n : int
    rule : str
        The rule in words (split, criterion, parsimony).
    """

    chosen: StructureCandidate
    runner_up: StructureCandidate | None
    candidates: tuple
    skipped: tuple
    split_index: int
    split_time: float
    n: int
    rule: str

    @property
    def model(self) -> str:
        """The chosen model's name."""
        return self.chosen.model

    def to_dict(self) -> dict:
        return {"chosen": self.chosen.model, "runner_up": None if self.runner_up is None else self.runner_up.model,
                "criterion": "validation_mse", "split_index": self.split_index, "split_time": self.split_time,
                "n": self.n, "train_samples": self.split_index, "validation_samples": self.n - self.split_index,
                "parsimony_rtol": PARSIMONY_RTOL, "rule": self.rule, "skipped": list(self.skipped),
                "candidates": [c.to_dict() for c in self.candidates]}

    def summary(self) -> str:
        lines = [f"model structure by validation error ({self.rule})",
                 f"  {'model':<12} {'params':>6} {'validation MSE':>15} {'training MSE':>13}"]
        for c in self.candidates:
            if c.success:
                note = "  (slowest lag beyond the record: integrating-like)" if c.integrating_like else ""
                lines.append(f"  {c.model:<12} {c.n_parameters:>6d} {c.validation_mse:>15.6g} {c.train_mse:>13.6g}"
                             + note)
            else:
                lines.append(f"  {c.model:<12} {c.n_parameters:>6d} {'failed':>15} {'':>13}  {c.error}")
        text = f"chosen: {self.chosen.model} (validation MSE {self.chosen.validation_mse:.6g}"
        if self.runner_up is not None:
            ratio = self.runner_up.validation_mse / self.chosen.validation_mse if self.chosen.validation_mse > 0 \
                else math.inf
            text += (f"); runner-up: {self.runner_up.model} (validation MSE {self.runner_up.validation_mse:.6g}, "
                     f"{ratio:.3g}x)")
        else:
            text += ")"
        lines.append(text)
        if self.skipped:
            lines.append(f"  not registered, skipped: {', '.join(self.skipped)}")
        return "\n".join(lines)


def _estimated(model, ic: str) -> int:
    """Estimated quantities of a fit: the parameters, the dead time, and the initial states that are
    estimated (all with ``ic="free"``; the integrating model's PV level with its steady-drift start)."""
    if ic == "free":
        return len(model.parameters) + 1 + len(model.states)
    return len(model.parameters) + 1 + (1 if getattr(model, "integrating", False) else 0)


def _load_segment(options):
    """SRIVC's load segment for the fit's ``load`` option: the same number, ``"auto"``, or None."""
    load = options.get("load")
    if load == "auto":
        return "auto"
    return float(load) if isinstance(load, (int, float)) and not isinstance(load, bool) else None


def _srivc_start(train, name, options, searches: dict) -> dict | None:
    """SRIVC's start for ``name`` on the training part (as :func:`hotrod_nlp.ident.srivc.continuous_start`);
    one SRIVC search per order serves every candidate of that order (SOPDT and SOPDT3 share the
    second-order search), kept in ``searches``."""
    order = srivc.SUPPORTED_MODELS[name]
    if order not in searches:
        searches[order] = srivc.srivc(train, order, load_segment=_load_segment(options),
                                      ic="free" if options.get("ic") == "free" else "steady")
    return srivc.start_values(searches[order], name)


def _candidate(log, split, name, fit, options, searches: dict) -> StructureCandidate:
    """Train ``name`` on ``log[:split]`` and score its free-run prediction on ``log[split:]``
    (``searches``: the SRIVC searches of the training part so far, by order)."""
    model = MODELS[name]
    count = _estimated(model, options.get("ic", "steady"))
    train = log.slice(0, split)
    with_load = options.get("load") is not None
    try:
        if "start" not in options and name in srivc.SUPPORTED_MODELS:
            # SRIVC on the training part: its output-error optimum starts the fit next to its own
            start = _srivc_start(train, name, options, searches)
            if start is not None:
                options = dict(options, start=start)
        if with_load:
            # the load's segments need the whole record: the held-out samples get weight 0, so the
            # fit never sees them and its load stays at its last trained level there (an increment
            # on a held-out segment only adds to the penalty)
            weights = np.zeros(log.n)
            weights[:split] = 1.0
            trained = fit(log, model, weights=weights, **options)
        else:
            trained = fit(train, model, **options)
    except HotrodError as exc:
        return StructureCandidate(name, count, math.nan, math.inf, False, str(exc), {})
    if not trained.success:
        return StructureCandidate(name, count, math.nan, math.inf, False,
                                  f"the fit did not converge ({trained.solver.status})", dict(trained.params))
    if with_load:
        predicted = np.asarray(trained.fitted, dtype=float)
    else:
        predicted = trained.simulate(np.asarray(log.cv, dtype=float), x0=trained.x0)
    err = np.asarray(log.pv, dtype=float)[split:] - predicted[split:]
    mse = float(np.mean(err * err))
    if not math.isfinite(mse):
        return StructureCandidate(name, count, float(trained.mse), math.inf, False,
                                  "the trained model's prediction of the held-out part is not finite",
                                  dict(trained.params))
    duration = float(log.n * log.sample_period)
    lags = [float(trained.params[k]) for k in model.lag_names]
    like = not getattr(model, "integrating", False) and bool(lags) and max(lags) > LAG_BEYOND_RECORD * duration
    # the initial condition the fit used (ic="auto" decides inside the fit)
    count = _estimated(model, getattr(trained, "ic", options.get("ic", "steady")))
    return StructureCandidate(name, count, float(trained.mse), mse, True, None, dict(trained.params), like)


def _choose(ok: list) -> tuple:
    """``(chosen, runner_up)``: the smallest validation MSE; a model with more parameters replaces a
    simpler one only when better by more than PARSIMONY_RTOL; an integrating-like self-regulating
    fit is not chosen when an integrating fit succeeded."""
    ranked = sorted(ok, key=lambda c: c.validation_mse)
    if any(getattr(MODELS[c.model], "integrating", False) for c in ok):
        eligible = [c for c in ranked if not c.integrating_like]
    else:
        eligible = ranked
    chosen = eligible[0]
    for c in sorted(eligible, key=lambda c: (c.n_parameters, c.validation_mse)):
        if c.n_parameters < chosen.n_parameters and c.validation_mse <= chosen.validation_mse * (1 + PARSIMONY_RTOL):
            chosen = c
            break
    rest = [c for c in ranked if c is not chosen]
    return chosen, (rest[0] if rest else None)


def select_structure(log, models=DEFAULT_CANDIDATES, *, fit=shooting.fit, holdout: float = 1 - TRAIN_FRACTION,
                     progress=None, **options) -> StructureChoice:
    """Fit each candidate structure on the start of the record and choose by held-out error.

    Parameters
    ----------
    log : Log
    models : sequence of str
        Candidate names (:data:`DEFAULT_CANDIDATES`); names not in ``MODELS`` are skipped.
    fit : callable
        ``fit(log, model, **options) -> FitResult`` (default :func:`hotrod_nlp.ident.shooting.fit`).
    holdout : float
        Share of the record held out at its end, in (0, 0.5].
    progress : callable, optional
        ``progress(text)`` before each candidate.
    **options
        Passed to ``fit`` (``ic=``, ``hold=``, ...).

    Returns
    -------
    StructureChoice

    Raises
    ------
    OptionError
        ``holdout`` out of range, or no candidate name is registered.
    FitError
        The training part holds no CV move, or every candidate's fit failed.
    """
    if not 0.0 < holdout <= 0.5:
        raise OptionError(f"holdout {holdout!r}: the held-out share must be in (0, 0.5]")
    names = [str(m) for m in models]
    known = [m for m in names if m in MODELS]
    skipped = tuple(m for m in names if m not in MODELS)
    if not known:
        raise OptionError(f"no candidate model is registered ({', '.join(names)}); choose from {', '.join(MODELS)}")
    n = log.n
    split = int(round(n * (1.0 - holdout)))
    cv = np.asarray(log.cv, dtype=float)
    if not np.any(np.abs(np.diff(cv[:split])) > MOVE_TOLERANCE):
        raise FitError(f"{getattr(log, 'source', None) or 'log'}: the first {1 - holdout:.0%} of the record holds "
                       "no CV move, so no structure can be trained on it (fix: a record with CV moves early on, "
                       "or choose the model with --model)")
    candidates, searches = [], {}
    for name in known:
        if progress:
            progress(f"structure: fitting {name} on the first {split} of {n} samples")
        candidates.append(_candidate(log, split, name, fit, options, searches))
    ok = [c for c in candidates if c.success]
    if not ok:
        raise FitError("no candidate structure could be fitted: "
                       + "; ".join(f"{c.model}: {c.error}" for c in candidates))
    chosen, runner_up = _choose(ok)
    rule = (f"trained on the first {split} of {n} samples, validated on the last {n - split} "
            f"({holdout:.0%}) by free-run prediction from the trained state; smallest validation MSE, "
            f"a model with more parameters must be better by more than {PARSIMONY_RTOL:.0%}")
    return StructureChoice(chosen=chosen, runner_up=runner_up, candidates=tuple(candidates), skipped=skipped,
                           split_index=split, split_time=float(np.asarray(log.time)[split]), n=n, rule=rule)
