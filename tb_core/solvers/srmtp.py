"""Singularity-robust multiple task priority (set-based paper, eq. 7; Chiaverini 1997).

zeta = sum_k N_{1..k-1} J_k^+ rate_k: each level's own pseudo-inverse, projected through the null space of all
higher levels stacked. Unlike the recursive form (TPM paper, eq. 5) a level is not corrected for what the higher
levels already did, so a lower level never changes a higher level's rate, but it is not minimum-norm either.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tb_core.solvers.pinv import RTOL, null_space_basis_complement, pinv


def srmtp(
    jacobians: Sequence[np.ndarray],
    rates: Sequence[np.ndarray],
    *,
    rtol: float = RTOL,
    cache: dict[tuple, np.ndarray] | None = None,
) -> np.ndarray:
    """Velocity (n,) from per-level Jacobians (m_i x n) and desired rates (m_i,) in priority order.

    `cache` (a dict kept for one control step) shares each level's pseudo-inverse and each stack's null space
    between calls on the same Jacobian arrays, as the set-based mode selection makes: keys are array identities,
    so the dict must not outlive the arrays.
    """
    _check_stack(jacobians, rates)
    cache = {} if cache is None else cache
    n = jacobians[0].shape[1]
    zeta = np.zeros(n)
    key: tuple[int, ...] = ()
    stacked: list[np.ndarray] = []
    for J, rate in zip(jacobians, rates, strict=True):
        J_pinv = cache.get(("pinv", id(J)))
        if J_pinv is None:
            J_pinv = cache[("pinv", id(J))] = pinv(J, rtol)
        term = J_pinv @ rate
        if key:
            # set-based paper, eq. 7: N = I - S^+ S with S the stacked Jacobians of all higher levels
            V = cache.get(("null", *key))
            if V is None:
                V = cache[("null", *key)] = null_space_basis_complement(np.vstack(stacked), rtol)
            term = term - V @ (V.T @ term)
        zeta += term
        stacked.append(J)
        key = (*key, id(J))
    return zeta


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
