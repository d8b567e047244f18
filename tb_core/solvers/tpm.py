"""The Task Priority Matrix (Flacco 2016; TPM paper, eqs. 7-15).

Economy QR of the stacked J^T = Q R (eq. 8); block Gauss-Jordan on R with each diagonal pivot block inverted by the
damped pseudo-inverse (eq. 9 and steps 2-4); F is the transpose (eq. 10); J^# = Q R^-T (eq. 11). Then
  velocity level (eq. 7):     qdot  = J^# F pdot
  acceleration level (eq. 14): qddot = J^# F (pdd - Jdot qdot) + (I - J^# J) qdd_0, with qdd_0 = -D qdot (eq. 15).
The caller passes the right-hand sides already formed (rates for eq. 7, pdd - Jdot qdot for eq. 14).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tb_core.solvers.pinv import damped_pinv, pinv
from tb_core.solvers.srmtp import _check_stack


@dataclass(frozen=True)
class TPMFactors:
    """What the TPM keeps of a stack: J^# (n x m) and F (m x m); reorder the tasks and only F changes."""

    J_pinv: np.ndarray
    F: np.ndarray
    A: np.ndarray


def tpm_factors(
    jacobians: Sequence[np.ndarray], *, eps: float = 0.1, lambda_max: float = 0.05
) -> TPMFactors:
    """QR, the task priority matrix F and the pseudo-inverse J^# of the stacked Jacobian."""
    A = np.vstack(jacobians)
    Q, R = np.linalg.qr(A.T)  # economy: Q n x m, R m x m (eq. 8)
    B = R.copy()  # eq. 9
    i = 0
    for J in jacobians:
        j = i + J.shape[0]
        P = damped_pinv(B[i:j, i:j], eps, lambda_max)
        B[i:j, i:] = P @ B[i:j, i:]  # step 2: pivot block row times the pivot's inverse
        B[:i, i:] -= B[:i, i:j] @ B[i:j, i:]  # step 3: eliminate the block above the pivot
        i = j
    # eq. 11 (pinv rather than R^-T so that a rank-deficient stack stays finite)
    return TPMFactors(J_pinv=Q @ pinv(R.T), F=B.T, A=A)


def tpm(
    jacobians: Sequence[np.ndarray],
    rates: Sequence[np.ndarray],
    *,
    null_space_term: np.ndarray | None = None,
    eps: float = 0.1,
    lambda_max: float = 0.05,
) -> np.ndarray:
    """J^# F b (+ (I - J^# J) null_space_term): eq. 7 with rates, eq. 14 with pdd - Jdot qdot and qdd_0."""
    _check_stack(jacobians, rates)
    fac = tpm_factors(jacobians, eps=eps, lambda_max=lambda_max)
    b = np.concatenate(rates)
    x = fac.J_pinv @ (fac.F @ b)
    if null_space_term is not None:
        x = x + null_space_term - fac.J_pinv @ (fac.A @ null_space_term)
    return x
