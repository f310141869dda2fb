"""PCR kinetostatics and control-cycle timings (median wall time, this machine).

    python benchmarks/bench_pcr.py [--repeat N]

Warm starts are what a 200 Hz loop sees: the previous cycle's solution, with
the next cycle's measurements (the same state plus the dissertation's sensor
noise, load cells 0.5 N and actuators 0.3 mm, 1 sigma).  Prints a markdown table.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from crest.control import HangingMass, SensorNoise, StiffnessController, simulate_closed_loop
from crest.mechanics import PCR, actuation_jacobian, forward_kinetostatics, nominal_pose, sense_tip_wrench


def median_ms(fn, repeat):
    """``(median wall, mean CPU)`` per call [ms]; CPU time is robust to a loaded machine."""
    fn()  # compile / warm caches
    ts, cs = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    return 1e3 * float(np.median(ts)), 1e3 * float(np.mean(cs))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=200)
    args = ap.parse_args()
    robot = PCR()
    u = np.array([math.cos(math.radians(195)), math.sin(math.radians(195)), 0.0])
    st = forward_kinetostatics(robot, np.zeros(6), 5.0 * u)
    rng = np.random.default_rng(0)
    noisy = [(st.q + 0.3e-3 * rng.standard_normal(6), st.tau + 0.5 * rng.standard_normal(6)) for _ in range(args.repeat + 1)]
    it = iter(noisy * 2)
    iters = []

    def warm_tau():
        q, tau = next(it)
        iters.append(sense_tip_wrench(robot, q, tau, guess=st).iterations)

    rows = [
        ("FK_{q,tau} warm (previous cycle, noisy q, tau)", median_ms(warm_tau, args.repeat), "<= 0.5"),
        ("FK_{q,tau} cold (no guess)", median_ms(lambda: sense_tip_wrench(robot, st.q, st.tau), max(10, args.repeat // 10)), "<= 200"),
        ("FK_{q,F,M} warm (load changed by 0.5 N)", median_ms(lambda: forward_kinetostatics(robot, st.q, 5.5 * u, guess=st), args.repeat), ""),
        ("FK_{q,F,M} cold", median_ms(lambda: forward_kinetostatics(robot, st.q, 5.0 * u), max(10, args.repeat // 10)), ""),
    ]

    def jac():
        st._lin = None  # from scratch: one integration of the rods with their tangents, one factorization
        actuation_jacobian(st)

    rows.append(("actuation Jacobian (exact: rod tangents + implicit function theorem)", median_ms(jac, args.repeat), ""))
    it2 = iter(noisy * 2)
    rows.append(
        (
            "FK_{q,tau} warm at the controller's tolerance (1e-11)",
            median_ms(lambda: sense_tip_wrench(robot, *next(it2), guess=st, tol=1e-11), args.repeat),
            "",
        )
    )
    ctl_only = StiffnessController(robot, K_d=500.0, g_r=nominal_pose(robot))
    ctl_only.update(st.q, st.tau)
    it3 = iter(noisy * 2)

    def controller_update():
        ctl_only.state = st  # each call: the same previous-cycle state, fresh noisy readings
        ctl_only.update(*next(it3))

    rows.append(("controller cycle (FK_{q,tau} + J + eqs. 2.9, 2.2, 2.8)", median_ms(controller_update, args.repeat), "<= 5"))
    g_r = nominal_pose(robot)
    ctl = StiffnessController(robot, K_d=500.0, g_r=g_r)
    run = simulate_closed_loop(robot, ctl, HangingMass(0.3, tuple(u)), np.zeros(6), 5, noise=SensorNoise())
    state = {"run": run}

    def cycle():
        r = state["run"]
        state["run"] = simulate_closed_loop(robot, ctl, HangingMass(0.3, tuple(u)), r.q_next, 1, noise=SensorNoise(), true_state=r.true_state, rng=rng)

    rows.append(("simulated cycle (true robot FK_{q,F,M} + controller cycle)", median_ms(cycle, max(20, args.repeat // 4)), ""))
    print(f"PCR kinetostatics, 6 rods x {st.steps} RK4 steps, tol 1e-12 (scaled); FK_{{q,tau}} warm: median {np.median(iters):.0f} Newton iterations\n")
    print("| operation | median wall [ms] | mean CPU [ms] | target [ms] | rate at wall time [Hz] |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for name, (ms, cpu), target in rows:
        print(f"| {name} | {ms:.2f} | {cpu:.2f} | {target} | {1e3 / ms:.0f} |")


if __name__ == "__main__":
    main()
