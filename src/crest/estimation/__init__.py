"""Shape-based load estimation (dissertation ch. 3 and sec. 4.1).

Generic solvers on batched residual functions (:func:`levenberg_marquardt`,
:func:`iterated_ekf`, :func:`gauss_newton_covariance`) and the rod problem.
"""

from ._solvers import LeastSquaresResult, fd_jacobian, gauss_newton_covariance, iterated_ekf, levenberg_marquardt

__all__ = [
    "LeastSquaresResult",
    "fd_jacobian",
    "gauss_newton_covariance",
    "iterated_ekf",
    "levenberg_marquardt",
]
