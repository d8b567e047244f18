"""Joint limits as set-based tasks, one scalar task per actuated joint."""

from __future__ import annotations

import numpy as np

from tb_core.robot.model import RobotModel
from tb_core.tasks.base import Task, TaskEval
from tb_core.tasks.set_based import SetBasedTask


class JointPositionTask(Task):
    """q_i of one one-dof joint (revolute or prismatic), by its index among `robot.scalar_joints`."""

    dim = 1

    def __init__(self, name: str, robot: RobotModel, joint: int, *, gain: float = 1.0) -> None:
        super().__init__(name, gain=gain)
        n_joints = len(robot.scalar_joints)
        if not 0 <= joint < n_joints:
            raise ValueError(f"{name}: joint index must be in 0..{n_joints - 1}, got {joint}")
        self.q_index, self.v_index = robot.scalar_joints[joint]
        self._jacobian = np.zeros((1, robot.nv))
        self._jacobian[0, self.v_index] = 1.0
        self.desired = np.zeros(1)

    def evaluate(self, robot: RobotModel) -> TaskEval:
        value = robot.q[self.q_index : self.q_index + 1]
        return TaskEval(value, self.desired - value, self._jacobian, np.zeros(1))


def joint_limit_tasks(robot: RobotModel, *, margin: float = 0.0, gain: float = 1.0) -> list[SetBasedTask]:
    """One set-based task per one-dof joint with finite limits, the URDF's limits shrunk by `margin` (rad or m)."""
    tasks = []
    for i, (iq, _) in enumerate(robot.scalar_joints):
        lower = robot.model.lowerPositionLimit[iq] + margin
        upper = robot.model.upperPositionLimit[iq] - margin
        if abs(lower) < 1e10 and abs(upper) < 1e10:  # continuous-like joints carry +-max float
            tasks.append(SetBasedTask(JointPositionTask(f"joint{i + 1}_limits", robot, i, gain=gain), lower, upper))
    return tasks
