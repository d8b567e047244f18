"""The typed record of one control step, from which the trace, the status and the page read."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from tb_core.collision.proximity import Proximity
from tb_core.tasks import TaskEval

if TYPE_CHECKING:
    from tb_core.controller.stack_tasks import StackTask


@dataclass(frozen=True)
class TaskReport:
    """One entry of the stack after a step (in the stack's listed order), as reports, statuses and the API give it."""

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

    def __init__(
        self,
        command: np.ndarray,
        top_command: np.ndarray | None,
        top_rows: np.ndarray | None,
        order: tuple[str, ...],
        mode: int,
        frozen: tuple[str, ...],
        proximity: Proximity | None,
        placement: int,
        manipulability: float,
        evaluations: dict[str, TaskEval | None],
        stack: list[StackTask],
    ) -> None:
        self.command = command  # qdot or qddot
        self.top_command = top_command  # the top level's own command, when the saturation may scale below it
        self.top_rows = top_rows  # and the top level's rows J_1 (with it, the saturation keeps J_1 top_command)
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
        return task_reports(self._stack, self.evaluations, self.order, self.frozen)


def task_reports(
    stack: list[StackTask],
    evaluations: dict[str, TaskEval | None],
    order: tuple[str, ...] = (),
    frozen: tuple[str, ...] = (),
) -> tuple[TaskReport, ...]:
    """The entries' reports after a step (before the first step: nothing measured, nothing in the stack)."""
    in_stack = set(order)
    reports = []
    for t in stack:
        # joint limits freeze per joint (the entry is active when any of its joints is), the distances of
        # `distances` > 1 per pair (the entry is active and frozen when any of its pairs is)
        scalars = t.set_based_tasks() if t.kind in ("joint_limits", "avoidance") else []
        active = t.name in in_stack or any(sb.name in in_stack for sb in scalars)
        is_frozen = t.name in frozen or (t.kind == "avoidance" and any(sb.name in frozen for sb in scalars))
        value, error = t.summary(evaluations.get(t.name))
        reports.append(TaskReport(t.name, t.kind, t.role, t.entry.enabled, active, is_frozen, value, error))
    return tuple(reports)
