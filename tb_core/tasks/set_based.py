"""Set-based tasks: a scalar task with a valid interval (set-based paper, section III); its tangent cone (eq. 8) and
frozen rate are compiled with the mode selection (`tb_core.solvers.set_based`)."""

from __future__ import annotations

import math

from tb_core.tasks.base import Task


class SetBasedTask:
    """A scalar sigma(q) that is satisfied anywhere in [lower, upper] (either bound may be infinite).

    While sigma is inside, the task is off; at or beyond a bound it may be frozen: it then enters the stack as an
    equality task holding sigma at that bound, with error (bound - sigma). `task` is the scalar task that measures
    sigma, or None when something else does (the distance field measures the critical distance).
    """

    def __init__(
        self,
        task: Task | None,
        lower: float = -math.inf,
        upper: float = math.inf,
        *,
        name: str | None = None,
        gain: float | None = None,
    ) -> None:
        if task is not None and task.dim != 1:
            raise ValueError(f"set-based task {task.name!r} must be scalar, got dimension {task.dim}")
        if task is None and name is None:
            raise ValueError("a set-based task without a measuring task needs a name")
        self.task = task
        self.name = name if name is not None else task.name  # type: ignore[union-attr]
        self.gain = gain if gain is not None else (task.velocity_gain if task is not None else 1.0)
        self.set_bounds(lower, upper)

    def set_bounds(self, lower: float, upper: float) -> None:
        lower, upper = float(lower), float(upper)
        if math.isnan(lower) or math.isnan(upper) or lower >= upper:
            raise ValueError(f"{self.name}: valid set needs lower < upper, got [{lower}, {upper}]")
        self.lower, self.upper = lower, upper
