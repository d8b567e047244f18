"""Pseudo-inverses, compiled: truncated (rank tolerance) and the TPM paper's damped pivots.

Small dense matrices (at most a few rows by the robot's joints): the well-conditioned cases take a hand-written
Cholesky factor and triangular inverse, which cost no LAPACK call; rank-deficient or badly conditioned ones take
the SVD, as exact as before.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# singular values at or below RTOL * s_max are treated as zero (the scenarios' rank tolerance)
RTOL = 1e-10
# the damped inverse drops singular values below this absolute floor
DROP = 1e-10
# a matrix whose Cholesky factor of A A^T has diagonal entries within this ratio is well conditioned enough
# (condition number about 1e3) for the normal equations to lose nothing against the SVD
CHOLESKY_RATIO = 1e-3

EMPTY = np.zeros((0, 0))


@njit(cache=True)
def cholesky(G: np.ndarray) -> tuple[np.ndarray, bool]:
    """(L, True) with G = L L^T for a positive definite G; (partial L, False) otherwise."""
    m = G.shape[0]
    L = np.zeros((m, m))
    for j in range(m):
        s = G[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:  # also False for NaN
            return L, False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, m):
            t = G[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
    return L, True


@njit(cache=True)
def lower_inverse(L: np.ndarray) -> np.ndarray:
    """L^-1 of a lower-triangular L with a non-zero diagonal, by forward substitution."""
    m = L.shape[0]
    X = np.zeros((m, m))
    for c in range(m):
        X[c, c] = 1.0 / L[c, c]
        for i in range(c + 1, m):
            t = 0.0
            for k in range(c, i):
                t -= L[i, k] * X[k, c]
            X[i, c] = t / L[i, i]
    return X


@njit(cache=True)
def well_conditioned_cholesky(G: np.ndarray, ratio: float) -> tuple[np.ndarray, bool]:
    """(L, True) with G = L L^T when G is positive definite and L's diagonal spans less than 1 / ratio."""
    L, ok = cholesky(G)
    if not ok:
        return L, False
    d_min, d_max = L[0, 0], L[0, 0]
    for i in range(1, L.shape[0]):
        d_min, d_max = min(d_min, L[i, i]), max(d_max, L[i, i])
    return L, d_min > ratio * d_max


@njit(cache=True)
def _is_identity(G: np.ndarray) -> bool:
    m = G.shape[0]
    for i in range(m):
        for j in range(m):
            if G[i, j] != (1.0 if i == j else 0.0):
                return False
    return True


@njit(cache=True)
def row_space(A: np.ndarray, rtol: float, atol: float) -> tuple[np.ndarray, np.ndarray]:
    """(V, M) with V (n x r) an orthonormal basis of A's row space and A^+ = V M (M is r x m).

    Singular values <= max(rtol * s_max, atol) are treated as zero. One factorisation serves both the
    pseudo-inverse and the null-space projector N = I - A^+ A = I - V V^T. `atol` sets the scale from outside A:
    a projected Jacobian J P that is ~1e-16 because the task depends on higher ones must read as zero, not be
    inverted relative to its own tiny s_max.
    """
    m, n = A.shape
    if m == 1:
        # one row: its norm is the only singular value
        norm = math.sqrt(np.dot(A[0], A[0]))
        if norm == 0.0 or norm <= atol:
            return np.zeros((n, 0)), np.zeros((0, 1))
        M1 = np.empty((1, 1))
        M1[0, 0] = 1.0 / norm
        return np.ascontiguousarray(A.T) / norm, M1
    if 0 < m <= n:
        G = A @ A.T
        if G[0, 0] == 1.0 and _is_identity(G):
            # orthonormal rows (a joint selection such as a posture task): A^+ = A^T
            return np.ascontiguousarray(A.T), np.eye(m)
        L, ok = well_conditioned_cholesky(G, CHOLESKY_RATIO)
        if ok:
            Linv = lower_inverse(L)
            # s_min(A) >= 1 / |L^-1|_F: when that clears atol (and the ratio test rtol), nothing is dropped;
            # then A = L Q^T with Q = (L^-1 A)^T orthonormal, and A^+ = Q L^-1
            if atol == 0.0 or np.sum(Linv * Linv) * atol * atol < 1.0:
                return np.ascontiguousarray((Linv @ A).T), Linv
    if m == 0:
        return np.zeros((n, 0)), np.zeros((0, m))
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    if s[0] == 0.0:
        return np.zeros((n, 0)), np.zeros((0, m))
    cut = max(rtol * s[0], atol)
    r = 0
    while r < s.size and s[r] > cut:  # singular values come sorted, largest first
        r += 1
    V = np.ascontiguousarray(Vt[:r].T)
    M = np.ascontiguousarray(U[:, :r].T)
    for i in range(r):
        M[i] /= s[i]
    return V, M


@njit(cache=True)
def pinv_kernel(A: np.ndarray, rtol: float, atol: float) -> np.ndarray:
    V, M = row_space(A, rtol, atol)
    return V @ M


def pinv(A: np.ndarray, rtol: float = RTOL, atol: float = 0.0) -> np.ndarray:
    """Moore-Penrose pseudo-inverse, singular values <= max(rtol * s_max, atol) treated as zero (see `row_space`)."""
    A = np.ascontiguousarray(A, dtype=float)
    if A.ndim != 2:
        raise ValueError(f"pinv needs a 2-D matrix, got shape {A.shape}")
    return pinv_kernel(A, rtol, atol)


@njit(cache=True)
def damped_pinv_kernel(M: np.ndarray, eps: float, lambda_max: float, inverse: np.ndarray) -> np.ndarray:
    """The damped inverse of a TPM pivot block (TPM paper, section II; Flacco 2016).

    With s_m the smallest singular value: the exact inverse when s_m > eps; otherwise
    lambda^2 = (1 - (s_m / eps)^2) lambda_max^2 and inverse singular values s_i / (s_i^2 + lambda^2),
    singular values below 1e-10 dropped. `inverse` is M^-1 when the caller already has it (else 0 x 0: the SVD
    decides).
    """
    k = M.shape[0]
    if k == 1 and M.shape[1] == 1:
        # a scalar pivot (a 1-row task): the same rule without an SVD
        out = np.empty((1, 1))
        s1 = abs(M[0, 0])
        if s1 > eps:
            out[0, 0] = 1.0 / M[0, 0]
        elif s1 > DROP:
            out[0, 0] = M[0, 0] / (s1 * s1 + (1.0 - (s1 / eps) ** 2) * lambda_max**2)
        else:
            out[0, 0] = 0.0
        return out
    if inverse.shape[0] == k and np.sum(inverse * inverse) * eps * eps < 1.0:  # False for NaN and inf too
        # s_m = 1 / ||M^-1||_2 >= 1 / ||M^-1||_F: when the Frobenius bound already clears eps, the pivot is
        # well conditioned and its exact inverse is the answer, without an SVD
        return inverse
    U, s, Vt = np.linalg.svd(M)
    s_m = s[-1]
    if s_m > eps:
        scale = 1.0 / s
    else:
        lam2 = (1.0 - (s_m / eps) ** 2) * lambda_max**2
        scale = np.where(s > DROP, s / (s * s + lam2), 0.0)
    return (Vt.T * scale) @ U.T


def damped_pinv(
    M: np.ndarray, eps: float = 0.1, lambda_max: float = 0.05, *, inverse: np.ndarray | None = None
) -> np.ndarray:
    """The damped inverse of a TPM pivot block (see `damped_pinv_kernel`)."""
    M = np.ascontiguousarray(M, dtype=float)
    inv = EMPTY if inverse is None else np.ascontiguousarray(inverse, dtype=float)
    return damped_pinv_kernel(M, eps, lambda_max, inv)
