"""``crest calibrate``: the calibration of the dataset's kind -> DIR/calibration.parquet
(``parameter, value, std, unit``).

Each kind declares its calibrator in :mod:`crest.kinds` (``RobotKind.calibrate``:
``function(dataset, out=None, *, log=print) -> (table, failures)``): the camera for
rod-image (contract 2), the linear density and registration for tendon-tracker, Young's
modulus for pcr.
"""

from __future__ import annotations

from pathlib import Path

from ..kinds import get_kind, kinds_with
from ..schemas import CrestInputError, load_config


def calibrate(dataset, out=None, *, log=print):
    """Run the calibrator of the dataset's kind; returns ``(table, [(case, reason)])``."""
    cfg = load_config(Path(dataset) / "crest.toml")
    kind = get_kind(cfg.kind)
    if kind.calibrate is None:
        raise CrestInputError(cfg.path, f"crest calibrate has nothing to calibrate for kind {cfg.kind!r} (kinds: {', '.join(kinds_with('calibrate'))})", field="[dataset] kind")
    return kind.calibrate(dataset, out, log=log)
