"""The swimming manipulator reaches a far target while a set-based task keeps manipulability above 0.4 (set-based
paper, case 3), built in Python and run headless.

    python examples/usm_singularity_avoidance.py
"""

from __future__ import annotations

import numpy as np

from tb_core.collision.obstacles import Obstacles
from tb_core.controller import Controller
from tb_core.robot.papers import USM_EE_FRAME, load_usm, planar_to_pin
from tb_core.scenario.schema import ControllerConfig
from tb_core.scenario.simulation import integrate_planar


def main(steps: int = 3000) -> dict[str, float]:
    robot = load_usm()
    manipulability = {"kind": "manipulability", "frame": USM_EE_FRAME, "measure": "w2", "rows": [0, 1, 5]}
    # set-based paper, eq. 7 with a high-priority set-based task sigma >= 0.4 and tangent-cone mode selection
    config = ControllerConfig(
        solver="srmtp",
        level="velocity",
        stack=[
            {"name": "sigma_a", **manipulability, "lower": 0.4},
            {"name": "ee", "kind": "planar_pose", "frame": USM_EE_FRAME, "target": [2.847, 0.386, -1.2]},
            {"name": "base", "kind": "base_position", "target": [0.0, 0.0]},
        ],
    )
    controller = Controller(
        robot, config, Obstacles(), ee_frame=USM_EE_FRAME, manipulability=(USM_EE_FRAME, [0, 1, 5], "w2")
    )
    xi, zeta = np.array([0.0, 0.0, 0.0, 0.4, 0.6, 0.6, 0.4]), np.zeros(7)
    sigma_min, switches, mode = np.inf, 0, 0
    for _ in range(steps):
        report = controller.step(planar_to_pin(xi), zeta, 0.01)
        sigma_min = min(sigma_min, report.manipulability)
        switches += report.mode != mode
        mode = report.mode
        xi, zeta = integrate_planar(xi, report.command, 0.01), report.command
    error = next(t.error for t in report.tasks if t.name == "ee")
    return {"ee_error": error, "min_manipulability": sigma_min, "mode_switches": switches}


if __name__ == "__main__":
    for key, value in main().items():
        print(f"{key:22s} {value}")
