"""Witness points: the moving links' collision capsules against the obstacles, by python-fcl or closed form; the
point on the nearest link is the control point the relaxed avoidance task moves (TPM paper, eqs. 22, 29)."""

from __future__ import annotations

import numpy as np

from tb_core.controller.proximity import NO_OBSTACLE, Proximity
from tb_core.geometry import Capsule, ControlPoint, DistanceField, Obstacle, capsules_from_urdf
from tb_core.obstacles import Obstacles
from tb_core.robot import RobotModel


class WitnessProximity:
    """The moving links' collision capsules and the EE point against the obstacles, by python-fcl or closed form."""

    def __init__(self, robot: RobotModel, ee_frame_id: int) -> None:
        # the base column cannot move away from anything: only the moving links' capsules are bodies
        self.bodies: list[Capsule | ControlPoint] = [
            c for c in capsules_from_urdf(robot) if robot.model.frames[c.frame_id].parentJoint > 0
        ]
        # one field for the links and the EE point (its last row): one pass over the obstacles a step
        self.field = DistanceField([*self.bodies, ControlPoint("ee", ee_frame_id)])
        self._synced = -1

    def _sync(self, obstacles: Obstacles) -> None:
        if self._synced == obstacles.version:
            return
        for ob in list(self.field.obstacles):
            self.field.remove_obstacle(ob.id)
        for oid, position, radius in obstacles.items():
            self.field.add_obstacle(Obstacle("sphere", position, radius=radius, id=oid))
        self._synced = obstacles.version

    def measure(self, robot: RobotModel, obstacles: Obstacles, eps2: float, eps_ee: float,
                always_normal: bool) -> Proximity:  # fmt: skip
        self._sync(obstacles)
        dist = self.field.compute(robot)
        d_all, nearest = dist.minimum()
        d_body = d_all[:-1]
        # without obstacles every distance is inf and there is no critical point
        if not (len(d_body) and np.isfinite(d_body).any()):
            return NO_OBSTACLE
        crit = int(np.argmin(d_body))
        d_minimal = float(d_body[crit])
        d_min_ee = float(d_all[-1])
        n_ee = dist.normal[-1, nearest[-1]] if d_min_ee < eps_ee else None
        j = nearest[crit]
        witness = dist.body_point[crit, j]
        frame_id = self.bodies[crit].frame_id
        oMf = robot.data.oMf[frame_id]
        offset = oMf.rotation.T @ (witness - oMf.translation)
        return Proximity(crit, d_minimal, frame_id, offset, dist.normal[crit, j], witness,
                         dist.obstacle_point[crit, j], d_min_ee, n_ee, None)  # fmt: skip
