"""Robot models shared by the test modules (one per kind and test session; tests update them before use)."""

from __future__ import annotations

import functools

import numpy as np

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
    return rob.random_configuration(rng)
