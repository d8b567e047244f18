"""Joint limits as set-based tasks, one scalar task per actuated joint."""

from __future__ import annotations

import numpy as np

from tb_core.robot import RobotModel
from tb_core.tasks.base import Task, TaskEval
from tb_core.tasks.set_based import SetBasedTask


class JointPositionTask(Task):
    """q_i of one actuated joint (index among the joints, after any floating root)."""

    dim = 1

    def __init__(self, name: str, robot: RobotModel, joint: int, *, gain: float = 1.0) -> None:
        super().__init__(name, gain=gain)
        n_joints = robot.nv - robot.n_base
        if not 0 <= joint < n_joints:
            raise ValueError(f"{name}: joint index must be in 0..{n_joints - 1}, got {joint}")
        self.q_index = robot.nq - n_joints + joint
        self._jacobian = np.zeros((1, robot.nv))
        self._jacobian[0, robot.n_base + joint] = 1.0
        self.desired = np.zeros(1)

    def evaluate(self, robot: RobotModel) -> TaskEval:
        value = robot.q[self.q_index : self.q_index + 1]
        return TaskEval(value, self.desired - value, self._jacobian, np.zeros(1))


def joint_limit_tasks(robot: RobotModel, *, margin: float = 0.0, gain: float = 1.0) -> list[SetBasedTask]:
    """One set-based task per actuated joint with the URDF's limits shrunk by `margin` (rad or m)."""
    n_joints = robot.nv - robot.n_base
    lower = robot.model.lowerPositionLimit[robot.nq - n_joints :] + margin
    upper = robot.model.upperPositionLimit[robot.nq - n_joints :] - margin
    return [
        SetBasedTask(JointPositionTask(f"joint{i + 1}_limits", robot, i, gain=gain), lower[i], upper[i])
        for i in range(n_joints)
    ]
