"""The real Hot Rod log with the seed worksheet's printed numbers as its truth.

The log (``../shared/hotrod/Hotrod.txt``, 1318 samples at 1 s, CO 10 -> 80 %
at t = 86 s, PV in whole °F) comes from a public forum thread and is never
copied into this repository; it is read from the shared folder each time.

Truth keys (the worksheet "Calculate System ID for Ron Beaufort's 'Hot Rod'
System", P. Nachtwey, 2004-10-02, at T = 19 s, d = 12 s, lambda = 1 min), with
the digits it prints:

- ``theta`` (5): the ARX coefficients (a1, a2, b1, b2, c);
- ``ise``: the free-run ISE over the decimated points;
- ``z_poles``, ``s_poles`` (1/s), ``tau_s`` (s, ascending), ``gain`` (°F/%), ``ambient`` (°F);
- ``pid`` {``k`` (%/°F), ``ti_min``, ``td_min``}, ``lambda_max_min``;
- ``discrete`` {``Q``, ``R``, ``A``, ``B``, ``B1``, ``B2``, ``A1``, ``A2``, ``C``} at the 1 s
  update, where ``B1`` and ``B2`` are the worksheet's B1·G and B2·G (the
  coefficients the difference equation uses; its raw B1, B2 are printed only to
  two significant digits);
- ``ise_1s``: its 1 s simulation with integer dead time d = 12;
- ``rs500_kc``: the unitless RSLogix 500 gain;
- ``T``, ``d``, ``lam``: the settings these numbers belong to.

Issue 3's targets for the continuous-time fit are under ``targets``.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path

from hotrod_nlp.errors import LogError
from hotrod_nlp.io import read_log
from problems import Problem

__all__ = ["WORKSHEET", "HOTROD_TARGETS", "default_shared_dir", "hotrod_problem"]

#: The seed worksheet's printed values (T = 19, d = 12, lambda = 1 min).
WORKSHEET = {
    "T": 19,
    "d": 12,
    "lam": 1.0,
    "theta": [1.549408, -0.585951, 0.100000, 0.038010, 2.785780],
    "ise": 0.261285,
    "z_poles": [0.655475, 0.893933],
    "s_poles": [-0.022231, -0.005901],
    "tau_s": [44.981614, 169.454239],
    "gain": 3.77666,
    "ambient": 76.233399,
    "pid": {"k": 1.417109, "ti_min": 2.527703, "td_min": 0.519066},
    "lambda_max_min": 1.777297,
    "discrete": {"Q": 0.978014, "R": 0.994116, "A": 0.495339, "B": 0.490715, "B1": 0.000245427,
                 "B2": 0.000243136, "A1": -1.97213, "A2": 0.972259, "C": 0.009861852},
    "ise_1s": 4.124598,
    "rs500_kc": 7.085543,
}

#: Issue 3's targets for the SOPDT fit of the real log (ZOH).
HOTROD_TARGETS = {"mse_max": 0.195, "dead_time_range": (19.5, 21.5), "quantisation_floor": 1.0 / 12.0}


def default_shared_dir() -> Path:
    """``$HOTROD_SHARED`` if set, else the ``shared`` folder beside the repository."""
    env = os.environ.get("HOTROD_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared"


def hotrod_problem(shared_dir=None) -> Problem:
    """The real Hot Rod step test and the worksheet's numbers as truth.

    Raises
    ------
    hotrod_nlp.errors.LogError
        When ``<shared_dir>/hotrod/Hotrod.txt`` does not exist (the message names the path).
    """
    shared = default_shared_dir() if shared_dir is None else Path(shared_dir)
    path = shared / "hotrod" / "Hotrod.txt"
    if not path.is_file():
        raise LogError("the real Hot Rod log is not there", path=path,
                       fix="put the shared data in ../shared/ beside the repository or set HOTROD_SHARED")
    truth = copy.deepcopy(WORKSHEET)
    truth["targets"] = dict(HOTROD_TARGETS)
    return Problem(name="hotrod", log=read_log(path), truth=truth, excitation="logged",
                   description="the real Hot Rod: CO 10 -> 80 % at t = 86 s, PV in whole °F (seed worksheet)")
