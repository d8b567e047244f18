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

from tb_core.robot import RobotModel, cross_rows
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
        value, weights = _measure_and_weights(self.measure, J6[self.rows])
        G6 = np.zeros_like(J6)
        G6[self.rows] = weights
        task_J = np.zeros((1, robot.nv))
        task_J[0, self.joints] = _contract_with_hessian(J6, G6)
        return TaskEval(np.array([value]), self.desired - value, task_J, None)

    def acceleration_reference(self, ev: TaskEval, v: np.ndarray) -> np.ndarray:
        raise NotImplementedError(f"{self.name}: manipulability tasks are velocity-level only")


def _contract_with_hessian(J6: np.ndarray, G6: np.ndarray) -> np.ndarray:
    """g_k = <G, dJ/dq_k> for k = 0..n-1, without forming the n x 6 x n kinematic Hessian.

    For a serial chain, with columns (lin_j; ang_j) and w_k = ang_k (zero for a prismatic joint):
      k <= j: d col_j / dq_k = (w_k x lin_j ; w_k x ang_j)   (joint k moves and turns joint j's axis and lever)
      k >  j: d col_j / dq_k = (ang_j x lin_k ; 0)          (joint k moves only the frame's point)
    so by the triple product g_k = w_k . sum_{j >= k} (lin_j x Gl_j + ang_j x Ga_j) + lin_k . sum_{j < k} Gl_j x ang_j.
    """
    lin, ang = J6[:3].T, J6[3:].T  # n x 3
    Gl, Ga = G6[:3].T, G6[3:].T
    n = len(lin)
    # the three families of cross products in one call over 3n rows
    c = cross_rows(np.vstack((lin, ang, Gl)), np.vstack((Gl, Ga, ang)))
    u = c[:n] + c[n : 2 * n]
    v = c[2 * n :]
    U = np.cumsum(u[::-1], axis=0)[::-1]  # sum over j >= k
    V = np.cumsum(v, axis=0) - v  # sum over j < k
    return np.einsum("ij,ij->i", ang, U) + np.einsum("ij,ij->i", lin, V)


def _measure_and_weights(measure: Measure, J: np.ndarray) -> tuple[float, np.ndarray]:
    """The measure of J and the matrix G with d(measure)/dq_k = <G, dJ/dq_k>."""
    if measure in ("w2", "w"):
        A = J @ J.T
        # d det(A) = det(A) tr(A^-1 dA) with dA = dJ J^T + J dJ^T, i.e. <2 adj(A) J, dJ>;
        # the adjugate keeps the gradient finite at a singularity
        adjA, w2 = _adjugate_and_det(A)
        G = 2.0 * adjA @ J
        if measure == "w2":
            return w2, G
        # at a singularity w = sqrt(w2) has no gradient; w2 there is zero up to rounding of the determinant
        if w2 <= 1e-12 * (np.trace(A) / len(A)) ** len(A):
            return 0.0, np.zeros_like(J)
        w = float(np.sqrt(w2))
        return w, G / (2.0 * w)
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    # ds_i = u_i^T dJ v_i for a simple singular value
    G_min = np.outer(U[:, -1], Vt[-1])
    if measure == "smin":
        return float(s[-1]), G_min
    if s[-1] <= 1e-12 * s[0]:
        # singular: a large finite value (inf would turn a frozen set-based bound into inf - inf)
        return 1e12, np.zeros_like(J)
    G_max = np.outer(U[:, 0], Vt[0])
    return float(s[0] / s[-1]), (G_max * s[-1] - s[0] * G_min) / s[-1] ** 2


def _adjugate_and_det(A: np.ndarray) -> tuple[np.ndarray, float]:
    """adj(A) = det(A) A^-1 and det(A) of a symmetric A, finite when A is singular.

    Closed forms up to 3 x 3; otherwise from the SVD.
    """
    m = A.shape[0]
    if m == 1:
        return np.ones((1, 1)), float(A[0, 0])
    if m == 2:
        return np.array([[A[1, 1], -A[0, 1]], [-A[1, 0], A[0, 0]]]), float(A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0])
    if m == 3:
        # cofactors of the symmetric A = J J^T, written out (plain floats beat nine small numpy calls)
        (a, b, c), (_, d, e), (_, _, f) = A.tolist()
        c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
        c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
        adj = np.array([[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]])
        return adj, a * c00 + b * c01 + c * c02
    U, s, Vt = np.linalg.svd(A)
    # prod_{j != i} s_j on the diagonal
    prods = np.array([np.prod(np.delete(s, i)) for i in range(m)])
    sign = np.linalg.det(U) * np.linalg.det(Vt)
    return sign * (Vt.T * prods) @ U.T, float(sign * np.prod(s))
