"""The robots of the two papers, loaded from the URDFs in `assets/robots/`."""

from __future__ import annotations

import numpy as np

from tb_core.robot.model import RobotModel
from tb_core.scenario.assets import assets_dir
from tb_core.scenario.schema import UrdfRobot

ROBOTS = assets_dir() / "robots"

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


def planar_to_pin(xi: np.ndarray) -> np.ndarray:
    """(x_b, y_b, psi_b, q...) -> pinocchio's planar configuration (x_b, y_b, cos psi_b, sin psi_b, q...)."""
    xi = np.asarray(xi, dtype=float)
    return np.concatenate(([xi[0], xi[1], np.cos(xi[2]), np.sin(xi[2])], xi[3:]))
