"""Shape-based load estimation (dissertation ch. 3 and sec. 4.1): one fitting core, one adapter per robot.

The core works on a :class:`Problem` -- what a model of any robot provides to be fitted
(batched whitened residuals, scales, bounds, Jacobian, prior rows, its convergence policy):
:func:`levenberg_marquardt`, :func:`iterated_ekf` (eq. 4.2), :func:`solve` (either, with the
problem's policy), :func:`solve_from_starts` (multi-start), :func:`posterior_covariance`
(Gauss-Newton with known-sigma priors) and :func:`select_by_bic` (the number of loads K).
The adapters: the rod (:class:`RodShapeProblem`, :func:`fit_rod` / :func:`estimate_rod`)
and the tendon robot of eq. 4.1 (:class:`TendonProblem`: :func:`fit_tendon` for one case,
:func:`track_tendon` for a sequence of frames each warm-started from the last,
:func:`calibrate_density` for the linear density of sec. 4.2.1).  A new robot is a new
:class:`Problem` subclass; see docs/architecture.md.
"""

from ._covariance import gauss_newton_covariance, posterior_covariance
from ._estimate import METHODS, LoadRow, RodFit, estimate_rod, fit_rod, noise_from_data
from ._problem import FunctionProblem, Problem, fd_jacobian
from ._registration import kabsch, register, registration_sigma, rotation, rotation_angle
from ._rod_problem import DiracModel, FourierModel, GaussianModel, LoadModel, RodShapeProblem
from ._selection import select_by_bic
from ._solvers import SOLVERS, LeastSquaresResult, iterated_ekf, levenberg_marquardt, solve, solve_from_starts
from ._tendon import DensityCalibration, TendonEstimate, TendonProblem, calibrate_density
from ._tendon import estimate_auto as fit_tendon_auto
from ._tendon import estimate_case as fit_tendon
from ._tendon import track as track_tendon

__all__ = [
    "METHODS",
    "SOLVERS",
    "Problem",
    "FunctionProblem",
    "LeastSquaresResult",
    "fd_jacobian",
    "gauss_newton_covariance",
    "posterior_covariance",
    "iterated_ekf",
    "levenberg_marquardt",
    "solve",
    "solve_from_starts",
    "select_by_bic",
    "kabsch",
    "register",
    "registration_sigma",
    "rotation",
    "rotation_angle",
    "DiracModel",
    "FourierModel",
    "GaussianModel",
    "LoadModel",
    "LoadRow",
    "RodFit",
    "RodShapeProblem",
    "estimate_rod",
    "fit_rod",
    "noise_from_data",
    "DensityCalibration",
    "TendonEstimate",
    "TendonProblem",
    "calibrate_density",
    "fit_tendon",
    "fit_tendon_auto",
    "track_tendon",
]
