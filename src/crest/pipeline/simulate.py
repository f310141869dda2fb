"""``crest simulate``: point loads -> a complete synthetic dataset with known truth.

Reads ``LOADS.csv`` (``case, load, s_mm, fx_N, fy_N``; components in the robot's local
normal plane at ``s``) and a ``crest.toml``; the simulator of the config's kind
(:mod:`crest.kinds`; rod-image: :mod:`crest.pipeline.simulate_rod`, tendon-tracker:
:mod:`crest.pipeline.simulate_tendon`) solves each case on a finer grid than estimation
uses and writes the dataset folder atomically (built beside the target, renamed into place).
"""

from __future__ import annotations

from ..kinds import get_kind, kinds_with
from ..schemas import CrestInputError, load_config
from ..synth import RenderOptions


def simulate(loads_csv, config_path, out, *, options: RenderOptions = RenderOptions(), seed: int = 0, overwrite: bool = False, log=print, tracker_noise_mm: float = 0.2, tension_noise_N: float = 0.05):
    """Build the dataset folder ``out``; returns the list of ``(case, reason)`` failures.

    ``options`` (the rendered images) apply to kind rod-image only, ``tracker_noise_mm`` /
    ``tension_noise_N`` to kind tendon-tracker only.
    """
    cfg = load_config(config_path)
    kind = get_kind(cfg.kind)
    if kind.simulate is None:
        raise CrestInputError(config_path, f"simulate supports kind {' or '.join(kinds_with('simulate'))}, got {cfg.kind!r}", field="[dataset] kind")
    return kind.simulate(cfg, loads_csv, config_path, out, options=options, seed=seed, overwrite=overwrite, log=log, tracker_noise_mm=tracker_noise_mm, tension_noise_N=tension_noise_N)
