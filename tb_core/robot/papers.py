"""The robots of the two papers, loaded from the URDFs in `assets/robots/`."""

from __future__ import annotations

import numpy as np

from tb_core.robot.model import RobotModel
from tb_core.scenario.assets import assets_dir
from tb_core.scenario.schema import UrdfRobot

ROBOTS = assets_dir() / "robots"

# KUKA LWR IV, standard DH (TPM paper, section IV-A)
LWR_D = (0.0, 0.0, 0.4, 0.0, 0.39, 0.0, 0.078)
LWR_ALPHA = (np.pi / 2, -np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, 0.0)
LWR_EE_FRAME = "dh7"

# swimming manipulator link lengths l1..l5 (set-based paper, section V)
USM_LINKS = (0.507, 0.688, 0.831, 0.688, 0.474)
USM_EE_FRAME = "head_tip"
USM_BASE_FRAME = "base"


def load_lwr() -> RobotModel:
    """The 7-joint KUKA LWR IV, fixed base at DH frame 0 (the shoulder)."""
    return RobotModel.from_urdf(ROBOTS / "lwr4.urdf", root="fixed")


def load_usm() -> RobotModel:
    """The planar swimming manipulator with a planar root joint: q = (x, y, cos psi, sin psi, q1..q4)."""
    return RobotModel.from_urdf(ROBOTS / "usm.urdf", root="planar")


def load_robot(spec: str | UrdfRobot) -> tuple[RobotModel, str]:
    """A scenario's robot and its end-effector frame: a robot of the papers ("lwr", "usm"), a catalogue arm by name
    or any URDF (`tb_core.robot.urdf`, which names what is wrong with a bad one)."""
    if spec == "lwr":
        return load_lwr(), LWR_EE_FRAME
    if spec == "usm":
        return load_usm(), USM_EE_FRAME
    from tb_core.robot.urdf import load_arm

    arm = load_arm(spec if isinstance(spec, str) else spec.model_dump())
    return arm.robot, arm.ee_frame


def lwr_dh_transform(q: np.ndarray, upto: int = 7) -> np.ndarray:
    """T_0,upto as the product of T_{i-1,i} = Rz(q_i) Tz(d_i) Rx(alpha_i) (a_i = 0)."""
    T = np.eye(4)
    for i in range(upto):
        c, s = np.cos(q[i]), np.sin(q[i])
        ca, sa = np.cos(LWR_ALPHA[i]), np.sin(LWR_ALPHA[i])
        Ti = np.array(
            [[c, -s * ca, s * sa, 0.0], [s, c * ca, -c * sa, 0.0], [0.0, sa, ca, LWR_D[i]], [0.0, 0.0, 0.0, 1.0]]
        )
        T = T @ Ti
    return T


def planar_to_pin(xi: np.ndarray) -> np.ndarray:
    """(x_b, y_b, psi_b, q...) -> pinocchio's planar configuration (x_b, y_b, cos psi_b, sin psi_b, q...)."""
    xi = np.asarray(xi, dtype=float)
    return np.concatenate(([xi[0], xi[1], np.cos(xi[2]), np.sin(xi[2])], xi[3:]))


def pin_to_planar(q: np.ndarray) -> np.ndarray:
    """Inverse of `planar_to_pin` (psi in (-pi, pi])."""
    return np.concatenate(([q[0], q[1], np.arctan2(q[3], q[2])], q[4:]))
