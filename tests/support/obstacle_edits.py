"""Edits of the collision shapes that only the tests make (the product moves its obstacles as arrays,
tb_core/collision/obstacles.py), and a look at a distance field's bodies."""

from __future__ import annotations

from collections.abc import Sequence

import fcl
import numpy as np

from tb_core.collision.capsules import DistanceField, Obstacle, _nonnegative, _rotation, _vector3


def set_pose(obstacle: Obstacle, position: Sequence[float] | np.ndarray, rotation: np.ndarray | None = None) -> None:
    """Move `obstacle` (rotation None keeps the current one); its fcl object is moved, not rebuilt. A bad value is a
    ValueError naming it, and the obstacle stays as it was."""
    new_position = _vector3(position, "position")
    new_rotation = None if rotation is None else _rotation(rotation)
    obstacle._position = new_position
    if new_rotation is not None:
        obstacle._rotation = new_rotation
    obstacle._sync_transform()


def set_radius(obstacle: Obstacle, radius: float) -> None:
    """A new radius of a sphere or capsule; its fcl object is rebuilt (fcl shapes cache their bounds)."""
    if obstacle.kind not in ("sphere", "capsule"):
        raise ValueError(f"a {obstacle.kind} obstacle has no radius (id {obstacle.id!r})")
    obstacle._radius = _nonnegative(radius, "radius")
    obstacle._fcl_object = fcl.CollisionObject(obstacle._make_geometry(), obstacle._transform)
    obstacle._sync_transform()


def body_axes(field: DistanceField) -> tuple[np.ndarray, np.ndarray]:
    """World start and end points of each body's axis at the field's last `compute`, (nb, 3) each."""
    return field._start, field._end
