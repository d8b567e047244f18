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
from numba import njit

from tb_core.robot.model import RobotModel, cross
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

    def evaluate(self, robot: RobotModel) -> TaskEval:
        J = robot.frame(self.frame_id).jacobian
        value, task_J = manipulability_task_kernel(
            J, self.joints.start, robot.base_rotation(), self.rows, MEASURES[self.measure]
        )
        return TaskEval(np.array([value]), self.desired - value, task_J, None)

    def acceleration_reference(self, ev: TaskEval, v: np.ndarray) -> np.ndarray:
        raise NotImplementedError(f"{self.name}: manipulability tasks are velocity-level only")


MEASURES: dict[str, int] = {"w2": 0, "w": 1, "condition": 2, "smin": 3}


@njit(cache=True)
def manipulability_task_kernel(
    J_frame: np.ndarray, first_joint: int, Rb: np.ndarray, rows: np.ndarray, measure: int
) -> tuple[float, np.ndarray]:
    """The measure and its 1 x nv task Jacobian: the gradient on the actuated joints, zero on the base columns
    (eq. 9)."""
    value, gradient = manipulability_kernel(J_frame, first_joint, Rb, rows, measure)
    task_J = np.zeros((1, J_frame.shape[1]))
    task_J[0, first_joint:] = gradient
    return value, task_J


@njit(cache=True)
def manipulability_kernel(
    J_frame: np.ndarray, first_joint: int, Rb: np.ndarray, rows: np.ndarray, measure: int
) -> tuple[float, np.ndarray]:
    """The measure (`MEASURES` code) of J_M on `rows` and its gradient with respect to the actuated joints.

    J_M is the frame's Jacobian relative to the base, in base axes, joint columns only (from `first_joint` on).
    """
    J = J_frame[:, first_joint:]
    n = J.shape[1]
    J6 = np.empty((6, n))
    J6[:3] = Rb.T @ np.ascontiguousarray(J[:3])
    J6[3:] = Rb.T @ np.ascontiguousarray(J[3:])
    Jr = np.empty((rows.shape[0], n))
    for i in range(rows.shape[0]):
        Jr[i] = J6[rows[i]]
    value, weights = _measure_and_weights(measure, Jr)
    G6 = np.zeros((6, n))
    for i in range(rows.shape[0]):
        G6[rows[i]] = weights[i]
    return value, _contract_with_hessian(J6, G6)


@njit(cache=True)
def _contract_with_hessian(J6: np.ndarray, G6: np.ndarray) -> np.ndarray:
    """g_k = <G, dJ/dq_k> for k = 0..n-1, without forming the n x 6 x n kinematic Hessian.

    For a serial chain, with columns (lin_j; ang_j) and w_k = ang_k (zero for a prismatic joint):
      k <= j: d col_j / dq_k = (w_k x lin_j ; w_k x ang_j)   (joint k moves and turns joint j's axis and lever)
      k >  j: d col_j / dq_k = (ang_j x lin_k ; 0)          (joint k moves only the frame's point)
    so by the triple product g_k = w_k . sum_{j >= k} (lin_j x Gl_j + ang_j x Ga_j) + lin_k . sum_{j < k} Gl_j x ang_j.
    """
    n = J6.shape[1]
    u = np.empty((n, 3))
    v = np.empty((n, 3))
    for j in range(n):
        lin, ang, Gl, Ga = J6[:3, j], J6[3:, j], G6[:3, j], G6[3:, j]
        u[j] = cross(lin, Gl) + cross(ang, Ga)
        v[j] = cross(Gl, ang)
    g = np.empty(n)
    U = np.zeros(3)  # sum over j >= k, filled from the last joint
    for k in range(n - 1, -1, -1):
        U += u[k]
        g[k] = J6[3, k] * U[0] + J6[4, k] * U[1] + J6[5, k] * U[2]
    V = np.zeros(3)  # sum over j < k
    for k in range(n):
        g[k] += J6[0, k] * V[0] + J6[1, k] * V[1] + J6[2, k] * V[2]
        V += v[k]
    return g


@njit(cache=True)
def _measure_and_weights(measure: int, J: np.ndarray) -> tuple[float, np.ndarray]:
    """The measure of J and the matrix G with d(measure)/dq_k = <G, dJ/dq_k>."""
    if measure <= 1:  # w2, w
        A = J @ J.T
        # d det(A) = det(A) tr(A^-1 dA) with dA = dJ J^T + J dJ^T, i.e. <2 adj(A) J, dJ>;
        # the adjugate keeps the gradient finite at a singularity
        adjA, w2 = _adjugate_and_det(A)
        G = 2.0 * adjA @ J
        if measure == 0:
            return w2, G
        # at a singularity w = sqrt(w2) has no gradient; w2 there is zero up to rounding of the determinant
        m = A.shape[0]
        if w2 <= 1e-12 * (np.trace(A) / m) ** m:
            return 0.0, np.zeros_like(J)
        w = np.sqrt(w2)
        return w, G / (2.0 * w)
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    # ds_i = u_i^T dJ v_i for a simple singular value
    G_min = np.outer(U[:, -1], Vt[-1])
    if measure == 3:  # smin
        return s[-1], G_min
    if s[-1] <= 1e-12 * s[0]:
        # singular: a large finite value (inf would turn a frozen set-based bound into inf - inf)
        return 1e12, np.zeros_like(J)
    G_max = np.outer(U[:, 0], Vt[0])
    return s[0] / s[-1], (G_max * s[-1] - s[0] * G_min) / s[-1] ** 2


@njit(cache=True)
def _adjugate_and_det(A: np.ndarray) -> tuple[np.ndarray, float]:
    """adj(A) = det(A) A^-1 and det(A) of a symmetric A, finite when A is singular.

    Closed forms up to 3 x 3; otherwise from the SVD.
    """
    m = A.shape[0]
    adj = np.empty((m, m))
    if m == 1:
        adj[0, 0] = 1.0
        return adj, A[0, 0]
    if m == 2:
        adj[0, 0], adj[0, 1], adj[1, 0], adj[1, 1] = A[1, 1], -A[0, 1], -A[1, 0], A[0, 0]
        return adj, A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    if m == 3:
        # cofactors of the symmetric A = J J^T
        a, b, c, d, e, f = A[0, 0], A[0, 1], A[0, 2], A[1, 1], A[1, 2], A[2, 2]
        c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
        c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
        adj[0, 0], adj[0, 1], adj[0, 2] = c00, c01, c02
        adj[1, 0], adj[1, 1], adj[1, 2] = c01, c11, c12
        adj[2, 0], adj[2, 1], adj[2, 2] = c02, c12, c22
        return adj, a * c00 + b * c01 + c * c02
    U, s, Vt = np.linalg.svd(A)
    # prod_{j != i} s_j on the diagonal
    prods = np.ones(m)
    for i in range(m):
        for j in range(m):
            if j != i:
                prods[i] *= s[j]
    sign = np.linalg.det(U) * np.linalg.det(Vt)
    return sign * (Vt.T * prods) @ U.T, sign * np.prod(s)
