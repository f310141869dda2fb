"""The virtual bench of dissertation Tables 4.2-4.4: inputs for ``crest simulate`` (kind tendon-tracker).

Load locations and magnitudes are the tables' (load-cell readings, true
locations).  The tables give the actuation as an actuator *stroke* in cm with
no published stroke-to-tension mapping, so each stroke is mapped to a tension
by a documented linear law chosen to span small to large bends:

* 1-DoF (40 cm, 1.4 mm backbone, tendon at 7 mm, rho = 0.144 kg/m): the
  tendon moment that holds the robot straight against gravity at the base is
  ``rho g L^2 / 2 / r = 16.1 N``; ``tau = 16 N + 1.2 N/cm x stroke`` maps the
  tables' strokes -11.5 ... 14.5 cm to 2.2 ... 33.4 N, from sagging under its
  own weight (~12 cm at the tip) to curled ~100 degrees up.
* 2-DoF (55 cm, 2.5 mm backbone -- the dissertation does not give it; a
  1.4 mm backbone would sag more than its own length --,
  tendons at 25 mm on orthogonal sides, rho = 0.252 kg/m): ``tau1 = 5 N +
  0.5 N/cm x stroke1`` (10-20 N for the tables' 10-30 cm) and ``tau2 = 0.4
  N/cm x stroke2`` (0-8 N).

In-plane loads push along -x (the plane of gravity, gravity along -x);
out-of-plane loads along +y.  The tables give no directions: on the 1.4 mm
backbone the double loads of Table 4.3 (up to 9.6 N at 10 cm) would fold the
robot over if they pushed the same way, so the second load of a double case
pushes the opposite way (an S-shaped bend).  For the 2-DoF table (no plane
given) the loads alternate in / out of plane.  Calibration poses are gravity-only cases with
``role = calibration``.  :func:`paired_plane_inputs` builds the in-plane / out-of-plane
comparison: every single-load row once in each plane.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .._files import atomic_write_csv, atomic_write_text

# (stroke cm, [(magnitude N, location cm), ...], plane)
TABLE_4_2 = [
    (-11.5, [(0.06, 30)], "in"), (-11.5, [(1.2, 10)], "in"), (-5, [(3.9, 10)], "in"),
    (-5, [(0.5, 30)], "in"), (5, [(0.7, 10)], "in"), (5, [(2.5, 10)], "in"),
    (-11.5, [(0.6, 30)], "out"), (-11.5, [(1.4, 10)], "out"), (0, [(4.2, 10)], "out"), (0, [(0.7, 30)], "out"),
]
TABLE_4_3 = [
    (0, [(3.3, 20), (1.9, 30)], "in"), (0, [(5.0, 30), (2.9, 20)], "in"),
    (5, [(2.2, 10), (1.6, 30)], "in"), (5, [(9.6, 10), (2.5, 30)], "in"),
    (0, [(3.2, 25), (1.9, 40)], "out"), (0, [(1.52, 25), (0.72, 40)], "out"),
    (5, [(5.6, 10), (0.9, 35)], "out"), (14.5, [(0.8, 40), (0.4, 25)], "out"),
]
# ((stroke1, stroke2) cm, loads)
TABLE_4_4 = [
    ((25, 0), [(1.17, 14)]), ((15, 5), [(1.39, 28)]), ((30, 0), [(5.21, 21)]), ((20, 20), [(1.59, 21)]),
    ((30, 5), [(5.57, 21)]), ((20, 10), [(1.01, 21)]), ((30, 5), [(2.87, 21), (0.49, 52)]), ((10, 0), [(1.96, 35), (1.09, 55)]),
]
#: calibration tensions [N]; the first pose has the tendon(s) slack (gravity alone): a
#: measured tension of 0 carries no tension noise, which pins rho (with tensions
#: alone, rho trades against the 0.05 N tension noise by ~1 %)
CAL_1DOF = [0.0, 2.0, 5.0, 9.0, 14.0, 20.0, 27.0]
CAL_2DOF = [(0.0, 0.0), (5.0, 0.0), (10.0, 3.0), (15.0, 0.0), (12.0, 6.0), (18.0, 4.0), (20.0, 8.0)]


def tension_1dof(stroke_cm):
    return 16.0 + 1.2 * stroke_cm


def tension_2dof(stroke1_cm, stroke2_cm):
    return 5.0 + 0.5 * stroke1_cm, 0.4 * stroke2_cm


def _disks(L_mm):
    return [round(L_mm * k / 9, 4) for k in range(1, 10)]


def published_density(robot: str) -> float:
    """The dissertation's calibrated linear density of ``robot`` [kg/m] (``published/tendon_density.csv``):
    the bench simulates with it, crest calibrate has to find it."""
    from ..report._published import published

    return float(published("tendon_density").set_index("robot").loc[robot, "linear_density"])


def config_text(robot: str) -> str:
    if robot == "1dof":
        L, d, rho, tendons = 400.0, 1.4, published_density("1dof"), [("t1", 7.0, 0.0, 400.0)]
    elif robot == "2dof":
        L, d, rho = 550.0, 2.5, published_density("2dof")
        tendons = [("t1", 25.0, 0.0, 550.0), ("t2", 25.0, 90.0, _disks(550.0)[4])]
    else:
        raise ValueError(robot)
    lines = [
        "contract = 1", "", "[dataset]", 'kind = "tendon-tracker"', f'name = "tendon-{robot}"', "", "[robot]",
        f"length_mm = {L}", f"backbone_diameter_mm = {d}", "youngs_modulus_gpa = 207.0", "shear_modulus_gpa = 79.0",
        f"linear_density_kg_per_m = {rho}", "gravity_m_per_s2 = [-9.81, 0.0, 0.0]",
        f"disks_mm = [{', '.join(f'{x:g}' for x in _disks(L))}]",
    ]
    for name, off, ang, end in tendons:
        lines += ["", "[[robot.tendons]]", f'name = "{name}"', f"offset_mm = {off}", f"angle_deg = {ang}", f"end_mm = {end:g}"]
    return "\n".join(lines) + "\n"


def bench_inputs(robot: str, tables=None, calibration: bool = True):
    """``(loads, tensions, cases)`` DataFrames for ``crest simulate``.

    ``robot`` is ``"1dof"`` (``tables`` from ``"4.2", "4.3"``) or ``"2dof"`` (``"4.4"``).
    """
    loads, tens, cases = [], [], []
    if robot == "1dof":
        tables = tables or ("4.2", "4.3")
        rows = []
        if "4.2" in tables:
            rows += [("single", r) for r in TABLE_4_2]
        if "4.3" in tables:
            rows += [("double", r) for r in TABLE_4_3]
        counter = {}
        for kind, (stroke, lds, plane) in rows:
            counter[kind] = counter.get(kind, 0) + 1
            case = f"{kind}-{plane}-{counter[kind]:02d}"
            for k, (F, s_cm) in enumerate(lds, start=1):
                sign = 1.0 if k == 1 else -1.0
                loads.append((case, k, s_cm * 10.0, -sign * F if plane == "in" else 0.0, sign * F if plane == "out" else 0.0))
            tens.append((case, "t1", tension_1dof(stroke)))
            cases.append((case, "test", len(lds), kind, plane, stroke))
        if calibration:
            for i, t in enumerate(CAL_1DOF, start=1):
                case = f"cal-{i:02d}"
                loads.append((case, 0, np.nan, 0.0, 0.0))
                tens.append((case, "t1", t))
                cases.append((case, "calibration", 0, "calibration", "", np.nan))
    elif robot == "2dof":
        for i, ((a1, a2), lds) in enumerate(TABLE_4_4, start=1):
            case = f"dof2-{i:02d}"
            planes = []
            for k, (F, s_cm) in enumerate(lds, start=1):
                plane = "in" if (i + k) % 2 == 0 else "out"
                planes.append(plane)
                loads.append((case, k, s_cm * 10.0, -F if plane == "in" else 0.0, F if plane == "out" else 0.0))
            t1, t2 = tension_2dof(a1, a2)
            tens += [(case, "t1", t1), (case, "t2", t2)]
            cases.append((case, "test", len(lds), "single" if len(lds) == 1 else "double", "/".join(planes), a1))
        if calibration:
            for i, (t1, t2) in enumerate(CAL_2DOF, start=1):
                case = f"cal-{i:02d}"
                loads.append((case, 0, np.nan, 0.0, 0.0))
                tens += [(case, "t1", t1), (case, "t2", t2)]
                cases.append((case, "calibration", 0, "calibration", "", np.nan))
    else:
        raise ValueError(robot)
    return (
        pd.DataFrame(loads, columns=["case", "load", "s_mm", "fx_N", "fy_N"]),
        pd.DataFrame(tens, columns=["case", "tendon", "tension_N"]),
        pd.DataFrame(cases, columns=["case", "role", "n_loads", "table_kind", "plane", "stroke_cm"]),
    )


def paired_plane_inputs(robot: str):
    """``(loads, tensions, cases)`` of the in-plane / out-of-plane comparison.

    Every single-load row of Table 4.2 (``"1dof"``) or 4.4 (``"2dof"``), twice:
    the same load, location and actuation pushing in the plane of gravity
    (``-x``, case ``pair-NN-in``) and out of it (``+y``, ``pair-NN-out``) -- a
    paired design, so the comparison sees the load's direction alone (the
    tables' own in/out split mixes directions with different locations and
    poses).  With the calibration poses of :func:`bench_inputs`, so the
    estimates use a calibrated density and registration as the bench's do.
    """
    if robot == "1dof":
        rows = [(stroke, lds[0]) for stroke, lds, _ in TABLE_4_2]
        tension = lambda st: [("t1", tension_1dof(st))]  # noqa: E731
    elif robot == "2dof":
        rows = [(st, lds[0]) for st, lds in TABLE_4_4 if len(lds) == 1]
        tension = lambda st: list(zip(("t1", "t2"), tension_2dof(*st)))  # noqa: E731
    else:
        raise ValueError(robot)
    loads, tens, cases = [], [], []
    for i, (stroke, (F, s_cm)) in enumerate(rows, start=1):
        for plane in ("in", "out"):
            case = f"pair-{i:02d}-{plane}"
            loads.append((case, 1, s_cm * 10.0, -F if plane == "in" else 0.0, F if plane == "out" else 0.0))
            tens += [(case, t, v) for t, v in tension(stroke)]
            cases.append((case, "test", 1, "single", plane, stroke if np.ndim(stroke) == 0 else stroke[0]))
    cal = [df[df["case"].str.startswith("cal-")] for df in bench_inputs(robot)]
    return tuple(
        pd.concat([pd.DataFrame(rows, columns=c.columns), c], ignore_index=True)
        for rows, c in zip((loads, tens, cases), cal)
    )


def write_bench_inputs(folder, robot: str, tables=None, calibration: bool = True, only=None, paired: bool = False) -> Path:
    """Write ``crest.toml``, ``LOADS.csv``, ``tensions.csv``, ``cases.csv`` into ``folder``; returns LOADS.csv.

    ``only``: optional list of case ids to keep (plus the calibration cases);
    ``paired``: the in-plane / out-of-plane comparison instead
    (:func:`paired_plane_inputs`).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    loads, tens, cases = paired_plane_inputs(robot) if paired else bench_inputs(robot, tables, calibration)
    if only is not None:
        keep = set(only) | set(cases["case"][cases["role"] == "calibration"])
        loads, tens, cases = (df[df["case"].isin(keep)] for df in (loads, tens, cases))
    atomic_write_text(folder / "crest.toml", config_text(robot))
    atomic_write_csv(loads, folder / "LOADS.csv")
    atomic_write_csv(tens, folder / "tensions.csv")
    atomic_write_csv(cases, folder / "cases.csv")
    return folder / "LOADS.csv"


def hide_density(dataset) -> None:
    """Comment out ``linear_density_kg_per_m`` in ``DATASET/crest.toml``.

    The simulator needs the true density to apply gravity; a lab's dataset does not know it,
    and ``crest estimate`` prefers the config's density over ``DIR/calibration.parquet``. So a
    bench dataset that is to be judged as a lab's would be keeps the value only as a comment,
    and the estimates use what ``crest calibrate`` found.
    """
    path = Path(dataset) / "crest.toml"
    lines = path.read_text().splitlines()
    out = [f"# {ln.strip()}  (simulated with it; left to crest calibrate)" if ln.strip().startswith("linear_density_kg_per_m") else ln for ln in lines]
    atomic_write_text(path, "\n".join(out) + "\n")


def simulate_bench(folder, robot: str, dataset, *, seed: int = 0, log=None, **inputs) -> Path:
    """The bench dataset as a lab would have it: inputs written to ``folder``, simulated into
    ``dataset`` (overwritten), the true density hidden (:func:`hide_density`). ``inputs`` go to
    :func:`write_bench_inputs`. Returns ``dataset``."""
    from ..pipeline.simulate import simulate

    loads = write_bench_inputs(folder, robot, **inputs)
    failures = simulate(loads, loads.with_name("crest.toml"), dataset, log=log or (lambda m: None), overwrite=True, seed=seed)
    if failures:
        raise RuntimeError(f"the {robot} bench did not simulate: {failures}")
    hide_density(dataset)
    return Path(dataset)
