"""How the stack is assembled each step: the TPM paper's Algorithm 1, and a user-chosen order.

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

CA_NONE, CA_ABOVE_POSITION, CA_BELOW_POSITION, CA_LAST = 0, 1, 2, 3


def algorithm1_order(
    has_critical: bool, d_minimal: float, d_min_ee: float, pointing_active: bool, eps1: float
) -> tuple[list[str], int]:
    """Task names top first, and where the avoidance task went (CA_NONE / ABOVE / BELOW position / LAST)."""
    order = ["position"]
    placement = CA_NONE
    if has_critical and d_minimal <= eps1:
        if d_minimal <= d_min_ee:
            order.insert(0, "avoidance")
            placement = CA_ABOVE_POSITION
        else:
            order.append("avoidance")
            placement = CA_BELOW_POSITION
    if pointing_active:
        order.append("pointing")
    if has_critical and d_minimal > eps1:
        order.append("avoidance")
        placement = CA_LAST
    return order, placement


def user_order(order: Sequence[str], enabled: Mapping[str, bool], active: Mapping[str, bool]) -> list[str]:
    """A fixed, user-chosen order keeping only the tasks that are enabled and active this step."""
    return [name for name in order if enabled.get(name, True) and active.get(name, True)]
