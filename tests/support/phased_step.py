"""The controller's step phase by phase in Python: the reference the compiled step (`tb_core.controller.
compiled_step`) is held to, one entry, one level and one solver call at a time, through the tasks' own `evaluate`
and `levels`.

    sense       robot kinematics once, the distances (critical point, EE), every entry evaluated
    references  each task's desired rate or acceleration, the EE repulsion (TPM paper, eq. 30)
    policy      which levels are in the stack and in what order (the user's, or the TPM paper's Algorithm 1)
    solve       the hierarchical solver, with set-based mode selection at the velocity level
    report      a typed record of the step

A controller runs it when built with `make_stepper=PhasedStep` (a simulation: `scenarios.build(config, PhasedStep)`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from tb_core.collision.repulsion import magnitude_kernel
from tb_core.controller import Proximity, StepReport
from tb_core.controller.compiled_step import measure
from tb_core.controller.pair_priority import in_priority_order, priority_order
from tb_core.controller.policy import CA_NONE, algorithm1_kernel, avoidance_placement
from tb_core.controller.setup import StackSetup
from tb_core.controller.stack_tasks import (
    AvoidanceStackTask,
    PointingStackTask,
    SetBasedStackTask,
    StackTask,
    backward_jdot_v_kernel,
)
from tb_core.robot.model import RobotModel, point_kinematics
from tb_core.solvers.set_based import (
    EqualityLevel,
    Level,
    SetBasedLevel,
    braking_columns,
    select_mode,
    solve_equalities,
)
from tb_core.tasks import TaskEval
from tb_core.tasks.collision import avoidance_feedforward, feedforward_travel
from tb_core.validation import all_finite


class Sensed(NamedTuple):
    """What the sense phase measured: every entry's evaluation (None: not measurable now) and the distances."""

    evaluations: dict[str, TaskEval | None]
    proximity: Proximity | None
    manipulability: float
    closing: float  # the critical pair's obstacle's speed toward the robot, n^T v_obstacle (0 for a link pair)


class Ordered(NamedTuple):
    """What the policy phase decided: the levels top first and where the avoidance task went (Algorithm 1's code)."""

    levels: list[Level]
    placement: int | None  # None: read off the solved order


class KinematicsSnapshot(NamedTuple):
    """Placements and joint Jacobians of one update, kept past the next one (backward differences need them)."""

    placements: np.ndarray
    joint_jacobians: np.ndarray
    supports: np.ndarray

    def point_jacobian(self, frame_id: int, offset_local: np.ndarray) -> np.ndarray:
        """The 3 x nv linear Jacobian, at that update, of a point fixed in a frame."""
        J = self.joint_jacobians
        _, _, jacobian, _ = point_kinematics(
            self.placements[frame_id],
            J,
            J,
            np.zeros(J.shape[1]),
            self.supports[frame_id],
            np.asarray(offset_local, dtype=float),
            False,
        )
        return jacobian[:3]


class PhasedStep:
    """A controller's step, phase by phase."""

    def __init__(self, setup: StackSetup) -> None:
        self.c = setup
        self.reset()

    def reset(self) -> None:
        self._point: tuple[int, np.ndarray] | None = None  # the avoidance's control point at its last evaluation
        self._point_scale = 1.0  # its relaxed row's scale (`Pair.scale`): a self pair near at rest has its own
        self._previous_jacobians: dict[str, np.ndarray] = {}
        self._previous_kinematics: KinematicsSnapshot | None = None
        self._frozen: tuple[str, ...] = ()  # last step's frozen set-based tasks, for the hysteresis
        # with `distances` > 1: per pair acted on (pair, repulsion, direction, closing speed, point Jacobian), and the
        # pairs' keys at the last step, slot by slot
        self._pair_rows: list[tuple] = []
        self._pair_keys: list[int] = []
        self._acting: tuple[Proximity, Proximity] | None = None  # the last proximity sensed, and as the stack reads it

    def acting(self, proximity: Proximity) -> Proximity:
        """`proximity` as the stack acted on it, as `CompiledStep.acting` gives it."""
        return self._acting[1] if self._acting is not None and self._acting[0] is proximity else proximity

    def step(self, q: np.ndarray, v: np.ndarray, dt: float) -> StepReport:
        sensed = self.sense(q, v, dt)
        levels = self.references(sensed, v)
        ordered = self.policy(sensed, levels, v)
        command, top, mode, frozen = self.solve(ordered.levels, v)
        return self.report(sensed, ordered, command, top, mode, frozen)

    def sense(self, q: np.ndarray, v: np.ndarray, dt: float) -> Sensed:
        robot, c = self.c.robot, self.c.config
        robot.update(q, v, with_jdot=self.c.with_jdot)
        proximity = acting = None
        if self.c.distances is not None:
            proximity = acting = measure(self.c, robot)
            if self.c.avoidance.role == "set-based" and self.c.avoidance.count > 1:  # type: ignore[union-attr]
                # the set-based distance tasks act on the pairs in their priority order (`pair_priority`)
                acting = in_priority_order(proximity, priority_order(proximity.pairs, self._pair_keys))
                self._follow_pairs(self.c.avoidance, acting)  # type: ignore[arg-type]
            self._acting = (proximity, acting)
        evaluations: dict[str, TaskEval | None] = {}
        shared: dict[tuple, TaskEval] = {}
        for task in self.c.tasks:
            ev = shared.get(task.key) if task.key is not None else None
            if ev is None:
                ev = self._evaluate(task, robot, acting)
                if task.key is not None and ev is not None:
                    shared[task.key] = ev
            evaluations[task.name] = ev
        if self.c.acceleration and c.jdot == "backward":
            evaluations = self._backward_differences(evaluations, v, dt)
        if self.c.monitor is not None:
            monitor, key = self.c.monitor
            ev = shared.get(key) or monitor.evaluate(robot)
        else:  # the stack's own manipulability task, if any
            ev = evaluations.get(self.c.manipulability_name)
        manipulability = math.nan if ev is None else float(ev.value[0])
        closing = 0.0
        avoidance = self.c.avoidance
        if avoidance is not None and avoidance.count > 1:
            pass  # each pair's own (`_pair_rows`)
        elif avoidance is not None and evaluations[avoidance.name] is not None and proximity.obstacle >= 0:  # type: ignore[union-attr]
            closing = avoidance.task.direction @ self.c.obstacles.velocities[proximity.obstacle]  # type: ignore[union-attr, attr-defined]
        return Sensed(evaluations, proximity, manipulability, closing)

    def _backward_differences(
        self, evaluations: dict[str, TaskEval | None], v: np.ndarray, dt: float
    ) -> dict[str, TaskEval | None]:
        """Jdot v as (J_k - J_k-1) / dt v, the discretisation of the TPM paper's authors' simulation; zero at the
        first step. A task whose point moved (the critical point) takes its Jacobian on the previous frames.
        The evaluations are updated in place."""
        previous = self._previous_jacobians
        for task in self.c.tasks:
            ev = evaluations[task.name]
            if ev is not None:
                jdot_v = self._backward_jdot_v(task, ev, v, dt, previous.get(task.name))
                evaluations[task.name] = TaskEval(ev.value, ev.error, ev.jacobian, jdot_v)
                previous[task.name] = ev.jacobian
        # the next step's critical point may sit on any frame: keep this step's kinematics whole
        robot = self.c.robot
        self._previous_kinematics = KinematicsSnapshot(
            robot.placements.copy(), robot.joint_jacobians.copy(order="F"), robot._supports
        )
        return evaluations

    def references(self, sensed: Sensed, v: np.ndarray) -> dict[str, list[Level]]:
        """Each enabled task's levels this step: its reference at the controller's level, or its set-based form."""
        levels: dict[str, list[Level]] = {}
        for task in self.c.tasks:
            ev = sensed.evaluations[task.name]
            if task.entry.enabled and ev is not None and in_stack(task, ev):
                if isinstance(task, AvoidanceStackTask) and task.count > 1:
                    levels[task.name] = self._pair_levels(task, ev, v)
                else:
                    levels[task.name] = task_levels(task, ev, self.c.acceleration, v)
        avoidance = self.c.avoidance
        if avoidance is not None and avoidance.name in levels and avoidance.count == 1:
            levels[avoidance.name] = [
                moving_obstacle(lv, avoidance, sensed.closing, v, self.c.acceleration, self._acceleration_limit())
                for lv in levels[avoidance.name]
            ]
        if avoidance is not None and avoidance.entry.enabled and sensed.proximity is not None:
            ee = levels.get(avoidance.entry.ee_task)
            push = ee_repulsion(avoidance, sensed.proximity)
            if ee is not None and push is not None and isinstance(ee[0], EqualityLevel) and len(ee[0].rate) == 3:
                ee[0] = ee[0]._replace(rate=ee[0].rate + push)  # TPM paper, eq. 30
        return levels

    def policy(self, sensed: Sensed, levels: dict[str, list[Level]], v: np.ndarray) -> Ordered:
        """The levels top first: Algorithm 1 (TPM paper) over position, avoidance and pointing, the other tasks
        after them in the user's order; or the user's order."""
        avoidance, position, pointing = self.c.avoidance, self.c.position_name, self.c.pointing_name
        if self.c.config.policy == "algorithm1" and avoidance is not None and position in levels:
            prox = sensed.proximity
            assert prox is not None
            d_ee = prox.d_min_ee if prox.n_ee is not None else avoidance.d_ee_absent
            names, placement = algorithm1_order(
                avoidance.name in levels,
                acting_distance(prox),
                d_ee,
                pointing in levels,
                avoidance.entry.eps1 + self._braking_margin(sensed, levels, v),
                (position, avoidance.name, pointing),
            )
            names += [t.name for t in self.c.tasks if t.name in levels and t.name not in names]
        else:
            # the user's order: where avoidance sits is read off the solved stack (a set-based task is in it only
            # while frozen)
            names, placement = [t.name for t in self.c.tasks if t.name in levels], None
        return Ordered([lv for name in names for lv in levels[name]], placement)

    def solve(self, levels: list[Level], v: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, int, tuple[str, ...]]:
        """The command (qdot or qddot), the top level's own (at the acceleration level, below several levels), the
        set-based mode and the frozen tasks."""
        top = None
        c = self.c.config
        if self.c.acceleration:
            # TPM paper, eqs. 14-15: the null space of the stack damps the motion
            null_term = -c.null_space_damping * v
            if not levels:
                return null_term, None, 0, ()
            damping = {"eps": c.tpm.eps, "lambda_max": c.tpm.lambda_max}
            command = solve_equalities(levels, c.solver, null_term, **damping)  # type: ignore[arg-type]
            if len(levels) > 1:
                top = solve_equalities(levels[:1], c.solver, null_term, **damping)  # type: ignore[arg-type]
            mode, frozen = 0, ()
        elif not levels:
            return np.zeros(self.c.robot.nv), None, 0, ()
        else:
            if self.c.held:
                levels = [self._with_hysteresis(lv) for lv in levels]
            result = select_mode(levels, c.solver, eps=c.tpm.eps, lambda_max=c.tpm.lambda_max)
            command, mode, frozen = result.command, result.mode, result.frozen
            self._frozen = frozen
            if c.smoothing > 0:
                # first-order filter against mode chattering (set-based paper, section V-B)
                command = c.smoothing * v + (1.0 - c.smoothing) * command
        if not all_finite(command):
            raise FloatingPointError(f"{c.solver} returned a non-finite command {command.tolist()}")
        return command, top, mode, frozen

    def report(
        self,
        sensed: Sensed,
        ordered: Ordered,
        command: np.ndarray,
        top: np.ndarray | None,
        mode: int,
        frozen: tuple[str, ...],
    ) -> StepReport:
        order = tuple(lv.name for lv in ordered.levels if isinstance(lv, EqualityLevel) or lv.name in frozen)
        placement = ordered.placement
        if placement is None:
            placement = (
                CA_NONE
                if self.c.avoidance is None
                else avoidance_placement(order, self.c.avoidance.name, self.c.position_name)
            )
        return StepReport(
            command,
            top,
            None if top is None else ordered.levels[0].jacobian,
            order,
            mode,
            frozen,
            sensed.proximity,
            placement,
            sensed.manipulability,
            sensed.evaluations,
            self.c.tasks,
        )

    def _with_hysteresis(self, lv: Level) -> Level:
        """A set-based level whose task has a hysteresis: its set's own bounds as its reference, held by the band's
        bounds while it was frozen at the last step."""
        band = self.c.held.get(lv.name) if type(lv) is SetBasedLevel else None
        if band is None:
            return lv
        lv = lv._replace(reference=(lv.task.lower, lv.task.upper))  # type: ignore[union-attr]
        return lv._replace(task=band) if lv.name in self._frozen else lv

    def _evaluate(self, t: StackTask, robot: RobotModel, proximity: Proximity | None) -> TaskEval | None:
        """This step's value, error, Jacobian and Jdot v of an entry; None when it cannot be measured now."""
        if isinstance(t, AvoidanceStackTask) and t.count > 1:
            return self._evaluate_pairs(t, robot, proximity)
        if isinstance(t, AvoidanceStackTask):
            return self._evaluate_avoidance(t, robot, proximity)
        if isinstance(t, SetBasedStackTask) and t.task is None:
            # joint limits: every joint its own scalar task, stacked here in one evaluation
            evs = [sb.task.evaluate(robot) for sb in t.set_based]  # type: ignore[union-attr]
            return TaskEval(
                np.concatenate([e.value for e in evs]), np.zeros(len(evs)), np.vstack([e.jacobian for e in evs]), None
            )
        return t.task.evaluate(robot)

    def _evaluate_avoidance(
        self, t: AvoidanceStackTask, robot: RobotModel, proximity: Proximity | None
    ) -> TaskEval | None:
        """The critical point's row (eq. 29) or rows (eq. 28) with the repulsion of eq. 23; as a set-based task, the
        critical distance with the relaxed row as its gradient."""
        e = t.entry
        if proximity is None or proximity.critical < 0:
            return None
        d = acting_distance(proximity)
        if t.role == "equality" and not d < e.eps2:
            return None
        task = t.task
        task.set_point(proximity.frame_id, proximity.offset_local)  # type: ignore[attr-defined]
        magnitude = magnitude_kernel(d, *t.body_repulsion, e.eps2)  # TPM paper, eq. 23
        task.set_repulsion(proximity.normal, magnitude)  # type: ignore[attr-defined]
        self._point = (proximity.frame_id, proximity.offset_local)
        ev = task.evaluate(robot)
        self._point_scale = proximity.pairs[0].scale if proximity.pairs and e.form == "relaxed" else 1.0
        if t.role == "set-based":
            # d(distance)/dt = n . pdot of the critical point: the relaxed row n^T J_c is the distance's gradient
            return ev._replace(value=np.array([d]))
        if self._point_scale != 1.0:  # a self pair near at rest, in thresholds of its own
            c = self._point_scale
            return ev._replace(jacobian=c * ev.jacobian, jdot_v=None if ev.jdot_v is None else c * ev.jdot_v)
        return ev

    def _follow_pairs(self, t: AvoidanceStackTask, proximity: Proximity) -> None:
        """The frozen state of each set-based distance moved to the slot its pair holds now (in priority order)."""
        names = [sb.name for sb in t.set_based_tasks()]
        frozen_keys = {key for key, name in zip(self._pair_keys, names, strict=False) if name in self._frozen}
        keys = [pair.key for pair in proximity.pairs][: len(names)]
        others = tuple(name for name in self._frozen if name not in names)
        self._frozen = others + tuple(name for name, key in zip(names, keys, strict=False) if key in frozen_keys)
        self._pair_keys = keys

    def _evaluate_pairs(self, t: AvoidanceStackTask, robot: RobotModel, proximity: Proximity | None) -> TaskEval | None:
        """`distances` > 1: a relaxed row (eq. 29) per pair acted on, the critical one while below eps2 (as
        `_evaluate_avoidance`), the next ones while theirs are, each row for its pair's acted distance; as
        set-based tasks, the pairs' distances with those rows as their gradients."""
        e, task = t.entry, t.task
        if proximity is None or proximity.critical < 0:
            return None
        if t.role == "equality" and not acting_distance(proximity) < e.eps2:
            return None
        rows, values, jacobians, jdots = [], [], [], []
        for s, pair in enumerate(proximity.pairs):
            d = pair.acted
            if s > 0 and not d < e.eps2:
                break
            magnitude = magnitude_kernel(d, *t.body_repulsion, e.eps2)  # TPM paper, eq. 23
            task.set_point(pair.frame_id, pair.offset_local)  # type: ignore[attr-defined]
            task.set_repulsion(pair.normal, magnitude)  # type: ignore[attr-defined]
            ev = task.evaluate(robot)
            direction = task.direction.copy()  # type: ignore[attr-defined]
            closing = 0.0
            if pair.obstacle >= 0:
                closing = pair.scale * (direction @ self.c.obstacles.velocities[pair.obstacle])
            rows.append((pair, magnitude, direction, closing, task.point_jacobian))  # type: ignore[attr-defined]
            values.append(d if t.role == "set-based" else ev.value[0])
            jacobians.append(pair.scale * ev.jacobian)
            jdots.append(None if ev.jdot_v is None else pair.scale * ev.jdot_v[0])
        first = proximity.pairs[0]
        task.set_point(first.frame_id, first.offset_local)  # type: ignore[attr-defined]
        task.set_repulsion(rows[0][2], rows[0][1])  # type: ignore[attr-defined]
        self._pair_rows = rows
        jdot_v = None if jdots[0] is None else np.array(jdots)
        return TaskEval(np.array(values), np.zeros(len(rows)), np.vstack(jacobians), jdot_v)

    def _pair_levels(self, t: AvoidanceStackTask, ev: TaskEval, v: np.ndarray) -> list[Level]:
        """The pairs' rows as one level, each its repulsion (less n^T Jdot v at the acceleration level) and its
        obstacle's feed-forward; or one set-based distance task per pair, drifting at minus its closing speed."""
        if t.role == "set-based":
            limit = self._acceleration_limit()
            return [
                braking(SetBasedLevel(sb, float(ev.value[s]), ev.jacobian[s : s + 1], drift=-row[3]), v, limit)
                for s, (sb, row) in enumerate(zip(t.set_based_tasks(), self._pair_rows, strict=False))
            ]
        acceleration, rates = self.c.acceleration, []
        own = brakes(acceleration, self._acceleration_limit())
        for s, (_, magnitude, direction, closing, _) in enumerate(self._pair_rows):
            rate = magnitude - ev.jdot_v[s] if acceleration else magnitude  # type: ignore[index]
            if closing > 0.0 or own:
                rate += avoidance_feedforward(closing, direction, ev.jacobian[s : s + 1], v, True, acceleration)[0]
            rates.append(rate)
        return [EqualityLevel(t.name, ev.jacobian, np.array(rates))]

    def _braking_margin(self, sensed: Sensed, levels: dict[str, list[Level]], v: np.ndarray) -> float:
        """What Algorithm 1 raises eps1 by (the kernel's `braking_margin`): the largest t(r) - (d - d_minimal)
        over the pairs acted on. 0 without limits, at the velocity level, or for a set-based or 3-D avoidance."""
        t = self.c.avoidance
        limit = self._acceleration_limit()
        if t is None or t.name not in levels or t.role != "equality" or t.entry.form != "relaxed":
            return 0.0
        if not brakes(self.c.acceleration, limit):
            return 0.0
        rows = levels[t.name][0].jacobian  # type: ignore[union-attr]
        d_minimal = acting_distance(sensed.proximity)  # type: ignore[arg-type]
        if t.count > 1:
            pairs = [(pair.acted, closing) for pair, _, _, closing, _ in self._pair_rows]
        else:
            pairs = [(d_minimal, sensed.closing)]
        margin = 0.0
        for s, (d, closing) in enumerate(pairs):
            rate, deceleration = braking_columns(rows[s], v, -closing, limit)
            if rate < 0.0:
                ahead = d - d_minimal if s > 0 else 0.0
                margin = max(margin, feedforward_travel(rate, deceleration) - ahead)
        return margin

    def _acceleration_limit(self) -> float:
        """The joints' smallest acceleration limit, which the set-based distance tasks brake within (0: none)."""
        saturation = self.c.saturation
        return 0.0 if saturation is None else float(saturation.acceleration.min())

    def _backward_jdot_v(
        self, t: StackTask, ev: TaskEval, v: np.ndarray, dt: float, previous: np.ndarray | None
    ) -> np.ndarray:
        """Jdot v as (J_k - J_k-1) / dt v from the Jacobian recorded at the previous step (zero at the first); the
        avoidance takes the point critical now on this step's and on the previous step's frames (as the authors'
        backward differences do: the critical point may have changed since)."""
        if not isinstance(t, AvoidanceStackTask):
            if previous is None:
                return np.zeros(ev.jacobian.shape[0])
            return backward_jdot_v_kernel(ev.jacobian, previous, dt, v)
        if t.count > 1:
            before = self._previous_kinematics
            if before is None:
                return np.zeros(ev.jacobian.shape[0])
            return np.array(
                [
                    pair.scale
                    * (
                        direction
                        @ backward_jdot_v_kernel(J, before.point_jacobian(pair.frame_id, pair.offset_local), dt, v)
                    )
                    for pair, _, direction, _, J in self._pair_rows
                ]
            )
        assert self._point is not None
        frame_id, offset = self._point
        if self._previous_kinematics is None:
            return np.zeros(ev.jacobian.shape[0])
        J = t.task.point_jacobian  # type: ignore[attr-defined]  # this step's, from the evaluation
        jdot_v = backward_jdot_v_kernel(J, self._previous_kinematics.point_jacobian(frame_id, offset), dt, v)
        if t.entry.form != "relaxed":
            return jdot_v
        return np.array([self._point_scale * (t.task.direction @ jdot_v)])  # type: ignore[attr-defined]


def acting_distance(proximity: Proximity) -> float:
    """The critical distance the controller acts on: its pair's `Pair.acted` (d without pairs)."""
    return proximity.pairs[0].acted if proximity.pairs else proximity.d_minimal


def in_stack(t: StackTask, ev: TaskEval) -> bool:
    """Whether an evaluated entry enters the stack: an inequality pointing cone only while the axis is outside."""
    if isinstance(t, PointingStackTask):
        return t.role != "inequality" or t.task.is_active(ev)  # type: ignore[attr-defined]
    return True


def task_levels(t: StackTask, ev: TaskEval, acceleration: bool, v: np.ndarray) -> list[Level]:
    """An entry's levels: its reference at the controller's level, or one set-based level per scalar task."""
    if isinstance(t, SetBasedStackTask):
        return [SetBasedLevel(sb, float(ev.value[i]), ev.jacobian[i : i + 1]) for i, sb in enumerate(t.set_based)]
    if t.role == "set-based":
        return [SetBasedLevel(t.set_based, float(ev.value[0]), ev.jacobian)]  # type: ignore[attr-defined]
    task = t.task
    rate = task.acceleration_reference(ev, v) if acceleration else task.velocity_reference(ev)
    return [EqualityLevel(t.name, ev.jacobian, rate)]


def moving_obstacle(
    lv: Level, t: AvoidanceStackTask, closing: float, v: np.ndarray, acceleration: bool, acceleration_limit: float
) -> Level:
    """The avoidance's level with the obstacle's motion: a set-based distance drifts at -closing (and brakes within
    the joints' acceleration limit); an equality's reference gets the feed-forward of an approaching obstacle (and,
    relaxed under joint limits, of the arm's own approach)."""
    if type(lv) is SetBasedLevel:
        return braking(lv._replace(drift=-closing), v, acceleration_limit)
    relaxed = t.entry.form == "relaxed"
    if closing > 0.0 or (relaxed and brakes(acceleration, acceleration_limit)):
        direction = t.task.direction  # type: ignore[attr-defined]
        push = avoidance_feedforward(closing, direction, lv.jacobian, v, relaxed, acceleration)
        return lv._replace(rate=lv.rate + push)  # type: ignore[union-attr]
    return lv


def brakes(acceleration: bool, acceleration_limit: float) -> bool:
    """Whether the relaxed avoidance brakes the arm's own approach (joint limits known, the acceleration level)."""
    return acceleration and acceleration_limit > 0.0


def braking(lv: SetBasedLevel, v: np.ndarray, acceleration_limit: float) -> SetBasedLevel:
    """A set-based distance with its rate at the joint velocity v and the deceleration the joints' limit allows it."""
    rate, deceleration = braking_columns(lv.jacobian[0], v, lv.drift, acceleration_limit)
    return lv._replace(rate=rate, braking=deceleration)


def ee_repulsion(t: AvoidanceStackTask, proximity: Proximity) -> np.ndarray | None:
    """TPM paper, eq. 30: the EE's repulsion r(D_min_ee) n_ee, added to the EE position task's reference."""
    if t.ee_repulsion_params is None or proximity.n_ee is None:
        return None
    return magnitude_kernel(proximity.d_min_ee, *t.ee_repulsion_params, t.entry.eps_ee) * proximity.n_ee


def algorithm1_order(
    has_critical: bool,
    d_minimal: float,
    d_min_ee: float,
    pointing_active: bool,
    eps1: float,
    names: tuple[str, str, str] = ("position", "avoidance", "pointing"),
) -> tuple[list[str], int]:
    """Task names top first, and where the avoidance task went (CA_NONE / ABOVE / BELOW position / LAST).

    `names` are those of the position, avoidance and pointing tasks in the stack, in the order of the slots.
    """
    slots, placement = algorithm1_kernel(has_critical, d_minimal, d_min_ee, pointing_active, eps1)
    return [names[s] for s in slots.tolist()], int(placement)
