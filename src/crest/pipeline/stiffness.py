"""``crest stiffness``: the stiffness-control experiment of §2.3, in closed-loop simulation.

For each desired stiffness ``K_d`` and each series of
:func:`crest.control.dissertation_series`, the controller (the dataset's
model, E from the config, ``--model-e-gpa`` or ``DIR/calibration.parquet``)
holds the reference pose while weights are added to a "true" robot (the
config's robot, E from ``--true-e-gpa``), sensed with seeded noise.  Writes

* ``DIR/stiffness.parquet`` -- one row per (series, mass): force, tracker
  displacement (total and per axis), the controller's force estimate;
* ``DIR/stiffness_fit.parquet`` -- per series: the fitted stiffness
  (``displacement = F / k + b``), its std, the expected ``1/|K_d^-1 u|``,
  the error in percent and the largest deviation from the desired line;
* ``DIR/stiffness.png`` -- force-displacement plots in the style of Fig. 2.6.

A series the robot cannot run (unreachable pose, unholdable load) is
recorded in ``failures.parquet`` (stage ``stiffness``) and the others go on.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..control import (
    DISSERTATION_KD,
    SensorNoise,
    dissertation_series,
    expected_stiffness,
    fit_stiffness,
    run_series,
    stiffness_matrix,
)
from ..mechanics import KinetostaticsError
from ..schemas import CrestInputError, load_config, parse_config, typed_frame
from .._files import atomic_write_bytes, atomic_write_parquet
from ..engine import output_dir, record_failures
from .calibrate_pcr import calibrated_modulus

POINTS_COLUMNS = {
    "case": "string",
    "kd": "string",
    "series": "string",
    "load": "string",
    "pose": "string",
    "mass_kg": "float64",
    "force_N": "float64",
    "fx_N": "float64",
    "fy_N": "float64",
    "fz_N": "float64",
    "displacement_mm": "float64",
    "dx_mm": "float64",
    "dy_mm": "float64",
    "dz_mm": "float64",
    "estimated_force_N": "float64",
}
FIT_COLUMNS = {
    "case": "string",
    "kd": "string",
    "series": "string",
    "load": "string",
    "pose": "string",
    "expected_N_per_m": "float64",
    "stiffness_N_per_m": "float64",
    "std_N_per_m": "float64",
    "error_percent": "float64",
    "max_deviation_mm": "float64",
    "n_points": "int64",
}


@dataclass(frozen=True)
class StiffnessOptions:
    """Options of :func:`stiffness_experiment` (file units where a name says so)."""

    kd: tuple = tuple(str(k) for k in DISSERTATION_KD)  # "500" or diagonal "500:200:1000" [N/m]
    beta: float = 1.0
    alpha: float = 1.0
    true_e_gpa: float | None = None
    model_e_gpa: float | None = None
    use_calibration: bool = False
    noise: bool = True
    seed: int = 0
    settle: int = 8
    average: int | None = None  # default: 20 with noise, 1 without
    quick: bool = False  # masses 0, 0.3, 0.6 kg only


def parse_kd(text: str) -> np.ndarray:
    """``"500"`` -> 500 I; ``"500:200:1000"`` -> diag(500, 200, 1000) [N/m]."""
    parts = str(text).split(":")
    try:
        vals = [float(v) for v in parts]
    except ValueError:
        raise ValueError(f"K_d {text!r}: expected a number or three numbers joined by ':' (N/m)") from None
    if len(vals) not in (1, 3) or not all(math.isfinite(v) and v > 0 for v in vals):
        raise ValueError(f"K_d {text!r}: expected one or three positive numbers (N/m)")
    return stiffness_matrix(vals[0] if len(vals) == 1 else vals)


def _config(dataset):
    if dataset is None:
        return parse_config({"contract": 1, "dataset": {"kind": "pcr", "name": "pcr-default"}}, file="<dissertation defaults>")
    cfg = load_config(Path(dataset) / "crest.toml")
    if cfg.kind != "pcr":
        raise CrestInputError(cfg.path, f"crest stiffness needs kind \"pcr\", got {cfg.kind!r}", field="[dataset] kind")
    return cfg


def stiffness_experiment(dataset=None, out=None, options: StiffnessOptions = StiffnessOptions(), *, log=print):
    """Run the experiment; returns ``(points, fits, failures)`` and writes them to ``DIR``.

    ``dataset`` may be None (the dissertation's robot); then ``out`` is required.
    """
    if dataset is None and out is None:
        raise ValueError("give a dataset or an output folder")
    cfg = _config(dataset)
    out_dir = output_dir(dataset, out)
    kds = [(label, parse_kd(label)) for label in options.kd]
    true_E = None if options.true_e_gpa is None else options.true_e_gpa * 1e9
    model_E = None if options.model_e_gpa is None else options.model_e_gpa * 1e9
    if options.use_calibration:
        if model_E is not None:
            raise ValueError("give --model-e-gpa or --use-calibration, not both")
        model_E = calibrated_modulus(out_dir)
        if model_E is None:
            raise CrestInputError(out_dir / "calibration.parquet", "no youngs_modulus row: run crest calibrate first")
    true_robot = cfg.robot.robot(E=true_E)
    model = cfg.robot.robot(E=model_E)
    s = cfg.sensors
    noise = SensorNoise(s.load_cell, s.actuator, s.tracker) if options.noise else SensorNoise.none()
    average = options.average or (20 if options.noise else 1)
    masses = {"axial_masses": (0.0, 0.3, 0.6), "transverse_masses": (0.0, 0.3, 0.6)} if options.quick else {}
    series = dissertation_series(model, **masses)
    log(
        f"true robot E = {true_robot.E / 1e9:.4g} GPa, model E = {model.E / 1e9:.4g} GPa, beta = {options.beta:g}, "
        f"alpha = {options.alpha:g}, noise {'on' if options.noise else 'off'}"
    )
    points, fits, failures = [], [], []
    for ik, (label, K) in enumerate(kds):
        for js, ser in enumerate(series):
            case = f"kd{label.replace(':', '-')}-{ser.name}"
            rng = np.random.default_rng([options.seed, ik, js])
            try:
                rows = run_series(true_robot, model, ser, K, beta=options.beta, alpha=options.alpha, noise=noise, rng=rng, settle=options.settle, average=average)
            except (KinetostaticsError, np.linalg.LinAlgError) as e:
                failures.append((case, str(e) if isinstance(e, KinetostaticsError) else f"singular actuation Jacobian ({e})"))
                log(f"crest: {case}: {e}")
                continue
            F = np.array([r["force_N"] for r in rows])
            d = np.array([r["displacement_m"] for r in rows])
            k_exp = expected_stiffness(K, ser.direction)
            k, k_std = fit_stiffness(F, d)
            for r in rows:
                points.append(
                    {
                        "case": case, "kd": label, "series": ser.name, "load": ser.load, "pose": ser.pose,
                        "mass_kg": r["mass_kg"], "force_N": r["force_N"], "fx_N": r["fx_N"], "fy_N": r["fy_N"], "fz_N": r["fz_N"],
                        "displacement_mm": r["displacement_m"] * 1e3, "dx_mm": r["dx_m"] * 1e3, "dy_mm": r["dy_m"] * 1e3,
                        "dz_mm": r["dz_m"] * 1e3, "estimated_force_N": r["estimated_force_N"],
                    }
                )
            fits.append(
                {
                    "case": case, "kd": label, "series": ser.name, "load": ser.load, "pose": ser.pose,
                    "expected_N_per_m": k_exp, "stiffness_N_per_m": k, "std_N_per_m": k_std,
                    "error_percent": 100 * (k - k_exp) / k_exp, "max_deviation_mm": float(np.max(np.abs(d - F / k_exp))) * 1e3,
                    "n_points": len(rows),
                }
            )
            log(f"{case}: k = {k:.1f} N/m (desired {k_exp:.1f}, error {100 * (k - k_exp) / k_exp:+.2f} %)")
    pts = typed_frame(points, POINTS_COLUMNS) if points else typed_frame({}, POINTS_COLUMNS)
    fit = typed_frame(fits, FIT_COLUMNS) if fits else typed_frame({}, FIT_COLUMNS)
    from ..engine import digest_inputs

    inputs = ("crest.toml", "calibration.csv") if dataset is not None else ()  # no dataset: the dissertation's robot
    made_by = digest_inputs(dataset or out_dir, inputs, {"options": options, "model_E": model_E})
    atomic_write_parquet(pts, out_dir / "stiffness.parquet", inputs_digest=made_by)
    atomic_write_parquet(fit, out_dir / "stiffness_fit.parquet", inputs_digest=made_by)
    atomic_write_bytes(out_dir / "stiffness.png", figure_png(pts, fit))
    record_failures(out_dir, "stiffness", failures, inputs_digest=made_by)
    return pts, fit, failures


def figure_png(points: pd.DataFrame, fits: pd.DataFrame) -> bytes:
    """Fig. 2.6-style force-displacement plots (axial | transverse), PNG bytes."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4.4), dpi=120)
    axes = fig.subplots(1, 2, sharey=False)
    markers = {"nominal": "o", "translated": "s", "bent": "^"}
    kds = list(dict.fromkeys(points["kd"])) if len(points) else []
    colors = {k: f"C{i}" for i, k in enumerate(kds)}
    for ax, load in zip(axes, ("axial", "transverse")):
        sub = points[points["load"] == load]
        fmax = float(sub["force_N"].max()) if len(sub) else 1.0
        for kd in kds:
            f = fits[(fits["kd"] == kd) & (fits["load"] == load)]
            if len(f):
                k_exp = float(f["expected_N_per_m"].iloc[0])
                ax.plot([0, fmax], [0, fmax / k_exp * 1e3], "--", color=colors[kd], lw=1, label=f"desired {kd} N/m")
            for pose, g in sub[sub["kd"] == kd].groupby("pose", sort=False):
                ax.plot(g["force_N"], g["displacement_mm"], markers.get(pose, "o"), color=colors[kd], ms=4, mfc="none", label=f"{kd} N/m, {pose}")
        ax.set_title(f"{load} loads")
        ax.set_xlabel("force applied [N]")
        ax.set_ylabel("displacement [mm]")
        ax.grid(alpha=0.3)
        if len(sub):
            ax.legend(fontsize=6, ncol=2)
    fig.suptitle("Stiffness controller, closed-loop simulation (slope = 1 / stiffness)")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
