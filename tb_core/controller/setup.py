"""What a configured controller hands its stepper: a frozen description of the stack and of what it runs on.

The stepper (the compiled step, or a test's phase-by-phase reference) reads only this; the controller keeps the
saturation stage and applies it to the stepper's command.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from tb_core.collision.obstacles import Obstacles
from tb_core.collision.proximity import Proximity
from tb_core.controller.report import StepReport
from tb_core.controller.saturation import Saturation
from tb_core.controller.stack_tasks import AvoidanceStackTask, StackTask
from tb_core.robot.model import RobotModel
from tb_core.scenario import schema as cfg
from tb_core.tasks import ManipulabilityTask, SetBasedTask


@dataclass(frozen=True)
class StackSetup:
    """A controller's configuration as its stepper reads it."""

    robot: RobotModel
    config: cfg.ControllerConfig
    obstacles: Obstacles
    tasks: list[StackTask]
    avoidance: AvoidanceStackTask | None
    distances: Any  # the avoidance's proximity measure (collision.make_proximity), None without one
    held: dict[str, SetBasedTask]  # per set-based task with a hysteresis, its bounds while frozen
    monitor: tuple[ManipulabilityTask, tuple] | None  # the manipulability reported (task, its key)
    position_name: str  # the tasks Algorithm 1, the EE repulsion and the reports single out ("" when absent)
    pointing_name: str
    manipulability_name: str
    acceleration: bool
    with_jdot: bool
    saturation: Saturation | None = None  # the joints' limits the command is clipped to (the controller's stage)


class Stepper(Protocol):
    """What runs a configured controller's step: its report's command is the solver's, before saturation."""

    def step(self, q: np.ndarray, v: np.ndarray, dt: float) -> StepReport: ...

    def reset(self) -> None: ...

    def acting(self, proximity: Proximity) -> Proximity:
        """The report's proximity as the stack acted on it (its pairs in the order the avoidance's rows are)."""
        ...
