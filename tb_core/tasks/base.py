"""The task abstraction: value, Jacobian, `Jdot v`, reference and error, evaluated once per control step."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import NamedTuple

import numpy as np
from numba import njit

from tb_core.robot.model import RobotModel
from tb_core.validation import finite_number


class TaskEval(NamedTuple):
    """A task evaluated at the robot's current state.

    `jacobian` is m x nv (with respect to pinocchio's velocity vector), `jdot_v` is None when the robot was updated
    without time variation.
    """

    value: np.ndarray
    error: np.ndarray
    jacobian: np.ndarray
    jdot_v: np.ndarray | None


class Task(ABC):
    """An equality task sigma(q) -> sigma_d with reference rate and acceleration.

    Velocity reference (set-based paper, eq. 7):        sigma_dot_d + K e, K = `velocity_gain`.
    Acceleration reference (TPM paper, eqs. 12 and 30):  sigma_ddot_d + Kd (sigma_dot_d - J v) + Kp e - Jdot v,
    Kp = `gain`, Kd = `damping`.
    """

    dim: int = 1

    def __init__(
        self, name: str, *, gain: float = 1.0, damping: float | None = None, velocity_gain: float | None = None
    ) -> None:
        self.name = name
        self.gain = finite_number(gain, f"{name}.gain", low=0.0)
        # the two levels are tuned apart (a velocity loop has no damping to lean on), the same gain by default
        self.velocity_gain = self.gain if velocity_gain is None else finite_number(velocity_gain, f"{name}.k", low=0.0)
        # critically damped by default at the acceleration level
        if damping is None:
            self.damping = 2.0 * np.sqrt(self.gain)
        else:
            self.damping = finite_number(damping, f"{name}.damping", low=0.0)
        self.desired_rate = np.zeros(self.dim)
        self.desired_acceleration = np.zeros(self.dim)

    @abstractmethod
    def evaluate(self, robot: RobotModel) -> TaskEval:
        """Value, error (desired - value, wrapped where the task is an angle), Jacobian and Jdot v."""

    def velocity_reference(self, ev: TaskEval) -> np.ndarray:
        return self.desired_rate + self.velocity_gain * ev.error

    def acceleration_reference(self, ev: TaskEval, v: np.ndarray) -> np.ndarray:
        if ev.jdot_v is None:
            raise RuntimeError(f"task {self.name!r}: robot was updated without with_jdot=True")
        return acceleration_reference_kernel(
            self.desired_acceleration, self.damping, self.desired_rate, ev.jacobian, v, self.gain, ev.error, ev.jdot_v
        )


@njit(cache=True)
def acceleration_reference_kernel(
    desired_acceleration: np.ndarray,
    damping: float,
    desired_rate: np.ndarray,
    J: np.ndarray,
    v: np.ndarray,
    gain: float,
    error: np.ndarray,
    jdot_v: np.ndarray,
) -> np.ndarray:
    """TPM paper, eq. 12: sigma_ddot_d + Kd (sigma_dot_d - J v) + Kp e - Jdot v, in one compiled call."""
    return desired_acceleration + damping * (desired_rate - J @ v) + gain * error - jdot_v


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angle wrapped to (-pi, pi]."""
    if np.ndim(a) == 1 and len(a) == 1:
        # one angle, the control step's case
        return np.array([wrap_scalar(float(a[0]))])
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


@njit(cache=True)
def wrap_scalar(a: float) -> float:
    """One angle wrapped to (-pi, pi], compiled."""
    w = np.fmod(a + math.pi, 2 * math.pi)  # (C fmod, as math.fmod)
    w = w + 2 * math.pi if w < 0 else w
    return math.pi if w == 0.0 else w - math.pi
