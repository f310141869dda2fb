"""Benchmark and virtual bench of ``crest estimate`` (issue 4).

Builds the dissertation's 24 cases (Tables 3.2 and 3.3, crest.benches.rod),
renders them with ``crest simulate``, runs images -> ``crest segment`` ->
``crest estimate`` for every method, and prints markdown tables: accuracy
against the truth, calibration of the 1-sigma, lm/ekf agreement, auto-K hits,
median time per case, and the ratio to a direct port of the dissertation's
fmincon approach (solve_ivp + SLSQP with finite differences).

    python benchmarks/bench_estimate.py [--work DIR] [--seed 0|1] [--no-port] [--model-covariance]

``--model-covariance`` reports the sigmas of before the sandwich (every row one noise
level, ``crest.estimation._estimate.SANDWICH = False``) for the before/after coverage.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from crest.estimation import fit_rod
from crest.benches.rod import rod_for, write_bench
from crest.pipeline.estimate import estimate
from crest.pipeline.estimate_rod import read_shapes
from crest.pipeline.segment import segment
from crest.pipeline.simulate import simulate


def build(work: Path, seed: int = 1):
    folders = write_bench(work / "spec")
    data = {}
    for L, d in folders.items():
        ds = work / f"rod-{L}"
        if not (ds / "truth.csv").exists():
            simulate(d / "LOADS.csv", d / "crest.toml", ds, seed=seed, overwrite=True, log=lambda m: None)
        segment(ds, verbosity=0)
        data[L] = ds
    return data


def score(est: pd.DataFrame, truth: pd.DataFrame):
    """Per-case errors: single cases compare load 1; double cases both locations and the resultant."""
    rows = []
    for case, t in truth.groupby("case"):
        e = est[est["case"] == case]
        tl = t[t["load"] > 0].sort_values("s_mm")
        el = e[e["load"] > 0].sort_values("s_mm")
        t0 = t[t["load"] == 0].iloc[0]
        e0 = e[e["load"] == 0]
        double = len(tl) == 2
        r = {"case": case, "double": double, "K_est": len(el), "rms_mm": e["rms_mm"].iloc[0] if len(e) else np.nan, "converged": bool(e["converged"].all()) if len(e) else False}
        if len(el) == len(tl) and len(el):
            r["loc_err"] = float(np.mean(np.abs(el["s_mm"].to_numpy() - tl["s_mm"].to_numpy())))
            # |error| / sigma per load (coverage at 1 and 2 sigma from these)
            r["loc_z"] = list(np.abs(el["s_mm"].to_numpy() - tl["s_mm"].to_numpy()) / el["s_std_mm"].to_numpy())
            r["mag_z"] = list(np.abs(el["magnitude_N"].to_numpy() - tl["magnitude_N"].to_numpy()) / el["magnitude_std_N"].to_numpy())
            r["loc_in"] = [z <= 1 for z in r["loc_z"]]
            r["mag_in"] = [z <= 1 for z in r["mag_z"]]
            r["mag1_err"] = float(np.mean(np.abs(el["magnitude_N"].to_numpy() - tl["magnitude_N"].to_numpy())))
        else:
            r["loc_err"] = np.nan
            r["loc_in"] = []
            r["mag_in"] = []
            r["loc_z"] = []
            r["mag_z"] = []
            r["mag1_err"] = np.nan
        if len(e0):
            r["res_err"] = float(abs(e0["magnitude_N"].iloc[0] - t0["magnitude_N"]))
            r["res_in"] = bool(r["res_err"] <= e0["magnitude_std_N"].iloc[0])
            r["res_z"] = float(r["res_err"] / e0["magnitude_std_N"].iloc[0])
        rows.append(r)
    return pd.DataFrame(rows)


def shape_rms(ds: Path, out: Path):
    """RMS distance [mm] between fits.parquet and the true shape, per case."""
    fits = pd.read_parquet(out / "fits.parquet")
    true = pd.read_parquet(ds / "true_shapes.parquet")
    res = {}
    for case, f in fits.groupby("case"):
        t = true[true["case"] == case]
        p = np.stack([np.interp(t["s_mm"], f["s_mm"], f[c]) for c in ("x_mm", "y_mm", "z_mm")], axis=1)
        q = t[["x_mm", "y_mm", "z_mm"]].to_numpy()
        res[case] = float(np.sqrt(np.mean(np.sum((p - q) ** 2, axis=1))))
    return res


def run_all(data, configs):
    results = {}
    for name, kw in configs.items():
        frames, scores, rms = [], [], {}
        t0 = time.perf_counter()
        for L, ds in data.items():
            out = ds / f"out-{name}"
            out.mkdir(exist_ok=True)
            (out / "shapes.parquet").write_bytes((ds / "crest-out" / "shapes.parquet").read_bytes())
            est = estimate(ds, out, verbosity=0, force=True, **kw).read("estimates")  # force: a cached run may have other sigmas (--model-covariance)
            truth = pd.read_csv(ds / "truth.csv")
            sc = score(est, truth)
            sc["L"] = L
            scores.append(sc)
            frames.append(est.assign(L=L))
            rms.update(shape_rms(ds, out))
        sc = pd.concat(scores, ignore_index=True)
        sc["true_rms_mm"] = sc["case"].map(rms) if len(set(sc["case"])) == len(sc) else np.nan
        sc["true_rms_mm"] = [rms.get(c) for c in sc["case"]]
        results[name] = (sc, pd.concat(frames, ignore_index=True), time.perf_counter() - t0)
    return results


def summary_table(results):
    lines = [
        "| run | single loc err (mm) | single mag err (N) | double loc err (mm) | double resultant err (N) | fit-vs-truth shape RMS (mm) | locations within 1σ | magnitudes within 1σ | converged |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, (sc, _, _) in results.items():
        s, d = sc[~sc["double"]], sc[sc["double"]]
        loc_in = [v for l in sc["loc_in"] for v in l]
        mag_in = [v for l in sc["mag_in"] for v in l] + [v for v in sc.get("res_in", []) if isinstance(v, (bool, np.bool_))]
        lines.append(
            f"| {name} | {s['loc_err'].mean():.2f} | {s['mag1_err'].mean():.3f} | {d['loc_err'].mean():.2f} | {d['res_err'].mean():.3f} | "
            f"{np.nanmean(sc['true_rms_mm']):.4f} | {np.mean(loc_in) * 100:.0f} % ({len(loc_in)}) | {np.mean(mag_in) * 100:.0f} % ({len(mag_in)}) | {int(sc['converged'].sum())}/{len(sc)} |"
        )
    return "\n".join(lines)


def coverage_table(results):
    """Truths within 1 and 2 sigma, split: peak/point-load locations, their magnitudes, base resultants."""
    lines = [
        "| run | locations 1σ / 2σ | load magnitudes 1σ / 2σ | resultants 1σ / 2σ |",
        "|---|---|---|---|",
    ]
    for name, (sc, _, _) in results.items():
        lz = np.array([v for l in sc["loc_z"] for v in l], float)
        mz = np.array([v for l in sc["mag_z"] for v in l], float)
        rz = sc["res_z"].dropna().to_numpy(float)

        def c(z):
            return f"{np.mean(z <= 1) * 100:.0f} % / {np.mean(z <= 2) * 100:.0f} % ({len(z)})"

        lines.append(f"| {name} | {c(lz)} | {c(mz)} | {c(rz)} |")
    return "\n".join(lines)


def fourier_bias_split(data, results, name="fourier-lm"):
    """Fourier error = representation bias + noise: the same fits on the noise-free true centrelines.

    The true centreline (true_shapes.parquet) is sampled at the segmented shape's arc
    lengths and fitted with the same settings; its peak errors are the series' own bias
    (a 21-term series cannot represent a point load), the rest of the bench error is noise.
    """
    est_all = results[name][1]
    rows = []
    for L, ds in data.items():
        shapes = read_shapes(ds / "crest-out" / "shapes.parquet")
        true = pd.read_parquet(ds / "true_shapes.parquet")
        truth = pd.read_csv(ds / "truth.csv")
        rod = rod_for(L)
        for case, (_, s) in shapes.items():
            t = true[true["case"] == case]
            tl = truth[(truth["case"] == case) & (truth["load"] > 0)].sort_values("s_mm")
            q = np.stack([np.interp(s * 1e3, t["s_mm"], t[c]) * 1e-3 for c in ("x_mm", "y_mm", "z_mm")], axis=1)
            q[:, 1] = 0.0
            f = fit_rod(rod, q, s, method="fourier", K=len(tl))
            nf = sorted(f.loads, key=lambda ld: ld.s)
            e = est_all[(est_all["case"] == case) & (est_all["L"] == L) & (est_all["load"] > 0)].sort_values("s_mm")
            if len(nf) != len(tl) or len(e) != len(tl):
                continue
            for ld, (_, tr), (_, er) in zip(nf, tl.iterrows(), e.iterrows()):
                rows.append(dict(bias_F=ld.magnitude - tr["magnitude_N"], bias_s=ld.s * 1e3 - tr["s_mm"], err_F=er["magnitude_N"] - tr["magnitude_N"], err_s=er["s_mm"] - tr["s_mm"], sd_F=er["magnitude_std_N"], sd_s=er["s_std_mm"]))
    df = pd.DataFrame(rows)
    noise_F, noise_s = df["err_F"] - df["bias_F"], df["err_s"] - df["bias_s"]
    return (
        "| Fourier peaks (n = %d) | magnitude (N) | location (mm) |\n|---|---|---|\n" % len(df)
        + f"| mean error, bench | {df['err_F'].mean():+.4f} (mean abs {df['err_F'].abs().mean():.4f}) | {df['err_s'].mean():+.3f} (mean abs {df['err_s'].abs().mean():.3f}) |\n"
        + f"| bias: noise-free true shape | {df['bias_F'].mean():+.4f} (mean abs {df['bias_F'].abs().mean():.4f}) | {df['bias_s'].mean():+.3f} (mean abs {df['bias_s'].abs().mean():.3f}) |\n"
        + f"| noise: bench minus noise-free, RMS | {np.sqrt(np.mean(noise_F**2)):.4f} | {np.sqrt(np.mean(noise_s**2)):.3f} |\n"
        + f"| RMS reported σ | {np.sqrt(np.mean(df['sd_F']**2)):.4f} | {np.sqrt(np.mean(df['sd_s']**2)):.3f} |"
    )


def agreement(results, a="dirac-lm", b="dirac-ekf"):
    ea, eb = results[a][1], results[b][1]
    m = ea.merge(eb, on=["case", "load"], suffixes=("_a", "_b"))
    ok_s = (np.abs(m["s_mm_a"] - m["s_mm_b"]) <= m["s_std_mm_a"]) | m["s_mm_a"].isna()
    ok_m = np.abs(m["magnitude_N_a"] - m["magnitude_N_b"]) <= m["magnitude_std_N_a"]
    return float(np.mean(ok_s & ok_m)), len(m), float(np.nanmax(np.abs(m["s_mm_a"] - m["s_mm_b"]) / m["s_std_mm_a"])), float(np.nanmax(np.abs(m["magnitude_N_a"] - m["magnitude_N_b"]) / m["magnitude_std_N_a"]))


def resampled_shapes(ds: Path, n_points=134, sigma=2e-5, seed=0):
    """true_shapes.parquet resampled to ``n_points`` with i.i.d. noise ``sigma`` [m] (the issue's 134 points)."""
    true = pd.read_parquet(ds / "true_shapes.parquet")
    rng = np.random.default_rng(seed)
    out = {}
    for case, t in true.groupby("case"):
        s_t = t["s_mm"].to_numpy() * 1e-3
        s = np.linspace(0.0, s_t[-1], n_points)
        q = np.stack([np.interp(s, s_t, t[c].to_numpy() * 1e-3) for c in ("x_mm", "y_mm", "z_mm")], axis=1)
        q[:, [0, 2]] += sigma * rng.standard_normal((n_points, 2))
        out[str(case)] = (q, s)
    return out


def timing(data, reps=3):
    """Median time per case of the core fit on the 300 mm rod, 134 points (true shapes + 0.02 mm noise)."""
    ds = data[300]
    shapes = resampled_shapes(ds)
    rod = rod_for(300)
    rows = []
    for label, method, cases, K in [
        ("dirac K=1", "dirac", [c for c in shapes if c.startswith("single")], 1),
        ("dirac K=2", "dirac", [c for c in shapes if c.startswith("double")], 2),
        ("gaussian K=1", "gaussian", [c for c in shapes if c.startswith("single")], 1),
        ("fourier N=21", "fourier", [c for c in shapes if c.startswith("single")], 1),
        ("dirac K=1, ekf", "dirac", [c for c in shapes if c.startswith("single")], 1),
    ]:
        solver = "ekf" if "ekf" in label else "lm"
        ts = []
        npts = []
        for c in cases:
            q, s = shapes[c]
            npts.append(len(s))
            best = np.inf
            for _ in range(reps):
                t = time.perf_counter()
                fit_rod(rod, q, s, method=method, K=K, solver=solver)
                best = min(best, time.perf_counter() - t)
            ts.append(best)
        rows.append((label, float(np.median(ts)), int(np.median(npts)), len(cases)))
    return rows


def steps_study(data):
    """Change of the estimate with the RK4 steps per segment (dirac, gaussian) or over the rod (fourier)."""
    ds = data[300]
    shapes = resampled_shapes(ds)
    rod = rod_for(300)
    q, s = shapes["double-06"]
    lines = ["| method | steps | load 1 s (mm) | load 1 F (N) | \|Δs\| vs finest (mm) | \|ΔF\| vs finest (N) | time (s) |", "|---|---|---|---|---|---|---|"]
    for method, K, grid in [("dirac", 2, (12, 24, 48, 96, 192)), ("fourier", 2, (40, 80, 160, 320))]:
        res = []
        for st in grid:
            t0 = time.perf_counter()
            f = fit_rod(rod, q, s, method=method, K=K, steps=st)
            res.append((st, f.loads[0].s * 1e3, f.loads[0].magnitude, time.perf_counter() - t0))
        ref = res[-1]
        for st, sl, F, dt in res:
            lines.append(f"| {method} | {st} | {sl:.3f} | {F:.4f} | {abs(sl - ref[1]):.4f} | {abs(F - ref[2]):.5f} | {dt:.2f} |")
    return "\n".join(lines)


def direct_port(q, s, rod, K=1, arc_lengths=True):
    """The dissertation's approach as a direct port: solve_ivp shooting per evaluation, SLSQP with FD.

    Unknowns ``[n0x, n0z, m0y, a_k, mu_k, theta0, p0x, p0z]`` (planar) plus, with
    ``arc_lengths``, one arc length per point (eq. 3.12, started at the measured
    ones); objective: RMS [mm] of model minus measured points; constraints
    ``n(L) = m(L) = 0`` as SLSQP equalities.  Returns (seconds, result).
    """
    from scipy.integrate import solve_ivp
    from scipy.optimize import minimize

    EI, L = rod.EI, rod.L
    EA, GA = rod.E * rod.A, rod.G * rod.A

    def shoot(x):
        n0x, n0z, m0y = x[:3]
        a = x[3 : 3 + K]
        mu = np.sort(np.clip(x[3 + K : 3 + 2 * K], 1e-4, L))
        th0, p0x, p0z = x[3 + 2 * K : 6 + 2 * K]
        sq = np.clip(x[6 + 2 * K :], 0.0, L) if arc_lengths else s
        y = np.array([p0x, p0z, th0, n0x, n0z, m0y])
        knots = np.concatenate([[0.0], mu, [L]])
        pts = []

        def f(_, y):
            px, pz, th, nx, nz, my = y
            c, sn = np.cos(th), np.sin(th)
            # local: shear/extension strains from n
            nl_x = c * nx - sn * nz
            nl_z = sn * nx + c * nz
            vx, vz = nl_x / GA, 1 + nl_z / EA
            dpx = c * vx + sn * vz
            dpz = -sn * vx + c * vz
            return [dpx, dpz, my / EI, 0.0, 0.0, -(dpz * nx - dpx * nz)]

        for i in range(len(knots) - 1):
            r = solve_ivp(f, (knots[i], knots[i + 1]), y, rtol=1e-6, atol=1e-9, dense_output=True)
            sel = (sq >= knots[i]) & ((sq < knots[i + 1]) | (i == len(knots) - 2))
            if np.any(sel):
                pts.append((np.flatnonzero(sel), r.sol(sq[sel]).T))
            y = r.y[:, -1].copy()
            if i < K:
                th = y[2]
                y[3] -= a[i] * np.cos(th)
                y[4] -= -a[i] * np.sin(th)
        order = np.concatenate([i for i, _ in pts])
        P = np.empty((len(sq), 6))
        P[order] = np.concatenate([v for _, v in pts])
        return P, y

    def obj(x):
        P, _ = shoot(x)
        return 1e3 * np.sqrt(np.mean((P[:, 0] - q[:, 0]) ** 2 + (P[:, 1] - q[:, 2]) ** 2))

    def cons(x):
        _, y = shoot(x)
        return np.array([y[3], y[4], y[5] * 10])

    x0 = np.zeros(6 + 2 * K + (len(s) if arc_lengths else 0))
    if arc_lengths:
        x0[6 + 2 * K :] = s
    x0[3 : 3 + K] = 1.0
    x0[3 + K : 3 + 2 * K] = np.linspace(0.5, 0.9, K) * L
    x0[0] = K
    x0[2] = 0.5 * K * L
    t = time.perf_counter()
    res = minimize(obj, x0, method="SLSQP", constraints=[{"type": "eq", "fun": cons}], options={"maxiter": 200})
    return time.perf_counter() - t, res


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--no-port", action="store_true")
    ap.add_argument("--seed", type=int, default=1, help="noise seed of crest simulate (the bench uses 0 and 1)")
    ap.add_argument("--model-covariance", action="store_true", help="sigmas without the HC3 sandwich (as before it), for before/after")
    args = ap.parse_args()
    if args.model_covariance:
        from crest.estimation import _estimate

        _estimate.SANDWICH = False
    work = args.work or Path(tempfile.mkdtemp(prefix="crest-bench-estimate-"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"work folder: {work}\n")
    data = build(work, seed=args.seed)
    configs = {
        "dirac-lm": dict(method="dirac", solver="lm"),
        "dirac-ekf": dict(method="dirac", solver="ekf"),
        "gaussian-lm": dict(method="gaussian", solver="lm"),
        "fourier-lm": dict(method="fourier", solver="lm"),
        "dirac-auto": dict(method="dirac", solver="lm", n_loads="auto"),
    }
    results = run_all(data, configs)
    print("## Accuracy on the virtual bench (24 cases, images -> segment -> estimate)\n")
    print(summary_table(results))
    print("\n## Coverage (truth within the reported 1σ / 2σ; expected 68 % / 95 %)\n")
    print(coverage_table(results))
    print("\n## Fourier error split: representation bias vs noise\n")
    print(fourier_bias_split(data, results))
    sc = results["dirac-auto"][0]
    true_k = np.where(sc["double"], 2, 1)
    print(f"\n`--n-loads auto`: true K picked on {int(np.sum(sc['K_est'] == true_k))}/{len(sc)} cases")
    frac, n, zs, zm = agreement(results)
    print(f"\nlm vs ekf: {frac * 100:.0f} % of {n} rows agree within the reported 1σ (max |Δs|/σ = {zs:.3f}, max |ΔF|/σ = {zm:.3f})")
    print("\n## Per-case (dirac-lm)\n")
    print(results["dirac-lm"][0][["case", "L", "loc_err", "mag1_err", "res_err", "rms_mm", "true_rms_mm", "converged"]].to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print("\n## Median time per case (core fit, 300 mm rod, 134 points, best of 3)\n")
    print("| fit | median s | points | cases |\n|---|---|---|---|")
    rows = timing(data)
    for label, t, npt, nc in rows:
        print(f"| {label} | {t:.3f} | {npt} | {nc} |")
    print("\n## Integration steps (300 mm, double-06, 134 points)\n")
    print(steps_study(data))
    if not args.no_port:
        ds = data[300]
        shapes = read_shapes(ds / "crest-out" / "shapes.parquet")
        q, s = shapes["single-14"]
        t_ours = [t for label, t, _, _ in rows if label == "dirac K=1"][0]
        print("\n## Direct port of the dissertation's approach (solve_ivp + SLSQP, finite differences), 300 mm single-14\n")
        print("| variant | time (s) | iterations | SLSQP success | RMS (mm) | load | ratio to crest dirac K=1 |\n|---|---|---|---|---|---|---|")
        for arc in (False, True):
            t_port, res = direct_port(q, s, rod_for(300), arc_lengths=arc)
            name = "with per-point arc lengths (eq. 3.12)" if arc else "arc lengths fixed at the measured ones"
            print(f"| {name} | {t_port:.1f} | {res.nit} | {res.success} | {res.fun:.3f} | {res.x[3]:.3f} N at {res.x[4] * 1e3:.1f} mm | {t_port / t_ours:.0f}x |")
        print("\n(truth: 0.99 N at 173 mm)")


if __name__ == "__main__":
    main()
