"""Singularity-robust multiple task priority (set-based paper, eq. 7; Chiaverini 1997), compiled.

zeta = sum_k N_{1..k-1} J_k^+ rate_k: each level's own pseudo-inverse, projected through the null space of all
higher levels stacked. Unlike the recursive form (TPM paper, eq. 5) a level is not corrected for what the higher
levels already did, so a lower level never changes a higher level's rate, but it is not minimum-norm either.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from tb_core.solvers.pack import check_stack, pack
from tb_core.solvers.pinv import RTOL, row_space


@njit(cache=True)
def srmtp_kernel(A: np.ndarray, ends: np.ndarray, b: np.ndarray, rtol: float) -> np.ndarray:
    """Velocity (n,) of a packed stack (see `tpm_kernel` for the packing)."""
    n = A.shape[1]
    zeta = np.zeros(n)
    V_above = np.zeros((n, 0))  # orthonormal basis of the row space of all higher levels stacked
    start = 0
    for end in ends:
        J = A[start:end]
        V, M = row_space(J, rtol, 0.0)
        term = V @ (M @ b[start:end])  # J_k^+ rate_k
        if start:
            # set-based paper, eq. 7: N = I - S^+ S with S the stacked Jacobians of all higher levels
            term -= V_above @ (V_above.T @ term)
        if end < A.shape[0]:  # a level below needs the basis grown by this one
            V_above = V if start == 0 else _grow_basis(V_above, J, rtol)
        zeta += term
        start = end
    return zeta


@njit(cache=True)
def _grow_basis(V: np.ndarray, J: np.ndarray, rtol: float) -> np.ndarray:
    """Orthonormal basis of the row space of [S; J] from one of S's: V plus J's rows projected out of it.

    Rows of J that depend on S project to ~1e-16 and are dropped: the tolerance is relative to J itself.
    """
    P = np.ascontiguousarray(J - (J @ V) @ V.T)
    V_new, _ = row_space(P, rtol, rtol * math.sqrt(np.sum(J * J)))
    return np.hstack((V, V_new))


def srmtp(
    jacobians: Sequence[np.ndarray], rates: Sequence[np.ndarray], *, rtol: float = RTOL, validate: bool = True
) -> np.ndarray:
    """Velocity (n,) from per-level Jacobians (m_i x n) and desired rates (m_i,) in priority order.

    `validate=False` skips the shape checks, for a caller that assembles its stack itself.
    """
    if validate:
        check_stack(jacobians, rates)
    return srmtp_kernel(*pack(jacobians, rates), rtol)
