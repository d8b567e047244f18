"""Recursive task priority with null-space projections (TPM paper, eqs. 5-6; Siciliano and Slotine 1991), compiled."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from tb_core.solvers.pack import NO_VECTOR, check_stack, pack
from tb_core.solvers.pinv import RTOL, pinv_kernel


@njit(cache=True)
def recursive_kernel(A: np.ndarray, ends: np.ndarray, b: np.ndarray, initial: np.ndarray) -> np.ndarray:
    """qdot_i = qdot_{i-1} + (J_i P_{i-1})^# (rate_i - J_i qdot_{i-1}), P_i = P_{i-1} - (J_i P_{i-1})^# J_i P_{i-1}.

    A level that depends on higher ones is dropped: (J P)^+ takes its rank tolerance relative to J itself
    (|J|_F bounds its largest singular value). `initial` is qdot_0 (zero when empty).
    """
    n = A.shape[1]
    x = np.zeros(n) if initial.shape[0] == 0 else initial.copy()
    P = np.eye(n)
    start = 0
    for end in ends:
        J = A[start:end]
        JP = J @ P
        JP_pinv = pinv_kernel(JP, RTOL, RTOL * math.sqrt(np.sum(J * J)))
        x = x + JP_pinv @ (b[start:end] - J @ x)
        P = P - JP_pinv @ JP
        start = end
    return x


def recursive(
    jacobians: Sequence[np.ndarray], rates: Sequence[np.ndarray], *, initial: np.ndarray | None = None
) -> np.ndarray:
    """The recursive solution; at the acceleration level (eq. 13) pass the rates pdd_i - Jdot_i qdot, and
    `initial` qdot_0 (zero by default)."""
    check_stack(jacobians, rates)
    x0 = NO_VECTOR if initial is None else np.ascontiguousarray(initial, dtype=float)
    return recursive_kernel(*pack(jacobians, rates), x0)
