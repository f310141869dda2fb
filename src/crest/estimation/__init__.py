"""Shape-based load estimation (dissertation ch. 3 and sec. 4.1).

Generic solvers on batched residual functions (:func:`levenberg_marquardt`,
:func:`iterated_ekf`, :func:`gauss_newton_covariance`) and the rod problem.
"""

from ._estimate import METHODS, SOLVERS, LoadRow, RodFit, estimate_rod, fit_rod, noise_from_data
from ._rod_problem import DiracModel, FourierModel, GaussianModel, LoadModel, RodShapeProblem
from ._solvers import LeastSquaresResult, fd_jacobian, gauss_newton_covariance, iterated_ekf, levenberg_marquardt

__all__ = [
    "METHODS",
    "SOLVERS",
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
    "LeastSquaresResult",
    "fd_jacobian",
    "gauss_newton_covariance",
    "iterated_ekf",
    "levenberg_marquardt",
]
