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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
    H = (P - pc).T @ (Q - qc)
    U, S, Vt = np.linalg.svd(H)
    if S[1] <= 1e-12 * max(S[0], 1e-300):
        raise ValueError("the points lie on one line: the rotation about it is not determined")
    d = 1.0 if np.linalg.det(Vt.T @ U.T) > 0 else -1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    t = qc - R @ pc
    res = np.linalg.norm(P @ R.T + t - Q, axis=1)
    return RigidFit(R=R, t=t, residuals=res)


def registration_sigma(Q, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sigma error ``(rotation (3,) [rad], translation at the origin (3,) [m])`` of :func:`kabsch`.

    For points ``Q`` (N, 3) in the target frame, each measured with isotropic
    noise ``sigma`` [m]: the linearized model ``q_i + omega x q_i + t`` gives
    the covariance ``sigma^2 (J^T J)^-1``, ``J_i = [-q_i^, I]``.
    """
    Q = np.asarray(Q, dtype=float)
    J = np.zeros((3 * len(Q), 6))
    for i, q in enumerate(Q):
        J[3 * i : 3 * i + 3, :3] = -np.array([[0.0, -q[2], q[1]], [q[2], 0.0, -q[0]], [-q[1], q[0], 0.0]])
        J[3 * i : 3 * i + 3, 3:] = np.eye(3)
    sd = sigma * np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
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
