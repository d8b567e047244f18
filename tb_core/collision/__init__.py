"""Distances between the robot, its obstacles and itself, and the proximity a controller's avoidance reads.

- `proximity`: the result type (`Proximity`) and the fixed control points' measure (`PointProximity`);
- `capsule_proximity`, `capsules`, `swept_distance`: the papers' robots as capsules (closed form or python-fcl);
- `shape_proximity`, `link_shapes`, `self_collision`: a URDF arm's collision shapes, against obstacles and itself;
- `obstacles`: the scene's spheres; `repulsion`: the TPM paper's repulsion (eqs. 23-27).
"""

from __future__ import annotations

from typing import Any

from tb_core.collision.proximity import PointProximity
from tb_core.robot.model import RobotModel
from tb_core.scenario.schema import AvoidanceEntry


def make_proximity(robot: RobotModel, entry: AvoidanceEntry, ee_frame_id: int) -> Any:
    """The distance measure an avoidance entry asks for (a `PointProximity` or a `WitnessProximity`)."""
    if entry.control_points == "witness":
        # python-fcl and trimesh load only for witness points: fixed points need numpy alone
        if robot.source is not None:  # an arm loaded by tb_core.robot.urdf: its URDF's collision shapes
            from tb_core.collision.link_shapes import collision_shapes
            from tb_core.collision.shape_proximity import ShapeProximity

            return ShapeProximity(collision_shapes(robot.source, robot), ee_frame_id)
        from tb_core.collision.capsule_proximity import WitnessProximity

        return WitnessProximity(robot, ee_frame_id)
    return PointProximity(robot, entry, ee_frame_id)
