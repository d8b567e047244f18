"""Witness points: the moving links' collision capsules against the obstacles, by python-fcl or closed form; the
point on the nearest link is the control point the relaxed avoidance task moves (TPM paper, eqs. 22, 29), and with
`count` > 1 the next nearest (link, obstacle) pairs within eps2 are each a control point of their own."""

from __future__ import annotations

import math

import numpy as np

from tb_core.collision.capsules import Capsule, ControlPoint, DistanceField, Distances, Obstacle, capsules_from_urdf
from tb_core.collision.obstacles import Obstacles
from tb_core.collision.proximity import NO_OBSTACLE, PAIR_KEY_BASE, Pair, Proximity
from tb_core.robot.model import RobotModel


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

    def measure(
        self,
        robot: RobotModel,
        obstacles: Obstacles,
        eps2: float,
        eps_ee: float,
        always_normal: bool,
        count: int = 1,
        eps1: float | None = None,
    ) -> Proximity:
        """The nearest pair, and up to `count` - 1 more pairs below eps2, nearest first (`eps1` gives no pair
        thresholds of its own here: the capsules have no self pairs)."""
        self._sync(obstacles)
        dist = self.field.compute(robot)
        D = dist.distance  # the links' rows, then the EE point's
        if D.shape[1] == 0:
            return NO_OBSTACLE
        # the nearest (link, obstacle) pair: the first in row order on a tie, as a per-link then per-obstacle pick
        crit, j = divmod(int(np.argmin(D[:-1])), D.shape[1])
        d_minimal = float(D[crit, j])
        if not math.isfinite(d_minimal):
            return NO_OBSTACLE
        j_ee = int(np.argmin(D[-1]))
        d_min_ee = float(D[-1, j_ee])
        n_ee = dist.normal[-1, j_ee] if d_min_ee < eps_ee else None
        n_obstacles = D.shape[1]
        chosen = [(crit, j)]
        if count > 1:
            flat = D[:-1].ravel()
            for m in np.argsort(flat, kind="stable").tolist():
                if len(chosen) == count or not flat[m] < eps2:
                    break
                if m != crit * n_obstacles + j:
                    chosen.append(divmod(m, n_obstacles))
        pairs = tuple(self._pair(robot, dist, b, o) for b, o in chosen)
        witness, frame_id, offset = pairs[0].witness, pairs[0].frame_id, pairs[0].offset_local
        return Proximity(
            crit,
            d_minimal,
            frame_id,
            offset,
            dist.normal[crit, j],
            witness,
            dist.obstacle_point[crit, j],
            d_min_ee,
            n_ee,
            None,
            j,
            pairs,
        )

    def _pair(self, robot: RobotModel, dist: Distances, body: int, obstacle: int) -> Pair:
        witness = dist.body_point[body, obstacle]
        frame_id = self.bodies[body].frame_id
        placement = robot.placements[frame_id]
        # the witness in its link's frame: R^T (w - t), R^T being the placement's column-major rotation read by rows
        offset = placement[:9].reshape(3, 3) @ (witness - placement[9:])
        d = float(dist.distance[body, obstacle])
        return Pair(
            d,
            d,
            1.0,
            frame_id,
            offset,
            dist.normal[body, obstacle],
            witness,
            dist.obstacle_point[body, obstacle],
            obstacle,
            body * PAIR_KEY_BASE + obstacle,
        )
