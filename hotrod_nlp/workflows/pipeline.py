"""The whole pipeline on one log: checks, the seed worksheet method, the automated ARX search,
the multiple-shooting fit, the diagnosis and the PID tuning.

Used by ``hotrod demo``, ``hotrod report`` and ``hotrod batch``.  A stage that cannot run on
this log (e.g. the worksheet's fixed T = 19, d = 12 on a record too short for them) is
recorded in ``Analysis.errors`` with its one-line reason, and the later stages still run
when they can; a failed fit is kept, marked unsuccessful, and nothing is tuned on it.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field

__all__ = ["Analysis", "analyse"]


@dataclass(frozen=True, eq=False)
class Analysis:
    """What the pipeline found on one log; ``None`` for a stage that did not run."""

    log: object
    checks: tuple = ()
    seed: object = None          # arx.WorksheetResult
    arx: object = None           # arx.ArxSearch
    fit: object = None           # shooting.FitResult
    diagnosis: object = None     # diagnose.Diagnosis
    tuning: object = None        # tune.TuneResult
    plc: dict | None = None      # plc.plc_settings(...)
    setpoint: tuple | None = None  # (start_pv, setpoint) of the tuning scenario
    extended_loop: object = None  # closed_loop.ClosedLoopResult: the tuned PID on the named extension
    errors: dict = field(default_factory=dict)   # stage -> one-line reason
    seconds: dict = field(default_factory=dict)  # stage -> wall seconds

    def summary(self) -> str:
        parts = [f"log {self.log.source}: {self.log.n} samples at {self.log.sample_period:g} s"]
        for stage in ("seed", "arx", "fit", "diagnosis", "tuning"):
            value = getattr(self, stage)
            if value is not None and hasattr(value, "summary"):
                parts.append(value.summary())
            if stage in self.errors:
                parts.append(f"{stage}: not run ({self.errors[stage]})")
        return "\n\n".join(parts)


def analyse(log, *, model=None, seed=True, diagnose=True, tune=True, setpoint=None, start_pv=None,
            cv_limits=(0.0, 100.0), update=1.0, max_fits=None, progress=None) -> Analysis:
    """Run every stage on ``log`` (see the module docstring for how failures are kept).

    ``max_fits`` limits how many ranked candidate extensions the diagnosis fits fully
    (default: the diagnosis module's own default).
    """
    from hotrod_nlp.errors import HotrodError
    from hotrod_nlp.ident.models import SOPDT

    model = SOPDT if model is None else model
    say = progress or (lambda message: None)
    out: dict = {"errors": {}, "seconds": {}}

    def stage(name, func):
        t0 = _time.perf_counter()
        try:
            return func()
        except HotrodError as exc:
            out["errors"][name] = str(exc)
            return None
        finally:
            out["seconds"][name] = _time.perf_counter() - t0

    from hotrod_nlp.ident import arx
    from hotrod_nlp.diagnosis import checks
    from hotrod_nlp.ident import shooting

    out["checks"] = stage("checks", lambda: tuple(checks.check_log(log))) or ()
    if seed:
        say("seed worksheet method (T = 19, d = 12)")
        out["seed"] = stage("seed", lambda: arx.seed_worksheet(log))
    say("ARX: searching T and d")
    out["arx"] = stage("arx", lambda: arx.search_arx(log))
    start = None
    if out["arx"] is not None:
        start = out["arx"].best.continuous_start()
    say(f"multiple-shooting fit of {model.name}")
    fit = out["fit"] = stage("fit", lambda: shooting.fit(log, model, start=start, progress=say))
    if fit is not None and not fit.success:
        out["errors"]["fit"] = f"the {model.name} fit did not converge ({fit.solver.status})"
    fit_ok = fit is not None and fit.success
    if diagnose and fit_ok:
        from hotrod_nlp.diagnosis import diagnose as diagnose_mod

        say("diagnosis: residual tests and candidate extensions")
        limit = {} if max_fits is None else {"max_fits": int(max_fits)}
        out["diagnosis"] = stage("diagnosis", lambda: diagnose_mod.diagnose(log, baseline=fit, progress=say, **limit))
    if tune and fit_ok:
        from hotrod_nlp.tuning.plc import plc_settings
        from hotrod_nlp.tuning.tune import default_targets, tune_lambda

        start_default, target_default = default_targets(log)
        sp0 = start_default if start_pv is None else start_pv
        sp1 = target_default if setpoint is None else setpoint
        out["setpoint"] = (sp0, sp1)
        say(f"tuning lambda for the setpoint step {sp0:g} -> {sp1:g}")
        tuning = out["tuning"] = stage("tuning", lambda: tune_lambda(
            model, fit.params, setpoint=sp1, start_pv=sp0, cv_limits=cv_limits, update=update))
        if tuning is not None:
            pid = tuning.pid
            out["plc"] = plc_settings(pid.kc, pid.ti_min, pid.td_min, update, cv_span=cv_limits[1] - cv_limits[0])
            diagnosis = out.get("diagnosis")
            if diagnosis is not None and diagnosis.cause not in ("none", "backlash"):
                # The PID is tuned on the SOPDT; the named extension is the better model of the
                # plant, so the same settings are also simulated on it (same scenario).
                say(f"checking the tuned PID on the {diagnosis.cause} model")
                out["extended_loop"] = stage("extended_loop", lambda: _loop_on_extension(
                    diagnosis, pid, sp0, sp1, update, cv_limits))
    return Analysis(log=log, **out)


def _loop_on_extension(diagnosis, pid, start_pv, setpoint, update, cv_limits):
    """Setpoint step of the tuned PID on the diagnosis' named extension (times in seconds)."""
    from hotrod_nlp.tuning.closed_loop import PID, compile_plant, setpoint_step
    from hotrod_nlp.diagnosis.extensions import EXTENSIONS

    plant = compile_plant(EXTENSIONS[diagnosis.cause], diagnosis.candidate(diagnosis.cause).params)
    controller = PID(kc=pid.kc, ti=pid.ti_min * 60.0, td=pid.td_min * 60.0, update=update, cv_limits=tuple(cv_limits))
    return setpoint_step(plant, controller, setpoint, start_pv=start_pv)
