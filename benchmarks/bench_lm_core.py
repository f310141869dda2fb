"""crest's Levenberg-Marquardt against ``scipy.optimize.least_squares`` as the LM core (issue 16, item 1).

Same problems, same starts, same Jacobians; prints one markdown table (medians over the
problem instances) and the per-instance rows with ``--verbose``.

Problems (every residual whitened, cost = chi^2 / 2):

* ``dirac K=1`` / ``dirac K=2``, planar and 3-D: a :class:`crest.estimation.RodShapeProblem` built
  as :func:`crest.estimation.fit_rod` builds it, on shapes of the independent tight-tolerance
  reference (``tests/_support/reference.py``: solve_ivp DOP853), 300 mm rod, 134 points, 0.05 mm
  white noise (3-D: registration off by 0.5 mm and 1 deg, as ``issue_3d``).  Starts: the ones
  ``fit_rod`` runs (``_starts``, stopping at the first whose crest fit explains the data).
* ``fourier 21``, planar: the 21-term series with fit_rod's regularization rows *frozen*: the L1
  reweighting (``_fourier_l1``) is run once, untimed, and its last weights kept as a fixed
  quadratic prior (``P.set_prior_matrix``, as fit_rod leaves the problem); both solvers then fit
  that fixed problem from fit_rod's angle-fit start.  (The reweighting loop itself is not compared.)
* ``tendon K=1`` / ``K=2``: :class:`crest.estimation._tendon.TendonProblem` on the 1-DoF bench
  robot (Tables 4.2 / 4.3 rows), markers from ``crest.mechanics.solve_tendon`` + 0.2 mm noise,
  tension + 0.05 N noise; starts from ``grid_starts`` (those ``estimate_case`` would run).
  crest: ``solve(problem, x0, "lm")`` with the tendon's policy (``TendonProblem.solver_options``:
  projection of the centres onto [0, L], geodesic acceleration, gain and stall tests); scipy:
  ``method="trf"`` with bounds [0, L] on the centres, ``jac`` = the problem's own
  ``linearize`` (implicit-function Jacobian, one batched integration).

Solvers: ``crest`` (rods: ``solve(P, x0, "lm")`` with the rod's policy, as fit_rod calls it; ``crest-1`` the same
with one trial damping per iteration instead of its batch of three); ``trf`` / ``lm``
(scipy, ``x_scale`` = the problem's scales, ``jac`` = crest's batched forward-difference
Jacobian, ``fd_jacobian`` with crest's step, re-using scipy's last residual so a Jacobian is n
rows); ``trf-2pt`` (scipy's own, unbatched, 2-point Jacobian); ``trf-tol8`` (scipy's default
tolerances 1e-8).

Tolerances ("statistically equivalent" stops).  crest stops on statistical tests: rods when the
Gauss-Newton decrement is < 1e-6 or two steps each gain < ``COST_ATOL`` = 1e-4 (chi^2/2); tendon
when the predicted Gauss-Newton gain is < ``GAIN_TOL`` = 0.02.  scipy has no such test; its
comparable one is ``ftol`` (a step's actual reduction relative to the cost), with ``xtol`` =
``gtol`` = 1e-10 so that ftol decides.  ftol was chosen by ``--sweep`` (trf at ftol 1e-2 ... 1e-6
on every instance): :data:`FTOL` is the loosest value at which no instance stopped with an excess
over the tight minimum above crest's own tolerance.  (The naive translation, ``tol / (dof / 2)``,
2e-3 for a tendon case, stopped 0.15-0.4 short on two-load cases: a small actual reduction is not
a small remaining one.)  Every instance is also solved to 1e-15 from crest's answer (``tight``)
and each solver's excess cost over that minimum is reported: an excess below ~0.02 (a remaining
Mahalanobis step below 0.2 sigma) and |Delta x| well below one sigma is the same answer.

Agreement: ``max |dx| / sigma`` is the largest difference from crest's answer over the unknowns,
each in units of its Gauss-Newton standard deviation at crest's answer -- rods in physical
coordinates (force N, location m, registration), tendon in the solver's (already physical).

Counts: ``rows`` = parameter vectors evaluated (rods: rows of the batched residual calls; tendon:
robots integrated, which also counts the boundary-condition Newton iterations and the
``7 + f`` robots of each linearization); ``calls`` = batched calls.  Wall and CPU
(``time.process_time``) per solve, one BLAS thread for both (as fit_rod).

    python benchmarks/bench_lm_core.py [--cases N] [--seeds 0 1] [--problems ...] [--sweep] [--verbose]
    python benchmarks/bench_lm_core.py --rod-bench DIR [--methods dirac gaussian fourier]

``--rod-bench DIR``: the rod policy's two LM backends, ``solve(P, x0, "lm")`` with
``backend="crest"`` (crest's LM) and ``backend="trf"`` (``least_squares_trf``, scipy's trust
region on crest's batched Jacobian, ftol = xtol = gtol = 1e-8), through the whole ``fit_rod``
(starts, Fourier L1 reweighting, uncertainty) on the 24 segmented cases of Tables 3.2 / 3.3
(``benchmarks/bench_estimate.py``'s virtual bench: DIR is its work folder, built with its
``build`` if missing), K = the true number of loads.  Per case class (single loads; two loads
inside the rod; two loads with one AT the tip, where the sine-bounded centre creeps):
location / magnitude errors against the truth, converged fits, CPU per fit (medians), residual
rows; and the largest difference between the backends' loads in units of crest's sigma.

The crest measured is whichever ``import crest`` finds; to pin a commit while the estimation
package is being refactored: ``git archive <commit> src | tar -x -C /tmp/snap`` and run with
``PYTHONPATH=/tmp/snap/src`` (the script prints the crest it imported).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from scipy.optimize import least_squares  # noqa: E402

from crest.estimation import RodShapeProblem, fd_jacobian, gauss_newton_covariance, solve  # noqa: E402
from crest.estimation._estimate import STEPS, _fourier_l1, _model_for, _starts, _uncertainty, fourier_prior_tau, noise_from_data  # noqa: E402
from crest.estimation._init import AngleData  # noqa: E402
from crest.estimation._rod_problem import COST_ATOL  # noqa: E402
from crest.estimation._tendon import GAIN_TOL, TendonProblem, grid_starts  # noqa: E402
from crest.estimation._threads import one_blas_thread  # noqa: E402
from tests._support.reference import RefRod, measure, solve_reference  # noqa: E402

try:  # the bench modules are moving from crest.pipeline to crest.benches
    from crest.benches.tendon import TABLE_4_2, TABLE_4_3, config_text, tension_1dof
except ImportError:  # pragma: no cover - the older layout
    from crest.pipeline.tendon_bench import TABLE_4_2, TABLE_4_3, config_text, tension_1dof

ROD = RefRod(L=0.3)
N_POINTS = 134
ROD_NOISE = 0.05e-3
MARKER_NOISE = 0.2e-3
TENSION_NOISE = 0.05
PROBLEMS = ("dirac1-planar", "dirac1-3d", "dirac2-planar", "dirac2-3d", "fourier-planar", "tendon1", "tendon2")
ROD_SOLVERS = ("crest", "crest-1", "trf", "lm", "trf-2pt", "trf-tol8")
TENDON_SOLVERS = ("crest", "trf", "trf-tol8")
LOOSE = 1e-10  # xtol, gtol of the ftol-matched scipy runs: ftol decides
TIGHT = 1e-15
#: scipy's ftol: the loosest of 1e-2 ... 1e-6 at which no instance of ``--sweep`` (cases 0-3,
#: seed 0) stopped with an excess over the tight minimum above crest's own design tolerance
#: (rods 1e-4, tendon GAIN_TOL 0.02; at 1e-3 a 3-D K=2 rod stopped 1.7 short, a tendon K=2
#: case 0.4 at GAIN_TOL / (dof / 2) = 3e-3)
FTOL = {"rod": 1e-4, "tendon": 1e-4}
SWEEP = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6)


def scipy_tolerances(solver, kind):
    """``least_squares`` keyword tolerances of a solver name (``trf@1e-3``: trf with that ftol)."""
    if solver == "tight":
        return dict(ftol=TIGHT, xtol=TIGHT, gtol=TIGHT)
    if solver == "trf-tol8":
        return dict(ftol=1e-8, xtol=1e-8, gtol=1e-8)
    ftol = float(solver.split("@")[1]) if "@" in solver else FTOL[kind]
    return dict(ftol=ftol, xtol=LOOSE, gtol=LOOSE)


class Counted:
    """A batched residual ``(B, n) -> (B, m)`` that counts its calls and rows."""

    def __init__(self, fun):
        self.fun, self.rows, self.calls = fun, 0, 0

    def __call__(self, X):
        X = np.atleast_2d(X)
        self.rows += X.shape[0]
        self.calls += 1
        return self.fun(X)


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


# --------------------------------------------------------------------------- rods


def rod_shape(K, planar, case, seed):
    """Reference points ``(q, s)`` and the loads: K loads drawn from ``case``, noise from ``seed``."""
    rng = np.random.default_rng(100 + 10 * case + K)
    if K == 1:
        a = [rng.uniform(0.12, 0.27)]
        F = [rng.uniform(0.5, 1.5)]
    else:
        a = [rng.uniform(0.08, 0.14), rng.uniform(0.2, 0.28)]
        F = [rng.uniform(0.5, 1.2), rng.uniform(0.3, 0.8) * rng.choice([-1.0, 1.0])]
    loads = []
    for ak, Fk in zip(a, F):
        phi = 0.0 if planar else rng.uniform(-np.pi / 4, np.pi / 4)
        loads.append((ak, Fk * np.array([np.cos(phi), np.sin(phi), 0.0])))
    sh = solve_reference(ROD, loads)
    if planar:
        q, s = measure(sh, N_POINTS, noise=ROD_NOISE, seed=seed)
    else:
        off = 0.5e-3 / np.sqrt(2)
        rot = 1.0 / np.sqrt(2)
        q, s = measure(sh, N_POINTS, noise=ROD_NOISE, seed=seed, planar=False, offset=(off, off, 0.0), rot_deg=(rot, rot, 0.0))
    return q, s


def rod_problem(method, K, q, s):
    """``(P, starts, dof, noise)`` as fit_rod sets them up (Fourier: the L1 weights frozen)."""
    rod = ROD.crest()
    L = rod.L
    P = RodShapeProblem(rod, _model_for(method, L, K, 21), q, s, steps=STEPS[method])
    if method == "fourier":
        P.set_prior(fourier_prior_tau(P.model, rod.EI, L)[P.free[: P.n_gamma]])
    starts = _starts(P, method, 0 if method == "fourier" else K, AngleData(q, s, rod.EI), 3)
    dof = P.m_eff - P.n
    noise = noise_from_data(q, s)
    if method == "fourier":
        _fourier_l1(P, starts[0], dof, 200, noise=noise)  # leaves its last weights as P's rows
        starts = starts[:1]
    return P, starts, dof, noise


def rod_solve(P, x0, dof, solver):
    """One solve; returns dict(x, rows, calls, wall, cpu, msg)."""
    P._last_s = None
    f = Counted(type(P).residuals.__get__(P))
    xs = P.x_scale()
    if solver.startswith("crest"):
        # fit_rod's call: the core's LM with the rod's policy (RodShapeProblem.solver_options);
        # crest-1: the same with one trial damping per iteration instead of three
        kw = dict(trial_dampings=(1.0,)) if solver == "crest-1" else {}
        P.residuals = f  # the problem's default linearize evaluates through it: every row counted
        try:
            res, w, c = timed(lambda: solve(P, x0, "lm", max_iter=200, dof=dof, **kw))
        finally:
            del P.residuals
        return dict(x=res.x, rows=f.rows, calls=f.calls, wall=w, cpu=c, ok=res.converged, msg=res.message)
    last = {}

    def fun(x):
        r = f(x[None])[0]
        last["x"], last["r"] = x.copy(), r
        return r

    def jac(x):
        r0 = last["r"] if "x" in last and np.array_equal(last["x"], x) else None
        return fd_jacobian(f, x, x_scale=xs, step=1e-6, r0=r0)[1]

    method = "lm" if solver == "lm" else "trf"
    kw = scipy_tolerances(solver, "rod")
    res, w, c = timed(lambda: least_squares(fun, x0, jac="2-point" if solver == "trf-2pt" else jac, method=method, x_scale=xs, max_nfev=2000 if solver == "trf-2pt" else 400, **kw))
    return dict(x=res.x, rows=f.rows, calls=f.calls, wall=w, cpu=c, ok=res.status > 0, msg=res.message)


def phys(P, x):
    """Free unknowns of ``x`` in physical coordinates (forces N, locations m, registration)."""
    return P.phys_full(P.full(x))[0][P.free]


def phys_sigma(P, x, dof):
    """``(phys, sigma)`` at ``x``: Gauss-Newton standard deviations in physical coordinates, from the
    physical-coordinate Jacobian of fit_rod's uncertainty (``_uncertainty``).  In the solver's
    coordinates a location on the tip, where the sine bound is flat, has no meaningful sigma."""
    _, _, ph, _, J, _, _ = _uncertainty(P, x)
    cov, _ = gauss_newton_covariance(J, P.residuals(x[None])[0], dof)
    return ph, np.sqrt(np.maximum(np.diag(cov), 1e-300))


def rod_instances(name, cases, seeds, solvers, verbose):
    method = "fourier" if name.startswith("fourier") else "dirac"
    K = 1 if method == "fourier" else int(name[5])
    planar = name.endswith("planar")
    out = []
    for case in range(cases):
        for seed in seeds:
            q, s = rod_shape(K, planar, case, seed)
            P, starts, dof, noise = rod_problem(method, K, q, s)
            for i, x0 in enumerate(starts):
                runs = {}
                order = solvers if (case + seed + i) % 2 == 0 else solvers[::-1]
                for sv in order:
                    runs[sv] = rod_solve(P, x0, dof, sv)
                xc = runs["crest"]["x"]
                tight = rod_solve(P, xc, dof, "tight")["x"]
                P._last_s = None
                cost = lambda x: 0.5 * float(np.sum(P.residuals(x[None])[0] ** 2))  # noqa: E731
                pc, sd = phys_sigma(P, xc, dof)
                c_t = cost(tight)
                row = dict(problem=name, case=case, seed=seed, start=i, c_tight=c_t)
                for sv, rr in runs.items():
                    rr["cost"] = cost(rr["x"])
                    rr["excess"] = rr["cost"] - c_t
                    rr["dx_sigma"] = float(np.max(np.abs(phys(P, rr["x"]) - pc) / sd))
                row["runs"] = runs
                out.append(row)
                if verbose:
                    print_instance(row)
                # fit_rod's multistart: the next start only when this one does not explain the data
                if runs["crest"]["ok"] and np.sqrt(2 * runs["crest"]["cost"] / max(dof, 1)) * P.sigma_ref <= 1.3 * noise:
                    break
    return out


# --------------------------------------------------------------------------- tendon


def tendon_robot():
    from crest.schemas import parse_config
    from crest.schemas._config import tomllib

    cfg = parse_config(tomllib.loads(config_text("1dof")))
    return cfg.robot.robot(), cfg.robot.linear_density


def tendon_problem(K, case, seed):
    from crest.mechanics import PointLoads, solve_tendon

    robot, rho = tendon_robot()
    rows = TABLE_4_2 if K == 1 else TABLE_4_3
    stroke, lds, plane = rows[case % len(rows)]
    tau = tension_1dof(stroke)
    s = [c * 1e-2 for _, c in lds]
    F = []
    for k, (mag, _) in enumerate(lds, start=1):
        sign = 1.0 if k == 1 else -1.0
        F.append([-sign * mag if plane == "in" else 0.0, sign * mag if plane == "out" else 0.0, 0.0])
    bvp = solve_tendon(robot, [tau], rho, [(PointLoads(s=s, F=F, frame="local"), np.zeros(0))])
    if not bool(bvp.converged[0]):
        return None
    rng = np.random.default_rng(seed)
    m = bvp.solution.disk_positions()[0]
    m = m + MARKER_NOISE * rng.standard_normal(m.shape)
    tau_m = tau + TENSION_NOISE * rng.standard_normal()
    return TendonProblem(robot, [tau_m], rho, m, n_loads=K, sigma=MARKER_NOISE, sigma_tau=TENSION_NOISE)


def tendon_solve(pb, x0, alpha, state, solver):
    pb._alpha, pb._Jinv, pb._last, pb._lin = alpha.copy(), None if state is None else state.copy(), None, None
    n_int = [0]
    calls = [0]
    orig = TendonProblem._integrate

    def counted(alpha_scaled, *a, **k):
        n_int[0] += len(alpha_scaled)
        calls[0] += 1
        return orig(pb, alpha_scaled, *a, **k)

    pb._integrate = counted
    try:
        if solver == "crest":
            res, w, c = timed(lambda: solve(pb, x0, "lm", max_iter=80))  # estimate_case's LM
            return dict(x=res.x, cov=res.cov, rows=n_int[0], calls=calls[0], wall=w, cpu=c, ok=res.converged, msg=res.message)
        xs = pb.x_scale()
        K, L = pb.n_loads, pb.robot.L
        lb, ub = np.full(pb.n, -np.inf), np.full(pb.n, np.inf)
        lb[2 * K : 3 * K], ub[2 * K : 3 * K] = 0.0, L
        fun = lambda x: pb.residuals(x[None])[0]  # noqa: E731
        jac = lambda x: pb.linearize(x)[1]  # noqa: E731  (per unit of x, the Problem contract)
        kw = scipy_tolerances(solver, "tendon")
        x0 = np.clip(x0, lb, ub)
        res, w, c = timed(lambda: least_squares(fun, x0, jac=jac, bounds=(lb, ub), method="trf", x_scale=xs, max_nfev=200, **kw))
        return dict(x=res.x, rows=n_int[0], calls=calls[0], wall=w, cpu=c, ok=res.status > 0, msg=res.message)
    finally:
        del pb._integrate


def tendon_instances(name, cases, seeds, solvers, verbose):
    K = int(name[-1])
    out = []
    for case in range(cases):
        for seed in seeds:
            pb = tendon_problem(K, case, seed)
            if pb is None:
                continue
            starts = grid_starts(pb)
            state = None if pb._Jinv is None else pb._Jinv.copy()
            for i, (_, x0, alpha) in enumerate(starts):
                runs = {}
                order = solvers if (case + seed + i) % 2 == 0 else solvers[::-1]
                for sv in order:
                    try:
                        runs[sv] = tendon_solve(pb, x0, alpha, state, sv)
                    except FloatingPointError as e:  # no static solution at the start
                        runs[sv] = None
                        if verbose:
                            print(f"  {name} case {case} seed {seed} start {i} {sv}: {e}")
                if runs.get("crest") is None:
                    continue
                xc, cov = runs["crest"]["x"], runs["crest"]["cov"]
                tight = tendon_solve(pb, xc, alpha, state, "tight")["x"]
                cost = lambda x: 0.5 * float(np.sum(pb.residuals(x[None])[0] ** 2))  # noqa: E731
                sd = np.sqrt(np.maximum(np.diag(cov), 1e-300))
                c_t = min(cost(tight), cost(xc))
                row = dict(problem=name, case=case, seed=seed, start=i, c_tight=c_t)
                for sv, rr in list(runs.items()):
                    if rr is None:
                        del runs[sv]
                        continue
                    rr["cost"] = cost(rr["x"])
                    rr["excess"] = rr["cost"] - c_t
                    rr["dx_sigma"] = float(np.max(np.abs(rr["x"] - xc) / sd))
                row["runs"] = runs
                out.append(row)
                if verbose:
                    print_instance(row)
                rm = np.asarray(pb.residuals(xc[None])[0][: 3 * len(pb.markers)]) * pb.sigma
                if np.sqrt(np.sum(rm**2) / len(pb.markers)) <= 1.2 * pb.sigma * np.sqrt(3):
                    break
    return out


# --------------------------------------------------------------------------- rod bench (fit_rod)


def rod_bench_cases(work):
    """``[(L, case, q, s, truth loads [(s m, F N)], tip)]`` of the virtual bench in ``work``."""
    import pandas as pd

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_estimate import build
    from crest.pipeline.estimate_rod import read_shapes

    data = build(Path(work), seed=1)
    out = []
    for L, ds in data.items():
        shapes = read_shapes(ds / "crest-out" / "shapes.parquet")
        truth = pd.read_csv(ds / "truth.csv")
        for case, (q, s) in shapes.items():
            t = truth[(truth["case"] == case) & (truth["load"] > 0)].sort_values("s_mm")
            loads = [(r.s_mm * 1e-3, r.magnitude_N) for r in t.itertuples()]
            out.append((L, case, q, s, loads, any(abs(sl - L * 1e-3) < 1e-6 for sl, _ in loads)))
    return out


class backend_policy:
    """The rod's LM policy (``RodShapeProblem.solver_options("lm")``) with ``backend`` set, and a
    row counter on ``RodShapeProblem.residuals`` (the solver's rows and fit_rod's own calls)."""

    rows = 0

    def __init__(self, backend):
        self.backend = backend

    def __enter__(self):
        self._opt, self._res = RodShapeProblem.solver_options, RodShapeProblem.residuals
        opt, res, backend = self._opt, self._res, self.backend

        def solver_options(P, solver):
            kw = opt(P, solver)
            return {**kw, "backend": backend} if solver == "lm" else kw

        def residuals(P, X):
            backend_policy.rows += np.atleast_2d(X).shape[0]
            return res(P, X)

        RodShapeProblem.solver_options, RodShapeProblem.residuals = solver_options, residuals
        backend_policy.rows = 0
        return self

    def __exit__(self, *exc):
        RodShapeProblem.solver_options, RodShapeProblem.residuals = self._opt, self._res


def rod_bench(work, methods, verbose):
    from crest.benches.rod import rod_for
    from crest.estimation import fit_rod

    cases = rod_bench_cases(work)
    runs = []
    for i, (L, case, q, s, truth, tip) in enumerate(cases):
        for method in methods:
            K = len(truth)
            rec = {}
            for backend in ("crest", "trf") if i % 2 == 0 else ("trf", "crest"):
                with backend_policy(backend):
                    fit, w, c = timed(lambda: fit_rod(rod_for(L), q, s, method=method, K=K))
                    rows = backend_policy.rows
                est = sorted(fit.loads, key=lambda ld: ld.s)
                ok_k = len(est) == K
                rec[backend] = dict(
                    cpu=c, wall=w, rows=rows, converged=bool(fit.converged) and ok_k,
                    loc=float(np.mean([abs(e.s - t[0]) for e, t in zip(est, truth)])) * 1e3 if ok_k else np.nan,
                    mag=float(np.mean([abs(e.magnitude - t[1]) for e, t in zip(est, truth)])) if ok_k else np.nan,
                    loads=[(e.s, e.magnitude, e.s_std, e.magnitude_std) for e in est],
                )
            a, b = rec["crest"]["loads"], rec["trf"]["loads"]
            dz = max((max(abs(x[0] - y[0]) / x[2], abs(x[1] - y[1]) / x[3]) for x, y in zip(a, b)), default=np.nan) if len(a) == len(b) else np.inf
            cls = "single" if len(truth) == 1 else ("double, a load at the tip" if tip else "double, inside")
            runs.append(dict(L=L, case=case, method=method, cls=cls, dz=dz, **{k: v for k, v in rec.items()}))
            if verbose:
                cr, tr = rec["crest"], rec["trf"]
                print(f"  {L} {case} {method}: crest loc {cr['loc']:.2f} mm mag {cr['mag']:.4f} N conv {cr['converged']} {cr['cpu'] * 1e3:.0f} ms {cr['rows']} rows | trf loc {tr['loc']:.2f} mag {tr['mag']:.4f} conv {tr['converged']} {tr['cpu'] * 1e3:.0f} ms {tr['rows']} rows | max |d|/sigma {dz:.2g}", flush=True)
    return runs


def rod_bench_table(runs):
    lines = [
        "| method | case class | n | backend | location error mm: mean (max) | magnitude error N: mean (max) | converged | CPU ms per fit: median (total s) | rows: median | max abs(trf - crest) / sigma |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for method in dict.fromkeys(r["method"] for r in runs):
        for cls in ("single", "double, inside", "double, a load at the tip"):
            rr = [r for r in runs if r["method"] == method and r["cls"] == cls]
            if not rr:
                continue
            for b in ("crest", "trf"):
                loc = np.array([r[b]["loc"] for r in rr])
                mag = np.array([r[b]["mag"] for r in rr])
                cpu = np.array([r[b]["cpu"] for r in rr])
                dz = "" if b == "crest" else f"{np.nanmax([r['dz'] for r in rr]):.2g}"
                lines.append(
                    f"| {method} | {cls} | {len(rr)} | {b} | {np.nanmean(loc):.2f} ({np.nanmax(loc):.2f}) | {np.nanmean(mag):.4f} ({np.nanmax(mag):.4f}) | "
                    f"{sum(r[b]['converged'] for r in rr)}/{len(rr)} | {np.median(cpu) * 1e3:.0f} ({cpu.sum():.1f}) | {np.median([r[b]['rows'] for r in rr]):.0f} | {dz} |"
                )
    return "\n".join(lines)


# --------------------------------------------------------------------------- report


def print_instance(row):
    c = row["runs"]["crest"]["cost"]
    parts = [f"crest: {row['runs']['crest']['msg']}"] + [f"{sv} dC {c - rr['cost']:+.2e} exc {rr['excess']:.1e} dx/s {rr['dx_sigma']:.2g} rows {rr['rows']} {rr['cpu'] * 1e3:.0f}ms" for sv, rr in row["runs"].items()]
    print(f"  {row['problem']} case {row['case']} seed {row['seed']} start {row['start']}: " + " | ".join(parts), flush=True)


def table(instances, solvers):
    lines = [
        "| problem | solver | n | cost crest - solver: median [min, max] | excess over tight min: median (max) | max abs(dx)/sigma: median (max) | rows | calls | wall ms | CPU ms |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in dict.fromkeys(r["problem"] for r in instances):
        rows = [r for r in instances if r["problem"] == name]
        for sv in solvers:
            rr = [(r["runs"]["crest"], r["runs"][sv]) for r in rows if sv in r["runs"]]
            if not rr:
                continue
            d = np.array([c["cost"] - s["cost"] for c, s in rr])
            ex = np.array([s["excess"] for _, s in rr])
            dx = np.array([s["dx_sigma"] for _, s in rr])
            med = lambda k: float(np.median([s[k] for _, s in rr]))  # noqa: E731
            dcol = "0 (same run)" if sv == "crest" else f"{np.median(d):+.1e} [{d.min():+.1e}, {d.max():+.1e}]"
            xcol = "0" if sv == "crest" else f"{np.median(dx):.2g} ({dx.max():.2g})"
            lines.append(f"| {name} | {sv} | {len(rr)} | {dcol} | {np.median(ex):.1e} ({ex.max():.1e}) | {xcol} | {med('rows'):.0f} | {med('calls'):.0f} | {med('wall') * 1e3:.0f} | {med('cpu') * 1e3:.0f} |")
    return "\n".join(lines)


def sweep_table(instances):
    """Per problem and ftol: the largest excess over the tight minimum, how many instances exceed
    crest's own tolerance (rods COST_ATOL, tendon GAIN_TOL), median rows."""
    lines = ["| problem | solver | n | excess: max | above crest's tolerance | rows (median) |", "|---|---|---|---|---|---|"]
    for name in dict.fromkeys(r["problem"] for r in instances):
        tol = GAIN_TOL if name.startswith("tendon") else COST_ATOL
        rows = [r for r in instances if r["problem"] == name]
        for sv in ["crest"] + [f"trf@{f:g}" for f in SWEEP]:
            rr = [r["runs"][sv] for r in rows if sv in r["runs"]]
            if rr:
                ex = np.array([x["excess"] for x in rr])
                lines.append(f"| {name} | {sv} | {len(rr)} | {ex.max():.1e} | {int(np.sum(ex > tol))} | {np.median([x['rows'] for x in rr]):.0f} |")
    return "\n".join(lines)


@one_blas_thread
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter, epilog="See the module docstring for the problems, tolerances and counts.")
    ap.add_argument("--cases", type=int, default=2, help="load cases per problem (default 2)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="noise seeds per case (default 0)")
    ap.add_argument("--problems", nargs="+", default=list(PROBLEMS), choices=PROBLEMS, help="problems to run (default all)")
    ap.add_argument("--sweep", action="store_true", help="instead of the comparison: scipy trf at ftol 1e-2 ... 1e-6 (how FTOL was chosen)")
    ap.add_argument("--verbose", action="store_true", help="print every instance")
    ap.add_argument("--rod-bench", metavar="DIR", help="instead: fit_rod with the rod policy's LM backends crest / trf on bench_estimate's 24 cases (its work folder DIR, built if missing)")
    ap.add_argument("--methods", nargs="+", default=["dirac", "gaussian", "fourier"], help="methods of --rod-bench")
    a = ap.parse_args(argv)
    import crest

    print(f"crest from {Path(crest.__file__).parent}; numpy {np.__version__}, scipy {__import__('scipy').__version__}", flush=True)
    if a.rod_bench:
        t0 = time.perf_counter()
        runs = rod_bench(a.rod_bench, a.methods, a.verbose)
        print(f"\n{len(runs)} fits per backend; {time.perf_counter() - t0:.0f} s; load {os.getloadavg()[0]:.1f}\n")
        print(rod_bench_table(runs))
        return
    # warm-up: numba caches and the first-call costs outside the timings
    q, s = rod_shape(1, True, 0, 0)
    P, st, dof, _ = rod_problem("dirac", 1, q, s)
    rod_solve(P, st[0], dof, "crest")
    t0 = time.perf_counter()
    sweep = ("crest",) + tuple(f"trf@{f:g}" for f in SWEEP)
    instances = []
    for name in a.problems:
        if name.startswith("tendon"):
            instances += tendon_instances(name, a.cases, a.seeds, sweep if a.sweep else TENDON_SOLVERS, a.verbose)
        else:
            instances += rod_instances(name, a.cases, a.seeds, sweep if a.sweep else ROD_SOLVERS, a.verbose)
    print(f"\n{len(instances)} instances, cases {a.cases}, seeds {a.seeds}; {time.perf_counter() - t0:.0f} s; load {os.getloadavg()[0]:.1f}\n")
    print(sweep_table(instances) if a.sweep else table(instances, ROD_SOLVERS))


if __name__ == "__main__":
    main()
