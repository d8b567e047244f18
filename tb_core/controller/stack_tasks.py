"""The live form of a task entry: the library task it builds and the parameters the step reads of it.

One class per role family; each kind's builder is in its registry row (`controller.kinds`). An entry is rebuilt
whenever its configuration changes, so the entry (`scenario.schema`) is the only source of its parameters. The step
itself is the controller's (`compiled_step`); how each family is measured and referenced is written out, one entry
at a time, in the reference the step is tested against (`tests/support/phased_step.py`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from tb_core.collision.repulsion import check_repulsion
from tb_core.robot.model import RobotModel
from tb_core.scenario import schema as cfg
from tb_core.tasks import (
    AvoidanceTask3D,
    PointingTask,
    RelaxedAvoidanceTask,
    SetBasedTask,
    Task,
    TaskEval,
)


class StackTask:
    """An equality task of the stack, with its reference at the controller's level (TPM paper, eq. 12; set-based
    paper, eq. 7)."""

    def __init__(self, entry: Any, task: Task) -> None:
        self.entry = entry
        self.name, self.kind, self.role = entry.name, entry.kind, entry.role
        self.task = task
        task.gain, task.damping, task.velocity_gain = entry.gains.kp, entry.gains.kd, entry.gains.k
        # evaluations are shared between entries (and the manipulability monitor) with equal keys
        self.key: tuple | None = None

    def set_based_tasks(self) -> list[SetBasedTask]:
        """The scalar set-based tasks of this entry in its set-based role (none for an equality)."""
        set_based = getattr(self, "set_based", None)
        if set_based is None:
            return []
        return set_based if isinstance(set_based, list) else [set_based]

    def summary(self, ev: TaskEval | None) -> tuple[float, float]:
        """(value, error) as one number each, for reports: the norm of a vector."""
        if ev is None:
            return math.nan, math.nan
        if len(ev.value) == 1:
            return float(ev.value[0]), float(ev.error[0])
        return float(np.linalg.norm(ev.value)), float(math.sqrt(float(ev.error @ ev.error)))


class PointingStackTask(StackTask):
    """The pointing cone: an equality on its surface (eq. 16), an inequality in the stack only while the axis is
    outside (eq. 21), or cos(alpha) >= cos(alpha_d) as a set-based task."""

    def __init__(self, entry: cfg.PointingEntry, task: PointingTask) -> None:
        super().__init__(entry, task)
        self.set_based = SetBasedTask(None, math.cos(task.half_angle), math.inf, name=entry.name, gain=entry.gains.k)


class SetBasedStackTask(StackTask):
    """Set-based tasks (set-based paper, eq. 8): one level per scalar task, frozen or free by the mode selection."""

    def __init__(self, entry: Any, task: Task | None, set_based: list[SetBasedTask]) -> None:
        self.entry = entry
        self.name, self.kind, self.role = entry.name, entry.kind, entry.role
        self.task = task  # type: ignore[assignment]
        self.set_based = set_based
        self.key = None

    def summary(self, ev: TaskEval | None) -> tuple[float, float]:
        if ev is None:
            return math.nan, math.nan
        # how far outside the valid set (0 inside); the worst joint for joint limits
        values = ev.value.tolist()
        outside = [max(0.0, sb.lower - x, x - sb.upper) for sb, x in zip(self.set_based, values, strict=True)]
        return (float(ev.value[0]) if self.task is not None else math.nan), max(outside)


class AvoidanceStackTask(StackTask):
    """The critical point's avoidance: the relaxed (eq. 29) or full (eq. 28) repulsion as an equality while the
    critical distance is below eps2, or the distance in [eps1, inf) as a set-based task.

    With the controller's `distances` k > 1 (`set_count`), the k nearest pairs each act: k relaxed rows in one level,
    each in it while its distance is below eps2 (the critical one as above), or k set-based distance tasks, named
    `avoidance`, `avoidance#2`, ... nearest first."""

    def __init__(self, entry: cfg.AvoidanceEntry, robot: RobotModel, ee_frame: str) -> None:
        form = RelaxedAvoidanceTask if entry.form == "relaxed" else AvoidanceTask3D
        super().__init__(entry, form(entry.name, robot, ee_frame))
        self.set_based: SetBasedTask | list[SetBasedTask] = SetBasedTask(
            None, entry.eps1, math.inf, name=entry.name, gain=entry.gains.k
        )
        self.count = 1
        self.d_ee_absent = entry.eps_ee + 0.01 if entry.d_ee_absent is None else entry.d_ee_absent
        # (r_max, rho, gamma) checked once here, read every step (a pydantic dump each step costs more than the
        # repulsion itself)
        self.body_repulsion = _repulsion_params(entry.body_repulsion)
        self.ee_repulsion_params = None if entry.ee_repulsion is None else _repulsion_params(entry.ee_repulsion)

    def set_count(self, count: int) -> None:
        """Act on the `count` nearest pairs: one relaxed row, or one set-based distance task, per pair."""
        self.count = count
        if count > 1:
            e = self.entry
            names = [e.name, *(f"{e.name}#{s}" for s in range(2, count + 1))]
            self.set_based = [SetBasedTask(None, e.eps1, math.inf, name=n, gain=e.gains.k) for n in names]

    def summary(self, ev: TaskEval | None) -> tuple[float, float]:
        """The critical distance and how far it is below eps1 (as a set-based task; an equality has no error)."""
        if ev is None or self.role != "set-based":
            return math.nan, math.nan
        d = float(ev.value[0])
        return d, max(0.0, self.entry.eps1 - d)

    def repulsion_vector(self) -> np.ndarray:
        task = self.task
        return task.magnitude * task.direction  # type: ignore[attr-defined]


def _repulsion_params(repulsion: cfg.Repulsion) -> tuple[float, float, float]:
    params = (float(repulsion.r_max), float(repulsion.rho), float(repulsion.gamma))
    check_repulsion(*params)
    return params


@njit(cache=True)
def backward_jdot_v_kernel(J: np.ndarray, J_previous: np.ndarray, dt: float, v: np.ndarray) -> np.ndarray:
    """Jdot v as (J_k - J_k-1) / dt v (the TPM paper's authors' discretisation)."""
    return np.ascontiguousarray((J - J_previous) / dt) @ v


def manipulability_key(frame: str, rows: list[int] | tuple[int, ...], measure: str) -> tuple:
    return ("manipulability", frame, tuple(rows), measure)
