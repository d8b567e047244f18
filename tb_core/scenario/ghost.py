"""A ghost controller (issue 24, item 2): a second simulation of the live scenario with overrides (the other
controller, another solver, other gains, a task removed) that runs beside the robot from the robot's state, on the
robot's targets and obstacles, at the robot's dt, and says how far apart the two are.

The ghost follows the robot's scene, not its own file's: it starts from the robot's state (q, qdot) and clock, and
before each of its steps it takes the robot's obstacles as the robot's step saw them (positions, radii, estimated
velocities: `Obstacles.copy_from`); a target the robot is given it is given too (`set_target`), and a schedule
(setpoints, an ellipse) it runs on the robot's clock. What it does not follow is a live edit of the robot's stack or
parameters: its configuration is the scenario's with its overrides.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from tb_core.scenario import files as scenarios
from tb_core.scenario.schema import ScenarioConfig, parse
from tb_core.scenario.simulation import Simulation
from tb_core.scenario.trace import Trace

log = logging.getLogger(__name__)

# top-level keys a ghost takes from the robot, whatever its overrides say: overriding them would compare nothing
FOLLOWED_KEYS = {
    "robot": "the ghost is a copy of the robot",
    "dt": "the ghost steps at the robot's dt",
    "initial": "the ghost starts from the robot's state",
    "initial_velocity": "the ghost starts from the robot's state",
    "obstacles": "the ghost sees the robot's obstacles",
}
MAX_OVERRIDES = 32
TRACE_ROWS = 1000  # the ghost's own trace is not served: a bounded buffer for its steps' rows


@dataclass(frozen=True)
class GhostStatus:
    """What a viewer shows of the ghost after a step, against the robot's state at the same step."""

    overrides: dict[str, Any]
    controller: str
    q: np.ndarray
    q_pin: np.ndarray  # pinocchio's configuration, for drawing the ghost robot
    ee_position: np.ndarray
    d_minimal: float  # NaN where the ghost's controller has no avoidance
    manipulability: float  # NaN where the scenario monitors none
    ee_gap: float  # |p_ee,ghost - p_ee,robot| [m]
    joint_gap: float  # |q_ghost - q_robot| [rad]
    # its critical pair, as the robot's (`Status.witness`): the critical point and the nearest obstacle point, world;
    # None where its controller has no avoidance or the scene no obstacle
    witness: np.ndarray | None = None
    witness_obstacle: np.ndarray | None = None
    fault: str | None = None  # the ghost's step failed: it holds its safe command (the robot is not affected)


def override_items(overrides: Mapping[str, Any]) -> list[str]:
    """`{"key": value}` as the `key=value` items of `tb-demo run --set` (a list or table as JSON)."""
    if len(overrides) > MAX_OVERRIDES:
        raise ValueError(f"overrides: at most {MAX_OVERRIDES}, got {len(overrides)}")
    items = []
    for key, value in overrides.items():
        head = key.split(".")[0]
        if head in FOLLOWED_KEYS:
            raise ValueError(f"{key}: cannot be overridden in a ghost ({FOLLOWED_KEYS[head]})")
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, list | dict) or value is None:
            text = json.dumps(value)
        else:
            text = str(value)
        items.append(f"{key}={text}")
    return items


def ghost_config(scenario: str, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The scenario's whole configuration with `overrides`, validated by the scenario schema: a ValueError names an
    unknown key, a bad value or a key the ghost must take from the robot (FOLLOWED_KEYS). The overrides apply to the
    configuration with every default written out, so that a key the file leaves at its default (a task's `enabled`,
    a controller's `distances`) can be overridden too."""
    written = scenarios.load_config(scenario)
    whole = parse(ScenarioConfig, written, f"scenario {scenario!r}").model_dump()
    config = scenarios.apply_overrides(whole, override_items(overrides))
    parse(ScenarioConfig, config, f"ghost of {scenario!r}")
    return config


class Ghost:
    """The second simulation and what it follows of the robot's."""

    def __init__(self, robot: Simulation, overrides: Mapping[str, Any]) -> None:
        """A ghost of `robot`'s scenario with `overrides`, started where the robot is now. ValueError (naming the
        field) for overrides the schema refuses; the robot is not touched."""
        self.overrides = dict(overrides)
        sim = scenarios.build(ghost_config(robot.name, overrides))
        if sim.dt != robot.dt or sim.q.shape != robot.q.shape:  # guarded by FOLLOWED_KEYS; a changed file is not
            raise ValueError(f"the ghost of {robot.name} does not match the robot (dt {sim.dt}, state {sim.q.shape})")
        sim.obstacle_motions = [None] * len(sim.obstacle_motions)  # the robot's obstacles, moved, are copied in
        sim.trace = Trace(sim.columns, capacity=TRACE_ROWS, max_rows=TRACE_ROWS)
        self.sim = sim
        self.fault: str | None = None
        self.restart(robot)

    def restart(self, robot: Simulation) -> None:
        """Start again from the robot's state, clock, target and obstacles (turned on, and after a reset)."""
        sim = self.sim
        sim.reset()  # its controllers' memory afresh; a setpoint schedule replays up to the robot's step on its first
        sim.q, sim.v, sim.qddot = robot.q, robot.v, robot.qddot
        sim.k = robot.k
        sim.obstacles.copy_from(robot.obstacles)
        status = robot.status()
        if robot.controls.target:  # else the schedule moves the target, on the robot's clock
            self.set_target(status.target_position, status.target_heading, status.pointing_direction)
        self.fault = None

    def set_target(self, position: Any, heading: float | None = None, direction: Any | None = None) -> None:
        """The target the robot was just given (which the robot accepted); a ghost whose stack cannot take it (its
        position task removed) goes on without."""
        try:
            self.sim.set_target(position, heading, direction)
        except ValueError as exc:
            log.debug("the ghost keeps its target: %s", exc)

    def step(self, robot: Simulation) -> None:
        """One step after the robot's, on the obstacles the robot's step saw; a failing step holds the ghost's safe
        command (the robot is not affected). Its clock stays the robot's."""
        sim = self.sim
        sim.obstacles.copy_from(robot.obstacles)
        try:
            sim.step()
        except Exception as exc:
            self.fault = f"{type(exc).__name__}: {exc}"
            try:
                sim.safe_command()
            except Exception as held:
                self.fault = f"{self.fault}; its safe command failed too: {held}"
        else:
            self.fault = None
        sim.k = robot.k

    def status(self, robot_q: np.ndarray, robot_ee: np.ndarray) -> GhostStatus:
        """The ghost now, and its gaps to the robot's joints `robot_q` and EE position `robot_ee`."""
        sim = self.sim
        q_pin = np.array(sim.q_pin(), dtype=float)
        sim.robot.update(q_pin)
        ee = sim.robot.frame(sim.controller.ee_frame_id).position.copy()
        report = sim.last
        d_minimal = manipulability = math.nan
        witness = witness_obstacle = None
        if report is not None:
            manipulability = float(report.manipulability)
            prox = report.proximity
            if prox is not None:
                d_minimal = float(prox.d_minimal)
                if prox.critical >= 0 and prox.witness is not None and prox.witness_obstacle is not None:
                    witness, witness_obstacle = prox.witness.copy(), prox.witness_obstacle.copy()
        q = sim.q.copy()
        return GhostStatus(
            overrides=self.overrides,
            controller=sim.controller_name,
            q=q,
            q_pin=q_pin,
            ee_position=ee,
            d_minimal=d_minimal,
            manipulability=manipulability,
            ee_gap=float(np.linalg.norm(ee - robot_ee)),
            joint_gap=float(np.linalg.norm(q - robot_q)),
            witness=witness,
            witness_obstacle=witness_obstacle,
            fault=self.fault,
        )
