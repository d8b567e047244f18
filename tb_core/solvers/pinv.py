"""Pseudo-inverses: truncated (rank tolerance) and the TPM paper's damped pivots."""

from __future__ import annotations

import numpy as np

# singular values at or below RTOL * s_max are treated as zero (the scenarios' rank tolerance)
RTOL = 1e-10
# the damped inverse drops singular values below this absolute floor
DROP = 1e-10
# a matrix whose Cholesky factor of A A^T has diagonal entries within this ratio is well conditioned enough
# (condition number about 1e3) for the normal equations to lose nothing against the SVD
_CHOLESKY_RATIO = 1e-3


def well_conditioned_cholesky(G: np.ndarray, ratio: float = _CHOLESKY_RATIO) -> np.ndarray | None:
    """L with G = L L^T when G is positive definite and L's diagonal spans less than 1 / ratio, else None."""
    try:
        L = np.linalg.cholesky(G)
    except np.linalg.LinAlgError:
        return None
    d = L.diagonal()
    return L if d.min() > ratio * d.max() else None


def row_space(A: np.ndarray, rtol: float = RTOL, atol: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(V, M) with V (n x r) an orthonormal basis of A's row space and A^+ = V M (M is r x m).

    Singular values <= max(rtol * s_max, atol) are treated as zero. One factorisation serves both the
    pseudo-inverse and the null-space projector N = I - A^+ A = I - V V^T. `atol` sets the scale from outside A:
    a projected Jacobian J P that is ~1e-16 because the task depends on higher ones must read as zero, not be
    inverted relative to its own tiny s_max.
    """
    m, n = A.shape
    if m == 1:
        # one row: its norm is the only singular value
        norm = float(np.sqrt(A[0] @ A[0]))
        if norm == 0.0 or norm <= atol:
            return np.zeros((n, 0)), np.zeros((0, 1))
        return A.T / norm, np.array([[1.0 / norm]])
    if 0 < m <= n:
        G = A @ A.T
        if G[0, 0] == 1.0 and np.array_equal(G, np.eye(m)):
            # orthonormal rows (a joint selection such as a posture task): A^+ = A^T
            return A.T, np.eye(m)
        L = well_conditioned_cholesky(G)
        if L is not None:
            Linv = np.linalg.inv(L)
            # s_min(A) >= 1 / |L^-1|_F: when that clears atol (and the ratio test rtol), nothing is dropped;
            # then A = L Q^T with Q = (L^-1 A)^T orthonormal, and A^+ = Q L^-1
            if atol == 0.0 or float((Linv * Linv).sum()) * atol * atol < 1.0:
                return (Linv @ A).T, Linv
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    if s.size == 0 or s[0] == 0.0:
        return np.zeros((n, 0)), np.zeros((0, m))
    keep = s > max(rtol * s[0], atol)
    return Vt[keep].T, U[:, keep].T / s[keep, None]


def pinv(A: np.ndarray, rtol: float = RTOL, atol: float = 0.0) -> np.ndarray:
    """Moore-Penrose pseudo-inverse, singular values <= max(rtol * s_max, atol) treated as zero (see `row_space`)."""
    V, M = row_space(A, rtol, atol)
    return V @ M


def damped_pinv(
    M: np.ndarray, eps: float = 0.1, lambda_max: float = 0.05, *, inverse: np.ndarray | None = None
) -> np.ndarray:
    """The damped inverse of a TPM pivot block (TPM paper, section II; Flacco 2016).

    With s_m the smallest singular value: the exact inverse when s_m > eps; otherwise
    lambda^2 = (1 - (s_m / eps)^2) lambda_max^2 and inverse singular values s_i / (s_i^2 + lambda^2),
    singular values below 1e-10 dropped. `inverse` is M^-1 when the caller already has it.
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
        inv = inverse
        if inv is None:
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
