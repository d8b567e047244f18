"""Orientation of a frame in 3-D, error as the rotation vector log(R_d R^T) in world axes."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from tb_core.robot import RobotModel
from tb_core.tasks.base import Task, TaskEval


class FrameOrientationTask(Task):
    """R(q) of a frame -> R_d; the value is reported as the rotation vector of R in the world."""

    dim = 3

    def __init__(
        self, name: str, robot: RobotModel, frame: str, desired: np.ndarray, *, gain: float = 1.0,
        damping: float | None = None,
    ) -> None:
        super().__init__(name, gain=gain, damping=damping)
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        self.set_desired(desired)

    def set_desired(self, desired: np.ndarray) -> None:
        R = np.asarray(desired, dtype=float)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)):
            raise ValueError(f"{self.name}.desired must be a finite 3x3 rotation matrix, got shape {R.shape}")
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise ValueError(f"{self.name}.desired is not a rotation matrix: {R.tolist()}")
        self.desired = R

    def evaluate(self, robot: RobotModel) -> TaskEval:
        fk = robot.frame(self.frame_id)
        # the world-frame angular velocity w drives log(R_d R^T) at -w near the goal: the error is that rotation vector
        error = pin.log3(self.desired @ fk.rotation.T)
        jdot_v = None if fk.jdot_v is None else fk.jdot_v[3:]
        return TaskEval(pin.log3(fk.rotation), error, fk.jacobian[3:], jdot_v)
