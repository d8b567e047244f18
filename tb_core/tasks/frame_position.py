"""Position of a frame (or of some of its coordinates) in the world frame."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from tb_core.robot.model import RobotModel
from tb_core.tasks.base import Task, TaskEval
from tb_core.validation import finite_vector


class FramePositionTask(Task):
    """p(q) of a frame, on the chosen world axes (for example (0, 1) for a planar robot)."""

    def __init__(
        self,
        name: str,
        robot: RobotModel,
        frame: str,
        desired: Sequence[float],
        *,
        axes: Sequence[int] = (0, 1, 2),
        gain: float = 1.0,
        damping: float | None = None,
        reach: tuple[Sequence[float], float, float] | None = None,
    ) -> None:
        self.axes = np.array(axes, dtype=int)
        if self.axes.ndim != 1 or len(self.axes) == 0 or np.any((self.axes < 0) | (self.axes > 2)):
            raise ValueError(f"{name}: axes must be a non-empty subset of (0, 1, 2), got {list(axes)}")
        self.dim = len(self.axes)
        # consecutive axes (all three, or (0, 1) of a planar robot): a slice, which numpy serves as a view instead of
        # a gathered copy
        first = int(self.axes[0])
        consecutive = tuple(self.axes) == tuple(range(first, first + self.dim))
        self._rows: slice | np.ndarray = slice(first, first + self.dim) if consecutive else self.axes
        super().__init__(name, gain=gain, damping=damping)
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        if reach is not None and self.dim != 3:
            raise ValueError(f"{name}: a reach needs all three axes, got {list(axes)}")
        # (center, r_min, r_max): the shell the frame can reach; a target outside it is followed to its nearest point
        self.reach = None if reach is None else (np.array(reach[0], dtype=float), float(reach[1]), float(reach[2]))
        self.set_desired(desired)

    def set_desired(self, desired: Sequence[float]) -> None:
        self.desired = finite_vector(desired, self.dim, f"{self.name}.desired")

    def reachable(self, value: np.ndarray) -> np.ndarray:
        """The nearest point of the reach to the desired position (the desired position itself without a reach, or
        inside it); a desired point at the reach's centre is pushed out along the frame's current direction."""
        if self.reach is None:
            return self.desired
        return nearest_reachable(self.desired, value, *self.reach)

    def evaluate(self, robot: RobotModel) -> TaskEval:
        fk = robot.frame(self.frame_id)
        rows = self._rows
        value = fk.position[rows]
        jdot_v = None if fk.jdot_v is None else fk.jdot_v[rows]
        return TaskEval(value, self.reachable(value) - value, fk.jacobian[rows], jdot_v)


@njit(cache=True)
def nearest_reachable(
    desired: np.ndarray, value: np.ndarray, center: np.ndarray, r_min: float, r_max: float
) -> np.ndarray:
    """The nearest point of the shell r_min <= |p - center| <= r_max to `desired`; `value` (the frame's position)
    gives the direction when `desired` sits at the centre."""
    d = desired - center
    r = math.sqrt(d @ d)
    if r_min <= r <= r_max:
        return desired
    if r < 1e-9:
        d = value - center
        r = max(math.sqrt(d @ d), 1e-9)
    return center + d * (min(max(r, r_min), r_max) / r)
