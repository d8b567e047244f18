"""Joint posture: the actuated joints' configuration (not the floating root's)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from tb_core.robot.model import RobotModel
from tb_core.tasks.base import Task, TaskEval
from tb_core.validation import finite_vector


class PostureTask(Task):
    """q_joints -> q_d with Jacobian [0 | I] and zero Jdot v.

    The desired value is the joints' part of pinocchio's configuration (a continuous joint is (cos, sin)); the
    error lives in the velocity space: pinocchio's difference, which for one-dof joints is plain subtraction.
    """

    def __init__(
        self,
        name: str,
        robot: RobotModel,
        desired: Sequence[float],
        *,
        gain: float = 1.0,
        damping: float | None = None,
    ) -> None:
        self.dim = robot.nv - robot.n_base
        super().__init__(name, gain=gain, damping=damping)
        self.model = robot.model
        self.q_offset = robot.n_base_q
        self.n_base = robot.n_base
        self.one_dof = robot.nq - robot.n_base_q == self.dim  # no continuous or spherical joint
        self._jacobian = np.zeros((self.dim, robot.nv))
        self._jacobian[:, robot.n_base :] = np.eye(self.dim)
        self._zeros = np.zeros(self.dim)
        self.set_desired(desired)

    def set_desired(self, desired: Sequence[float]) -> None:
        self.desired = finite_vector(desired, self.model.nq - self.q_offset, f"{self.name}.desired")

    def evaluate(self, robot: RobotModel) -> TaskEval:
        value = robot.q[self.q_offset :]
        if self.one_dof:
            error = self.desired - value
        else:
            goal = np.concatenate((robot.q[: self.q_offset], self.desired))
            error = pin.difference(self.model, robot.q, goal)[self.n_base :]
        return TaskEval(value, error, self._jacobian, self._zeros)
