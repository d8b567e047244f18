"""Tasks, one kind per module; each gives its value, Jacobian, Jdot v, reference and error."""

from tb_core.tasks.base import Task, TaskEval, wrap_angle
from tb_core.tasks.base_position import BasePositionTask
from tb_core.tasks.collision import AvoidanceTask3D, RelaxedAvoidanceTask
from tb_core.tasks.frame_orientation import FrameOrientationTask
from tb_core.tasks.frame_pose import FramePoseTask
from tb_core.tasks.frame_position import FramePositionTask
from tb_core.tasks.joint_limits import JointPositionTask, joint_limit_tasks
from tb_core.tasks.manipulability import ManipulabilityTask
from tb_core.tasks.planar_heading import PlanarHeadingTask
from tb_core.tasks.planar_pose import PlanarPoseTask
from tb_core.tasks.pointing import PointingTask
from tb_core.tasks.posture import PostureTask
from tb_core.tasks.set_based import SetBasedTask

__all__ = [
    "AvoidanceTask3D",
    "BasePositionTask",
    "FrameOrientationTask",
    "FramePoseTask",
    "FramePositionTask",
    "JointPositionTask",
    "ManipulabilityTask",
    "PlanarHeadingTask",
    "PlanarPoseTask",
    "PointingTask",
    "PostureTask",
    "RelaxedAvoidanceTask",
    "SetBasedTask",
    "Task",
    "TaskEval",
    "joint_limit_tasks",
    "wrap_angle",
]
