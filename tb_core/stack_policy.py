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

CA_NONE, CA_ABOVE_POSITION, CA_BELOW_POSITION, CA_LAST = 0, 1, 2, 3


def algorithm1_order(
    has_critical: bool, d_minimal: float, d_min_ee: float, pointing_active: bool, eps1: float,
    names: tuple[str, str, str] = ("position", "avoidance", "pointing"),
) -> tuple[list[str], int]:
    """Task names top first, and where the avoidance task went (CA_NONE / ABOVE / BELOW position / LAST).

    `names` are those of the position, avoidance and pointing tasks in the stack.
    """
    position, avoidance, pointing = names
    order = [position]
    placement = CA_NONE
    if has_critical and d_minimal <= eps1:
        if d_minimal <= d_min_ee:
            order.insert(0, avoidance)
            placement = CA_ABOVE_POSITION
        else:
            order.append(avoidance)
            placement = CA_BELOW_POSITION
    if pointing_active:
        order.append(pointing)
    if has_critical and d_minimal > eps1:
        order.append(avoidance)
        placement = CA_LAST
    return order, placement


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


