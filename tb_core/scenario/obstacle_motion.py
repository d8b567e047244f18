"""A scenario obstacle's motion (`schema.ApproachMotion`, `schema.WaypointsMotion`) as the moves a page drag would
send: where the sphere starts, and at which steps it is moved where. The simulation makes each move through
`Obstacles.move` (the live edit's path), so the velocity the controllers estimate from the moves is a drag's."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from tb_core.robot.model import RobotModel
from tb_core.scenario import schema as cfg


@dataclass(frozen=True)
class ObstacleMoves:
    start: np.ndarray  # where the sphere is at t = 0, before the first move
    steps: np.ndarray  # the step index of each move, increasing
    positions: np.ndarray  # moves x 3: where each move puts it
    velocities: np.ndarray  # moves x 3: the motion's velocity over the period each move starts (0 once there)
    per_move: int  # steps between two moves

    def velocity(self, k: int) -> np.ndarray:
        """The motion's velocity at step k (the drag's over the period under way; 0 before the first move and
        once the last move's period is over)."""
        j = int(np.searchsorted(self.steps, k, side="right")) - 1
        if j < 0 or k >= self.steps[j] + self.per_move:
            return np.zeros(3)
        return self.velocities[j].copy()


def moves_of(
    motion: cfg.ApproachMotion | cfg.WaypointsMotion, robot: RobotModel, q0: np.ndarray, dt: float
) -> ObstacleMoves:
    """The moves of a motion, for a robot whose pinocchio configuration at t = 0 is q0 and a step of dt s."""
    per_move = round(motion.move_period / dt)
    if per_move < 1 or not math.isclose(per_move * dt, motion.move_period, rel_tol=1e-9):
        raise ValueError(f"motion.move_period: {motion.move_period} s is not a whole number of steps of {dt} s")
    if isinstance(motion, cfg.ApproachMotion):
        return _approach(motion, robot, q0, per_move)
    return _waypoints(motion, dt, per_move)


def approach_point(motion: cfg.ApproachMotion, robot: RobotModel, q0: np.ndarray) -> np.ndarray:
    """The mean of the motion's `onto` points (frame origin + offset in the frame) at q0, on a data of its own."""
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q0)
    points = []
    for point in motion.onto:
        if not model.existFrame(point.frame):
            raise ValueError(f"motion.onto: unknown frame {point.frame!r}")
        placement = data.oMf[model.getFrameId(point.frame)]
        points.append(placement.translation + placement.rotation @ np.asarray(point.offset, dtype=float))
    return np.sum(points, axis=0) / len(points)


def _approach(motion: cfg.ApproachMotion, robot: RobotModel, q0: np.ndarray, per_move: int) -> ObstacleMoves:
    u = np.asarray(motion.direction, dtype=float)
    u = u / np.linalg.norm(u)
    start = approach_point(motion, robot, q0) + motion.distance * u
    period = motion.move_period
    n = math.ceil(motion.distance / (motion.speed * period) - 1e-9)
    # move j at t_j = j period, to where the sphere is at t_{j+1} (the last exactly `distance` along)
    travelled = [min(motion.speed * (j + 1) * period, motion.distance) for j in range(n)]
    positions = np.array([start - s * u for s in travelled]).reshape(-1, 3)
    # -speed u over a period that ends short of the point; 0 over the one that ends on it
    velocities = np.array([-motion.speed * u if s < motion.distance else np.zeros(3) for s in travelled]).reshape(-1, 3)
    return ObstacleMoves(start, np.arange(n, dtype=np.int64) * per_move, positions, velocities, per_move)


def _waypoints(motion: cfg.WaypointsMotion, dt: float, per_move: int) -> ObstacleMoves:
    points = np.asarray(motion.waypoints, dtype=float)
    times, path = points[:, 0], points[:, 1:]
    period = per_move * dt
    n = math.ceil(times[-1] / period - 1e-9)  # the moves up to the one that reaches the last waypoint
    ends = np.minimum((np.arange(n) + 1) * period, times[-1])
    positions = np.column_stack([np.interp(ends, times, path[:, i]) for i in range(3)]).reshape(-1, 3)
    before = np.vstack((path[:1], positions[:-1]))
    velocities = (positions - before) / period  # the move's displacement over its period
    return ObstacleMoves(path[0].copy(), np.arange(n, dtype=np.int64) * per_move, positions, velocities, per_move)
