"""``fgnav regress``: the figures of a metrics.json that got worse than a baseline's beyond a tolerance.

Figures compared (those present in the baseline; a baseline figure missing from the new file counts as worse):

- errors, in every window (all, signal, signal_steady, outage, after_outage) of every method (and mode):
  ``pos_*``, ``vel_*``, ``att_*`` RMS / max / p95 (per axis and 3-D or total), their radial/in-track/cross-track
  forms, ``clock_rms_m``. Worse when ``new > baseline * (1 + tolerance)``: an error that grew.
- consistency: the NEES means of position, velocity and attitude (``nees.pos.mean``, ...). A NEES is judged
  by its ratio to its degrees of freedom, c = NEES / dof (1 for a consistent estimator), through
  ``d = max(c, 1/c)`` (how many times too optimistic or too pessimistic). Worse when
  ``d_new > d_baseline * (1 + tolerance)``: the covariance moved away from the errors beyond the tolerance,
  whichever side.

Better figures are never reported. A figure that is null in the baseline (no samples) is not compared.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fgnav.evaluate.metrics import WINDOWS

_ERROR_PREFIXES = ("pos_", "vel_", "att_", "clock_")
_ERROR_STATS = ("_rms_", "_max_", "_p95_")
_AXES = {"att": ("roll", "pitch", "yaw", "total"), "": ("x", "y", "z", "3d")}
NEES_KEYS = ("pos", "vel", "att")


@dataclass(frozen=True)
class Figure:
    """One compared number: its path in the document, its value, and whether it is an error or a NEES."""

    name: str
    value: float | None
    kind: str  # "error" | "nees"
    dof: int = 3


def _error_key(key: str) -> bool:
    return key.startswith(_ERROR_PREFIXES) and any(s in key for s in _ERROR_STATS)


def _method_figures(prefix: str, entry: dict) -> list[Figure]:
    out: list[Figure] = []
    for window in WINDOWS:
        stats = entry.get(window)
        if not isinstance(stats, dict):
            continue
        for key, value in stats.items():
            if not _error_key(key):
                continue
            if isinstance(value, list):
                axes = _AXES["att"] if key.startswith("att_") else _AXES[""]
                out += [Figure(f"{prefix} {window}.{key}[{axes[i]}]", v, "error") for i, v in enumerate(value)]
            else:
                out.append(Figure(f"{prefix} {window}.{key}", value, "error"))
    nees = entry.get("nees")
    if isinstance(nees, dict):
        for key in NEES_KEYS:
            if isinstance(nees.get(key), dict):
                out.append(Figure(f"{prefix} nees.{key}.mean", nees[key].get("mean"), "nees",
                                  int(nees[key].get("dof", 3))))
    return out


def figures(doc: dict) -> dict[str, Figure]:
    """Every compared figure of a metrics document (one comparison, or ``{"modes": {...}}``) by name."""
    modes = doc["modes"] if "modes" in doc else {"": doc}
    out: dict[str, Figure] = {}
    for mode, mode_doc in modes.items():
        for method, entry in (mode_doc.get("methods") or {}).items():
            prefix = f"{mode}/{method}" if mode else method
            out.update({f.name: f for f in _method_figures(prefix, entry)})
    return out


def _inconsistency(nees: float, dof: int) -> float:
    c = nees / dof
    return max(c, 1.0 / c) if c > 0 else math.inf


def regressions(new: dict, baseline: dict, tolerance: float) -> list[str]:
    """One line per figure of ``baseline`` that is worse in ``new`` beyond ``tolerance`` (a fraction: 0.1)."""
    now = figures(new)
    lines = []
    for name, base in figures(baseline).items():
        if base.value is None:
            continue
        fig = now.get(name)
        if fig is None or fig.value is None:
            lines.append(f"{name}: missing (baseline {base.value:.6g})")
        elif base.kind == "error" and fig.value > base.value * (1.0 + tolerance):
            lines.append(f"{name}: {fig.value:.6g} > baseline {base.value:.6g} + {tolerance:.0%}")
        elif base.kind == "nees":
            d_new, d_base = _inconsistency(fig.value, fig.dof), _inconsistency(base.value, base.dof)
            if d_new > d_base * (1.0 + tolerance):
                lines.append(f"{name}: {fig.value:.4g} is {d_new:.3g}x from its dof {fig.dof} against "
                             f"{d_base:.3g}x (baseline {base.value:.4g}) + {tolerance:.0%}")
    return lines


def parse_tolerance(text: str) -> float:
    """'10%' -> 0.1, '0.1' -> 0.1; ValueError for a negative or unreadable tolerance."""
    value = float(text[:-1]) / 100.0 if text.endswith("%") else float(text)
    if not value >= 0.0:
        raise ValueError(text)
    return value
