r"""PID settings for PLC instructions, and conversions between PID forms.

Three textbook forms of the same PID (Åström & Hägglund, *Advanced PID
Control*, ISA 2006, sec. 3.4):

* **ideal** (ISA / standard / dependent): :math:`K_c\,(1 + \frac{1}{T_i s} + T_d s)`;
* **series** (interacting, classical): :math:`K_c'\,(1 + \frac{1}{T_i' s})(1 + T_d' s)`;
* **parallel** (independent): :math:`K_p + \frac{K_i}{s} + K_d s`.

Conversions: parallel :math:`K_p = K_c,\ K_i = K_c/T_i,\ K_d = K_c T_d`;
series to ideal :math:`K_c = K_c'(1 + T_d'/T_i'),\ T_i = T_i' + T_d',\ T_d = T_i'T_d'/(T_i'+T_d')`;
ideal to series exists only for :math:`T_i \ge 4T_d`:
:math:`T_i' = \frac{T_i}{2}(1+\sqrt{1-4T_d/T_i})`,
:math:`T_d' = \frac{T_i}{2}(1-\sqrt{1-4T_d/T_i})`,
:math:`K_c' = \frac{K_c}{2}(1+\sqrt{1-4T_d/T_i})`.

PLC instructions (Rockwell manuals; units are the interface, see docs/tune.md):

* **RSLogix 500 PID** (SLC 500 / MicroLogix, publications 1747-RM001, 1762-RM001):
  dependent (ISA) form on scaled counts, so the gain is unitless:
  :math:`K_c = K\cdot\frac{\text{PV span}}{\text{input counts}}\cdot\frac{\text{output counts}}{100\,\%}`
  -- with the seed worksheet's spans (500 °F per 16384 counts in, 16384
  counts per 100 % out) :math:`K_c = 5K`; reset :math:`T_i` in minutes per
  repeat, rate :math:`T_d` in minutes, loop update in seconds (word 13, in
  0.01 s).  With the RG bit set, KC and TI are stored x100 and TD x100;
  without it KC and TI x10.
* **Logix 5000 PID** (1756-RM003): PV and CV in percent of their spans, so
  gains are %CV per %PV.  Dependent: KP = :math:`K_c` (unitless),
  KI = :math:`T_i` (min/repeat), KD = :math:`T_d` (min).  Independent:
  KP = :math:`K_c`, KI = :math:`K_c/(60 T_i)` in 1/s, KD = :math:`60 K_c T_d` in s.
* **Logix 5000 PIDE** (1756-RM006): error in percent of span.  Dependent:
  PGain = :math:`K_c`, IGain = :math:`T_i` (min/repeat), DGain = :math:`T_d`
  (min).  Independent: PGain = :math:`K_c`, IGain = :math:`K_c/T_i` in 1/min,
  DGain = :math:`K_c T_d` in min.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hotrod_nlp.errors import OptionError

__all__ = [
    "rs500_gain",
    "ideal_to_parallel",
    "parallel_to_ideal",
    "series_to_ideal",
    "ideal_to_series",
    "percent_span_gain",
    "RS500Settings",
    "rs500_settings",
    "logix_pid_settings",
    "logix_pide_settings",
    "plc_settings",
]


def rs500_gain(k: float, input_span: float = 500.0, input_counts: float = 16384.0,
               output_counts: float = 16384.0, output_span_pct: float = 100.0) -> float:
    """Unitless RS500 gain from K in %/PV-unit (the worksheet's scaling)."""
    return k * (input_span / input_counts) * (output_counts / output_span_pct)


def ideal_to_parallel(kc: float, ti: float, td: float) -> tuple[float, float, float]:
    """Ideal ``(Kc, Ti, Td)`` to parallel ``(Kp, Ki, Kd)``: Kp = Kc, Ki = Kc/Ti, Kd = Kc Td (same time unit)."""
    if not ti > 0:
        raise OptionError(f"integral time must be > 0 (inf for no integral), not {ti!r}")
    return kc, (0.0 if math.isinf(ti) else kc / ti), kc * td


def parallel_to_ideal(kp: float, ki: float, kd: float) -> tuple[float, float, float]:
    """Parallel ``(Kp, Ki, Kd)`` to ideal ``(Kc, Ti, Td)``; Ki = 0 gives Ti = inf."""
    if kp == 0:
        raise OptionError("a parallel PID with Kp = 0 has no ideal (dependent) form")
    return kp, (math.inf if ki == 0 else kp / ki), kd / kp


def series_to_ideal(kc: float, ti: float, td: float) -> tuple[float, float, float]:
    """Series (interacting) ``(Kc', Ti', Td')`` to ideal ``(Kc, Ti, Td)`` (module docstring)."""
    if not ti > 0:
        raise OptionError(f"series integral time must be > 0, not {ti!r}")
    return kc * (1.0 + td / ti), ti + td, ti * td / (ti + td)


def ideal_to_series(kc: float, ti: float, td: float) -> tuple[float, float, float]:
    """Ideal ``(Kc, Ti, Td)`` to series ``(Kc', Ti', Td')``; needs Ti >= 4 Td (real zeros)."""
    if not ti > 0:
        raise OptionError(f"integral time must be > 0, not {ti!r}")
    disc = 1.0 - 4.0 * td / ti
    if -1e-12 < disc < 0:
        disc = 0.0  # Ti = 4 Td up to rounding: a double zero (Ti' = Td')
    if disc < 0:
        raise OptionError(f"no series form: Ti = {ti:g} < 4 Td = {4 * td:g} (the PID zeros are complex)")
    root = math.sqrt(disc)
    return kc * (1.0 + root) / 2.0, ti * (1.0 + root) / 2.0, ti * (1.0 - root) / 2.0


def percent_span_gain(k: float, pv_span: float, cv_span: float = 100.0) -> float:
    """Gain in %CV per %PV-span from K in CV % per PV unit: K * pv_span / cv_span * (100 % / 100 %)."""
    if not pv_span > 0:
        raise OptionError(f"PV span must be > 0, not {pv_span!r}")
    return k * pv_span / cv_span


@dataclass(frozen=True)
class RS500Settings:
    """RSLogix 500 PID block values: unitless ``kc``, ``ti_min`` (min/repeat), ``td_min``, ``update_s``.

    ``words`` are the integer control-block words for RG = 1 (KC x100, TI x100,
    TD x100, loop update x100 in 0.01 s), clipped to 0..32767; ``in_range``
    says whether every value fits without clipping.
    """

    kc: float
    ti_min: float
    td_min: float
    update_s: float
    words: dict
    in_range: bool

    def to_dict(self) -> dict:
        return {"kc": self.kc, "ti_min": self.ti_min, "td_min": self.td_min, "update_s": self.update_s,
                "words_rg1": dict(self.words), "in_range": self.in_range}

    def summary(self) -> str:
        return (f"RS500 PID: Kc {self.kc:.4g} (unitless), Ti {self.ti_min:.4g} min/repeat, "
                f"Td {self.td_min:.4g} min, update {self.update_s:g} s")


def rs500_settings(k: float, ti_min: float, td_min: float, update_s: float = 1.0, *, input_span: float = 500.0,
                   input_counts: float = 16384.0, output_counts: float = 16384.0,
                   output_span_pct: float = 100.0) -> RS500Settings:
    """RSLogix 500 PID settings from an ideal PID (K in CV % per PV unit, times in minutes)."""
    kc = rs500_gain(abs(k), input_span, input_counts, output_counts, output_span_pct)
    raw = {"KC": kc * 100, "TI": (0.0 if math.isinf(ti_min) else ti_min * 100), "TD": td_min * 100,
           "loop_update": update_s * 100}
    words = {name: int(min(max(round(v), 0), 32767)) for name, v in raw.items()}
    in_range = all(0 <= round(v) <= 32767 for v in raw.values())
    return RS500Settings(kc=kc, ti_min=ti_min, td_min=td_min, update_s=update_s, words=words, in_range=in_range)


def logix_pid_settings(k: float, ti_min: float, td_min: float, *, pv_span: float, cv_span: float = 100.0) -> dict:
    """Logix 5000 PID instruction gains (both forms) from an ideal PID in engineering units."""
    kc = percent_span_gain(abs(k), pv_span, cv_span)
    kp, ki_per_min, kd_min = ideal_to_parallel(kc, ti_min, td_min)
    return {"dependent": {"kp": kc, "ki_min_per_repeat": ti_min, "kd_min": td_min},
            "independent": {"kp": kp, "ki_per_s": ki_per_min / 60.0, "kd_s": kd_min * 60.0}}


def logix_pide_settings(k: float, ti_min: float, td_min: float, *, pv_span: float, cv_span: float = 100.0) -> dict:
    """Logix 5000 PIDE instruction gains (both forms) from an ideal PID in engineering units."""
    kc = percent_span_gain(abs(k), pv_span, cv_span)
    kp, ki_per_min, kd_min = ideal_to_parallel(kc, ti_min, td_min)
    return {"dependent": {"pgain": kc, "igain_min_per_repeat": ti_min, "dgain_min": td_min},
            "independent": {"pgain": kp, "igain_per_min": ki_per_min, "dgain_min": kd_min}}


def plc_settings(k: float, ti_min: float, td_min: float, update_s: float, *, pv_span: float = 500.0,
                 cv_span: float = 100.0, input_counts: float = 16384.0, output_counts: float = 16384.0) -> dict:
    """All three instructions, the ``plc`` object of ``hotrod tune --json``.

    Gains are magnitudes; the control action (E = SP - PV for a positive
    process gain) is set separately in the instruction.
    """
    rs = rs500_settings(k, ti_min, td_min, update_s, input_span=pv_span, input_counts=input_counts,
                        output_counts=output_counts, output_span_pct=cv_span)
    return {"rs500": rs.to_dict(),
            "logix_pid": {**logix_pid_settings(k, ti_min, td_min, pv_span=pv_span, cv_span=cv_span),
                          "update_s": update_s},
            "logix_pide": {**logix_pide_settings(k, ti_min, td_min, pv_span=pv_span, cv_span=cv_span),
                           "update_s": update_s},
            "action": "reverse (E = SP - PV)" if k >= 0 else "direct (E = PV - SP)",
            "pv_span": pv_span}
