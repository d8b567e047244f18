"""Joint posture: the actuated joints' positions (not the floating root's)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tb_core.robot import RobotModel
from tb_core.tasks.base import Task, TaskEval, finite_vector


class PostureTask(Task):
    """q_joints -> q_d with Jacobian [0 | I] and zero Jdot v."""

    def __init__(
        self, name: str, robot: RobotModel, desired: Sequence[float], *, gain: float = 1.0,
        damping: float | None = None,
    ) -> None:
        self.dim = robot.nv - robot.n_base
        super().__init__(name, gain=gain, damping=damping)
        self.q_offset = robot.nq - self.dim
        self._jacobian = np.zeros((self.dim, robot.nv))
        self._jacobian[:, robot.n_base :] = np.eye(self.dim)
        self._zeros = np.zeros(self.dim)
        self.set_desired(desired)

    def set_desired(self, desired: Sequence[float]) -> None:
        self.desired = finite_vector(desired, self.dim, f"{self.name}.desired")

    def evaluate(self, robot: RobotModel) -> TaskEval:
        value = robot.q[self.q_offset :]
        return TaskEval(value, self.desired - value, self._jacobian, self._zeros)
