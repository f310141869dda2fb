"""Dataset contract: ``crest.toml`` models, CSV readers, Parquet table schemas."""

from ._config import CONTRACT, CameraConfig, Config, EstimateConfig, RodConfig, SegmentConfig, load_config, parse_config
from ._camera import base_from_pixel, pixel_from_base
from ._errors import CrestInputError
from ._tables import (
    FAILURES_COLUMNS,
    SHAPES_COLUMNS,
    TRUE_SHAPES_COLUMNS,
    TRUTH_COLUMNS,
    check_case_id,
    read_csv,
    typed_frame,
)

__all__ = [
    "CONTRACT",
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
    "pixel_from_base",
    "load_config",
    "parse_config",
    "read_csv",
    "typed_frame",
]
