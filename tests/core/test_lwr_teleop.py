"""The interactive LWR scenario driven through the simulation interface (no server): following, avoiding, and
rejecting bad input without changing anything."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tb_core.scenario import files as scenarios
from tb_core.scenario.simulation import Simulation as LWRTeleopSimulation


@pytest.fixture
def sim() -> LWRTeleopSimulation:
    return scenarios.load("lwr-teleop")


def _forearm_middle(sim: LWRTeleopSimulation) -> np.ndarray:
    r = sim.robot
    r.update(sim.q)
    return 0.5 * (r.data.oMf[r.frame_id("dh4")].translation + r.data.oMf[r.frame_id("dh5")].translation)


@pytest.mark.parametrize("controller", ["tpm-paper", "set-based"])
def test_follows_a_moved_target(sim: LWRTeleopSimulation, controller: str) -> None:
    """A reachable target away from the obstacles is reached to a millimetre within 3 s by both controllers."""
    sim.set_params({"controller": controller})
    target = np.array([0.3, 0.4, 0.3])
    sim.set_target(target)
    sim.run(3000)
    assert np.linalg.norm(sim.status().ee_position - target) < 1e-3


@pytest.mark.parametrize("controller", ["tpm-paper", "set-based"])
def test_link_moves_away_from_an_obstacle_brought_close(sim: LWRTeleopSimulation, controller: str) -> None:
    """A sphere pushed toward the forearm (python-fcl capsule distance) never touches it: the avoidance task
    (relaxed eq. 29, or the set-based distance bound eps1) keeps the link clear and moves it back out: the 0.01 m
    left by the last push at least doubles within 0.7 s."""
    sim.set_params({"controller": controller})
    for ob in sim.obstacle_list():
        sim.remove_obstacle(ob["id"])
    mid = _forearm_middle(sim)
    oid = sim.add_obstacle(mid + np.array([0.0, 0.0, 0.2]), 0.03)
    sim.run(200)
    for height in (0.15, 0.12, 0.10):  # capsule radius 0.06 + sphere 0.03: 0.01 m of clearance at the end
        sim.move_obstacle(oid, mid + np.array([0.0, 0.0, height]), None)
        sim.run(700)
    d = sim.trace.column("d_minimal")
    assert np.nanmin(d) > 0.0
    assert sim.status().d_minimal > 0.02


def test_set_based_manipulability_bound_holds(sim: LWRTeleopSimulation) -> None:
    """With the set-based controller and w >= w_min at high priority, a target at the edge of the workspace
    (which would stretch the arm straight) leaves w no more than one step's change below the bound."""
    sim.set_params({"controller": "set-based", "manipulability.lower": 0.03})
    for ob in sim.obstacle_list():
        sim.remove_obstacle(ob["id"])
    sim.configure_tasks(order=["manipulability", "avoidance", "position", "pointing"])
    sim.set_target([0.0, 0.85, 0.0])
    sim.run(4000)
    w = sim.trace.column("manipulability")
    assert np.all(np.isfinite(w))
    dw = np.abs(np.diff(w)).max()
    assert w.min() >= 0.03 - dw - 1e-9
    assert np.any(sim.trace.column("mode") > 0)


def test_bad_input_is_rejected_and_changes_nothing(sim: LWRTeleopSimulation) -> None:
    """NaN targets, wrong lengths, unknown obstacles and parameters, eps1 >= eps2: a ValueError naming the bad
    value, and the state, target, obstacles and parameters as they were."""
    sim.run(10)
    before = (sim.q.copy(), sim.status().target_position, sim.obstacle_list(), sim.params(), sim.tasks())
    bad = [
        lambda: sim.set_target([math.nan, 0.0, 0.3]),
        lambda: sim.set_target([0.1, 0.2]),
        lambda: sim.set_target([3.0, 0.0, 0.0]),
        lambda: sim.set_target([0.1, 0.2, 0.3], direction=[0.0, 0.0, 0.0]),
        lambda: sim.move_obstacle("99", [0.0, 0.0, 0.0]),
        lambda: sim.move_obstacle("0", [0.0, math.inf, 0.0]),
        lambda: sim.add_obstacle([0.0, 0.0, 0.0], -1.0),
        lambda: sim.set_params({"position.gains.kp": "fast"}),
        lambda: sim.set_params({"gain": 1.0}),
        lambda: sim.set_params({"avoidance.eps1": 0.2}),
        lambda: sim.set_params({"solver": "magic"}),
        lambda: sim.set_params({"controller": "set-based", "level": "acceleration"}),
        lambda: sim.configure_tasks(order=["position"]),
        lambda: sim.set_tasks([]),
        lambda: sim.set_tasks([*sim.tasks(), sim.tasks()[0]]),
        lambda: sim.set_tasks([{"name": "x", "kind": "teleport"}]),
        lambda: sim.set_tasks([{"name": "w", "kind": "manipulability", "frame": "dh7", "lower": 0.01}]),
        lambda: sim.set_tasks([{"name": "p", "kind": "position", "frame": "no_frame", "target": [0, 0, 0]}]),
    ]
    for call in bad:
        with pytest.raises(ValueError):
            call()
    q, target, obstacles, params, tasks = before
    np.testing.assert_array_equal(sim.q, q)
    np.testing.assert_array_equal(sim.status().target_position, target)
    assert sim.obstacle_list() == obstacles and sim.params() == params and sim.tasks() == tasks


def test_fixed_control_points_option(sim: LWRTeleopSimulation) -> None:
    """The TPM paper's eight fixed control points can replace the witness points and still keep a clear arm, with a
    sphere 2 cm from link5 at the start (where lwr-teleop had its sphere 0 until issue 21)."""
    config = scenarios.load_config("lwr-teleop")
    fixed = scenarios.load_config("lwr-ellipse")["controllers"]["tpm-paper"]["stack"][2]["control_points"]
    config["controllers"]["tpm-paper"]["stack"][2]["control_points"] = fixed
    config["controllers"]["tpm-paper"]["distances"] = 1  # (fixed points give one distance, TPM paper eq. 22)
    s = scenarios.build(config)
    s.move_obstacle(s.obstacle_list()[0]["id"], (0.1, 0.5, 0.1))
    s.run(2000)
    assert np.isfinite(s.trace.column("d_minimal")).any(), "the sphere should come within eps2 of a control point"
    assert np.nanmin(s.trace.column("d_minimal")) > 0.0


def test_stack_edits_take_effect_on_the_next_step(sim: LWRTeleopSimulation) -> None:
    """A stack read with tasks(), edited (a task removed, one added, a role switched, gains changed, reordered) and
    written back with set_tasks() is the stack of the next step, and the report lists it in that order."""
    stack = sim.tasks()
    assert [e["name"] for e in stack] == ["position", "pointing", "avoidance"]
    assert {"name", "kind", "role", "gains"} <= set(stack[0])
    sim.set_params({"level": "velocity"})
    stack = sim.tasks()
    pointing = next(e for e in stack if e["name"] == "pointing") | {"role": "set-based"}
    position = stack[0] | {"gains": {"kp": 40.0, "kd": 20.0, "k": 8.0}}
    limits = {"name": "limits", "kind": "joint_limits", "margin": 0.1}
    sim.set_tasks([limits, position, pointing])
    sim.step()
    assert [t["name"] for t in sim.tasks()] == ["limits", "position", "pointing"]
    status = sim.status()
    assert [t.name for t in status.tasks] == ["limits", "position", "pointing"]
    assert [t.role for t in status.tasks] == ["set-based", "equality", "set-based"]
    assert sim.params()["position.gains.k"] == 8.0
    assert "avoidance" not in status.order
    # the joint limits hold: no joint further past its limit than it takes to brake from the fastest speed reached
    # at the saturation stage's acceleration (the set-based task freezes at the bound, the stage cannot stop dead)
    sim.set_target([0.0, 0.0, 0.85])
    sim.run(1500)
    q = sim.trace.data[:, 1:8]
    lower, upper = sim.robot.model.lowerPositionLimit + 0.1, sim.robot.model.upperPositionLimit - 0.1
    speed = np.abs(np.diff(q, axis=0)).max() / sim.dt
    brake = speed**2 / (2 * sim.controller.saturation.acceleration.min()) + speed * sim.dt
    assert np.all(q >= lower - brake) and np.all(q <= upper + brake)


@pytest.mark.parametrize("scenario", ["lwr-teleop", "usm-teleop"])
def test_every_supported_kind_can_be_added_and_removed(scenario: str) -> None:
    """At the velocity level every task kind the robot supports is added with defaults from the current pose (one
    avoidance task at most), enters the next steps without a fault, can switch role where its kind allows, and
    removing the added tasks gives back the original stack."""
    sim = scenarios.load(scenario)
    if scenario == "lwr-teleop":
        sim.set_params({"controller": "set-based"})
    original = sim.tasks()
    added = []
    for kind in sim.task_kinds():
        if kind == "avoidance":
            with pytest.raises(ValueError, match="one avoidance task"):
                sim.add_task(kind)
            continue
        added.append(sim.add_task(kind))
    for _ in range(50):
        sim.step()  # a fault would raise here
        assert np.all(np.isfinite(sim.v))
    assert [t.name for t in sim.status().tasks][-len(added) :] == added
    with pytest.raises(ValueError, match="role 'inequality' is not one of"):
        sim.set_task_role(added[-1], "inequality")  # joint limits are set-based only
    for name in added:
        sim.remove_task(name)
    assert sim.tasks() == original
