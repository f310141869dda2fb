"""Rigid registration of tracked points onto known positions (no I/O).

:func:`kabsch` finds the proper rotation ``R`` (det +1) and translation ``t``
minimizing ``sum_i |R p_i + t - q_i|^2`` (Kabsch 1976; Umeyama 1991 for the
reflection guard): centre both sets, take the SVD of the cross-covariance
``H = sum (p_i - p_bar)(q_i - q_bar)^T = U S V^T``, and
``R = V diag(1, 1, d) U^T`` with ``d = sign det(V U^T)``.  ``crest ingest`` uses
it to map a case's markers from the tracker's frame onto the robot's base frame
through the markers fixed to the base (contract 2, ``[tracker] base_markers_mm``).

:func:`registration_sigma` gives the one-sigma error of that fit at the base
frame's origin (rotation [rad], translation [m]) for isotropic marker noise.
:func:`rotation` (Rodrigues) and :func:`register` apply a registration twist
``zeta = [omega, t]`` -- the estimators' registration unknowns (eq. 4.1).

:func:`pool_registrations`: when the robot's base and the tracker stay put between
cases, every case shares one registration, and a fit through all cases' base
markers has about ``1 / n_cases`` of one case's error covariance.  It tests each
case against the common registration of the others (the base-marker noise
estimated from the per-case Kabsch residuals) and pools the consistent ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mechanics._lie import hat, so3_log


@dataclass(frozen=True)
class RigidFit:
    R: np.ndarray  # (3, 3) proper rotation, tracker -> base
    t: np.ndarray  # (3,) m
    residuals: np.ndarray  # (N,) m, |R p_i + t - q_i| per point

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.residuals**2)))

    def apply(self, P) -> np.ndarray:
        """Points ``P`` (..., 3) of the source frame in the target frame."""
        return np.asarray(P, dtype=float) @ self.R.T + self.t


def kabsch(P, Q) -> RigidFit:
    """Least-squares rigid motion taking points ``P`` (N, 3) onto ``Q`` (N, 3), N >= 3 not in a line."""
    P = np.asarray(P, dtype=float)
    Q = np.asarray(Q, dtype=float)
    if P.shape != Q.shape or P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 3:
        raise ValueError(f"needs two (N, 3) point sets with N >= 3, got {P.shape} and {Q.shape}")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(Q))):
        raise ValueError("points must be finite")
    pc, qc = P.mean(axis=0), Q.mean(axis=0)
    R = _rotation_of((P - pc).T @ (Q - qc))
    t = qc - R @ pc
    res = np.linalg.norm(P @ R.T + t - Q, axis=1)
    return RigidFit(R=R, t=t, residuals=res)


def _rotation_of(H) -> np.ndarray:
    """The proper rotation maximizing ``trace(R H)`` for the cross-covariance ``H`` (3, 3)."""
    U, S, Vt = np.linalg.svd(H)
    if S[1] <= 1e-12 * max(S[0], 1e-300):
        raise ValueError("the points lie on one line: the rotation about it is not determined")
    d = 1.0 if np.linalg.det(Vt.T @ U.T) > 0 else -1.0
    return Vt.T @ np.diag([1.0, 1.0, d]) @ U.T


def registration_jtj(Q) -> np.ndarray:
    """``J^T J`` (6, 6) of the linearized rigid fit through points ``Q`` (N, 3) of the target
    frame: ``q_i + omega x q_i + t``, ``J_i = [-q_i^, I]``; the fit's error covariance for
    isotropic point noise ``sigma`` is ``sigma^2 (J^T J)^-1``."""
    Q = np.asarray(Q, dtype=float).reshape(-1, 3)
    A = np.zeros((6, 6))
    A[3:, 3:] = len(Q) * np.eye(3)
    for X in hat(Q):
        A[:3, :3] += X.T @ X
        A[:3, 3:] -= X.T
    A[3:, :3] = A[:3, 3:].T
    return A


def registration_sigma(Q, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sigma error ``(rotation (3,) [rad], translation at the origin (3,) [m])`` of :func:`kabsch`.

    For points ``Q`` (N, 3) in the target frame, each measured with isotropic
    noise ``sigma`` [m]: the linearized model ``q_i + omega x q_i + t`` gives
    the covariance ``sigma^2 (J^T J)^-1``, ``J_i = [-q_i^, I]``.
    """
    sd = sigma * np.sqrt(np.diag(np.linalg.inv(registration_jtj(Q))))
    return sd[:3], sd[3:]


def rotation_angle(R) -> float:
    """Angle [rad] of rotation matrix ``R``."""
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def rotation(omega) -> np.ndarray:
    """Rodrigues ``exp(omega^)`` for ``omega`` (B, 3) -> (B, 3, 3)."""
    w = np.atleast_2d(np.asarray(omega, dtype=float))
    th = np.linalg.norm(w, axis=1)
    small = th < 1e-8
    a = np.where(small, 1.0 - th**2 / 6, np.sin(th) / np.where(small, 1.0, th))
    b = np.where(small, 0.5 - th**2 / 24, (1 - np.cos(th)) / np.where(small, 1.0, th) ** 2)
    W = np.zeros((len(w), 3, 3))
    W[:, 0, 1], W[:, 0, 2], W[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    W[:, 1, 0], W[:, 2, 0], W[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return np.eye(3) + a[:, None, None] * W + b[:, None, None] * (W @ W)


def register(P, zeta) -> np.ndarray:
    """``T(zeta) P``: points (B, D, 3) of the base frame in the tracker frame."""
    zeta = np.atleast_2d(zeta)
    return np.einsum("bij,bdj->bdi", rotation(zeta[:, :3]), P) + zeta[:, None, 3:6]


def twist_between(a: RigidFit, b: RigidFit) -> np.ndarray:
    """``[omega rad, t m]`` (6,): the rigid motion of the target frame taking ``b``'s
    registered points onto ``a``'s (``a = exp(omega^) b + t`` at the target origin), the
    difference of two registrations in the linearization of :func:`registration_jtj`."""
    dR = a.R @ b.R.T
    return np.concatenate([so3_log(dR), a.t - dR @ b.t])


@dataclass(frozen=True)
class PooledRegistration:
    """:func:`pool_registrations`' answer for C cases."""

    fit: RigidFit | None  # the common registration of the pooled cases (None: nothing pooled)
    pooled: np.ndarray  # (C,) bool: the case uses ``fit``
    own: list  # (C,) each case's own RigidFit
    noise: float  # m, base-marker noise estimated from the per-case Kabsch residuals
    dof: int  # degrees of freedom of ``noise``: sum over the cases of 3 n_c - 6
    statistic: np.ndarray  # (C,) F statistic (6, dof) of each case against the others' common registration
    bound: float  # the statistic above which a case is inconsistent
    deviation: np.ndarray  # (C, 6) each case's own registration minus the common one [omega rad, t m]
    jtj: np.ndarray  # (6, 6) sum of the pooled cases' registration_jtj (its error covariance: noise^2 jtj^-1)


def pool_registrations(P_list, Q_list, *, alpha: float = 1e-3, noise_floor: float = 0.0) -> PooledRegistration:
    """Test C cases' rigid registrations for one common registration and pool the consistent ones.

    ``P_list[c]`` (n_c, 3): case c's base markers as tracked; ``Q_list[c]`` (n_c, 3): the same
    markers' known target-frame positions (n_c >= 3).  The base-marker noise ``s`` comes from
    the per-case Kabsch residuals (``s^2 = sum RSS_c / sum (3 n_c - 6)``, at least
    ``noise_floor``).  Case c's own fit minus the common fit of the other pooled cases is, if
    they share one registration, zero-mean with covariance ``s^2 (A_c^-1 + A_rest^-1)`` (``A``:
    :func:`registration_jtj`), so ``d^T cov^-1 d / 6`` follows an F(6, dof) law; a case above
    its ``1 - alpha`` quantile is inconsistent (its base moved).  The worst inconsistent case is
    set aside and the test repeated until every pooled case passes; the set-aside cases are then
    tested against the final common fit.  Fewer than two cases: nothing is pooled.
    """
    from scipy.stats import f as f_dist

    P_list = [np.asarray(P, dtype=float) for P in P_list]
    Q_list = [np.asarray(Q, dtype=float) for Q in Q_list]
    C = len(P_list)
    own = [kabsch(P, Q) for P, Q in zip(P_list, Q_list)]
    # each case's moments about one reference point (the common fits of any subset from sums)
    p0 = np.mean([P.mean(axis=0) for P in P_list], axis=0) if C else np.zeros(3)
    q0 = np.mean([Q.mean(axis=0) for Q in Q_list], axis=0) if C else np.zeros(3)
    n_c = np.array([len(P) for P in P_list], dtype=float)
    sp = np.array([(P - p0).sum(axis=0) for P in P_list]).reshape(C, 3)
    sq = np.array([(Q - q0).sum(axis=0) for Q in Q_list]).reshape(C, 3)
    spq = np.array([(P - p0).T @ (Q - q0) for P, Q in zip(P_list, Q_list)]).reshape(C, 3, 3)
    dof = int(sum(3 * len(P) - 6 for P in P_list))
    rss = float(sum(np.sum(f.residuals**2) for f in own))
    noise = max(np.sqrt(rss / dof) if dof > 0 else 0.0, noise_floor)
    A = np.array([registration_jtj(Q) for Q in Q_list]).reshape(C, 6, 6)
    bound = float(f_dist.ppf(1.0 - alpha, 6, max(dof, 1)))
    stat = np.full(C, np.nan)
    dev = np.full((C, 6), np.nan)
    pooled = np.ones(C, dtype=bool) if C >= 2 else np.zeros(C, dtype=bool)

    def common(mask):
        """The least-squares rigid fit through the base markers of the cases in ``mask``, and its J^T J."""
        n, a, b = n_c[mask].sum(), sp[mask].sum(axis=0), sq[mask].sum(axis=0)
        R = _rotation_of(spq[mask].sum(axis=0) - np.outer(a, b) / n)
        t = q0 + b / n - R @ (p0 + a / n)
        return RigidFit(R=R, t=t, residuals=np.zeros(0)), A[mask].sum(axis=0)

    def test(c, fit, A_rest):
        d = twist_between(own[c], fit)
        cov = noise**2 * (np.linalg.inv(A[c]) + np.linalg.inv(A_rest))
        return float(d @ np.linalg.solve(cov, d) / 6.0), d

    while pooled.sum() >= 2:
        for c in np.nonzero(pooled)[0]:
            rest = pooled.copy()
            rest[c] = False
            stat[c], dev[c] = test(c, *common(rest))
        worst = int(np.nanargmax(np.where(pooled, stat, -np.inf)))
        if stat[worst] <= bound:
            break
        pooled[worst] = False
    if pooled.sum() < 2:
        pooled[:] = False
    fit, A_pool = common(pooled) if pooled.any() else (None, np.zeros((6, 6)))
    if fit is not None:  # with its residuals
        idx = np.nonzero(pooled)[0]
        fit = kabsch(np.concatenate([P_list[i] for i in idx]), np.concatenate([Q_list[i] for i in idx]))
    if fit is not None:
        for c in np.nonzero(~pooled)[0]:
            stat[c], dev[c] = test(c, fit, A_pool)
    return PooledRegistration(fit=fit, pooled=pooled, own=own, noise=float(noise), dof=dof, statistic=stat, bound=bound, deviation=dev, jtj=A_pool)
