"""Manipulability measures of a frame relative to the robot's base (set-based paper, section III-D, eqs. 11-13).

J_M is the Jacobian of the frame relative to the base, in base axes, with respect to the actuated joints only, on
chosen rows (for a planar robot the rows vx, vy, wz: the 6 x n Jacobian has zero rows and a zero determinant).
The gradient with respect to the joints is analytic: dJ_M/dq_k comes from the cross-product form of the kinematic
Hessian of a serial chain, so no finite differences are taken here.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

from tb_core.robot import RobotModel
from tb_core.tasks.base import Task, TaskEval

Measure = Literal["w2", "w", "condition", "smin"]


class ManipulabilityTask(Task):
    """A scalar manipulability measure of J_M; its task Jacobian is zero on the base columns (eq. 9).

    w2 = det(J_M J_M^T) (eq. 13), w = sqrt(w2) (eq. 11), condition = s_max / s_min (eq. 12) and smin = s_min, with
    s_i the singular values of J_M. Velocity level only: `Jdot v` would need third derivatives of the kinematics.
    """

    dim = 1

    def __init__(
        self,
        name: str,
        robot: RobotModel,
        frame: str,
        *,
        rows: Sequence[int] = (0, 1, 2, 3, 4, 5),
        measure: Measure = "w2",
        desired: float = 0.0,
        gain: float = 1.0,
    ) -> None:
        super().__init__(name, gain=gain)
        if measure not in ("w2", "w", "condition", "smin"):
            raise ValueError(f"{name}.measure must be one of w2, w, condition, smin; got {measure!r}")
        self.rows = np.array(rows, dtype=int)
        if self.rows.ndim != 1 or len(self.rows) == 0 or np.any((self.rows < 0) | (self.rows > 5)):
            raise ValueError(f"{name}.rows must be a non-empty subset of 0..5, got {list(rows)}")
        self.measure = measure
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        self.joints = robot.joint_velocity_slice
        self.desired = np.array([float(desired)])

    def jacobian_m(self, robot: RobotModel) -> np.ndarray:
        """The 6 x n Jacobian of the frame relative to the base, in base axes, joint columns only."""
        J = robot.frame(self.frame_id).jacobian[:, self.joints]
        Rb = robot.base_rotation()
        return np.vstack((Rb.T @ J[:3], Rb.T @ J[3:]))

    def evaluate(self, robot: RobotModel) -> TaskEval:
        J6 = self.jacobian_m(robot)
        J = J6[self.rows]
        dJ = _jacobian_derivatives(J6)[:, self.rows, :]  # dJ[k] = dJ_M / dq_k
        value, grad = _measure_and_gradient(self.measure, J, dJ)
        task_J = np.zeros((1, robot.nv))
        task_J[0, self.joints] = grad
        return TaskEval(np.array([value]), self.desired - value, task_J, None)

    def acceleration_reference(self, ev: TaskEval, v: np.ndarray) -> np.ndarray:
        raise NotImplementedError(f"{self.name}: manipulability tasks are velocity-level only")


def _jacobian_derivatives(J6: np.ndarray) -> np.ndarray:
    """dJ/dq_k for a serial chain, k = 0..n-1, as an n x 6 x n array.

    Columns are (linear; angular) with w_k the angular column of joint k (zero for a prismatic joint):
      k <= j: d col_j / dq_k = (w_k x lin_j ; w_k x ang_j)   (joint k moves and turns joint j's axis and lever)
      k >  j: d col_j / dq_k = (ang_j x lin_k ; 0)          (joint k moves only the frame's point)
    """
    lin, ang = J6[:3].T, J6[3:].T  # n x 3
    n = lin.shape[0]
    dJ = np.zeros((n, 6, n))
    k_idx, j_idx = np.triu_indices(n)  # k <= j
    dJ[k_idx, :3, j_idx] = np.cross(ang[k_idx], lin[j_idx])
    dJ[k_idx, 3:, j_idx] = np.cross(ang[k_idx], ang[j_idx])
    k_idx, j_idx = np.tril_indices(n, -1)  # k > j
    dJ[k_idx, :3, j_idx] = np.cross(ang[j_idx], lin[k_idx])
    return dJ


def _measure_and_gradient(measure: Measure, J: np.ndarray, dJ: np.ndarray) -> tuple[float, np.ndarray]:
    if measure in ("w2", "w"):
        A = J @ J.T
        w2 = float(np.linalg.det(A))
        # d det(A) = det(A) tr(A^-1 dA) with dA = dJ J^T + J dJ^T, i.e. 2 det(A) <adj(A) J, dJ> / det(A);
        # the adjugate keeps the gradient finite at a singularity
        adjA = _adjugate(A)
        grad_w2 = 2.0 * np.einsum("ij,kij->k", adjA @ J, dJ)
        if measure == "w2":
            return w2, grad_w2
        w = np.sqrt(max(w2, 0.0))
        return w, grad_w2 / (2.0 * w) if w > 0 else np.zeros(dJ.shape[0])
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    # ds_i = u_i^T dJ v_i for a simple singular value
    ds_min = np.einsum("i,kij,j->k", U[:, -1], dJ, Vt[-1])
    if measure == "smin":
        return float(s[-1]), ds_min
    ds_max = np.einsum("i,kij,j->k", U[:, 0], dJ, Vt[0])
    if s[-1] <= 0:
        return float("inf"), np.zeros(dJ.shape[0])
    return float(s[0] / s[-1]), (ds_max * s[-1] - s[0] * ds_min) / s[-1] ** 2


def _adjugate(A: np.ndarray) -> np.ndarray:
    """adj(A) = det(A) A^-1, computed from the SVD so that it stays finite when A is singular."""
    U, s, Vt = np.linalg.svd(A)
    m = len(s)
    # prod_{j != i} s_j on the diagonal
    prods = np.array([np.prod(np.delete(s, i)) for i in range(m)])
    return np.linalg.det(U) * np.linalg.det(Vt) * (Vt.T * prods) @ U.T
