"""Small dense linear systems in compiled code: LU with partial pivoting (the PCR and the shooting
solvers' Newton steps; 3-42 unknowns, where a LAPACK call from numba costs more than the arithmetic)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def lu_factor(A, piv):
    """In-place LU factorization with partial pivoting of the square ``A``; False if a pivot is zero."""
    n = A.shape[0]
    for k in range(n):
        p = k
        best = abs(A[k, k])
        for i in range(k + 1, n):
            if abs(A[i, k]) > best:
                best = abs(A[i, k])
                p = i
        piv[k] = p
        if not best > 0.0:
            return False
        if p != k:
            for j in range(n):
                A[k, j], A[p, j] = A[p, j], A[k, j]
        inv = 1.0 / A[k, k]
        for i in range(k + 1, n):
            f = A[i, k] * inv
            A[i, k] = f
            if f != 0.0:
                for j in range(k + 1, n):
                    A[i, j] -= f * A[k, j]
    return True


@njit(cache=True)
def lu_solve(LU, piv, b, x):
    """``x = A^-1 b`` from :func:`lu_factor`'s ``LU, piv`` (``b`` is not modified)."""
    n = LU.shape[0]
    for i in range(n):
        x[i] = b[i]
    for k in range(n):
        p = piv[k]
        if p != k:
            x[k], x[p] = x[p], x[k]
    for i in range(n):
        acc = x[i]
        for j in range(i):
            acc -= LU[i, j] * x[j]
        x[i] = acc
    for i in range(n - 1, -1, -1):
        acc = x[i]
        for j in range(i + 1, n):
            acc -= LU[i, j] * x[j]
        x[i] = acc / LU[i, i]


@njit(cache=True)
def solve_small(A, b, x, piv):
    """``x = A^-1 b`` (``A`` overwritten by its LU factors, ``piv`` (n,) int scratch); False if a pivot
    is zero or the result is not finite."""
    if not lu_factor(A, piv):
        return False
    lu_solve(A, piv, b, x)
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


@njit(cache=True)
def lu_solve_columns(LU, piv, B, X, lo):
    """``X = A^-1 B`` for the columns of ``B (n, m)`` from :func:`lu_factor`'s ``LU, piv``, rows ``lo:`` only.

    Each column gets :func:`lu_solve`'s operations in its order (bitwise equal),
    with the columns as the inner loop (independent, so the substitutions do
    not wait on one accumulator); the back substitution stops at row ``lo``
    (rows ``< lo`` of ``X`` are left as scratch).
    """
    n, m = B.shape
    for i in range(n):
        for c in range(m):
            X[i, c] = B[i, c]
    for k in range(n):
        p = piv[k]
        if p != k:
            for c in range(m):
                X[k, c], X[p, c] = X[p, c], X[k, c]
    for i in range(n):
        for j in range(i):
            f = LU[i, j]
            for c in range(m):
                X[i, c] -= f * X[j, c]
    for i in range(n - 1, lo - 1, -1):
        for j in range(i + 1, n):
            f = LU[i, j]
            for c in range(m):
                X[i, c] -= f * X[j, c]
        d = LU[i, i]
        for c in range(m):
            X[i, c] = X[i, c] / d
