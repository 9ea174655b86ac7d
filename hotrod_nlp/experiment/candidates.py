r"""The competing explanations an experiment must tell apart, each with the parameters it predicts with.

From a :class:`~hotrod_nlp.diagnosis.diagnose.Diagnosis` (:func:`experiment_candidates`):

- the diagnosis' winner (the named cause, or the best candidate when it named ``none``);
- the causes it cannot tell apart (``indistinguishable``);
- on a record with a single CV move, every static-curve cause it fitted (``Cause.static_curve``: one
  step shows one steady-state gain, so a loss, an actuator curve and a saturation all fit it);
- the baseline SOPDT, named ``none`` (the verdict "no cause").

``names`` overrides the list.  Each candidate predicts with its parameters fitted by the diagnosis
(``source`` ``"diagnosis"``), else fitted on the log here through its cause declaration (``"fit"``).
A candidate whose fit improves the baseline's MSE by less than :data:`NULL_IMPROVEMENT` sits at its
null effect: it *is* the SOPDT on this record, and no experiment separates a model from itself.  It is
then designed against at a **hypothesised** magnitude (``"hypothesis"``): the median (in distance from
the null) of the cause's own trial magnitudes of the ranking (``Cause.trials``), the other parameters
re-fitted on the log with the effect held there (Levenberg-Marquardt on the project's simulator), so
the hypothesis still explains the record it came from.

A cause whose effect acts on the CV data (``cv_transform``: backlash, stiction) has no model a
prediction can run (``Cause.closed_loop_model`` is None) and is refused when named, left out when not.

Everything runs in the diagnosis' gain-aligned frame (:mod:`hotrod_nlp.diagnosis.mirror`): a process
with a negative gain is predicted on the negated PV, so a loss keeps opposing the excursion the CV
drives; ``params`` are reported in the log's own frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hotrod_nlp.diagnosis.causes import cause_ids, get
from hotrod_nlp.diagnosis.mirror import gain_sign, mirror_log, mirror_params
from hotrod_nlp.errors import FitError, OptionError
from hotrod_nlp.experiment.criterion import BASELINE
from hotrod_nlp.ident.integrate import simulate_output, substeps_for
from hotrod_nlp.ident.models import DEAD_TIME, SOPDT, Model

__all__ = ["Candidate", "experiment_candidates", "parse_candidates", "NULL_IMPROVEMENT", "MOVE_TOLERANCE"]

#: A candidate whose MSE is above (1 - this) x the baseline's explains nothing the SOPDT does not.
NULL_IMPROVEMENT = 0.01
#: A CV difference larger than this is a move (as the diagnosis counts them).
MOVE_TOLERANCE = 1e-9
#: Evaluations of the hypothesis' re-fit on the log (Levenberg-Marquardt, a few parameters).
HYPOTHESIS_MAX_NFEV = 200


@dataclass(frozen=True, eq=False)
class Candidate:
    """One explanation: a cause id (or ``none``), its model, its parameters and where they came from.

    ``params`` are in the log's frame (JSON); ``work_params`` in the gain-aligned frame the
    predictions run in (the same dict for a positive gain).
    """

    name: str
    model: Model
    params: dict
    source: str
    work_params: dict = field(repr=False, default_factory=dict)

    def to_dict(self) -> dict:
        return {"name": self.name, "model": self.model.name, "source": self.source, "params": dict(self.params)}


def parse_candidates(text: str | None):
    """``"a,b,c"`` -> ``("a", "b", "c")`` (None stays None); ids checked against the registry and ``none``."""
    if text is None:
        return None
    names = tuple(dict.fromkeys(w.strip() for w in str(text).split(",") if w.strip()))
    known = cause_ids() + (BASELINE,)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise OptionError(f"--candidates: unknown cause id(s) {', '.join(unknown)}; choose from {', '.join(known)}")
    if len(names) < 2:
        raise OptionError("--candidates: name at least two explanations to tell apart (e.g. extra_lag,ambient_drift)")
    _refuse_unpredictable(names)
    return names


def _refuse_unpredictable(names) -> None:
    """OptionError when a named cause acts on the CV data itself (no model a prediction can run)."""
    refused = [n for n in names if n != BASELINE and get(n).closed_loop_model is None]
    if refused:
        raise OptionError(f"--candidates: {', '.join(refused)} act(s) on the CV data itself and cannot be predicted "
                          "for a new schedule; choose causes with a model (e.g. extra_lag, ambient_drift, "
                          "nonlinear_loss)")


def _default_names(log, diagnosis) -> tuple:
    winner = diagnosis.cause if diagnosis.cause in cause_ids() else diagnosis.gain.get("of")
    names = ([winner] if winner else []) + list(diagnosis.indistinguishable)
    moves = int(np.count_nonzero(np.abs(np.diff(np.asarray(log.cv, float))) > MOVE_TOLERANCE))
    if moves <= 1:
        names += [c.cause for c in diagnosis.candidates if get(c.cause).static_curve and c.success]
    names = [n for n in dict.fromkeys(names) if get(n).closed_loop_model is not None]
    return tuple(names) + (BASELINE,)


def _invariant(name: str) -> tuple:
    cause = get(name)
    return (cause.effect_name,) if cause.mirror_invariant else ()


def experiment_candidates(log, diagnosis, names=None, progress=None) -> tuple[Candidate, ...]:
    """The candidates of the module docstring, in order (the baseline last when present)."""
    say = progress or (lambda msg: None)
    if names is None:
        names = _default_names(log, diagnosis)
    else:
        names = tuple(names)
        _refuse_unpredictable(names)
    if len(names) < 2:
        raise OptionError("the diagnosis left nothing to tell apart (one explanation); name them with --candidates")
    sign = gain_sign(diagnosis.baseline["params"])
    work_log = log if sign > 0 else mirror_log(log)
    base_params = dict(diagnosis.baseline["params"])
    work_base = base_params if sign > 0 else mirror_params(SOPDT, base_params)
    base_mse = float(diagnosis.baseline["mse"])
    out = []
    for name in names:
        if name == BASELINE:
            out.append(Candidate(BASELINE, SOPDT, base_params, "baseline", work_base))
            continue
        cause = get(name)
        fitted = diagnosis.candidate(name)
        if fitted is not None and fitted.success:
            params = dict(fitted.params)
            work = params if sign > 0 else mirror_params(cause.model, params, _invariant(name))
            mse, source = float(fitted.mse), "diagnosis"
        else:
            say(f"fitting {name} on the log (the diagnosis did not)")
            r, work, _ = cause.fit(work_log, work_base)
            if not r.success:
                raise FitError(f"{log.source}: the {name} fit did not converge; leave it out of --candidates")
            work, mse, source = dict(work), float(r.mse), "fit"
        if mse > (1.0 - NULL_IMPROVEMENT) * base_mse:
            say(f"{name} explains nothing here: designing against a hypothesised {cause.effect_name}")
            work = _hypothesis(work_log, cause, work)
            source = "hypothesis"
        params = work if sign > 0 else mirror_params(cause.model, work, _invariant(name))
        out.append(Candidate(name, cause.model, params, source, work))
    return tuple(out)


def _hypothesis(work_log, cause, params: dict) -> dict:
    """``params`` with the effect at the median trial magnitude, the rest re-fitted on ``work_log``."""
    cv = np.asarray(work_log.cv, float)
    duration = float(work_log.time[-1] - work_log.time[0])
    null = float(cause.null_effect(params, cv))
    trials = sorted(cause.trials(params, cv, duration), key=lambda v: abs(float(v) - null))
    effect = float(trials[len(trials) // 2])
    model, h = cause.model, float(work_log.sample_period)
    free = [p.name for p in model.parameters if p.name != cause.effect_name] + [DEAD_TIME]
    lower = [model.parameter(k).lower if k != DEAD_TIME else 0.0 for k in free]
    upper = [model.parameter(k).upper if k != DEAD_TIME else np.inf for k in free]
    x0 = np.clip([float(params[k]) for k in free], np.array(lower) + 1e-9, np.array(upper) - 1e-9)
    scale = np.maximum(np.abs(x0), 1e-3)

    def residual(x):
        p = {**params, **dict(zip(free, x)), cause.effect_name: effect}
        lags = [p[k] for k in model.lag_names]
        return simulate_output(model, p, cv, h, substeps_for(lags, h)) - np.asarray(work_log.pv, float)

    # lazy: scipy.optimize costs 0.6 s of start-up, and `hotrod diagnose` imports this module (through the
    # pipeline) without designing an experiment (docs/architecture.md, "Import rules")
    from scipy.optimize import least_squares
    sol = least_squares(residual, x0, x_scale=scale, bounds=(lower, upper), max_nfev=HYPOTHESIS_MAX_NFEV,
                        diff_step=1e-6)
    return {**params, **dict(zip(free, map(float, sol.x))), cause.effect_name: effect}
