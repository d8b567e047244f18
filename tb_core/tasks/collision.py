"""Collision avoidance of a control point: the relaxed 1-D task (TPM paper, eq. 29) and the full 3-D task (eq. 28).

The repulsion (magnitude r from eq. 23, unit direction n from the obstacle toward the point) is computed by the
geometry each step and set on the task; the task then asks for the acceleration (or velocity) r n of the point,
either along n only (1 row, leaving the point free in the plane orthogonal to n) or in full (3 rows).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from tb_core.robot.model import RobotModel
from tb_core.tasks.base import Task, TaskEval
from tb_core.validation import finite_vector

_NO_JDOT = np.zeros(3)  # Jdot v of a point when the robot was updated without it (the kernel's n . Jdot v is unused)


class _ControlPointTask(Task):
    def __init__(self, name: str, robot: RobotModel, frame: str, offset_local: Sequence[float] = (0, 0, 0)) -> None:
        super().__init__(name)
        self.frame_id = robot.frame_id(frame)
        self.offset_local = finite_vector(offset_local, 3, f"{name}.offset_local")
        self.direction = np.array([1.0, 0.0, 0.0])
        self.magnitude = 0.0
        # the control point's 3 x nv Jacobian at the last evaluation (a backward difference reuses it)
        self.point_jacobian: np.ndarray | None = None

    def set_point(self, frame_id: int, offset_local: np.ndarray) -> None:
        """Move the control point (for example to the witness point of the link nearest to an obstacle)."""
        self.frame_id = frame_id
        self.offset_local = np.asarray(offset_local, dtype=float)

    def set_repulsion(self, direction: np.ndarray, magnitude: float) -> None:
        n = np.asarray(direction, dtype=float)
        unit = repulsion_direction(n) if n.shape == (3,) else None
        if unit is None or unit.shape[0] == 0 or not math.isfinite(magnitude):
            raise ValueError(f"{self.name}: bad repulsion direction {n.tolist()} or magnitude {magnitude}")
        self.direction = unit
        self.magnitude = float(magnitude)


@njit(cache=True)
def repulsion_direction(n: np.ndarray) -> np.ndarray:
    """The unit vector of a repulsion direction, or an empty array when it has none (not finite, or zero).

    A unit vector (as the geometry gives it) is kept as it is: dividing it by its norm only adds rounding."""
    norm = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    if not math.isfinite(norm) or norm < 1e-12:
        return np.zeros(0)
    return n.copy() if abs(norm - 1.0) <= 4e-16 else n / norm


# 1/s: how fast the critical point's speed along n is brought to an approaching obstacle's at the acceleration level
FEEDFORWARD_GAIN = 20.0


@njit(cache=True)
def avoidance_feedforward(
    closing: float, direction: np.ndarray, J: np.ndarray, v: np.ndarray, relaxed: bool, acceleration: bool
) -> np.ndarray:
    """What an obstacle approaching at `closing` (n^T v_obstacle > 0) adds to the avoidance's reference, beyond the
    TPM paper (whose obstacles are still): the distance's rate is n^T (J_c qdot - v_obstacle), so the point must
    move along n at the obstacle's speed to keep its distance. At the velocity level that speed is the feed-forward;
    at the acceleration level the point's speed along n is servoed up to it, FEEDFORWARD_GAIN (closing - n^T J_c
    qdot) while it is slower (never braking a faster retreat). `J` is the task's Jacobian: the relaxed row n^T J_c
    (eq. 29) or J_c (eq. 28)."""
    if acceleration:
        normal_speed = (J @ v)[0] if relaxed else direction @ (J @ v)
        along = FEEDFORWARD_GAIN * max(closing - normal_speed, 0.0)
    else:
        along = closing
    return np.array([along]) if relaxed else along * direction


class RelaxedAvoidanceTask(_ControlPointTask):
    """1 row: A = n^T J_c, reference r (TPM paper, eq. 29); value = n . p_c."""

    dim = 1

    def evaluate(self, robot: RobotModel) -> TaskEval:
        p, J, jdot_v = robot.point(self.frame_id, self.offset_local)
        self.point_jacobian = J
        value, A, n_jdot_v = relaxed_rows(self.direction, p, J, _NO_JDOT if jdot_v is None else jdot_v)
        return TaskEval(value, np.zeros(1), A, None if jdot_v is None else n_jdot_v)

    def velocity_reference(self, ev: TaskEval) -> np.ndarray:
        return np.array([self.magnitude])

    def acceleration_reference(self, ev: TaskEval, v: np.ndarray) -> np.ndarray:
        return np.array([self.magnitude]) - ev.jdot_v


@njit(cache=True)
def feedforward_travel(rate: float, deceleration: float) -> float:
    """How far a distance closing at `rate` (< 0) still shrinks while `avoidance_feedforward` brings its rate to 0
    (the point's speed along n up to the obstacle's), the feed-forward limited to `deceleration`: at the limit while
    FEEDFORWARD_GAIN |rate| exceeds it, e^2 / (2 a) down to the rate a / K, then the servo's exponential tail, a / K^2;
    |rate| / K when the limit never binds. Never less than e^2 / (2 a), the travel at the limit all the way."""
    e, K = -rate, FEEDFORWARD_GAIN
    if not e > 0.0:
        return 0.0
    if not deceleration > 0.0 or e * K <= deceleration:
        return e / K
    return e * e / (2.0 * deceleration) + deceleration / (2.0 * K * K)


@njit(cache=True)
def relaxed_rows(
    n: np.ndarray, p: np.ndarray, J: np.ndarray, jdot_v: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TPM paper, eq. 29: the value n . p, the row n^T J_c and n . Jdot_c v, in one compiled call."""
    return np.array([n @ p]), (n @ np.ascontiguousarray(J)).reshape(1, J.shape[1]), np.array([n @ jdot_v])


class AvoidanceTask3D(_ControlPointTask):
    """3 rows: A = J_c, reference r n (TPM paper, eq. 28); value = p_c."""

    dim = 3

    def evaluate(self, robot: RobotModel) -> TaskEval:
        p, J, jdot_v = robot.point(self.frame_id, self.offset_local)
        self.point_jacobian = J
        return TaskEval(p, np.zeros(3), J, jdot_v)

    def velocity_reference(self, ev: TaskEval) -> np.ndarray:
        return self.magnitude * self.direction

    def acceleration_reference(self, ev: TaskEval, v: np.ndarray) -> np.ndarray:
        return self.magnitude * self.direction - ev.jdot_v
