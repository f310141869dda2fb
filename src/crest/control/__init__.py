"""Stiffness control of a parallel continuum robot (dissertation ch. 2), SI units.

The law (eqs. 2.1-2.2), damped inverse kinetostatics (eqs. 2.8-2.9) and a
quasi-static closed-loop simulation with a "true" robot, an environment
(hanging mass or spring contact of any stiffness) and seeded sensor noise.

>>> import numpy as np
>>> from crest.mechanics import PCR, nominal_pose
>>> from crest.control import StiffnessController, HangingMass, SensorNoise, simulate_closed_loop
>>> robot = PCR()
>>> ctl = StiffnessController(robot, K_d=500.0, g_r=nominal_pose(robot))
>>> run = simulate_closed_loop(robot, ctl, HangingMass(0.2), np.zeros(6), 4, noise=SensorNoise.none())
>>> drop_mm = (run.p[0, 2] - run.p[-1, 2]) * 1e3   # about 0.2 kg * 9.81 / 500 N/m = 3.9 mm
>>> bool(abs(drop_mm - 0.2 * 9.80665 / 500 * 1e3) < 0.01)
True
"""

from ._law import commanded_pose, damped_step, stiffness_matrix, stiffness_target
from ._loop import (
    G_STANDARD,
    ClosedLoopResult,
    Estimate,
    HangingMass,
    SensorNoise,
    SpringEnvironment,
    StiffnessController,
    monotone_alpha,
    simulate_closed_loop,
)

__all__ = [
    "G_STANDARD",
    "ClosedLoopResult",
    "Estimate",
    "HangingMass",
    "SensorNoise",
    "SpringEnvironment",
    "StiffnessController",
    "commanded_pose",
    "damped_step",
    "monotone_alpha",
    "simulate_closed_loop",
    "stiffness_matrix",
    "stiffness_target",
]
