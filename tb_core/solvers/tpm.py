"""The Task Priority Matrix (Flacco 2016; TPM paper, eqs. 7-15), compiled.

Economy QR of the stacked J^T = Q R (eq. 8); block Gauss-Jordan on R with each diagonal pivot block inverted by the
damped pseudo-inverse (eq. 9 and steps 2-4); F is the transpose (eq. 10); J^# = Q R^-T (eq. 11). Then
  velocity level (eq. 7):     qdot  = J^# F pdot
  acceleration level (eq. 14): qddot = J^# F (pdd - Jdot qdot) + (I - J^# J) qdd_0, with qdd_0 = -D qdot (eq. 15).
The caller passes the right-hand sides already formed (rates for eq. 7, pdd - Jdot qdot for eq. 14).

A stack is packed: A (m x n) the Jacobians stacked top first, `ends` the row after each level, b the rates.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numba import njit

from tb_core.solvers.pack import NO_VECTOR, check_stack, pack
from tb_core.solvers.pinv import EMPTY, damped_pinv_kernel, lower_inverse, pinv_kernel, well_conditioned_cholesky

# a Cholesky factor (or an R) whose diagonal spans less than this ratio is well conditioned: R is inverted and,
# for the Cholesky route, squaring the condition number costs no accuracy that matters
_WELL_CONDITIONED = 1e-4
# below this ratio of its diagonal, R from Householder QR is treated as singular (pseudo-inverse, tolerance 1e-10)
_FULL_RANK_RTOL = 1e-8
_PINV_RTOL = 1e-10


class TPMFactors(NamedTuple):
    """What the TPM keeps of a stack: Q, R of J^T = Q R and the task priority matrix F.

    Reorder the tasks and only F changes. `R_inv_T` is R^-T when R is invertible (J^# = Q R^-T, eq. 11), else
    a 0 x 0 array and the pseudo-inverse of R^T is used.
    """

    Q: np.ndarray
    R: np.ndarray
    F: np.ndarray
    R_inv_T: np.ndarray


@njit(cache=True)
def _qr(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Householder economy QR (LAPACK), as C-ordered arrays."""
    Q, R = np.linalg.qr(np.ascontiguousarray(M))
    return np.ascontiguousarray(Q), np.ascontiguousarray(R)


@njit(cache=True)
def qr_of_transpose(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Economy QR of A^T (eq. 8), and R^-T when R is invertible (else 0 x 0).

    For a well-conditioned stack with m <= n the same factors come cheaper from the Cholesky factor of
    A A^T = R^T R = L L^T (R = L^T with a positive diagonal, R^-T = L^-1, Q = A^T L^-T); a stack that is rank
    deficient or badly conditioned takes Householder QR.
    """
    m, n = A.shape
    if m > n:
        # more rows than joints (necessarily dependent): pad to the m x m R of eq. 8 with zero rows, so that the
        # pivots of the rows beyond n are zero blocks, which the damped inverse drops
        Qn, Rn = _qr(A.T)
        Q = np.zeros((n, m))
        Q[:, :n] = Qn
        R = np.zeros((m, m))
        R[:n] = Rn
        return Q, R, EMPTY
    L, ok = well_conditioned_cholesky(A @ A.T, _WELL_CONDITIONED)
    if ok:
        L_inv = lower_inverse(L)
        return np.ascontiguousarray((L_inv @ A).T), np.ascontiguousarray(L.T), L_inv
    Q, R = _qr(A.T)
    d = np.abs(np.diag(R))
    if d.min() > _FULL_RANK_RTOL * max(d.max(), 1e-300):
        return Q, R, np.ascontiguousarray(lower_inverse(np.ascontiguousarray(R.T)))
    return Q, R, EMPTY


@njit(cache=True)
def tpm_factor_kernel(
    A: np.ndarray, ends: np.ndarray, eps: float, lambda_max: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Q, R, F and R^-T of a packed stack (eqs. 8-10, steps 1-5)."""
    Q, R, R_inv_T = qr_of_transpose(A)
    B = R.copy()  # eq. 9
    i = 0
    for j in ends:
        # the pivot block is still R_kk (only rows above it have changed), and the inverse of a diagonal block of
        # a triangular R is that block of R^-1: with R^-T at hand the exact inverse costs nothing
        inverse = EMPTY if R_inv_T.shape[0] == 0 else np.ascontiguousarray(R_inv_T[i:j, i:j].T)
        P = damped_pinv_kernel(np.ascontiguousarray(B[i:j, i:j]), eps, lambda_max, inverse)
        # (contiguous copies of the blocks: numba's matrix product wants them)
        B[i:j, i:] = P @ np.ascontiguousarray(B[i:j, i:])  # step 2: pivot block row times the pivot's inverse
        if i:
            B[:i, i:] -= np.ascontiguousarray(B[:i, i:j]) @ np.ascontiguousarray(B[i:j, i:])  # step 3: eliminate above
        i = j
    return Q, R, np.ascontiguousarray(B.T), R_inv_T


@njit(cache=True)
def _apply_pinv(Q: np.ndarray, R: np.ndarray, R_inv_T: np.ndarray, y: np.ndarray) -> np.ndarray:
    """J^# y = Q R^-T y (eq. 11); the pseudo-inverse of R^T when the stack is rank deficient."""
    if R_inv_T.shape[0] != 0:
        return Q @ (R_inv_T @ y)
    return Q @ (pinv_kernel(np.ascontiguousarray(R.T), _PINV_RTOL, 0.0) @ y)


@njit(cache=True)
def tpm_kernel(
    A: np.ndarray, ends: np.ndarray, b: np.ndarray, null_space_term: np.ndarray, eps: float, lambda_max: float
) -> np.ndarray:
    """J^# F b + (I - J^# J) z for a packed stack; z = `null_space_term`, or no null-space term when it is empty."""
    Q, R, F, R_inv_T = tpm_factor_kernel(A, ends, eps, lambda_max)
    x = _apply_pinv(Q, R, R_inv_T, F @ b)
    z = null_space_term
    if z.shape[0] != 0:
        # (I - J^# J) z; with R invertible J^# J = Q R^-T R^T Q^T = Q Q^T
        if R_inv_T.shape[0] != 0:
            x += z - Q @ (Q.T @ z)
        else:
            x += z - _apply_pinv(Q, R, R_inv_T, A @ z)
    return x


def tpm_factors(jacobians: Sequence[np.ndarray], *, eps: float = 0.1, lambda_max: float = 0.05) -> TPMFactors:
    """QR of the stacked J^T (eq. 8) and the task priority matrix F (eqs. 9-10, steps 1-5)."""
    A, ends, _ = pack(jacobians, [np.zeros(len(J)) for J in jacobians])
    return TPMFactors(*tpm_factor_kernel(A, ends, eps, lambda_max))


def tpm(
    jacobians: Sequence[np.ndarray],
    rates: Sequence[np.ndarray],
    *,
    null_space_term: np.ndarray | None = None,
    eps: float = 0.1,
    lambda_max: float = 0.05,
    validate: bool = True,
) -> np.ndarray:
    """J^# F b (+ (I - J^# J) null_space_term): eq. 7 with rates, eq. 14 with pdd - Jdot qdot and qdd_0.

    `validate=False` skips the shape checks, for a caller that assembles its stack itself.
    """
    if validate:
        check_stack(jacobians, rates)
    A, ends, b = pack(jacobians, rates)
    z = NO_VECTOR if null_space_term is None else np.ascontiguousarray(null_space_term, dtype=float)
    return tpm_kernel(A, ends, b, z, eps, lambda_max)
