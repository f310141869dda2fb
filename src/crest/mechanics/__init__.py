"""Static Cosserat rod mechanics (dissertation ch. 1, eqs. 1.1-1.3), SI units.

>>> from crest.mechanics import Rod, Dirac, solve_cantilever
>>> rod = Rod.circular(L=0.2, diameter=1.4e-3, E=207e9, G=79e9)
>>> load = Dirac(rod.L, K=1)
>>> sol = solve_cantilever(rod, [(load, load.pack([1.0], [0.0], [0.1]))])
>>> bool(sol.converged[0])
True
"""

from ._beam import cantilever_point_load_deflection, point_load_sensitivities, sine_load_rms
from ._loads import Dirac, Fourier, Gaussian, Gravity, PointLoads, sigmoid_bound, sine_bound
from ._pcr import (
    PCR,
    KinetostaticsError,
    PCRState,
    actuation_jacobian,
    forward_kinetostatics,
    inverse_kinetostatics,
    nominal_pose,
    sense_tip_wrench,
    tip_compliance,
)
from ._rod import DEFAULT_STEPS, Rod, RodSolution, base_state, integrate
from ._shooting import CantileverSolution, solve_cantilever
from ._tendon import Tendon, TendonRobot, TendonSolution, integrate_tendon, solve_tendon

__all__ = [
    "PCR",
    "KinetostaticsError",
    "PCRState",
    "actuation_jacobian",
    "forward_kinetostatics",
    "inverse_kinetostatics",
    "nominal_pose",
    "sense_tip_wrench",
    "tip_compliance",
    "DEFAULT_STEPS",
    "CantileverSolution",
    "Dirac",
    "Fourier",
    "Gaussian",
    "Gravity",
    "PointLoads",
    "Rod",
    "RodSolution",
    "base_state",
    "cantilever_point_load_deflection",
    "integrate",
    "point_load_sensitivities",
    "sigmoid_bound",
    "sine_bound",
    "sine_load_rms",
    "solve_cantilever",
    "Tendon",
    "TendonRobot",
    "TendonSolution",
    "integrate_tendon",
    "solve_tendon",
]
