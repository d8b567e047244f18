"""Pseudo-inverses: truncated (rank tolerance) and the TPM paper's damped pivots."""

from __future__ import annotations

import numpy as np

# singular values at or below RTOL * s_max are treated as zero (the scenarios' rank tolerance)
RTOL = 1e-10
# the damped inverse drops singular values below this absolute floor
DROP = 1e-10


def pinv(A: np.ndarray, rtol: float = RTOL) -> np.ndarray:
    """Moore-Penrose pseudo-inverse by SVD, singular values <= rtol * s_max treated as zero."""
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    if s.size == 0 or s[0] == 0.0:
        return np.zeros((A.shape[1], A.shape[0]))
    inv = np.where(s > rtol * s[0], 1.0 / np.where(s > 0, s, 1.0), 0.0)
    return (Vt.T * inv) @ U.T


def damped_pinv(M: np.ndarray, eps: float = 0.1, lambda_max: float = 0.05) -> np.ndarray:
    """The damped inverse of a TPM pivot block (TPM paper, section II; Flacco 2016).

    With s_m the smallest singular value: the exact inverse when s_m > eps; otherwise
    lambda^2 = (1 - (s_m / eps)^2) lambda_max^2 and inverse singular values s_i / (s_i^2 + lambda^2),
    singular values below 1e-10 dropped.
    """
    U, s, Vt = np.linalg.svd(M)
    s_m = s[-1]
    if s_m > eps:
        return (Vt.T / s) @ U.T
    lam2 = (1.0 - (s_m / eps) ** 2) * lambda_max**2
    inv = np.where(s > DROP, s / (s * s + lam2), 0.0)
    return (Vt.T * inv) @ U.T


def null_space_basis_complement(S: np.ndarray, rtol: float = RTOL) -> np.ndarray:
    """Orthonormal basis V_r (n x r) of the row space of S, so that N = I - S^+ S = I - V_r V_r^T."""
    _, s, Vt = np.linalg.svd(S, full_matrices=False)
    if s.size == 0 or s[0] == 0.0:
        return np.zeros((S.shape[1], 0))
    return Vt[s > rtol * s[0]].T
