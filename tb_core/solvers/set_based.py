"""Set-based mode selection over any hierarchical solver (set-based paper, section III-B; Moe et al. 2016).

Each set-based task is off or frozen. Mode m = 0 .. 2^j - 1 freezes the k-th set-based task (k = 1..j in priority
order) when bit (j - k) of m is set, so higher-priority tasks are the more significant bits: for two tasks a above b
the order is {}, {b}, {a}, {a, b}. A task may be frozen only at or beyond a bound; a frozen task enters the stack
at its own priority as an equality task holding it at that bound. The first mode in which every set-based task
that is not frozen has its rate in the tangent cone (eq. 8) wins; if none does, the last mode tried is used.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from tb_core.tasks.set_based import SetBasedTask

Solver = Callable[[Sequence[np.ndarray], Sequence[np.ndarray]], np.ndarray]


class EqualityLevel(NamedTuple):
    """One level of the stack: a Jacobian and its desired rate (velocity or acceleration reference)."""

    name: str
    jacobian: np.ndarray
    rate: np.ndarray


class SetBasedLevel(NamedTuple):
    """A set-based task evaluated at this step: its value, 1 x n Jacobian and the task that knows its interval."""

    task: SetBasedTask
    value: float
    jacobian: np.ndarray

    @property
    def name(self) -> str:
        return self.task.name


Level = EqualityLevel | SetBasedLevel


class ModeResult(NamedTuple):
    """The command of the chosen mode, the mode number m and the names of the frozen tasks."""

    command: np.ndarray
    mode: int
    frozen: tuple[str, ...]
    modes_tried: int


def frozen_set(mode: int, n_set_based: int) -> list[bool]:
    """Which of the j set-based tasks (priority order) mode m freezes: task k when bit (j - k) is set."""
    return [bool((mode >> (n_set_based - 1 - k)) & 1) for k in range(n_set_based)]


def select_mode(levels: Sequence[Level], solver: Solver) -> ModeResult:
    """Try the modes in order and return the first whose free set-based tasks stay in their tangent cones."""
    if not levels:
        raise ValueError("empty task stack: no level to solve")
    set_based = [lv for lv in levels if isinstance(lv, SetBasedLevel)]
    j = len(set_based)
    bounds = [lv.task.bound_reached(lv.value) for lv in set_based]
    last: ModeResult | None = None
    tried = 0
    for mode in range(2**j):
        frozen = frozen_set(mode, j)
        if any(f and b is None for f, b in zip(frozen, bounds, strict=True)):
            continue  # a task inside its set cannot be frozen
        jacobians, rates = [], []
        k = 0
        for lv in levels:
            if isinstance(lv, SetBasedLevel):
                if frozen[k]:
                    jacobians.append(lv.jacobian)
                    rates.append(lv.task.frozen_rate(lv.value, bounds[k]))
                k += 1
            else:
                jacobians.append(lv.jacobian)
                rates.append(lv.rate)
        tried += 1
        names = tuple(lv.name for lv, f in zip(set_based, frozen, strict=True) if f)
        command = solver(jacobians, rates) if jacobians else np.zeros(levels[0].jacobian.shape[1])
        last = ModeResult(command, mode, names, tried)
        if all(
            f or lv.task.in_tangent_cone(lv.value, float(lv.jacobian[0] @ command))
            for lv, f in zip(set_based, frozen, strict=True)
        ):
            return last
    assert last is not None  # mode 0 freezes nothing and is never skipped
    return last
