"""Set-based singularity avoidance on the swimming manipulator (set-based paper, sections IV-V).

State xi = (x_b, y_b, psi_b, q1..q4), velocity zeta = (u, v, r, qd1..qd4), (u, v) in the base frame. Each step
evaluates the tasks once, runs the set-based mode selection over the chosen solver (srmtp, set-based paper eq. 7,
by default) and integrates xi by explicit Euler through J_xi (set-based paper, eq. 1):
x_b += dt (cos psi u - sin psi v), y_b += dt (sin psi u + cos psi v), psi_b += dt r, q += dt qd.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import partial
from typing import Any

import numpy as np

from tb_core import solvers
from tb_core.robots import USM_EE_FRAME, load_usm, planar_to_pin
from tb_core.simulation import Simulation, Status, TaskStatus
from tb_core.solvers.set_based import EqualityLevel, SetBasedLevel, select_mode
from tb_core.tasks import (
    BasePositionTask,
    FramePositionTask,
    ManipulabilityTask,
    PlanarHeadingTask,
    SetBasedTask,
)
from tb_core.validation import finite_array, finite_number

SOLVERS = {"srmtp": solvers.srmtp, "recursive": solvers.recursive, "tpm": solvers.tpm}
TASK_NAMES = ("ee", "base", "sigma_a", "sigma_b")
SET_BASED = ("sigma_a", "sigma_b")
# the base swims, but a target further than this is a typo rather than a destination
TARGET_RANGE = 50.0


class USMSimulation(Simulation):
    """The swimming manipulator with an EE pose task, a base position task and set-based manipulability tasks."""

    columns = (
        "t", "x_b", "y_b", "psi_b", "q1", "q2", "q3", "q4", "x_e", "y_e", "psi_e", "e_pos", "e_heading",
        "manipulability", "mode", "mode_switches", "sigma_a_frozen", "sigma_b_frozen",
    )  # fmt: skip

    def __init__(self, config: Mapping[str, Any]) -> None:
        self._configure(config)
        self.robot = load_usm()
        self.xi0 = finite_array(config["initial"], (7,), "initial")
        self.setpoints = sorted(
            (finite_number(s[0], "setpoints.t", low=0.0), finite_array(s[1:], (3,), "setpoint")) for s in
            config["setpoints"]
        )  # fmt: skip
        self.solver_name = config.get("solver", "srmtp")
        if self.solver_name not in SOLVERS:
            raise ValueError(f"solver must be one of {sorted(SOLVERS)}, got {self.solver_name!r}")
        self.smoothing = finite_number(config.get("smoothing", 0.0), "smoothing", low=0.0, high=1.0)
        gains = config["gains"]
        r = self.robot
        self.ee_position = FramePositionTask("ee", r, USM_EE_FRAME, self.setpoints[0][1][:2], axes=(0, 1),
                                             gain=gains["ee"])  # fmt: skip
        self.ee_heading = PlanarHeadingTask("ee_heading", r, USM_EE_FRAME, self.setpoints[0][1][2], gain=gains["ee"])
        self.base = BasePositionTask("base", r, config["base_home"], axes=(0, 1), gain=gains["base"])
        bounds = config["bounds"]
        self.manipulability = ManipulabilityTask("sigma", r, USM_EE_FRAME, rows=(0, 1, 5), measure="w2")
        self.sigma_tasks = {
            name: SetBasedTask(
                ManipulabilityTask(name, r, USM_EE_FRAME, rows=(0, 1, 5), measure="w2", gain=gains[name]),
                lower=bounds[name],
            )
            for name in SET_BASED
        }
        self.stack = list(config["stack"])
        unknown = [n for n in self.stack if n not in TASK_NAMES]
        if unknown or len(set(self.stack)) != len(self.stack):
            raise ValueError(f"stack must list distinct tasks from {TASK_NAMES}, got {self.stack}")
        self.enabled = dict.fromkeys(TASK_NAMES, True)
        self.interactive = bool(config.get("interactive", False))
        super().__init__()
        self.reset()

    # ------------------------------------------------------------------ stepping
    def reset(self) -> None:
        self.k = 0
        self.xi = self.xi0.copy()
        self.zeta = np.zeros(7)
        self.mode = 0
        self.frozen: tuple[str, ...] = ()
        self.mode_switches = 0
        self._last_mode: int | None = None
        self._next_setpoint = 0
        self._last_step: dict[str, tuple[bool, float]] = {}
        self.trace.clear()
        if not self.interactive:
            self._apply_setpoints()
        self.robot.update(planar_to_pin(self.xi))

    def _apply_setpoints(self) -> None:
        # each setpoint applies from step round(t / dt)
        while self._next_setpoint < len(self.setpoints):
            t_sp, sp = self.setpoints[self._next_setpoint]
            if self.k < round(t_sp / self.dt):
                break
            self.ee_position.set_desired(sp[:2])
            self.ee_heading.set_desired(sp[2])
            self._next_setpoint += 1

    def active_stack(self) -> list[str]:
        return [n for n in self.stack if self.enabled[n]]

    def step(self) -> np.ndarray:
        if not self.interactive:
            self._apply_setpoints()
        r = self.robot
        r.update(planar_to_pin(self.xi))
        ev_pos = self.ee_position.evaluate(r)
        ev_head = self.ee_heading.evaluate(r)
        ev_sigma = self.manipulability.evaluate(r)
        sigma = float(ev_sigma.value[0])
        levels: list[EqualityLevel | SetBasedLevel] = []
        errors: dict[str, float] = {}
        for name in self.active_stack():
            if name == "ee":
                J = np.vstack((ev_pos.jacobian, ev_head.jacobian))
                rate = np.concatenate((self.ee_position.velocity_reference(ev_pos),
                                       self.ee_heading.velocity_reference(ev_head)))  # fmt: skip
                levels.append(EqualityLevel("ee", J, rate))
                errors["ee"] = float(np.linalg.norm(ev_pos.error))
            elif name == "base":
                ev = self.base.evaluate(r)
                levels.append(EqualityLevel("base", ev.jacobian, self.base.velocity_reference(ev)))
                errors["base"] = float(np.linalg.norm(ev.error))
            else:
                # sigma_a and sigma_b share the measure and its Jacobian (set-based paper, section V-D)
                levels.append(SetBasedLevel(self.sigma_tasks[name], sigma, ev_sigma.jacobian))
                errors[name] = max(0.0, self.sigma_tasks[name].lower - sigma)
        solver = SOLVERS[self.solver_name]
        if solver is solvers.srmtp:
            # the modes share levels: reuse their pseudo-inverses and null spaces within this step
            solver = partial(solvers.srmtp, cache={}, validate=False)
        result = select_mode(levels, solver) if levels else None
        zeta = np.zeros(7) if result is None else result.command
        if not np.all(np.isfinite(zeta)):
            raise FloatingPointError(f"solver returned a non-finite velocity {zeta.tolist()}")
        if self.smoothing > 0:
            # optional first-order filter of the reference against mode chattering (set-based paper, section V-B)
            zeta = self.smoothing * self.zeta + (1.0 - self.smoothing) * zeta
        self.mode = 0 if result is None else result.mode
        self.frozen = () if result is None else result.frozen
        if self._last_mode is not None and self.mode != self._last_mode:
            self.mode_switches += 1
        self._last_mode = self.mode
        # task -> (in the stack this step, error), for status()
        self._last_step = {n: (n not in SET_BASED or n in self.frozen, errors[n]) for n in errors}
        p = r.frame(self.ee_position.frame_id).position
        row = self.trace.new_row()
        row[0] = self.t
        row[1:8] = self.xi
        row[8:] = (
            p[0], p[1], ev_head.value[0], math.hypot(*ev_pos.error), ev_head.error[0], sigma, self.mode,
            self.mode_switches, "sigma_a" in self.frozen, "sigma_b" in self.frozen,
        )  # fmt: skip
        self._integrate(zeta)
        return row

    def _integrate(self, zeta: np.ndarray) -> None:
        self.zeta = zeta
        psi = self.xi[2]
        u, v, w = zeta[:3]
        c, s = math.cos(psi), math.sin(psi)
        self.xi = self.xi + self.dt * np.concatenate(([c * u - s * v, s * u + c * v, w], zeta[3:]))
        self.k += 1

    def safe_command(self) -> None:
        self._integrate(np.zeros(7))

    # ------------------------------------------------------------------ viewing
    def status(self) -> Status:
        r = self.robot
        r.update(planar_to_pin(self.xi))
        fk = r.frame(self.ee_position.frame_id)
        sigma = float(self.manipulability.evaluate(r).value[0])
        # the stack as configured now (disabled tasks too), with the activity and error of the last step
        tasks = []
        for n in self.stack:
            active, error = self._last_step.get(n, (False, math.nan))
            kind = "set-based" if n in SET_BASED else "equality"
            tasks.append(TaskStatus(n, kind, self.enabled[n] and active, error, self.enabled[n]))
        return Status(
            t=self.t,
            q=self.xi.copy(),
            qdot=self.zeta.copy(),
            ee_position=fk.position.copy(),
            ee_rotation=fk.rotation.copy(),
            target_position=np.array([*self.ee_position.desired, 0.0]),
            target_heading=float(self.ee_heading.desired[0]),
            manipulability=sigma,
            manipulability_bounds=tuple(self.sigma_tasks[n].lower for n in SET_BASED if n in self.active_stack()),
            mode=self.mode,
            frozen=self.frozen,
            tasks=tasks,
            distances={},
            extras={"base_home": self.base.desired.tolist()},
        )

    # ------------------------------------------------------------------ interaction
    def set_target(
        self, position: np.ndarray, heading: float | None = None, direction: np.ndarray | None = None
    ) -> None:
        if direction is not None:
            raise ValueError("target.direction does not apply to the planar swimming manipulator: give a heading")
        pos = finite_array(position, (np.size(position),), "target.position")
        if pos.shape[0] not in (2, 3):
            raise ValueError(f"target.position must have 2 or 3 numbers (x, y[, z]), got {pos.shape[0]}")
        if np.linalg.norm(pos[:2]) > TARGET_RANGE:
            raise ValueError(f"target.position {pos.tolist()} is more than {TARGET_RANGE} m from the origin")
        head = None if heading is None else finite_number(heading, "target.heading")
        self.ee_position.set_desired(pos[:2])
        if head is not None:
            self.ee_heading.set_desired(head)

    def params(self) -> dict[str, Any]:
        return {
            "sigma_a_min": self.sigma_tasks["sigma_a"].lower,
            "sigma_b_min": self.sigma_tasks["sigma_b"].lower,
            "gain_ee": self.ee_position.gain,
            "gain_base": self.base.gain,
            "base_x": float(self.base.desired[0]),
            "base_y": float(self.base.desired[1]),
            "solver": self.solver_name,
        }

    def param_choices(self) -> dict[str, tuple[str, ...]]:
        return {"solver": tuple(SOLVERS)}

    def set_params(self, values: Mapping[str, Any]) -> None:
        unknown = [k for k in values if k not in self.params()]
        if unknown:
            raise ValueError(f"unknown parameter {unknown[0]!r}; parameters are {sorted(self.params())}")
        # validate everything before changing anything
        checked: dict[str, Any] = {}
        for key, value in values.items():
            if key == "solver":
                if value not in SOLVERS:
                    raise ValueError(f"solver must be one of {sorted(SOLVERS)}, got {value!r}")
                checked[key] = value
            elif key in ("base_x", "base_y"):
                checked[key] = finite_number(value, key, low=-100.0, high=100.0)
            else:
                checked[key] = finite_number(value, key, low=0.0, high=100.0)
        for key, value in checked.items():
            if key == "solver":
                self.solver_name = value
            elif key in ("sigma_a_min", "sigma_b_min"):
                self.sigma_tasks[key[:7]].set_bounds(value, math.inf)
            elif key == "gain_ee":
                self.ee_position.gain = self.ee_heading.gain = value
            elif key == "gain_base":
                self.base.gain = value
            elif key == "base_x":
                self.base.set_desired([value, self.base.desired[1]])
            elif key == "base_y":
                self.base.set_desired([self.base.desired[0], value])

    def configure_tasks(self, order: list[str] | None = None, enabled: Mapping[str, bool] | None = None) -> None:
        if order is not None and (sorted(order) != sorted(self.stack)):
            raise ValueError(f"order must be a permutation of {self.stack}, got {order}")
        if enabled is not None:
            unknown = [k for k in enabled if k not in self.stack]
            if unknown:
                raise ValueError(f"unknown task {unknown[0]!r}; tasks are {self.stack}")
        if order is not None:
            self.stack = list(order)
        if enabled is not None:
            self.enabled.update({k: bool(v) for k, v in enabled.items()})
