"""tb_core: robot models, tasks and the task-priority solvers of the set-based and TPM papers."""

from tb_core.robot.model import RobotModel

__all__ = ["RobotModel"]
