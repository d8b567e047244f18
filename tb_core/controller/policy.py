"""How the stack is ordered each step: the TPM paper's Algorithm 1, or the user's order (and where that puts avoidance).

Algorithm 1 (as the authors' simulation applies it), given the critical body point's distance D_minimal:
1. stack = [position];
2. if a critical point exists and D_minimal <= eps1: the avoidance task goes above the position task when
   D_minimal <= D_min_ee (the EE's distance, or a stand-in when the EE has no obstacle in range), otherwise right
   below it;
3. the pointing task is appended while it is active;
4. if a critical point exists and D_minimal > eps1: the avoidance task is appended last.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numba import njit

CA_NONE, CA_ABOVE_POSITION, CA_BELOW_POSITION, CA_LAST = 0, 1, 2, 3


# the three tasks Algorithm 1 orders, as the compiled step numbers them
POSITION_SLOT, AVOIDANCE_SLOT, POINTING_SLOT = 0, 1, 2


@njit(cache=True)
def algorithm1_kernel(
    has_critical: bool, d_minimal: float, d_min_ee: float, pointing_active: bool, eps1: float
) -> tuple[np.ndarray, int]:
    """The slots (POSITION_SLOT, ...) top first, and where the avoidance task went (CA_*), compiled."""
    order = np.empty(3, dtype=np.int64)
    n = 0
    placement = CA_NONE
    if has_critical and d_minimal <= eps1:
        if d_minimal <= d_min_ee:
            order[0], order[1] = AVOIDANCE_SLOT, POSITION_SLOT
            placement = CA_ABOVE_POSITION
        else:
            order[0], order[1] = POSITION_SLOT, AVOIDANCE_SLOT
            placement = CA_BELOW_POSITION
        n = 2
    else:
        order[0] = POSITION_SLOT
        n = 1
    if pointing_active:
        order[n] = POINTING_SLOT
        n += 1
    if has_critical and d_minimal > eps1:
        order[n] = AVOIDANCE_SLOT
        n += 1
        placement = CA_LAST
    return order[:n], placement


def avoidance_placement(order: Sequence[str], avoidance: str, position: str) -> int:
    """Where the avoidance task sits in a user's order, in the codes of Algorithm 1 (CA_*)."""
    if avoidance not in order:
        return CA_NONE
    a = order.index(avoidance)
    p = order.index(position) if position in order else len(order)
    if a < p:
        return CA_ABOVE_POSITION
    return CA_BELOW_POSITION if a == p + 1 else CA_LAST


def placement_order(names: Sequence[str], roles: Mapping[str, str], placement: Mapping[str, str]) -> list[str]:
    """The order after moving set-based tasks "high" (top) or "low" (just below the first equality task)."""
    order = list(names)
    for name, where in placement.items():
        if name not in order:
            raise ValueError(f"placement: unknown task {name!r}; tasks are {order}")
        if where not in ("high", "low"):
            raise ValueError(f"placement.{name} must be 'high' or 'low', got {where!r}")
        order.remove(name)
        if where == "high":
            order.insert(0, name)
        else:
            first_eq = next((i for i, n in enumerate(order) if roles[n] == "equality"), len(order) - 1)
            order.insert(first_eq + 1, name)
    return order
