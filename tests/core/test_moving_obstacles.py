"""Obstacles that move (issue 21): the velocity estimate, the controllers against a sphere dragged onto an arm at
rest, the hysteresis holding a frozen distance where it is, the saturation keeping the top level whole, and the
limits said in words."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tb_core.collision.capsule_proximity import WitnessProximity
from tb_core.collision.link_shapes import collision_shapes
from tb_core.collision.obstacles import MAX_SPEED, STALE_AFTER, Obstacles
from tb_core.collision.shape_proximity import ShapeProximity
from tb_core.controller.saturation import command_bounds
from tb_core.scenario import files as scenarios
from tb_core.scenario.simulation import Simulation

DRAG_PERIOD = 0.01  # s between two moves of a dragged sphere, as a page sends them
SPHERE = 0.03  # m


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
def test_a_sphere_dragged_onto_an_arm_at_rest_never_enters_a_link(name: str, controller: str) -> None:
    """A 3 cm sphere dragged at 0.1 m/s from the eight corner directions onto the middle of the arm at rest (the
    joint frame halfway along the chain), ending where that point was and held 1 s: no run's critical distance goes
    below zero (the sphere never enters a link), with either controller, on each arm. Runs whose start lies within
    eps1 of a link are left out, and at least half the directions must be run."""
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
    assert min(lowest.values()) > 0.0, f"{name}, {controller}: the sphere entered a link: {lowest}"


def test_a_frozen_distance_is_held_where_it_is_without_an_excursion() -> None:
    """Set-based lwr-teleop after a reset: with its avoidance frozen at eps1 (the scenario's own obstacle), a
    target put where the EE is keeps the EE within 5 mm of it for 12 s (the hysteresis band holds the distance
    where it froze instead of pulling the arm out to the band's edge), and the distance never goes below eps1 -
    5 mm."""
    sim = scenarios.build(scenarios.load_config("lwr-teleop"))
    sim.set_params({"controller": "set-based"})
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
