"""Estimates you can trust on real data (issue 15): accuracy and sigma coverage on shapes crest did not make.

Shapes from the independent reference of ``tests/_support/reference.py`` (scipy DOP853 at rtol
1e-10; matches the exact elastica to 1e-12 L): the issue's case, a 300 mm, 1.4 mm spring-steel
rod (E 207 GPa, G 79 GPa) with 1 N at 173 mm, 134 points, planar, plus the 3-D registered case
(base registration off by 0.5 mm / 1 deg, 0.05 mm noise, the load 30 deg out of the image plane).
Seeds 0-3 were used to tune the Fourier weight, seeds 0-19 with the sine generator the sigma rules
(estimator version 8: the smooth-error part; version 9's prior on its size on seeds 0-59 of both
generators); the tables use held-out seeds (100-199 for version 8, 300-399 for version 9) and, for
smooth errors, the GP generator.  Coverage: share of |error| <= k sigma over locations and magnitudes, with the
binomial standard deviation.

    python benchmarks/bench_trust.py [--seeds 10] [--methods dirac,gaussian,fourier] [--noise 0.01,0.05,0.1,0.2]
                                     [--smooth 0,1] [--mismatch] [--three-d] [--smooth-prior none,10]

``--smooth 1``: a smooth error along the rod of the same RMS as the white noise, added to it:
``--generator sine`` (default) a random Fourier series of modes 1-6
(``tests/_support/reference.smooth_error``, the generator the smooth-error sigma was tuned on, seeds
0-19), ``--generator gp`` a squared-exponential Gaussian process along ``s`` of correlation length
``--ell`` (default 30 mm, :func:`gp_error`; the held-out generator, judged on seeds 100-119).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _support.reference import ISSUE_ROD, RefRod, issue_3d, issue_planar, measure, solve_reference  # noqa: E402

from crest.estimation import _estimate, fit_rod  # noqa: E402
from crest.mechanics import Rod  # noqa: E402

TRUE_S, TRUE_F = 0.173, 1.0
#: the held-out smooth generator's correlation length [m] (chosen before any measurement: L / 10)
GP_ELL = 0.03


def gp_error(s, rms, rng, ell=GP_ELL, dims=2):
    """``(N, dims)`` [m]: independent squared-exponential Gaussian processes along ``s`` (N,) [m],
    ``cov(e(s), e(s')) = rms^2 exp(-(s - s')^2 / (2 ell^2))`` per coordinate (a segmentation error
    correlated over ``~ell``, with no fixed modes: not the sine series the sigma was tuned on)."""
    s = np.asarray(s, float)
    K = np.exp(-0.5 * ((s[:, None] - s[None, :]) / ell) ** 2)
    w, V = np.linalg.eigh(K)
    root = V * np.sqrt(np.clip(w, 0.0, None))
    return rms * root @ rng.standard_normal((s.size, dims))


def planar_case(nz, seed, smooth, generator="sine", ell=GP_ELL):
    """The issue's planar case with white noise ``nz`` [m] and a smooth error of RMS ``smooth`` [m]."""
    if generator == "sine" or not smooth:
        return issue_planar(nz, seed, smooth=smooth)
    rod, q, s, sh = issue_planar(nz, seed)
    q = q.copy()
    q[:, [0, 2]] += gp_error(s, smooth, np.random.default_rng([seed, 15]), ell)
    return rod, q, s, sh


def error_covariance(s, noise, smooth, generator="sine", ell=GP_ELL, L=None):
    """``(N, N)`` [m^2]: the true covariance of one coordinate's error at arc lengths ``s`` (N,) [m] of
    :func:`planar_case`: white ``noise`` plus the smooth generator's (``gp``: :func:`gp_error`; ``sine``:
    ``tests/_support/reference.smooth_error``, modes 1-6 on ``L`` (default ``s[-1]``), equal variance)."""
    s = np.asarray(s, float)
    if not smooth:
        K = np.zeros((s.size, s.size))
    elif generator == "gp":
        K = smooth**2 * np.exp(-0.5 * ((s[:, None] - s[None, :]) / ell) ** 2)
    else:
        ph = np.pi * np.arange(1, 7)[None, :] * s[:, None] / (s[-1] if L is None else L)
        Phi = np.hstack([np.sin(ph), np.cos(ph)])
        K = smooth**2 / 6 * Phi @ Phi.T
    return K + noise**2 * np.eye(s.size)


def oracle_sd(fit, s, noise, smooth, generator="sine", ell=GP_ELL):
    """``(magnitude sigma [N], location sigma [m])`` of a planar dirac K = 1 fit, linearized at it, under the
    errors' true covariance (:func:`error_covariance` in x and z): the sigma a perfect error model would give."""
    P = fit.problem
    J = fit.extra["J_phys"][: P.m_data]
    C = np.linalg.inv(J.T @ J)
    rows = P.error_rows(np.eye(len(s)))
    Sig = rows @ np.kron(np.eye(2), error_covariance(s, noise, smooth, generator, ell, P.rod.L)) @ rows.T
    Co = C @ J.T @ Sig @ J @ C
    i = list(fit.extra["idx"]).index(2)  # [a_x, mu, p0x, p0z, beta]: phys 0 the magnitude, then the location
    return float(np.sqrt(Co[0, 0])), float(np.sqrt(Co[i, i]))


def one(rod, q, s, method, oracle=None):
    """One K = 1 fit's errors and sigmas; ``oracle`` ``(noise, smooth, generator, ell)``: also the
    :func:`oracle_sd` (dirac only) and whether a smooth part was fitted."""
    t = time.perf_counter()
    f = fit_rod(rod, q, s, method=method, K=1)
    dt = time.perf_counter() - t
    ld = f.loads[0]
    out = dict(ds=ld.s - TRUE_S, dF=ld.magnitude - TRUE_F, ss=ld.s_std, sF=ld.magnitude_std, conv=f.converged, det=f.determined, t=dt, reason=f.reason)
    if oracle is not None and method == "dirac":
        out["oF"], out["os"] = oracle_sd(f, s, *oracle)
        out["smooth"] = "smooth" in f.extra
    return out


def oracle_summary(rows):
    """Coverage with the oracle sigma, the estimated / oracle sigma ratio's median (location, magnitude), and
    the coverage split by whether a smooth part was fitted."""
    def cov(rs, s_key, F_key):
        if not rs:
            return "-"
        z = np.concatenate([[abs(r["ds"]) / r[s_key] for r in rs], [abs(r["dF"]) / r[F_key] for r in rs]])
        (c1, e1), (c2, e2) = cover(z, 1), cover(z, 2)
        return f"{100 * c1:.0f} ± {100 * e1:.0f} / {100 * c2:.0f} ± {100 * e2:.0f} %"

    det = [r for r in rows if r["smooth"]]
    und = [r for r in rows if not r["smooth"]]
    loc = [r["ss"] / r["os"] for r in rows]
    ratio = (np.median(loc), np.median([r["sF"] / r["oF"] for r in rows]), np.max(loc))
    return f"{cov(rows, 'os', 'oF')} | {ratio[0]:.2f} / {ratio[1]:.2f}, {ratio[2]:.2f} | {len(det)}: {cov(det, 'ss', 'sF')} | {len(und)}: {cov(und, 'ss', 'sF')}"


ORACLE_HEADER = "| method | noise (mm) | smooth | oracle 1σ / 2σ | σ / oracle σ (median loc / mag, largest loc) | smooth part fitted: n, 1σ / 2σ | not fitted: n, 1σ / 2σ |\n|---|---|---|---|---|---|---|"


def cover(z, k):
    z = np.asarray(z, float)
    p = float(np.mean(z <= k))
    return p, float(np.sqrt(max(p * (1 - p), 1e-12) / len(z)))


def summary(rows):
    ds = np.array([r["ds"] for r in rows]) * 1e3
    dF = np.array([r["dF"] for r in rows])
    z = np.concatenate([np.abs(ds) / (np.array([r["ss"] for r in rows]) * 1e3), np.abs(dF) / np.array([r["sF"] for r in rows])])
    zl = np.abs(ds) / (np.array([r["ss"] for r in rows]) * 1e3)
    zm = np.abs(dF) / np.array([r["sF"] for r in rows])
    c1, e1 = cover(z, 1)
    c2, e2 = cover(z, 2)
    conv = np.tile([r["conv"] for r in rows], 2)
    zc = z[conv] if conv.any() else np.array([np.nan])
    return (
        f"{np.mean(np.abs(ds)):.2f} / {np.sqrt(np.mean(ds**2)):.2f} mm | {np.mean(np.abs(dF)):.3f} / {np.sqrt(np.mean(dF**2)):.3f} N | "
        f"{100 * c1:.0f} ± {100 * e1:.0f} % | {100 * c2:.0f} ± {100 * e2:.0f} % | {100 * np.mean(zl <= 1):.0f} / {100 * np.mean(zm <= 1):.0f} % | "
        f"{sum(r['conv'] for r in rows)}/{len(rows)} | {100 * np.mean(zc <= 1):.0f} / {100 * np.mean(zc <= 2):.0f} % | {np.median([r['t'] for r in rows]):.2f} s"
    )


HEADER = "| method | noise (mm) | location error mean / RMS | magnitude error mean / RMS | 1σ coverage | 2σ coverage | 1σ loc / mag | converged | 1σ / 2σ of converged | median time |\n|---|---|---|---|---|---|---|---|---|---|"


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--methods", default="dirac,gaussian,fourier")
    ap.add_argument("--noise", default="0.01,0.05,0.1,0.2")
    ap.add_argument("--smooth", default="0", help="smooth error RMS as a multiple of the white noise (comma list: one table block each)")
    ap.add_argument("--generator", default="sine", choices=("sine", "gp"), help="the smooth error's generator")
    ap.add_argument("--ell", type=float, default=GP_ELL * 1e3, help="--generator gp: correlation length [mm]")
    ap.add_argument("--mismatch", action="store_true")
    ap.add_argument("--three-d", action="store_true")
    ap.add_argument("--oracle", action="store_true", help="dirac rows: a second table with the coverage of the sigma under the errors' true covariance, and by whether a smooth part was fitted")
    ap.add_argument("--smooth-prior", default=None, help="comma list of _estimate.SMOOTH_PRIOR values, one row each ('none': the REML maximum, version 8); default: the estimator's")
    a = ap.parse_args(argv)
    priors = [_estimate.SMOOTH_PRIOR] if a.smooth_prior is None else [None if p.strip().lower() == "none" else float(p) for p in a.smooth_prior.split(",")]
    seeds = range(a.first_seed, a.first_seed + a.seeds)
    noises = [float(x) * 1e-3 for x in a.noise.split(",") if x]
    print(f"seeds {seeds.start}-{seeds.stop - 1}, smooth generator {a.generator}" + (f" (ell {a.ell:g} mm)" if a.generator == "gp" else "") + "\n")
    print(HEADER.replace("| noise (mm) |", "| noise (mm) | smooth |").replace("|---|", "|---|---|", 1))
    oracle_lines = []
    for smooth in [float(x) for x in a.smooth.split(",") if x]:
        for method in a.methods.split(","):
            for nz in noises:
                for prior in priors:
                    _estimate.SMOOTH_PRIOR = prior
                    rows = []
                    for seed in seeds:
                        rod, q, s, _ = planar_case(nz, seed, smooth * nz, a.generator, a.ell * 1e-3)
                        rows.append(one(rod, q, s, method, (nz, smooth * nz, a.generator, a.ell * 1e-3) if a.oracle else None))
                    label = f"| {method} | {nz * 1e3:g} | {smooth:g}x {a.generator if smooth else ''} |"
                    if len(priors) > 1:
                        label = label.replace(f"| {method} |", f"| {method} (prior {prior}) |")
                    print(f"{label} {summary(rows)} |", flush=True)
                    if a.oracle and method == "dirac":
                        oracle_lines.append(f"{label} {oracle_summary(rows)} |")
    _estimate.SMOOTH_PRIOR = priors[0]
    if oracle_lines:
        print("\n" + ORACLE_HEADER + "\n" + "\n".join(oracle_lines))
    if a.three_d:
        print("\n3-D registered case (0.5 mm / 1 deg, 0.05 mm noise), per seed and pooled\n")
        print("| method | seed | location | magnitude | converged (reason) | time |\n|---|---|---|---|---|---|")
        pooled = {}
        for method in a.methods.split(","):
            for seed in seeds:
                rod, q, s, _ = issue_3d(seed)
                r = one(rod, q, s, method)
                pooled.setdefault(method, []).append(r)
                print(f"| {method} | {seed} | {(TRUE_S + r['ds']) * 1e3:.2f} ± {r['ss'] * 1e3:.2f} mm | {TRUE_F + r['dF']:.4f} ± {r['sF']:.4f} N | {r['conv']} {r['reason']} | {r['t']:.2f} s |", flush=True)
        print("\n" + HEADER)
        for method, rows in pooled.items():
            print(f"| {method} | 3-D 0.05 | {summary(rows)} |")
    if a.mismatch:
        mismatch(a.methods.split(","), seeds, 0.05e-3)


def mismatch(methods, seeds, nz):
    """Load error and coverage when the model the estimator is given is off."""
    R0 = ISSUE_ROD
    base = solve_reference(R0, [(TRUE_S, [TRUE_F, 0, 0])])
    # compliant clamp: a rotational spring at the base (k = 20 EI / L: the base turns by m0 / k)
    k_clamp = 20 * R0.EI / R0.L
    cases = {
        "none": dict(),
        "E +5 %": dict(rod=Rod.circular(L=R0.L, diameter=R0.diameter, E=1.05 * R0.E, G=R0.G)),
        "E -5 %": dict(rod=Rod.circular(L=R0.L, diameter=R0.diameter, E=0.95 * R0.E, G=R0.G)),
        "diameter +2 %": dict(rod=Rod.circular(L=R0.L, diameter=1.02 * R0.diameter, E=R0.E, G=R0.G)),
        "diameter -2 %": dict(rod=Rod.circular(L=R0.L, diameter=0.98 * R0.diameter, E=R0.E, G=R0.G)),
        "camera scale +1 %": dict(scale=1.01),
        "camera scale -1 %": dict(scale=0.99),
        "base angle +1°": dict(rot=1.0),
        "compliant clamp (20 EI/L)": dict(clamp=k_clamp),
    }
    print(f"\nmodel mismatch, noise {nz * 1e3:g} mm, held-out seeds {seeds.start}-{seeds.stop - 1}\n")
    print(HEADER.replace("noise (mm)", "mismatch"))
    for method in methods:
        for name, c in cases.items():
            rows = []
            for seed in seeds:
                rot = c.get("rot", 0.0)
                if "clamp" in c:
                    rot = np.degrees(base.m0[1] / c["clamp"])
                q, s = measure(base, 134, noise=nz, seed=seed, rot_deg=(0.0, rot, 0.0))
                if rot:
                    q[:, 1] = 0.0
                if "scale" in c:
                    q, s = q * c["scale"], s * c["scale"]
                rows.append(one(c.get("rod", R0.crest()), q, s, method))
            print(f"| {method} | {name} | {summary(rows)} |", flush=True)


if __name__ == "__main__":
    main()
