"""Singularity-robust multiple task priority (set-based paper, eq. 7; Chiaverini 1997).

zeta = sum_k N_{1..k-1} J_k^+ rate_k: each level's own pseudo-inverse, projected through the null space of all
higher levels stacked. Unlike the recursive form (TPM paper, eq. 5) a level is not corrected for what the higher
levels already did, so a lower level never changes a higher level's rate, but it is not minimum-norm either.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from tb_core.solvers.pinv import RTOL, row_space


def srmtp(
    jacobians: Sequence[np.ndarray],
    rates: Sequence[np.ndarray],
    *,
    rtol: float = RTOL,
    cache: dict[tuple, Any] | None = None,
    validate: bool = True,
) -> np.ndarray:
    """Velocity (n,) from per-level Jacobians (m_i x n) and desired rates (m_i,) in priority order.

    `cache` (a dict kept for one control step) shares each level's factors and each stack's null space between
    calls on the same Jacobian arrays, as the set-based mode selection makes. Entries are keyed by array identity
    and hold their arrays, so an identity cannot be reused by another array while the cache lives: the same
    array object must not be changed in place between calls that share a cache. `validate=False` skips the shape
    checks, for a control loop that assembles its stack itself.
    """
    if validate:
        _check_stack(jacobians, rates)
    cache = {} if cache is None else cache
    zeta = np.zeros(jacobians[0].shape[1])
    stack_key: tuple = ("stack",)
    V_above = None  # orthonormal basis of the row space of all higher levels stacked
    J_prev = None
    for J, rate in zip(jacobians, rates, strict=True):
        level = cache.get(("level", id(J)))
        if level is None:
            level = cache["level", id(J)] = (J, *row_space(J, rtol))
        _, V, M = level
        term = V @ (M @ rate)  # J_k^+ rate_k
        if J_prev is not None:
            # the basis of the levels above, grown only when a level below needs it
            stack_key = (*stack_key, id(J_prev))
            entry = cache.get(stack_key)
            if entry is None:
                above = cache["level", id(J_prev)][1] if V_above is None else _grow_basis(V_above, J_prev, rtol)
                entry = cache[stack_key] = (J_prev, above)
            V_above = entry[1]
            # set-based paper, eq. 7: N = I - S^+ S with S the stacked Jacobians of all higher levels
            term = term - V_above @ (V_above.T @ term)
        zeta += term
        J_prev = J
    return zeta


def _grow_basis(V: np.ndarray, J: np.ndarray, rtol: float) -> np.ndarray:
    """Orthonormal basis of the row space of [S; J] from one of S's: V plus J's rows projected out of it.

    Rows of J that depend on S project to ~1e-16 and are dropped: the tolerance is relative to J itself.
    """
    P = J - (J @ V) @ V.T
    V_new, _ = row_space(P, rtol, atol=rtol * float(np.sqrt(np.sum(J * J))))
    return np.hstack((V, V_new))


def _check_stack(jacobians: Sequence[np.ndarray], rates: Sequence[np.ndarray]) -> None:
    if len(jacobians) == 0:
        raise ValueError("empty task stack")
    if len(jacobians) != len(rates):
        raise ValueError(f"{len(jacobians)} Jacobians but {len(rates)} rates")
    n = jacobians[0].shape[1]
    for i, (J, r) in enumerate(zip(jacobians, rates, strict=True)):
        if J.ndim != 2 or J.shape[1] != n:
            raise ValueError(f"level {i}: Jacobian must be m x {n}, got shape {J.shape}")
        if np.shape(r) != (J.shape[0],):
            raise ValueError(f"level {i}: rate must have shape ({J.shape[0]},), got {np.shape(r)}")
