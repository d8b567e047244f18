"""The TPM paper's simulation (section IV-A): the KUKA LWR IV tracks an ellipse, points along x and avoids three
point obstacles, with task priorities assigned by Algorithm 1 and solved by the Task Priority Matrix.

Levels: "acceleration" (TPM paper, eq. 14 with the null-space damping of eq. 15) or "velocity" (eq. 7).
Avoidance: "relaxed" (1 row along the repulsion direction, eq. 29) or "3d" (eq. 28).
Jdot qdot: "backward" differences of the Jacobians between steps, as the authors' simulation does, or "analytic"
(pinocchio's Jacobian time variation): a different discretisation, so the trace departs from the published one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from tb_core.repulsion import mean_direction, repulsion_magnitude
from tb_core.robot import point_jacobian
from tb_core.robots import LWR_EE_FRAME, load_lwr
from tb_core.simulation import Simulation, Status, TaskStatus, integrate_joints
from tb_core.solvers.tpm import tpm
from tb_core.stack_policy import algorithm1_order
from tb_core.tasks import FramePositionTask, PointingTask
from tb_core.validation import finite_array, finite_number


class LWRSimulation(Simulation):
    """One run of the TPM paper's experiment, configured by a scenario file of kind "lwr-tpm"."""

    def __init__(self, config: Mapping[str, Any]) -> None:
        self._configure(config)
        self.level = _choice(config, "level", ("acceleration", "velocity"))
        self.avoidance = _choice(config, "avoidance", ("relaxed", "3d"))
        self.jdot = _choice(config, "jdot", ("backward", "analytic"))
        self.direction_rule = _choice(config, "direction_rule", ("nearest", "mean"))
        self.robot = r = load_lwr()
        self.q0 = finite_array(config["q0"], (7,), "q0")
        self.qdot0 = finite_array(config["qdot0"], (7,), "qdot0")
        path = config["path"]
        self.path_center = finite_array(path["center"], (3,), "path.center")
        self.path_cos = finite_array(path["cos"], (3,), "path.cos")
        self.path_sin = finite_array(path["sin"], (3,), "path.sin")
        self.path_omega = finite_number(path["omega"], "path.omega")
        self.obstacles_xyz = np.array([finite_array(o, (3,), "obstacle") for o in config["obstacles"]]).reshape(-1, 3)
        g = config["gains"]
        self.Kp, self.Kd = finite_number(g["Kp"], "gains.Kp"), finite_number(g["Kd"], "gains.Kd")
        self.Krp, self.Krd = finite_number(g["Krp"], "gains.Krp"), finite_number(g["Krd"], "gains.Krd")
        self.Kdamp = finite_number(g["Kdamp"], "gains.Kdamp")
        pt = config["pointing"]
        self.pointing = PointingTask(
            "pointing", r, LWR_EE_FRAME, pt["direction"], math.radians(pt["half_angle_deg"]), mode=pt["mode"]
        )
        self.position = FramePositionTask("position", r, LWR_EE_FRAME, self.path_center)
        # control points grouped by frame (in order), so that each frame's points are computed at once
        self.control_points: list[tuple[int, np.ndarray]] = []
        for cp in config["control_points"]:
            fid = r.frame_id(cp["frame"])
            offset = finite_array(cp["offset"], (3,), "control_points.offset")
            if self.control_points and self.control_points[-1][0] == fid:
                self.control_points[-1] = (fid, np.vstack((self.control_points[-1][1], offset)))
            else:
                self.control_points.append((fid, offset[None, :]))
        # control point i -> (its frame group, its offset)
        self._cp_index = [(group, offset) for group, (_, offsets) in enumerate(self.control_points)
                          for offset in offsets]  # fmt: skip
        self.body_rep = {k: float(v) for k, v in config["body_repulsion"].items()}
        self.ee_rep = {k: float(v) for k, v in config["ee_repulsion"].items()}
        self.eps1, self.eps2 = float(config["eps1"]), float(config["eps2"])
        self.eps_ee = float(config["eps_ee"])
        # one turn of the desired path, for viewers
        self._path_points = np.array([self.desired(t)[0] for t in np.linspace(0, 2 * np.pi / self.path_omega, 120)])
        self.d_ee_absent = float(config["d_ee_absent"])
        self.tpm_eps = float(config["tpm"]["eps"])
        self.tpm_lambda_max = float(config["tpm"]["lambda_max"])
        super().__init__()
        self.reset()

    @property
    def columns(self) -> tuple[str, ...]:
        return (
            "t",
            *(f"q{i}" for i in range(1, 8)),
            *(f"qd{i}" for i in range(1, 8)),
            *(f"qdd{i}" for i in range(1, 8)),
            "px", "py", "pz", "e_norm", "alpha_deg", "point_active", "d_minimal", "d_min_ee", "active_cp",
            "ca_priority", "ee_rep_active",
        )  # fmt: skip

    def reset(self) -> None:
        self.k = 0
        self.q = self.q0.copy()
        self.qdot = self.qdot0.copy()
        self.qddot = np.zeros(7)
        self._prev: dict[str, np.ndarray] | None = None
        self._last: tuple | None = None
        self.trace.clear()

    def desired(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """p_d, pd_d and pdd_d of the ellipse at time t."""
        w = self.path_omega
        c, s = math.cos(w * t), math.sin(w * t)
        # per axis in plain floats: three small arrays instead of a dozen numpy operations
        axes = zip(self.path_center.tolist(), self.path_cos.tolist(), self.path_sin.tolist(), strict=True)
        rows = [(p0 + a * c + b * s, w * (b * c - a * s), -w * w * (a * c + b * s)) for p0, a, b in axes]
        p, pd, pdd = (np.array(col) for col in zip(*rows, strict=True))
        return p, pd, pdd

    # ------------------------------------------------------------------ one step
    def step(self) -> np.ndarray:
        r, dt, qdot = self.robot, self.dt, self.qdot
        analytic = self.jdot == "analytic"
        r.update(self.q, qdot, with_jdot=analytic)
        t = self.t
        p_d, pd_d, pdd_d = self.desired(t)
        ev_pos = self.position.evaluate(r)
        ev_pt = self.pointing.evaluate(r)
        p, J_pos, J_rp = ev_pos.value, ev_pos.jacobian, ev_pt.jacobian
        # control points: positions of all, Jacobians (from their frames' Jacobians) only for the critical one
        frames = [r.frame(fid) for fid, _ in self.control_points]
        C = np.concatenate([fk.position + offsets @ fk.rotation.T
                            for fk, (_, offsets) in zip(frames, self.control_points, strict=True)])  # fmt: skip

        # Jdot qdot terms: backward differences of the Jacobians between steps (every task's, stacked or not)
        prev = self._prev
        if analytic:
            jd_pos, jd_rp = ev_pos.jdot_v, ev_pt.jdot_v
        elif prev is None:
            jd_pos, jd_rp = np.zeros(3), np.zeros(1)
        else:
            jd_pos = (J_pos - prev["J_pos"]) / dt @ qdot
            jd_rp = (J_rp - prev["J_rp"]) / dt @ qdot
        self._prev = {"J_pos": J_pos, "J_rp": J_rp, "frames": frames}

        # distances (TPM paper, eqs. 22 and 31), repulsion (eq. 23) and directions (nearest, or eqs. 25-26)
        O = self.obstacles_xyz
        # the control points and the EE (last row) against every obstacle at once
        points = np.vstack((C, p))
        D_all = np.linalg.norm(points[:, None, :] - O, axis=2) if len(O) else np.full((len(points), 1), np.inf)
        D, d_ee_all = D_all[:-1], D_all[-1]
        d_cp = D.min(axis=1)
        crit = int(np.argmin(d_cp))  # lowest index on a tie
        d_minimal = float(d_cp[crit])
        has_critical = d_minimal < self.eps2
        d_min_ee = float(d_ee_all.min())
        ee_rep_on = d_min_ee < self.eps_ee

        acc = self.level == "acceleration"
        pdot = J_pos @ qdot
        if acc:
            b_pos = pdd_d + self.Kd * (pd_d - pdot) + self.Kp * (p_d - p) - jd_pos
        else:
            b_pos = pd_d + self.Kp * (p_d - p)
        if ee_rep_on:
            # TPM paper, eq. 30: the EE repulsion adds to the EE position task
            n_ee = self._direction(p, d_ee_all, self.eps_ee)
            b_pos = b_pos + repulsion_magnitude(d_min_ee, **self.ee_rep) * n_ee
        levels: dict[str, tuple[np.ndarray, np.ndarray]] = {"position": (J_pos, b_pos)}

        e_pt = float(ev_pt.error[0])
        point_active = self.pointing.is_active(ev_pt)
        if point_active:
            b_pt = np.array([self.Krp * e_pt])
            if acc:
                b_pt = b_pt - self.Krd * (J_rp @ qdot) - jd_rp
            levels["pointing"] = (J_rp, b_pt)

        if has_critical:
            n = self._direction(C[crit], D[crit], self.eps2)
            rep = repulsion_magnitude(d_minimal, **self.body_rep)
            group, offset = self._cp_index[crit]
            fk = frames[group]
            if analytic:
                _, J_crit, jd_crit = r.point(self.control_points[group][0], offset)
            else:
                J_crit = point_jacobian(fk.jacobian, fk.rotation @ offset)
                if prev is None:
                    jd_crit = np.zeros(3)
                else:
                    # the point critical now, at the previous configuration: its Jacobian from that step's frame
                    fk_prev = prev["frames"][group]
                    J_prev = point_jacobian(fk_prev.jacobian, fk_prev.rotation @ offset)
                    jd_crit = (J_crit - J_prev) / dt @ qdot
            if self.avoidance == "relaxed":  # eq. 29
                A_ca = (n @ J_crit)[None, :]
                b_ca = np.array([rep - (n @ jd_crit if acc else 0.0)])
            else:  # eq. 28
                A_ca = J_crit
                b_ca = rep * n - (jd_crit if acc else 0.0)
            levels["avoidance"] = (A_ca, b_ca)

        d_ee_for_order = d_min_ee if ee_rep_on else self.d_ee_absent
        order, ca_priority = algorithm1_order(
            has_critical, d_minimal, d_ee_for_order, point_active, self.eps1
        )
        jac = [levels[name][0] for name in order]
        rhs = [levels[name][1] for name in order]
        null_term = -self.Kdamp * qdot if acc else None
        command = tpm(jac, rhs, null_space_term=null_term, eps=self.tpm_eps, lambda_max=self.tpm_lambda_max,
                      validate=False)  # fmt: skip
        if not math.isfinite(command.sum()):  # a NaN or an inf anywhere makes the sum non-finite
            raise FloatingPointError(f"TPM returned a non-finite command {command.tolist()}")
        q_next, qdot_next, qddot = integrate_joints(self.q, qdot, command, dt, acc)

        row = self.trace.new_row()
        row[0] = t
        row[1:8], row[8:15], row[15:22], row[22:25] = self.q, qdot, qddot, p
        e_norm = math.dist(p_d, p)
        row[25:] = (
            e_norm, math.degrees(math.acos(min(1.0, max(-1.0, float(ev_pt.value[0]))))), point_active,
            d_minimal if has_critical else math.nan, d_min_ee if ee_rep_on else math.nan,
            crit + 1 if has_critical else -1, ca_priority, ee_rep_on,
        )  # fmt: skip
        # what status() reports, kept raw: the dictionaries are built only when someone asks
        self._last = (order, e_norm, e_pt, d_minimal, d_min_ee, crit if has_critical else -1, p_d, C,
                      rep * n if has_critical else None)  # fmt: skip

        self.q, self.qdot, self.qddot = q_next, qdot_next, qddot
        self.k += 1
        return row

    def _direction(self, point: np.ndarray, distances: np.ndarray, surveillance: float) -> np.ndarray:
        """Unit repulsion direction of a point: from its nearest obstacle, or the mean of eqs. 25-26."""
        if self.direction_rule == "nearest":
            i = int(np.argmin(distances))
            return (point - self.obstacles_xyz[i]) / distances[i]
        return mean_direction(distances, (point - self.obstacles_xyz) / distances[:, None], surveillance)

    def safe_command(self) -> None:
        """Brake: qddot = -Kdamp qdot (velocity level: stop)."""
        acc = self.level == "acceleration"
        brake = -self.Kdamp * self.qdot if acc else np.zeros(7)
        self.q, self.qdot, self.qddot = integrate_joints(self.q, self.qdot, brake, self.dt, acc)
        self._prev = None
        self.k += 1

    def status(self) -> Status:
        r = self.robot
        r.update(self.q)
        fk = r.frame(self.position.frame_id)
        if self._last is None:
            order, errors, distances, crit, C, rep = ["position"], {}, {}, -1, None, None
            p_d = self.desired(self.t)[0]
        else:
            order, e_norm, e_pt, d_minimal, d_min_ee, crit, p_d, C, rep = self._last
            errors = {"position": e_norm, "pointing": e_pt, "avoidance": d_minimal if crit >= 0 else math.nan}
            distances = {"d_minimal": d_minimal, "d_min_ee": d_min_ee, "active_cp": crit + 1}
        tasks = [TaskStatus(n, "equality", n in order, float(errors.get(n, math.nan)))
                 for n in order + [n for n in ("position", "pointing", "avoidance") if n not in order]]  # fmt: skip
        return Status(
            t=self.t, q=self.q.copy(), qdot=self.qdot.copy(), ee_position=fk.position.copy(),
            ee_rotation=fk.rotation.copy(), target_position=np.asarray(p_d).copy(), target_heading=None,
            manipulability=math.nan, manipulability_bounds=(), mode=0, frozen=(), tasks=tasks,
            distances=distances,
            extras={"critical": crit, "path": self._path_points.tolist(),
                    "control_points": None if C is None else C.tolist(),
                    "repulsion": None if rep is None else rep.tolist()},
        )  # fmt: skip

    def obstacles(self) -> list[dict[str, Any]]:
        return [{"id": str(i), "position": o.tolist(), "radius": 0.0} for i, o in enumerate(self.obstacles_xyz)]


def _choice(config: Mapping[str, Any], key: str, allowed: tuple[str, ...]) -> str:
    value = config.get(key, allowed[0])
    if value not in allowed:
        raise ValueError(f"{key} must be one of {allowed}, got {value!r}")
    return value
