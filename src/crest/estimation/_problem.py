"""The interface every robot's model implements to be fitted by crest's one fitting core.

A *problem* is a weighted least-squares problem in ``n`` unknowns ``x`` (the loads, the
registration, nuisance parameters -- whatever the robot's model needs) with **whitened**
residuals: each residual divided by its noise level, so the objective is
``0.5 * sum(r**2)`` and a good fit has ``r ~ N(0, 1)``.  The core
(:mod:`crest.estimation._solvers`: Levenberg-Marquardt, the iterated EKF of eq. 4.2, the
multi-start driver and the covariance) only ever talks to a problem through this class:

required
    ``n``: number of unknowns; :meth:`residuals` ``(B, n) -> (B, m)`` for a *batch* of
    parameter vectors (one call evaluates many, so a forward-difference Jacobian is one
    call of ``n + 1`` rows -- for a rod one batched integration); :meth:`x_scale` ``(n,)``,
    the typical size of each unknown (the solvers' damping and tests act on ``x / x_scale``).
optional (defaults here)
    :meth:`linearize` ``x -> (r, J)``, the residuals and their Jacobian per unit of ``x``
    (default: batched forward differences; a model with exact sensitivities overrides it);
    :meth:`project` and :meth:`active`, the bounds (default: none); ``n_data``, how many of
    the ``m`` rows are measurements -- the rows after them are priors whose sigmas are known,
    so the covariance scales only the measurement rows by the residuals' level
    (:func:`crest.estimation._covariance.posterior_covariance`); :meth:`solver_options`,
    the problem's convergence policy for each solver (statistical tolerances belong to the
    model: what "converged" means depends on what the residuals are).

A model's mapping from the fitted unknowns to physical loads (``s`` [m], magnitude [N],
their sigmas) stays with its adapter (:func:`crest.estimation.fit_rod`,
:func:`crest.estimation.fit_tendon`), which turns the core's
:class:`~crest.estimation.LeastSquaresResult` into the robot's estimate.  See
``tests/estimation/test_third_robot.py`` for a complete toy robot in a few lines.
"""

from __future__ import annotations

import numpy as np


def _call(fun, X):
    X = np.atleast_2d(X)
    R = np.asarray(fun(X), dtype=float)
    if R.ndim != 2 or R.shape[0] != X.shape[0]:
        raise ValueError(f"residuals must map (B, n) to (B, m); got {R.shape} for B = {X.shape[0]}")
    return R


def fd_jacobian(fun, x, *, x_scale=1.0, step=1e-6, r0=None):
    """Forward-difference Jacobian of a batched ``fun`` in one call.

    ``x`` (n,); the perturbation of unknown ``j`` is ``step * x_scale[j]``.
    Returns ``(r0, J)`` with ``r0`` (m,) and ``J`` (m, n) in the caller's units.
    If ``r0`` is given the base point is not re-evaluated.
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    h = step * np.broadcast_to(np.asarray(x_scale, dtype=float), (n,))
    X = np.repeat(x[None, :], n + (r0 is None), axis=0)
    off = 1 if r0 is None else 0
    X[off + np.arange(n), np.arange(n)] += h
    R = _call(fun, X)
    if r0 is None:
        r0 = R[0]
    J = (R[off:] - r0[None, :]).T / h
    return r0, J


class Problem:
    """Base class of a fittable model (see the module's doc for the contract).

    Subclasses set ``n`` (or a property) and implement :meth:`residuals` and
    :meth:`x_scale`; everything else has a default.
    """

    #: number of unknowns
    n: int
    #: rows of :meth:`residuals` that are measurements (None: all of them); the rest are priors
    n_data: int | None = None
    #: forward-difference step of the default :meth:`linearize`, in scaled unknowns
    fd_step: float = 1e-6

    def residuals(self, X) -> np.ndarray:
        """Whitened residuals ``(B, m)`` of parameter rows ``X`` (B, n); ``inf`` where the model has no solution."""
        raise NotImplementedError

    def x_scale(self) -> np.ndarray:
        """``(n,)`` typical magnitude of each unknown (same units as ``x``)."""
        raise NotImplementedError

    def linearize(self, x, r=None):
        """``(r, J)`` at ``x`` (n,): residuals (m,) and Jacobian (m, n) per unit of ``x``.

        ``r``: the residuals at ``x`` if already known (saves one row).  Default: one
        batched call of forward differences (:func:`fd_jacobian`).
        """
        return fd_jacobian(self.residuals, x, x_scale=self.x_scale(), step=self.fd_step, r0=r)

    def project(self, X) -> np.ndarray:
        """Rows ``X`` moved into the feasible set (default: no bounds)."""
        return np.asarray(X, dtype=float)

    def active(self, x, g) -> np.ndarray:
        """``(n,)`` True for unknowns held on a bound that the gradient ``g`` (per scaled unknown) pushes outward."""
        return np.zeros(np.size(x), dtype=bool)

    def solver_options(self, solver: str) -> dict:
        """Keyword arguments of the core's ``solver`` ("lm" or "ekf") for this model (default: the core's defaults)."""
        return {}


class FunctionProblem(Problem):
    """A plain batched residual function ``fun((B, n)) -> (B, m)`` as a :class:`Problem`.

    ``lower``/``upper``: optional bounds, applied by clipping (:meth:`project`).
    """

    def __init__(self, fun, n, *, x_scale=1.0, lower=None, upper=None, step=1e-6, n_data=None):
        self.fun, self.n, self.fd_step, self.n_data = fun, int(n), float(step), n_data
        self._xs = np.broadcast_to(np.asarray(x_scale, dtype=float), (self.n,)).copy()
        self._lo = None if lower is None else np.broadcast_to(np.asarray(lower, float), (self.n,))
        self._hi = None if upper is None else np.broadcast_to(np.asarray(upper, float), (self.n,))

    def residuals(self, X):
        return _call(self.fun, X)

    def x_scale(self):
        return self._xs

    def project(self, X):
        X = np.asarray(X, dtype=float)
        if self._lo is not None:
            X = np.maximum(X, self._lo)
        if self._hi is not None:
            X = np.minimum(X, self._hi)
        return X


def as_problem(problem, x0, *, x_scale=None, lower=None, upper=None, step=None) -> Problem:
    """``problem`` itself if it is a :class:`Problem`, else the batched function wrapped in one."""
    if isinstance(problem, Problem):
        if x_scale is not None or lower is not None or upper is not None or step is not None:
            raise TypeError("x_scale / lower / upper / step belong to the Problem; pass them only with a plain function")
        return problem
    if not callable(problem):
        raise TypeError(f"expected a Problem or a batched residual function, got {type(problem).__name__}")
    return FunctionProblem(problem, np.size(x0), x_scale=1.0 if x_scale is None else x_scale, lower=lower, upper=upper, step=1e-6 if step is None else step)
