"""Heading psi of a frame about the world z axis (set-based paper, eq. 18), error wrapped to (-pi, pi]."""

from __future__ import annotations

import math

import numpy as np

from tb_core.robot.model import RobotModel
from tb_core.tasks.base import Task, TaskEval, wrap_angle


class PlanarHeadingTask(Task):
    """psi(q) = atan2(R_10, R_00); its Jacobian is the world wz row (set-based paper, eq. 20)."""

    dim = 1

    def __init__(
        self,
        name: str,
        robot: RobotModel,
        frame: str,
        desired: float,
        *,
        gain: float = 1.0,
        damping: float | None = None,
    ) -> None:
        super().__init__(name, gain=gain, damping=damping)
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        self.set_desired(desired)

    def set_desired(self, desired: float) -> None:
        d = float(desired)
        if not np.isfinite(d):
            raise ValueError(f"{self.name}.desired must be finite, got {d}")
        self.desired = np.array([d])

    def evaluate(self, robot: RobotModel) -> TaskEval:
        fk = robot.frame(self.frame_id)
        R = fk.rotation
        psi = np.array([math.atan2(R[1, 0], R[0, 0])])
        jdot_v = None if fk.jdot_v is None else fk.jdot_v[5:6]
        return TaskEval(psi, wrap_angle(self.desired - psi), fk.jacobian[5:6], jdot_v)
