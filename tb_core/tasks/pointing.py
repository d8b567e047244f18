"""Relaxed pointing p_rp = z_d . z_e (TPM paper, eqs. 16-21): a cone-surface equality or an inside-cone inequality."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
from numba import njit

from tb_core.robot.model import RobotModel, cross
from tb_core.tasks.base import Task, TaskEval
from tb_core.validation import finite_vector

_NO_JDOT = np.zeros(6)  # the frame's Jdot v when the robot was updated without it (unused by the kernel)


class PointingTask(Task):
    """z_d . z_e -> cos(alpha_d).

    `mode="equality"` keeps z_e on the cone surface (eq. 16); `mode="inequality"` asks only cos(alpha_d) <= p_rp
    (eq. 21): the task belongs in the stack only while `is_active` (the axis is outside the cone).
    The error is cos(alpha_d) - p_rp, positive outside the cone.
    """

    dim = 1

    def __init__(
        self,
        name: str,
        robot: RobotModel,
        frame: str,
        direction: Sequence[float],
        half_angle: float,
        *,
        axis_local: Sequence[float] = (0.0, 0.0, 1.0),
        mode: Literal["equality", "inequality"] = "inequality",
        gain: float = 1.0,
        damping: float | None = None,
    ) -> None:
        super().__init__(name, gain=gain, damping=damping)
        if mode not in ("equality", "inequality"):
            raise ValueError(f"{name}.mode must be 'equality' or 'inequality', got {mode!r}")
        self.mode = mode
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        self.axis_local = _unit(axis_local, f"{name}.axis_local")
        self.set_direction(direction)
        self.set_half_angle(half_angle)

    def set_direction(self, direction: Sequence[float]) -> None:
        self.direction = _unit(direction, f"{self.name}.direction")

    def set_half_angle(self, half_angle: float) -> None:
        a = float(half_angle)
        if not (np.isfinite(a) and 0.0 <= a <= np.pi):
            raise ValueError(f"{self.name}.half_angle must be in [0, pi] rad, got {a}")
        self.half_angle = a
        self.desired = np.array([np.cos(a)])

    def axis(self, robot: RobotModel) -> np.ndarray:
        """z_e in the world."""
        return robot.frame(self.frame_id).rotation @ self.axis_local

    def evaluate(self, robot: RobotModel) -> TaskEval:
        fk = robot.frame(self.frame_id)
        with_jdot = fk.jdot_v is not None
        value, J, jdot_v = pointing_kernel(
            fk.rotation,
            fk.jacobian,
            fk.jdot_v if with_jdot else _NO_JDOT,
            robot.v,
            self.axis_local,
            self.direction,
            with_jdot,
        )
        return TaskEval(value, self.desired - value, J, jdot_v if with_jdot else None)

    def is_active(self, ev: TaskEval) -> bool:
        """Whether the task enters the stack: always as an equality, only outside the cone as an inequality."""
        return self.mode == "equality" or float(ev.error[0]) > 0.0


@njit(cache=True)
def pointing_kernel(
    R: np.ndarray,
    J_frame: np.ndarray,
    frame_jdot_v: np.ndarray,
    v: np.ndarray,
    axis_local: np.ndarray,
    z_d: np.ndarray,
    with_jdot: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """p_rp = z_d . z_e (eq. 16), its 1 x n Jacobian and its Jdot v (zeros unless `with_jdot`), z_e = R axis_local.

    TPM paper, eq. 19: J_rp = z_d^T S^T(z_e) J_O = (z_e x z_d)^T J_O. Jdot v is d/dt (z_d . (w x z_e)) at zero joint
    acceleration: z_d . (wdot x z_e + w x (w x z_e)), wdot = the frame's angular Jdot v, w = J_O v.
    """
    z_e = R @ axis_local
    value = np.array([z_d @ z_e])
    J_O = np.ascontiguousarray(J_frame[3:])
    J = (cross(z_e, z_d) @ J_O).reshape(1, J_O.shape[1])
    jdot_v = np.zeros(1)
    if with_jdot:
        w = J_O @ v
        zdd = cross(frame_jdot_v[3:], z_e) + cross(w, cross(w, z_e))
        jdot_v[0] = z_d @ zdd
    return value, J, jdot_v


def _unit(v: Sequence[float], what: str) -> np.ndarray:
    arr = finite_vector(v, 3, what)
    n = np.linalg.norm(arr)
    if n < 1e-12:
        raise ValueError(f"{what} must be a non-zero vector, got {arr.tolist()}")
    return arr / n
