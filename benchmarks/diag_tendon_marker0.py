"""Tendon bench, the disk marker at 0.0 alone -- paired diagnostic (issue 13): base0 data (disk marker at 0.0, base frame), each test case estimated
(a) as crest does, (b) with the s = 0 marker dropped (NaN: no residual), (c) with the disk at
0.0 removed from the robot too (b's data on base1's robot). Same rho, same registration prior,
same noise on every other disk: the difference is the marker row (b vs a) / the grid (c vs b).
Variants d / e: a and b with the test cases' registration prior without REGISTRATION_DRIFT
(the calibrated sigma alone; crest simulate writes no drift between calibration and test cases).
Appends per-fit rows (column ``variant``) to OUT.csv; ratios: tendon_paired_ratios.py --col variant.

    python benchmarks/diag_tendon_marker0.py 2dof 0 35 OUT.csv"""
import sys, tempfile, time
from dataclasses import replace
from pathlib import Path
import numpy as np, pandas as pd
sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_tendon as bt
from crest.estimation._tendon import estimate_case
from crest.pipeline.calibrate import calibrate
from crest.pipeline.calibrate_tendon import case_registration, REGISTRATION_DRIFT
from crest.pipeline.estimate_tendon import _problem
from crest.pipeline.ingest import ingest, read_ingested
from crest.pipeline.simulate import simulate
from crest.schemas import load_config
from crest.mechanics._tendon import TendonRobot

robot, a, b, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), Path(sys.argv[4])
with tempfile.TemporaryDirectory() as tmp:
    root = Path(tmp)
    for seed in range(a, b + 1):
        t0 = time.process_time()
        loads = bt.write_bench_inputs(root / f"in{seed}", robot)
        bt.apply_layout(loads.with_name("crest.toml"), "base0")
        ds = root / f"ds{seed}"
        simulate(loads, loads.with_name("crest.toml"), ds, overwrite=True, log=lambda m: None, seed=seed)
        ingest(ds, log=lambda m: None)
        table, _ = calibrate(ds, log=lambda m: None)
        rho = float(table["value"].iloc[0])
        cfg = load_config(ds / "crest.toml")
        shapes, tensions = read_ingested(ds / "crest-out", n_disks=len(cfg.robot.disks))
        cases = pd.read_csv(ds / "cases.csv"); truth = pd.read_csv(ds / "truth.csv")
        priors = case_registration(cfg, ds / "crest-out", list(cases.case))
        rows = []
        for c in cases.itertuples():
            if c.role != "test":
                continue
            tr = truth[(truth.case == c.case) & (truth.load > 0)].sort_values("s_mm")
            pb = _problem(cfg, tensions[c.case], shapes[c.case], rho, int(c.n_loads), *priors[c.case])
            mk = shapes[c.case].copy(); mk[0] = np.nan
            pb_drop = replace(pb, markers=mk)
            r = pb.robot
            pb_nodisk = replace(pb, robot=TendonRobot(rod=r.rod, disks=tuple(r.disks[1:]), tendons=r.tendons, a_g=r.a_g), markers=shapes[c.case][1:])
            z0, zs = priors[c.case][0]
            drift = np.array([REGISTRATION_DRIFT[0]] * 3 + [REGISTRATION_DRIFT[1]] * 3)
            zs_nodrift = np.sqrt(np.maximum(zs**2 - drift**2, 1e-30))  # the calibrated sigma alone (the sim has no drift)
            variants = [("a_marker0", pb), ("b_dropped", pb_drop), ("c_nodisk", pb_nodisk),
                        ("d_marker0_nodrift", replace(pb, zeta_sigma=zs_nodrift)), ("e_dropped_nodrift", replace(pb_drop, zeta_sigma=zs_nodrift))]
            for variant, p in variants:
                est = estimate_case(p)
                o = np.argsort(est.s)
                rows.append(dict(seed=seed, case=c.case, K=int(c.n_loads), variant=variant,
                    mag_err=float(np.mean(np.abs(est.magnitude[o] - tr.magnitude_N.to_numpy()))),
                    loc_err_cm=float(np.mean(np.abs(est.s[o] * 1e3 - tr.s_mm.to_numpy()))) / 10,
                    mag_std=float(np.mean(est.magnitude_std)), rms_mm=est.rms * 1e3, zsig_t_mm=float(p.zsig[3:].mean() * 1e3), zeta_t_mm=np.linalg.norm(est.x[4 * int(c.n_loads) + 3: 4 * int(c.n_loads) + 6]) * 1e3))
        df = pd.DataFrame(rows).assign(rho_err=100 * (rho / load_config(loads.with_name("crest.toml")).robot.linear_density - 1))
        df.to_csv(out, mode="a", header=not out.exists(), index=False)
        print(f"{robot} seed {seed}: {time.process_time() - t0:.0f} s CPU", flush=True)
