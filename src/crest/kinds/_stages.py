"""``crest run`` entries that several kinds share (the estimate and report stages), and the
input patterns they name."""

from __future__ import annotations

from ._registry import Stage

TOML, CASES = "DATASET/crest.toml", "DATASET/cases.csv"

ESTIMATE = Stage(
    "estimate", "crest.pipeline.estimate", "estimate",
    inputs=(TOML, CASES, "DIR/shapes.parquet", "DIR/tensions.parquet", "DIR/calibration.parquet", "DIR/registration.parquet"),
    outputs=("estimates.parquet", "fits.parquet", "distribution.parquet"),
    options=("method", "n_loads", "solver", "fourier_terms"),
)
REPORT = Stage(
    "report", "crest.pipeline.report", "report",
    inputs=(TOML, CASES, "DATASET/truth.csv", "DATASET/true_shapes.parquet", "DATASET/images/*", "DIR/*.parquet"),
    outputs=("report/**/*",),
)
