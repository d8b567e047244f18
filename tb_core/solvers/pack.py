"""A task stack packed for the compiled solvers: the Jacobians stacked top first, where each level ends, the rates."""

from __future__ import annotations

from collections.abc import Sequence
from itertools import accumulate

import numpy as np

# an absent optional vector argument of a compiled solver (numba takes no None where an array may be)
NO_VECTOR = np.zeros(0)


def pack(jacobians: Sequence[np.ndarray], rates: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, ends, b): A (m x n) the stacked Jacobians, ends[k] the row after level k, b the stacked rates."""
    # np.concatenate and a list of ends: a fraction of what vstack and cumsum cost on a few small arrays
    A = np.concatenate(jacobians).astype(float, copy=False)
    ends = np.array(list(accumulate(len(J) for J in jacobians)), dtype=np.int64)
    b = np.concatenate(rates).astype(float, copy=False)
    return A, ends, b


def check_stack(jacobians: Sequence[np.ndarray], rates: Sequence[np.ndarray]) -> None:
    """A ValueError naming the level whose Jacobian or rate has the wrong shape."""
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
