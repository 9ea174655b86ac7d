"""What a loop's result needs: its attention level, label and reasons (:func:`attention`).

The batch summary ranks every loop by this level, highest first (docs/batch.md,
"Ranking: what needs attention").
"""

from __future__ import annotations

from hotrod_nlp.diagnosis.residuals import STRUCTURE_FACTOR

__all__ = ["attention", "ATTENTION_LABELS", "FAILED", "NOT_IDENTIFIED", "NAMED_CAUSE", "MODEL_ERROR", "SATURATION",
           "DATA_WARNING", "OK"]

#: Attention levels, highest first.
FAILED, NOT_IDENTIFIED, NAMED_CAUSE, MODEL_ERROR, SATURATION, DATA_WARNING, OK = 6, 5, 4, 3, 2, 1, 0

#: Attention level -> label; a loop's level is the highest that applies (see :func:`attention`).
ATTENTION_LABELS = {FAILED: "failed", NOT_IDENTIFIED: "not identified", NAMED_CAUSE: "named cause",
                    MODEL_ERROR: "model error", SATURATION: "saturation", DATA_WARNING: "data warning", OK: "ok"}

#: Data-check ids with a level of their own; every other data check is a data warning.
_NO_EXCITATION, _CV_AT_LIMITS = "no_excitation", "cv_at_limits"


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

    Parameters
    ----------
    doc : dict
        A loop's result document (:func:`hotrod_nlp.workflows.loop.run_loop`).
    """
    reasons, level = [], OK

    def add(reason, lvl):
        nonlocal level
        if reason not in reasons:
            reasons.append(reason)
        level = max(level, lvl)

    if doc.get("status") == "failed":
        add("failed", FAILED)
    ids = [c.get("id") for c in doc.get("checks") or ()]
    if _NO_EXCITATION in ids:
        add(_NO_EXCITATION, NOT_IDENTIFIED)
    if doc.get("status") == "incomplete":
        add("fit_failed", NOT_IDENTIFIED)
    cause = (doc.get("diagnosis") or {}).get("cause")
    if cause and cause != "none":
        add(f"cause:{cause}", NAMED_CAUSE)
    ratio = doc.get("mse_ratio")
    if ratio is not None and ratio > float(STRUCTURE_FACTOR):
        add("model_error", MODEL_ERROR)
    if _CV_AT_LIMITS in ids:
        add("saturation", SATURATION)
    for check_id in ids:
        if check_id not in (_NO_EXCITATION, _CV_AT_LIMITS):
            add(f"check:{check_id}", DATA_WARNING)
    if doc.get("status") == "ok":
        for name in doc.get("stage_errors") or {}:
            add(f"stage:{name}", DATA_WARNING)
    return {"level": level, "label": ATTENTION_LABELS[level], "reasons": reasons}
