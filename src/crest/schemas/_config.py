"""``crest.toml``: typed, validated configuration (contracts 1 and 2), converted to SI here.

Every error raised names the file and the field (``[section] key``).  This module holds
kind rod-image's parser and :func:`load_config` / :func:`parse_config`, which dispatch on
``[dataset] kind`` to the parser of each kind (:data:`KIND_PARSERS`); the field readers
every parser shares are in :mod:`._config_base` (imported by the per-kind parser modules,
which never import this one).
"""

from __future__ import annotations

import math

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # Python 3.10 (Ubuntu 22.04, ROS 2 Humble): the same parser, from PyPI
    import tomli as tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ._config_base import N_LOADS_MAX, RodConfig, _check_keys, _check_sections, _num, _req, _table, _vec
from ._errors import CrestInputError
from ._pcr_config import parse_pcr
from ._tendon_config import parse_tendon_tracker

#: the dataset contracts this crest reads (docs/datasets.md); contract 2 only adds keys to 1
CONTRACTS = (1, 2)
#: the contract crest's outputs follow (contract 2: base moment columns, Parquet metadata)
CONTRACT = 2

FOURIER_TERMS_MAX = 101  # Fourier series terms
CONFIG_MAX_BYTES = 1 << 20  # a crest.toml larger than 1 MiB is not a config (e.g. a link to /dev/zero)


@dataclass(frozen=True)
class PlaneConfig:
    """``[camera.plane]`` (contract 2): a chessboard lying in the rod's plane."""

    image: str  # path relative to the dataset folder
    inner_corners: tuple  # (per row, per column)
    square_mm: float


@dataclass(frozen=True)
class CameraConfig:
    mm_per_px: float | None  # None: the scale comes from [camera.plane]
    base_px: tuple  # (column, row)
    base_direction_deg: float
    intrinsics: str | None = None  # contract 2: OpenCV FileStorage YAML (relative to the dataset)
    calibration_images: str | None = None  # contract 2: glob of chessboard views (relative to the dataset)
    plane: PlaneConfig | None = None  # contract 2

    @property
    def real(self) -> bool:
        """Whether a camera model (lens and/or plane homography) must be built: any contract-2 key."""
        return self.plane is not None or self.intrinsics is not None or self.calibration_images is not None


#: contract-2 keys of [camera] (a contract = 1 file that uses one is refused)
CONTRACT2_CAMERA_KEYS = ("intrinsics", "calibration_images", "plane")
CONTRACT2_SEGMENT_KEYS = ("mode", "polarity")


@dataclass(frozen=True)
class SegmentConfig:
    hsv_low: tuple = (35, 60, 40)
    hsv_high: tuple = (90, 255, 255)
    mode: str = "hsv"  # contract 2: "hsv" (a painted rod) | "grey"
    polarity: str = "dark"  # contract 2, mode grey: the rod darker ("dark") or lighter ("light") than the board
    max_length_error_pct: float = 5.0  # a segmented length further than this from [rod] length_mm fails the case


@dataclass(frozen=True)
class EstimateConfig:
    method: str = "dirac"
    n_loads: int | str = 1
    fourier_terms: int = 21


@dataclass(frozen=True)
class Config:
    """A parsed ``crest.toml``."""

    path: Path
    kind: str
    name: str
    rod: RodConfig
    camera: CameraConfig | None = None
    segment: SegmentConfig = field(default_factory=SegmentConfig)
    estimate: EstimateConfig = field(default_factory=EstimateConfig)
    raw: dict = field(default_factory=dict, repr=False, compare=False)


def _rod(file, t, sec="rod"):
    _check_keys(file, sec, t, {"length_mm", "diameter_mm", "second_moment_mm4", "youngs_modulus_gpa", "shear_modulus_gpa"})
    L = _num(file, sec, "length_mm", _req(file, sec, t, "length_mm"), positive=True) * 1e-3
    E = _num(file, sec, "youngs_modulus_gpa", _req(file, sec, t, "youngs_modulus_gpa"), positive=True) * 1e9
    G = _num(file, sec, "shear_modulus_gpa", _req(file, sec, t, "shear_modulus_gpa"), positive=True) * 1e9
    if "diameter_mm" in t:
        d = _num(file, sec, "diameter_mm", t["diameter_mm"], positive=True) * 1e-3
        I = math.pi * d**4 / 64
        if "second_moment_mm4" in t:
            I = _num(file, sec, "second_moment_mm4", t["second_moment_mm4"], positive=True) * 1e-12
    elif "second_moment_mm4" in t:
        I = _num(file, sec, "second_moment_mm4", t["second_moment_mm4"], positive=True) * 1e-12
        d = (64 * I / math.pi) ** 0.25
    else:
        raise CrestInputError(file, "give diameter_mm or second_moment_mm4", field=f"[{sec}] diameter_mm")
    if d >= L:
        raise CrestInputError(file, f"diameter {d * 1e3:g} mm is not smaller than the length {L * 1e3:g} mm (units?)", field=f"[{sec}] diameter_mm")
    return RodConfig(length=L, diameter=d, E=E, G=G, I=I)


def _str(file, sec, key, value):
    if not isinstance(value, str) or not value.strip():
        raise CrestInputError(file, f"must be a non-empty string (a path relative to the dataset folder), got {value!r}", field=f"[{sec}] {key}")
    return value


def _plane(file, t):
    sec = "camera.plane"
    if not isinstance(t, dict):
        raise CrestInputError(file, "must be a table", field=f"[{sec}]")
    _check_keys(file, sec, t, {"image", "inner_corners", "square_mm"})
    inner = _req(file, sec, t, "inner_corners")
    if not (isinstance(inner, list) and len(inner) == 2 and all(isinstance(v, int) and not isinstance(v, bool) and v >= 2 for v in inner)):
        raise CrestInputError(file, f"must be two integers of at least 2 (inner corners per row and per column), got {inner!r}", field=f"[{sec}] inner_corners")
    return PlaneConfig(
        image=_str(file, sec, "image", _req(file, sec, t, "image")),
        inner_corners=tuple(inner),
        square_mm=_num(file, sec, "square_mm", _req(file, sec, t, "square_mm"), positive=True),
    )


def _camera(file, t, contract=2):
    sec = "camera"
    _check_keys(file, sec, t, {"mm_per_px", "base_px", "base_direction_deg", *CONTRACT2_CAMERA_KEYS})
    if contract == 1:
        for key in CONTRACT2_CAMERA_KEYS:
            if key in t:
                raise CrestInputError(file, "is a contract-2 key: set contract = 2", field=f"[{sec}] {key}")
    plane = _plane(file, t["plane"]) if "plane" in t else None
    if "mm_per_px" in t or plane is None:
        mm = _num(file, sec, "mm_per_px", _req(file, sec, t, "mm_per_px"), positive=True)
    else:
        mm = None
    return CameraConfig(
        mm_per_px=mm,
        base_px=_vec(file, sec, "base_px", _req(file, sec, t, "base_px"), 2),
        base_direction_deg=_num(file, sec, "base_direction_deg", t.get("base_direction_deg", 0.0)),
        intrinsics=_str(file, sec, "intrinsics", t["intrinsics"]) if "intrinsics" in t else None,
        calibration_images=_str(file, sec, "calibration_images", t["calibration_images"]) if "calibration_images" in t else None,
        plane=plane,
    )


def _segment(file, t, contract=2):
    sec = "segment"
    _check_keys(file, sec, t, {"hsv_low", "hsv_high", "max_length_error_pct", *CONTRACT2_SEGMENT_KEYS})
    if contract == 1:
        for key in CONTRACT2_SEGMENT_KEYS:
            if key in t:
                raise CrestInputError(file, "is a contract-2 key: set contract = 2", field=f"[{sec}] {key}")
    mode = t.get("mode", "hsv")
    if mode not in ("hsv", "grey"):
        raise CrestInputError(file, f"must be \"hsv\" (a painted rod) or \"grey\", got {mode!r}", field=f"[{sec}] mode")
    polarity = t.get("polarity", "dark")
    if polarity not in ("dark", "light"):
        raise CrestInputError(file, f"must be \"dark\" (the rod darker than the board) or \"light\", got {polarity!r}", field=f"[{sec}] polarity")
    if "polarity" in t and mode != "grey":
        raise CrestInputError(file, "applies to mode = \"grey\" only", field=f"[{sec}] polarity")
    out = SegmentConfig()
    lo = _vec(file, sec, "hsv_low", t["hsv_low"], 3, nonneg=True) if "hsv_low" in t else out.hsv_low
    hi = _vec(file, sec, "hsv_high", t["hsv_high"], 3, nonneg=True) if "hsv_high" in t else out.hsv_high
    for i, (a, b, top) in enumerate(zip(lo, hi, (179, 255, 255))):
        if b > top:
            raise CrestInputError(file, f"must be at most {top}, got {b:g}", field=f"[{sec}] hsv_high[{i}]")
        if a > b:
            raise CrestInputError(file, f"low {a:g} above high {b:g}", field=f"[{sec}] hsv_low[{i}]")
    tol = _num(file, sec, "max_length_error_pct", t.get("max_length_error_pct", out.max_length_error_pct), positive=True)
    return SegmentConfig(hsv_low=tuple(int(v) for v in lo), hsv_high=tuple(int(v) for v in hi), mode=mode, polarity=polarity, max_length_error_pct=tol)


def _estimate(file, t):
    sec = "estimate"
    _check_keys(file, sec, t, {"method", "n_loads", "fourier_terms"})
    method = t.get("method", "dirac")
    if method not in ("fourier", "dirac", "gaussian"):
        raise CrestInputError(file, f"must be fourier, dirac or gaussian, got {method!r}", field=f"[{sec}] method")
    n_loads = t.get("n_loads", 1)
    if n_loads != "auto" and (isinstance(n_loads, bool) or not isinstance(n_loads, int) or not 1 <= n_loads <= N_LOADS_MAX):
        raise CrestInputError(file, f"must be an integer from 1 to {N_LOADS_MAX} or \"auto\", got {n_loads!r}", field=f"[{sec}] n_loads")
    terms = t.get("fourier_terms", 21)
    if isinstance(terms, bool) or not isinstance(terms, int) or not 1 <= terms <= FOURIER_TERMS_MAX:
        raise CrestInputError(file, f"must be an integer from 1 to {FOURIER_TERMS_MAX}, got {terms!r}", field=f"[{sec}] fourier_terms")
    return EstimateConfig(method=method, n_loads=n_loads, fourier_terms=terms)


def parse_rod_image(file, data, name) -> Config:
    kind = "rod-image"
    # [simulate]: read by crest simulate only (crest.synth._camera_sim)
    _check_sections(file, data, kind, {"contract", "dataset", "rod", "camera", "segment", "estimate", "simulate"})
    return Config(
        path=Path(file),
        kind=kind,
        name=name,
        rod=_rod(file, _table(file, data, "rod")),
        camera=_camera(file, _table(file, data, "camera"), data.get("contract")),
        segment=_segment(file, _table(file, data, "segment", required=False), data.get("contract")),
        estimate=_estimate(file, _table(file, data, "estimate", required=False)),
        raw=data,
    )


#: kind -> parser ``(file, data, name) -> config``.  Each kind's config object has at least
#: ``path``, ``kind``, ``name`` and ``raw``; the kind itself (its stages) is declared in
#: :mod:`crest.kinds`, whose registry takes its parser from here (a test keeps the two in step).
KIND_PARSERS = {"rod-image": parse_rod_image, "tendon-tracker": parse_tendon_tracker, "pcr": parse_pcr}


def parse_config(data: dict, file="crest.toml"):
    """Validate a decoded ``crest.toml`` (a dict) and convert it to SI."""
    if "contract" not in data:
        raise CrestInputError(file, "is required (contract = 1)", field="contract")
    if isinstance(data["contract"], bool) or data["contract"] not in CONTRACTS:
        raise CrestInputError(file, f"this crest reads contract {' or '.join(map(str, CONTRACTS))}, got {data['contract']!r}", field="contract")
    ds = _table(file, data, "dataset")
    kind = ds.get("kind")
    if not isinstance(kind, str) or kind not in KIND_PARSERS:
        raise CrestInputError(file, f"must be one of {', '.join(KIND_PARSERS)}, got {kind!r}", field="[dataset] kind")
    name = ds.get("name", Path(file).resolve().parent.name if file else "dataset")
    if not isinstance(name, str):
        raise CrestInputError(file, f"must be a string, got {name!r}", field="[dataset] name")
    return KIND_PARSERS[kind](file, data, name)


def load_config(path) -> Config:
    """Read and validate a ``crest.toml`` file."""
    path = Path(path)
    try:
        with open(path, "rb") as f:  # at most the limit: a link to /dev/zero or a huge file is refused
            data = f.read(CONFIG_MAX_BYTES + 1)
        if len(data) > CONFIG_MAX_BYTES:
            raise CrestInputError(path, f"larger than {CONFIG_MAX_BYTES >> 20} MiB: not a crest.toml")
        text = data.decode("utf-8")
    except FileNotFoundError:
        raise CrestInputError(path, "file not found") from None
    except IsADirectoryError:
        raise CrestInputError(path, "is a directory, expected a crest.toml file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise CrestInputError(path, f"cannot read: {e}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CrestInputError(path, f"malformed TOML: {e}") from None
    return parse_config(data, path)
