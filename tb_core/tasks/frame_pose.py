"""Position and orientation of a frame as one 6-row task: p(q) -> p_d and R(q) -> R_d, the orientation error being
the rotation vector log(R_d R^T) in world axes (the rows of the frame's world-aligned Jacobian, linear first)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tb_core.robot.model import RobotModel
from tb_core.tasks.base import Task, TaskEval
from tb_core.tasks.frame_orientation import checked_rotation, orientation_kernel
from tb_core.validation import finite_vector


class FramePoseTask(Task):
    """(p, R) of a frame -> (p_d, R_d); the value is (p, log(R))."""

    dim = 6

    def __init__(
        self,
        name: str,
        robot: RobotModel,
        frame: str,
        position: Sequence[float],
        rotation: np.ndarray,
        *,
        gain: float = 1.0,
        damping: float | None = None,
    ) -> None:
        super().__init__(name, gain=gain, damping=damping)
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        self.set_desired(position, rotation)

    def set_desired(self, position: Sequence[float], rotation: np.ndarray | None = None) -> None:
        """The target position, and its orientation (unchanged when None)."""
        self.position = finite_vector(position, 3, f"{self.name}.position")
        if rotation is not None:
            self.rotation = checked_rotation(rotation, f"{self.name}.rotation")

    def evaluate(self, robot: RobotModel) -> TaskEval:
        fk = robot.frame(self.frame_id)
        log_R, orientation_error = orientation_kernel(fk.rotation, self.rotation)
        value = np.concatenate((fk.position, log_R))
        error = np.concatenate((self.position - fk.position, orientation_error))
        return TaskEval(value, error, fk.jacobian, fk.jdot_v)
