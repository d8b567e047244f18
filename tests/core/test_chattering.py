"""Issue 13, item 2: the live set-based controller does not chatter; the paper's case 2 keeps the paper's rule."""

from __future__ import annotations

import numpy as np
import pytest

from tb_core.scenario import files as scenarios
from tb_core.scenario.simulation import Simulation


def drag_through_forearm(sim: Simulation, seconds: float, pass_seconds: float = 10.0, sweep: float = 0.25) -> float:
    """A sphere dragged down through the forearm's middle and back (as bench/chattering.py does, which prints the
    before/after figures); every step must succeed. The smallest critical distance."""
    sim.set_params({"controller": "set-based"})
    for ob in sim.obstacle_list():
        sim.remove_obstacle(ob["id"])
    r = sim.robot
    r.update(sim.q_pin())
    mid = 0.5 * (r.data.oMf[r.frame_id("dh4")].translation + r.data.oMf[r.frame_id("dh5")].translation)
    oid = sim.add_obstacle(mid + np.array([0.0, 0.0, sweep]), 0.03)
    d_min = np.inf
    for k in range(round(seconds / sim.dt)):
        phase = (k * sim.dt / pass_seconds) % 2.0
        z = sweep * (1.0 - 2.0 * (phase if phase < 1.0 else 2.0 - phase))
        sim.move_obstacle(oid, mid + np.array([0.0, 0.0, z]), None)
        sim.step()
        if sim.last is not None and sim.last.proximity is not None:
            d_min = min(d_min, sim.last.proximity.d_minimal)
    return float(d_min)


@pytest.mark.slow
def test_dragging_a_sphere_through_the_forearm_does_not_chatter() -> None:
    """lwr-teleop's set-based controller (avoidance at the top, hysteresis on every set-based task) while a sphere is
    dragged through the forearm for 20 s: fewer than 2 mode switches a second (the paper's rule, the same drag
    without the hysteresis and the saturation, switches about 40 times a second), no fault, no contact."""
    sim = scenarios.load("lwr-teleop")
    d_min = drag_through_forearm(sim, 20.0)
    assert sim.mode_switches / 20.0 < 2.0
    assert d_min > 0.0


def test_the_papers_case_2_keeps_its_chattering_rule() -> None:
    """usm-case2 takes no hysteresis (the paper's rule, a choice of its scenario file) and its mode chatters: more
    than 30 switches over the 60 s run (61 when recorded; set-based paper, Fig. 3b); the live usm-teleop scenario,
    with the hysteresis and the saturation, switches less than a fifth as often through the same setpoints."""
    config = scenarios.load_config("usm-case2")
    stack = config["controllers"]["set-based"]["stack"]
    assert all(e.get("hysteresis", 0.0) == 0.0 for e in stack)
    paper = scenarios.build(config)
    paper.run()
    live_config = scenarios.load_config("usm-teleop")
    live_config |= {"schedule": config["schedule"], "duration": config["duration"]}
    live_config["controllers"]["set-based"]["stack"][0]["enabled"] = False  # case 2: sigma_a off
    live = scenarios.build(live_config)
    live.run()
    assert paper.mode_switches > 30
    assert live.mode_switches * 5 < paper.mode_switches
