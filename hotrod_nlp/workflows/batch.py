"""Plant-wide batch: the whole pipeline on every loop of a manifest, serially or on Dask.

A *manifest* (CSV or TOML, :func:`read_manifest`) lists the loops: each names its
trend log (relative to the manifest), the columns and read options, and the
per-loop options of the pipeline (model, tuning setpoint, CV limits, PID update
time, diagnosis on/off).  :func:`run_batch` runs :func:`run_loop` -- load, checks,
seed, ARX search, multiple-shooting fit, diagnosis, tuning
(:func:`hotrod_nlp.workflows.pipeline.analyse`) -- on each loop and writes

- ``DIR/loops/<loop-id>.json``: one result document per loop (atomically, as soon
  as the loop finishes, so an interrupted batch keeps every finished loop);
- ``DIR/summary.csv``, ``DIR/summary.html`` and ``DIR/batch.json``: every loop
  ranked by what needs attention (:func:`attention`).

Resuming.  Each result stores ``input_hash`` = SHA-256 of the log file's bytes,
the loop's canonical options and the package version.  A rerun skips a loop whose
result file exists with the same hash (unless the result asks to be retried:
an internal error or a lost worker), so a killed batch resumes where it stopped,
and a changed log or option recomputes just that loop.

Execution.  ``workers=0`` runs the loops one after another in this process (the
reference path of the tests).  Otherwise the loops are Dask tasks on a
``LocalCluster`` of ``workers`` processes with one thread each, or on the running
scheduler at ``scheduler``.  Worker processes are long-lived, so the NLP cache of
:func:`hotrod_nlp.ident.shooting.get_problem` -- keyed by model and *number of samples*
-- builds each NLP once per worker and re-solves it for every further loop of the
same shape; loops of many different lengths pay one build per length per worker.
On a remote cluster the log paths must be readable by the workers (a shared file
system) and by this process (to hash them); results travel back to this process,
which writes every output file.

See ``docs/batch.md`` for the manifest format, the JSON keys and the ranking.
"""

from __future__ import annotations

import csv
import hashlib
import html
import io
import json
import math
import os
import re
import socket
import time as _time
import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path

from hotrod_nlp.errors import HotrodError, LogError, OptionError

__all__ = ["ManifestError", "LoopSpec", "read_manifest", "loop_hash", "run_loop", "attention", "run_batch",
           "BatchResult", "write_summary", "RESULT_FORMAT", "ATTENTION_LABELS", "SUMMARY_COLUMNS",
           "MANIFEST_KEYS"]

#: ``format`` of every loop result document (bumped when keys change meaning).
RESULT_FORMAT = "hotrod-batch-loop/1"

#: Attention level -> label; a loop's level is the highest that applies (see :func:`attention`).
ATTENTION_LABELS = {6: "failed", 5: "not identified", 4: "named cause", 3: "model error", 2: "saturation",
                    1: "data warning", 0: "ok"}

#: Columns of summary.csv, in order.
SUMMARY_COLUMNS = ("rank", "loop_id", "attention", "level", "reasons", "status", "cause", "mse", "noise_floor",
                   "mse_ratio", "gain", "tau1", "tau2", "dead_time", "ambient", "kc", "ti_min", "td_min",
                   "n", "sample_period", "seconds", "error", "log", "result")

#: Manifest keys -> kind.  Read options go to :func:`hotrod_nlp.io.read_log`.
MANIFEST_KEYS = {
    "id": "id", "log": "str", "time": "column", "cv": "column", "pv": "column",
    "model": "model", "setpoint": "float", "start_pv": "float", "cv_min": "float", "cv_max": "float",
    "update": "positive", "diagnose": "bool",
    "resample": "positive", "time_unit": "str", "decimal": "decimal", "delimiter": "str", "encoding": "str",
    "mask_bad_cells": "bool", "mask_sentinels": "bool", "max_gap": "positive", "split_gaps": "bool",
}
_READ_KEYS = ("time", "cv", "pv", "resample", "time_unit", "decimal", "delimiter", "encoding", "mask_bad_cells",
              "mask_sentinels", "max_gap", "split_gaps")
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")


class ManifestError(LogError):
    """A manifest that cannot be used: names the file, line, column (key) and the fix."""


# ----------------------------------------------------------------------------- manifest


@dataclass(frozen=True)
class LoopSpec:
    """One loop of a manifest.

    Attributes
    ----------
    id : str
        Unique loop id (letters, digits, ``._-``; the result file's name).
    log : str
        Absolute path of the trend log.
    read : dict
        Options for :func:`hotrod_nlp.io.read_log` (only those given).
    model : str
        Model name (``sopdt``, ``fopdt``, ``sopdt3``).
    setpoint, start_pv : float or None
        Tuning scenario (default: the pipeline's, from the log).
    cv_limits : tuple of float
        CV range for the checks and the tuning (default 0-100 %).
    update : float
        PID update time in seconds.
    diagnose : bool or None
        Run the diagnosis; None = the batch default.
    line : int or None
        Where the loop is defined in the manifest (for messages).
    """

    id: str
    log: str
    read: dict = field(default_factory=dict)
    model: str = "sopdt"
    setpoint: float | None = None
    start_pv: float | None = None
    cv_limits: tuple = (0.0, 100.0)
    update: float = 1.0
    diagnose: bool | None = None
    line: int | None = None

    def options(self) -> dict:
        """The canonical options that, with the log's bytes, determine the result (hashed)."""
        return {"read": {k: self.read[k] for k in sorted(self.read)}, "model": self.model,
                "setpoint": self.setpoint, "start_pv": self.start_pv, "cv_limits": list(self.cv_limits),
                "update": self.update, "diagnose": bool(self.diagnose)}

    def read_kwargs(self) -> dict:
        kw = {k: v for k, v in self.read.items() if k != "split_gaps"}
        if self.read.get("split_gaps"):
            kw["gap"] = "split"
        return kw


def _bool(text):
    if isinstance(text, bool):
        return text
    value = str(text).strip().lower()
    if value in ("1", "true", "yes", "y", "on"):
        return True
    if value in ("0", "false", "no", "n", "off"):
        return False
    raise ValueError("expected true or false")


def _convert(key, value):
    """A manifest value of ``key`` in its type (raises ValueError with the reason)."""
    kind = MANIFEST_KEYS[key]
    if kind == "bool":
        return _bool(value)
    if kind == "column":
        if isinstance(value, bool):
            raise ValueError("expected a column name or 0-based index")
        if isinstance(value, int):
            return value
        text = str(value).strip()
        return int(text) if re.fullmatch(r"\d+", text) else text
    if kind in ("float", "positive"):
        if isinstance(value, bool):
            raise ValueError("expected a number")
        number = float(value)
        if not math.isfinite(number):
            raise ValueError("expected a finite number")
        if kind == "positive" and number <= 0:
            raise ValueError("expected a number > 0")
        return number
    if kind == "model":
        from hotrod_nlp.ident.models import MODELS

        name = str(value).strip().lower()
        if name not in MODELS:
            raise ValueError(f"unknown model {value!r}, expected one of {', '.join(MODELS)}")
        return name
    if kind == "decimal":
        if str(value) not in (".", ","):
            raise ValueError("expected '.' or ','")
        return str(value)
    if kind == "id":
        text = str(value).strip()
        if not _ID.match(text):
            raise ValueError("a loop id is 1-100 letters, digits, '.', '_' or '-', starting with a letter or digit")
        return text
    if not isinstance(value, str):
        raise ValueError("expected text")
    return value


def _spec(entry: dict, base: Path, where, path) -> LoopSpec:
    """A LoopSpec from one manifest entry; ``where(key)`` -> (line, column) for messages."""
    values = {}
    for key, raw in entry.items():
        if key not in MANIFEST_KEYS:
            line, column = where(key)
            raise ManifestError(f"unknown key {key!r}", path=path, line=line, column=column,
                                fix=f"use one of: {', '.join(MANIFEST_KEYS)}")
        if raw is None or raw == "" or (isinstance(raw, str) and raw.strip() == "" and key != "delimiter"):
            continue
        try:
            values[key] = _convert(key, raw)
        except (TypeError, ValueError) as exc:
            line, column = where(key)
            raise ManifestError(f"bad value {raw!r}: {exc}", path=path, line=line, column=column,
                                fix=f"correct the {key} of this loop") from None
    if "log" not in values:
        line, column = where("log")
        raise ManifestError("no log given for this loop", path=path, line=line, column="log",
                            fix="give the path of the trend log, relative to the manifest")
    log = Path(values["log"]).expanduser()
    log = log if log.is_absolute() else base / log
    loop_id = values.get("id")
    if loop_id is None:
        loop_id = re.sub(r"[^A-Za-z0-9._-]", "_", Path(values["log"]).stem).lstrip("._-") or "loop"
    lo, hi = values.get("cv_min", 0.0), values.get("cv_max", 100.0)
    if not lo < hi:
        line, column = where("cv_max")
        raise ManifestError(f"cv_min {lo:g} is not below cv_max {hi:g}", path=path, line=line, column=column,
                            fix="give the CV range as cv_min < cv_max")
    return LoopSpec(id=loop_id, log=os.path.abspath(log), read={k: values[k] for k in _READ_KEYS if k in values},
                    model=values.get("model", "sopdt"), setpoint=values.get("setpoint"),
                    start_pv=values.get("start_pv"), cv_limits=(lo, hi), update=values.get("update", 1.0),
                    diagnose=values.get("diagnose"), line=where(None)[0])


def _csv_entries(text, path):
    lines = text.splitlines()
    numbered = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not numbered:
        raise ManifestError("the manifest lists no loops", path=path, fix="add a header line and one line per loop")
    delimiter = next((d for d in (",", ";", "\t") if d in numbered[0][1]), ",")
    rows = list(csv.reader([ln for _, ln in numbered], delimiter=delimiter))
    header = [h.strip().lower() for h in rows[0]]
    header_line = numbered[0][0]
    for j, name in enumerate(header):
        if name not in MANIFEST_KEYS:
            raise ManifestError(f"unknown column {rows[0][j]!r} in the header", path=path, line=header_line,
                                column=rows[0][j], fix=f"use columns from: {', '.join(MANIFEST_KEYS)}")
    if "log" not in header:
        raise ManifestError("the header has no 'log' column", path=path, line=header_line,
                            fix="name the trend log of each loop in a 'log' column")
    out = []
    for (number, _), row in zip(numbered[1:], rows[1:]):
        if len(row) > len(header):
            raise ManifestError(f"{len(row)} cells but the header has {len(header)}", path=path, line=number,
                                fix="remove the extra cells or quote a cell that contains the separator")
        entry = dict(zip(header, (c.strip() if c.strip() or h != "delimiter" else c for h, c in zip(header, row))))
        out.append((entry, (lambda key, n=number: (n, key))))
    if not out:
        raise ManifestError("the manifest has a header but no loops", path=path, line=header_line,
                            fix="add one line per loop")
    return out


def _toml_entries(text, path):
    import tomllib

    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+), column (\d+)", str(exc))
        raise ManifestError(f"not valid TOML: {str(exc).split(' (at')[0]}", path=path,
                            line=int(m.group(1)) if m else None, column=int(m.group(2)) if m else None,
                            fix="correct the TOML syntax") from None
    unknown = sorted(set(doc) - {"defaults", "loop"})
    if unknown:
        raise ManifestError(f"unknown table {unknown[0]!r}", path=path, column=unknown[0],
                            fix="use [defaults] and [[loop]] tables")
    defaults = doc.get("defaults", {})
    loops = doc.get("loop", [])
    if not isinstance(defaults, dict) or not isinstance(loops, list) or not all(isinstance(x, dict) for x in loops):
        raise ManifestError("[defaults] must be a table and loops [[loop]] tables", path=path,
                            fix="write each loop as a [[loop]] table")
    if not loops:
        raise ManifestError("the manifest lists no loops", path=path, fix="add one [[loop]] table per loop")
    heads = [i + 1 for i, ln in enumerate(text.splitlines()) if re.match(r"\s*\[\[\s*loop\s*\]\]", ln)]
    key_lines: list[dict] = []
    for k, start in enumerate(heads):
        stop = heads[k + 1] if k + 1 < len(heads) else len(text.splitlines()) + 1
        found = {}
        for number in range(start + 1, stop):
            m = re.match(r"\s*([A-Za-z0-9_\"'-]+)\s*=", text.splitlines()[number - 1])
            if m:
                found.setdefault(m.group(1).strip("\"'"), number)
        key_lines.append(found)
    if "id" in defaults:
        raise ManifestError("'id' cannot be a default", path=path, column="id", fix="give each loop its own id")
    out = []
    for k, loop in enumerate(loops):
        entry = {kk: vv for kk, vv in defaults.items() if kk != "cv_limits"}
        limits = loop.get("cv_limits", defaults.get("cv_limits"))
        start = heads[k] if k < len(heads) else None
        lines = key_lines[k] if k < len(key_lines) else {}
        if limits is not None:
            if not (isinstance(limits, list) and len(limits) == 2):
                raise ManifestError(f"cv_limits {limits!r} is not [low, high]", path=path,
                                    line=lines.get("cv_limits", start), column="cv_limits",
                                    fix="write cv_limits = [0, 100]")
            entry["cv_min"], entry["cv_max"] = limits
        entry.update({kk: vv for kk, vv in loop.items() if kk != "cv_limits"})
        out.append((entry, (lambda key, s=start, ln=lines: (ln.get(key, s), key))))
    return out


def read_manifest(path) -> tuple:
    """The loops of a CSV or TOML manifest, as a tuple of :class:`LoopSpec`.

    CSV: a header naming columns from :data:`MANIFEST_KEYS` (``log`` required),
    one loop per line, empty cells for defaults, ``#`` comment lines; the
    separator is ``,``, ``;`` or tab.  TOML (``.toml``): an optional
    ``[defaults]`` table and one ``[[loop]]`` table per loop with the same keys
    (plus ``cv_limits = [low, high]``).  Log paths are relative to the manifest;
    the id defaults to the log file's stem.

    Raises
    ------
    ManifestError
        Unreadable file, unknown key, bad value, duplicate id -- naming the line and key.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ManifestError(f"cannot read the manifest: {exc.strerror or exc}", path=path,
                            fix="give the path of an existing CSV or TOML manifest") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ManifestError(f"not UTF-8 text (byte {exc.start})", path=path, fix="save the manifest as UTF-8") from None
    base = path.resolve().parent
    entries = _toml_entries(text, path) if path.suffix.lower() == ".toml" else _csv_entries(text, path)
    specs, seen = [], {}
    for entry, where in entries:
        spec = _spec(entry, base, where, path)
        if spec.id in seen:
            raise ManifestError(f"loop id {spec.id!r} is used twice (first at line {seen[spec.id]})", path=path,
                                line=spec.line, column="id", fix="give every loop a unique id")
        seen[spec.id] = spec.line
        specs.append(spec)
    return tuple(specs)


# ----------------------------------------------------------------------------- one loop


def _file_sha256(path) -> str | None:
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                digest.update(chunk)
    except OSError:
        return None
    return digest.hexdigest()


def loop_hash(spec: LoopSpec, log_sha256: str | None = None) -> str:
    """SHA-256 of the log's content hash, the loop's canonical options and the package version.

    ``log_sha256`` defaults to hashing the file now (None when it cannot be read).
    """
    from hotrod_nlp import __version__

    if log_sha256 is None:
        log_sha256 = _file_sha256(spec.log)
    key = json.dumps({"log_sha256": log_sha256, "options": spec.options(), "version": __version__},
                     sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(key.encode()).hexdigest()


def _one_line(text) -> str:
    return " ".join(str(text).split())


def _noise_floor(log, fit, diagnosis):
    if diagnosis is not None and diagnosis.noise_floor.get("floor") is not None:
        return float(diagnosis.noise_floor["floor"])
    from hotrod_nlp.diagnosis.residuals import noise_floor

    return float(noise_floor(log.pv, fit.residuals)[0])


def _structure_factor():
    from hotrod_nlp.diagnosis.residuals import STRUCTURE_FACTOR

    return float(STRUCTURE_FACTOR)


def _base_document(spec: LoopSpec, run_id, log_sha256):
    from hotrod_nlp import __version__

    return {"format": RESULT_FORMAT, "loop_id": spec.id, "status": "failed", "error": None, "error_stage": None,
            "retry": False, "input_hash": loop_hash(spec, log_sha256), "log_sha256": log_sha256,
            "log_path": spec.log, "options": spec.options(), "run_id": run_id, "hotrod_version": __version__,
            "worker": f"{socket.gethostname()}:{os.getpid()}", "finished_at": None, "seconds": None,
            "cpu_seconds": None,
            "nlp_built": 0, "log": None, "checks": [], "stage_errors": {}, "stage_seconds": {}, "seed": None,
            "arx": None, "fit": None, "diagnosis": None, "tuning": None, "plc": None, "setpoint": None,
            "noise_floor": None, "mse_ratio": None, "attention": None}


def _finish(doc, t0, cpu0=None):
    doc["seconds"] = _time.perf_counter() - t0
    doc["cpu_seconds"] = None if cpu0 is None else _time.process_time() - cpu0
    doc["finished_at"] = _time.strftime("%Y-%m-%dT%H:%M:%SZ", _time.gmtime())
    doc["attention"] = attention(doc)
    from hotrod_nlp.io import to_jsonable

    return to_jsonable(doc)


def run_loop(spec: LoopSpec, *, run_id: str | None = None, progress=None) -> dict:
    """Load, check, fit, diagnose and tune one loop; the JSON-ready result document.

    Never raises for a bad loop: a log that cannot be read, an option the data
    cannot meet or an internal error gives ``status = "failed"`` with a one-line
    ``error`` (``retry`` True for internal errors, which a rerun tries again).
    A loop whose fit could not run or did not converge has ``status =
    "incomplete"``; otherwise ``"ok"`` (later stages may still list
    ``stage_errors``).  Keys: docs/batch.md.
    """
    from hotrod_nlp.ident import shooting
    from hotrod_nlp.io import read_log
    from hotrod_nlp.ident.models import get_model
    from hotrod_nlp.workflows.pipeline import analyse

    t0, cpu0 = _time.perf_counter(), _time.process_time()
    log_sha256 = _file_sha256(spec.log)
    doc = _base_document(spec, run_id, log_sha256)
    built_before = shooting.cached_problems()
    stage = "load"
    try:
        if log_sha256 is None:
            reason = "does not exist" if not os.path.exists(spec.log) else "cannot be read"
            raise LogError(f"the log file {reason}", path=spec.log,
                           fix="check the log path in the manifest (relative to the manifest's folder)")
        log = read_log(spec.log, **spec.read_kwargs())
        doc["log"] = log.to_dict()
        stage = "analysis"
        diagnose = bool(spec.diagnose)
        analysis = analyse(log, model=get_model(spec.model), diagnose=diagnose, setpoint=spec.setpoint,
                           start_pv=spec.start_pv, cv_limits=spec.cv_limits, update=spec.update, progress=progress)
        _fill(doc, log, analysis)
    except HotrodError as exc:
        doc.update(status="failed", error=_one_line(exc), error_stage=stage)
    except Exception as exc:  # noqa: BLE001 - one loop's bug must not stop the batch; a rerun retries it
        doc.update(status="failed", error=_one_line(f"internal error: {type(exc).__name__}: {exc}"),
                   error_stage=stage, retry=True)
    doc["nlp_built"] = shooting.cached_problems() - built_before
    return _finish(doc, t0, cpu0)


def _fill(doc, log, a):
    doc["checks"] = [c.to_dict() for c in a.checks]
    doc["stage_errors"].update({k: _one_line(v) for k, v in a.errors.items()})
    doc["stage_seconds"] = dict(a.seconds)
    doc["seed"] = None if a.seed is None else a.seed.to_dict()
    if a.arx is not None:
        arx = a.arx.to_dict()
        arx.pop("candidates", None)  # every (T, d) tried: large, and not needed for an audit
        doc["arx"] = arx
    doc["fit"] = None if a.fit is None else a.fit.to_dict()
    doc["diagnosis"] = None if a.diagnosis is None else a.diagnosis.to_dict()
    doc["tuning"] = None if a.tuning is None else a.tuning.to_dict()
    doc["plc"] = a.plc
    doc["setpoint"] = None if a.setpoint is None else {"start_pv": a.setpoint[0], "setpoint": a.setpoint[1]}
    if a.fit is not None and a.fit.success:
        doc["status"] = "ok"
        floor = _noise_floor(log, a.fit, a.diagnosis)
        doc["noise_floor"] = floor
        doc["mse_ratio"] = a.fit.mse / floor if floor else None
    else:
        doc["status"] = "incomplete"
        doc["error"] = doc["stage_errors"].get("fit", "the fit did not run")
        doc["error_stage"] = "fit"


def attention(doc: dict) -> dict:
    """What a loop's result needs: ``{"level", "label", "reasons"}``.

    Reasons (all that apply) and the level each sets (the highest wins):

    ======  ==================  =====================================================
    level   label               reasons
    ======  ==================  =====================================================
    6       failed              ``failed`` (log unreadable, bad option, crash)
    5       not identified      ``no_excitation`` (data check), ``fit_failed``
    4       named cause         ``cause:<id>`` (the diagnosis named a cause)
    3       model error         ``model_error``: fit MSE > STRUCTURE_FACTOR x noise floor
    2       saturation          ``saturation``: data check ``cv_at_limits``
    1       data warning        ``check:<id>`` (other data checks), ``stage:<name>``
    0       ok                  --
    ======  ==================  =====================================================
    """
    reasons, level = [], 0

    def add(reason, lvl):
        nonlocal level
        if reason not in reasons:
            reasons.append(reason)
        level = max(level, lvl)

    if doc.get("status") == "failed":
        add("failed", 6)
    ids = [c.get("id") for c in doc.get("checks") or ()]
    if "no_excitation" in ids:
        add("no_excitation", 5)
    if doc.get("status") == "incomplete":
        add("fit_failed", 5)
    cause = (doc.get("diagnosis") or {}).get("cause")
    if cause and cause != "none":
        add(f"cause:{cause}", 4)
    ratio = doc.get("mse_ratio")
    if ratio is not None and ratio > _structure_factor():
        add("model_error", 3)
    if "cv_at_limits" in ids:
        add("saturation", 2)
    for check_id in ids:
        if check_id not in ("no_excitation", "cv_at_limits"):
            add(f"check:{check_id}", 1)
    if doc.get("status") == "ok":
        for name in doc.get("stage_errors") or {}:
            add(f"stage:{name}", 1)
    return {"level": level, "label": ATTENTION_LABELS[level], "reasons": reasons}


# ----------------------------------------------------------------------------- the batch


@dataclass(frozen=True, eq=False)
class BatchResult:
    """What :func:`run_batch` did.

    ``results`` are the loop documents in manifest order (finished now or earlier);
    ``computed`` / ``skipped`` / ``failed`` are loop ids; ``ranking`` the summary
    rows best-first by attention; ``seconds`` the wall time of the run.
    """

    out_dir: Path
    run_id: str
    results: tuple
    computed: tuple
    skipped: tuple
    failed: tuple
    ranking: tuple
    workers: int
    scheduler: str | None
    seconds: float

    @property
    def rate(self) -> float:
        """Loops computed per second of wall time (skipped loops excluded)."""
        return len(self.computed) / self.seconds if self.seconds > 0 else float("nan")

    def summary(self) -> str:
        where = self.scheduler or (f"{self.workers} local workers" if self.workers else "serial")
        lines = [f"batch {self.run_id}: {len(self.results)} loops ({where}): {len(self.computed)} computed, "
                 f"{len(self.skipped)} skipped (unchanged), {len(self.failed)} failed; {self.seconds:.1f} s",
                 f"{'rank':>4}  {'loop':<24} {'attention':<15} {'status':<10} {'mse_ratio':>9}  reasons"]
        for row in self.ranking:
            ratio = row["mse_ratio"]
            lines.append(f"{row['rank']:>4}  {row['loop_id']:<24} {row['attention']:<15} {row['status']:<10} "
                         f"{'' if ratio is None else f'{ratio:9.3g}':>9}  {row['reasons']}")
        lines.append(f"results in {self.out_dir}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"run_id": self.run_id, "out_dir": str(self.out_dir), "loops": len(self.results),
                "computed": list(self.computed), "skipped": list(self.skipped), "failed": list(self.failed),
                "workers": self.workers, "scheduler": self.scheduler, "seconds": self.seconds,
                "rate": self.rate, "ranking": list(self.ranking)}


def _load_previous(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _new_run_id() -> str:
    return _time.strftime("%Y%m%dT%H%M%SZ", _time.gmtime()) + "-" + uuid.uuid4().hex[:8]


class _Tally:
    """Progress of the whole batch on one line per finished loop: done / failed / remaining, rate, ETA."""

    def __init__(self, total, skipped, say):
        self.total, self.skipped, self.say = total, skipped, say
        self.done = self.failed = 0
        self.t0 = _time.perf_counter()

    def __call__(self, doc):
        self.done += 1
        self.failed += doc["status"] == "failed"
        elapsed = _time.perf_counter() - self.t0
        rate = self.done / elapsed if elapsed > 0 else float("nan")
        remaining = self.total - self.done
        eta = f", ETA {remaining / rate:.0f} s" if remaining and rate > 0 else ""
        what = doc["status"] if doc["status"] != "failed" else f"failed: {doc['error']}"
        self.say(f"{doc['loop_id']}: {what} ({doc['seconds']:.1f} s) | {self.done}/{self.total} done, "
                 f"{self.failed} failed, {remaining} remaining, {rate:.3g} loops/s{eta}")


def _dask_client(workers, scheduler):
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise OptionError("Dask is not installed, so loops cannot run in parallel (fix: pip install "
                          "'hotrod_nlp[batch]', or pass --workers 0 to run them one after another)") from None
    if scheduler:
        try:
            return Client(scheduler, timeout="15s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise OptionError(f"cannot connect to the Dask scheduler at {scheduler}: {_one_line(exc)} "
                              "(fix: check the address, e.g. tcp://host:8786, and that the scheduler runs)") from None
    import logging

    cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _warm_up() -> int:
    """Import the pipeline's modules on a worker (once per process), so no loop's timing includes them."""
    import hotrod_nlp.ident.arx  # noqa: F401
    import hotrod_nlp.workflows.pipeline  # noqa: F401
    import hotrod_nlp.ident.shooting  # noqa: F401
    import hotrod_nlp.tuning.tune  # noqa: F401

    return os.getpid()


def _run_dask(specs, run_id, workers, scheduler, on_result):
    from dask.distributed import as_completed

    client, cluster = _dask_client(workers, scheduler)
    try:
        client.run(_warm_up)
        futures = {}
        for spec in specs:
            future = client.submit(run_loop, spec, run_id=run_id, key=f"hotrod-loop-{run_id}-{spec.id}", pure=False)
            futures[future.key] = (future, spec)
        for future in as_completed([f for f, _ in futures.values()]):
            spec = futures[future.key][1]
            try:
                doc = future.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker (KilledWorker) fails that loop, not the batch
                doc = _base_document(spec, run_id, _file_sha256(spec.log))
                doc.update(status="failed", error=_one_line(f"worker lost: {type(exc).__name__}: {exc}"),
                           error_stage="worker", retry=True)
                doc = _finish(doc, _time.perf_counter())
            on_result(doc)
            future.release()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _refuse_overwriting_inputs(out_dir: Path, specs, manifest):
    """Refuse, before any loop runs, an output path that is one of the inputs (a log or the manifest).

    The inputs are resolved once (:class:`~hotrod_nlp.io.ProtectedFiles`: real paths and hard
    links), so each output costs one lookup, not one per loop; they are returned, for every
    write of the batch to protect.
    """
    from hotrod_nlp.io import ProtectedFiles

    manifests = [manifest] if isinstance(manifest, (str, os.PathLike)) else []
    inputs = ProtectedFiles.of([s.log for s in specs] + manifests)
    outputs = [out_dir / name for name in ("summary.csv", "summary.html", "batch.json")]
    outputs += [out_dir / "loops" / f"{s.id}.json" for s in specs]
    for path in outputs:
        if path in inputs:
            raise OptionError(f"refusing to write {path}: it is an input of this batch (choose another output "
                              "directory with -o)")
    return inputs


def run_batch(manifest, out_dir, *, workers: int = 2, scheduler: str | None = None, diagnose: bool = True,
              force: bool = False, progress=None, run_id: str | None = None) -> BatchResult:
    """Run every loop of ``manifest`` (a path or a sequence of :class:`LoopSpec`) and write ``out_dir``.

    Parameters
    ----------
    workers : int
        0: serial in this process; N > 0: a local Dask cluster of N single-threaded
        worker processes (ignored when ``scheduler`` is given).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``).
    diagnose : bool
        Default for loops whose manifest entry does not set ``diagnose``.
    force : bool
        Recompute every loop, even unchanged ones.
    progress : callable, optional
        Receives one line per finished loop (and a few others).
    """
    t_start = _time.perf_counter()
    say = progress or (lambda message: None)
    specs = tuple(read_manifest(manifest) if isinstance(manifest, (str, os.PathLike)) else manifest)
    specs = tuple(s if s.diagnose is not None else replace(s, diagnose=bool(diagnose)) for s in specs)
    out_dir = Path(out_dir)
    inputs = _refuse_overwriting_inputs(out_dir, specs, manifest)
    loops_dir = out_dir / "loops"
    loops_dir.mkdir(parents=True, exist_ok=True)
    for stale in loops_dir.glob(".*.json.*.tmp"):  # left by a run killed while writing
        stale.unlink(missing_ok=True)
    run_id = run_id or _new_run_id()

    docs, todo, skipped = {}, [], []
    for spec in specs:
        previous = None if force else _load_previous(loops_dir / f"{spec.id}.json")
        if (previous is not None and previous.get("format") == RESULT_FORMAT
                and previous.get("input_hash") == loop_hash(spec) and not previous.get("retry")):
            docs[spec.id] = previous
            skipped.append(spec.id)
        else:
            todo.append(spec)
    where = scheduler or (f"{workers} local worker processes" if workers else "serially")
    say(f"{len(specs)} loops: {len(skipped)} unchanged (skipped), {len(todo)} to run {where}")

    from hotrod_nlp.io import write_atomic

    tally = _Tally(len(todo), len(skipped), say)

    def on_result(doc):
        write_atomic(loops_dir / f"{doc['loop_id']}.json", json.dumps(doc, indent=1, allow_nan=False) + "\n",
                     protect=inputs)
        docs[doc["loop_id"]] = doc
        tally(doc)

    if todo:
        if workers == 0 and not scheduler:
            for spec in todo:
                on_result(run_loop(spec, run_id=run_id))
        else:
            # no more local workers than loops to run: each one costs a process start-up
            _run_dask(todo, run_id, min(int(workers), len(todo)), scheduler, on_result)
    results = tuple(docs[s.id] for s in specs)
    ranking = write_summary(results, out_dir, run_id=run_id)
    seconds = _time.perf_counter() - t_start
    result = BatchResult(out_dir=out_dir, run_id=run_id, results=results, computed=tuple(s.id for s in todo),
                         skipped=tuple(skipped), failed=tuple(d["loop_id"] for d in results if d["status"] == "failed"),
                         ranking=ranking, workers=0 if scheduler else int(workers), scheduler=scheduler,
                         seconds=seconds)
    write_atomic(out_dir / "batch.json", json.dumps(result.to_dict(), indent=1, allow_nan=False) + "\n",
                 protect=inputs)
    return result


# ----------------------------------------------------------------------------- summary


def _get(doc, *keys):
    for key in keys:
        if not isinstance(doc, dict):
            return None
        doc = doc.get(key)
    return doc


def _row(doc) -> dict:
    att = doc.get("attention") or attention(doc)
    params = _get(doc, "fit", "params") or {}
    pid = _get(doc, "tuning", "pid") or {}
    log = doc.get("log") or {}
    return {"loop_id": doc["loop_id"], "attention": att["label"], "level": att["level"],
            "reasons": ";".join(att["reasons"]), "status": doc["status"], "cause": _get(doc, "diagnosis", "cause"),
            "mse": _get(doc, "fit", "mse"), "noise_floor": doc.get("noise_floor"), "mse_ratio": doc.get("mse_ratio"),
            "gain": params.get("gain"), "tau1": params.get("tau1"), "tau2": params.get("tau2"),
            "dead_time": params.get("dead_time"), "ambient": params.get("ambient"), "kc": pid.get("kc"),
            "ti_min": pid.get("ti_min"), "td_min": pid.get("td_min"), "n": log.get("n"),
            "sample_period": log.get("sample_period"), "seconds": doc.get("seconds"), "error": doc.get("error"),
            "log": doc.get("log_path"), "result": f"loops/{doc['loop_id']}.json"}


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


_COLOURS = {6: "#f4b6b6", 5: "#f8d0a8", 4: "#fbe3a1", 3: "#fdf1c4", 2: "#e3ecf9", 1: "#f2f2f2", 0: "#ffffff"}


def write_summary(results, out_dir, *, run_id: str = "") -> tuple:
    """Rank ``results`` (loop documents) by attention and write summary.csv and summary.html.

    Order: attention level (highest first), then ``mse_ratio`` (largest first),
    then the loop id.  Returns the rows (dicts with :data:`SUMMARY_COLUMNS`).
    """
    from hotrod_nlp.io import write_atomic

    rows = sorted((_row(d) for d in results),
                  key=lambda r: (-r["level"], -(r["mse_ratio"] if r["mse_ratio"] is not None else -1.0), r["loop_id"]))
    for rank, row in enumerate(rows, 1):
        row["rank"] = rank
    rows = tuple({k: row[k] for k in SUMMARY_COLUMNS} for row in rows)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(SUMMARY_COLUMNS)
    for row in rows:
        writer.writerow([_cell(row[k]) for k in SUMMARY_COLUMNS])
    out_dir = Path(out_dir)
    write_atomic(out_dir / "summary.csv", buf.getvalue())

    counts = {}
    for row in rows:
        counts[row["attention"]] = counts.get(row["attention"], 0) + 1
    shown = [c for c in SUMMARY_COLUMNS if c not in ("log",)]
    head = "".join(f"<th>{html.escape(c)}</th>" for c in shown)
    body = []
    for row in rows:
        cells = []
        for c in shown:
            text = html.escape(_cell(row[c]))
            if c == "result":
                text = f'<a href="{html.escape(row[c])}">json</a>'
            cells.append(f"<td>{text}</td>")
        body.append(f'<tr style="background:{_COLOURS[row["level"]]}">' + "".join(cells) + "</tr>")
    tally = ", ".join(f"{n} {html.escape(label)}" for label, n in counts.items())
    page = ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>hotrod batch summary</title>\n"
            "<style>body{font-family:sans-serif}table{border-collapse:collapse;font-size:13px}"
            "td,th{border:1px solid #bbb;padding:2px 6px;text-align:left}th{background:#ddd}</style></head><body>\n"
            f"<h1>Loop audit: {len(rows)} loops</h1>\n<p>run {html.escape(run_id)}: {tally}. Ranked by what needs "
            "attention (failed, not identified, named cause, model error above the noise floor, saturation, data "
            "warnings), then by MSE / noise floor.</p>\n"
            f"<table><thead><tr>{head}</tr></thead><tbody>\n" + "\n".join(body) + "\n</tbody></table>\n</body></html>\n")
    write_atomic(out_dir / "summary.html", page)
    return rows
