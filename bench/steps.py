"""Control step cost: the whole `sim.step()` against a bench-side replica of its phases, in lockstep.

Two simulations of one scenario advance side by side from the same state: one through `sim.step()` (the whole
step, timed as one), the other through a replica here that calls the same library functions in phases
(kinematics, geometry, stack assembly, solve, integrate: trace row, status and state update), each timed. The two
alternate which goes first at every step; their states are compared after every step, so a replica that drifted
from the library's step would show as a non-zero state difference. `cpu_share` (process CPU time over wall time of
the loop) below 1 means other jobs took the CPU away during the measurement.
"""

from __future__ import annotations

import gc
import logging
import math
import time
from collections.abc import Callable
from functools import partial
from typing import Any, Protocol

import numpy as np

from bench.pose_posture import SrmtpPosePosture, target_rotation
from bench.report import us_stats
from tb_core import scenarios, solvers
from tb_core.lwr_simulation import LWRSimulation
from tb_core.repulsion import repulsion_magnitude
from tb_core.robot import point_jacobian
from tb_core.robots import load_lwr, planar_to_pin
from tb_core.solvers.set_based import EqualityLevel, SetBasedLevel, select_mode
from tb_core.stack_policy import algorithm1_order
from tb_core.usm_simulation import SET_BASED, USMSimulation

log = logging.getLogger(__name__)


class Phased(Protocol):
    """A controller whose step is the named methods called in order."""

    phases: tuple[str, ...]


def _nearest_direction(point: np.ndarray, obstacles: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """Unit vector from the nearest obstacle to the point (the scenarios' "nearest" direction rule)."""
    i = int(np.argmin(distances))
    return (point - obstacles[i]) / distances[i]


class LWRReplica:
    """`LWRSimulation.step` in phases, for the TPM paper's configuration of lwr-ellipse.

    Acceleration level, relaxed avoidance, backward-difference Jdot qdot, nearest-obstacle directions.
    """

    phases = ("kinematics", "geometry", "assembly", "solve", "integrate")

    def __init__(self, sim: LWRSimulation) -> None:
        setup = (sim.level, sim.avoidance, sim.jdot, sim.direction_rule, len(sim.obstacles_xyz) > 0)
        if setup != ("acceleration", "relaxed", "backward", "nearest", True):
            raise ValueError(f"{sim.name}: the replica covers lwr-ellipse's setup only, got {setup}")
        self.sim = sim
        self.q, self.qdot, self.k = sim.q0.copy(), sim.qdot0.copy(), 0
        self._prev: dict[str, Any] | None = None
        # (frame group, local offset) of every control point, in the order of the distances' rows
        self._cp_index = [(g, off) for g, (_, offsets) in enumerate(sim.control_points) for off in offsets]

    def kinematics(self) -> None:
        s, r = self.sim, self.sim.robot
        r.update(self.q, self.qdot)
        self.ev_pos, self.ev_pt = s.position.evaluate(r), s.pointing.evaluate(r)
        self.frames = [r.frame(fid) for fid, _ in s.control_points]
        self.C = np.concatenate([fk.position + offsets @ fk.rotation.T
                                 for fk, (_, offsets) in zip(self.frames, s.control_points, strict=True)])  # fmt: skip

    def geometry(self) -> None:
        s, O, C, p = self.sim, self.sim.obstacles_xyz, self.C, self.ev_pos.value
        D_all = np.linalg.norm(np.vstack((C, p))[:, None, :] - O, axis=2)  # as the step: points and EE at once
        D, d_ee_all = D_all[:-1], D_all[-1]
        d_cp = D.min(axis=1)
        self.crit = crit = int(np.argmin(d_cp))
        self.d_minimal = float(d_cp[crit])
        self.has_critical = self.d_minimal < s.eps2
        self.d_min_ee = float(d_ee_all.min())
        self.ee_rep_on = self.d_min_ee < s.eps_ee
        if self.ee_rep_on:
            self.ee_push = repulsion_magnitude(self.d_min_ee, **s.ee_rep) * _nearest_direction(p, O, d_ee_all)
        if self.has_critical:
            self.n = _nearest_direction(C[crit], O, D[crit])
            self.rep = repulsion_magnitude(self.d_minimal, **s.body_rep)

    def assembly(self) -> None:
        s, dt, qdot = self.sim, self.sim.dt, self.qdot
        p_d, pd_d, pdd_d = s.desired(self.k * dt)
        self.p_d = p_d
        ev_pos, ev_pt = self.ev_pos, self.ev_pt
        J_pos, J_rp, prev = ev_pos.jacobian, ev_pt.jacobian, self._prev
        if prev is None:
            jd_pos, jd_rp = np.zeros(3), np.zeros(1)
        else:
            jd_pos = (J_pos - prev["J_pos"]) / dt @ qdot
            jd_rp = (J_rp - prev["J_rp"]) / dt @ qdot
        self._prev = {"J_pos": J_pos, "J_rp": J_rp, "frames": self.frames}
        b_pos = pdd_d + s.Kd * (pd_d - J_pos @ qdot) + s.Kp * (p_d - ev_pos.value) - jd_pos
        if self.ee_rep_on:
            b_pos = b_pos + self.ee_push  # TPM paper, eq. 30
        levels = {"position": (J_pos, b_pos)}
        self.e_pt = float(ev_pt.error[0])
        self.point_active = s.pointing.is_active(ev_pt)
        if self.point_active:
            levels["pointing"] = (J_rp, np.array([s.Krp * self.e_pt]) - s.Krd * (J_rp @ qdot) - jd_rp)
        if self.has_critical:
            group, offset = self._cp_index[self.crit]
            fk = self.frames[group]
            J_crit = point_jacobian(fk.jacobian, fk.rotation @ offset)
            if prev is None:
                jd_crit = np.zeros(3)
            else:
                fk_prev = prev["frames"][group]
                jd_crit = (J_crit - point_jacobian(fk_prev.jacobian, fk_prev.rotation @ offset)) / dt @ qdot
            levels["avoidance"] = ((self.n @ J_crit)[None, :], np.array([self.rep - self.n @ jd_crit]))  # eq. 29
        d_ee_for_order = self.d_min_ee if self.ee_rep_on else s.d_ee_absent
        self.order, self.ca_priority = algorithm1_order(
            self.has_critical, self.d_minimal, d_ee_for_order, self.point_active, s.eps1
        )
        self.jac = [levels[name][0] for name in self.order]
        self.rhs = [levels[name][1] for name in self.order]

    def solve(self) -> None:
        s = self.sim
        self.qddot = solvers.tpm(self.jac, self.rhs, null_space_term=-s.Kdamp * self.qdot, eps=s.tpm_eps,
                                 lambda_max=s.tpm_lambda_max)  # fmt: skip
        if not np.isfinite(self.qddot).all():
            raise FloatingPointError(f"TPM returned a non-finite command {self.qddot.tolist()}")

    def integrate(self) -> None:
        s, dt, p = self.sim, self.sim.dt, self.ev_pos.value
        crit = self.crit + 1 if self.has_critical else -1
        row = s.trace.new_row()
        row[0] = self.k * dt
        row[1:8], row[8:15], row[15:22], row[22:25] = self.q, self.qdot, self.qddot, p
        e_norm = math.dist(self.p_d, p)
        row[25:] = (
            e_norm, math.degrees(math.acos(min(1.0, max(-1.0, float(self.ev_pt.value[0]))))), self.point_active,
            self.d_minimal if self.has_critical else math.nan, self.d_min_ee if self.ee_rep_on else math.nan,
            crit, self.ca_priority, self.ee_rep_on,
        )  # fmt: skip
        self.status = {
            "order": self.order, "errors": {"position": e_norm, "pointing": self.e_pt,
                                             "avoidance": self.d_minimal if self.has_critical else math.nan},
            "distances": {"d_minimal": self.d_minimal, "d_min_ee": self.d_min_ee, "active_cp": crit},
            "p_d": self.p_d, "control_points": self.C, "critical": self.crit if self.has_critical else -1,
        }  # fmt: skip
        self.q = self.q + self.qdot * dt + 0.5 * self.qddot * dt * dt
        self.qdot = self.qdot + self.qddot * dt
        self.k += 1


class USMReplica:
    """`USMSimulation.step` in phases: srmtp under the set-based mode selection, setpoints on a schedule."""

    phases = ("kinematics", "assembly", "solve", "integrate")

    def __init__(self, sim: USMSimulation) -> None:
        setup = (sim.solver_name, sim.smoothing, sim.interactive)
        if setup != ("srmtp", 0.0, False):
            raise ValueError(f"{sim.name}: the replica covers srmtp, no smoothing, scheduled setpoints; got {setup}")
        self.sim = sim
        self.xi, self.zeta, self.k = sim.xi0.copy(), np.zeros(7), 0
        self._next_setpoint = 0
        self.mode_switches, self._last_mode = 0, None

    def kinematics(self) -> None:
        s, r = self.sim, self.sim.robot
        # the setpoint schedule first: the tasks' errors read it
        while self._next_setpoint < len(s.setpoints) and self.k >= round(s.setpoints[self._next_setpoint][0] / s.dt):
            sp = s.setpoints[self._next_setpoint][1]
            s.ee_position.set_desired(sp[:2])
            s.ee_heading.set_desired(sp[2])
            self._next_setpoint += 1
        r.update(planar_to_pin(self.xi))
        self.stack = s.active_stack()
        self.ev_pos, self.ev_head = s.ee_position.evaluate(r), s.ee_heading.evaluate(r)
        self.ev_sigma = s.manipulability.evaluate(r)
        self.ev_base = s.base.evaluate(r) if "base" in self.stack else None

    def assembly(self) -> None:
        s, sigma = self.sim, float(self.ev_sigma.value[0])
        self.sigma = sigma
        levels: list[EqualityLevel | SetBasedLevel] = []
        errors: dict[str, float] = {}
        for name in self.stack:
            if name == "ee":
                J = np.vstack((self.ev_pos.jacobian, self.ev_head.jacobian))
                rate = np.concatenate((s.ee_position.velocity_reference(self.ev_pos),
                                       s.ee_heading.velocity_reference(self.ev_head)))  # fmt: skip
                levels.append(EqualityLevel("ee", J, rate))
                errors["ee"] = float(np.linalg.norm(self.ev_pos.error))
            elif name == "base":
                ev = self.ev_base
                levels.append(EqualityLevel("base", ev.jacobian, s.base.velocity_reference(ev)))
                errors["base"] = float(np.linalg.norm(ev.error))
            else:
                levels.append(SetBasedLevel(s.sigma_tasks[name], sigma, self.ev_sigma.jacobian))
                errors[name] = max(0.0, s.sigma_tasks[name].lower - sigma)
        self.levels, self.errors = levels, errors

    def solve(self) -> None:
        self.result = select_mode(self.levels, partial(solvers.srmtp, cache={})) if self.levels else None
        self.command = np.zeros(7) if self.result is None else self.result.command
        if not np.all(np.isfinite(self.command)):
            raise FloatingPointError(f"solver returned a non-finite velocity {self.command.tolist()}")

    def integrate(self) -> None:
        s, res = self.sim, self.result
        mode, frozen = (0, ()) if res is None else (res.mode, res.frozen)
        if self._last_mode is not None and mode != self._last_mode:
            self.mode_switches += 1
        self._last_mode = mode
        self.last_levels = [(n, "set-based" if n in SET_BASED else "equality", n not in SET_BASED or n in frozen,
                             self.errors[n]) for n in self.stack]  # fmt: skip
        p = s.robot.frame(s.ee_position.frame_id).position
        row = s.trace.new_row()
        row[0] = self.k * s.dt
        row[1:8] = self.xi
        row[8:] = (
            p[0], p[1], self.ev_head.value[0], math.hypot(*self.ev_pos.error), self.ev_head.error[0], self.sigma,
            mode, self.mode_switches, "sigma_a" in frozen, "sigma_b" in frozen,
        )  # fmt: skip
        zeta, psi = self.command, self.xi[2]
        self.zeta = zeta
        u, v, w = zeta[:3]
        c, sn = math.cos(psi), math.sin(psi)
        self.xi = self.xi + s.dt * np.concatenate(([c * u - sn * v, sn * u + c * v, w], zeta[3:]))
        self.k += 1


def lockstep(
    whole: Callable[[], object], replica: Phased, state_diff: Callable[[], float], n_steps: int, warmup: int
) -> dict[str, Any]:
    """Time `whole()` and the replica's phases step by step, alternating which runs first; stats after warm-up."""
    clock = time.perf_counter_ns
    calls = [getattr(replica, name) for name in replica.phases]
    n = n_steps - warmup
    whole_ns = np.empty(n, dtype=np.int64)
    phase_ns = np.empty((n, len(calls)), dtype=np.int64)
    row = np.empty(len(calls), dtype=np.int64)
    max_diff = 0.0

    def run_replica() -> None:
        t = clock()
        for i, call in enumerate(calls):
            call()
            t_next = clock()
            row[i] = t_next - t
            t = t_next

    gc.collect()
    cpu0, wall0 = time.process_time_ns(), clock()
    for k in range(n_steps):
        if k % 2:
            run_replica()
        t0 = clock()
        whole()
        t_whole = clock() - t0
        if not k % 2:
            run_replica()
        max_diff = max(max_diff, state_diff())
        if k >= warmup:
            whole_ns[k - warmup] = t_whole
            phase_ns[k - warmup] = row
    cpu_share = (time.process_time_ns() - cpu0) / (clock() - wall0)
    step_med, step_p99 = us_stats(whole_ns)
    replica_med, replica_p99 = us_stats(phase_ns.sum(axis=1))
    stats = [us_stats(phase_ns[:, i]) for i in range(len(calls))]
    return {
        "steps": n,
        "warmup": warmup,
        "step_us_median": step_med,
        "step_us_p99": step_p99,
        "phases_us_median": {name: s[0] for name, s in zip(replica.phases, stats, strict=True)},
        "phases_us_p99": {name: s[1] for name, s in zip(replica.phases, stats, strict=True)},
        "replica_us_median": replica_med,
        "replica_us_p99": replica_p99,
        "replica_over_step": replica_med / step_med,
        "replica_max_state_diff": max_diff,
        "cpu_share": cpu_share,
    }


def _scenario_pair(name: str, n_steps: int, warmup: int) -> dict[str, Any]:
    whole, twin = scenarios.load(name), scenarios.load(name)
    replica = LWRReplica(twin) if isinstance(twin, LWRSimulation) else USMReplica(twin)

    def state_diff() -> float:
        return float(np.abs(_state(whole) - _state(replica)).max())

    n = min(n_steps, whole.n_steps)  # past n_steps the trace would grow: an allocation the run never makes
    log.info("%s: %d steps in lockstep with the replica", name, n)
    return lockstep(whole.step, replica, state_diff, n, min(warmup, n // 10))


def _state(x: object) -> np.ndarray:
    """Configuration of a simulation or replica: q of the LWR, xi of the swimming manipulator."""
    return x.xi if isinstance(x, USMSimulation | USMReplica) else x.q


def _pose_posture_pair(n_steps: int, warmup: int) -> dict[str, Any]:
    robots = load_lwr(), load_lwr()
    rotation_d = target_rotation(robots[0].model)
    whole, replica = (SrmtpPosePosture(r, rotation_d) for r in robots)

    def state_diff() -> float:
        return float(np.abs(whole.q - replica.q).max())

    log.info("lwr-pose-posture: %d steps in lockstep", n_steps)
    return lockstep(whole.step, replica, state_diff, n_steps, warmup)


STEP_NAMES = ("lwr-ellipse", "usm-case4", "lwr-pose-posture")


def run(quick: bool) -> dict[str, dict[str, Any]]:
    """Step figures of lwr-ellipse, usm-case4 and the srmtp pose + posture LWR."""
    warmup = 200
    return {
        "lwr-ellipse": _scenario_pair("lwr-ellipse", 3000 if quick else 18850, warmup),
        "usm-case4": _scenario_pair("usm-case4", 1500 if quick else 6001, warmup),
        "lwr-pose-posture": _pose_posture_pair(1000 if quick else 4000, warmup),
    }
