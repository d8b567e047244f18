"""More than one distance (issue 21, item 2): the controllers' `distances` k, the nearest pairs each acting as its own
relaxed row (TPM paper, eq. 29) or set-based distance task (set-based paper, section III).

k = 1 is the TPM paper's single critical distance (eq. 22): the papers' scenarios and lwr-teleop keep their recorded
traces (tests/core/test_reference_traces.py), and the compiled step equals the phase-by-phase reference with k = 3
(tests/core/test_compiled_stack.py).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest

from tb_core.collision.capsule_proximity import WitnessProximity
from tb_core.collision.repulsion import magnitude_kernel
from tb_core.collision.shape_proximity import REST_FRACTION, acted_distances, rest_thresholds
from tb_core.scenario import files as scenarios
from tb_core.scenario import schema as cfg
from tb_core.scenario.simulation import Simulation
from tb_core.solvers.tpm import tpm

# lwr-teleop's sphere 0 until issue 21 moved it: 0.022 m from link5 and 0.076 m from link7 at the initial posture, so
# that two pairs are below eps2 at rest
SPHERE_0_BEFORE = [0.1, 0.5, 0.1]


def _tpm_over_a_posture(k: int) -> Simulation:
    """lwr-teleop's TPM controller reduced to [avoidance, posture] in that order, no saturation, acting on k pairs,
    its sphere 0 at SPHERE_0_BEFORE."""
    config = scenarios.load_config("lwr-teleop")
    config["obstacles"][0]["position"] = SPHERE_0_BEFORE
    controller = config["controllers"]["tpm-paper"]
    avoidance = next(e for e in controller["stack"] if e["kind"] == "avoidance")
    posture = {"name": "posture", "kind": "posture", "target": config["initial"], "gains": {"kp": 5.0, "kd": 4.0}}
    controller |= {"policy": "fixed", "saturation": None, "distances": k, "stack": [avoidance, posture]}
    config["controllers"] = {"tpm-paper": controller}
    config["controller"] = "tpm-paper"
    return scenarios.build(config)


def test_the_k_rows_equal_a_hand_assembled_relaxed_task() -> None:
    """Two computations equal, on one state of lwr-teleop (sphere 0 at SPHERE_0_BEFORE, moving joints):
    the compiled step's avoidance level is one row n_i^T J_i per pair below eps2 (J_i the linear Jacobian of the
    pair's witness point by pinocchio, n_i its normal), each with its own reference r(d_i) - n_i^T Jdot_i v (eqs. 23,
    29, 12), and its command is the TPM of [those rows; the posture] (eqs. 7-15) with the null-space damping."""
    sim = _tpm_over_a_posture(3)
    controller, robot = sim.controller, sim.robot
    q = sim.q_pin() + np.array([0.02, -0.03, 0.01, 0.04, -0.02, 0.03, 0.01])
    v = np.array([0.1, -0.2, 0.15, 0.05, -0.1, 0.2, 0.3])
    report = controller.step(q, v, sim.dt)
    entry = controller.avoidance.entry  # type: ignore[union-attr]
    active = [p for p in report.proximity.pairs if p.distance < entry.eps2]  # type: ignore[union-attr]
    assert len(active) >= 2, f"the state should hold two pairs below eps2, got {report.proximity.pairs}"
    rows, rates = [], []
    for pair in active:
        _, J_point, jdot_v = robot.point(pair.frame_id, pair.offset_local)
        n = pair.normal
        rows.append(n @ J_point)
        rep = entry.body_repulsion
        rates.append(magnitude_kernel(pair.distance, rep.r_max, rep.rho, rep.gamma, entry.eps2) - n @ jdot_v)
    ev = report.evaluations["avoidance"]
    assert ev is not None
    np.testing.assert_allclose(ev.jacobian[: len(active)], np.array(rows), rtol=0, atol=1e-12)
    posture = controller.by_name["posture"].task
    posture_ev = posture.evaluate(robot)
    expected = tpm(
        [np.array(rows), posture_ev.jacobian],
        [np.array(rates), posture.acceleration_reference(posture_ev, v)],
        null_space_term=-controller.config.null_space_damping * v,
        eps=controller.config.tpm.eps,
        lambda_max=controller.config.tpm.lambda_max,
    )
    np.testing.assert_allclose(report.command, expected, rtol=0, atol=1e-9)
    # the same state with the paper's single distance: one row, another command
    single = _tpm_over_a_posture(1).controller.step(q, v, sim.dt)
    assert np.abs(single.command - report.command).max() > 1e-3


@pytest.mark.parametrize("bad", [0, -1, 2.5, "x", 10**9, True, None, "3"])
def test_bad_distances_are_refused_naming_the_value_and_change_nothing(bad: Any) -> None:
    """A live edit of `distances` to anything but an integer in [1, 16] is a ValueError naming the key and the value;
    the controller is the one it was (its parameter, its stack's rows) and the loop steps on."""
    sim = scenarios.load("lwr-teleop")
    sim.step()
    before, k = sim.params(), sim.controller.config.distances
    stepper = sim.controller.stepper
    with pytest.raises(ValueError, match=rf"distances: .*got {bad!r}" if bad is not None else "distances"):
        sim.set_params({"distances": bad})
    assert sim.params() == before
    assert sim.controller.stepper is stepper
    assert sim.controller.config.distances == k
    sim.step()
    assert sim.last is not None and sim.last.proximity is not None and 1 <= len(sim.last.proximity.pairs) <= k


def test_a_live_edit_of_distances_acts_on_the_next_step() -> None:
    """`set_params({"distances": 3})` (the path `PUT /api/params` takes) on lwr-teleop: the next step's set-based
    controller holds one distance task per pair (two pairs below eps2 at rest with sphere 0 at SPHERE_0_BEFORE), the
    state's parameters say 3."""
    sim = scenarios.load("lwr-teleop")
    sim.move_obstacle(sim.obstacle_list()[0]["id"], SPHERE_0_BEFORE)
    sim.set_params({"controller": "set-based", "distances": 3})
    assert sim.params()["distances"] == 3
    sim.step()
    pairs = sim.last.proximity.pairs  # type: ignore[union-attr]
    assert len(pairs) >= 2 and len({p.key for p in pairs}) == len(pairs)
    assert [p.distance for p in pairs] == sorted(p.distance for p in pairs)
    names = [sb.name for sb in sim.controller.avoidance.set_based_tasks()]  # type: ignore[union-attr]
    assert names == ["avoidance", "avoidance#2", "avoidance#3"]


def test_more_than_one_distance_needs_witness_points_and_the_relaxed_row() -> None:
    """`distances` > 1 with fixed control points (the TPM paper's eight) or the 3-D avoidance (eq. 28) is refused at
    load, naming the value and the entry."""
    ellipse = scenarios.load_config("lwr-ellipse")["controllers"]["tpm-paper"]
    with pytest.raises(ValueError, match="distances 3 needs witness control points; 'avoidance'"):
        cfg.parse(cfg.ControllerConfig, ellipse | {"distances": 3})
    teleop = copy.deepcopy(scenarios.load_config("lwr-teleop")["controllers"]["tpm-paper"])
    next(e for e in teleop["stack"] if e["kind"] == "avoidance")["form"] = "3d"
    with pytest.raises(ValueError, match="distances 2 needs the relaxed avoidance"):
        cfg.parse(cfg.ControllerConfig, teleop | {"distances": 2})


@pytest.mark.parametrize("k", [1, 3])
def test_a_self_pair_inside_eps2_at_rest_leaves_the_tpm_stack_free_with_its_own_thresholds(k: int) -> None:
    """The Panda at rest (hand and link5 0.067 m apart, inside eps2 = 0.15): with one distance (the paper's rule) as
    with three, each self pair within eps2 at rest has thresholds of its own (it enters at 0.9 of its rest distance),
    so the stack at rest is the EE's task alone; the state reports the critical pair's own distance and, beside it,
    the one the controller acts on."""
    sim = scenarios.load("panda-teleop")
    sim.set_params({"controller": "tpm-paper", "distances": k})
    for _ in range(50):
        sim.step()
    assert "avoidance" not in sim.last.order  # type: ignore[union-attr]
    pairs = sim.status().pairs
    assert pairs is not None
    assert pairs[0, 0] == pytest.approx(sim.status().d_minimal)
    assert pairs[0, 1] >= 0.15, "the critical pair is read beyond eps2"
    assert pairs[0, 1] >= pairs[0, 0], "a self pair near at rest is read farther than it is"


def test_a_self_pair_near_at_rest_keeps_eps1_in_metres_and_enters_at_its_own_band() -> None:
    """`rest_thresholds`: a pair beyond eps2 / 0.9 at rest is read as its distance (slope 1); a nearer one enters
    the stack (acted eps2) at 0.9 of its rest distance and goes on top (acted eps1) at eps1 itself when it rests
    beyond eps1 / 0.9, else at 0.9 of where it enters; between them the map is affine and increasing."""
    eps1, eps2 = 0.05, 0.15
    at_rest = np.array([0.30, 0.1667, 0.12, 0.0668, 0.0519])
    slope, floor = rest_thresholds(at_rest, eps1, eps2)
    acted = acted_distances(at_rest, slope, floor, eps1)
    np.testing.assert_array_equal(slope[:2], 1.0)
    np.testing.assert_array_equal(acted[:2], at_rest[:2])  # bit for bit: the paper's reading of a distance
    enter = REST_FRACTION * at_rest[2:]
    np.testing.assert_allclose(acted_distances(enter, slope[2:], floor[2:], eps1), eps2, rtol=1e-12)
    np.testing.assert_array_equal(floor[2:4], eps1)  # room below the band: eps1 where it is, in metres
    np.testing.assert_allclose(acted_distances(floor[2:], slope[2:], floor[2:], eps1), eps1, rtol=1e-12)
    assert floor[4] == pytest.approx(REST_FRACTION * enter[2]) and floor[4] < eps1  # rests nearer than eps1 / 0.9
    assert np.all(slope[2:] > 1.0) and np.all(acted[2:] > eps2)  # at rest above eps2: out of the stack


def _two_spheres(k: int) -> tuple[float, float]:
    """lwr-teleop's TPM controller on k pairs, its own spheres kept (sphere 0 put where the scenario had it until issue
    21, 2 cm from link5 at reset), the target and the pointing axis where the EE's are: settled 1.5 s (sphere 0 is
    then the nearest, at about eps1); a 3 cm sphere then
    driven at 0.1 m/s, a move every 10 ms as a drag sends them, from 0.35 m along -x onto the elbow (joint4's origin
    at rest) and held 1 s. The smallest distance of sphere 0 and of the driven sphere to the moving links' capsules
    over the drive, by a measure of its own (every capsule against every sphere, not the controller's choice)."""
    sim = scenarios.load("lwr-teleop")
    sim.set_params({"controller": "tpm-paper", "distances": k})
    sim.move_obstacle(sim.obstacle_list()[0]["id"], SPHERE_0_BEFORE)
    robot = sim.robot
    robot.update(sim.q_pin())
    elbow = robot.data.oMi[robot.model.getJointId("joint4")].translation.copy()
    pointing = sim.controller.by_name["pointing"].task
    sim.set_target(robot.frame(sim.controller.ee_frame_id).position, direction=pointing.axis(robot))  # type: ignore[attr-defined]
    for _ in range(1500):
        sim.step()
    ruler = WitnessProximity(robot, sim.controller.ee_frame_id)
    direction, start, speed, every = np.array([-1.0, 0.0, 0.0]), 0.35, 0.1, round(0.01 / sim.dt)
    oid = sim.add_obstacle(elbow + start * direction, 0.03)
    column = [ob["id"] for ob in sim.obstacle_list()].index(oid)
    duration = start / speed
    held = driven = np.inf
    for step in range(round((duration + 1.0) / sim.dt)):
        if step % every == 0:
            s = min((step // every + 1) * 0.01 / duration, 1.0)
            sim.move_obstacle(oid, elbow + (1.0 - s) * start * direction, None)
        sim.step()
        ruler._sync(sim.obstacles)
        D = ruler.field.compute(robot).distance[:-1]  # the links' rows (the EE point's is last)
        held, driven = min(held, float(D[:, 0].min())), min(driven, float(D[:, column].min()))
    return held, driven


@pytest.mark.slow
def test_a_second_pair_closing_in_is_seen_before_it_is_the_nearest() -> None:
    """A bound kept where the single distance does not: while sphere 0 stays the nearest (at about eps1 from link5),
    a second sphere driven onto the elbow (`_two_spheres`) is invisible to the TPM paper's single critical distance
    until it is the nearest, and the arm, pushed off one sphere at a time, lets both come below eps1 - 5 mm; with
    k = 3 each is its own relaxed row and both stay at or above eps1 - 5 mm (measured: k = 1 0.027 m and 0.027 m,
    k = 3 0.049 m and 0.076 m)."""
    bound = 0.05 - 0.005
    single, rows = _two_spheres(1), _two_spheres(3)
    assert min(rows) >= bound, f"k = 3: sphere 0 at {rows[0]:.4f} m, the driven one at {rows[1]:.4f} m"
    assert max(single) < bound, f"k = 1: sphere 0 at {single[0]:.4f} m, the driven one at {single[1]:.4f} m"
