"""Recursive task priority with null-space projections (TPM paper, eqs. 5-6; Siciliano and Slotine 1991)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from tb_core.solvers.pinv import RTOL, pinv
from tb_core.solvers.srmtp import _check_stack


def _projected_pinv(JP: np.ndarray, J: np.ndarray) -> np.ndarray:
    """(J P)^+ with the rank tolerance taken relative to J itself (|J|_F bounds its largest singular value)."""
    return pinv(JP, RTOL, atol=RTOL * float(np.sqrt(np.sum(J * J))))


def recursive(
    jacobians: Sequence[np.ndarray],
    rates: Sequence[np.ndarray],
    *,
    pseudo_inverse: Callable[[np.ndarray, np.ndarray], np.ndarray] = _projected_pinv,
    initial: np.ndarray | None = None,
) -> np.ndarray:
    """qdot_i = qdot_{i-1} + (J_i P_{i-1})^# (rate_i - J_i qdot_{i-1}), P_i = P_{i-1} - (J_i P_{i-1})^# J_i P_{i-1}.

    At the acceleration level (eq. 13) pass the rates pdd_i - Jdot_i qdot; `initial` is qdot_0 (zero by default).
    `pseudo_inverse(J P, J)` inverts a projected level; by default a level that depends on higher ones is dropped.
    """
    _check_stack(jacobians, rates)
    n = jacobians[0].shape[1]
    x = np.zeros(n) if initial is None else np.asarray(initial, dtype=float).copy()
    P = np.eye(n)
    for J, rate in zip(jacobians, rates, strict=True):
        JP = J @ P
        JP_pinv = pseudo_inverse(JP, J)
        x = x + JP_pinv @ (rate - J @ x)
        P = P - JP_pinv @ JP
    return x
