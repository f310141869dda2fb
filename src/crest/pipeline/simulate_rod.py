"""``crest simulate`` for kind rod-image: point loads -> images of a rod with known truth.

Reads ``LOADS.csv`` (``case, load, s_mm, fx_N, fy_N``; components in the rod's
local normal plane at ``s``) and a ``crest.toml``; solves each case's free-tip
cantilever with a finer grid than estimation uses, and writes the dataset
folder atomically (built beside the target, renamed into place).  Run through the
kind-agnostic :func:`crest.pipeline.simulate.simulate` (kind rod-image's entry in
:mod:`crest.kinds`).
"""

from __future__ import annotations

import shutil
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..mechanics import PointLoads, solve_cantilever
from ..schemas import TRUE_SHAPES_COLUMNS, TRUTH_COLUMNS, Config, CrestInputError, pixel_from_base, typed_frame
from ..synth import RenderOptions, encode_image, render_rod_image
from ..synth._render import HEIGHT, WIDTH
from .._files import atomic_write_csv, atomic_write_parquet, atomic_write_text, staged_directory
from ._simulation import inputs_digest, read_loads

#: RK4 steps between loads for ground truth (4x estimation's default; converged to ~1e-10 L)
TRUTH_STEPS = 192
#: spacing of ``true_shapes.parquet`` [m] (contract: at most 0.5 mm)
TRUE_SHAPE_SPACING = 0.25e-3
#: spacing of the centreline handed to the renderer [m]
RENDER_SPACING = 0.02e-3


@dataclass
class SimulatedCase:
    case: str
    s: np.ndarray  # (K,) load locations [m]
    F_local: np.ndarray  # (K, 3)
    n0: np.ndarray
    m0: np.ndarray
    solution: object


def solve_case(cfg: Config, case: str, loads: pd.DataFrame) -> SimulatedCase:
    rod = cfg.rod.rod()
    s = loads["s_mm"].to_numpy(float) * 1e-3
    F = np.zeros((len(s), 3))
    F[:, 0] = loads["fx_N"].to_numpy(float)
    F[:, 1] = loads["fy_N"].to_numpy(float)
    res = solve_cantilever(rod, [(PointLoads(s=s, F=F, frame="local"), np.zeros(0))], steps=TRUTH_STEPS)
    if not res.converged[0]:
        raise RuntimeError(f"the rod model did not converge (tip residual {res.residual[0]:.2e}); loads too large for a static solution?")
    return SimulatedCase(case=case, s=s, F_local=F, n0=res.n0[0], m0=res.m0[0], solution=res.solution)


def pegs_for(sim: SimulatedCase, rod_diameter: float, peg_radius: float):
    """Peg discs that push on the rod: centred behind each load, touching the rod."""
    pegs = []
    if len(sim.s) == 0:
        return pegs
    sol = sim.solution
    idx = [int(np.argmin(np.abs(sol.s[0] - si))) for si in sim.s]
    for k, j in enumerate(idx):
        p = sol.p[0, j]
        F = sol.R[0, j] @ sim.F_local[k]
        Fp = np.array([F[0], 0.0, F[2]])
        if np.linalg.norm(Fp) == 0:
            continue
        d = Fp / np.linalg.norm(Fp)
        pegs.append((p - d * (0.5 * rod_diameter + peg_radius), peg_radius))
    return pegs


def simulate_rod(cfg, loads_csv, config_path, out, *, options: RenderOptions = RenderOptions(), seed: int = 0, overwrite: bool = False, log=print):
    """Build the dataset folder ``out`` of a rod-image config ``cfg`` (parsed from ``config_path``);
    returns the list of ``(case, reason)`` failures."""
    cases = read_loads(loads_csv, cfg.rod.length)
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise CrestInputError(out, "output folder exists and is not empty (pass --overwrite to replace it)")
    L = cfg.rod.length
    from ..synth._camera_sim import rig_for

    rig = rig_for(cfg, config_path)  # [simulate.camera]: a real camera (None: the frontal one)
    failures = []
    truth_rows, shape_frames, case_rows = [], [], []
    with staged_directory(out, overwrite=True) as stage:
        (stage / "images").mkdir()
        s_true = np.linspace(0.0, L, int(np.ceil(L / TRUE_SHAPE_SPACING)) + 1)
        s_render = np.linspace(0.0, L, int(np.ceil(L / RENDER_SPACING)) + 1)
        for case, loads in cases.items():
            try:
                sim = solve_case(cfg, case, loads)
            except (RuntimeError, ValueError) as e:
                failures.append((case, str(e)))
                log(f"simulate: {case}: {e}")
                continue
            p = sim.solution.positions_at(s_true)[0]
            shape_frames.append(pd.DataFrame({"case": case, "s_mm": s_true * 1e3, "x_mm": p[:, 0] * 1e3, "y_mm": p[:, 1] * 1e3, "z_mm": p[:, 2] * 1e3}))
            for k, (si, F) in enumerate(zip(sim.s, sim.F_local), start=1):
                truth_rows.append({"case": case, "load": k, "s_mm": si * 1e3, "magnitude_N": float(np.linalg.norm(F))})
            truth_rows.append({"case": case, "load": 0, "s_mm": np.nan, "magnitude_N": float(np.linalg.norm(sim.n0))})
            case_rows.append({"case": case, "role": "test", "n_loads": len(sim.s)})
            centre = sim.solution.positions_at(s_render)[0]
            px = pixel_from_base(cfg.camera, centre) if rig is None else rig.pixel_from_base(centre)
            if px[:, 0].min() < 0 or px[:, 0].max() > WIDTH - 1 or px[:, 1].min() < 0 or px[:, 1].max() > HEIGHT - 1:
                log(f"simulate: warning: {case}: the rod leaves the {WIDTH}x{HEIGHT} frame")
            pegs = pegs_for(sim, cfg.rod.diameter, options.peg_radius_mm * 1e-3)
            case_seed = zlib.crc32(f"{seed}:{case}".encode())
            if rig is None:
                img = render_rod_image(cfg.camera, cfg.rod.diameter, centre, pegs, options, seed=case_seed)
            else:
                img = rig.render_rod(cfg.rod.diameter, centre, pegs, options, seed=case_seed)
            data, ext = encode_image(img, options)
            (stage / "images" / f"{case}{ext}").write_bytes(data)
        if rig is None:
            shutil.copyfile(config_path, stage / "crest.toml")
        else:
            from ..synth._camera_sim import dataset_config, toml_text, write_calibration_images

            if rig.calibration:
                write_calibration_images(stage, cfg, rig, options, seed, lambda im: encode_image(im, RenderOptions())[0])
            atomic_write_text(stage / "crest.toml", toml_text(dataset_config(cfg, rig, None)))
        atomic_write_csv(pd.DataFrame(case_rows, columns=["case", "role", "n_loads"]), stage / "cases.csv")
        truth = typed_frame(pd.DataFrame(truth_rows, columns=list(TRUTH_COLUMNS)), TRUTH_COLUMNS)
        atomic_write_csv(truth, stage / "truth.csv")
        shapes = pd.concat(shape_frames, ignore_index=True) if shape_frames else pd.DataFrame(columns=list(TRUE_SHAPES_COLUMNS))
        made_by = inputs_digest(loads_csv, config_path, seed=seed, options=options)
        atomic_write_parquet(typed_frame(shapes, TRUE_SHAPES_COLUMNS), stage / "true_shapes.parquet", inputs_digest=made_by)
    return failures
