"""The Task Priority Matrix (Flacco 2016; TPM paper, eqs. 7-15).

Economy QR of the stacked J^T = Q R (eq. 8); block Gauss-Jordan on R with each diagonal pivot block inverted by the
damped pseudo-inverse (eq. 9 and steps 2-4); F is the transpose (eq. 10); J^# = Q R^-T (eq. 11). Then
  velocity level (eq. 7):     qdot  = J^# F pdot
  acceleration level (eq. 14): qddot = J^# F (pdd - Jdot qdot) + (I - J^# J) qdd_0, with qdd_0 = -D qdot (eq. 15).
The caller passes the right-hand sides already formed (rates for eq. 7, pdd - Jdot qdot for eq. 14).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from tb_core.solvers.pinv import damped_pinv, pinv, well_conditioned_cholesky
from tb_core.solvers.srmtp import _check_stack


class TPMFactors(NamedTuple):
    """What the TPM keeps of a stack: Q, R of J^T = Q R and the task priority matrix F.

    Reorder the tasks and only F changes. `R_inv_T` is R^-T when R is invertible (J^# = Q R^-T, eq. 11), else
    None and the pseudo-inverse of R^T is used.
    """

    Q: np.ndarray
    R: np.ndarray
    F: np.ndarray
    A: np.ndarray
    R_inv_T: np.ndarray | None

    def apply_pinv(self, y: np.ndarray) -> np.ndarray:
        """J^# y = Q R^-T y (eq. 11); the pseudo-inverse of R^T when the stack is rank deficient."""
        if self.R_inv_T is not None:
            return self.Q @ (self.R_inv_T @ y)
        return self.Q @ (pinv(self.R.T) @ y)

    def project_out(self, z: np.ndarray) -> np.ndarray:
        """(I - J^# J) z, the part of z in the null space of the stacked Jacobian (eq. 14)."""
        if self.R_inv_T is not None:
            # J^# J = Q R^-T R^T Q^T = Q Q^T
            return z - self.Q @ (self.Q.T @ z)
        return z - self.apply_pinv(self.A @ z)


# a Cholesky factor (or an R) whose diagonal spans less than this ratio is well conditioned: R is inverted and,
# for the Cholesky route, squaring the condition number costs no accuracy that matters
_WELL_CONDITIONED = 1e-4
# below this ratio of its diagonal, R from Householder QR is treated as singular (pseudo-inverse, tolerance 1e-10)
_FULL_RANK_RTOL = 1e-8


def tpm_factors(jacobians: Sequence[np.ndarray], *, eps: float = 0.1, lambda_max: float = 0.05) -> TPMFactors:
    """QR of the stacked J^T (eq. 8) and the task priority matrix F (eqs. 9-10, steps 1-5)."""
    A = np.vstack(jacobians)
    Q, R, R_inv_T = _qr_of_transpose(A)
    B = R.copy()  # eq. 9
    i = 0
    for J in jacobians:
        j = i + J.shape[0]
        # the pivot block is still R_kk (only rows above it have changed), and the inverse of a diagonal block of
        # a triangular R is that block of R^-1: with R^-T at hand the exact inverse costs nothing
        inverse = None if R_inv_T is None else R_inv_T[i:j, i:j].T
        P = damped_pinv(B[i:j, i:j], eps, lambda_max, inverse=inverse)
        B[i:j, i:] = P @ B[i:j, i:]  # step 2: pivot block row times the pivot's inverse
        if i:
            B[:i, i:] -= B[:i, i:j] @ B[i:j, i:]  # step 3: eliminate the block above the pivot
        i = j
    return TPMFactors(Q=Q, R=R, F=B.T, A=A, R_inv_T=R_inv_T)


def _qr_of_transpose(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Economy QR of A^T (eq. 8), and R^-T when R is invertible.

    For a well-conditioned stack with m <= n the same factors come cheaper from the Cholesky factor of
    A A^T = R^T R = L L^T (R = L^T with a positive diagonal, R^-T = L^-1, Q = A^T L^-T); a stack that is rank
    deficient or badly conditioned takes Householder QR.
    """
    m, n = A.shape
    if m > n:
        # more rows than joints (necessarily dependent): pad to the m x m R of eq. 8 with zero rows, so that the
        # pivots of the rows beyond n are zero blocks, which the damped inverse drops
        Q, R = np.linalg.qr(A.T)
        return np.hstack((Q, np.zeros((n, m - n)))), np.vstack((R, np.zeros((m - n, m)))), None
    L = well_conditioned_cholesky(A @ A.T, _WELL_CONDITIONED)
    if L is not None:
        L_inv = np.linalg.inv(L)
        return (L_inv @ A).T, L.T, L_inv
    Q, R = np.linalg.qr(A.T)
    diag = np.abs(np.diag(R))
    if diag.min() > _FULL_RANK_RTOL * max(diag.max(), 1e-300):
        return Q, R, np.linalg.inv(R.T)
    return Q, R, None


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

    `validate=False` skips the shape checks, for a control loop that assembles its stack itself.
    """
    if validate:
        _check_stack(jacobians, rates)
    fac = tpm_factors(jacobians, eps=eps, lambda_max=lambda_max)
    x = fac.apply_pinv(fac.F @ np.concatenate(rates))
    if null_space_term is not None:
        x = x + fac.project_out(null_space_term)
    return x
