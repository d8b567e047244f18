"""Mode chattering of the live set-based controller, before and after issue 13's stages (items 1 and 2).

`python -m bench.chattering [--seconds 60]`: lwr-teleop's set-based controller (avoidance at the top of the stack)
while a sphere is dragged back and forth through the forearm, 10 s a pass, for the given simulated time. "before"
is the live scenario without the new stages (no saturation, no hysteresis, no reach), "after" the live file as it
is. Prints, for each, the mode switches per second, the peak joint speed and acceleration, the smallest critical
distance and the faults (a step that raised; the robot held for that step).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from typing import Any

import numpy as np

from tb_core.scenario import files as scenarios
from tb_core.scenario.simulation import Simulation

log = logging.getLogger("bench.chattering")

PASS_SECONDS = 10.0
# the sphere crosses the forearm from this far above its middle to as far below (m, world z)
SWEEP = 0.25


def without_new_stages(config: dict[str, Any]) -> dict[str, Any]:
    """The scenario file's contents with the saturation, the hysteresis and the reach left out (the defaults)."""
    for controller in config["controllers"].values():
        controller.pop("saturation", None)
        for entry in controller["stack"]:
            entry.pop("hysteresis", None)
            entry.pop("reach", None)
    return config


def forearm_middle(sim: Simulation) -> np.ndarray:
    r = sim.robot
    r.update(sim.q_pin())
    return 0.5 * (r.data.oMf[r.frame_id("dh4")].translation + r.data.oMf[r.frame_id("dh5")].translation)


def drag(sim: Simulation, seconds: float) -> dict[str, float]:
    """Drag one sphere through the forearm for `seconds` with the set-based controller; the run's figures."""
    sim.set_params({"controller": "set-based"})
    for ob in sim.obstacle_list():
        sim.remove_obstacle(ob["id"])
    mid = forearm_middle(sim)
    oid = sim.add_obstacle(mid + np.array([0.0, 0.0, SWEEP]), 0.03)
    n = round(seconds / sim.dt)
    peak_v = peak_a = 0.0
    d_min = math.inf
    faults = 0
    for k in range(n):
        # a triangle wave: down through the forearm in one pass, back up in the next
        phase = (k * sim.dt / PASS_SECONDS) % 2.0
        z = SWEEP * (1.0 - 2.0 * (phase if phase < 1.0 else 2.0 - phase))
        sim.move_obstacle(oid, mid + np.array([0.0, 0.0, z]), None)
        v_before = sim.v.copy()
        try:
            sim.step()
        except Exception as exc:  # as the live loop does: hold the robot for this step
            faults += 1
            log.debug("fault at t=%.3f: %s", sim.t, exc)
            sim.safe_command()
        peak_v = max(peak_v, float(np.abs(sim.v).max()))
        peak_a = max(peak_a, float(np.abs(sim.v - v_before).max()) / sim.dt)
        if sim.last is not None and sim.last.proximity is not None:
            d_min = min(d_min, sim.last.proximity.d_minimal)
    return {
        "mode_switches_per_s": sim.mode_switches / seconds,
        "peak_joint_speed": peak_v,
        "peak_joint_acceleration": peak_a,
        "d_minimal_min": d_min,
        "faults": float(faults),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.chattering", description=__doc__)
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds of dragging")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s", stream=sys.stderr)
    runs = {
        "before": scenarios.build(without_new_stages(scenarios.load_config("lwr-teleop"))),
        "after": scenarios.load("lwr-teleop"),
    }
    print(f"{'':8}{'switches/s':>12}{'peak |qd| rad/s':>17}{'peak |qdd| rad/s^2':>20}{'min d m':>10}{'faults':>8}")
    for name, sim in runs.items():
        f = drag(sim, args.seconds)
        print(
            f"{name:8}{f['mode_switches_per_s']:12.2f}{f['peak_joint_speed']:17.3g}"
            f"{f['peak_joint_acceleration']:20.3g}{f['d_minimal_min']:10.4f}{f['faults']:8.0f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
