"""The KUKA LWR IV reaches a point past a sphere with the TPM paper's controller, built in Python and run headless.

python examples/lwr_avoidance.py
"""

from __future__ import annotations

import numpy as np

from tb_core.collision.obstacles import Obstacles
from tb_core.controller import Controller
from tb_core.robot.papers import LWR_EE_FRAME, load_lwr
from tb_core.scenario.schema import ControllerConfig
from tb_core.scenario.simulation import integrate_joints


def main(steps: int = 3000) -> dict[str, float]:
    robot = load_lwr()
    obstacles = Obstacles()
    obstacles.add([0.1, 0.5, 0.1], radius=0.03)
    # TPM paper: Algorithm 1 over the EE position, the relaxed avoidance (eq. 29) and the pointing cone (eq. 21)
    config = ControllerConfig(
        solver="tpm",
        level="acceleration",
        policy="algorithm1",
        null_space_damping=5.0,
        stack=[
            {
                "name": "position",
                "kind": "position",
                "frame": LWR_EE_FRAME,
                "target": [0.3, 0.4, 0.3],
                "gains": {"kp": 40.0, "kd": 20.0},
            },
            {
                "name": "pointing",
                "kind": "pointing",
                "frame": LWR_EE_FRAME,
                "direction": [1, 0, 0],
                "half_angle_deg": 20,
            },
            {
                "name": "avoidance",
                "kind": "avoidance",
                "control_points": "witness",
                "body_repulsion": {"r_max": 1.0, "rho": 0.1, "gamma": 2.0},
            },
        ],
    )
    controller = Controller(robot, config, obstacles, ee_frame=LWR_EE_FRAME)
    q, v = np.array([0.923, -0.854, 0.903, 1.195, 0.971, 1.796, 0.0]), np.zeros(7)
    d_min = np.inf
    for _ in range(steps):
        report = controller.step(q, v, 0.001)
        d_min = min(d_min, report.proximity.d_minimal)
        q, v, _ = integrate_joints(q, v, report.command, 0.001, acceleration=True)
    error = next(t.error for t in report.tasks if t.name == "position")
    return {"position_error_m": error, "closest_link_distance_m": d_min, "final_stack": " > ".join(report.order)}


if __name__ == "__main__":
    for key, value in main().items():
        print(f"{key:26s} {value}")
