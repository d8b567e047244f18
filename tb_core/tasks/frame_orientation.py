"""Orientation of a frame in 3-D, error as the rotation vector log(R_d R^T) in world axes."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tb_core.robot.model import RobotModel
from tb_core.tasks.base import Task, TaskEval


class FrameOrientationTask(Task):
    """R(q) of a frame -> R_d; the value is reported as the rotation vector of R in the world."""

    dim = 3

    def __init__(
        self,
        name: str,
        robot: RobotModel,
        frame: str,
        desired: np.ndarray,
        *,
        gain: float = 1.0,
        damping: float | None = None,
    ) -> None:
        super().__init__(name, gain=gain, damping=damping)
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        self.set_desired(desired)

    def set_desired(self, desired: np.ndarray) -> None:
        self.desired = checked_rotation(desired, f"{self.name}.desired")

    def evaluate(self, robot: RobotModel) -> TaskEval:
        fk = robot.frame(self.frame_id)
        value, error = orientation_kernel(fk.rotation, self.desired)
        jdot_v = None if fk.jdot_v is None else fk.jdot_v[3:]
        return TaskEval(value, error, fk.jacobian[3:], jdot_v)


def checked_rotation(desired: np.ndarray, what: str) -> np.ndarray:
    """A finite 3 x 3 rotation matrix, C-ordered; a ValueError naming `what` otherwise."""
    R = np.ascontiguousarray(desired, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"{what} must be a finite 3x3 rotation matrix, got shape {R.shape}")
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise ValueError(f"{what} is not a rotation matrix: {R.tolist()}")
    return R


@njit(cache=True)
def orientation_kernel(R: np.ndarray, R_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation vector log(R) and the error log(R_d R^T): the world-frame angular velocity w drives that
    rotation vector at -w near the goal."""
    return log3(R), log3(R_d @ R.T)


# below this angle (rad) the rotation vector takes the series of theta / (2 sin theta); above pi minus it, the axis
# comes from the symmetric part of R, where R - R^T vanishes
_SMALL_ANGLE = 1e-4
_NEAR_PI = 1e-3


@njit(cache=True)
def log3(R: np.ndarray) -> np.ndarray:
    """The rotation vector theta a of a rotation matrix (theta in [0, pi]), compiled.

    R - R^T = 2 sin(theta) [a]x gives theta / (2 sin theta) vee(R - R^T) away from 0 and pi; near pi,
    (R + R^T) / 2 - cos(theta) I = (1 - cos theta) a a^T gives the axis, its sign from vee(R - R^T).
    """
    c = min(1.0, max(-1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    vee = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    # from sin and cos together: acos alone loses half the digits near 0 and pi
    theta = math.atan2(0.5 * math.sqrt(vee @ vee), c)
    if theta < _SMALL_ANGLE:
        return (0.5 + theta * theta / 12.0) * vee
    if math.pi - theta > _NEAR_PI:
        return theta / (2.0 * math.sin(theta)) * vee
    B = 0.5 * (R + R.T)
    i = 0
    for j in range(1, 3):
        if B[j, j] > B[i, i]:
            i = j
    axis = B[:, i].copy()  # (1 - cos theta) a_i a, the largest of the three columns
    axis[i] -= c
    axis /= math.sqrt(axis @ axis)
    if axis @ vee < 0.0:
        axis = -axis
    return theta * axis
