"""A scenario running: a robot, its controllers (one active), a schedule of targets, an integrator and a trace.

Every scenario is a configuration (`tb_core.scenario.schema.ScenarioConfig`) of this one class; the control step
itself is the controller's (`tb_core.controller`). It is single-threaded: the server calls every method from the one
thread (by default, the one process) that runs its control loop, and publishes snapshots of `status()` from there.

With the compiled stepper, a step is one compiled call after pinocchio's kinematics (`tb_core.scenario.fused_step`:
the kernel, the saturation, the trace row and the integration); its report (`last`) is built when read. `q`,
`v` and `qddot` are views of the state buffer that call writes: each step updates them in place (copy them to keep
them), and assigning them copies into the buffer.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tb_core.collision.obstacles import Obstacles
from tb_core.collision.proximity import Proximity
from tb_core.controller import Controller, StepReport
from tb_core.controller.compiled_step import CompiledStep
from tb_core.controller.report import TaskReport, task_reports
from tb_core.controller.setup import StackSetup, Stepper
from tb_core.robot.papers import load_robot, planar_to_pin
from tb_core.scenario import schema as cfg
from tb_core.scenario.fused_step import (
    HAS_LAST_MODE,
    LAST_MODE,
    MODE_SWITCHES,
    STEP_BAD_REPULSION,
    STEP_DONE,
    STEP_NON_FINITE_COMMAND,
    ellipse_kernel,
    fused_step,
    integrate_joints,
    integrate_planar,
    state_size,
)
from tb_core.scenario.live_edits import LiveEdits
from tb_core.scenario.obstacle_motion import ObstacleMoves, moves_of
from tb_core.scenario.ruler import Ruler
from tb_core.scenario.targets import Targets
from tb_core.scenario.trace import Trace
from tb_core.scenario.trace_layout import RP_SCHEDULE, RULER_COLUMN, layout_for
from tb_core.validation import all_finite

__all__ = ["Simulation", "Status", "ellipse_kernel", "integrate_joints", "integrate_planar"]


@dataclass
class Status:
    """What a viewer shows of a simulation after a step. Every array is a copy; None where it does not apply."""

    t: float
    q: np.ndarray
    qdot: np.ndarray
    q_pin: np.ndarray  # pinocchio's configuration of q, for drawing the robot
    ee_position: np.ndarray
    ee_rotation: np.ndarray
    target_position: np.ndarray
    target_heading: float | None
    manipulability: float
    manipulability_bounds: tuple[float, ...]
    mode: int
    frozen: tuple[str, ...]
    order: tuple[str, ...]  # the solver's current order, top first
    tasks: list[TaskReport]
    controller: str
    d_minimal: float = math.nan
    d_min_ee: float = math.nan
    active_cp: int = -1  # 1-based index of the critical control point or link, -1 without one
    pointing_direction: np.ndarray | None = None
    half_angle: float | None = None  # rad
    witness: np.ndarray | None = None  # the critical point ...
    witness_obstacle: np.ndarray | None = None  # ... and the nearest obstacle point
    repulsion: np.ndarray | None = None  # the repulsion vector at the critical point (TPM paper, eq. 27)
    control_points: np.ndarray | None = None  # fixed control points (TPM paper), k x 3
    approach_speed: float = math.nan  # the critical pair's obstacle's speed toward the robot (m/s), n^T v_obstacle
    retreat_speed: float = math.nan  # the fastest the critical point can move away along n by eps1 (joint limits)
    limits: str | None = None  # in words, when the obstacle approaches faster than the arm can retreat
    # the pairs the avoidance acts on (`distances`), the critical first, one row each: the distance (m), the distance
    # the controller compares with eps1 and eps2 (the same but for a self pair near at rest, which has thresholds of
    # its own), the robot's witness point and the other one (obstacle or link), world; k x 8, None without witness
    # points
    pairs: np.ndarray | None = None
    path: np.ndarray | None = None  # one turn of a scheduled path, n x 3
    base_home: np.ndarray | None = None


class Simulation(LiveEdits):
    """One scenario running."""

    def __init__(
        self, config: cfg.ScenarioConfig, make_stepper: Callable[[StackSetup], Stepper] = CompiledStep
    ) -> None:
        self.config = config
        self.name, self.description = config.name, config.description
        self.dt, self.duration = config.dt, config.duration
        self.robot, self.ee_frame = load_robot(config.robot)
        self.planar = self.robot.root == "planar"
        n_state = self.robot.nv if self.planar else self.robot.nq
        nv, nq = self.robot.nv, self.robot.nq
        # the state the compiled step reads and writes in place (fused_step): q, qdot, qddot, pinocchio's q, modes
        self._n_state = n_state
        self._state = np.zeros(state_size(n_state, nv, nq))
        self._q, self._v = self._state[:n_state], self._state[n_state : n_state + nv]
        self._qddot = self._state[n_state + nv : n_state + 2 * nv]
        self._q_pin = self._state[n_state + 2 * nv : n_state + 2 * nv + nq]
        self._modes = self._state[n_state + 2 * nv + nq :]
        self._row_plan: tuple[Stepper | None, np.ndarray | None] = (None, None)
        self.q0 = _vector(config.initial, n_state, "initial")
        self.v0 = (
            np.zeros(self.robot.nv)
            if config.initial_velocity is None
            else _vector(config.initial_velocity, self.robot.nv, "initial_velocity")
        )
        self.obstacles = Obstacles()
        # each moving obstacle's moves (step, position), from the robot at its initial posture
        self.obstacle_motions: list[ObstacleMoves | None] = [
            None if ob.motion is None else moves_of(ob.motion, self.robot, self.q0_pin(), self.dt)
            for ob in config.obstacles
        ]
        self._motion_ids: list[str] = []
        m = config.manipulability
        monitor = None if m is None else (m.frame, m.rows, m.measure)
        self.controllers = {
            name: Controller(
                self.robot, c, self.obstacles, ee_frame=self.ee_frame, manipulability=monitor, make_stepper=make_stepper
            )
            for name, c in config.controllers.items()
        }
        self._initial_configs = dict(config.controllers)
        self.targets = Targets(self.controllers)  # the target a viewer moves, once for every controller
        self.controller_name: str = config.controller  # type: ignore[assignment]
        self.ruler: Ruler | None = None
        if config.ruler:
            if self.planar:
                raise ValueError("ruler: the planar robot has no collision shapes to measure")
            self.ruler = Ruler(self.robot, self.controller.ee_frame_id)
        self.layout = layout_for(self)
        self._ruler_column = self.layout.columns.index(RULER_COLUMN) if self.ruler is not None else -1
        self.k = 0
        self.trace = Trace(self.layout.columns, capacity=self.n_steps)
        sched = config.schedule
        self._ellipse_axes = (
            np.array([sched.center, sched.cos, sched.sin]) if isinstance(sched, cfg.EllipseSchedule) else None
        )
        self.path = self._path_points()
        # an ellipse's omega and axes, as the compiled step reads them
        self._schedule = np.zeros(10)
        if self._ellipse_axes is not None:
            self._schedule[0], self._schedule[1:] = sched.omega, self._ellipse_axes.ravel()  # type: ignore[union-attr]
        self._scheduled: tuple[Any, np.ndarray, np.ndarray, np.ndarray] | None = None
        self.reset()

    @property
    def controller(self) -> Controller:
        return self.controllers[self.controller_name]

    @property
    def t(self) -> float:
        return self.k * self.dt

    @property
    def n_steps(self) -> int:
        """Rows t_k = k dt for every t_k <= duration (the end point included when it falls on a step)."""
        return int(np.floor(self.duration / self.dt + 1e-9)) + 1

    @property
    def columns(self) -> tuple[str, ...]:
        return self.layout.columns

    # the state: views of the buffer the compiled step writes (assigning copies into it)
    @property
    def q(self) -> np.ndarray:
        return self._q

    @q.setter
    def q(self, value: np.ndarray) -> None:
        self._q[:] = value

    @property
    def v(self) -> np.ndarray:
        return self._v

    @v.setter
    def v(self, value: np.ndarray) -> None:
        self._v[:] = value

    @property
    def qddot(self) -> np.ndarray:
        return self._qddot

    @qddot.setter
    def qddot(self, value: np.ndarray) -> None:
        self._qddot[:] = value

    @property
    def mode_switches(self) -> int:
        return int(self._modes[MODE_SWITCHES])

    @mode_switches.setter
    def mode_switches(self, value: int) -> None:
        self._modes[MODE_SWITCHES] = value

    @property
    def _last_mode(self) -> int | None:
        return int(self._modes[LAST_MODE]) if self._modes[HAS_LAST_MODE] else None

    @_last_mode.setter
    def _last_mode(self, mode: int | None) -> None:
        self._modes[LAST_MODE], self._modes[HAS_LAST_MODE] = (0.0, 0.0) if mode is None else (mode, 1.0)

    @property
    def last(self) -> StepReport | None:
        """The last step's report (None before the first step), built on the first read after a compiled step."""
        if self._pending is not None:
            stepper, bank, proximity = self._pending
            self._pending = None
            self._last = stepper.report_of_bank(bank, proximity)
        return self._last

    @last.setter
    def last(self, report: StepReport | None) -> None:
        self._pending, self._last = None, report

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the initial state, targets, obstacles and stacks; the trace is cleared."""
        self.k = 0
        self.q, self.v = self.q0.copy(), self.v0.copy()
        self.qddot = np.zeros(self.robot.nv)
        self.obstacles.clear()
        self.obstacles.advance(self.t)  # back to the start: the moves to come are stamped from t = 0
        self._motion_ids = [
            self.obstacles.add(ob.position if motion is None else motion.start, ob.radius)
            for ob, motion in zip(self.config.obstacles, self.obstacle_motions, strict=True)
        ]
        self._next_move = [0] * len(self.obstacle_motions)
        for name, c in self._initial_configs.items():
            self.controllers[name].configure(c)
        self.controller_name = self.config.controller  # type: ignore[assignment]
        target = self._target_task()
        self.targets.reset(self.controller, None if target is None else target.name)
        if self.config.target_at_ee:
            self.target_to_ee()
        self.mode_switches = 0
        self._last_mode: int | None = None
        self._next_setpoint = 0
        self._pending: tuple[CompiledStep, int, Any] | None = None
        self._bank = 0
        self.last = None
        self.trace.clear()

    def q_pin(self) -> np.ndarray:
        return planar_to_pin(self.q) if self.planar else self.q

    def q0_pin(self) -> np.ndarray:
        """Pinocchio's configuration of the initial state."""
        return planar_to_pin(self.q0) if self.planar else self.q0.copy()

    def target_to_ee(self) -> None:
        """The EE target onto the EE and the pointing direction along its axis, where the robot is now (what a
        viewer does by dropping the target onto the EE)."""
        robot = self.robot
        robot.update(self.q_pin())
        ee = robot.frame(self.controller.ee_frame_id).position.copy()
        pointing = self.controller.by_name.get(self.controller.pointing_name)
        axis = None if pointing is None else pointing.task.axis(robot)  # type: ignore[attr-defined]
        self.set_target(ee, direction=axis)

    def _move_obstacles(self) -> None:
        """The scenario's obstacle motions: each move due at this step, made as a page drag makes it
        (`Obstacles.move`, which `move_obstacle` calls: the velocity the controllers use is estimated from these
        moves as from a drag's), before the step's clock is set. An obstacle a viewer removed moves no more."""
        for i, motion in enumerate(self.obstacle_motions):
            if motion is None:
                continue
            j = self._next_move[i]
            if j < len(motion.steps) and motion.steps[j] == self.k:
                self._next_move[i] = j + 1
                try:
                    self.obstacles.move(self._motion_ids[i], motion.positions[j])
                except ValueError:  # removed by a viewer: unknown id
                    continue

    # ------------------------------------------------------------------ one step
    def step(self) -> np.ndarray:
        """Advance one control step; record and return the trace row of the state before it."""
        self._move_obstacles()
        d_ruler = math.nan
        if self.ruler is not None:  # at the state the row records, with the obstacles where this step sees them
            self.ruler.place(self.q_pin())
            d_ruler = self.ruler.nearest(self.obstacles.centres, self.obstacles.radii)
        controller = self.controllers[self.controller_name]
        stepper = controller.stepper
        row = None
        if type(stepper) is CompiledStep:
            plan = self._plan_for(controller, stepper)
            if plan is not None:
                row = self._compiled_step(stepper, plan)
        if row is None:
            self.apply_schedule()
            self.obstacles.advance(self.t)
            row = self.record_and_integrate(controller.step(self.q_pin(), self.v, self.dt))
        if self.ruler is not None:
            row[self._ruler_column] = d_ruler
        return row

    def _plan_for(self, controller: Controller, stepper: CompiledStep) -> np.ndarray | None:
        """The trace layout's row plan for this stepper, made once per configuration, with the entry an ellipse
        schedule feeds inside the compiled step (a 3-D position task's)."""
        planned, plan = self._row_plan
        if planned is stepper:
            return plan
        plan = self.layout.row_plan(controller)
        self._scheduled = None
        sched = self.config.schedule
        if plan is not None and isinstance(sched, cfg.EllipseSchedule):
            k = next((k for k, t in enumerate(controller.tasks) if t.name == sched.task), -1)
            if k >= 0 and controller.tasks[k].kind == "position" and stepper.rows[k] == 3:
                plan[RP_SCHEDULE] = k
                row = stepper.inputs[k]
                rate, acc = stepper.input_rate, stepper.input_acceleration
                self._scheduled = (controller.tasks[k].task, row[0:3], row[rate : rate + 3], row[acc : acc + 3])
        self._row_plan = (stepper, plan)
        return plan

    def _bind_schedule(self) -> None:
        """The scheduled task's desired value, rate and acceleration are the compiled step's inputs (which it
        writes), so that whoever reads the task sees them; bound again after an edit replaced them."""
        task, desired, rate, acceleration = self._scheduled  # type: ignore[misc]
        bound = task.desired is desired and task.desired_rate is rate and task.desired_acceleration is acceleration
        if not bound:
            task.desired, task.desired_rate, task.desired_acceleration = desired, rate, acceleration

    def _compiled_step(self, stepper: CompiledStep, plan: np.ndarray) -> np.ndarray:
        """`step` as one compiled call after the kinematics and distances (fused_step)."""
        self._schedule_compiled(plan)
        return self._call_compiled(stepper, plan, self._sense_compiled(stepper))

    def _schedule_compiled(self, plan: np.ndarray) -> None:
        """The schedule (an ellipse's is the compiled call's) and the obstacles' moves."""
        if plan[RP_SCHEDULE] >= 0:
            self._bind_schedule()
        else:
            self.apply_schedule()
        self.obstacles.advance(self.t)

    def _sense_compiled(self, stepper: CompiledStep) -> Proximity | None:
        """Pinocchio's kinematics, the entries' inputs and python-fcl's distances, loaded for the compiled call."""
        if self.planar:
            self._q_pin[:] = planar_to_pin(self._q)
            q_pin = self._q_pin
        else:
            q_pin = self._q
        proximity = stepper.sense(q_pin, self._v)
        stepper.load(proximity)
        return proximity

    def _call_compiled(self, stepper: CompiledStep, plan: np.ndarray, proximity: Proximity | None) -> np.ndarray:
        """The compiled call: kernel, saturation, trace row and integration; its errors raised as the step by step
        path raises them, with the state, the trace and the last report as they were."""
        robot, obstacles, bank = self.robot, self.obstacles, 1 - self._bank
        row = self.trace.new_row()
        done = fused_step(
            stepper.ints,
            stepper.floats,
            bank,
            robot._supports,
            robot.placements,
            robot.joint_jacobians,
            robot.joint_jacobian_rates,
            obstacles.centres,
            obstacles.radii,
            obstacles.velocities,
            self._state,
            self._n_state,
            self.planar,
            row,
            plan,
            self._schedule,
            self.dt,
            self.k * self.dt,
        )
        if done in (STEP_BAD_REPULSION, STEP_NON_FINITE_COMMAND):
            self.trace.drop_last()
            out = stepper.out_banks[bank]
            if done == STEP_BAD_REPULSION:
                raise ValueError(stepper.bad_repulsion(out))
            raise FloatingPointError(stepper.non_finite(out[stepper.at_command]))
        self._pending, self._bank = (stepper, bank, proximity), bank
        if done != STEP_DONE:  # the state would leave the floats: as _integrate says it
            command = stepper.out_banks[bank][stepper.at_saturated]
            self._integrate(command)
        self.k += 1
        return row

    def record_and_integrate(self, report: StepReport) -> np.ndarray:
        """The trace row of the state before the step and its report, then the state after it."""
        if self._last_mode is not None and report.mode != self._last_mode:
            self.mode_switches += 1
        self._last_mode = report.mode
        self.last = report
        row = self.trace.new_row()
        self.layout.fill(row, self, report)
        self._integrate(report.command)
        return row

    def _integrate(self, command: np.ndarray) -> None:
        """The state after the command; a state that would overflow raises and stays as it was (a fault the next
        finite step clears, instead of a NaN that every later step inherits)."""
        if self.planar:
            q, v, qddot = integrate_planar(self.q, command, self.dt), command, self.qddot
        else:
            q, v, qddot = integrate_joints(self.q, self.v, command, self.dt, self.controller.acceleration)
        if not (all_finite(q) and all_finite(v)):
            raise FloatingPointError(f"the state would leave the floats: q {q.tolist()}, qdot {v.tolist()}")
        self.q, self.v, self.qddot = q, v, qddot
        self.k += 1

    def safe_command(self) -> None:
        """Hold the robot after a fault for one step: stop within the limits of a saturation stage, or brake at the
        acceleration level and stop at the velocity level; a state that cannot even brake finitely stops dead."""
        try:
            self._integrate(self.controller.safe_command(self.v, self.q_pin(), self.dt))
        except FloatingPointError:
            self.v, self.qddot = np.zeros(self.robot.nv), np.zeros(self.robot.nv)
            self.k += 1

    def run(self, n_steps: int | None = None, progress: Callable[[int], None] | None = None) -> Trace:
        """Step n_steps times (the scenario's duration by default)."""
        for _ in range(self.n_steps if n_steps is None else n_steps):
            self.step()
            if progress is not None:
                progress(1)
        return self.trace

    # ------------------------------------------------------------------ schedule
    def apply_schedule(self) -> None:
        sched = self.config.schedule
        if sched is None:
            return
        task = self.controller.by_name.get(sched.task)
        if task is None:
            return
        if isinstance(sched, cfg.EllipseSchedule):
            p, pd, pdd = ellipse_kernel(self._ellipse_axes, sched.omega, self.t)
            # the task's own desired value, rate and acceleration: its reference follows (TPM paper, eq. 12)
            task.task.desired, task.task.desired_rate, task.task.desired_acceleration = p, pd, pdd
            return
        # each setpoint applies from step round(t / dt)
        while self._next_setpoint < len(sched.setpoints):
            t_sp, *target = sched.setpoints[self._next_setpoint]
            if self.k < round(t_sp / self.dt):
                break
            task.task.set_desired(target)  # type: ignore[attr-defined]
            self._next_setpoint += 1

    def _path_points(self) -> np.ndarray | None:
        """One turn of a scheduled ellipse, for viewers."""
        sched = self.config.schedule
        if not isinstance(sched, cfg.EllipseSchedule):
            return None
        return np.array(
            [
                ellipse_kernel(self._ellipse_axes, sched.omega, t)[0]
                for t in np.linspace(0, 2 * np.pi / sched.omega, 120)
            ]
        )

    # ------------------------------------------------------------------ viewing
    def status(self) -> Status:
        robot = self.robot
        robot.update(self.q_pin())
        fk = robot.frame(self.controller.ee_frame_id)
        c = self.controller
        report = self.last
        # the stack as it is now (an edit since the last step shows at once), with what the last step measured
        tasks = list(
            task_reports(c.tasks, {})
            if report is None
            else task_reports(c.tasks, report.evaluations, report.order, report.frozen)
        )
        target_position, target_heading = self._target()
        pointing = c.by_name.get(c.pointing_name)
        prox = None if report is None else report.proximity
        avoid = c.avoidance
        bounds = tuple(t.entry.lower for t in c.tasks if t.kind == "manipulability" and t.entry.enabled)
        manipulability = report.manipulability if report is not None else math.nan
        if report is None and c.monitor is not None:
            manipulability = float(c.monitor[0].evaluate(robot).value[0])
        status = Status(
            t=self.t,
            q=self.q.copy(),
            qdot=self.v.copy(),
            q_pin=np.array(robot.q, dtype=float),
            ee_position=fk.position.copy(),
            ee_rotation=fk.rotation.copy(),
            target_position=target_position,
            target_heading=target_heading,
            manipulability=manipulability,
            manipulability_bounds=bounds,
            mode=0 if report is None else report.mode,
            frozen=() if report is None else report.frozen,
            order=() if report is None else report.order,
            tasks=tasks,
            controller=self.controller_name,
            path=None if self.path is None else self.path.copy(),
        )
        if pointing is not None:
            status.pointing_direction = pointing.task.direction.copy()  # type: ignore[attr-defined]
            status.half_angle = pointing.task.half_angle  # type: ignore[attr-defined]
        base = next((t for t in c.tasks if t.kind == "base_position"), None)
        if base is not None:
            status.base_home = base.task.desired.copy()
        if prox is not None and avoid is not None:
            has_critical = prox.critical >= 0 and prox.d_minimal < avoid.entry.eps2
            status.d_minimal, status.d_min_ee = prox.d_minimal, prox.d_min_ee
            status.active_cp = prox.critical + 1 if has_critical else -1
            status.control_points = None if prox.control_points is None else prox.control_points.copy()
            if prox.pairs:
                status.pairs = np.array([(p.distance, p.acted, *p.witness, *p.witness_other) for p in prox.pairs])
            if prox.critical >= 0:
                status.witness = prox.witness.copy()  # type: ignore[union-attr]
                status.witness_obstacle = prox.witness_obstacle.copy()  # type: ignore[union-attr]
                if report is not None and report.evaluations.get(avoid.name) is not None:
                    status.repulsion = avoid.repulsion_vector()
                    # the pair of the avoidance's first row: the nearest, or one ranked above it (`pair_priority`)
                    acting = self.controller.stepper.acting(prox)
                    distance = prox.d_minimal if acting is prox else acting.pairs[0].distance
                    jacobian = report.evaluations[avoid.name].jacobian  # type: ignore[union-attr]
                    self._retreat(status, acting.obstacle, distance, jacobian)
        return status

    def _retreat(self, status: Status, obstacle: int, distance: float, jacobian: np.ndarray) -> None:
        """The critical obstacle's approach against what the arm can do: the fastest the critical point can move
        away along n by the time the distance is down to eps1, from its speed along n now, J_n qdot, accelerating
        at most sum_i |J_n,i| qddot_max,i over the margin d - eps1, and at most sum_i |J_n,i| qdot_max,i (J_n = n^T
        J_c, the relaxed row of the pair the avoidance acts on first, at `distance` d, its obstacle `obstacle`)."""
        avoid, saturation = self.controller.avoidance, self.controller.saturation
        assert avoid is not None
        direction = avoid.task.direction  # type: ignore[attr-defined]
        # the 3-D form's rows are J_c; the relaxed form's are n^T J_c, one per pair, the critical pair's first
        J_n = direction @ jacobian if avoid.entry.form == "3d" else jacobian[0]
        if obstacle >= 0:
            status.approach_speed = float(direction @ self.obstacles.velocities[obstacle])
        if saturation is None:
            return
        margin = max(distance - avoid.entry.eps1, 0.0)
        braking = float(J_n @ self.v) + math.sqrt(2.0 * float(np.abs(J_n) @ saturation.acceleration) * margin)
        status.retreat_speed = min(float(np.abs(J_n) @ saturation.velocity), braking)
        if status.approach_speed > status.retreat_speed:
            status.limits = (
                f"sphere approaching at {status.approach_speed:.2f} m/s; the arm can retreat at most "
                f"{status.retreat_speed:.2f} m/s here"
            )

    def _target(self) -> tuple[np.ndarray, float | None]:
        """The target the viewer drags: the EE position task's, with the heading of a planar pose."""
        task = self._target_task()
        if task is None:
            return self.robot.frame(self.controller.ee_frame_id).position.copy(), None
        desired = np.asarray(task.task.desired, dtype=float)
        if task.kind == "planar_pose":
            return np.array([desired[0], desired[1], 0.0]), float(desired[2])
        return desired.copy(), None

    def _target_task(self) -> Any:
        return next((t for t in self.controller.tasks if t.kind in ("position", "planar_pose")), None)


def _vector(values: list[float], n: int, what: str) -> np.ndarray:
    if len(values) != n:
        raise ValueError(f"{what}: expected {n} numbers for this robot, got {len(values)}")
    return np.array(values, dtype=float)
