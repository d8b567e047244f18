"""The typed record of one control step, from which the trace, the status and the page read."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from tb_core.controller.proximity import Proximity
from tb_core.tasks import TaskEval


class TaskReport(NamedTuple):
    """One entry of the stack after a step (in the stack's listed order)."""

    name: str
    kind: str
    role: str
    enabled: bool
    active: bool  # in the solved stack: an equality or an inequality in force, or a frozen set-based task
    frozen: bool
    value: float  # a scalar task's value, a vector task's norm (NaN when not measured)
    error: float  # the error's norm; for a set-based task how far outside its set (0 inside)


class StepReport(NamedTuple):
    command: np.ndarray  # qdot or qddot
    order: tuple[str, ...]  # the solved stack, top first
    mode: int  # set-based mode m (set-based paper, section III-B), 0 without set-based tasks
    frozen: tuple[str, ...]
    tasks: tuple[TaskReport, ...]
    proximity: Proximity | None
    placement: int  # where the avoidance task went (stack_policy.CA_*)
    manipulability: float
    evaluations: dict[str, TaskEval | None]
