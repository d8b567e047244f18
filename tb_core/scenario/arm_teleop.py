"""The `arm-teleop` scenario kind: any fixed-base arm teleoperated with the two controllers of `lwr-teleop`.

A file of this kind names a robot (a catalogue arm or a URDF table) and, optionally, any scenario key to set
instead of the derived one; `expand` writes the whole scenario from the model:
- the initial posture: the SRDF posture (or the neutral configuration) when it is well away from singularities,
  else the best-conditioned posture of a seeded sample around it (highest manipulability w, EE above the shoulder);
- the reach: a shell around the shoulder (the point of the first joint's axis nearest the second joint) out to 0.9
  of the farthest EE distance over a seeded sample of the joint ranges;
- the target: the EE's initial position (the robot starts at rest); three sphere obstacles clear of every link;
- the TPM paper's controller (Algorithm 1, relaxed avoidance eq. 29 with the EE repulsion eq. 30, the relaxed
  pointing cone eq. 21, acceleration level) and the set-based one (srmtp; the URDF's joint limits, the avoidance
  distance, manipulability and the pointing cone as set-based tasks with tangent-cone mode selection), each behind
  the saturation stage, acting on the TPM_DISTANCES and SET_BASED_DISTANCES nearest pairs. Gains and repulsion
  shapes are lwr-teleop's.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pinocchio as pin

from tb_core.collision.link_shapes import LinkShape, collision_shapes
from tb_core.collision.obstacles import Obstacles
from tb_core.collision.shape_proximity import ShapeProximity
from tb_core.robot.model import RobotModel
from tb_core.robot.urdf import LoadedArm, UrdfError, load_arm
from tb_core.tasks import ManipulabilityTask

KIND = "arm-teleop"
SAMPLES = 400  # seeded configurations for the posture and the reach
WELL_CONDITIONED = 0.25  # the reference posture is kept when its w is at least this fraction of the sample's best
REACH_FRACTION = 0.9
R_MIN_FRACTION = 0.4  # lwr-teleop: 0.35 of 0.8
START_INSIDE = 0.95  # the inner radius this fraction of the EE's distance from the shoulder, if it starts inside
W_LOWER_FRACTION = 0.1  # lwr-teleop: w >= 0.01 from w = 0.098 at its initial posture
JOINT_MARGIN = 0.05  # rad: the set-based joint-limit task's margin (the saturation stage keeps 0.02)
OBSTACLE_RADIUS = 0.03
OBSTACLE_CLEARANCE = 0.25  # m from every link at the initial posture
OBSTACLE_DIRECTIONS = (
    (0.0, 0.6, 0.3),
    (0.0, -0.6, 0.3),
    (0.5, 0.0, -0.4),
    (-0.5, 0.5, 0.0),
    (0.5, -0.5, 0.2),
    (-0.3, -0.3, 0.6),
)
# lwr-teleop's gains and repulsion shapes
POSITION_GAINS = {"kp": 40.0, "kd": 20.0, "k": 5.0}
BODY_REPULSION = {"r_max": 1.0, "rho": 0.1, "gamma": 2.0}
EE_REPULSION = {"r_max": 5.0, "rho": 0.13333333333333333, "gamma": 10.0}
SATURATION = {"acceleration": [10.0], "position_margin": 0.02}
# the nearest pairs each controller acts on (`--set controllers.NAME.distances=K` for others). The TPM's: two, so that
# a second pair closing in (a sphere between two links, a link folding onto another) is held before it is the
# nearest: with its braking margin (tb_core.controller.kernel.braking_margin) two keep every quick sphere run at
# 0.1 m/s and every fold of `python -m bench.avoidance` above eps1 - 5 mm on the Panda and the UR5, where one lets a
# UR5 forearm come back onto a still sphere (0.026 m) and a Panda sphere run to 0.0445 m. Every arm comes to rest at
# its own target with either (a self pair near at rest has thresholds of its own: tests/core/test_arms_at_rest.py).
# The set-based controller: two as well. With one, its single distance flips between two links a sphere sits
# between (the UR5's upper arm and forearm at the elbow), the velocity command flipping with it, and the
# acceleration limit averages that to nothing: two UR5 runs entered the forearm (-0.089 and -0.024 m); with two,
# every sphere run at 0.1 m/s on the UR5 and the LWR and every fold on the Panda and the UR5 stay above eps1 - 5 mm.
TPM_DISTANCES = 2
SET_BASED_DISTANCES = 2


def _w(task: ManipulabilityTask, robot: RobotModel, q: np.ndarray) -> float:
    robot.update(q)
    return float(task.evaluate(robot).value[0])


def shoulder(robot: RobotModel) -> np.ndarray:
    """The point of the first joint's axis nearest to the second joint's origin (fixed whatever q1 is)."""
    robot.update(pin.neutral(robot.model))
    oMi = robot.data.oMi
    p1 = np.array(oMi[1].translation)
    axis = np.array(robot.data.J[3:, robot.model.joints[1].idx_v])  # world axis of a revolute first joint
    if robot.model.njoints < 3 or np.linalg.norm(axis) < 1e-9:
        return p1
    return p1 + axis * float(axis @ (oMi[2].translation - p1))


def posture_and_reach(arm: LoadedArm) -> tuple[np.ndarray, np.ndarray, float]:
    """The initial posture, the reach centre and the farthest sampled EE distance from it."""
    robot, ee_id = arm.robot, arm.robot.frame_id(arm.ee_frame)
    model = robot.model
    lower = model.lowerPositionLimit + JOINT_MARGIN + 0.05
    upper = model.upperPositionLimit - JOINT_MARGIN - 0.05
    centre = shoulder(robot)
    task = ManipulabilityTask("w", robot, arm.ee_frame, rows=[0, 1, 2], measure="w")
    rng = np.random.default_rng(0)
    reference = np.clip(arm.reference, lower, upper)
    span = np.minimum(upper - lower, 2.0)
    best_q, best_w, farthest = reference, -1.0, 0.0
    for k in range(SAMPLES):
        if k % 2:  # around the reference posture
            q = np.clip(reference + rng.uniform(-0.5, 0.5, model.nq) * span, lower, upper)
        else:  # anywhere in the joint ranges (for the reach)
            q = rng.uniform(lower, upper)
        w = _w(task, robot, q)
        p = robot.frame(ee_id).position
        farthest = max(farthest, float(np.linalg.norm(p - centre)))
        if k % 2 and p[2] > centre[2] and w > best_w:
            best_q, best_w = q, w
    w_ref = _w(task, robot, reference)
    above = robot.frame(ee_id).position[2] > centre[2]
    q0 = reference if above and w_ref >= WELL_CONDITIONED * best_w else best_q
    return q0, centre, farthest


def _clearance(shapes: list[LinkShape], robot: RobotModel, point: np.ndarray, radius: float) -> float:
    obstacles = Obstacles()
    obstacles.add(point, radius)
    return ShapeProximity(shapes, 0, self_collision=False).measure(robot, obstacles, 0.0, 0.0, True).d_minimal


def obstacles_near(arm: LoadedArm, q0: np.ndarray, ee: np.ndarray, reach: float) -> list[dict[str, Any]]:
    """Three sphere obstacles around the EE's initial position, each clear of every link by OBSTACLE_CLEARANCE."""
    robot = arm.robot
    robot.update(q0)
    shapes = collision_shapes(arm.source, robot)
    found = []
    for scale in (0.5, 0.7, 0.9):
        for direction in OBSTACLE_DIRECTIONS:
            point = ee + scale * reach * np.asarray(direction)
            if _clearance(shapes, robot, point, OBSTACLE_RADIUS) >= OBSTACLE_CLEARANCE:
                found.append({"position": [round(float(x), 3) for x in point], "radius": OBSTACLE_RADIUS})
            if len(found) == 3:
                return found
    return found


def expand(spec: dict[str, Any]) -> dict[str, Any]:
    """The whole scenario of an `arm-teleop` file; its own keys (but `kind` and `robot`) replace the derived ones."""
    arm = load_arm(spec["robot"])
    robot, ee = arm.robot, arm.ee_frame
    q0, centre, farthest = posture_and_reach(arm)
    robot.update(q0)
    fk = robot.frame(robot.frame_id(ee))
    if farthest < 1e-3:
        raise UrdfError(f"{arm.source.urdf}: the end-effector frame {ee!r} stays at the shoulder: it has no reach")
    r_max = REACH_FRACTION * farthest
    # the shell holds the EE where the arm starts, so that the first target (the EE's position) needs no move
    # (the xArm7's starts 0.229 m from its shoulder, inside 0.4 r_max)
    r_min, start = R_MIN_FRACTION * r_max, float(np.linalg.norm(fk.position - centre))
    if start <= r_min:
        r_min = START_INSIDE * start
    reach = {
        "center": [round(float(x), 4) for x in centre],
        "r_min": round(r_min, 4),
        "r_max": round(r_max, 4),
    }
    target = [round(float(x), 4) for x in fk.position]
    direction = [round(float(x), 4) for x in fk.rotation[:, 2]]
    w0 = _w(ManipulabilityTask("w", robot, ee, rows=[0, 1, 2], measure="w"), robot, q0)
    position = {
        "name": "position",
        "kind": "position",
        "frame": ee,
        "target": target,
        "gains": POSITION_GAINS,
        "reach": reach,
    }
    pointing = {"name": "pointing", "kind": "pointing", "frame": ee, "direction": direction, "half_angle_deg": 20.0}
    avoidance = {
        "name": "avoidance",
        "kind": "avoidance",
        "control_points": "witness",
        "body_repulsion": BODY_REPULSION,
        "ee_repulsion": EE_REPULSION,
        "ee_task": "position",
        "eps1": 0.05,
        "eps2": 0.15,
        "eps_ee": 0.1,
        "gains": {"k": 1.0},
    }
    manipulability = {
        "name": "manipulability",
        "kind": "manipulability",
        "frame": ee,
        "measure": "w",
        "rows": [0, 1, 2],
        "lower": float(f"{W_LOWER_FRACTION * w0:.3g}"),
        "gains": {"k": 1.0},
        "hysteresis": float(f"{0.2 * W_LOWER_FRACTION * w0:.2g}"),
    }
    joint_limits = {
        "name": "joint_limits",
        "kind": "joint_limits",
        "margin": JOINT_MARGIN,
        "gains": {"k": 1.0},
        "hysteresis": 0.01,
    }
    controllers = {
        "tpm-paper": {
            "solver": "tpm",
            "level": "acceleration",
            "policy": "algorithm1",
            "jdot": "analytic",
            "null_space_damping": 5.0,
            "distances": TPM_DISTANCES,
            "saturation": SATURATION,
            "stack": [
                position,
                {**pointing, "role": "inequality", "gains": {"kp": 5.0, "kd": 2.0, "k": 5.0}},
                {**avoidance, "role": "equality"},
            ],
        },
        "set-based": {
            "solver": "srmtp",
            "level": "velocity",
            "policy": "fixed",
            "distances": SET_BASED_DISTANCES,
            "saturation": SATURATION,
            "stack": [
                joint_limits,
                # a distance left below eps1 (a sphere dropped onto a link) is brought back in about 0.1 s
                {**avoidance, "role": "set-based", "gains": {"k": 10.0}, "hysteresis": 0.01},
                manipulability,
                position,
                {**pointing, "role": "set-based", "gains": {"kp": 5.0, "kd": 2.0, "k": 1.0}, "hysteresis": 0.005},
            ],
        },
    }
    config: dict[str, Any] = {
        "name": spec.get("name", f"{robot.name}-teleop"),
        "kind": KIND,
        "description": f"{robot.name} follows a draggable target among three draggable spheres, with the pointing "
        "cone; TPM paper controller or set-based controller",
        "robot": spec["robot"],
        "dt": 0.001,
        "duration": 86400.0,
        "run_duration": 10.0,
        "initial": [round(float(x), 6) for x in q0],
        "obstacles": obstacles_near(arm, q0, fk.position, r_max),
        "controls": {"target": True, "obstacles": True, "tasks": True, "params": True},
        "target_range": round(float(np.linalg.norm(centre)) + r_max + 0.05, 3),
        "manipulability": {"frame": ee, "measure": "w", "rows": [0, 1, 2]},
        "controllers": copy.deepcopy(controllers),
        "controller": "tpm-paper",
    }
    config.update({k: v for k, v in spec.items() if k not in ("kind", "robot")})
    return config
