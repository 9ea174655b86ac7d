"""The batch summary: every loop ranked by what needs attention, as ``summary.csv`` and ``summary.html``.

Order: attention level (highest first, :func:`hotrod_nlp.workflows.attention.attention`),
then ``mse_ratio`` (largest first), then the loop id.  Columns: :data:`SUMMARY_COLUMNS`
(docs/batch.md).
"""

from __future__ import annotations

import csv
import html
import io
from pathlib import Path

from hotrod_nlp.io import write_atomic
from hotrod_nlp.workflows.attention import (DATA_WARNING, FAILED, MODEL_ERROR, NAMED_CAUSE, NOT_IDENTIFIED, OK,
                                            SATURATION, attention)

__all__ = ["SUMMARY_COLUMNS", "LEVEL_COLOURS", "summary_rows", "write_summary"]

#: Columns of summary.csv, in order.
SUMMARY_COLUMNS = ("rank", "loop_id", "attention", "level", "reasons", "status", "cause", "mse", "noise_floor",
                   "mse_ratio", "gain", "tau1", "tau2", "dead_time", "ambient", "kc", "ti_min", "td_min",
                   "n", "sample_period", "seconds", "error", "log", "result")

#: Row background of summary.html by attention level.
LEVEL_COLOURS = {FAILED: "#f4b6b6", NOT_IDENTIFIED: "#f8d0a8", NAMED_CAUSE: "#fbe3a1", MODEL_ERROR: "#fdf1c4",
                 SATURATION: "#e3ecf9", DATA_WARNING: "#f2f2f2", OK: "#ffffff"}

#: Columns of summary.csv that summary.html leaves out.
_NOT_IN_HTML = ("log",)

#: Sort key of a loop without an mse_ratio: after every loop that has one (ratios are >= 0).
_NO_RATIO = -1.0


def _get(doc, *keys):
    """``doc[k1][k2]...``, or None where a level is missing or not a dict."""
    for key in keys:
        if not isinstance(doc, dict):
            return None
        doc = doc.get(key)
    return doc


def _row(doc) -> dict:
    """One loop's summary row (every column but ``rank``)."""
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
    """A CSV / HTML cell: empty for None, 6 significant digits for a float."""
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def summary_rows(results) -> tuple:
    """The loop documents ``results`` ranked, as rows (dicts with :data:`SUMMARY_COLUMNS`)."""
    rows = sorted((_row(d) for d in results),
                  key=lambda r: (-r["level"], -(r["mse_ratio"] if r["mse_ratio"] is not None else _NO_RATIO),
                                 r["loop_id"]))
    for rank, row in enumerate(rows, 1):
        row["rank"] = rank
    return tuple({k: row[k] for k in SUMMARY_COLUMNS} for row in rows)


def _csv_text(rows) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(SUMMARY_COLUMNS)
    for row in rows:
        writer.writerow([_cell(row[k]) for k in SUMMARY_COLUMNS])
    return buf.getvalue()


def _html_page(rows, run_id) -> str:
    counts = {}
    for row in rows:
        counts[row["attention"]] = counts.get(row["attention"], 0) + 1
    shown = [c for c in SUMMARY_COLUMNS if c not in _NOT_IN_HTML]
    head = "".join(f"<th>{html.escape(c)}</th>" for c in shown)
    body = []
    for row in rows:
        cells = []
        for c in shown:
            text = html.escape(_cell(row[c]))
            if c == "result":
                text = f'<a href="{html.escape(row[c])}">json</a>'
            cells.append(f"<td>{text}</td>")
        body.append(f'<tr style="background:{LEVEL_COLOURS[row["level"]]}">' + "".join(cells) + "</tr>")
    tally = ", ".join(f"{n} {html.escape(label)}" for label, n in counts.items())
    return ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>hotrod batch summary</title>\n"
            "<style>body{font-family:sans-serif}table{border-collapse:collapse;font-size:13px}"
            "td,th{border:1px solid #bbb;padding:2px 6px;text-align:left}th{background:#ddd}</style></head><body>\n"
            f"<h1>Loop audit: {len(rows)} loops</h1>\n<p>run {html.escape(run_id)}: {tally}. Ranked by what needs "
            "attention (failed, not identified, named cause, model error above the noise floor, saturation, data "
            "warnings), then by MSE / noise floor.</p>\n"
            f"<table><thead><tr>{head}</tr></thead><tbody>\n" + "\n".join(body) + "\n</tbody></table>\n</body></html>\n")


def write_summary(results, out_dir, *, run_id: str = "") -> tuple:
    """Rank ``results`` (loop documents) by attention and write summary.csv and summary.html.

    Order: attention level (highest first), then ``mse_ratio`` (largest first),
    then the loop id.  Returns the rows (dicts with :data:`SUMMARY_COLUMNS`).
    """
    rows = summary_rows(results)
    out_dir = Path(out_dir)
    write_atomic(out_dir / "summary.csv", _csv_text(rows))
    write_atomic(out_dir / "summary.html", _html_page(rows, run_id))
    return rows
