"""What every kind's ``crest.toml`` parser shares: field readers that name the file and the
field (``[section] key``) in every error, the plausible ranges of numbers, and the elastic rod
(:class:`RodConfig`, SI).

The per-kind parsers (:mod:`._config` for rod-image, :mod:`._tendon_config`,
:mod:`._pcr_config`) import this module; it imports none of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ._errors import CrestInputError

#: resource limits (docs/engine.md, "Limits"): a value beyond one is refused naming the field and the bound
N_LOADS_MAX = 10  # point loads fitted per case (each adds unknowns and a fit's run time grows fast)
#: physically plausible ranges of crest.toml numbers, by key (the file's units): (low, high), inclusive
BOUNDS = {
    "length_mm": (1e-3, 1e5),  # 1 um .. 100 m
    "diameter_mm": (1e-4, 1e4),
    "backbone_diameter_mm": (1e-4, 1e4),
    "second_moment_mm4": (1e-16, 1e16),
    "youngs_modulus_gpa": (1e-6, 1e4),  # 1 kPa .. 10 000 GPa (diamond: 1 220)
    "shear_modulus_gpa": (1e-6, 1e4),
    "mm_per_px": (1e-4, 1e3),  # 0.1 um .. 1 m per pixel
    "linear_density_kg_per_m": (0.0, 1e4),
    "offset_mm": (0.0, 1e4),
    "end_mm": (0.0, 1e5),
    "base_direction_deg": (-3600.0, 3600.0),
    "angle_deg": (-3600.0, 3600.0),
}


def _num(file, sec, key, value, *, positive=False, nonneg=False):
    where = f"[{sec}] {key}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CrestInputError(file, f"must be a number, got {value!r}", field=where)
    v = float(value)
    if not math.isfinite(v):
        raise CrestInputError(file, f"must be finite, got {value!r}", field=where)
    if positive and v <= 0:
        raise CrestInputError(file, f"must be positive, got {value!r}", field=where)
    if nonneg and v < 0:
        raise CrestInputError(file, f"must not be negative, got {value!r}", field=where)
    lo, hi = BOUNDS.get(key.split("[")[0], (-math.inf, math.inf))
    if not lo <= v <= hi:
        raise CrestInputError(file, f"must be between {lo:g} and {hi:g} (crest's plausible range), got {value!r}", field=where)
    return v


def _vec(file, sec, key, value, n, **kw):
    if not isinstance(value, list) or len(value) != n:
        raise CrestInputError(file, f"must be a list of {n} numbers, got {value!r}", field=f"[{sec}] {key}")
    return tuple(_num(file, sec, f"{key}[{i}]", v, **kw) for i, v in enumerate(value))


def _table(file, data, sec, required=True):
    t = data.get(sec)
    if t is None:
        if required:
            raise CrestInputError(file, "section is missing", field=f"[{sec}]")
        return {}
    if not isinstance(t, dict):
        raise CrestInputError(file, "must be a table", field=f"[{sec}]")
    return t


#: contract-2 keys this crest does not implement yet (docs/datasets.md, "What this version implements")
_NOT_YET: set = set()


def _check_keys(file, sec, table, allowed):
    for k in table:
        if (sec, k) in _NOT_YET:
            raise CrestInputError(file, "a contract-2 key this version of crest does not implement yet; see docs/datasets.md", field=f"[{sec}] {k}")
        if k not in allowed:
            raise CrestInputError(file, f"unknown key (allowed: {', '.join(sorted(allowed))})", field=f"[{sec}] {k}")


def _check_sections(file, data, kind, allowed):
    """Top-level tables of a kind's crest.toml: anything else is a typo to report."""
    for k in data:
        if k not in allowed:
            raise CrestInputError(file, f"unknown section for kind {kind}", field=f"[{k}]")


def _req(file, sec, table, key):
    if key not in table:
        raise CrestInputError(file, "is required", field=f"[{sec}] {key}")
    return table[key]


@dataclass(frozen=True)
class RodConfig:
    """An elastic rod, SI units (file values in mm and GPa)."""

    length: float  # m
    diameter: float  # m (circular section; derived from I when only I is given)
    E: float  # Pa
    G: float  # Pa
    I: float  # m^4

    def rod(self):
        from ..mechanics import Rod

        r = self.diameter / 2
        return Rod(L=self.length, E=self.E, G=self.G, A=math.pi * r**2, I=self.I, J=2 * self.I)
