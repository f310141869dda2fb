"""Tendon-robot benchmark: the virtual bench of Tables 4.2-4.4 and tracking-mode speed.

Builds the 1-DoF and 2-DoF virtual benches with ``crest simulate`` (tracker
noise 0.2 mm, tension noise 0.05 N, seed 0), fits the linear density with
``crest calibrate``, estimates every test case (one process, per-case wall
time), compares in-plane with out-of-plane loads on paired cases
(every single-load row in both planes, ``--seeds`` noise draws), and runs the
tracking mode (a 60-frame sequence, each frame warm-started from the last).
Prints markdown tables.

    python benchmarks/bench_tendon.py [--solver ekf|lm] [--frames 60] [--seeds 3]
    python benchmarks/bench_tendon.py --density-seeds 0-11 [--layouts base0,tracker3,tracker4]
    python benchmarks/bench_tendon.py --load-layouts base1,tracker4,tracker3 [--load-seeds 0-2] [--robots 1dof,2dof] [--rows-csv rows.csv]

``--density-seeds``: the 1-DoF density calibration alone (the 7 gravity-only poses) on
real-tracker data (contract 2, a disk marker at 0.0) per noise seed, for base-frame data
and tracker-frame data with base markers (:data:`LAYOUTS`), fitted with one shared
registration ([tracker] registration_mm / _deg prior) and as crest calibrate fits it (poses
ingest pooled: one shared unknown with the pooled Kabsch prior; ``tracker*own`` layouts: each
pose's own with its Kabsch prior), on the same ingested data.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from crest.schemas._config import tomllib  # tomli on Python 3.10
from pathlib import Path

import numpy as np
import pandas as pd

from crest.estimation._tendon import TendonProblem, estimate_case, track
from crest.mechanics import Gaussian, solve_tendon
from crest.pipeline.calibrate import calibrate
from crest.pipeline.calibrate_tendon import case_registration
from crest.pipeline.estimate_tendon import _problem
from crest.pipeline.ingest import ingest, read_ingested
from crest.pipeline.simulate import simulate
from crest.benches.tendon import config_text, write_bench_inputs
from crest.schemas import load_config, parse_config


def bench(robot, root, solver, seed=0, paired=False, layout="base1"):
    """Simulate, ingest, calibrate and estimate one bench; ``layout`` of :data:`LAYOUTS`
    (``base1``: the base-frame data of contract 1; ``tracker3`` / ``tracker4``: tracker-frame
    data registered through base markers)."""
    tag = f"{robot}-{'paired' if paired else 'tables'}-{layout}-{seed}"
    loads = write_bench_inputs(root / f"in-{tag}", robot, paired=paired)
    apply_layout(loads.with_name("crest.toml"), layout)
    ds = root / f"ds-{tag}"
    simulate(loads, loads.with_name("crest.toml"), ds, overwrite=True, log=lambda m: None, seed=seed)
    ingest(ds, log=lambda m: None)
    t = time.perf_counter()
    table, _ = calibrate(ds, log=lambda m: None)
    t_cal = time.perf_counter() - t
    rho = float(table["value"].iloc[0])
    rho_std = float(table["std"].iloc[0])
    rho_true = load_config(loads.with_name("crest.toml")).robot.linear_density
    cfg = load_config(ds / "crest.toml")
    shapes, tensions = read_ingested(ds / "crest-out", n_disks=len(cfg.robot.disks))
    cases = pd.read_csv(ds / "cases.csv")
    truth = pd.read_csv(ds / "truth.csv")
    priors = case_registration(cfg, ds / "crest-out", list(cases.case))  # what crest estimate uses
    rows = []
    for c in cases.itertuples():
        if c.role != "test":
            continue
        pb = _problem(cfg, tensions[c.case], shapes[c.case], rho, int(c.n_loads), *priors[c.case])
        t = time.perf_counter()
        est = estimate_case(pb, solver=solver)
        dt = time.perf_counter() - t
        tr = truth[(truth.case == c.case) & (truth.load > 0)].sort_values("s_mm")
        o = np.argsort(est.s)
        rows.append(
            dict(
                case=c.case, K=int(c.n_loads), plane=c.plane, t=dt,
                mag_err=float(np.mean(np.abs(est.magnitude[o] - tr.magnitude_N.to_numpy()))),
                loc_err_cm=float(np.mean(np.abs(est.s[o] * 1e3 - tr.s_mm.to_numpy()))) / 10,
                mag_std=float(np.mean(est.magnitude_std)), loc_std_cm=float(np.mean(est.s_std)) * 100, rms_mm=est.rms * 1e3,
                # per-load |error| / sigma of magnitude and location (coverage over all of them)
                z=np.abs(np.concatenate([(est.magnitude[o] - tr.magnitude_N.to_numpy()) / est.magnitude_std[o], (est.s[o] * 1e3 - tr.s_mm.to_numpy()) / (est.s_std[o] * 1e3)])),
            )
        )
    return pd.DataFrame(rows), (rho, rho_std, rho_true, t_cal)


#: base-marker layouts of ``--density-seeds`` and ``--load-layouts`` ([tracker] lines; "" = base-frame data)
LAYOUTS = {
    "base1": None,  # contract 1, no marker at 0.0
    "base0": "",
    "tracker3": "base_markers_mm = { b1 = [30.0, 0.0, -5.0], b2 = [-15.0, 26.0, -5.0], b3 = [-15.0, -26.0, -5.0] }",
    "tracker4": "base_markers_mm = { b1 = [100.0, 0.0, -5.0], b2 = [0.0, 100.0, -5.0], b3 = [-100.0, 0.0, -5.0], b4 = [0.0, -100.0, -5.0] }",
}
# every case registered on its own ([tracker] base_fixed = false: no pooled registration)
LAYOUTS.update({f"{k}own": v + "\nbase_fixed = false" for k, v in list(LAYOUTS.items()) if k.startswith("tracker")})
LAYOUT_NAMES = {
    "base1": "base frame, contract 1 (no marker at 0)", "base0": "base frame, marker at 0.0",
    "tracker3": "tracker frame, 3 base markers on a 30 mm circle", "tracker4": "tracker frame, 4 base markers on a 100 mm circle",
}
LAYOUT_NAMES.update({f"{k}own": LAYOUT_NAMES[k] + ", each case on its own (base_fixed = false)" for k in ("tracker3", "tracker4")})


def apply_layout(toml, layout):
    """Rewrite a bench ``crest.toml`` for ``layout`` (:data:`LAYOUTS`): other than ``base1``,
    contract 2 with a disk marker at 0.0 and the layout's ``[tracker]`` base markers."""
    tracker = LAYOUTS[layout]
    if tracker is not None:
        t = toml.read_text().replace("contract = 1", "contract = 2").replace("disks_mm = [", "disks_mm = [0, ")
        toml.write_text(t + (f"\n[tracker]\n{tracker}\n" if tracker else ""))


def density_seed(root, layout, seed):
    """``{"shared", "per_case"}`` relative errors of the 1-DoF density on one seed (``sd_*`` the
    reported relative 1 sigma, ``t_*`` wall [s]); no ``per_case`` for base-frame data."""
    from crest.estimation._tendon import calibrate_density
    from crest.pipeline.calibrate_tendon import registration_groups
    from crest.pipeline.simulate_tendon import simulate_tendon

    d = root / f"{layout}-{seed}"
    loads = write_bench_inputs(d / "in", "1dof", only=[])
    toml = loads.with_name("crest.toml")
    rho_true = load_config(toml).robot.linear_density
    apply_layout(toml, layout)
    simulate_tendon(load_config(toml), loads, toml, d / "ds", seed=seed, log=lambda m: None)
    ingest(d / "ds", log=lambda m: None)
    cfg = load_config(d / "ds" / "crest.toml")
    shapes, tensions = read_ingested(d / "ds" / "crest-out", n_disks=len(cfg.robot.disks))
    use = sorted(shapes)
    tr = cfg.tracker
    args = (cfg.robot.robot(), np.array([tensions[c] for c in use]), np.array([shapes[c] for c in use]))
    kw = dict(sigma=tr.sigma, registration=tr.registration, registration_angle=tr.registration_angle)
    out = {}
    t = time.perf_counter()
    res = calibrate_density(*args, **kw)
    out["t_shared"] = time.perf_counter() - t
    out["shared"], out["sd_shared"] = res.rho / rho_true - 1, res.rho_std / rho_true
    groups, prior = registration_groups(cfg, d / "ds" / "crest-out", use)  # as crest calibrate: pooled poses share one
    if prior is not None:
        t = time.perf_counter()
        res = calibrate_density(*args, **kw, case_registration=prior, registration_groups=groups)
        out["t_per_case"] = time.perf_counter() - t
        out["per_case"], out["sd_per_case"] = res.rho / rho_true - 1, res.rho_std / rho_true
    return out


def print_density(args):
    a, _, b = args.density_seeds.partition("-")
    seeds = range(int(a), int(b or a) + 1)
    layouts = args.layouts.split(",")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for layout in layouts:
            for seed in seeds:
                r = density_seed(Path(tmp), layout, seed)
                rows.append(dict(layout=layout, seed=seed, **r))
                print(f"  {layout} seed {seed}: shared {100 * r['shared']:+.2f} % (sd {100 * r['sd_shared']:.2f} %)" + (f", per-case {100 * r['per_case']:+.2f} % (sd {100 * r['sd_per_case']:.2f} %)" if "per_case" in r else ""), flush=True)
    df = pd.DataFrame(rows)
    print(f"\n## 1-DoF density, 7 gravity-only poses, seeds {seeds.start}-{seeds.stop - 1} (tracker noise 0.2 mm, tension noise 0.05 N)\n")
    print("| data | registration in calibrate | within 1 % | mean error | max abs error | mean reported 1 sigma | RMS error / sigma | median wall [s] |")
    print("|---|---|---|---|---|---|---|---|")
    for layout, g in df.groupby("layout", sort=False):
        for col, name in (("shared", "one shared"), ("per_case", "as crest calibrate (pooled: one, pooled Kabsch prior; *own: per pose)")):
            if col not in g or g[col].isna().all():
                continue
            e, sd = g[col].to_numpy() * 100, g["sd_" + col].to_numpy() * 100
            z = np.sqrt(np.mean((e / sd) ** 2))
            print(f"| {LAYOUT_NAMES[layout]} | {name} | {int(np.sum(np.abs(e) <= 1))} of {len(e)} | {e.mean():+.2f} % | {np.abs(e).max():.2f} % | {sd.mean():.2f} % | {z:.2f} | {g['t_' + col].median():.1f} |")


def tracking(frames, solver):
    """A 1-DoF robot, one 1 N load at 25 cm, tension ramping 12 -> 16 N over ``frames`` frames."""
    cfg = parse_config(tomllib.loads(config_text("1dof")))
    robot = cfg.robot.robot()
    rho = cfg.robot.linear_density
    g = Gaussian(robot.L, 1, w_min=2e-3, w_max=0.04)
    rng = np.random.default_rng(1)
    taus = np.linspace(12.0, 16.0, frames)
    gam = g.pack([-1.0 / (np.sqrt(2 * np.pi) * 0.005)], [0.0], [0.25], [0.005])
    truth = solve_tendon(robot, taus[:, None], rho, [(g, np.repeat(gam[None], frames, axis=0))])
    P = truth.solution.disk_positions() + rng.normal(0, 0.2e-3, (frames, len(robot.disks), 3))
    tm = taus + rng.normal(0, 0.05, frames)
    problems = [TendonProblem(robot, [tm[k]], rho, P[k], n_loads=1) for k in range(frames)]
    t0 = time.perf_counter()
    it = track(problems, solver=solver)
    first = next(it)
    t1, c1, n1 = time.perf_counter(), time.process_time(), dict(_counts)
    ests = [first] + list(it)
    t2, c2 = time.perf_counter(), time.process_time()
    fps = (frames - 1) / (t2 - t1)
    err = np.array([abs(e.magnitude[0] - 1.0) for e in ests[1:]])
    loc = np.array([abs(e.s[0] - 0.25) for e in ests[1:]])
    per = {k: (_counts[k] - n1[k]) / (frames - 1) for k in _counts}
    return fps, t1 - t0, float(np.mean(err)), float(np.mean(loc)) * 100, (frames - 1) / (c2 - c1), per


#: integrations and robot rows of the tracking run (:func:`_counting`)
_counts = {"integrations": 0, "rows": 0}


def _counting():
    """Count the estimator's integrations (calls of ``integrate_tendon``) and their robot rows."""
    import crest.estimation._tendon as et

    if getattr(et.integrate_tendon, "_counting", False):
        return
    inner = et.integrate_tendon

    def counted(robot, alpha, *a, **k):
        _counts["integrations"] += 1
        _counts["rows"] += np.atleast_2d(alpha).shape[0]
        return inner(robot, alpha, *a, **k)

    counted._counting = True
    et.integrate_tendon = counted


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solver", default="ekf", choices=["ekf", "lm"])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--seeds", type=int, default=3, help="noise seeds of the paired in-plane / out-of-plane comparison")
    ap.add_argument("--tracking-only", action="store_true")
    ap.add_argument("--paired-only", action="store_true")
    ap.add_argument("--density-seeds", default=None, help="e.g. 0-11: only the density calibration on real-tracker layouts, per seed")
    ap.add_argument("--layouts", default="base0,tracker3,tracker4", help=f"with --density-seeds: comma-separated, of {', '.join(LAYOUTS)}")
    ap.add_argument("--load-layouts", default=None, help=f"only the load errors of Tables 4.2-4.4 per layout (comma-separated, of {', '.join(LAYOUTS)}; the first is the reference of the ratios)")
    ap.add_argument("--load-seeds", default="0-2", help="with --load-layouts: noise seeds, e.g. 0-2")
    ap.add_argument("--robots", default="1dof,2dof", help="with --load-layouts: 1dof (Tables 4.2-4.3), 2dof (Table 4.4)")
    ap.add_argument("--rows-csv", default=None, help="with --load-layouts: append every fit's row (robot, layout, seed, case, K, errors) to this CSV")
    args = ap.parse_args()
    if args.load_layouts:
        return print_load_layouts(args)
    if args.density_seeds:
        return print_density(args)
    if args.tracking_only:
        return print_tracking(args)
    if args.paired_only:
        return print_paired(args)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        out = {}
        for robot in ("1dof", "2dof"):
            out[robot] = bench(robot, root, args.solver)
    print(f"## Tendon virtual bench (solver {args.solver}; tracker noise 0.2 mm, tension noise 0.05 N)\n")
    print("| robot | rho fitted [kg/m] | 1 sigma | true | error | calibrate wall [s] |")
    print("|---|---|---|---|---|---|")
    for robot, (_, (rho, std, true, tc)) in out.items():
        print(f"| {robot} | {rho:.5f} | {std:.5f} | {true:.3f} | {100 * (rho / true - 1):+.2f} % | {tc:.2f} |")
    print("\n| robot | loads | plane | cases | mean magnitude error [N] | mean location error [cm] | mean reported 1 sigma [N / cm] | median wall per case [s] |")
    print("|---|---|---|---|---|---|---|---|")
    for robot, (df, _) in out.items():
        for (K, plane), g in df.groupby(["K", "plane"]):
            print(f"| {robot} | {K} | {plane} | {len(g)} | {g.mag_err.mean():.3f} | {g.loc_err_cm.mean():.2f} | {g.mag_std.mean():.2f} / {g.loc_std_cm.mean():.1f} | {g.t.median():.2f} |")
        for K, g in df.groupby("K"):
            print(f"| {robot} | {K} | all | {len(g)} | {g.mag_err.mean():.3f} | {g.loc_err_cm.mean():.2f} | {g.mag_std.mean():.2f} / {g.loc_std_cm.mean():.1f} | {g.t.median():.2f} |")
    allt = pd.concat([df for df, _ in out.values()])
    print(f"\nper-case median wall time, all cases: {allt.t.median():.2f} s (one load {allt[allt.K == 1].t.median():.2f} s, two loads {allt[allt.K == 2].t.median():.2f} s)")
    print_paired(args)
    print_tracking(args)


def coverage(z_lists) -> str:
    """``"a ± u % / b ± v %"``: the share of |error| / sigma values within 1 and 2, binomial sigma."""
    z = np.concatenate(list(z_lists))
    z = z[np.isfinite(z)]
    out = []
    for k in (1.0, 2.0):
        p = float(np.mean(z <= k)) if z.size else np.nan
        out.append(f"{100 * p:.0f} ± {100 * np.sqrt(p * (1 - p) / max(z.size, 1)):.0f} %")
    return " / ".join(out)


def print_load_layouts(args):
    """Mean load errors per robot, layout and number of loads over ``--load-seeds``, and their
    ratio to the first layout's (the same seeds, the same loads, the same noise seeds)."""
    a, _, b = args.load_seeds.partition("-")
    seeds = range(int(a), int(b or a) + 1)
    layouts = args.load_layouts.split(",")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for robot in args.robots.split(","):
            for seed in seeds:
                for layout in layouts:
                    t = time.perf_counter()
                    df, (rho, _, true, _) = bench(robot, Path(tmp), args.solver, seed=seed, layout=layout)
                    rows.append(df.assign(robot=robot, layout=layout, seed=seed, rho_err=100 * (rho / true - 1)))
                    if args.rows_csv:  # every fit's errors, appended per bench (paired ratios, bootstraps)
                        out = Path(args.rows_csv)
                        rows[-1].drop(columns="z").to_csv(out, mode="a", header=not out.exists(), index=False)
                    print(f"  {robot} {layout} seed {seed}: rho {100 * (rho / true - 1):+.2f} %, {len(df)} cases, {time.perf_counter() - t:.0f} s", flush=True)
    df = pd.concat(rows)
    print(f"\n## Load errors per layout (solver {args.solver}; seeds {args.load_seeds}; ratio to {layouts[0]})\n")
    print("| robot | layout | loads | fits | mean location error [cm] | ratio | mean magnitude error [N] | ratio | mean reported 1 sigma [N / cm] | 1 / 2 sigma coverage | mean |rho error| | rho within 1 % |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for robot, gr in df.groupby("robot", sort=False):
        ref = gr[gr.layout == layouts[0]]
        for layout in layouts:
            g = gr[gr.layout == layout]
            for K, gk in g.groupby("K"):
                rk = ref[ref.K == K]
                print(f"| {robot} | {LAYOUT_NAMES[layout]} | {K} | {len(gk)} | {gk.loc_err_cm.mean():.3f} | {gk.loc_err_cm.mean() / rk.loc_err_cm.mean():.2f} | {gk.mag_err.mean():.4f} | {gk.mag_err.mean() / rk.mag_err.mean():.2f} | {gk.mag_std.mean():.3f} / {gk.loc_std_cm.mean():.2f} | {coverage(gk.z)} | {gk.groupby('seed').rho_err.first().abs().mean():.2f} % | {int((g.groupby('seed').rho_err.first().abs() <= 1).sum())} of {g.seed.nunique()} |")


def print_paired(args):
    """Every single-load row in and out of the plane of gravity, ``args.seeds`` noise draws."""
    with tempfile.TemporaryDirectory() as tmp:
        dfs = {r: pd.concat([bench(r, Path(tmp), args.solver, seed=k, paired=True)[0] for k in range(args.seeds)]) for r in ("1dof", "2dof")}
    print(f"\n## In-plane vs out-of-plane (paired: every single-load row of Tables 4.2 / 4.4 in both planes, seeds 0-{args.seeds - 1})\n")
    print("| robot | plane | fits | mean magnitude error [N] | mean location error [cm] | mean reported 1 sigma [N / cm] |")
    print("|---|---|---|---|---|---|")
    for robot, df in dfs.items():
        for plane, g in df.groupby("plane"):
            print(f"| {robot} | {plane} | {len(g)} | {g.mag_err.mean():.3f} | {g.loc_err_cm.mean():.2f} | {g.mag_std.mean():.3f} / {g.loc_std_cm.mean():.2f} |")
        i, o = df[df.plane == "in"], df[df.plane == "out"]
        print(f"| {robot} | out / in | | {o.mag_err.mean() / i.mag_err.mean():.2f} | {o.loc_err_cm.mean() / i.loc_err_cm.mean():.2f} | {o.mag_std.mean() / i.mag_std.mean():.2f} / {o.loc_std_cm.mean() / i.loc_std_cm.mean():.2f} |")


def print_tracking(args):
    _counting()
    fps, t_first, e_mag, e_loc, fps_cpu, per = tracking(args.frames, args.solver)
    print("\n| tracking mode | frames/s wall (CPU) | integrations (robot rows) a frame | first frame [s] | mean magnitude error [N] | mean location error [cm] |")
    print("|---|---|---|---|---|---|")
    print(f"| 1-DoF, one Gaussian, {args.frames} frames | {fps:.1f} ({fps_cpu:.1f}) | {per['integrations']:.1f} ({per['rows']:.1f}) | {t_first:.2f} | {e_mag:.3f} | {e_loc:.2f} |")


if __name__ == "__main__":
    main()
