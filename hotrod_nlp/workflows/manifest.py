"""Manifests: the loops of a plant-wide batch, listed in a CSV or TOML file (:func:`read_manifest`).

Each loop names its trend log (relative to the manifest), the columns and read options
(passed to :func:`hotrod_nlp.io.read_log`), and the per-loop options of the pipeline
(model, initial state of the fits, tuning setpoint, CV limits, PID update time, diagnosis on/off).  Every key and
the kind of value it takes is in :data:`MANIFEST_KEYS`; a bad manifest raises
:class:`ManifestError` naming the file, line, key and the fix.  Format: docs/batch.md.
"""

from __future__ import annotations

import csv
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from hotrod_nlp.errors import LogError
from hotrod_nlp.ident.models import MODELS
from hotrod_nlp.ident.shooting import IC_CHOICES
from hotrod_nlp.workflows.defaults import DEFAULT_IC

__all__ = ["ManifestError", "LoopSpec", "read_manifest", "MANIFEST_KEYS"]

#: Manifest keys -> kind.  Read options go to :func:`hotrod_nlp.io.read_log`.
MANIFEST_KEYS = {
    "id": "id", "log": "str", "time": "column", "cv": "column", "pv": "column", "sp": "column",
    "cv_tag": "str", "pv_tag": "str", "sp_tag": "str", "sheet": "str",
    "model": "model", "ic": "ic", "setpoint": "float", "start_pv": "float", "cv_min": "float", "cv_max": "float",
    "update": "positive", "pv_span": "positive", "diagnose": "bool",
    "resample": "positive", "time_unit": "str", "decimal": "decimal", "delimiter": "str", "encoding": "str",
    "mask_bad_cells": "bool", "mask_sentinels": "bool", "keep_dropouts": "bool", "max_gap": "positive",
    "split_gaps": "bool",
}
_READ_KEYS = ("time", "cv", "pv", "sp", "cv_tag", "pv_tag", "sp_tag", "sheet", "resample", "time_unit", "decimal",
              "delimiter", "encoding", "mask_bad_cells", "mask_sentinels", "keep_dropouts", "max_gap", "split_gaps")
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")
#: What a manifest may write for true and for false (case-insensitive).
TRUE_WORDS = ("1", "true", "yes", "y", "on")
FALSE_WORDS = ("0", "false", "no", "n", "off")
#: Separators a CSV manifest may use; the first found in its header line is the one.
CSV_SEPARATORS = (",", ";", "\t")


class ManifestError(LogError):
    """A manifest that cannot be used: names the file, line, column (key) and the fix."""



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
    ic : str
        Initial state of the fits (``steady``, ``free``, ``rest``, ``auto``; as ``--ic``).
    pv_span : float or None
        PV units per full scale of the PLC input (None: from the data, as ``hotrod report``).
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
    ic: str = DEFAULT_IC
    pv_span: float | None = None

    def options(self) -> dict:
        """The canonical options that, with the log's bytes, determine the result (hashed).

        ``ic`` and ``pv_span`` are listed only when they are not the default, so the hashes (and
        the result files) of the loops written before they existed stay the same.
        """
        out = {"read": {k: self.read[k] for k in sorted(self.read)}, "model": self.model,
               "setpoint": self.setpoint, "start_pv": self.start_pv, "cv_limits": list(self.cv_limits),
               "update": self.update, "diagnose": bool(self.diagnose)}
        if self.ic != DEFAULT_IC:
            out["ic"] = self.ic
        if self.pv_span is not None:
            out["pv_span"] = self.pv_span
        return out

    def read_kwargs(self) -> dict:
        """The keyword arguments of :func:`hotrod_nlp.io.read_log` for this loop's read options."""
        kw = {k: v for k, v in self.read.items() if k not in ("split_gaps", "keep_dropouts")}
        if self.read.get("split_gaps"):
            kw["gap"] = "split"
        if self.read.get("keep_dropouts"):
            kw["mask_dropouts"] = False
        return kw


def _bool(text):
    if isinstance(text, bool):
        return text
    value = str(text).strip().lower()
    if value in TRUE_WORDS:
        return True
    if value in FALSE_WORDS:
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
        name = str(value).strip().lower()
        if name not in MODELS:
            raise ValueError(f"unknown model {value!r}, expected one of {', '.join(MODELS)}")
        return name
    if kind == "ic":
        name = str(value).strip().lower()
        if name not in IC_CHOICES:
            raise ValueError(f"unknown initial state {value!r}, expected one of {', '.join(IC_CHOICES)}")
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
                    diagnose=values.get("diagnose"), line=where(None)[0], ic=values.get("ic", DEFAULT_IC),
                    pv_span=values.get("pv_span"))


def _csv_entries(text, path):
    """``[(entry, where)]`` of a CSV manifest: one entry per line after the header."""
    lines = text.splitlines()
    numbered = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not numbered:
        raise ManifestError("the manifest lists no loops", path=path, fix="add a header line and one line per loop")
    delimiter = next((d for d in CSV_SEPARATORS if d in numbered[0][1]), ",")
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


def _toml_tables(text, path):
    """``(defaults, loops)`` of a TOML manifest: the ``[defaults]`` table and the ``[[loop]]`` tables."""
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
    return defaults, loops


def _toml_key_lines(text):
    """``(heads, key_lines)``: the line of each ``[[loop]]`` header and, per loop, ``{key: line}``."""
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
    return heads, key_lines


def _toml_entries(text, path):
    """``[(entry, where)]`` of a TOML manifest: each ``[[loop]]`` over the ``[defaults]``."""
    defaults, loops = _toml_tables(text, path)
    heads, key_lines = _toml_key_lines(text)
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
