"""Planar pose of a frame: its (x, y) position and its heading about the world z axis, as one 3-row task."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tb_core.robot.model import RobotModel
from tb_core.tasks.base import Task, TaskEval
from tb_core.tasks.frame_position import FramePositionTask
from tb_core.tasks.planar_heading import PlanarHeadingTask


class PlanarPoseTask(Task):
    """(x, y, psi) of a frame -> (x_d, y_d, psi_d); the heading error is wrapped (set-based paper, eqs. 18-20)."""

    dim = 3

    def __init__(
        self,
        name: str,
        robot: RobotModel,
        frame: str,
        desired: Sequence[float],
        *,
        gain: float = 1.0,
        damping: float | None = None,
        velocity_gain: float | None = None,
    ) -> None:
        super().__init__(name, gain=gain, damping=damping, velocity_gain=velocity_gain)
        self.frame = frame
        self.position = FramePositionTask(f"{name}.position", robot, frame, desired[:2], axes=(0, 1))
        self.heading = PlanarHeadingTask(f"{name}.heading", robot, frame, desired[2])
        self.frame_id = self.position.frame_id

    @property
    def desired(self) -> np.ndarray:
        return np.concatenate((self.position.desired, self.heading.desired))

    def set_desired(self, desired: Sequence[float]) -> None:
        self.position.set_desired(desired[:2])
        self.heading.set_desired(desired[2])

    def evaluate(self, robot: RobotModel) -> TaskEval:
        pos, head = self.position.evaluate(robot), self.heading.evaluate(robot)
        jdot_v = None if pos.jdot_v is None else np.concatenate((pos.jdot_v, head.jdot_v))
        # (np.concatenate of the 2-D Jacobians: what np.vstack does, without its per-array checks)
        return TaskEval(
            np.concatenate((pos.value, head.value)),
            np.concatenate((pos.error, head.error)),
            np.concatenate((pos.jacobian, head.jacobian)),
            jdot_v,
        )
