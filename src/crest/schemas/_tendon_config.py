"""``crest.toml`` for kind ``tendon-tracker`` (contract section "kind tendon-tracker"), in SI.

Sections: ``[dataset]``, ``[robot]`` with ``[[robot.tendons]]`` (contract), and
the optional ``[estimate]`` and ``[tracker]`` (crest's own, documented in
docs/tendon.md)::

    [estimate]
    method = "gaussian"        # the only load parameterization for this kind (eq. 4.3)
    n_loads = 1                # Gaussians per case (cases.csv n_loads overrides)
    solver = "ekf"             # ekf (eq. 4.2) | lm

    [tracker]
    sigma_mm = 0.2             # marker noise, 1 sigma (weights of eq. 4.1)
    registration_mm = 5.0      # prior 1 sigma of the tracker-to-base translation
    registration_deg = 2.0     # prior 1 sigma of its rotation
    format = "crest"           # contract 2: crest (tracker.csv) | motive (tracker/<case>.csv)
    units = "mm"               # contract 2, crest format: mm | m
    base_markers_mm = { b1 = [30.0, 0.0, -5.0], ... }   # contract 2: >= 3 markers on the base
    registration_max_mm = 1.0  # a base marker further than this from its registered position fails the case
    base_fixed = true          # the base and the tracker stay put between cases: one registration for all
                               # (pooled over every consistent case; a case whose base moved keeps its own)
    spread_max_mm = 1.0        # motive: a marker whose frames spread (RMS) more than this is a warning
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from ._config_base import N_LOADS_MAX, _check_sections, RodConfig, _check_keys, _num, _req, _table, _vec
from ._errors import CrestInputError

KIND = "tendon-tracker"
#: ``[tracker]`` keys of contract 2 ("kind tendon-tracker: a real tracker")
CONTRACT2_TRACKER_KEYS = ("format", "units", "base_markers_mm")


@dataclass(frozen=True)
class TendonSpec:
    name: str
    offset: float  # m
    angle: float  # rad
    end: float  # m


@dataclass(frozen=True)
class TendonRobotConfig:
    length: float  # m
    diameter: float  # m
    E: float  # Pa
    G: float  # Pa
    linear_density: float | None  # kg/m, None: calibrate
    gravity: tuple  # m/s^2, base frame
    disks: tuple  # m
    tendons: tuple  # TendonSpec

    @property
    def rod_config(self) -> RodConfig:
        return RodConfig(length=self.length, diameter=self.diameter, E=self.E, G=self.G, I=math.pi * self.diameter**4 / 64)

    def robot(self):
        """The :class:`crest.mechanics.TendonRobot` of this config."""
        from ..mechanics import Tendon, TendonRobot

        return TendonRobot(
            rod=self.rod_config.rod(),
            disks=self.disks,
            tendons=tuple(Tendon(offset=t.offset, angle=t.angle, end=t.end, name=t.name) for t in self.tendons),
            a_g=self.gravity,
        )

    @property
    def tendon_names(self) -> tuple:
        return tuple(t.name for t in self.tendons)


@dataclass(frozen=True)
class TendonEstimateConfig:
    method: str = "gaussian"
    n_loads: int = 1
    solver: str = "ekf"


@dataclass(frozen=True)
class TrackerConfig:
    sigma: float = 0.2e-3  # m
    registration: float = 5e-3  # m
    registration_angle: float = math.radians(2.0)  # rad
    format: str = "crest"  # crest | motive
    units: str = "mm"  # crest format: mm | m
    base_markers: tuple = ()  # ((name, (x, y, z) m), ...) in the base frame; () = tracker.csv is in the base frame
    registration_max: float = 1e-3  # m, largest base-marker residual of a case's rigid registration
    spread_max: float = 1e-3  # m, RMS spread of a marker over a Motive take above which ingest warns
    base_fixed: bool = True  # base markers: pool the registration over the cases consistent with one

    @property
    def base_marker_names(self) -> tuple:
        return tuple(n for n, _ in self.base_markers)


@dataclass(frozen=True)
class TendonConfig:
    path: Path
    kind: str
    name: str
    robot: TendonRobotConfig
    estimate: TendonEstimateConfig = field(default_factory=TendonEstimateConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    raw: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def rod(self) -> RodConfig:
        """The backbone as a bare rod."""
        return self.robot.rod_config


def _robot(file, t):
    sec = "robot"
    _check_keys(file, sec, t, {"length_mm", "backbone_diameter_mm", "youngs_modulus_gpa", "shear_modulus_gpa", "linear_density_kg_per_m", "gravity_m_per_s2", "disks_mm", "tendons"})
    L = _num(file, sec, "length_mm", _req(file, sec, t, "length_mm"), positive=True) * 1e-3
    d = _num(file, sec, "backbone_diameter_mm", _req(file, sec, t, "backbone_diameter_mm"), positive=True) * 1e-3
    if d >= L:
        raise CrestInputError(file, f"diameter {d * 1e3:g} mm is not smaller than the length {L * 1e3:g} mm (units?)", field=f"[{sec}] backbone_diameter_mm")
    E = _num(file, sec, "youngs_modulus_gpa", _req(file, sec, t, "youngs_modulus_gpa"), positive=True) * 1e9
    G = _num(file, sec, "shear_modulus_gpa", _req(file, sec, t, "shear_modulus_gpa"), positive=True) * 1e9
    rho = None
    if "linear_density_kg_per_m" in t:
        rho = _num(file, sec, "linear_density_kg_per_m", t["linear_density_kg_per_m"], nonneg=True)
    gravity = _vec(file, sec, "gravity_m_per_s2", t.get("gravity_m_per_s2", [0.0, -9.81, 0.0]), 3)
    disks_raw = _req(file, sec, t, "disks_mm")
    if not isinstance(disks_raw, list) or not disks_raw:
        raise CrestInputError(file, f"must be a non-empty list of arc lengths in mm, got {disks_raw!r}", field=f"[{sec}] disks_mm")
    # contract 2: the first disk (marker) may sit at 0.0, on the base at the clamp
    disks = tuple(_num(file, sec, f"disks_mm[{i}]", v, nonneg=i == 0, positive=i > 0) * 1e-3 for i, v in enumerate(disks_raw))
    for i in range(1, len(disks)):
        if disks[i] <= disks[i - 1]:
            raise CrestInputError(file, f"must increase, {disks[i] * 1e3:g} mm follows {disks[i - 1] * 1e3:g} mm", field=f"[{sec}] disks_mm[{i}]")
    if disks[-1] > L * (1 + 1e-9):
        raise CrestInputError(file, f"disk at {disks[-1] * 1e3:g} mm lies beyond the length {L * 1e3:g} mm", field=f"[{sec}] disks_mm[{len(disks) - 1}]")
    tendons_raw = _req(file, sec, t, "tendons")
    if not isinstance(tendons_raw, list) or not tendons_raw or not all(isinstance(x, dict) for x in tendons_raw):
        raise CrestInputError(file, "give at least one [[robot.tendons]] table", field="[[robot.tendons]]")
    tendons, names = [], set()
    for k, td in enumerate(tendons_raw):
        tsec = f"robot.tendons[{k}]"
        _check_keys(file, tsec, td, {"name", "offset_mm", "angle_deg", "end_mm"})
        name = _req(file, tsec, td, "name")
        if not isinstance(name, str) or not name.strip():
            raise CrestInputError(file, f"must be a non-empty string, got {name!r}", field=f"[{tsec}] name")
        if name in names:
            raise CrestInputError(file, f"tendon name {name!r} used twice", field=f"[{tsec}] name")
        names.add(name)
        offset = _num(file, tsec, "offset_mm", _req(file, tsec, td, "offset_mm"), positive=True) * 1e-3
        angle = math.radians(_num(file, tsec, "angle_deg", td.get("angle_deg", 0.0)))
        end = _num(file, tsec, "end_mm", td.get("end_mm", L * 1e3), positive=True) * 1e-3
        if min(abs(end - dk) for dk in disks) > 1e-6:
            raise CrestInputError(file, f"{end * 1e3:g} mm is not one of disks_mm (a tendon terminates at a disk)", field=f"[{tsec}] end_mm")
        end = min(disks, key=lambda dk: abs(dk - end))
        tendons.append(TendonSpec(name=name, offset=offset, angle=angle, end=end))
    return TendonRobotConfig(length=L, diameter=d, E=E, G=G, linear_density=rho, gravity=gravity, disks=disks, tendons=tuple(tendons))


def _estimate(file, t):
    sec = "estimate"
    _check_keys(file, sec, t, {"method", "n_loads", "solver"})
    method = t.get("method", "gaussian")
    if method != "gaussian":
        raise CrestInputError(file, f"kind {KIND} estimates Gaussian loads (eq. 4.3): must be \"gaussian\", got {method!r}", field=f"[{sec}] method")
    n_loads = t.get("n_loads", 1)
    if isinstance(n_loads, bool) or not isinstance(n_loads, int) or not 1 <= n_loads <= N_LOADS_MAX:
        raise CrestInputError(file, f"must be an integer from 1 to {N_LOADS_MAX}, got {n_loads!r}", field=f"[{sec}] n_loads")
    solver = t.get("solver", "ekf")
    if solver not in ("ekf", "lm"):
        raise CrestInputError(file, f"must be \"ekf\" or \"lm\", got {solver!r}", field=f"[{sec}] solver")
    return TendonEstimateConfig(method=method, n_loads=n_loads, solver=solver)


#: a base-marker name must not read as a disk marker (``3``, ``disk3``) and must be usable in a CSV cell
_BASE_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]{0,63}$")
_DISK_NAME_RE = re.compile(r"^(disk)?[0-9]+$", re.IGNORECASE)


def _largest_triangle(P) -> float:
    """Largest area [m^2] of a triangle of points ``P``: 0 when they lie on one line."""
    best = 0.0
    for i in range(len(P)):
        for j in range(i + 1, len(P)):
            for k in range(j + 1, len(P)):
                u = [P[j][a] - P[i][a] for a in range(3)]
                v = [P[k][a] - P[i][a] for a in range(3)]
                c = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
                best = max(best, 0.5 * math.sqrt(sum(x * x for x in c)))
    return best


def _base_markers(file, sec, raw):
    key = f"[{sec}] base_markers_mm"
    if not isinstance(raw, dict) or len(raw) < 3:
        raise CrestInputError(file, f"must be a table of three or more markers, name = [x, y, z] in mm (base frame), got {raw!r}", field=key)
    out = []
    for name, xyz in raw.items():
        if not _BASE_NAME_RE.fullmatch(name) or _DISK_NAME_RE.fullmatch(name):
            raise CrestInputError(file, f"marker name {name!r} must start with a letter and not read as a disk marker (k or disk<k>)", field=key)
        out.append((name, tuple(v * 1e-3 for v in _vec(file, sec, f"base_markers_mm.{name}", xyz, 3))))
    if _largest_triangle([p for _, p in out]) < 1e-6:  # m^2: (1 mm)^2
        raise CrestInputError(file, "the base markers lie on one line (or on top of each other): a rigid registration needs three not in a line, spread by a few cm", field=key)
    return tuple(out)


def _tracker(file, t):
    sec = "tracker"
    _check_keys(file, sec, t, {"sigma_mm", "registration_mm", "registration_deg", "format", "units", "base_markers_mm", "registration_max_mm", "spread_max_mm", "base_fixed"})
    out = TrackerConfig()
    fmt = t.get("format", out.format)
    if fmt not in ("crest", "motive"):
        raise CrestInputError(file, f"must be \"crest\" (tracker.csv) or \"motive\" (tracker/<case>.csv), got {fmt!r}", field=f"[{sec}] format")
    units = t.get("units", out.units)
    if units not in ("mm", "m"):
        raise CrestInputError(file, f"must be \"mm\" or \"m\", got {units!r}", field=f"[{sec}] units")
    if fmt == "motive" and "units" in t:
        raise CrestInputError(file, "is for format = \"crest\" only: a Motive export states its length unit in its header", field=f"[{sec}] units")

    def mm(key, default):
        return _num(file, sec, key, t[key], positive=True) * 1e-3 if key in t else default

    sigma = mm("sigma_mm", out.sigma)
    base_fixed = t.get("base_fixed", out.base_fixed)
    if not isinstance(base_fixed, bool):
        raise CrestInputError(file, f"must be true or false, got {base_fixed!r}", field=f"[{sec}] base_fixed")
    base = _base_markers(file, sec, t["base_markers_mm"]) if "base_markers_mm" in t else ()
    reg, reg_angle = out.registration, out.registration_angle
    if base:
        # ingest registers each case through its base markers: what is left for the estimator's
        # registration unknowns is that rigid fit's own error, not a tracker frame metres away
        reg, reg_angle = base_registration_sigma(base, sigma)
    return TrackerConfig(
        sigma=sigma,
        registration=mm("registration_mm", reg),
        registration_angle=math.radians(_num(file, sec, "registration_deg", t["registration_deg"], positive=True)) if "registration_deg" in t else reg_angle,
        format=fmt,
        units=units,
        base_markers=base,
        registration_max=mm("registration_max_mm", out.registration_max),
        spread_max=mm("spread_max_mm", out.spread_max),
        base_fixed=base_fixed,
    )


#: floor of the registration prior with base markers: their surveyed base-frame positions
#: are not exact either (1 sigma: translation [m], rotation [rad])
BASE_REGISTRATION_FLOOR = (0.05e-3, math.radians(0.01))


def base_registration_sigma(base_markers, sigma) -> tuple[float, float]:
    """``(translation [m], rotation [rad])``: the largest one-sigma component of the rigid
    registration through ``base_markers`` (Kabsch with marker noise ``sigma``, at the base
    origin; :func:`crest.estimation._registration.registration_sigma`), floored by
    :data:`BASE_REGISTRATION_FLOOR`."""
    from ..estimation import registration_sigma

    rot, tr = registration_sigma([p for _, p in base_markers], sigma)
    return max(float(max(tr)), BASE_REGISTRATION_FLOOR[0]), max(float(max(rot)), BASE_REGISTRATION_FLOOR[1])


def parse_tendon_tracker(file, data, name) -> TendonConfig:
    """Parser registered in ``KIND_PARSERS`` for kind ``tendon-tracker``."""
    _check_sections(file, data, KIND, {"contract", "dataset", "robot", "estimate", "tracker"})
    robot = _robot(file, _table(file, data, "robot"))
    tracker_t = _table(file, data, "tracker", required=False)
    tracker = _tracker(file, tracker_t)
    if data.get("contract") == 1:
        # contract 2 only adds keys; a dataset that uses one says so
        for key in CONTRACT2_TRACKER_KEYS:
            if key in tracker_t:
                raise CrestInputError(file, "is a contract-2 key: set contract = 2", field=f"[tracker] {key}")
        if robot.disks[0] == 0.0:
            raise CrestInputError(file, "a disk at 0.0 (a marker on the base) is contract 2: set contract = 2", field="[robot] disks_mm[0]")
    return TendonConfig(
        path=Path(file),
        kind=KIND,
        name=name,
        robot=robot,
        estimate=_estimate(file, _table(file, data, "estimate", required=False)),
        tracker=tracker,
        raw=data,
    )
