"""Shape-based load estimation (dissertation ch. 3 and sec. 4.1).

Generic solvers on batched residual functions (:func:`levenberg_marquardt`,
:func:`iterated_ekf`, :func:`gauss_newton_covariance`), the rod problem, and the
tendon-robot problem of eq. 4.1 (:class:`TendonProblem`: :func:`fit_tendon` for one
case, :func:`track_tendon` for a sequence of frames each warm-started from the last,
:func:`calibrate_density` for the linear density of sec. 4.2.1).
"""

from ._estimate import METHODS, SOLVERS, LoadRow, RodFit, estimate_rod, fit_rod, noise_from_data
from ._rod_problem import DiracModel, FourierModel, GaussianModel, LoadModel, RodShapeProblem
from ._solvers import LeastSquaresResult, fd_jacobian, gauss_newton_covariance, iterated_ekf, levenberg_marquardt
from ._tendon import DensityCalibration, TendonEstimate, TendonProblem, calibrate_density
from ._tendon import estimate_case as fit_tendon
from ._tendon import track as track_tendon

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
    "DensityCalibration",
    "TendonEstimate",
    "TendonProblem",
    "calibrate_density",
    "fit_tendon",
    "track_tendon",
]
