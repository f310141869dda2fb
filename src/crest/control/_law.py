"""The stiffness control law (eqs. 2.1-2.2) and damped inverse kinetostatics (eqs. 2.8-2.9)."""

from __future__ import annotations

import numpy as np

from ..mechanics._lie import se3_exp, se3_inv, se3_log


def stiffness_matrix(K_d) -> np.ndarray:
    """``K_d`` as a ``(3, 3)`` matrix [N/m] from a scalar, a diagonal ``(3,)`` or a ``(3, 3)``."""
    K = np.asarray(K_d, dtype=float)
    if K.ndim == 0:
        K = K * np.eye(3)
    elif K.shape == (3,):
        K = np.diag(K)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"K_d must be a scalar, 3 diagonal values or a 3x3 matrix [N/m], got {K_d!r}")
    if np.any(np.linalg.eigvalsh(0.5 * (K + K.T)) <= 0):
        raise ValueError("K_d must be positive definite")
    return K


def stiffness_target(p, F, p_r, p_c, K_d, beta: float = 1.0) -> np.ndarray:
    """Eq. 2.2: ``p_t = beta (K_d^-1 F - p + p_r) + p_c`` [m].

    ``p`` estimated plate position, ``F`` estimated external force on the
    plate [N], ``p_r`` reference position, ``p_c`` commanded position.  At
    steady state ``F = K_d (p - p_r)`` (eq. 2.1).
    """
    K = stiffness_matrix(K_d)
    return beta * (np.linalg.solve(K, np.asarray(F, float)) - np.asarray(p, float) + np.asarray(p_r, float)) + np.asarray(p_c, float)


def damped_step(q_m, J, g_hat, g_t, alpha: float = 1.0) -> np.ndarray:
    """Eq. 2.8: ``q_c = q_m + alpha J^-1 log(g_hat^-1 g_t)^v``.

    ``J (6, 6)`` maps strokes to the plate's body twist ``[v, w]``.
    """
    xi = se3_log(se3_inv(g_hat) @ np.asarray(g_t, float))
    return np.asarray(q_m, float) + alpha * np.linalg.solve(J, xi)


def commanded_pose(g_hat, J, q_c, q_m) -> np.ndarray:
    """Eq. 2.9: ``g_c = g_hat exp((J (q_c - q_m))^)``, the pose at the commanded strokes (first order)."""
    return np.asarray(g_hat, float) @ se3_exp(J @ (np.asarray(q_c, float) - np.asarray(q_m, float)))
