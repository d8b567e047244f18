"""Robot models shared by the test modules (one per kind and test session; tests update them before use)."""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin

from tb_core.robot.catalog import ARMS
from tb_core.robot.model import RobotModel
from tb_core.robot.papers import ROBOTS, load_lwr, load_usm
from tb_core.robot.urdf import load_arm


@functools.cache
def robot(name: str) -> RobotModel:
    """The LWR (fixed base), the swimming manipulator (planar root), the LWR on a free-flyer root, or a catalogue
    arm of example-robot-data (the robots extra) by name."""
    if name == "lwr":
        return load_lwr()
    if name == "usm":
        return load_usm()
    if name == "lwr_freeflyer":
        return RobotModel.from_urdf(ROBOTS / "lwr4.urdf", root="freeflyer")
    if name in ARMS:
        return load_arm(name).robot
    raise AssertionError(name)


def random_q(rob: RobotModel, rng: np.random.Generator) -> np.ndarray:
    """A configuration with joints uniform within their limits and a random root pose."""
    lower = rob.model.lowerPositionLimit.copy()
    upper = rob.model.upperPositionLimit.copy()
    q = pin.neutral(rob.model)
    finite = (np.abs(lower) < 1e3) & (np.abs(upper) < 1e3)  # a floating root's limits are +-max float
    q[finite] = rng.uniform(lower[finite], upper[finite])
    if rob.root == "planar":
        psi = rng.uniform(-np.pi, np.pi)
        q[:4] = (*rng.uniform(-1, 1, 2), np.cos(psi), np.sin(psi))
    elif rob.root == "freeflyer":
        quat = rng.normal(size=4)
        q[:7] = (*rng.uniform(-1, 1, 3), *(quat / np.linalg.norm(quat)))
    return q
