"""``crest.toml`` for kind ``pcr`` (a six-rod Stewart-Gough parallel continuum robot), in SI.

Every section and key is optional; the defaults are the dissertation's robot
(§2.3) and sensors.  Documented in docs/pcr.md::

    [robot]
    rod_length_mm = 300.0
    rod_diameter_mm = 1.4
    youngs_modulus_gpa = 207.0
    shear_modulus_gpa = 79.0
    base_radius_mm = 120.0         # actuator (rod base) circle
    base_half_angle_deg = 18.6     # rods at +-this about 0, 120, 240 deg
    plate_radius_mm = 110.0        # end-effector attachment circle
    plate_half_angle_deg = 10.0    # rods at +-this about the plate pair centres
    plate_rotation_deg = 60.0      # plate pair centres rotated from the base pairs

    [sensors]                      # one-sigma noise
    load_cell_N = 0.5
    actuator_mm = 0.3
    tracker_mm = 0.2

    [calibrate]
    youngs_modulus_bounds_gpa = [20.0, 400.0]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ._config_base import _check_sections, _check_keys, _num, _table, _vec
from ._errors import CrestInputError

KIND = "pcr"

_ROBOT_KEYS = {
    # key: (PCR field, file unit -> SI factor, default in file units)
    "rod_length_mm": ("L", 1e-3, 300.0),
    "rod_diameter_mm": ("diameter", 1e-3, 1.4),
    "youngs_modulus_gpa": ("E", 1e9, 207.0),
    "shear_modulus_gpa": ("G", 1e9, 79.0),
    "base_radius_mm": ("base_radius", 1e-3, 120.0),
    "base_half_angle_deg": ("base_half_angle", math.pi / 180, 18.6),
    "plate_radius_mm": ("plate_radius", 1e-3, 110.0),
    "plate_half_angle_deg": ("plate_half_angle", math.pi / 180, 10.0),
    "plate_rotation_deg": ("plate_rotation", math.pi / 180, 60.0),
}


@dataclass(frozen=True)
class PCRRobotConfig:
    """Geometry and material, SI (the fields of :class:`crest.mechanics.PCR`)."""

    L: float
    diameter: float
    E: float
    G: float
    base_radius: float
    base_half_angle: float
    plate_radius: float
    plate_half_angle: float
    plate_rotation: float

    def robot(self, E: float | None = None):
        """The :class:`crest.mechanics.PCR` of this config (optionally with another ``E`` [Pa])."""
        from ..mechanics import PCR

        kw = {k: getattr(self, k) for k in self.__dataclass_fields__}
        if E is not None:
            kw["E"] = float(E)
        return PCR(**kw)


@dataclass(frozen=True)
class PCRSensorConfig:
    load_cell: float = 0.5  # N
    actuator: float = 0.3e-3  # m
    tracker: float = 0.2e-3  # m


@dataclass(frozen=True)
class PCRCalibrateConfig:
    E_bounds: tuple = (20e9, 400e9)  # Pa


@dataclass(frozen=True)
class PCRConfig:
    """A parsed ``crest.toml`` of kind ``pcr``."""

    path: Path
    kind: str
    name: str
    robot: PCRRobotConfig
    sensors: PCRSensorConfig = field(default_factory=PCRSensorConfig)
    calibrate: PCRCalibrateConfig = field(default_factory=PCRCalibrateConfig)
    raw: dict = field(default_factory=dict, repr=False, compare=False)


def _robot(file, t) -> PCRRobotConfig:
    sec = "robot"
    _check_keys(file, sec, t, set(_ROBOT_KEYS))
    vals = {}
    for key, (name, unit, default) in _ROBOT_KEYS.items():
        angle = key.endswith("_deg")
        v = _num(file, sec, key, t.get(key, default), positive=not angle)
        if angle and not -90.0 < v < 90.0:
            raise CrestInputError(file, f"must be within (-90, 90) degrees, got {v:g}", field=f"[{sec}] {key}")
        vals[name] = v * unit
    if vals["diameter"] >= vals["L"]:
        raise CrestInputError(file, f"rod diameter {vals['diameter'] * 1e3:g} mm is not smaller than its length {vals['L'] * 1e3:g} mm (units?)", field=f"[{sec}] rod_diameter_mm")
    return PCRRobotConfig(**vals)


def _sensors(file, t) -> PCRSensorConfig:
    sec = "sensors"
    _check_keys(file, sec, t, {"load_cell_N", "actuator_mm", "tracker_mm"})
    d = PCRSensorConfig()
    return PCRSensorConfig(
        load_cell=_num(file, sec, "load_cell_N", t.get("load_cell_N", d.load_cell), nonneg=True),
        actuator=_num(file, sec, "actuator_mm", t.get("actuator_mm", d.actuator * 1e3), nonneg=True) * 1e-3,
        tracker=_num(file, sec, "tracker_mm", t.get("tracker_mm", d.tracker * 1e3), nonneg=True) * 1e-3,
    )


def _calibrate(file, t) -> PCRCalibrateConfig:
    sec = "calibrate"
    _check_keys(file, sec, t, {"youngs_modulus_bounds_gpa"})
    if "youngs_modulus_bounds_gpa" not in t:
        return PCRCalibrateConfig()
    lo, hi = _vec(file, sec, "youngs_modulus_bounds_gpa", t["youngs_modulus_bounds_gpa"], 2, positive=True)
    if lo >= hi:
        raise CrestInputError(file, f"lower bound {lo:g} is not below the upper bound {hi:g}", field=f"[{sec}] youngs_modulus_bounds_gpa")
    return PCRCalibrateConfig(E_bounds=(lo * 1e9, hi * 1e9))


def parse_pcr(file, data, name) -> PCRConfig:
    """The ``KIND_PARSERS`` entry for kind ``pcr``."""
    _check_sections(file, data, KIND, {"contract", "dataset", "robot", "sensors", "calibrate"})
    return PCRConfig(
        path=Path(file),
        kind=KIND,
        name=name,
        robot=_robot(file, _table(file, data, "robot", required=False)),
        sensors=_sensors(file, _table(file, data, "sensors", required=False)),
        calibrate=_calibrate(file, _table(file, data, "calibrate", required=False)),
        raw=data,
    )
