"""The checks a command gets against the session's state before it goes to the loop, shared by the API
(app/api/), the stream (app/stream.py) and the page (app/ui/): a target's reach and direction, an obstacle's place in
the scene, a placement of set-based tasks. Each raises a ValueError naming the bad value; the API answers it with a
422, the stream with an error message, the page with a notification."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from app.state_block import Snapshot
from tb_core.controller import policy as stack_policy

SCENE_SCALE = 10.0  # an obstacle beyond the arm's reach does nothing, one at 1e308 breaks the geometry


def target_command(
    snap: Snapshot,
    position: Sequence[float],
    heading: float | None = None,
    direction: Sequence[float] | None = None,
    orientation: Sequence[float] | None = None,
) -> dict[str, Any]:
    """The `set_target` arguments of a target (an orientation, quaternion wxyz, as the direction of its z axis), or
    a ValueError naming what is out of bounds: a position beyond the scenario's reach, a zero direction."""
    planar = position[:2] if snap.root == "planar" else position
    if math.hypot(*planar) > snap.target_range:
        raise ValueError(
            f"position: {list(position)} is out of reach (> {snap.target_range} m from the base "
            f"frame's origin in {snap.scenario})"
        )
    pointing = None if direction is None else list(direction)
    if orientation is not None:
        norm = math.hypot(*orientation)  # hypot: no overflow of the squares
        if not 1e-9 < norm < math.inf:
            raise ValueError(f"orientation: the quaternion's norm must be finite and non-zero, got {norm}")
        w, x, y, z = (c / norm for c in orientation)
        pointing = [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]  # R e_z
    if pointing is not None and math.hypot(*pointing) < 1e-9:
        raise ValueError("direction: must not be the zero vector")
    return {"position": list(position), "heading": heading, "direction": pointing}


def in_scene(snap: Snapshot, position: Sequence[float]) -> None:
    """A ValueError unless an obstacle at `position` lies in the scene: within SCENE_SCALE times the reach of the
    base frame's origin."""
    bound = SCENE_SCALE * snap.target_range
    if math.hypot(*position) > bound:
        raise ValueError(
            f"position: {list(position)} is outside the scene (> {bound:g} m from the base frame's origin)"
        )


def placement_order(snap: Snapshot, placement: dict[str, str]) -> list[str]:
    """The stack's order after moving set-based tasks high or low (`tb_core.controller.policy.placement_order`); a
    ValueError for a task that cannot be placed so."""
    return stack_policy.placement_order(
        [e["name"] for e in snap.stack], {e["name"]: e["role"] for e in snap.stack}, placement
    )
