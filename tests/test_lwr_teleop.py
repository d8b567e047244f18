"""The interactive LWR scenario driven through the simulation interface (no server): following, avoiding, and
rejecting bad input without changing anything."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tb_core import scenarios
from tb_core.lwr_teleop import LWRTeleopSimulation


@pytest.fixture
def sim() -> LWRTeleopSimulation:
    s = scenarios.load("lwr-teleop")
    assert isinstance(s, LWRTeleopSimulation)
    return s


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
    for ob in sim.obstacles():
        sim.remove_obstacle(ob["id"])
    mid = _forearm_middle(sim)
    oid = sim.add_obstacle(mid + np.array([0.0, 0.0, 0.2]), 0.03)
    sim.run(200)
    for height in (0.15, 0.12, 0.10):  # capsule radius 0.06 + sphere 0.03: 0.01 m of clearance at the end
        sim.move_obstacle(oid, mid + np.array([0.0, 0.0, height]), None)
        sim.run(700)
    d = sim.trace.column("d_minimal")
    assert np.nanmin(d) > 0.0
    assert sim.status().distances["d_minimal"] > 0.02


def test_set_based_manipulability_bound_holds(sim: LWRTeleopSimulation) -> None:
    """With the set-based controller and w >= w_min at high priority, a target at the edge of the workspace
    (which would stretch the arm straight) leaves w no more than one step's change below the bound."""
    sim.set_params({"controller": "set-based", "w_min": 0.03})
    for ob in sim.obstacles():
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
    before = (sim.q.copy(), sim.position.desired.copy(), sim.obstacles(), sim.params())
    bad = [
        lambda: sim.set_target([math.nan, 0.0, 0.3]),
        lambda: sim.set_target([0.1, 0.2]),
        lambda: sim.set_target([3.0, 0.0, 0.0]),
        lambda: sim.set_target([0.1, 0.2, 0.3], direction=[0.0, 0.0, 0.0]),
        lambda: sim.move_obstacle("99", [0.0, 0.0, 0.0]),
        lambda: sim.move_obstacle("0", [0.0, math.inf, 0.0]),
        lambda: sim.add_obstacle([0.0, 0.0, 0.0], -1.0),
        lambda: sim.set_params({"Kp": "fast"}),
        lambda: sim.set_params({"gain": 1.0}),
        lambda: sim.set_params({"eps1": 0.2}),
        lambda: sim.set_params({"solver": "magic"}),
        lambda: sim.configure_tasks(order=["position"]),
    ]
    for call in bad:
        with pytest.raises(ValueError):
            call()
    q, target, obstacles, params = before
    np.testing.assert_array_equal(sim.q, q)
    np.testing.assert_array_equal(sim.position.desired, target)
    assert sim.obstacles() == obstacles and sim.params() == params


def test_fixed_control_points_option(sim: LWRTeleopSimulation) -> None:
    """The TPM paper's eight fixed control points can replace the witness points and still keep a clear arm."""
    s = scenarios.load("lwr-teleop", ["control_points=fixed"])
    s.run(2000)
    assert np.nanmin(s.trace.column("d_minimal")) > 0.0
