"""The LWR following a draggable target among draggable sphere obstacles, with both papers' controllers.

Body distances come from python-fcl between the links' collision capsules and the obstacles; the witness point on
the link nearest to an obstacle is the control point (the TPM paper's fixed points remain an option).

controller "tpm-paper": the TPM paper's scheme: Algorithm 1 orders [avoidance (eq. 29), position (+ EE repulsion,
  eq. 30), inequality pointing (eq. 21)], solved at the acceleration level (eq. 14, null-space damping eq. 15) or
  the velocity level (eq. 7), by the TPM, the recursive solver or srmtp.
controller "set-based": the set-based paper's scheme at the velocity level: srmtp (eq. 7) with set-based tasks
  (avoidance distance >= eps1, manipulability w >= w_min, pointing cos(alpha) <= z_d . z_e) and tangent-cone mode
  selection, in a user-chosen order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from tb_core import solvers
from tb_core.geometry import Capsule, ControlPoint, DistanceField, Obstacle, capsules_from_urdf
from tb_core.repulsion import repulsion_magnitude
from tb_core.robot import RobotModel
from tb_core.robots import LWR_EE_FRAME, load_lwr
from tb_core.simulation import Simulation, Status, TaskStatus, integrate_joints
from tb_core.solvers.set_based import EqualityLevel, SetBasedLevel, select_mode
from tb_core.stack_policy import (
    CA_ABOVE_POSITION,
    CA_BELOW_POSITION,
    CA_LAST,
    CA_NONE,
    algorithm1_order,
    user_order,
)
from tb_core.tasks import FramePositionTask, ManipulabilityTask, PointingTask, RelaxedAvoidanceTask, SetBasedTask
from tb_core.tasks.base import Task, TaskEval
from tb_core.validation import finite_array, finite_number

SOLVERS = {"tpm": solvers.tpm, "recursive": solvers.recursive, "srmtp": solvers.srmtp}
CONTROLLERS = ("tpm-paper", "set-based")
LEVELS = ("acceleration", "velocity")
TASKS = ("avoidance", "manipulability", "position", "pointing")
MAX_OBSTACLES = 8


class _MeasuredDistance(Task):
    """The critical link's distance as a set-based task: the distance field measures its value and the relaxed
    avoidance task's row n^T J_c is its gradient, so this task only carries the gain."""

    dim = 1

    def evaluate(self, robot: RobotModel) -> TaskEval:
        raise NotImplementedError("the distance is measured by the distance field, not evaluated here")


def _placement(order: list[str]) -> int:
    """Where the avoidance task sits, in the codes of Algorithm 1's trace column (stack_policy.CA_*)."""
    if "avoidance" not in order:
        return CA_NONE
    a = order.index("avoidance")
    p = order.index("position") if "position" in order else len(order)
    if a < p:
        return CA_ABOVE_POSITION
    return CA_BELOW_POSITION if a == p + 1 else CA_LAST


class LWRTeleopSimulation(Simulation):
    """The interactive LWR scenario (kind "lwr-teleop")."""

    columns = (
        "t", *(f"q{i}" for i in range(1, 8)), *(f"qd{i}" for i in range(1, 8)), *(f"qdd{i}" for i in range(1, 8)),
        "px", "py", "pz", "e_norm", "alpha_deg", "point_active", "d_minimal", "d_min_ee", "active_cp",
        "ca_priority", "ee_rep_active", "manipulability", "mode",
    )  # fmt: skip

    def __init__(self, config: Mapping[str, Any]) -> None:
        self._configure(config)
        self.robot = r = load_lwr()
        self.q0 = finite_array(config["q0"], (7,), "q0")
        self.target0 = finite_array(config["target"], (3,), "target")
        self.position = FramePositionTask("position", r, LWR_EE_FRAME, self.target0)
        pt = config["pointing"]
        self.pointing = PointingTask("pointing", r, LWR_EE_FRAME, pt["direction"], math.radians(pt["half_angle_deg"]))
        self.manipulability = ManipulabilityTask("manipulability", r, LWR_EE_FRAME, rows=(0, 1, 2), measure="w")
        self.avoidance = RelaxedAvoidanceTask("avoidance", r, LWR_EE_FRAME)
        self.sb = {
            "avoidance": SetBasedTask(_MeasuredDistance("avoidance", gain=1.0), lower=config["eps1"]),
            "manipulability": SetBasedTask(self.manipulability, lower=config["w_min"]),
            "pointing": SetBasedTask(self.pointing, lower=math.cos(math.radians(pt["half_angle_deg"]))),
        }
        # robot bodies: the moving links' capsules (the base column cannot move away), or the paper's fixed points
        self.ee_frame = r.frame_id(LWR_EE_FRAME)
        self.control_point_mode = config.get("control_points", "witness")
        if self.control_point_mode == "witness":
            bodies: list[Capsule | ControlPoint] = [
                c for c in capsules_from_urdf(r) if r.model.frames[c.frame_id].parentJoint > 0
            ]
        else:
            bodies = [ControlPoint(f"c{i + 1}", r.frame_id(cp["frame"]), cp["offset"])
                      for i, cp in enumerate(config["fixed_control_points"])]  # fmt: skip
        self.bodies = bodies
        # one field for the links and the EE point (its last row): one pass over the obstacles a step
        self.field = DistanceField([*bodies, ControlPoint("ee", self.ee_frame)])
        self._next_obstacle = 0
        self._initial_obstacles = [(finite_array(o["position"], (3,), "obstacles.position"),
                                    finite_number(o["radius"], "obstacles.radius", low=0.0, high=1.0))
                                   for o in config["obstacles"]]  # fmt: skip
        self._p = {
            "controller": config.get("controller", "tpm-paper"),
            "solver": config.get("solver", "tpm"),
            "level": config.get("level", "acceleration"),
            "stack_policy": "algorithm1",
            "Kp": 40.0, "Kd": 20.0, "Krp": 5.0, "Krd": 2.0, "Kdamp": 5.0, "K_velocity": 5.0,
            "eps1": 0.05, "eps2": 0.15, "eps_ee": 0.1, "half_angle_deg": float(pt["half_angle_deg"]),
            "w_min": 0.01,
        }  # fmt: skip
        self.set_params({k: config[k] for k in ("Kp", "Kd", "Krp", "Krd", "Kdamp", "K_velocity", "eps1", "eps2",
                                                "eps_ee", "w_min") if k in config})  # fmt: skip
        self.body_rep = dict(config["body_repulsion"])
        self.ee_rep = dict(config["ee_repulsion"])
        self.order = list(config.get("stack", TASKS))
        self.enabled = dict.fromkeys(TASKS, True)
        super().__init__()
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        self.k = 0
        self.q = self.q0.copy()
        self.qdot = np.zeros(7)
        self.qddot = np.zeros(7)
        for ob in list(self.field.obstacles):
            self.field.remove_obstacle(ob.id)
        self._next_obstacle = 0
        for pos, radius in self._initial_obstacles:
            self.add_obstacle(pos, radius)
        self.position.set_desired(self.target0)
        self.mode, self.frozen = 0, ()
        self._last: tuple | None = None
        self.trace.clear()

    def step(self) -> np.ndarray:
        p = self._p
        r, dt, qdot = self.robot, self.dt, self.qdot
        acc = p["level"] == "acceleration"
        r.update(self.q, qdot, with_jdot=acc)
        ev_pos = self.position.evaluate(r)
        ev_pt = self.pointing.evaluate(r)

        # the critical body point: the witness point on the link nearest to any obstacle
        dist = self.field.compute(r)
        d_all, nearest = dist.minimum()
        d_body = d_all[:-1]
        # without obstacles every distance is inf and there is no critical point
        crit = int(np.argmin(d_body)) if len(d_body) and np.isfinite(d_body).any() else -1
        d_minimal = float(d_body[crit]) if crit >= 0 else math.inf
        has_critical = d_minimal < p["eps2"]
        d_min_ee = float(d_all[-1])
        ee_rep_on = d_min_ee < p["eps_ee"]
        n_ee = dist.normal[-1, nearest[-1]] if ee_rep_on else None
        ev_ca = None
        if crit >= 0:
            # the relaxed avoidance task (TPM paper, eq. 29) on the witness point of the critical link
            body = self.bodies[crit]
            witness = dist.body_point[crit, nearest[crit]]
            oMf = r.data.oMf[body.frame_id]
            self.avoidance.set_point(body.frame_id, oMf.rotation.T @ (witness - oMf.translation))
            self.avoidance.set_repulsion(dist.normal[crit, nearest[crit]],
                                         repulsion_magnitude(d_minimal, **self.body_rep, cutoff=p["eps2"]))  # fmt: skip
            ev_ca = self.avoidance.evaluate(r)

        if p["controller"] == "tpm-paper":
            command, order, ca_priority, point_active = self._tpm_paper(
                ev_pos, ev_pt, ev_ca, has_critical, d_minimal, d_min_ee, n_ee, acc
            )
            self.mode, self.frozen = 0, ()
            w = math.nan
        else:
            command, order, w = self._set_based(ev_pos, ev_pt, ev_ca, d_minimal)
            ca_priority, point_active = 0, "pointing" in self.frozen
        if not np.all(np.isfinite(command)):
            raise FloatingPointError(f"controller returned a non-finite command {command.tolist()}")
        q_next, qdot_next, qddot = integrate_joints(self.q, qdot, command, dt, acc)

        pos = ev_pos.value
        e_norm = math.hypot(*ev_pos.error)
        row = self.trace.new_row()
        row[0] = self.t
        row[1:8], row[8:15], row[15:22], row[22:25] = self.q, qdot, qddot, pos
        row[25:] = (
            e_norm, math.degrees(math.acos(min(1.0, max(-1.0, float(ev_pt.value[0]))))), point_active,
            d_minimal if has_critical else math.nan, d_min_ee if ee_rep_on else math.nan,
            crit + 1 if has_critical else -1, ca_priority, ee_rep_on, w, self.mode,
        )  # fmt: skip
        # what status() reports, kept raw: its dictionaries and lists are built only when someone asks
        witness = None if crit < 0 else (dist.body_point[crit, nearest[crit]], dist.obstacle_point[crit, nearest[crit]])
        repulsion = None if ev_ca is None else self.avoidance.magnitude * self.avoidance.direction
        self._last = (order, e_norm, float(ev_pt.error[0]), d_minimal, d_min_ee, w,
                      crit if has_critical else -1, witness, repulsion)  # fmt: skip
        self.q, self.qdot, self.qddot = q_next, qdot_next, qddot
        self.k += 1
        return row

    def _solve(self, jac: list[np.ndarray], rhs: list[np.ndarray], null_term: np.ndarray | None) -> np.ndarray:
        solver = self._p["solver"]
        if solver == "tpm":
            return solvers.tpm(jac, rhs, null_space_term=null_term)
        x = SOLVERS[solver](jac, rhs)
        if null_term is not None:
            # (I - J^+ J) qdd_0 (TPM paper, eq. 14) for the other solvers too
            A = np.vstack(jac)
            x = x + null_term - solvers.pinv(A) @ (A @ null_term)
        return x

    def _tpm_paper(self, ev_pos, ev_pt, ev_ca, has_critical, d_minimal, d_min_ee, n_ee, acc):
        """The TPM paper's stack (Algorithm 1) and references at the chosen level."""
        p, qdot = self._p, self.qdot
        if acc:
            b_pos = p["Kd"] * (-(ev_pos.jacobian @ qdot)) + p["Kp"] * ev_pos.error - ev_pos.jdot_v
        else:
            b_pos = p["K_velocity"] * ev_pos.error
        ee_rep_on = n_ee is not None
        if ee_rep_on and self.enabled["avoidance"]:
            # TPM paper, eq. 30
            b_pos = b_pos + repulsion_magnitude(d_min_ee, **self.ee_rep, cutoff=p["eps_ee"]) * n_ee
        levels = {"position": (ev_pos.jacobian, b_pos)}
        point_active = self.pointing.is_active(ev_pt) and self.enabled["pointing"]
        if point_active:
            e = ev_pt.error
            b = (p["Krp"] * e - p["Krd"] * (ev_pt.jacobian @ qdot) - ev_pt.jdot_v) if acc else p["Krp"] * e
            levels["pointing"] = (ev_pt.jacobian, b)
        has_critical = has_critical and self.enabled["avoidance"] and ev_ca is not None
        if has_critical:
            task = self.avoidance
            levels["avoidance"] = (
                ev_ca.jacobian, task.acceleration_reference(ev_ca, qdot) if acc else task.velocity_reference(ev_ca)
            )
        d_ee_for_order = d_min_ee if ee_rep_on else p["eps_ee"] + 0.01
        if p["stack_policy"] == "algorithm1":
            order, ca_priority = algorithm1_order(has_critical, d_minimal, d_ee_for_order, point_active, p["eps1"])
        else:
            active = {"avoidance": has_critical, "pointing": point_active, "manipulability": False}
            order = user_order(self.order, self.enabled, active)
            ca_priority = _placement(order)
        if "position" not in order or not self.enabled["position"]:
            order = [o for o in order if o != "position"]
        jac = [levels[name][0] for name in order]
        rhs = [levels[name][1] for name in order]
        null_term = -p["Kdamp"] * qdot if acc else None
        if not jac:
            return (null_term if acc else np.zeros(7)), order, ca_priority, point_active
        return self._solve(jac, rhs, null_term), order, ca_priority, point_active

    def _set_based(self, ev_pos, ev_pt, ev_ca, d_minimal):
        """The set-based paper's scheme: srmtp over set-based avoidance, manipulability and pointing tasks."""
        p = self._p
        r = self.robot
        ev_w = self.manipulability.evaluate(r)
        w = float(ev_w.value[0])
        levels: list[EqualityLevel | SetBasedLevel] = []
        for name in self.order:
            if not self.enabled[name]:
                continue
            if name == "position":
                levels.append(EqualityLevel("position", ev_pos.jacobian, p["K_velocity"] * ev_pos.error))
            elif name == "pointing":
                levels.append(SetBasedLevel(self.sb["pointing"], float(ev_pt.value[0]), ev_pt.jacobian))
            elif name == "manipulability":
                levels.append(SetBasedLevel(self.sb["manipulability"], w, ev_w.jacobian))
            elif name == "avoidance" and ev_ca is not None:
                # d(distance)/dt = n . pdot of the witness point: the relaxed task's row is the distance's gradient
                levels.append(SetBasedLevel(self.sb["avoidance"], d_minimal, ev_ca.jacobian))
        if not levels:
            self.mode, self.frozen = 0, ()
            return np.zeros(7), [], w
        result = select_mode(levels, SOLVERS[p["solver"]])
        self.mode, self.frozen = result.mode, result.frozen
        order = [lv.name for lv in levels if isinstance(lv, EqualityLevel) or lv.name in result.frozen]
        return result.command, order, w

    def safe_command(self) -> None:
        """Brake: qddot = -Kdamp qdot (velocity level: stop)."""
        acc = self._p["level"] == "acceleration"
        brake = -self._p["Kdamp"] * self.qdot if acc else np.zeros(7)
        self.q, self.qdot, self.qddot = integrate_joints(self.q, self.qdot, brake, self.dt, acc)
        self.k += 1

    # ------------------------------------------------------------------ viewing
    def status(self) -> Status:
        r = self.robot
        r.update(self.q)
        fk = r.frame(self.ee_frame)
        if self._last is None:
            order, errors, critical, witness, repulsion = [], {}, -1, None, None
            d_minimal = d_min_ee = math.inf
        else:
            order, e_norm, e_pt, d_minimal, d_min_ee, w_last, critical, witness, repulsion = self._last
            errors = {"position": e_norm, "pointing": e_pt, "avoidance": d_minimal, "manipulability": w_last}
        kinds = {"position": "equality"} | {
            n: ("set-based" if self._p["controller"] == "set-based" else "equality")
            for n in ("avoidance", "pointing", "manipulability")
        }
        names = order + [n for n in self.order if n not in order]
        if self._p["controller"] == "tpm-paper":
            names = [n for n in names if n != "manipulability"]
        tasks = [TaskStatus(n, kinds[n], n in order, float(errors.get(n, math.nan)), self.enabled[n]) for n in names]
        w = float(self.manipulability.evaluate(r).value[0])
        return Status(
            t=self.t, q=self.q.copy(), qdot=self.qdot.copy(), ee_position=fk.position.copy(),
            ee_rotation=fk.rotation.copy(), target_position=self.position.desired.copy(), target_heading=None,
            manipulability=w, manipulability_bounds=(self._p["w_min"],), mode=self.mode, frozen=self.frozen,
            tasks=tasks,
            distances={"d_minimal": float(d_minimal), "d_min_ee": float(d_min_ee),
                       "active_cp": critical + 1 if critical >= 0 else -1},
            extras={"pointing_direction": self.pointing.direction.tolist(),
                    "half_angle_deg": self._p["half_angle_deg"],
                    "witness": None if witness is None else witness[0].tolist(),
                    "witness_obstacle": None if witness is None else witness[1].tolist(),
                    "repulsion": None if repulsion is None else repulsion.tolist(),
                    "controller": self._p["controller"]},
        )  # fmt: skip

    # ------------------------------------------------------------------ interaction
    def set_target(
        self, position: np.ndarray, heading: float | None = None, direction: np.ndarray | None = None
    ) -> None:
        if heading is not None:
            raise ValueError("target.heading does not apply to the LWR: give a pointing direction instead")
        pos = finite_array(position, (3,), "target.position")
        if np.linalg.norm(pos) > 1.5:
            raise ValueError(f"target.position {pos.tolist()} is out of reach (|p| > 1.5 m from the shoulder)")
        if direction is not None:
            self.pointing.set_direction(finite_array(direction, (3,), "target.direction"))
        self.position.set_desired(pos)

    def obstacles(self) -> list[dict[str, Any]]:
        return [{"id": str(o.id), "position": o.position.tolist(), "radius": o.radius} for o in self.field.obstacles]

    def add_obstacle(self, position: np.ndarray, radius: float) -> str:
        if len(self.field.obstacles) >= MAX_OBSTACLES:
            raise ValueError(f"at most {MAX_OBSTACLES} obstacles")
        pos = finite_array(position, (3,), "obstacle.position")
        rad = finite_number(radius, "obstacle.radius", low=0.0, high=1.0)
        oid = str(self._next_obstacle)
        self._next_obstacle += 1
        self.field.add_obstacle(Obstacle("sphere", pos, radius=rad, id=oid))
        return oid

    def move_obstacle(self, obstacle_id: str, position: np.ndarray | None, radius: float | None = None) -> None:
        ids = [str(o.id) for o in self.field.obstacles]
        if obstacle_id not in ids:
            raise ValueError(f"unknown obstacle id {obstacle_id!r}; obstacles are {ids}")
        pos = None if position is None else finite_array(position, (3,), "obstacle.position")
        rad = None if radius is None else finite_number(radius, "obstacle.radius", low=0.0, high=1.0)
        ob = self.field.obstacle(obstacle_id)
        if pos is not None:
            ob.set_pose(pos)
        if rad is not None:
            ob.set_radius(rad)

    def remove_obstacle(self, obstacle_id: str) -> None:
        ids = [str(o.id) for o in self.field.obstacles]
        if obstacle_id not in ids:
            raise ValueError(f"unknown obstacle id {obstacle_id!r}; obstacles are {ids}")
        self.field.remove_obstacle(obstacle_id)

    def params(self) -> dict[str, Any]:
        return dict(self._p)

    def param_choices(self) -> dict[str, tuple[str, ...]]:
        return {"controller": CONTROLLERS, "solver": tuple(SOLVERS), "level": LEVELS,
                "stack_policy": ("algorithm1", "user")}  # fmt: skip

    def set_params(self, values: Mapping[str, Any]) -> None:
        checked: dict[str, Any] = {}
        choices = self.param_choices()
        for key, value in values.items():
            if key not in self._p:
                raise ValueError(f"unknown parameter {key!r}; parameters are {sorted(self._p)}")
            if key in choices:
                if value not in choices[key]:
                    raise ValueError(f"{key} must be one of {choices[key]}, got {value!r}")
                checked[key] = value
            elif key == "half_angle_deg":
                checked[key] = finite_number(value, key, low=0.0, high=180.0)
            else:
                checked[key] = finite_number(value, key, low=0.0, high=1000.0)
        merged = {**self._p, **checked}
        if merged["controller"] == "set-based" and merged["level"] != "velocity":
            if "level" in checked:
                raise ValueError("the set-based controller runs at the velocity level only")
            merged["level"] = "velocity"
        if merged["eps1"] >= merged["eps2"]:
            raise ValueError(f"eps1 ({merged['eps1']}) must be below eps2 ({merged['eps2']})")
        self._p = merged
        self.pointing.set_half_angle(math.radians(merged["half_angle_deg"]))
        self.sb["pointing"].set_bounds(math.cos(self.pointing.half_angle), math.inf)
        self.sb["avoidance"].set_bounds(merged["eps1"], math.inf)
        self.sb["manipulability"].set_bounds(merged["w_min"], math.inf)

    def configure_tasks(self, order: list[str] | None = None, enabled: Mapping[str, bool] | None = None) -> None:
        if order is not None and sorted(order) != sorted(TASKS):
            raise ValueError(f"order must be a permutation of {list(TASKS)}, got {order}")
        if enabled is not None:
            unknown = [k for k in enabled if k not in TASKS]
            if unknown:
                raise ValueError(f"unknown task {unknown[0]!r}; tasks are {list(TASKS)}")
        if order is not None:
            self.order = list(order)
            if self._p["controller"] == "tpm-paper":
                self._p["stack_policy"] = "user"
        if enabled is not None:
            self.enabled.update({k: bool(v) for k, v in enabled.items()})
