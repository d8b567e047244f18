"""A robot model: a thin cache over pinocchio's Model and Data.

`update(q, v)` runs the kinematics once per control step (placements, joint Jacobians and, when asked, their time
variation); every task reads frame poses, Jacobians and `Jdot v` from that cache, so no pinocchio call is made twice.
Jacobians are taken with respect to pinocchio's velocity vector; for a planar or free-flyer root joint that vector
is the body-fixed base velocity followed by the joint rates (the set-based paper's zeta, eq. 1).
"""

from __future__ import annotations

import ctypes
import logging
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np
import pinocchio as pin
from numba import njit

log = logging.getLogger(__name__)

RootJoint = Literal["fixed", "planar", "freeflyer"]
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class FrameKinematics(NamedTuple):
    """Pose, Jacobian (6 x nv, linear rows first, world-aligned axes) and `Jdot v` (6,) of one frame."""

    position: np.ndarray
    rotation: np.ndarray
    jacobian: np.ndarray
    jdot_v: np.ndarray | None


_ORIGIN = np.zeros(3)


class RobotModel:
    """Pinocchio model + data with a per-step cache of the kinematics."""

    def __init__(self, model: pin.Model, *, name: str = "", urdf_path: Path | None = None) -> None:
        self.model = model
        self.data = model.createData()
        self.name = name or model.name
        self.urdf_path = urdf_path
        # how an arm loaded by tb_core.robot.urdf is rebuilt (its RobotSource); None for the papers' robots
        self.source: Any = None
        self.nq, self.nv = model.nq, model.nv
        self.root = _root_kind(model)
        # velocity indices of the actuated joints (everything after a floating root)
        self.n_base = {"fixed": 0, "planar": 3, "freeflyer": 6}[self.root]
        self.n_base_q = {"fixed": 0, "planar": 4, "freeflyer": 7}[self.root]
        self.joint_velocity_slice = slice(self.n_base, self.nv)
        # (index in q, index in v) of every one-dof joint (revolute, prismatic; not continuous or spherical ones)
        first = 1 if self.root == "fixed" else 2
        self.scalar_joints = [(j.idx_q, j.idx_v) for j in list(model.joints)[first:] if j.nq == 1 and j.nv == 1]
        self.q = pin.neutral(model)
        self.v = np.zeros(self.nv)
        self._with_jdot = False
        self._frame_cache: dict[int, FrameKinematics] = {}
        # every frame's placement at the last update, read in place from pinocchio's data (no copy, no wrapper)
        self.placements = placements_view(model, self.data)
        # pinocchio's joint Jacobians and their time variation, live views of data.J and data.dJ (each access of
        # the attribute builds a new wrapper)
        self.joint_jacobians, self.joint_jacobian_rates = self.data.J, self.data.dJ
        # the root body's rotation, read once per update (always the identity for a fixed base)
        self._fixed_base_rotation = np.eye(3) if self.root == "fixed" else None
        self._base_rotation: np.ndarray | None = self._fixed_base_rotation
        # which velocity columns move each frame (the support of its parent joint)
        self._supports = support_masks(model)

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_urdf(cls, path: str | Path, root: RootJoint = "fixed") -> RobotModel:
        """Load a URDF; `root` adds a planar or free-flyer root joint for floating-base robots."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"URDF not found: {path}")
        if root == "fixed":
            model = pin.buildModelFromUrdf(str(path))
        elif root == "planar":
            model = pin.buildModelFromUrdf(str(path), pin.JointModelPlanar())
        elif root == "freeflyer":
            model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
        else:
            raise ValueError(f"root joint must be 'fixed', 'planar' or 'freeflyer', got {root!r}")
        return cls(model, name=model.name, urdf_path=path)

    # ------------------------------------------------------------------ per step
    def update(self, q: np.ndarray, v: np.ndarray | None = None, *, with_jdot: bool = False) -> None:
        """Compute placements and Jacobians at q (and their time variation along v when `with_jdot`)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.nq,):
            raise ValueError(f"q must have shape ({self.nq},), got {q.shape}")
        v = np.zeros(self.nv) if v is None else np.asarray(v, dtype=float)
        if v.shape != (self.nv,):
            raise ValueError(f"v must have shape ({self.nv},), got {v.shape}")
        # copies: a caller may reuse its arrays, and tasks hand out views of these
        self.q, self.v = q.copy(), v.copy()
        if with_jdot:
            # one pass: placements, data.J and data.dJ
            pin.computeJointJacobiansTimeVariation(self.model, self.data, q, v)
        else:
            pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        self._with_jdot = with_jdot
        self._frame_cache.clear()
        self._base_rotation = self._fixed_base_rotation

    def frame_id(self, name: str) -> int:
        if not self.model.existFrame(name):
            names = [f.name for f in self.model.frames]
            raise KeyError(f"unknown frame {name!r}; frames are {names}")
        return self.model.getFrameId(name)

    def frame(self, frame_id: int) -> FrameKinematics:
        """Pose, Jacobian and Jdot v of a frame at the last update (cached until the next update)."""
        cached = self._frame_cache.get(frame_id)
        if cached is not None:
            return cached
        # the frame's Jacobian and Jdot v from pinocchio's joint Jacobians (data.J, data.dJ) in one compiled call
        p, R, J, jdot_v = point_kinematics(
            self.placements[frame_id],
            self.joint_jacobians,
            self.joint_jacobian_rates,
            self.v,
            self._supports[frame_id],
            _ORIGIN,
            self._with_jdot,
        )
        fk = FrameKinematics(p, R, J, jdot_v if self._with_jdot else None)
        self._frame_cache[frame_id] = fk
        return fk

    def point(self, frame_id: int, offset_local: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Position, 3 x nv linear Jacobian and linear `Jdot v` of a point fixed in a frame (see
        `point_kinematics`)."""
        p, _, J, jdot_v = point_kinematics(
            self.placements[frame_id],
            self.joint_jacobians,
            self.joint_jacobian_rates,
            self.v,
            self._supports[frame_id],
            np.asarray(offset_local, dtype=float),
            self._with_jdot,
        )
        return p, J[:3], jdot_v[:3] if self._with_jdot else None

    def base_rotation(self) -> np.ndarray:
        """Rotation of the root body in the world (identity for a fixed base), C-ordered, cached until the next
        update."""
        if self._base_rotation is None:
            self._base_rotation = np.ascontiguousarray(self.data.oMi[1].rotation)
        return self._base_rotation

    # ------------------------------------------------------------------ helpers
    def integrate(self, q: np.ndarray, v_dt: np.ndarray) -> np.ndarray:
        """Configuration after moving by the tangent vector v_dt (exact on the root joint's Lie group)."""
        return pin.integrate(self.model, q, v_dt)


def support_masks(model: pin.Model) -> np.ndarray:
    """(nframes, nv) booleans: column k of frame f's Jacobian is non-zero only where [f, k] is set."""
    masks = np.zeros((model.nframes, model.nv), dtype=np.bool_)
    for f, frame in enumerate(model.frames):
        for joint_id in model.supports[frame.parentJoint]:
            joint = model.joints[joint_id]
            if joint_id > 0:
                masks[f, joint.idx_v : joint.idx_v + joint.nv] = True
    return masks


@njit(cache=True)
def point_kinematics(
    row: np.ndarray,
    J_world: np.ndarray,
    dJ_world: np.ndarray,
    v: np.ndarray,
    support: np.ndarray,
    offset_local: np.ndarray,
    with_jdot: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Position, frame rotation, Jacobian (6 x nv, world-aligned axes) and Jdot v of a point fixed in a frame.

    Pinocchio's joint Jacobians (data.J) give, per joint column, the world-frame twist at the world origin: a
    point p moves at v_O + w x p. With pdot = J_lin v and w = J_w v, its time variation along v is
    dJ_v v + (dJ_w v) x p + w x pdot (data.dJ the time variation of data.J). `row` is the frame's placement
    (rotation column-major, then translation); a zero offset gives the frame's own origin.
    """
    nv = v.shape[0]
    R = row[:9].reshape(3, 3).T.copy()  # stored column-major
    p = row[9:12] + R @ offset_local
    J = np.zeros((6, nv))
    for k in range(nv):
        if support[k]:
            wx, wy, wz = J_world[3, k], J_world[4, k], J_world[5, k]
            J[0, k] = J_world[0, k] + (wy * p[2] - wz * p[1])
            J[1, k] = J_world[1, k] + (wz * p[0] - wx * p[2])
            J[2, k] = J_world[2, k] + (wx * p[1] - wy * p[0])
            J[3, k], J[4, k], J[5, k] = wx, wy, wz
    jdot_v = np.zeros(6)
    if with_jdot:
        a = np.zeros(6)  # dJ v over the support
        for k in range(nv):
            if support[k]:
                for i in range(6):
                    a[i] += dJ_world[i, k] * v[k]
        pdot = J[:3] @ v
        w = J[3:] @ v
        jdot_v[0] = a[0] + (a[4] * p[2] - a[5] * p[1]) + (w[1] * pdot[2] - w[2] * pdot[1])
        jdot_v[1] = a[1] + (a[5] * p[0] - a[3] * p[2]) + (w[2] * pdot[0] - w[0] * pdot[2])
        jdot_v[2] = a[2] + (a[3] * p[1] - a[4] * p[0]) + (w[0] * pdot[1] - w[1] * pdot[0])
        jdot_v[3:] = a[3:]
    return p, R, J, jdot_v


def placements_view(model: pin.Model, data: pin.Data) -> np.ndarray:
    """(nframes, 12) live view of data.oMf: each row a rotation (9 doubles, column-major) then a translation.

    Pinocchio keeps the frames' SE3 placements in one contiguous vector of that layout; the view is checked
    against pinocchio's own accessors at a random configuration, so another layout fails here, loudly.
    """
    n = model.nframes
    start = data.oMf[0].rotation.__array_interface__["data"][0]
    view = np.ctypeslib.as_array((ctypes.c_double * (12 * n)).from_address(start)).reshape(n, 12)
    q = pin.randomConfiguration(model, *_finite_limits(model))
    pin.framesForwardKinematics(model, data, q)
    for i in range(n):
        M = data.oMf[i]
        if not (np.array_equal(view[i, 9:], M.translation) and np.array_equal(view[i, :9], M.rotation.T.ravel())):
            raise RuntimeError(f"pinocchio {pin.__version__}: data.oMf is not laid out as 12 doubles a frame")
    return view


def _finite_limits(model: pin.Model) -> tuple[np.ndarray, np.ndarray]:
    # a floating root's limits are +-max float, which randomConfiguration cannot sample
    return np.clip(model.lowerPositionLimit, -3.0, 3.0), np.clip(model.upperPositionLimit, -3.0, 3.0)


@njit(cache=True)
def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two 3-vectors, for the compiled kernels (np.cross is slow on such small inputs)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _root_kind(model: pin.Model) -> RootJoint:
    if model.njoints < 2:
        return "fixed"
    shortname = model.joints[1].shortname()
    if shortname == "JointModelPlanar":
        return "planar"
    if shortname == "JointModelFreeFlyer":
        return "freeflyer"
    return "fixed"
