"""Benchmark of the rod model: integration, batches, shooting BVP, and a hand-written solve.

Run:  python benchmarks/bench_mechanics.py   (prints markdown tables)

Figures: median wall time and median CPU time (``time.process_time``, the
fairer figure on a shared machine) over repeats after a warm-up call (numba
compiled and cached); crest and the hand-written anchor are measured in the
same run, the anchor's repeats interleaved with crest's.  "hand-written" is the
BVP solved as the Rucker lab's tutorial does it: scipy.integrate.solve_ivp
(RK45, rtol 1e-6) inside scipy.optimize.root(method="lm").
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import root

from crest.mechanics import DEFAULT_STEPS, Dirac, PointLoads, Rod, base_state, integrate, solve_cantilever
from crest.mechanics._rod import _integrate_dirac, discretize

ROD = Rod.circular(L=0.2, diameter=1.4e-3, E=207e9, G=79e9)
LOAD = Dirac(ROD.L, K=1)
GAMMA = LOAD.pack([4.17], [0.0], [0.067])  # Table 3.2 test 1


def median_time(fn, repeat=50, cpu=False):
    """Median wall time of ``fn()`` over ``repeat`` calls after a warm-up (CPU time with ``cpu``)."""
    clock = time.process_time if cpu else time.perf_counter
    fn()
    ts = []
    for _ in range(repeat):
        t = clock()
        fn()
        ts.append(clock() - t)
    return float(np.median(ts))


def wall_cpu(fn, repeat=50):
    """``(median wall, median CPU)`` of ``fn()``."""
    return median_time(fn, repeat), median_time(fn, repeat, cpu=True)


def machine():
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        name = next(ln.split(":", 1)[1].strip() for ln in out.splitlines() if ln.startswith("Model name"))
    except (OSError, subprocess.CalledProcessError, StopIteration):
        name = platform.processor() or platform.machine()
    return name


def hand_written(rod=ROD, F=4.17, mu=0.067):
    """The tutorial way: adaptive RK45 over [0, mu] and [mu, L], root-finding on n0, m0."""
    Kse_inv = np.linalg.inv(rod.Kse)
    Kbt_inv = np.linalg.inv(rod.Kbt)

    def ode(s, y):
        R = y[3:12].reshape(3, 3)
        n, m = y[12:15], y[15:18]
        v = Kse_inv @ R.T @ n + [0, 0, 1]
        u = Kbt_inv @ R.T @ m
        uh = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
        ps = R @ v
        return np.concatenate([ps, (R @ uh).ravel(), np.zeros(3), -np.cross(ps, n)])

    calls = [0]

    def residual(x):
        calls[0] += 1
        y0 = np.concatenate([np.zeros(3), np.eye(3).ravel(), x[:3], x[3:]])
        a = solve_ivp(ode, (0, mu), y0, rtol=1e-6, atol=1e-9).y[:, -1]
        a[12:15] -= a[3:12].reshape(3, 3) @ [F, 0, 0]
        b = solve_ivp(ode, (mu, rod.L), a, rtol=1e-6, atol=1e-9).y[:, -1]
        return b[12:18]

    t, c = time.perf_counter(), time.process_time()
    sol = root(residual, np.zeros(6), method="lm")
    return time.perf_counter() - t, sol, calls[0], time.process_time() - c


def numpy_reference(y0, steps):
    """The same fixed-step RK4 written with numpy, vectorised over the batch (for the choice of numba)."""
    kse_inv, kbt_inv = ROD._inverses()
    B = y0.shape[0]
    h = ROD.L / steps

    def f(y):
        R = y[:, 3:12].reshape(B, 3, 3)
        n, m = y[:, 12:15], y[:, 15:18]
        v = kse_inv * np.einsum("bji,bj->bi", R, n)
        v[:, 2] += 1
        u = kbt_inv * np.einsum("bji,bj->bi", R, m)
        ps = np.einsum("bij,bj->bi", R, v)
        uh = np.zeros((B, 3, 3))
        uh[:, 0, 1], uh[:, 0, 2], uh[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
        uh[:, 1, 0], uh[:, 2, 0], uh[:, 2, 1] = u[:, 2], -u[:, 1], u[:, 0]
        return np.concatenate([ps, (R @ uh).reshape(B, 9), np.zeros((B, 3)), -np.cross(ps, n)], axis=1)

    y = y0.copy()
    for _ in range(steps):
        k1 = f(y)
        k2 = f(y + h / 2 * k1)
        k3 = f(y + h / 2 * k2)
        k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


def first_call_seconds(clear_cache: bool) -> float:
    """Wall time of import + first BVP + first integration in a fresh interpreter (numba compile or cache load)."""
    code = (
        "import time; t=time.perf_counter();"
        "from crest.mechanics import Rod, Dirac, base_state, integrate, solve_cantilever;"
        "r=Rod.circular(0.2,1.4e-3,207e9,79e9); d=Dirac(r.L,1);"
        "solve_cantilever(r,[(d,d.pack([1.0],[0.0],[0.1]))]);"
        "integrate(r,base_state([1.0,0,0],[0,0.1,0]),[(d,d.pack([1.0],[0.0],[0.1]))]);"
        "print(time.perf_counter()-t)"
    )
    env = dict(os.environ)
    if clear_cache:
        env["NUMBA_CACHE_DIR"] = os.path.join(os.path.dirname(__file__), ".numba-bench-cache")
        subprocess.run(["rm", "-rf", env["NUMBA_CACHE_DIR"]], check=False)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


def main():
    load0 = os.getloadavg()[0]
    print(f"machine: {machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}\n")
    y0 = base_state([4.0, 0, 0], [0, 0.27, 0])
    one, one_cpu = wall_cpu(lambda: integrate(ROD, y0, [(LOAD, GAMMA)], DEFAULT_STEPS), 400)
    # the one compiled call integrate makes for a Dirac load (discretization + RK4), without the Python around it
    kse_inv, kbt_inv = ROD._inverses()
    g2 = np.ascontiguousarray(GAMMA[None])
    call_t = median_time(lambda: _integrate_dirac(ROD.L, y0, g2, LOAD.K, LOAD.L, False, 0, DEFAULT_STEPS, kse_inv, kbt_inv), 400, cpu=True)
    # the Discretization path (shooting: discretize once, integrate many times)
    disc_t = median_time(lambda: discretize(ROD, [(LOAD, GAMMA)], 1, DEFAULT_STEPS), 400, cpu=True)
    disc = discretize(ROD, [(LOAD, GAMMA)], 1, DEFAULT_STEPS)
    run_t = median_time(lambda: disc.run(ROD, y0), 400, cpu=True)
    y100 = np.repeat(y0, 100, axis=0)
    g100 = np.repeat(GAMMA[None], 100, axis=0)
    batch, batch_cpu = wall_cpu(lambda: integrate(ROD, y100, [(LOAD, g100)], DEFAULT_STEPS), 50)
    nsteps = 2 * DEFAULT_STEPS
    np_one = median_time(lambda: numpy_reference(y0, nsteps), 10)
    np_batch = median_time(lambda: numpy_reference(y100, nsteps), 10)
    # BVP and anchor interleaved: 7 rounds of (200 crest solves, one hand-written solve)
    bvp_w, bvp_c, hw_w, hw_c = [], [], [], []
    for _ in range(7):
        w, c = wall_cpu(lambda: solve_cantilever(ROD, [(LOAD, GAMMA)]), 100)
        bvp_w.append(w)
        bvp_c.append(c)
        t, sol, calls, tc = hand_written()
        hw_w.append(t)
        hw_c.append(tc)
    bvp, bvp_cpu, hw, hw_cpu = (float(np.median(v)) for v in (bvp_w, bvp_c, hw_w, hw_c))
    res = solve_cantilever(ROD, [(LOAD, GAMMA)])
    agree = np.max(np.abs(res.n0[0] - sol.x[:3]))
    print("| what | crest wall (CPU) | plain numpy RK4 | target |")
    print("|---|---|---|---|")
    print(f"| one integration ({nsteps} steps, 1 point load) | {one * 1e6:.0f} us ({one_cpu * 1e6:.0f} us) | {np_one * 1e3:.2f} ms | <= 30 us |")
    print(f"| of which: the one compiled call (discretization + RK4) / Python around it (CPU) | {call_t * 1e6:.0f} us / {(one_cpu - call_t) * 1e6:.0f} us | | |")
    print(f"| Discretization path: discretize / run (CPU) | {disc_t * 1e6:.0f} us / {run_t * 1e6:.0f} us | | |")
    print(f"| batch of 100 integrations | {batch * 1e3:.2f} ms ({batch_cpu * 1e3:.2f} ms) | {np_batch * 1e3:.2f} ms | <= 10 ms |")
    print(f"| shooting BVP, 4.17 N at 67 mm (Table 3.2 #1), default start | {bvp * 1e3:.3f} ms ({bvp_cpu * 1e3:.3f} ms; {res.iterations} iterations) | | <= 0.3 ms |")
    print(f"| hand-written BVP (solve_ivp RK45 + root lm) | {hw * 1e3:.0f} ms ({hw_cpu * 1e3:.0f} ms; {calls} residual calls) | | |")
    print(f"| ratio hand-written / crest | {hw / bvp:.0f}x (CPU {hw_cpu / bvp_cpu:.0f}x) | | >= 200x |")
    print(f"\nload average (1 min) before / after: {load0:.1f} / {os.getloadavg()[0]:.1f}")
    print(f"base force agreement crest vs hand-written: {agree:.1e} N")
    print(f"first call in a fresh process (import + compile + BVP + one integration): {first_call_seconds(True):.1f} s; with the on-disk cache: {first_call_seconds(False):.2f} s\n")

    # step-count / accuracy trade-off against a 4x finer grid
    print("| steps between knots | tip error [m] (Table 3.3 #1 loads) | one integration |")
    print("|---|---|---|")
    loads = [(PointLoads(s=np.array([0.067, 0.194]), F=np.array([[5.5, 0, 0], [-3.2, 0, 0]])), np.zeros(0))]
    ref = solve_cantilever(ROD, loads, steps=768).solution.p[0, -1]
    for steps in (12, 24, 48, 96, 192):
        r = solve_cantilever(ROD, loads, steps=steps)
        y0s = base_state(r.n0, r.m0)
        t = median_time(lambda: integrate(ROD, y0s, loads, steps), 100)
        print(f"| {steps} | {np.linalg.norm(r.solution.p[0, -1] - ref):.1e} | {t * 1e6:.0f} us |")


if __name__ == "__main__":
    main()
