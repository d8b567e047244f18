"""Pseudo-inverses: truncated (rank tolerance) and the TPM paper's damped pivots."""

from __future__ import annotations

import numpy as np

# singular values at or below RTOL * s_max are treated as zero (the scenarios' rank tolerance)
RTOL = 1e-10
# the damped inverse drops singular values below this absolute floor
DROP = 1e-10
# a stack whose Cholesky factor of S S^T has diagonal entries within this ratio is well conditioned enough
# (condition number about 1e3) for the normal equations to lose nothing against the SVD
_CHOLESKY_RATIO = 1e-3


def _row_space_factor(A: np.ndarray) -> np.ndarray | None:
    """L^-1 with A A^T = L L^T when A has full row rank and is well conditioned, else None (take the SVD)."""
    if not 0 < A.shape[0] <= A.shape[1]:
        return None
    try:
        L = np.linalg.cholesky(A @ A.T)
    except np.linalg.LinAlgError:
        return None
    d = np.diag(L)
    if d.min() <= _CHOLESKY_RATIO * d.max():
        return None
    return np.linalg.inv(L)


def pinv(A: np.ndarray, rtol: float = RTOL, atol: float = 0.0) -> np.ndarray:
    """Moore-Penrose pseudo-inverse by SVD, singular values <= max(rtol * s_max, atol) treated as zero.

    `atol` sets the scale from outside A: a projected Jacobian J P that is ~1e-16 because the task depends on
    higher ones must read as zero, not be inverted relative to its own tiny s_max.
    """
    if A.shape[0] == 1:
        # one row: its norm is the only singular value
        n2 = float(A[0] @ A[0])
        return A.T / n2 if n2 > 0.0 and n2 > atol * atol else np.zeros((A.shape[1], 1))
    Linv = _row_space_factor(A)
    # s_min(A) >= 1 / |L^-1|_F: when that clears atol (and the ratio test rtol), no singular value is dropped
    if Linv is not None and float((Linv * Linv).sum()) * atol * atol < 1.0:
        # full row rank: A^+ = A^T (A A^T)^-1 = A^T L^-T L^-1
        return A.T @ (Linv.T @ Linv)
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    if s.size == 0 or s[0] == 0.0:
        return np.zeros((A.shape[1], A.shape[0]))
    inv = np.where(s > max(rtol * s[0], atol), 1.0 / np.where(s > 0, s, 1.0), 0.0)
    return (Vt.T * inv) @ U.T


def damped_pinv(M: np.ndarray, eps: float = 0.1, lambda_max: float = 0.05) -> np.ndarray:
    """The damped inverse of a TPM pivot block (TPM paper, section II; Flacco 2016).

    With s_m the smallest singular value: the exact inverse when s_m > eps; otherwise
    lambda^2 = (1 - (s_m / eps)^2) lambda_max^2 and inverse singular values s_i / (s_i^2 + lambda^2),
    singular values below 1e-10 dropped.
    """
    if M.shape == (1, 1):
        # a scalar pivot (a 1-row task): the same rule without an SVD
        s1 = abs(M[0, 0])
        if s1 > eps:
            return 1.0 / M
        lam2 = (1.0 - (s1 / eps) ** 2) * lambda_max**2
        return M / (s1 * s1 + lam2) if s1 > DROP else np.zeros((1, 1))
    if M.shape[0] == M.shape[1]:
        # s_m = 1 / ||M^-1||_2 >= 1 / ||M^-1||_F: when the Frobenius bound already clears eps, the pivot is
        # well conditioned and its exact inverse is the answer, without an SVD
        try:
            inv = np.linalg.inv(M)
        except np.linalg.LinAlgError:
            inv = None
        if inv is not None and float((inv * inv).sum()) * eps * eps < 1.0:  # False for NaN and inf too
            return inv
    U, s, Vt = np.linalg.svd(M)
    s_m = s[-1]
    if s_m > eps:
        return (Vt.T / s) @ U.T
    lam2 = (1.0 - (s_m / eps) ** 2) * lambda_max**2
    inv = np.where(s > DROP, s / (s * s + lam2), 0.0)
    return (Vt.T * inv) @ U.T


def null_space_basis_complement(S: np.ndarray, rtol: float = RTOL) -> np.ndarray:
    """Orthonormal basis V_r (n x r) of the row space of S, so that N = I - S^+ S = I - V_r V_r^T."""
    if S.shape[0] == 1:
        norm = float(np.sqrt(S[0] @ S[0]))
        return S.T / norm if norm > 0.0 else np.zeros((S.shape[1], 0))
    Linv = _row_space_factor(S)
    if Linv is not None:
        # S^T L^-T has orthonormal columns spanning the row space of S
        return (Linv @ S).T
    _, s, Vt = np.linalg.svd(S, full_matrices=False)
    if s.size == 0 or s[0] == 0.0:
        return np.zeros((S.shape[1], 0))
    return Vt[s > rtol * s[0]].T
