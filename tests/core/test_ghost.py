"""The ghost controller (tb_core/scenario/ghost.py): a second simulation that starts from the robot's state and
follows its targets and obstacles; with the robot's own configuration it stays on the robot, with another
controller it leaves it, and overrides the schema refuses are refused naming the field, the robot untouched."""

from __future__ import annotations

import numpy as np
import pytest

from tb_core.scenario import files as scenarios
from tb_core.scenario.ghost import Ghost
from tb_core.scenario.simulation import Simulation


def _run(robot: Simulation, ghost: Ghost, n: int) -> None:
    for _ in range(n):
        robot.step()
        ghost.step(robot)


def _driven(scenario: str = "lwr-teleop") -> tuple[Simulation, np.ndarray]:
    """The scenario 200 steps in, and a target 18 cm off the one it has."""
    robot = scenarios.load(scenario)
    robot.run(200)
    return robot, robot.status().target_position + np.array([0.0, -0.15, 0.1])


def _drive(robot: Simulation, ghost: Ghost, target: np.ndarray) -> None:
    robot.set_target(target)
    ghost.set_target(target)
    oid = robot.obstacle_list()[0]["id"]
    start = np.asarray(robot.obstacle_list()[0]["position"])
    for i in range(300):  # a dragged sphere: 30 moves 10 ms apart, so that it has a velocity too
        if i % 10 == 0:
            robot.move_obstacle(oid, start - np.array([0.0, 0.002 * i, 0.0]))
        robot.step()
        ghost.step(robot)


@pytest.mark.parametrize("scenario", ["lwr-teleop", "panda-teleop"])
def test_the_robots_own_configuration_stays_on_the_robot(scenario: str) -> None:
    """A ghost with no overrides (of the LWR, and of a URDF arm), started 200 steps into a run, takes the same
    target and a dragged obstacle: after 300 more steps its joints equal the robot's to 1e-12 rad and its EE to
    1e-12 m, and its critical distance and critical pair (both witness points) are the robot's."""
    robot, target = _driven(scenario)
    ghost = Ghost(robot, {})
    np.testing.assert_array_equal(ghost.sim.q, robot.q)
    _drive(robot, ghost, target)
    status = robot.status()
    g = ghost.status(status.q, status.ee_position)
    assert g.joint_gap < 1e-12 and g.ee_gap < 1e-12, (g.joint_gap, g.ee_gap)
    assert g.d_minimal == pytest.approx(status.d_minimal, abs=1e-12)
    assert status.witness is not None and status.witness_obstacle is not None
    np.testing.assert_allclose(g.witness, status.witness, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g.witness_obstacle, status.witness_obstacle, rtol=0, atol=1e-12)
    assert np.linalg.norm(robot.v) > 1e-3  # the robot did move: the test compares motions, not two arms at rest


def test_another_controller_leaves_the_robot() -> None:
    """The set-based controller as the ghost of the TPM-paper robot, on the same target move, is more than 1 mm
    from it after 300 steps, the gaps it reports are the norms of the differences, and its critical pair is its own:
    more than 1 mm from the robot's, the pair its own simulation measures (to 1e-12 m), its witness points as far
    apart as its critical distance (to 1e-9 m)."""
    robot, target = _driven()
    # the sphere 12 cm below the target, so that the nearest pair is on the links the two controllers move apart
    robot.move_obstacle(robot.obstacle_list()[0]["id"], target - np.array([0.0, 0.0, 0.12]))
    ghost = Ghost(robot, {"controller": "set-based"})
    _drive(robot, ghost, target)
    status = robot.status()
    g = ghost.status(status.q, status.ee_position)
    assert g.controller == "set-based" and g.overrides == {"controller": "set-based"}
    assert g.ee_gap > 1e-3, g.ee_gap
    assert g.joint_gap == pytest.approx(float(np.linalg.norm(ghost.sim.q - robot.q)), abs=1e-15)
    assert g.ee_gap == pytest.approx(float(np.linalg.norm(g.ee_position - status.ee_position)), abs=1e-15)
    assert g.witness is not None and g.witness_obstacle is not None
    assert float(np.linalg.norm(g.witness - status.witness)) > 1e-3
    own = ghost.sim.status()
    np.testing.assert_allclose(g.witness, own.witness, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g.witness_obstacle, own.witness_obstacle, rtol=0, atol=1e-12)
    assert float(np.linalg.norm(g.witness_obstacle - g.witness)) == pytest.approx(g.d_minimal, abs=1e-9)


def test_a_key_the_file_leaves_at_its_default_can_be_overridden() -> None:
    """lwr-teleop's file writes no task's `enabled` (the page's preset "without pointing"): a ghost with it and with
    3 distances (the preset "3 distances") is built, its pointing task disabled and its avoidance on 3 distances,
    and the robot's configuration is as it was."""
    robot = scenarios.load("lwr-teleop")
    k = robot.controller.config.distances
    ghost = Ghost(robot, {"controllers.tpm-paper.stack.pointing.enabled": False, "controllers.tpm-paper.distances": 3})
    params, stack = ghost.sim.described()
    assert {e["name"]: e["enabled"] for e in stack}["pointing"] is False
    assert params["distances"] == 3
    params, stack = robot.described()
    assert {e["name"]: e["enabled"] for e in stack}["pointing"] is True
    assert params["distances"] == k != 3


@pytest.mark.parametrize(
    ("overrides", "named"),
    [
        ({"controllers.tpm-paper.no_such_key": 1}, "no_such_key"),
        ({"controller": "no-such-controller"}, "controller"),
        ({"controllers.tpm-paper.stack.position.gains.kp": -5}, "kp"),
        ({"controllers.tpm-paper.distances": 99}, "distances"),
        ({"dt": 0.002}, "dt"),
        ({"obstacles": []}, "obstacles"),
    ],
)
def test_a_refused_comparison_names_the_field_and_leaves_the_robot(overrides: dict, named: str) -> None:
    """Each bad override (unknown key, unknown controller, gain below its bound, too many distances, a key the ghost
    takes from the robot) is a ValueError naming its field, and the robot's state is as it was."""
    robot = scenarios.load("lwr-teleop")
    robot.run(20)
    q, k = robot.q.copy(), robot.k
    with pytest.raises(ValueError, match=named):
        Ghost(robot, overrides)
    np.testing.assert_array_equal(robot.q, q)
    assert robot.k == k


def test_a_schedule_runs_on_the_robots_clock() -> None:
    """usm-case2's setpoint schedule: a ghost with the robot's configuration started mid-run (after a setpoint)
    takes the setpoints already passed and stays on the robot to 1e-12 through the ones to come."""
    robot = scenarios.load("usm-case2")
    robot.run(int(0.6 * robot.n_steps))
    ghost = Ghost(robot, {})
    _run(robot, ghost, robot.n_steps - robot.k - 1)
    status = robot.status()
    g = ghost.status(status.q, status.ee_position)
    assert g.joint_gap < 1e-12 and g.ee_gap < 1e-12, (g.joint_gap, g.ee_gap)
