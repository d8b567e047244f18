"""Obstacles that move (issue 21): the velocity estimate, the controllers against a sphere dragged onto an arm at
rest, the hysteresis holding a frozen distance where it is, the saturation keeping the top level whole, and the
limits said in words."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from bench.avoidance import run_case, run_fold
from tb_core.collision.capsule_proximity import WitnessProximity
from tb_core.collision.link_shapes import collision_shapes
from tb_core.collision.obstacles import MAX_SPEED, STALE_AFTER, Obstacles
from tb_core.collision.shape_proximity import ShapeProximity
from tb_core.controller.saturation import command_bounds
from tb_core.robot.papers import load_lwr
from tb_core.scenario import files as scenarios
from tb_core.scenario.simulation import Simulation
from tb_core.solvers.set_based import EqualityLevel, SetBasedLevel, select_mode
from tb_core.tasks import JointPositionTask, SetBasedTask
from tb_core.tasks.collision import FEEDFORWARD_GAIN, feedforward_travel

DRAG_PERIOD = 0.01  # s between two moves of a dragged sphere, as a page sends them
SPHERE = 0.03  # m
# lwr-teleop's sphere 0 until issue 21 moved it: 0.022 m from link5 at the rest posture, the avoidance frozen at once
FROZEN_AT = (0.1, 0.5, 0.1)


def test_an_obstacle_velocity_is_its_moves_filtered_and_bounded() -> None:
    """Moves every 10 ms at 0.1 m/s give a velocity within 1 % of it; a move implying more than MAX_SPEED is a jump
    (velocity zero); a velocity not refreshed within STALE_AFTER is zero; removing an obstacle keeps the others'."""
    obstacles = Obstacles()
    a, b = obstacles.add([0.0, 0.0, 0.0], 0.05), obstacles.add([1.0, 0.0, 0.0], 0.05)
    for k in range(1, 30):
        obstacles.advance(k * DRAG_PERIOD)
        obstacles.move(a, [0.1 * k * DRAG_PERIOD, 0.0, 0.0])
    np.testing.assert_allclose(obstacles.velocities[0], [0.1, 0.0, 0.0], rtol=1e-2, atol=1e-12)
    np.testing.assert_array_equal(obstacles.velocities[1], 0.0)
    obstacles.advance(30 * DRAG_PERIOD)
    obstacles.move(b, [1.0 + 1.01 * MAX_SPEED * 30 * DRAG_PERIOD, 0.0, 0.0])  # since its creation: a jump
    np.testing.assert_array_equal(obstacles.velocities[1], 0.0)
    obstacles.remove(b)
    assert obstacles.velocities.shape == (1, 3) and obstacles.velocities[0, 0] > 0.09
    obstacles.advance(30 * DRAG_PERIOD + 1.01 * STALE_AFTER)
    np.testing.assert_array_equal(obstacles.velocities, 0.0)


def test_a_reset_simulation_tracks_a_drag_as_a_fresh_one_does() -> None:
    """After a run and a reset (the clock back at 0), a sphere dragged at 0.1 m/s has its velocity estimated as in
    a fresh simulation: the moves are stamped with the restarted clock, not the previous run's."""
    sim = scenarios.build(scenarios.load_config("lwr-teleop"))
    for _ in range(2000):
        sim.step()
    sim.reset()
    oid = sim.add_obstacle([1.0, 1.0, 1.0], SPHERE)
    for k in range(300):
        if k % 10 == 0:
            sim.move_obstacle(oid, [1.0 + 0.1 * k * sim.dt, 1.0, 1.0], None)
        sim.step()
    np.testing.assert_allclose(sim.obstacles.velocities[-1], [0.1, 0.0, 0.0], rtol=2e-2, atol=1e-9)


def _at_rest(name: str, controller: str) -> Simulation:
    """The arm at rest: the scenario without its obstacles, the controller chosen, settled, its target where the EE
    is."""
    sim = scenarios.build(scenarios.load_config(name))
    sim.set_params({"controller": controller})
    for ob in sim.obstacle_list():
        sim.remove_obstacle(ob["id"])
    for _ in range(300):
        sim.step()
    sim.set_target(sim.status().ee_position)
    for _ in range(200):
        sim.step()
    return sim


def _drag_sphere(sim: Simulation, point: np.ndarray, direction: np.ndarray, speed: float, start: float = 0.35) -> float:
    """A sphere dragged from `start` m along `direction` to `point`, a move every DRAG_PERIOD, held there 1 s; the
    smallest critical distance over the run (every link against the sphere and the self pairs, as measured)."""
    oid = sim.add_obstacle(point + start * direction, SPHERE)
    every = round(DRAG_PERIOD / sim.dt)
    duration = start / speed
    lowest = np.inf
    for k in range(round((duration + 1.0) / sim.dt)):
        if k % every == 0:
            s = min(k * sim.dt / duration, 1.0)
            sim.move_obstacle(oid, point + (1.0 - s) * start * direction, None)
        sim.step()
        proximity = sim.last.proximity
        if proximity is not None:
            lowest = min(lowest, proximity.d_minimal)
    return lowest


def _start_clear(sim: Simulation, point: np.ndarray, direction: np.ndarray, eps1: float) -> bool:
    """Whether the sphere's path starts clear of the arm: its first position farther than eps1 from every link (a
    start inside or at another link is no test of an approach)."""
    robot = sim.robot
    if robot.source is None:  # the LWR's capsules: no self pairs
        measure = WitnessProximity(robot, sim.controller.ee_frame_id)
    else:
        measure = ShapeProximity(
            collision_shapes(robot.source, robot), sim.controller.ee_frame_id, self_collision=False
        )
    oid = sim.add_obstacle(point + 0.35 * direction, SPHERE)
    d = measure.measure(robot, sim.obstacles, 0.0, 0.0, True).d_minimal
    sim.remove_obstacle(oid)
    return d > eps1


CORNERS = [np.array(c, dtype=float) / np.sqrt(3.0) for c in itertools.product((-1, 1), repeat=3)]


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["tpm-paper", "set-based"])
@pytest.mark.parametrize("name", ["lwr-teleop", "panda-teleop", "ur5-teleop"])
def test_a_sphere_dragged_onto_an_arm_at_rest_keeps_eps1(name: str, controller: str) -> None:
    """A 3 cm sphere dragged at 0.1 m/s from the eight corner directions onto the middle of the arm at rest (the
    joint frame halfway along the chain), ending where that point was and held 1 s: no run's critical distance goes
    below eps1 - 5 mm (so the sphere never enters a link), with either controller as shipped, on each arm. Runs
    whose start lies within eps1 of a link are left out, and at least half the directions must be run."""
    sim = _at_rest(name, controller)
    eps1 = sim.controller.avoidance.entry.eps1  # type: ignore[union-attr]
    joints = [f.parentJoint for f in sim.robot.model.frames]
    frame = next(i for i, f in enumerate(sim.robot.model.frames) if f.parentJoint == max(joints) // 2 + 1)
    point = sim.robot.placements[frame, 9:12].copy()
    lowest, ran = {}, 0
    for direction in CORNERS:
        run = _at_rest(name, controller)
        if not _start_clear(run, point, direction, eps1):
            continue
        ran += 1
        lowest[tuple(direction.round(2))] = _drag_sphere(run, point, direction, 0.1)
    assert ran >= len(CORNERS) // 2, f"only {ran} directions start clear of the arm"
    assert min(lowest.values()) >= eps1 - 0.005, f"{name}, {controller}: below eps1 - 5 mm: {lowest}"


def test_a_frozen_distance_is_held_where_it_is_without_an_excursion() -> None:
    """Set-based lwr-teleop after a reset with its sphere 0 where the scenario had it until issue 21 (FROZEN_AT,
    0.022 m from link5, inside eps1): with the avoidance frozen at eps1, a target put where the EE is keeps the EE
    within 5 mm of it for 12 s (the hysteresis band holds the distance where it froze instead of pulling the arm out
    to the band's edge), and the distance never goes below eps1 - 5 mm."""
    sim = scenarios.build(scenarios.load_config("lwr-teleop"))
    sim.set_params({"controller": "set-based"})
    sim.move_obstacle(sim.obstacle_list()[0]["id"], FROZEN_AT)
    for _ in range(1000):
        sim.step()
    assert "avoidance" in sim.status().frozen, "the repro needs the avoidance frozen"
    target = sim.status().ee_position.copy()
    sim.set_target(target)
    worst, lowest = 0.0, np.inf
    for k in range(12000):
        sim.step()
        if k % 10 == 0:
            status = sim.status()
            worst = max(worst, float(np.linalg.norm(status.ee_position - target)))
            lowest = min(lowest, status.d_minimal)
    assert worst < 5e-3
    assert lowest >= 0.05 - 5e-3


def test_a_sphere_faster_than_the_arm_can_retreat_is_said_in_words() -> None:
    """A sphere dragged at 1.8 m/s onto the LWR's forearm: the state says how fast it approaches and how fast the arm
    can retreat there by the time it is down to eps1 (within the joints' speed and acceleration limits), and says
    it in words once the first exceeds the second."""
    sim = _at_rest("lwr-teleop", "set-based")
    point = sim.robot.placements[sim.robot.frame_id("dh5"), 9:12].copy()
    direction = np.array([0.0, 0.0, 1.0])
    oid = sim.add_obstacle(point + 0.3 * direction, SPHERE)
    said = []
    for k in range(200):
        if k % 10 == 0:
            sim.move_obstacle(oid, point + max(0.3 - 1.8 * k * sim.dt, 0.0) * direction, None)
        sim.step()
        status = sim.status()
        if status.limits is not None:
            said.append((status.approach_speed, status.retreat_speed, status.limits))
    assert said, "a sphere at 1.8 m/s should outrun the arm"
    approach, retreat, words = said[0]
    assert approach > retreat > 0.0
    assert f"approaching at {approach:.2f} m/s" in words and f"at most {retreat:.2f} m/s" in words


def test_the_saturation_keeps_the_top_level_whole_when_it_fits() -> None:
    """A command beyond the joints' limits, given the top level's own command inside them: the result is inside
    the limits, on the segment from the top command to the command (as far toward the command as fits), so that
    the top level's rows J x are what they were for the top command (TPM stacks: J_1 x = J_1 x_top); a command
    inside is returned as it is."""
    sim = _at_rest("lwr-teleop", "tpm-paper")
    saturation = sim.controller.saturation
    assert saturation is not None
    q, v, dt = sim.q_pin(), sim.v.copy(), sim.dt
    rng = np.random.default_rng(3)
    J1 = rng.normal(size=(1, v.shape[0]))
    limits = (saturation.velocity, saturation.acceleration, saturation.q_index, saturation.v_index)
    low, high = command_bounds(q, v, dt, True, *limits, saturation.lower, saturation.upper)
    for _ in range(50):
        top = rng.uniform(0.5 * low, 0.5 * high)
        # the same top-level rows as `top`, far outside the limits in the null space of J1
        command = top + (np.eye(v.shape[0]) - np.linalg.pinv(J1) @ J1) @ rng.normal(scale=200.0, size=v.shape[0])
        out = saturation.clip(command, q, v, dt, True, top)
        assert np.all(out >= low - 1e-12) and np.all(out <= high + 1e-12)
        np.testing.assert_allclose(J1 @ out, J1 @ top, atol=1e-9)
        s = (out - top) @ (command - top) / ((command - top) @ (command - top))
        np.testing.assert_allclose(out, top + s * (command - top), atol=1e-9)
        assert np.isclose(out, low).any() or np.isclose(out, high).any(), "as far as fits: a joint at its bound"
    inside = 0.5 * (low + high)
    np.testing.assert_array_equal(saturation.clip(inside, q, v, dt, True, rng.normal(size=v.shape[0])), inside)


def test_a_set_based_distance_approaching_faster_than_it_can_brake_is_frozen_early() -> None:
    """The tangent cone under joint acceleration limits: a distance 1 cm above its bound, closing at 0.3 m/s with
    2 m/s^2 of deceleration available (braking distance 0.3^2 / 4 = 2.25 cm), is frozen now, its reference asking it
    to stop closing (J qdot = 0: it is above its own bound); the same distance without a deceleration (no limits, the
    paper's case) or closing slowly enough (0.1 m/s: 0.25 cm) stays free, the command the equality task's."""
    rng = np.random.default_rng(21)
    n = 7
    row = rng.normal(size=(1, n))
    distance = SetBasedTask(JointPositionTask("d", load_lwr(), 0, gain=10.0), 0.05, np.inf)
    J1 = rng.normal(size=(3, n))
    # an equality task whose solution closes the distance (row . x < 0)
    push = J1 @ (-row[0] / float(row[0] @ row[0]))
    below = EqualityLevel("ee", J1, push)
    level = SetBasedLevel(distance, 0.06, row, rate=-0.3, braking=2.0)
    frozen = select_mode([level, below], "srmtp")
    assert frozen.frozen == ("d",)
    assert float(row[0] @ frozen.command) == pytest.approx(0.0, abs=1e-12)
    for free in (level._replace(braking=0.0), level._replace(rate=-0.1)):
        result = select_mode([free, below], "srmtp")
        assert result.frozen == ()
        np.testing.assert_allclose(result.command, select_mode([below], "srmtp").command, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("arm", "point", "direction", "distances"),
    [
        # the arm's own return after the sphere stopped, frozen only at eps1 (main: 0.0409 and 0.0433 m)
        ("lwr-teleop", "ee", (1, 0, 0), 1),
        ("lwr-teleop", "elbow", (0, 0, 1), 1),
        # the nearest pair alternating between link7 and link5 (main, k = 1: 0.0449 m)
        ("lwr-teleop", "ee", (0, 1, 0), 3),
        # the sphere's pair hidden behind a self pair while the arm returns at 0.8 m/s (main, k = 1: 0.0068 m)
        ("ur5-teleop", "elbow", (0, 1, 0), 3),
        # the sphere closing on wrist_1 near the EE during the drive (main, k = 1: 0.0438 m; with braking, k = 1 too)
        ("ur5-teleop", "ee", (1, 0, 0), 3),
        # as shipped (2 distances): the sphere between the UR5's upper arm and forearm, the single distance flipping
        # between them with the velocity command, which the acceleration limit averaged to nothing (k = 1: -0.089
        # and -0.024 m, inside the forearm)
        ("ur5-teleop", "elbow", (1, 1, 0), None),
        ("ur5-teleop", "elbow", (1, 1, -1), None),
        # the sphere pressed between the Panda's upper arm and forearm, whose pairs traded ranks every few steps
        # while their rows conflict (`pair_priority`; ranked afresh each step: 0.0446 m)
        ("panda-teleop", "elbow", (0, 0, 1), None),
    ],
)
def test_set_based_runs_that_crossed_eps1_now_keep_it(
    arm: str, point: str, direction: tuple[int, int, int], distances: int | None
) -> None:
    """bench.avoidance's sphere runs (0.1 m/s, drag moves every 10 ms, held 1 s; the bench's ruler over every link)
    that went below eps1 - 5 mm with the set-based controller before issue 21's braking fix stay at or above it:
    with k = 1 where the arm, released once the sphere stopped, came back at up to 0.44 m/s and was frozen only at
    eps1; with k = 3 where the nearest pair alternated or the sphere's pair was not the nearest; with the shipped
    k = 2 where the sphere sits between two links."""
    record = run_case(arm, "set-based", point, direction, 0.1, distances)
    assert not record["left_out"] and not record["infeasible"]
    assert record["min_distance"] >= record["eps1"] - 0.005, record["min_distance"]


@pytest.mark.slow
@pytest.mark.parametrize("arm", ["panda-teleop", "ur5-teleop"])
def test_the_set_based_folds_keep_eps1(arm: str) -> None:
    """bench.avoidance's 8 fold runs (the EE target dragged at 0.1 m/s to 8 points around the first joint, below
    it) with the set-based controller as shipped (2 distances): every measured self pair stays at or above eps1 -
    5 mm in every fold. Behind the Panda's base a finger closes on link0 at 0.3 m/s; it is seen in time because the
    two self pairs that rest within eps2 (0.067 and 0.070 m) are read in thresholds of their own instead of holding
    both slots (before: 0.0006 m, nearly touching)."""
    records = [run_fold(arm, "set-based", index) for index in range(8)]
    lowest = {r["fold"]: round(r["min_self_distance"], 4) for r in records}
    assert min(lowest.values()) >= records[0]["eps1"] - 0.005, lowest


def test_the_feedforward_travel_is_what_the_limited_servo_travels() -> None:
    """`feedforward_travel(r, a)` (the TPM's braking margin) equals the distance a rate r < 0 still closes while it is
    brought to 0 by min(K |rate|, a), K = FEEDFORWARD_GAIN, integrated numerically (to 0.1 %), whether the limit binds
    or not; it is never below r^2 / (2 a), the travel at the limit throughout, and is 0 for a rate that opens."""
    for a in (0.5, 3.0, 6.0, 40.0):
        for rate in (-0.01, -0.1, -0.3, -0.8):
            e, travel, h = -rate, 0.0, 1e-5
            while e > 1e-9:
                step = min(FEEDFORWARD_GAIN * e, a) * h
                travel += (e - 0.5 * step) * h
                e -= step
            assert feedforward_travel(rate, a) == pytest.approx(travel, rel=1e-3), (rate, a)
            assert feedforward_travel(rate, a) >= rate * rate / (2.0 * a) - 1e-15
    assert feedforward_travel(0.2, 6.0) == 0.0


def test_the_saturation_keeps_the_top_level_when_its_own_command_does_not_fit() -> None:
    """A top-level command outside the joints' limits, given its rows J_1 (SNS, Flacco et al., TRO 2015): the result
    is inside the limits and keeps J_1 x = J_1 x_top (to the solve's damping) whenever the joints left free after
    holding the ones outside at their bounds still span J_1's rows; without the rows the same top is clipped joint
    by joint, and J_1 x is lost (the Panda's forearm that entered a link: the avoidance on top, a_top +2.9 m/s^2 on
    the distance, a_cmd -4.4 once joints 1 and 2 were clipped)."""
    sim = _at_rest("panda-teleop", "tpm-paper")
    saturation = sim.controller.saturation
    assert saturation is not None
    q, v, dt = sim.q_pin(), sim.v.copy(), sim.dt
    rng = np.random.default_rng(5)
    limits = (saturation.velocity, saturation.acceleration, saturation.q_index, saturation.v_index)
    low, high = command_bounds(q, v, dt, True, *limits, saturation.lower, saturation.upper)
    n, kept, lost_without_rows = v.shape[0], 0, 0
    for _ in range(200):
        J1 = rng.normal(size=(2, n))
        top = rng.uniform(low, high)
        for i in rng.choice(n, 2, replace=False):  # two joints past their bounds
            past = rng.uniform(0.1, 1.0) * (high[i] - low[i])
            top[i] = high[i] + past if rng.random() < 0.5 else low[i] - past
        command = top + (np.eye(n) - np.linalg.pinv(J1) @ J1) @ rng.normal(scale=5.0, size=n)
        out = saturation.clip(command, q, v, dt, True, top, J1)
        assert np.all(out >= low - 1e-12) and np.all(out <= high + 1e-12)
        held = np.flatnonzero(np.isclose(out, low) | np.isclose(out, high))
        if np.linalg.matrix_rank(np.delete(J1, held, 1)) == 2:
            kept += 1
            np.testing.assert_allclose(J1 @ out, J1 @ top, atol=1e-4 * np.abs(J1 @ top).max() + 1e-6)
        clipped = saturation.clip(command, q, v, dt, True, top)
        lost_without_rows += not np.allclose(J1 @ clipped, J1 @ top, atol=1e-3)
    assert kept >= 100 and lost_without_rows >= 150, (kept, lost_without_rows)  # neither check is vacuous


@pytest.mark.slow
@pytest.mark.parametrize(
    ("arm", "point", "direction", "speed"),
    [
        # the forearm returning onto the sphere after it stopped (35ea883, k = 2 without the margin: 0.0357 m)
        ("ur5-teleop", "elbow", (0, 1, 0), 0.1),
        # a sphere at 0.3 m/s onto the elbow from above (35ea883: 0.0024 m, nearly touching)
        ("ur5-teleop", "elbow", (0, 0, -1), 0.3),
        # the forearm driven into the sphere while joints 1 and 2 sat at their limits, the avoidance on top clipped
        # joint by joint (477d231: -0.0251 m, inside link6)
        ("panda-teleop", "forearm", (1, 0, 1), 0.1),
    ],
)
def test_tpm_runs_that_crossed_eps1_now_keep_it(
    arm: str, point: str, direction: tuple[int, int, int], speed: float
) -> None:
    """bench.avoidance's sphere runs with the TPM's controller as shipped (2 distances, joint limits): Algorithm 1
    puts the avoidance above the EE task while every pair it acts on can still stop by eps1 (the braking margin), the
    relaxed rows brake the arm's own approach, and the saturation keeps the top level's rows where joints are at
    their limits, so runs that went below eps1 - 5 mm stay at or above it."""
    record = run_case(arm, "tpm-paper", point, direction, speed)
    assert not record["left_out"] and not record["infeasible"]
    assert record["min_distance"] >= record["eps1"] - 0.005, record["min_distance"]


@pytest.mark.slow
@pytest.mark.parametrize(("arm", "fold"), [("panda-teleop", 4), ("ur5-teleop", 4), ("ur5-teleop", 3)])
def test_tpm_folds_that_crossed_eps1_now_keep_it(arm: str, fold: int) -> None:
    """bench.avoidance's fold runs with the TPM's controller as shipped (the EE target dragged at 0.1 m/s below and
    behind the first joint, into the arm itself): every measured self pair stays at or above eps1 - 5 mm, where at
    35ea883 the Panda's hand entered link5 by 0.0206 m and the UR5 came to 0.0083 and 0.0284 m."""
    record = run_fold(arm, "tpm-paper", fold)
    assert record["min_self_distance"] >= record["eps1"] - 0.005, record["min_self_distance"]
