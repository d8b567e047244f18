"""The controller: a robot, a stack of task entries, a solver, a level and a stack policy; one step in named phases.

    sense       robot kinematics once, the distances (critical point, EE), every entry evaluated
    references  each task's desired rate or acceleration, the EE repulsion (TPM paper, eq. 30)
    policy      which levels are in the stack and in what order (the user's, or the TPM paper's Algorithm 1)
    solve       the hierarchical solver, with set-based mode selection at the velocity level
    saturate    the command clipped to the joints' position, velocity and acceleration limits (when configured)
    report      a typed record of the step

`step(q, v, dt)` runs them top to bottom; integration and trace recording stay in the simulation.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from tb_core import config as cfg
from tb_core.controller.compiled_step import CompiledStep
from tb_core.controller.proximity import Proximity, make_proximity
from tb_core.controller.report import StepReport
from tb_core.controller.saturation import Saturation
from tb_core.controller.stack_tasks import AvoidanceStackTask, StackTask, build, manipulability_key
from tb_core.obstacles import Obstacles
from tb_core.robot import KinematicsSnapshot, RobotModel
from tb_core.solvers.set_based import EqualityLevel, Level, SetBasedLevel, select_mode, solve_equalities
from tb_core.stack_policy import CA_NONE, algorithm1_order, avoidance_placement
from tb_core.tasks import ManipulabilityTask, SetBasedTask, TaskEval
from tb_core.validation import all_finite


class Sensed(NamedTuple):
    """What the sense phase measured: every entry's evaluation (None: not measurable now) and the distances."""

    evaluations: dict[str, TaskEval | None]
    proximity: Proximity | None
    manipulability: float


class Ordered(NamedTuple):
    """What the policy phase decided: the levels top first and where the avoidance task went (Algorithm 1's code)."""

    levels: list[Level]
    placement: int | None  # None: read off the solved order


class Controller:
    """One controller configuration running on a robot among a scene's obstacles.

    A stack of the TPM paper's family runs as one compiled call (`CompiledStep`) unless `use_compiled` is False
    (read at every `configure`); every other stack, phase by phase.
    """

    use_compiled = True

    def __init__(self, robot: RobotModel, config: cfg.ControllerConfig, obstacles: Obstacles, *, ee_frame: str,
                 manipulability: tuple[str, list[int], str] | None = None) -> None:  # fmt: skip
        self.robot = robot
        self.obstacles = obstacles
        self.ee_frame = ee_frame
        self.ee_frame_id = robot.frame_id(ee_frame)
        # the manipulability measure reported every step, (frame, rows, measure), whatever the stack holds
        self.monitor = None
        if manipulability is not None:
            frame, rows, measure = manipulability
            self.monitor = (ManipulabilityTask("manipulability", robot, frame, rows=rows, measure=measure),  # type: ignore[arg-type]
                            manipulability_key(frame, rows, measure))  # fmt: skip
        self.configure(config)

    # ------------------------------------------------------------------ configuration
    def configure(self, config: cfg.ControllerConfig) -> None:
        """Make `config` the controller (validated whole first: a bad one raises and changes nothing)."""
        tasks = [build(entry, self.robot, self.ee_frame) for entry in config.stack]
        avoidance = next((t for t in tasks if isinstance(t, AvoidanceStackTask)), None)
        proximity = None
        if avoidance is not None:
            reuse = getattr(self, "avoidance", None)
            same_points = reuse is not None and reuse.entry.control_points == avoidance.entry.control_points \
                and reuse.entry.direction_rule == avoidance.entry.direction_rule
            proximity = self._proximity if same_points else make_proximity(self.robot, avoidance.entry,
                                                                           self.ee_frame_id)  # fmt: skip
        self.config = config
        self.tasks: list[StackTask] = tasks
        self.by_name = {t.name: t for t in tasks}
        self.avoidance = avoidance
        # the tasks Algorithm 1, the EE repulsion and the reports single out, by name ("" when absent)
        first = {kind: next((t.name for t in tasks if t.kind == kind), "") for kind in ("position", "pointing",
                                                                                       "manipulability")}  # fmt: skip
        self.position_name = avoidance.entry.ee_task if avoidance is not None else first["position"]
        self.pointing_name, self.manipulability_name = first["pointing"], first["manipulability"]
        self._proximity = proximity
        self.saturation = None if config.saturation is None else Saturation(self.robot, config.saturation)
        self.held = held_bounds(tasks)
        self.acceleration = config.level == "acceleration"
        self.with_jdot = self.acceleration and config.jdot == "analytic"
        self.compiled = CompiledStep.plan(self) if self.use_compiled else None
        self.reset()

    def reset(self) -> None:
        """Forget the previous step (the backward differences start again from zero)."""
        self._previous_jacobians: dict[str, np.ndarray] = {}
        self._previous_kinematics: KinematicsSnapshot | None = None
        self._frozen: tuple[str, ...] = ()  # last step's frozen set-based tasks, for the hysteresis
        if self.compiled is not None:
            self.compiled.reset()

    # ------------------------------------------------------------------ one step
    def step(self, q: np.ndarray, v: np.ndarray, dt: float) -> StepReport:
        if self.compiled is not None:
            return self.compiled.step(q, v, dt)
        sensed = self.sense(q, v, dt)
        levels = self.references(sensed, v)
        ordered = self.policy(sensed, levels)
        command, mode, frozen = self.solve(ordered.levels, v)
        return self.report(sensed, ordered, self.saturate(command, q, v, dt), mode, frozen)

    def sense(self, q: np.ndarray, v: np.ndarray, dt: float) -> Sensed:
        robot, c = self.robot, self.config
        robot.update(q, v, with_jdot=self.with_jdot)
        proximity = None
        if self._proximity is not None:
            e = self.avoidance.entry  # type: ignore[union-attr]
            proximity = self._proximity.measure(robot, self.obstacles, e.eps2, e.eps_ee,
                                                always_normal=e.role == "set-based")  # fmt: skip
        evaluations: dict[str, TaskEval | None] = {}
        shared: dict[tuple, TaskEval] = {}
        for task in self.tasks:
            ev = shared.get(task.key) if task.key is not None else None
            if ev is None:
                ev = task.evaluate(robot, proximity)
                if task.key is not None and ev is not None:
                    shared[task.key] = ev
            evaluations[task.name] = ev
        if self.acceleration and c.jdot == "backward":
            evaluations = self._backward_differences(evaluations, v, dt)
        if self.monitor is not None:
            monitor, key = self.monitor
            ev = shared.get(key) or monitor.evaluate(robot)
        else:  # the stack's own manipulability task, if any
            ev = evaluations.get(self.manipulability_name)
        manipulability = math.nan if ev is None else float(ev.value[0])
        return Sensed(evaluations, proximity, manipulability)

    def _backward_differences(self, evaluations: dict[str, TaskEval | None], v: np.ndarray,
                              dt: float) -> dict[str, TaskEval | None]:  # fmt: skip
        """Jdot v as (J_k - J_k-1) / dt v, the discretisation of the TPM paper's authors' simulation; zero at the
        first step. A task whose point moved (the critical point) takes its Jacobian on the previous frames.
        The evaluations are updated in place."""
        previous = self._previous_jacobians
        for task in self.tasks:
            ev = evaluations[task.name]
            if ev is not None:
                jdot_v = task.backward_jdot_v(ev, v, dt, previous.get(task.name), self._previous_kinematics)
                evaluations[task.name] = TaskEval(ev.value, ev.error, ev.jacobian, jdot_v)
                previous[task.name] = ev.jacobian
        # the next step's critical point may sit on any frame: keep this step's kinematics whole
        self._previous_kinematics = self.robot.snapshot()
        return evaluations

    def references(self, sensed: Sensed, v: np.ndarray) -> dict[str, list[Level]]:
        """Each enabled task's levels this step: its reference at the controller's level, or its set-based form."""
        levels: dict[str, list[Level]] = {}
        for task in self.tasks:
            ev = sensed.evaluations[task.name]
            if task.entry.enabled and ev is not None and task.in_stack(ev):
                levels[task.name] = task.levels(ev, self.acceleration, v)
        avoidance = self.avoidance
        if avoidance is not None and avoidance.entry.enabled and sensed.proximity is not None:
            ee = levels.get(avoidance.entry.ee_task)
            push = avoidance.ee_repulsion(sensed.proximity)
            if ee is not None and push is not None and isinstance(ee[0], EqualityLevel) and len(ee[0].rate) == 3:
                ee[0] = ee[0]._replace(rate=ee[0].rate + push)  # TPM paper, eq. 30
        return levels

    def policy(self, sensed: Sensed, levels: dict[str, list[Level]]) -> Ordered:
        """The levels top first: Algorithm 1 (TPM paper) over position, avoidance and pointing, the other tasks
        after them in the user's order; or the user's order."""
        avoidance, position, pointing = self.avoidance, self.position_name, self.pointing_name
        if self.config.policy == "algorithm1" and avoidance is not None and position in levels:
            prox = sensed.proximity
            assert prox is not None
            d_ee = prox.d_min_ee if prox.n_ee is not None else avoidance.d_ee_absent
            names, placement = algorithm1_order(avoidance.name in levels, prox.d_minimal, d_ee, pointing in levels,
                                                avoidance.entry.eps1, (position, avoidance.name, pointing))  # fmt: skip
            names += [t.name for t in self.tasks if t.name in levels and t.name not in names]
        else:
            # the user's order: where avoidance sits is read off the solved stack (a set-based task is in it only
            # while frozen)
            names, placement = [t.name for t in self.tasks if t.name in levels], None
        return Ordered([lv for name in names for lv in levels[name]], placement)

    def solve(self, levels: list[Level], v: np.ndarray) -> tuple[np.ndarray, int, tuple[str, ...]]:
        """The command (qdot or qddot), the set-based mode and the frozen tasks."""
        c = self.config
        if self.acceleration:
            # TPM paper, eqs. 14-15: the null space of the stack damps the motion
            null_term = -c.null_space_damping * v
            if not levels:
                return null_term, 0, ()
            command = solve_equalities(levels, c.solver, null_term, eps=c.tpm.eps,  # type: ignore[arg-type]
                                       lambda_max=c.tpm.lambda_max)  # fmt: skip
            mode, frozen = 0, ()
        elif not levels:
            return np.zeros(self.robot.nv), 0, ()
        else:
            if self._frozen and self.held:
                held = self.held
                levels = [lv._replace(task=held[lv.name]) if type(lv) is SetBasedLevel and lv.name in self._frozen
                          and lv.name in held else lv for lv in levels]  # fmt: skip
            result = select_mode(levels, c.solver, eps=c.tpm.eps, lambda_max=c.tpm.lambda_max)
            command, mode, frozen = result.command, result.mode, result.frozen
            self._frozen = frozen
            if c.smoothing > 0:
                # first-order filter against mode chattering (set-based paper, section V-B)
                command = c.smoothing * v + (1.0 - c.smoothing) * command
        if not all_finite(command):
            raise FloatingPointError(f"{c.solver} returned a non-finite command {command.tolist()}")
        return command, mode, frozen

    def saturate(self, command: np.ndarray, q: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
        """The command within the joints' limits (the saturation stage), or as it is without a stage."""
        return command if self.saturation is None else self.saturation.clip(command, q, v, dt, self.acceleration)

    def report(self, sensed: Sensed, ordered: Ordered, command: np.ndarray, mode: int,
               frozen: tuple[str, ...]) -> StepReport:  # fmt: skip
        order = tuple(lv.name for lv in ordered.levels if isinstance(lv, EqualityLevel) or lv.name in frozen)
        placement = ordered.placement
        if placement is None:
            placement = CA_NONE if self.avoidance is None else \
                avoidance_placement(order, self.avoidance.name, self.position_name)  # fmt: skip
        return StepReport(command, order, mode, frozen, sensed.proximity, placement, sensed.manipulability,
                          sensed.evaluations, self.tasks)  # fmt: skip

    # ------------------------------------------------------------------ after a fault
    def safe_command(self, v: np.ndarray, q: np.ndarray | None = None, dt: float | None = None) -> np.ndarray:
        """Hold the robot: with a saturation stage (and q, dt), stop as fast as the limits allow; else brake with the
        null-space damping at the acceleration level, stop at the velocity level."""
        self.reset()
        if self.saturation is not None and q is not None and dt is not None:
            return self.saturation.stop(q, v, dt, self.acceleration)
        if self.acceleration:
            return -self.config.null_space_damping * v
        return np.zeros(self.robot.nv)


def held_bounds(tasks: list[StackTask]) -> dict[str, SetBasedTask]:
    """Per set-based task with a hysteresis h, its twin with the bounds moved h inside the set: the bounds the mode
    selection uses while the task is frozen (config._Entry.hysteresis)."""
    held = {}
    for t in tasks:
        h = t.entry.hysteresis
        if t.role != "set-based" or h <= 0:
            continue
        for sb in t.set_based_tasks():
            if not sb.lower + h < sb.upper - h:
                raise ValueError(f"{t.name}: hysteresis {h} leaves no set inside [{sb.lower}, {sb.upper}]")
            held[sb.name] = SetBasedTask(sb.task, sb.lower + h, sb.upper - h, name=sb.name, gain=sb.gain)
    return held
