"""Dataset contract: ``crest.toml`` models, CSV readers, Parquet table schemas.

The CSV readers and table schemas (pandas) and the camera model (numpy) load on
first use (PEP 562 module ``__getattr__``), so that ``crest --help`` and a config
check do not pay for importing pandas (~0.25 s).
"""

from importlib import import_module

from ._config import CONTRACT, CONTRACTS, CameraConfig, Config, EstimateConfig, RodConfig, SegmentConfig, load_config, parse_config
from ._errors import CrestInputError

_LAZY = {
    "base_from_pixel": "._camera",
    "pixel_from_base": "._camera",
    "FAILURES_COLUMNS": "._tables",
    "SHAPES_COLUMNS": "._tables",
    "TRUE_SHAPES_COLUMNS": "._tables",
    "TRUTH_COLUMNS": "._tables",
    "check_case_id": "._tables",
    "check_case_ids": "._tables",
    "formula_safe": "._tables",
    "n_loads_column": "._tables",
    "n_loads_value": "._tables",
    "read_csv": "._tables",
    "typed_frame": "._tables",
}


def __getattr__(name):
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(__all__)


__all__ = [
    "CONTRACT",
    "CONTRACTS",
    "FAILURES_COLUMNS",
    "SHAPES_COLUMNS",
    "TRUE_SHAPES_COLUMNS",
    "TRUTH_COLUMNS",
    "CameraConfig",
    "Config",
    "CrestInputError",
    "EstimateConfig",
    "RodConfig",
    "SegmentConfig",
    "base_from_pixel",
    "check_case_id",
    "check_case_ids",
    "formula_safe",
    "n_loads_column",
    "n_loads_value",
    "pixel_from_base",
    "load_config",
    "parse_config",
    "read_csv",
    "typed_frame",
]
