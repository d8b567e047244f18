"""Issue 13, item 1: the live scenarios stay within the robots' joint limits for any accepted input.

The limits are those of the saturation stage (tb_core/controller/saturation.py): the LWR IV's from its URDF (data
sheet speeds and ranges) with the acceleration lwr-teleop.json chooses, the swimming manipulator's from
usm-teleop.json. Every step is checked: positions inside the URDF's ranges, speeds and accelerations inside their
limits, and no step raising (a fault).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tb_core.scenario import files as scenarios
from tb_core.scenario.simulation import Simulation

RTOL = 1e-9  # floating-point slack on a bound the stage meets exactly
LWR_CONTROLLERS = ["tpm-paper", "set-based"]
# every axis direction at the target range the API accepts (0.85 m), and the shoulder itself
DIRECTIONS = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1), (0, 0, 0)]


def run_within_limits(sim: Simulation, seconds: float) -> float:
    """Step for `seconds`, asserting every limit after every step; the peak joint speed."""
    sat = sim.controller.saturation
    assert sat is not None
    limits = sim.robot.model
    lower, upper = limits.lowerPositionLimit[sat.q_index], limits.upperPositionLimit[sat.q_index]
    peak = 0.0
    for _ in range(round(seconds / sim.dt)):
        v_before = sim.v.copy()
        sim.step()  # a fault would raise here
        q = sim.q_pin()[sat.q_index]  # the limited joints' positions
        assert np.all(q >= lower) and np.all(q <= upper), f"t={sim.t:.3f}: q {q} outside the URDF's range"
        assert np.all(np.abs(sim.v) <= sat.velocity * (1 + RTOL)), f"t={sim.t:.3f}: qdot {sim.v}"
        qddot = (sim.v - v_before) / sim.dt
        assert np.all(np.abs(qddot) <= sat.acceleration * (1 + RTOL) + 1e-6), f"t={sim.t:.3f}: qddot {qddot}"
        peak = max(peak, float(np.abs(sim.v).max()))
    return peak


def lwr(controller: str) -> Simulation:
    sim = scenarios.load("lwr-teleop")
    sim.set_params({"controller": controller})
    for ob in sim.obstacle_list():
        sim.remove_obstacle(ob["id"])
    return sim


def ee_position(sim: Simulation) -> np.ndarray:
    return sim.status().ee_position


@pytest.mark.slow
@pytest.mark.parametrize("controller", LWR_CONTROLLERS)
def test_unreachable_targets_in_every_direction(controller: str) -> None:
    """Targets 0.85 m out along every axis (beyond the 0.80 m reach) and at the shoulder, 4 s each: no limit
    crossed, no fault, the EE never further from the shoulder than the reach (the stretched singularity is never
    entered), and straight ahead (+x, nothing in the way) the EE settles on the nearest reachable point."""
    sim = lwr(controller)
    r_max = sim.controller.by_name["position"].entry.reach.r_max
    for direction in DIRECTIONS:
        sim.set_target(0.85 * np.array(direction, dtype=float))
        run_within_limits(sim, 4.0)
        assert np.linalg.norm(ee_position(sim)) <= r_max + 5e-3, direction
        if direction == (1, 0, 0):
            np.testing.assert_allclose(ee_position(sim), [r_max, 0.0, 0.0], atol=5e-3)


@pytest.mark.slow
@pytest.mark.parametrize("controller", LWR_CONTROLLERS)
def test_target_jumping_one_metre_and_an_obstacle_dropped_on_the_ee(controller: str) -> None:
    """A target jumping 1 m back and forth (4 jumps, 3 s apart), then a sphere dropped onto the EE for 6 s: no limit
    crossed, no fault, and the EE reaches the last jump's target."""
    sim = lwr(controller)
    a, b = np.array([0.5, 0.3, 0.2]), np.array([-0.5, 0.3, 0.2])
    for target in (a, b, a, b):
        sim.set_target(target)
        run_within_limits(sim, 3.0)
    assert np.linalg.norm(ee_position(sim) - b) < 0.02
    sim.add_obstacle(ee_position(sim), 0.05)
    run_within_limits(sim, 6.0)


def test_swimming_manipulator_unreachable_and_jumping_targets() -> None:
    """usm-teleop for 60 s: targets 40 m away on four sides (the base must swim; the target is far beyond the arm)
    and jumps between them, 12 s each, then back home: no limit crossed (the scenario's base and joint speeds and
    accelerations, the URDF's joint ranges), no fault."""
    sim = scenarios.load("usm-teleop")
    for x, y in ((40.0, 0.0), (0.0, 40.0), (-40.0, 0.0), (0.0, -40.0), (2.316, 2.384)):
        sim.set_target([x, y], heading=math.pi / 2)
        run_within_limits(sim, 12.0)


def test_a_non_finite_command_does_not_latch() -> None:
    """A NaN reaching the solver (the target's desired value, set behind the API's checks) raises at the step, as a
    fault; the state stays finite and within limits while the safe command brakes the arm, and the first step after a
    reachable target is sent succeeds, without a reset, and goes on to reach it."""
    sim = lwr("tpm-paper")
    sim.set_target([0.5, 0.3, 0.2])
    run_within_limits(sim, 0.3)
    moving = float(np.abs(sim.v).max())
    assert moving > 0.1
    task = sim.controller.by_name["position"].task
    task.desired = np.full(3, np.nan)
    for _ in range(100):
        with pytest.raises(FloatingPointError):
            sim.step()
        sim.safe_command()
        assert np.all(np.isfinite(sim.q)) and np.all(np.isfinite(sim.v))
    assert float(np.abs(sim.v).max()) < moving  # braking, not coasting
    sim.set_target([0.3, 0.4, 0.3])
    run_within_limits(sim, 4.0)
    assert np.linalg.norm(ee_position(sim) - [0.3, 0.4, 0.3]) < 1e-3
