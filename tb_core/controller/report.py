"""The typed record of one control step, from which the trace, the status and the page read."""

from __future__ import annotations

from functools import cached_property
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from tb_core.controller.proximity import Proximity
from tb_core.tasks import TaskEval

if TYPE_CHECKING:
    from tb_core.controller.stack_tasks import StackTask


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


class StepReport:
    """What one step did. `tasks` is summed up only when asked (a viewer does, at display rate; the trace does not)."""

    def __init__(self, command: np.ndarray, order: tuple[str, ...], mode: int, frozen: tuple[str, ...],
                 proximity: Proximity | None, placement: int, manipulability: float,
                 evaluations: dict[str, TaskEval | None], stack: list[StackTask]) -> None:  # fmt: skip
        self.command = command  # qdot or qddot
        self.order = order  # the solved stack, top first
        self.mode = mode  # set-based mode m (set-based paper, section III-B), 0 without set-based tasks
        self.frozen = frozen
        self.proximity = proximity
        self.placement = placement  # where the avoidance task went (stack_policy.CA_*)
        self.manipulability = manipulability
        self.evaluations = evaluations
        self._stack = stack

    @cached_property
    def tasks(self) -> tuple[TaskReport, ...]:
        """Every entry of the stack, in its listed order."""
        in_stack = set(self.order)
        reports = []
        for t in self._stack:
            # joint limits freeze per joint: the entry is active when any of its joints is
            active = t.name in in_stack or (t.kind == "joint_limits" and any(sb.name in in_stack
                                                                            for sb in t.set_based))  # type: ignore[attr-defined]  # fmt: skip
            value, error = t.summary(self.evaluations[t.name])
            reports.append(TaskReport(t.name, t.kind, t.role, t.entry.enabled, active, t.name in self.frozen,
                                      value, error))  # fmt: skip
        return tuple(reports)
