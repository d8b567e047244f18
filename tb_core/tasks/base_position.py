"""Position of a floating robot's base (set-based paper, eq. 21)."""

from __future__ import annotations

from collections.abc import Sequence

from tb_core.robot.model import RobotModel
from tb_core.tasks.frame_position import FramePositionTask


class BasePositionTask(FramePositionTask):
    """p_b(q) of the root body.

    For a planar base the Jacobian rows are (cos psi, -sin psi, 0...; sin psi, cos psi, 0...) (set-based paper, eq. 22).
    """

    def __init__(
        self,
        name: str,
        robot: RobotModel,
        desired: Sequence[float],
        *,
        axes: Sequence[int] = (0, 1, 2),
        gain: float = 1.0,
        damping: float | None = None,
    ) -> None:
        if robot.root == "fixed":
            raise ValueError(f"{name}: robot {robot.name!r} has a fixed base; base position needs a floating base")
        # the root joint's frame coincides with the base body
        base_frame = robot.model.names[1]
        super().__init__(name, robot, base_frame, desired, axes=axes, gain=gain, damping=damping)
