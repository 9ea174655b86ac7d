"""The whole pipeline on one log: checks, the seed worksheet method, the automated ARX search,
the multiple-shooting fit, the diagnosis and the PID tuning.

Used by ``hotrod demo``, ``hotrod report`` and ``hotrod batch``.  A stage that cannot run on
this log (e.g. the worksheet's fixed T = 19, d = 12 on a record too short for them) is
recorded in ``Analysis.errors`` with its one-line reason, and the later stages still run
when they can; a failed fit is kept, marked unsuccessful, and nothing is tuned on it.

:meth:`Analysis.to_dict` is the analysis as JSON-ready values (numpy values still to be
converted by :func:`hotrod_nlp.io.to_jsonable`); its keys, in order:

=================  ==========================================================================
key                value
=================  ==========================================================================
``log``            the log's metadata (``TrendLog.to_dict``: source, n, sample_period, ...)
``checks``         the data checks, ``[{id, severity, text}]`` (docs/data.md)
``seed``           ``WorksheetResult.to_dict()`` (docs/arx.md), or None
``arx``            ``ArxSearch.to_dict()`` (``hotrod arx --auto --json``), or None
``fit``            ``FitResult.to_dict()`` (docs/fit.md), or None
``diagnosis``      ``Diagnosis.to_dict()`` (docs/diagnose.md), or None
``tuning``         ``TuneResult.to_dict()`` (docs/tune.md), or None
``plc``            the PLC settings of the tuned PID (``tuning.plc.plc_settings``), or None
``setpoint``       ``{start_pv, setpoint}`` of the tuning scenario, or None
``extended_loop``  ``ClosedLoopResult.to_dict()``: the tuned PID on the named extension, or None
``experiment``     ``ExperimentDesign.to_dict()`` (docs/experiment.md), only with ``experiment=True``
``errors``         stage -> one-line reason, for the stages that did not run or failed
``seconds``        stage -> wall seconds
=================  ==========================================================================

Failing soft (issue 11, item 9): a stage that raises anything else than a user error
(``MemoryError``, a numpy or CasADi error) is kept as ``errors[stage] = "failed: <Type>:
<message>"`` (:func:`hotrod_nlp.workflows.failsoft.failure_reason`) and listed in
:attr:`Analysis.failed`; the later stages run when they can.  Sizes that follow from fitted
values are bounded where they are made: a closed-loop run longer than
:data:`hotrod_nlp.tuning.closed_loop.MAX_UPDATES` PID updates is refused by the simulator in one
line (``errors["tuning"]``; a fitted lag of 4e11 s once asked numpy for 16.8 TiB), and the report's
figures are sized by the record, never by a fitted value.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field

from hotrod_nlp.diagnosis import checks as checks_mod
from hotrod_nlp.diagnosis import diagnose as diagnose_mod
from hotrod_nlp.diagnosis import causes
from hotrod_nlp.errors import HotrodError, OptionError
from hotrod_nlp.experiment.design import design_experiment
from hotrod_nlp.ident import arx_search, shooting
from hotrod_nlp.ident.models import SOPDT
from hotrod_nlp.io.units import SECONDS_PER_UNIT
from hotrod_nlp.tuning.closed_loop import PID, compile_plant, setpoint_step
from hotrod_nlp.tuning.plc import plc_settings, pv_span_from_data
from hotrod_nlp.workflows import worksheet
from hotrod_nlp.workflows.defaults import DEFAULT_IC, accepts
from hotrod_nlp.workflows.failsoft import failure_reason
from hotrod_nlp.workflows.tuning import TuningRequest, tune_loop, tuning_targets

__all__ = ["Analysis", "analyse", "STAGES", "error_check_reason", "accepts", "load_request", "DEFAULT_IC",
           "CLOSED_LOOP_LOAD"]

#: The stages whose results an :class:`Analysis` keeps, in the order they run.
STAGES = ("seed", "arx", "fit", "diagnosis", "tuning")


_SECONDS_PER_MINUTE = SECONDS_PER_UNIT["min"]  # the PID times are in minutes, the plant's in seconds

#: The unmeasured load of a record whose data checks find the loop closed (``closed_loop``): estimated
#: jointly with the process model, its segment length and penalty chosen by validation
#: (:mod:`hotrod_nlp.ident.load`), as ``hotrod diagnose`` does; an open-loop record gets none.
CLOSED_LOOP_LOAD = "auto"



def _to_dict_or_none(result):
    return None if result is None else result.to_dict()


@dataclass(frozen=True, eq=False)
class Analysis:
    """What the pipeline found on one log; ``None`` for a stage that did not run."""

    log: object
    checks: tuple = ()
    seed: object = None          # worksheet.WorksheetResult
    arx: object = None           # arx_search.ArxSearch
    fit: object = None           # shooting.FitResult
    diagnosis: object = None     # diagnose.Diagnosis
    tuning: object = None        # tune.TuneResult
    plc: dict | None = None      # plc.plc_settings(...)
    setpoint: tuple | None = None  # (start_pv, setpoint) of the tuning scenario
    extended_loop: object = None  # closed_loop.ClosedLoopResult: the tuned PID on the named extension
    experiment: object = None    # experiment.ExperimentDesign: what would tell the causes apart (analyse(experiment=True))
    errors: dict = field(default_factory=dict)   # stage -> one-line reason
    seconds: dict = field(default_factory=dict)  # stage -> wall seconds
    failed: dict = field(default_factory=dict)   # stage -> "failed: ..." (the errors that were not user errors)

    def to_dict(self) -> dict:
        """Every stage's ``to_dict()`` and the checks, setpoint, errors and seconds.

        Returns
        -------
        dict
            The keys of the module docstring's table, in that order; a stage that did not
            run is None.
        """
        return {
            "log": self.log.to_dict(),
            "checks": [c.to_dict() for c in self.checks],
            "seed": _to_dict_or_none(self.seed),
            "arx": _to_dict_or_none(self.arx),
            "fit": _to_dict_or_none(self.fit),
            "diagnosis": _to_dict_or_none(self.diagnosis),
            "tuning": _to_dict_or_none(self.tuning),
            "plc": self.plc,
            "setpoint": None if self.setpoint is None else {"start_pv": self.setpoint[0],
                                                            "setpoint": self.setpoint[1]},
            "extended_loop": _to_dict_or_none(self.extended_loop),
            "errors": dict(self.errors),
            "seconds": dict(self.seconds),
            **({} if self.experiment is None else {"experiment": self.experiment.to_dict()}),
        }

    def summary(self) -> str:
        """The log in one line, then each stage's own summary (or why it did not run)."""
        parts = [f"log {self.log.source}: {self.log.n} samples at {self.log.sample_period:g} s"]
        for stage in STAGES:
            value = getattr(self, stage)
            if value is not None and hasattr(value, "summary"):
                parts.append(value.summary())
            if stage in self.failed:
                parts.append(f"{stage}: {self.failed[stage]}")
            elif stage in self.errors:
                parts.append(f"{stage}: not run ({self.errors[stage]})")
        return "\n\n".join(parts)


def error_check_reason(found) -> str | None:
    """Why nothing may be fitted: the first data check of severity ``error`` in ``found``, in one line, or None.

    A frozen PV or a CV that never moves still gives a converged fit whose numbers describe no
    plant (issue 15), so the pipeline stops before the seed, the ARX search and the fit.
    """
    for check in found:
        if check.severity == "error":
            return f"data check {check.id} (error): {check.text}; nothing was fitted"
    return None


class _Stages:
    """Runs the stages one by one, keeping each one's wall time and, when it raises, its one-line reason."""

    def __init__(self):
        self.errors: dict = {}
        self.seconds: dict = {}
        self.failed: dict = {}

    def run(self, name, func, *, timed=True):
        """``func()``, or None when it raises.

        A :class:`HotrodError` (the stage does not apply to this log) keeps its own line in
        ``errors[name]``; any other :class:`Exception` (``MemoryError``, a numpy or solver error) is
        ``"failed: <Type>: <message>"`` in ``errors[name]`` and ``failed[name]``.  ``timed=False``
        leaves ``seconds`` alone (a step inside a stage that is timed already).
        """
        t0 = _time.perf_counter()
        try:
            return func()
        except HotrodError as exc:
            self.errors.setdefault(name, str(exc))
            return None
        except Exception as exc:  # noqa: BLE001 - fail soft: one stage's error must not lose the others
            reason = failure_reason(exc)
            self.errors.setdefault(name, reason)
            self.failed.setdefault(name, reason)
            return None
        finally:
            if timed:
                self.seconds[name] = _time.perf_counter() - t0

    def analysis(self, log, out) -> "Analysis":
        """The :class:`Analysis` of ``log`` with the stage results ``out`` and what went wrong."""
        return Analysis(log=log, errors=self.errors, seconds=self.seconds, failed=self.failed, **out)


def load_request(found_checks, load):
    """The ``load=`` of the pipeline's fit, or None for none.

    ``load="auto"``: :data:`CLOSED_LOOP_LOAD` when a ``closed_loop`` data check is in
    ``found_checks``, else None; a number: that segment length (s); None: none.  None also when
    the fit takes no ``load`` keyword.
    """
    if load is None or not accepts(shooting.fit, "load"):
        return None
    if isinstance(load, str):
        if load != "auto":
            raise OptionError(f"load must be 'auto', a segment length in seconds or None, not {load!r}")
        return CLOSED_LOOP_LOAD if any(c.id == "closed_loop" for c in found_checks) else None
    return float(load)


def analyse(log, *, model=None, seed=True, diagnose=True, tune=True, setpoint=None, start_pv=None,
            cv_limits=(0.0, 100.0), update=1.0, max_fits=None, progress=None, checks=None,
            ic=DEFAULT_IC, load="auto", pv_span=None, experiment=False) -> Analysis:
    """Run every stage on ``log`` (see the module docstring for how failures are kept).

    Parameters
    ----------
    log : hotrod_nlp.io.TrendLog
    model : hotrod_nlp.ident.models.Model, optional
        The model fitted and tuned on (default SOPDT).
    seed, diagnose, tune : bool
        Run the seed worksheet method, the diagnosis, the tuning.
    setpoint, start_pv : float, optional
        The tuning's setpoint step (default :func:`hotrod_nlp.tuning.scenario.default_targets`).
    cv_limits : (float, float)
        CV clamp of the tuning, %.
    update : float
        PID update period, s.
    max_fits : int, optional
        How many ranked candidate extensions the diagnosis fits fully (default: the
        diagnosis module's own default).
    progress : callable, optional
        Receives one line per stage.
    checks : tuple of Check, optional
        The data checks of ``log`` when the caller already ran them (default: run here).  When one
        has severity ``error`` (:func:`error_check_reason`) no stage runs: ``errors["fit"]`` says
        why, and the Analysis holds only the log and its checks.
    ic : str
        Initial state of the fit and of the diagnosis' fits (``--ic``: ``"steady"``, the default,
        ``"free"``, ``"rest"`` or another the fit accepts; :func:`hotrod_nlp.ident.shooting.fit`).
    load : "auto", float or None
        The unmeasured load of the fit (:func:`load_request`): ``"auto"`` (default) estimates it
        (:data:`CLOSED_LOOP_LOAD`) when the data checks find the loop closed; a number, always, on
        segments of that many seconds; None, never.  The diagnosis and the tuning then run on that
        fit, so a load step is reported as a load (``fit.load``), not as a process defect.
    pv_span : float, optional
        PV units per full scale of the PLC input, for the PLC settings (default
        :func:`hotrod_nlp.tuning.plc.pv_span_from_data` of the log: 500 for the Hot Rod).
    experiment : bool
        Design the experiment that would tell the diagnosis' causes apart
        (:func:`hotrod_nlp.experiment.design.design_experiment`, its defaults) when the diagnosis
        could not (it names none, or causes it cannot tell apart): ``Analysis.experiment``.  Off by
        default: the design costs about 20-40 s of CPU on the Hot Rod (docs/experiment.md).

    Returns
    -------
    Analysis
    """
    model = SOPDT if model is None else model
    say = progress or (lambda message: None)
    stages = _Stages()
    out: dict = {}
    out["checks"] = stages.run("checks", lambda: tuple(checks_mod.check_log(log) if checks is None else checks)) \
        or ()
    refused = error_check_reason(out["checks"])
    if refused:
        stages.errors["fit"] = refused
        return stages.analysis(log, out)
    if seed:
        say("seed worksheet method (T = 19, d = 12)")
        out["seed"] = stages.run("seed", lambda: worksheet.seed_worksheet(log))
    say("ARX: searching T and d")
    out["arx"] = stages.run("arx", lambda: arx_search.search_arx(log))
    start = None
    if out["arx"] is not None:
        start = stages.run("arx", lambda: out["arx"].best.continuous_start(), timed=False)
    say(f"multiple-shooting fit of {model.name}")
    fit_ic = {} if ic == DEFAULT_IC else {"ic": ic}  # the default call stays the one the Hot Rod's outputs came from
    segment = load_request(out["checks"], load)
    fit_load = {} if segment is None else {"load": segment}
    if fit_load:
        say("the loop is closed: the unmeasured load is estimated with the model")
    fit = out["fit"] = stages.run("fit", lambda: shooting.fit(log, model, start=start, progress=say, **fit_ic,
                                                              **fit_load))
    if fit is not None and not fit.success:
        stages.errors["fit"] = f"the {model.name} fit did not converge ({fit.solver.status})"
    fit_ok = fit is not None and fit.success
    if diagnose and fit_ok:
        say("diagnosis: residual tests and candidate extensions")
        extra = {} if max_fits is None else {"max_fits": int(max_fits)}
        if fit_ic and accepts(diagnose_mod.diagnose, "ic"):
            extra.update(fit_ic)
        out["diagnosis"] = stages.run("diagnosis", lambda: diagnose_mod.diagnose(log, baseline=fit, progress=say,
                                                                                 **extra))
    if tune and fit_ok:
        out.update(_tune(stages, log, model, fit, out.get("diagnosis"), setpoint=setpoint, start_pv=start_pv,
                         cv_limits=cv_limits, update=update, pv_span=pv_span, say=say))
    d = out.get("diagnosis")
    if experiment and d is not None and (d.cause == "none" or d.indistinguishable):
        say("designing the experiment that would tell the causes apart")
        out["experiment"] = stages.run("experiment", lambda: design_experiment(log, d, progress=say))
    return stages.analysis(log, out)


def _tune(stages, log, model, fit, diagnosis, *, setpoint, start_pv, cv_limits, update, pv_span, say) -> dict:
    """The tuning stage: ``setpoint``, ``tuning``, ``plc`` and ``extended_loop`` of the Analysis.

    The PID is tuned on the models the diagnosis trusts (:func:`hotrod_nlp.workflows.tuning.tune_loop`);
    a diagnosis of another model than the SOPDT it extends is not used."""
    out = {}
    request = TuningRequest(setpoint=setpoint, start_pv=start_pv, cv_limits=tuple(cv_limits), update=update)
    targets = stages.run("tuning", lambda: tuning_targets(log, request), timed=False)
    if targets is None:
        return out
    sp0, sp1 = out["setpoint"] = targets
    say(f"tuning the PID for the setpoint step {sp0:g} -> {sp1:g} on the credible models")
    trusted = diagnosis if model is SOPDT else None
    tuned = stages.run("tuning", lambda: tune_loop(log, fit, trusted, request))
    tuning = out["tuning"] = None if tuned is None else tuned.result
    if tuning is not None:
        pid = tuning.pid
        out["plc"] = stages.run("plc", lambda: plc_settings(
            pid.kc, pid.ti_min, pid.td_min, update, cv_span=cv_limits[1] - cv_limits[0],
            pv_span=pv_span_from_data(log.pv) if pv_span is None else float(pv_span), action=tuning.action,
            setpoint_weight=tuning.setpoint_weight), timed=False)
        # The tuned PID is re-simulated on the named cause's extension when it has a model a closed
        # loop can run (a CV-transform effect such as backlash has none: its loop is the tuning's own).
        if diagnosis is not None and diagnosis.cause != "none" \
                and causes.get(diagnosis.cause).closed_loop_model is not None:
            say(f"checking the tuned PID on the {diagnosis.cause} model")
            out["extended_loop"] = stages.run("extended_loop", lambda: _loop_on_extension(
                diagnosis, pid, sp0, sp1, update, cv_limits, tuning.setpoint_weight))
    return out


def _loop_on_extension(diagnosis, pid, start_pv, setpoint, update, cv_limits, setpoint_weight=1.0):
    """Setpoint step of the tuned PID on the diagnosis' named extension (times in seconds)."""
    plant = compile_plant(causes.get(diagnosis.cause).closed_loop_model, diagnosis.candidate(diagnosis.cause).params)
    controller = PID(kc=pid.kc, ti=pid.ti_min * _SECONDS_PER_MINUTE, td=pid.td_min * _SECONDS_PER_MINUTE,
                     update=update, cv_limits=tuple(cv_limits), setpoint_weight=setpoint_weight)
    return setpoint_step(plant, controller, setpoint, start_pv=start_pv)
