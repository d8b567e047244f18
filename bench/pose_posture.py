"""The LWR with an EE pose task over a posture task, solved by srmtp at the velocity level, tracking the TPM
paper's ellipse p_d(t) = (0.2 cos t, 0.6 + 0.1 sin t, 0.2 cos t) with a fixed orientation R_d = exp(w) R_EE(q0),
w = (0, 0.5, 0.5) rad in world axes: with R_EE(q0) itself the ellipse drives joint 6 to 2.48 rad, beyond its
2.09 rad limit, while R_d keeps every joint 0.23 rad or more inside its limits over the whole ellipse.

Both this controller and Pink's (`pink_compare`) use the same law: v = K e on the pose (no feed-forward of the
ellipse's velocity, which Pink's frame task has no input for), Euler integration q += v dt.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from tb_core.robot import RobotModel
from tb_core.robots import LWR_EE_FRAME
from tb_core.solvers import srmtp
from tb_core.tasks import FrameOrientationTask, FramePositionTask, PostureTask

# TPM paper, section IV-A: initial configuration of the LWR
Q0 = np.array([0.923, -0.854, 0.903, 1.195, 0.971, 1.796, 0.0])
DT = 0.005
# pose gain K (1/s); Pink's frame task gain is the per-step fraction K dt
POSE_GAIN = 50.0
# posture gain (1/s), in the pose task's null space
POSTURE_GAIN = 1.0
# rotation vector (world axes) from the EE's orientation at q0 to the target orientation
TILT = np.array([0.0, 0.5, 0.5])


def ellipse(t: float) -> np.ndarray:
    """p_d(t) of the TPM paper's ellipse (omega = 1 rad/s)."""
    c = math.cos(t)
    return np.array([0.2 * c, 0.6 + 0.1 * math.sin(t), 0.2 * c])


def target_rotation(model: pin.Model) -> np.ndarray:
    """R_d = exp(TILT) R_EE(q0), the fixed orientation target."""
    data = model.createData()
    pin.framesForwardKinematics(model, data, Q0)
    return pin.exp3(TILT) @ data.oMf[model.getFrameId(LWR_EE_FRAME)].rotation


class EEProbe:
    """EE position at a configuration, on its own pinocchio data (the same measure of error for every controller)."""

    def __init__(self, model: pin.Model) -> None:
        self.model, self.data = model, model.createData()
        self.frame_id = model.getFrameId(LWR_EE_FRAME)

    def error(self, q: np.ndarray, t: float) -> float:
        """|p_d(t) - p(q)|."""
        pin.forwardKinematics(self.model, self.data, q)
        p = pin.updateFramePlacement(self.model, self.data, self.frame_id).translation
        return float(np.linalg.norm(ellipse(t) - p))


class SrmtpPosePosture:
    """One control step in phases: kinematics, stack assembly, srmtp solve, integration."""

    phases = ("kinematics", "assembly", "solve", "integrate")

    def __init__(self, robot: RobotModel, rotation_d: np.ndarray) -> None:
        self.robot = robot
        self.position = FramePositionTask("ee_position", robot, LWR_EE_FRAME, ellipse(0.0), gain=POSE_GAIN)
        self.orientation = FrameOrientationTask("ee_orientation", robot, LWR_EE_FRAME, rotation_d, gain=POSE_GAIN)
        self.posture = PostureTask("posture", robot, Q0, gain=POSTURE_GAIN)
        self.q = Q0.copy()
        self.k = 0

    def kinematics(self) -> None:
        r = self.robot
        self.position.set_desired(ellipse(self.k * DT))
        r.update(self.q)
        self._evals = (self.position.evaluate(r), self.orientation.evaluate(r), self.posture.evaluate(r))

    def assembly(self) -> None:
        ev_p, ev_o, ev_q = self._evals
        J_pose = np.vstack((ev_p.jacobian, ev_o.jacobian))
        rate_pose = np.concatenate((self.position.velocity_reference(ev_p), self.orientation.velocity_reference(ev_o)))
        self._stack = ([J_pose, ev_q.jacobian], [rate_pose, self.posture.velocity_reference(ev_q)])

    def solve(self) -> None:
        self._v = srmtp(*self._stack)

    def integrate(self) -> None:
        self.q = self.q + self._v * DT
        self.k += 1

    def step(self) -> None:
        self.kinematics()
        self.assembly()
        self.solve()
        self.integrate()
