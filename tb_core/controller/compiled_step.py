"""A controller's step as one compiled call: every task evaluated, the references, the stack policy and the solve
(with the set-based mode selection) in one numba kernel on pinocchio's live arrays.

`CompiledStep(setup)` packs a controller's stack once per configuration into a plan, one row per entry (`plan_i`,
`plan_f`; the set-based scalars in `sb_i`, `sb_f`), for every task kind of the configuration. `step` then makes three
calls: pinocchio's kinematics, the distances when they need python-fcl (witness points; fixed control points are
measured inside the kernel), and the kernel; the controller saturates the command. The kernel calls the same compiled
functions as the phase-by-phase path (`point_kinematics`, `pointing_kernel`, `manipulability_task_kernel`,
`point_proximity`, `relaxed_rows`, the references, `algorithm1_kernel`, `solve_kernel`, `select_mode_kernel`), so the
math has one source; the tasks' own phase-by-phase step in Python (`tests/support/phased_step.py`) is the reference
`tests/core/test_compiled_stack.py` holds it to, step by step.

The avoidance acts on the controller's `distances` nearest pairs (the critical one, TPM paper eq. 22, and with k > 1
the next ones below eps2): one relaxed row each in its level (eq. 29), or one set-based distance task each.

What the step measured comes back in one array (`out`, laid out at planning) and one array of codes; the report's
evaluations are views of `out`. The plan and the step's state are also packed into two buffers (`ints`, `floats`;
the attributes are views of them), on which a simulation runs the kernel inside one larger compiled call with the
saturation, its trace row and the integration (`tb_core.scenario.fused_step`), the report built from what that call
wrote only when read (`report_of_bank`).
"""

from __future__ import annotations

import math
from operator import attrgetter, is_
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit

from tb_core.collision.proximity import NO_OBSTACLE, PointProximity, Proximity, point_proximity
from tb_core.collision.repulsion import magnitude_kernel
from tb_core.controller.kinds import KINDS
from tb_core.controller.layout import (
    C_ACCELERATION,
    C_ALGORITHM1,
    C_AV_MEAN,
    C_AV_RELAXED,
    C_AVOIDANCE,
    C_BACKWARD,
    C_EE_REPULSION,
    C_EE_TASK,
    C_FIXED_POINTS,
    C_IN_ACCELERATION,
    C_IN_DIRECTION,
    C_IN_RATE,
    C_MANIPULABILITY,
    C_MONITOR,
    C_MONITOR_FIRST,
    C_MONITOR_FRAME,
    C_MONITOR_MEASURE,
    C_MONITOR_SHARED,
    C_POINTING,
    C_POSITION,
    C_SATURATION,
    C_SOLVER,
    C_WITH_JDOT,
    F_AXIS,
    F_K,
    F_KD,
    F_KP,
    F_REACH,
    F_REACH_MAX,
    F_REACH_MIN,
    G_BODY,
    G_BRAKING,
    G_D_EE_ABSENT,
    G_EE,
    G_EPS1,
    G_EPS2,
    G_EPS_EE,
    G_NULL_DAMPING,
    G_SMOOTHING,
    G_TPM_EPS,
    G_TPM_LAMBDA,
    I_ENABLED,
    I_FIRST_JOINT,
    I_FRAME,
    I_FRAME_ROWS,
    I_KIND,
    I_MEASURE,
    I_N_SB,
    I_REACH,
    I_ROLE,
    I_ROWS,
    I_SB0,
    I_SHARES,
    IN_DESIRED,
    K_AV_EVALUATED,
    K_BAD_REPULSION,
    K_CRITICAL,
    K_HAS_N_EE,
    K_HAS_NORMAL,
    K_HAS_TOP,
    K_JOINT_LIMITS,
    K_LEVELS,
    K_MANIPULABILITY,
    K_MODE,
    K_N_LEVELS,
    K_NEAREST,
    K_ORIENTATION,
    K_PLACEMENT,
    K_PLANAR_POSE,
    K_POINTING,
    K_POSE,
    K_POSITION,
    K_POSTURE,
    LEVEL_BASE,
    N_CTRL_F,
    N_CTRL_I,
    N_PLAN_F,
    N_PLAN_I,
    N_SB_F,
    N_SB_I,
    N_SCALARS,
    O_COMMAND,
    O_DIRECTION,
    O_ERROR,
    O_J,
    O_JDOT,
    O_N_EE,
    O_NORMAL,
    O_POINTS,
    O_SATURATED,
    O_SCALARS,
    O_TOP,
    O_VALUE,
    PX_F_PAIRS,
    PX_F_SCALE,
    PX_F_STRIDE,
    PX_I_PAIRS,
    PX_I_STRIDE,
    R_EQUALITY,
    R_INEQUALITY,
    R_SET_BASED,
    ROLES,
    S_D_MIN_EE,
    S_D_MINIMAL,
    S_MAGNITUDE,
    S_MANIPULABILITY,
    SB_GAIN,
    SB_HAS_HELD,
    SB_HELD_LOWER,
    SB_HELD_UPPER,
    SB_LOWER,
    SB_Q,
    SB_UPPER,
    SB_V,
)
from tb_core.controller.packing import pack
from tb_core.controller.policy import AVOIDANCE_SLOT, CA_NONE, POSITION_SLOT, algorithm1_kernel, avoidance_placement
from tb_core.controller.report import StepReport
from tb_core.controller.stack_tasks import backward_jdot_v_kernel
from tb_core.robot.model import point_kinematics
from tb_core.solvers.set_based import SB_COLUMNS, SOLVER_CODES, braking_columns, select_mode_kernel, solve_kernel
from tb_core.tasks import JointPositionTask, TaskEval
from tb_core.tasks.base import acceleration_reference_kernel, wrap_scalar
from tb_core.tasks.collision import avoidance_feedforward, relaxed_rows, repulsion_direction
from tb_core.tasks.frame_orientation import orientation_kernel
from tb_core.tasks.frame_position import nearest_reachable
from tb_core.tasks.manipulability import MEASURES, manipulability_task_kernel
from tb_core.tasks.pointing import pointing_kernel
from tb_core.validation import all_finite

if TYPE_CHECKING:
    from tb_core.controller.setup import StackSetup
    from tb_core.controller.stack_tasks import StackTask
    from tb_core.tasks import SetBasedTask


class CompiledStep:
    """A controller stepped in one compiled call (see the module)."""

    def __init__(self, setup: StackSetup) -> None:
        self.setup = setup
        self.no_prox_i, self.no_prox_f = no_proximity(setup.config.distances)
        # the pairs the set-based distance tasks held at the last step, by key, slot by slot (their frozen state
        # follows the pair, not the slot: the slots are ordered nearest first)
        self._pair_keys: list[int] = []
        self._plan_entries()
        self._plan_controller()
        self._plan_outputs()
        self._pack()

    def _plan_entries(self) -> None:
        """A plan row per entry, a row of sb_i / sb_f per set-based scalar, and where each entry's outputs go."""
        setup, tasks, nv = self.setup, self.setup.tasks, self.setup.robot.nv
        T = len(tasks)
        self.plan_i, self.plan_f = np.zeros((T, N_PLAN_I), dtype=np.int64), np.zeros((T, N_PLAN_F))
        scalars = [sb for t in tasks if t.role == "set-based" for sb in t.set_based_tasks()]
        self.sb_i, self.sb_f = np.full((len(scalars), N_SB_I), -1, dtype=np.int64), np.zeros((len(scalars), N_SB_F))
        # per entry, the rows it takes of its frame's (6 x nv) Jacobian: a position's axes, a manipulability's rows
        self.level_names: list[list[str]] = []  # per entry, its levels' names (a joint limit's per joint)
        frame_rows: list[list[int]] = []  # per entry, the rows it takes of its frame's (6 x nv) Jacobian
        self.size, sb = 0, 0
        for k, t in enumerate(tasks):
            ints, floats = self.plan_i[k], self.plan_f[k]
            ints[I_KIND], ints[I_ROLE], ints[I_ENABLED] = KINDS[t.kind].code, ROLES[t.role], t.entry.enabled
            ints[I_SHARES] = next((j for j in range(k) if t.key is not None and tasks[j].key == t.key), -1)
            rows, taken = _plan_task(t, ints, floats)
            frame_rows.append(taken)
            names = [s.name for s in t.set_based_tasks()] if t.role == "set-based" else [t.name]
            self.level_names.append(names)
            if t.role == "set-based":
                ints[I_SB0], ints[I_N_SB] = sb, len(names)
                for s in t.set_based_tasks():
                    self._plan_set_based(sb, s, setup.held.get(s.name))
                    sb += 1
            for key, n in ((O_VALUE, rows), (O_ERROR, rows), (O_J, rows * nv), (O_JDOT, rows)):
                ints[key] = self.size
                self.size += n
        self.frame_rows = np.zeros((T, max(6, *map(len, frame_rows))), dtype=np.int64)
        for k, taken in enumerate(frame_rows):
            self.frame_rows[k, : len(taken)] = taken
        self.rows = self.plan_i[:, I_ROWS].tolist()
        self.roles = self.plan_i[:, I_ROLE].tolist()
        # per entry: its name, the name of the entry whose evaluation it shares ("" for none), whether it is the
        # avoidance, and where its value, error, Jacobian (and its shape) and Jdot v are in `out`
        self._views = []
        for k, t in enumerate(tasks):
            row, n = self.plan_i[k].tolist(), self.rows[k]
            at = {
                key: slice(row[key], row[key] + size)
                for key, size in ((O_VALUE, n), (O_ERROR, n), (O_J, n * nv), (O_JDOT, n))
            }
            shares = tasks[row[I_SHARES]].name if row[I_SHARES] >= 0 else ""
            self._views.append(
                (t.name, shares, t.kind == "avoidance", at[O_VALUE], at[O_ERROR], at[O_J], (n, nv), at[O_JDOT])
            )
        self.frozen_prev = np.zeros(len(scalars), dtype=np.int64)

    def _plan_controller(self) -> None:
        """ctrl_i / ctrl_f: the level, solver and policy, the avoidance's distances and repulsion, the monitor."""
        setup, tasks = self.setup, self.setup.tasks
        config = setup.config
        self.ctrl_i, self.ctrl_f = np.full(N_CTRL_I, -1, dtype=np.int64), np.zeros(N_CTRL_F)
        c, f = self.ctrl_i, self.ctrl_f
        c[C_ACCELERATION], c[C_WITH_JDOT] = setup.acceleration, setup.with_jdot
        c[C_BACKWARD] = setup.acceleration and config.jdot == "backward"
        c[C_SOLVER], c[C_ALGORITHM1] = SOLVER_CODES[config.solver], config.policy == "algorithm1"
        slot = {t.name: k for k, t in enumerate(tasks)}
        c[C_POSITION] = slot.get(setup.position_name, -1)
        c[C_POINTING] = slot.get(setup.pointing_name, -1)
        f[G_NULL_DAMPING], f[G_TPM_EPS], f[G_TPM_LAMBDA] = (
            config.null_space_damping,
            config.tpm.eps,
            config.tpm.lambda_max,
        )
        f[G_SMOOTHING] = config.smoothing
        c[C_SATURATION] = setup.saturation is not None
        # the joints' smallest acceleration limit, which the set-based distance tasks brake within (0: no limits)
        f[G_BRAKING] = 0.0 if setup.saturation is None else float(setup.saturation.acceleration.min())
        avoidance = setup.avoidance
        self.fixed_points: PointProximity | None = None
        if avoidance is not None:
            e = avoidance.entry
            c[C_AVOIDANCE], c[C_EE_TASK] = slot[avoidance.name], slot.get(e.ee_task, -1)
            c[C_AV_RELAXED], c[C_AV_MEAN] = e.form == "relaxed", e.direction_rule == "mean"
            f[G_EPS1], f[G_EPS2], f[G_EPS_EE], f[G_D_EE_ABSENT] = e.eps1, e.eps2, e.eps_ee, avoidance.d_ee_absent
            f[G_BODY : G_BODY + 3] = avoidance.body_repulsion
            c[C_EE_REPULSION] = avoidance.ee_repulsion_params is not None
            if avoidance.ee_repulsion_params is not None:
                f[G_EE : G_EE + 3] = avoidance.ee_repulsion_params
            if isinstance(setup.distances, PointProximity):
                self.fixed_points = setup.distances
                c[C_FIXED_POINTS] = 1
        self.cp_frames = np.zeros(0, dtype=np.int64) if self.fixed_points is None else self.fixed_points.frame_ids
        self.cp_offsets = np.zeros((0, 3)) if self.fixed_points is None else self.fixed_points.offsets
        # the manipulability reported: the monitor's (its own, or an entry's with the same measure), else the stack's
        c[C_MANIPULABILITY] = slot.get(setup.manipulability_name, -1)
        c[C_MONITOR] = setup.monitor is not None
        self.monitor_rows = np.zeros(0, dtype=np.int64)
        if setup.monitor is not None:
            task, key = setup.monitor
            c[C_MONITOR_SHARED] = next((k for k, t in enumerate(tasks) if t.key == key), -1)
            c[C_MONITOR_FRAME], c[C_MONITOR_MEASURE] = task.frame_id, MEASURES[task.measure]
            c[C_MONITOR_FIRST] = task.joints.start
            self.monitor_rows = np.asarray(task.rows, dtype=np.int64)

    def _plan_outputs(self) -> None:
        """Where the step's other outputs go in `out`, the inputs' layout, the state kept between steps."""
        c, robot, T = self.ctrl_i, self.setup.robot, len(self.setup.tasks)
        nv = robot.nv
        for key, n in (
            (O_COMMAND, nv),
            (O_POINTS, 3 * len(self.cp_frames)),
            (O_NORMAL, 3),
            (O_N_EE, 3),
            (O_DIRECTION, 3),
            (O_SCALARS, N_SCALARS),
            (O_TOP, nv),
            (O_SATURATED, nv),
        ):
            c[key] = self.size
            self.size += n
        self.codes_size = K_LEVELS + max(1, sum(len(n) for n in self.level_names))
        most = max(3, *self.rows)  # rows of the largest entry
        desired = max(12, most)
        c[C_IN_RATE], c[C_IN_ACCELERATION], c[C_IN_DIRECTION] = desired, desired + most, desired + 2 * most
        self.inputs = np.zeros((T, desired + 2 * most + 3))
        self.input_rate, self.input_acceleration = int(c[C_IN_RATE]), int(c[C_IN_ACCELERATION])
        at = (int(c[C_IN_RATE]), int(c[C_IN_ACCELERATION]), int(c[C_IN_DIRECTION]))
        self._feeds = [feed for k, t in enumerate(self.setup.tasks) if (feed := _feed(t, k, *at)) is not None]
        # for the backward differences: each entry's last Jacobian, the last step's kinematics
        self.prev_J = np.zeros((T, most, nv))
        self.prev_placements = np.zeros_like(robot.placements)
        self.prev_J_world = np.zeros((6, nv), order="F")
        self.has_prev = np.zeros(T + 1, dtype=np.int64)  # per entry, then the kinematics
        self._plan_globals()

    def _pack(self) -> None:
        """Every array of the plan and of the step's state moved into two buffers (`ints`, `floats`); the
        attributes become views of them, so the Python side reads and writes them as before."""
        sat = self.setup.saturation
        no_int, no_float = np.zeros(0, dtype=np.int64), np.zeros(0)
        self.ints, self.floats, int_views, float_views = pack(
            [
                self.plan_i,
                self.frame_rows,
                self.sb_i,
                self.ctrl_i,
                self.monitor_rows,
                self.cp_frames,
                self.has_prev,
                self.frozen_prev,
                self.no_prox_i,
                np.zeros((2, self.codes_size), dtype=np.int64),
                no_int if sat is None else sat.q_index,
                no_int if sat is None else sat.v_index,
            ],
            [
                self.plan_f,
                self.sb_f,
                self.ctrl_f,
                self.cp_offsets,
                self.inputs,
                self.prev_J,
                self.prev_placements,
                self.prev_J_world,
                np.zeros((2, self.size)),
                self.no_prox_f,
                _IDENTITY,  # the base's rotation (a floating base's loaded every step)
                no_float if sat is None else sat.velocity,
                no_float if sat is None else sat.acceleration,
                no_float if sat is None else sat.lower,
                no_float if sat is None else sat.upper,
            ],
        )
        (self.plan_i, self.frame_rows, self.sb_i, self.ctrl_i, self.monitor_rows, self.cp_frames) = int_views[:6]
        self.has_prev, self.frozen_prev, self.prox_i, self.code_banks = int_views[6:10]
        (self.plan_f, self.sb_f, self.ctrl_f, self.cp_offsets, self.inputs, self.prev_J) = float_views[:6]
        self.prev_placements, self.prev_J_world, self.out_banks, self.prox_f, self.base_rotation = float_views[6:11]

    def _pack_proximity(self, p: Proximity) -> tuple[np.ndarray, np.ndarray]:
        i, f = np.zeros_like(self.no_prox_i), np.zeros_like(self.no_prox_f)
        _pack_proximity_into(p, i, f)
        return i, f

    def load(self, proximity: Proximity | None) -> None:
        """What the packed call reads besides the plan: the distances python-fcl measured, the base's rotation."""
        if proximity is not None:
            _pack_proximity_into(proximity, self.prox_i, self.prox_f)
        robot = self.setup.robot
        if robot.root != "fixed":
            self.base_rotation[:] = robot.base_rotation()

    def report_of_bank(self, bank: int, proximity: Proximity | None) -> StepReport:
        """The report of the packed step that wrote `bank` (copies: the bank is written again two steps later),
        its command saturated."""
        out, code = self.out_banks[bank].copy(), self.code_banks[bank].tolist()
        report = self._report(out, code, proximity)
        report.command = out[self.at_saturated]
        return report

    def _at(self, key: int, n: int) -> slice:
        start = int(self.ctrl_i[key])
        return slice(start, start + n)

    def _plan_globals(self) -> None:
        """Where the step's outputs other than the entries' are in `out`."""
        nv, at = self.setup.robot.nv, self._at
        self.at_command, self.at_normal, self.at_n_ee = at(O_COMMAND, nv), at(O_NORMAL, 3), at(O_N_EE, 3)
        self.at_direction, self.at_points = at(O_DIRECTION, 3), at(O_POINTS, 3 * len(self.cp_frames))
        self.at_scalars, self.at_top, self.at_saturated = at(O_SCALARS, N_SCALARS), at(O_TOP, nv), at(O_SATURATED, nv)
        self.cp_frame_list = self.cp_frames.tolist()

    def _plan_set_based(self, i: int, s: SetBasedTask, held: SetBasedTask | None) -> None:
        task = s.task
        if isinstance(task, JointPositionTask):  # a joint limit
            self.sb_i[i, SB_Q], self.sb_i[i, SB_V] = task.q_index, task.v_index
        self.sb_f[i, SB_LOWER], self.sb_f[i, SB_UPPER], self.sb_f[i, SB_GAIN] = s.lower, s.upper, s.gain
        if held is not None:
            self.sb_f[i, SB_HELD_LOWER], self.sb_f[i, SB_HELD_UPPER], self.sb_f[i, SB_HAS_HELD] = (
                held.lower,
                held.upper,
                1.0,
            )

    def reset(self) -> None:
        """Forget the previous step (the backward differences start again from zero, nothing was frozen)."""
        self.has_prev[:] = 0
        self.frozen_prev[:] = 0
        self._pair_keys = []

    def step(self, q: np.ndarray, v: np.ndarray, dt: float) -> StepReport:
        proximity = self.sense(q, v)
        return self.report(*self.solve(dt, proximity), q, v, dt)

    def sense(self, q: np.ndarray, v: np.ndarray) -> Proximity | None:
        """Pinocchio's kinematics, the entries' inputs, and the distances when python-fcl measures them."""
        setup, robot = self.setup, self.setup.robot
        robot.update(q, v, with_jdot=setup.with_jdot)
        for feed in self._feeds:
            feed(self.inputs)
        if setup.distances is None or self.fixed_points is not None:
            return None
        e = setup.avoidance.entry  # type: ignore[union-attr]
        proximity = measure(setup, robot)
        if e.role == "set-based" and setup.config.distances > 1:
            self._follow_pairs(proximity)
        return proximity

    def _follow_pairs(self, proximity: Proximity) -> None:
        """Each set-based distance task's frozen state moved to the slot its pair holds now (nearest first), a pair
        new among them starting free."""
        keys = [pair.key for pair in proximity.pairs]
        if keys == self._pair_keys:
            return
        av = self.setup.tasks.index(self.setup.avoidance)  # type: ignore[arg-type]
        sb0, count = int(self.plan_i[av, I_SB0]), int(self.plan_i[av, I_N_SB])
        was = dict(zip(self._pair_keys, self.frozen_prev[sb0 : sb0 + count].tolist(), strict=False))
        now = [was.get(key, 0) for key in keys[:count]]
        self.frozen_prev[sb0 : sb0 + count] = 0
        self.frozen_prev[sb0 : sb0 + len(now)] = now
        self._pair_keys = keys[:count]

    def solve(self, dt: float, proximity: Proximity | None) -> tuple[np.ndarray, list[int], Proximity | None]:
        """The kernel: every entry evaluated, the references, the policy and the solve, into (out, codes)."""
        setup, robot = self.setup, self.setup.robot
        prox_i, prox_f = (self.no_prox_i, self.no_prox_f) if proximity is None else self._pack_proximity(proximity)
        out, codes = np.empty(self.size), np.zeros(self.codes_size, dtype=np.int64)
        Rb = robot.base_rotation() if robot.root != "fixed" else _IDENTITY
        obstacles = setup.obstacles
        stack_kernel(
            robot.placements,
            robot.joint_jacobians,
            robot.joint_jacobian_rates,
            robot._supports,
            robot.q,
            robot.v,
            dt,
            Rb,
            self.plan_i,
            self.plan_f,
            self.frame_rows,
            self.sb_i,
            self.sb_f,
            self.ctrl_i,
            self.ctrl_f,
            self.monitor_rows,
            self.inputs,
            self.cp_frames,
            self.cp_offsets,
            obstacles.centres,
            obstacles.radii,
            obstacles.velocities,
            prox_i,
            prox_f,
            self.prev_J,
            self.prev_placements,
            self.prev_J_world,
            self.has_prev,
            self.frozen_prev,
            out,
            codes,
        )
        code = codes.tolist()
        if code[K_BAD_REPULSION]:
            raise ValueError(self.bad_repulsion(out))
        return out, code, proximity

    def report(
        self, out: np.ndarray, code: list[int], proximity: Proximity | None, q: np.ndarray, v: np.ndarray, dt: float
    ) -> StepReport:
        """The command (the controller saturates it) and the step's record, as views of `out`."""
        command = out[self.at_command]
        if not all_finite(command):
            raise FloatingPointError(self.non_finite(command))
        return self._report(out, code, proximity)

    def non_finite(self, command: np.ndarray) -> str:
        return f"{self.setup.config.solver} returned a non-finite command {command.tolist()}"

    def bad_repulsion(self, out: np.ndarray) -> str:
        magnitude = out[self.at_scalars][S_MAGNITUDE]
        return (
            f"{self.setup.avoidance.name}: bad repulsion direction "  # type: ignore[union-attr]
            f"{out[self.at_normal].tolist()} or magnitude {magnitude}"
        )

    def _report(self, out: np.ndarray, code: list[int], proximity: Proximity | None) -> StepReport:
        setup = self.setup
        command = out[self.at_command]
        evaluations, proximity = self._evaluations(out, code, proximity)
        # the solved stack: every equality level and the frozen set-based ones, top first
        names, roles = self.level_names, self.roles
        order, frozen = [], []
        for level in code[K_LEVELS : K_LEVELS + code[K_N_LEVELS]]:
            entry, scalar = divmod(level, LEVEL_BASE)
            is_frozen = scalar >= LEVEL_BASE // 2
            name = names[entry][scalar % (LEVEL_BASE // 2)]
            if roles[entry] != R_SET_BASED or is_frozen:
                order.append(name)
            if is_frozen:
                frozen.append(name)
        placement = code[K_PLACEMENT]
        if placement < 0:
            avoid = setup.avoidance
            placement = CA_NONE if avoid is None else avoidance_placement(order, avoid.name, setup.position_name)
        manipulability = out[self.at_scalars][S_MANIPULABILITY]
        return StepReport(
            command,
            out[self.at_top] if code[K_HAS_TOP] else None,
            tuple(order),
            code[K_MODE],
            tuple(frozen),
            proximity,
            placement,
            float(manipulability),
            evaluations,
            setup.tasks,
        )

    def _evaluations(
        self, out: np.ndarray, code: list[int], proximity: Proximity | None
    ) -> tuple[dict[str, TaskEval | None], Proximity | None]:
        """The step's evaluations, as views of `out`, and the proximity (measured in the kernel for fixed points)."""
        acc = self.setup.acceleration
        evaluations: dict[str, TaskEval | None] = {}
        for name, shares, is_avoidance, value, error, J, shape, jdot in self._views:
            if shares:
                evaluations[name] = evaluations[shares]
            elif is_avoidance and not code[K_AV_EVALUATED]:
                evaluations[name] = None
            else:
                evaluations[name] = TaskEval(out[value], out[error], out[J].reshape(shape), out[jdot] if acc else None)
        avoidance = self.setup.avoidance
        if avoidance is None:
            return evaluations, None
        if self.fixed_points is not None:
            proximity = self._fixed_proximity(out, code)
        assert proximity is not None
        if code[K_AV_EVALUATED]:
            # the task's control point and repulsion, for viewers (repulsion_vector)
            task = avoidance.task
            task.set_point(proximity.frame_id, proximity.offset_local)  # type: ignore[attr-defined]
            task.direction = out[self.at_direction]  # type: ignore[attr-defined]
            task.magnitude = float(out[self.at_scalars][S_MAGNITUDE])  # type: ignore[attr-defined]
        return evaluations, proximity

    def _fixed_proximity(self, out: np.ndarray, code: list[int]) -> Proximity:
        """The fixed control points' proximity, as the kernel measured it (`PointProximity.measure`'s result)."""
        C = out[self.at_points].reshape(-1, 3)[:-1]
        critical = code[K_CRITICAL]
        if critical < 0:
            return NO_OBSTACLE._replace(control_points=C)
        d_minimal, d_min_ee = out[self.at_scalars][:2].tolist()
        return Proximity(
            critical,
            d_minimal,
            self.cp_frame_list[critical],
            self.cp_offsets[critical],
            out[self.at_normal] if code[K_HAS_NORMAL] else None,
            C[critical],
            self.setup.obstacles.centres[code[K_NEAREST]],
            d_min_ee,
            out[self.at_n_ee] if code[K_HAS_N_EE] else None,
            C,
            code[K_NEAREST],
        )


_IDENTITY = np.eye(3)


def no_proximity(count: int) -> tuple[np.ndarray, np.ndarray]:
    """The packed proximity of `count` pairs with no pair (and what fixed points leave unread)."""
    i = np.zeros(PX_I_PAIRS + PX_I_STRIDE * (count - 1), dtype=np.int64)
    i[0], i[4] = -1, -1
    f = np.zeros(PX_F_PAIRS + PX_F_STRIDE * (count - 1))
    f[0], f[1], f[PX_F_SCALE] = math.inf, math.inf, 1.0
    return i, f


def _pack_proximity_into(p: Proximity, i: np.ndarray, f: np.ndarray) -> None:
    f[:] = 0.0
    i[:] = 0
    scale = p.pairs[0].scale if p.pairs else 1.0
    f[0], f[1], f[PX_F_SCALE] = scale * p.d_minimal, p.d_min_ee, scale
    if p.offset_local is not None:
        f[2:5] = p.offset_local
    if p.normal is not None:
        f[5:8] = p.normal
    if p.n_ee is not None:
        f[8:11] = p.n_ee
    # as many pairs as the layout holds (the proximity measures no more than the controller's `distances`)
    count = min(max(len(p.pairs), 1), (len(i) - PX_I_PAIRS) // PX_I_STRIDE + 1)
    i[:PX_I_PAIRS] = (p.critical, max(p.frame_id, 0), p.normal is not None, p.n_ee is not None, p.obstacle, count)
    for s, pair in enumerate(p.pairs[1:count]):
        i0, f0 = PX_I_PAIRS + PX_I_STRIDE * s, PX_F_PAIRS + PX_F_STRIDE * s
        i[i0], i[i0 + 1] = pair.frame_id, pair.obstacle
        f[f0], f[f0 + 1] = pair.scale * pair.distance, pair.scale
        f[f0 + 2 : f0 + 5], f[f0 + 5 : f0 + 8] = pair.offset_local, pair.normal


def measure(setup: StackSetup, robot: Any) -> Proximity:
    """The avoidance's distances this step: the nearest pair and, with `distances` k > 1, up to k - 1 more below
    eps2, the TPM's relaxed rows then reading a self pair in its own thresholds' units (`ShapeProximity.measure`;
    k = 1 is the TPM paper's single critical distance, eq. 22, as it was)."""
    e = setup.avoidance.entry  # type: ignore[union-attr]
    k = setup.config.distances
    return setup.distances.measure(
        robot,
        setup.obstacles,
        e.eps2,
        e.eps_ee,
        always_normal=e.role == "set-based",
        count=k,
        scaled=k > 1 and e.role == "equality",
    )


def _plan_task(t: StackTask, ints: np.ndarray, floats: np.ndarray) -> tuple[int, list[int]]:
    """Fill an entry's plan rows (its gains, then what its kind's row plans); the number of rows of its evaluation
    and the rows it takes of its frame's Jacobian."""
    task = t.task
    if task is not None:
        floats[F_KP], floats[F_KD], floats[F_K] = task.gain, task.damping, task.velocity_gain
    taken = KINDS[t.kind].plan(t, ints, floats)
    ints[I_FRAME_ROWS] = len(taken)
    return int(ints[I_ROWS]), taken


def _feed(t: StackTask, k: int, rate: int, acceleration: int, direction: int) -> Any:
    """What the kernel reads of an entry every step (its desired value, rate and acceleration, a pointing
    direction), copied into its row of the inputs; None for an entry with nothing to read.

    The tasks replace these arrays when they change (`set_desired`, `set_direction`, the schedule), never write
    into them: a feed copies only when one of them is another array than at its last copy."""
    kind = KINDS[t.kind]
    write = kind.desired
    if write is None:
        return None
    sources = attrgetter(*kind.sources, "desired_rate", "desired_acceleration")
    task = t.task
    n = task.dim
    copied = [tuple(object() for _ in range(len(kind.sources) + 2))]  # nothing copied yet

    def feed(inputs: np.ndarray) -> None:
        now = sources(task)
        if all(map(is_, now, copied[0])):
            return
        row = inputs[k]
        write(row, task, direction)
        row[rate : rate + n] = task.desired_rate
        row[acceleration : acceleration + n] = task.desired_acceleration
        copied[0] = now

    return feed


@njit(cache=True)
def stack_kernel(
    placements: np.ndarray,
    J_world: np.ndarray,
    dJ_world: np.ndarray,
    supports: np.ndarray,
    q: np.ndarray,
    v: np.ndarray,
    dt: float,
    Rb: np.ndarray,
    plan_i: np.ndarray,
    plan_f: np.ndarray,
    frame_rows: np.ndarray,
    sb_i: np.ndarray,
    sb_f: np.ndarray,
    ctrl_i: np.ndarray,
    ctrl_f: np.ndarray,
    monitor_rows: np.ndarray,
    inputs: np.ndarray,
    cp_frames: np.ndarray,
    cp_offsets: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    velocities: np.ndarray,
    prox_i: np.ndarray,
    prox_f: np.ndarray,
    prev_J: np.ndarray,
    prev_placements: np.ndarray,
    prev_J_world: np.ndarray,
    has_prev: np.ndarray,
    frozen_prev: np.ndarray,
    out: np.ndarray,
    codes: np.ndarray,
) -> None:
    """One control step (see the module): sense, references, policy and solve, into `out` and `codes`."""
    nv, T = v.shape[0], plan_i.shape[0]
    origin, empty = np.zeros(3), np.zeros(0)
    acceleration, with_jdot = ctrl_i[C_ACCELERATION] == 1, ctrl_i[C_WITH_JDOT] == 1
    in_rate, in_acceleration, in_direction = ctrl_i[C_IN_RATE], ctrl_i[C_IN_ACCELERATION], ctrl_i[C_IN_DIRECTION]
    # ---- the critical point (TPM paper, eq. 22): measured here on fixed points, else handed in
    av = ctrl_i[C_AVOIDANCE]
    relaxed = ctrl_i[C_AV_RELAXED] == 1
    eps2, eps_ee = ctrl_f[G_EPS2], ctrl_f[G_EPS_EE]
    crit, frame, d_minimal, d_min_ee, obstacle = -1, 0, math.inf, math.inf, -1
    offset, normal, n_ee = origin, empty, empty
    # the pairs the avoidance acts on, the critical first (more than one with `distances` > 1, witness points only)
    n_pairs, most_pairs = 0, max(1, (prox_i.shape[0] - PX_I_PAIRS) // PX_I_STRIDE + 1)
    pair_frame, pair_obstacle = np.zeros(most_pairs, dtype=np.int64), np.full(most_pairs, -1, dtype=np.int64)
    pair_d, pair_scale = np.full(most_pairs, math.inf), np.ones(most_pairs)
    pair_offset, pair_normal = np.zeros((most_pairs, 3)), np.zeros((most_pairs, 3))
    if av >= 0 and ctrl_i[C_FIXED_POINTS] == 1:
        points, crit, d_minimal, nearest, normal, d_min_ee, n_ee = point_proximity(
            placements,
            cp_frames,
            cp_offsets,
            centres,
            radii,
            eps2,
            eps_ee,
            plan_i[av, I_ROLE] == R_SET_BASED,
            ctrl_i[C_AV_MEAN] == 1,
        )
        out[ctrl_i[O_POINTS] : ctrl_i[O_POINTS] + points.size] = points.ravel()
        codes[K_NEAREST] = nearest
        if crit >= 0:
            frame, offset, obstacle = cp_frames[crit], cp_offsets[crit], nearest
            n_pairs = 1
    elif av >= 0:
        crit, frame, d_minimal, d_min_ee, obstacle = prox_i[0], prox_i[1], prox_f[0], prox_f[1], prox_i[4]
        offset = prox_f[2:5].copy()
        if prox_i[2] == 1:
            normal = prox_f[5:8].copy()
        if prox_i[3] == 1:
            n_ee = prox_f[8:11].copy()
        n_pairs = prox_i[5] if crit >= 0 else 0
        pair_scale[0] = prox_f[PX_F_SCALE]
        for s in range(1, n_pairs):
            i0, f0 = PX_I_PAIRS + PX_I_STRIDE * (s - 1), PX_F_PAIRS + PX_F_STRIDE * (s - 1)
            pair_frame[s], pair_obstacle[s] = prox_i[i0], prox_i[i0 + 1]
            pair_d[s], pair_scale[s] = prox_f[f0], prox_f[f0 + 1]
            pair_offset[s], pair_normal[s] = prox_f[f0 + 2 : f0 + 5], prox_f[f0 + 5 : f0 + 8]
    if n_pairs > 0:
        pair_frame[0], pair_obstacle[0], pair_d[0], pair_offset[0] = frame, obstacle, d_minimal, offset
        if normal.shape[0] == 3:
            pair_normal[0] = normal
    codes[K_CRITICAL], codes[K_HAS_NORMAL], codes[K_HAS_N_EE] = crit, int(normal.shape[0] != 0), int(n_ee.shape[0] != 0)
    if normal.shape[0] != 0:
        out[ctrl_i[O_NORMAL] : ctrl_i[O_NORMAL] + 3] = normal
    if n_ee.shape[0] != 0:
        out[ctrl_i[O_N_EE] : ctrl_i[O_N_EE] + 3] = n_ee
    # ---- every entry evaluated: value, error, Jacobian and Jdot v, into its place in `out`
    av_evaluated, magnitude, direction = False, 0.0, np.zeros(3)
    # per pair acted on: the repulsion (eq. 23) and its direction, the obstacle's speed toward the pair's point
    # (n^T v_obstacle, zero for a link pair), its point's Jacobian; `n_active` of them are rows (or set-based tasks)
    magnitudes, directions, closings = np.zeros(most_pairs), np.zeros((most_pairs, 3)), np.zeros(most_pairs)
    point_Js, n_active = np.zeros((most_pairs, 3, nv)), 0
    for k in range(T):
        kind, n = plan_i[k, I_KIND], plan_i[k, I_ROWS]
        v0, e0, j0, d0 = plan_i[k, O_VALUE], plan_i[k, O_ERROR], plan_i[k, O_J], plan_i[k, O_JDOT]
        value, error, jdot = out[v0 : v0 + n], out[e0 : e0 + n], out[d0 : d0 + n]
        J = out[j0 : j0 + n * nv].reshape(n, nv)
        share = plan_i[k, I_SHARES]
        if share >= 0:  # the same measure as an earlier entry's
            s0 = plan_i[share]
            value[:], error[:], jdot[:] = (
                out[s0[O_VALUE] : s0[O_VALUE] + n],
                out[s0[O_ERROR] : s0[O_ERROR] + n],
                out[s0[O_JDOT] : s0[O_JDOT] + n],
            )
            J[:] = out[s0[O_J] : s0[O_J] + n * nv].reshape(n, nv)
            continue
        jdot[:] = 0.0
        error[:] = 0.0
        J[:] = 0.0
        row_in, f = inputs[k], plan_i[k, I_FRAME]
        if kind == K_POSITION:
            p, _, J_f, jdot_f = point_kinematics(placements[f], J_world, dJ_world, v, supports[f], origin, with_jdot)
            for i in range(n):
                a = frame_rows[k, i]
                value[i], J[i], jdot[i] = p[a], J_f[a], jdot_f[a]
            target = row_in[IN_DESIRED : IN_DESIRED + n].copy()
            if plan_i[k, I_REACH] == 1:
                target = nearest_reachable(
                    target,
                    value.copy(),
                    plan_f[k, F_REACH : F_REACH + 3].copy(),
                    plan_f[k, F_REACH_MIN],
                    plan_f[k, F_REACH_MAX],
                )
            error[:] = target - value
        elif kind == K_PLANAR_POSE:
            # set-based paper, eqs. 18-20: (x, y) and the heading psi = atan2(R_10, R_00), its error wrapped
            p, R, J_f, jdot_f = point_kinematics(placements[f], J_world, dJ_world, v, supports[f], origin, with_jdot)
            psi = math.atan2(R[1, 0], R[0, 0])
            value[0], value[1], value[2] = p[0], p[1], psi
            error[0], error[1] = row_in[IN_DESIRED] - p[0], row_in[IN_DESIRED + 1] - p[1]
            error[2] = wrap_scalar(row_in[IN_DESIRED + 2] - psi)
            J[0], J[1], J[2] = J_f[0], J_f[1], J_f[5]
            jdot[0], jdot[1], jdot[2] = jdot_f[0], jdot_f[1], jdot_f[5]
        elif kind == K_ORIENTATION:
            _, R, J_f, jdot_f = point_kinematics(placements[f], J_world, dJ_world, v, supports[f], origin, with_jdot)
            ov, oe = orientation_kernel(R, row_in[IN_DESIRED : IN_DESIRED + 9].copy().reshape(3, 3))
            value[:], error[:], J[:], jdot[:] = ov, oe, J_f[3:], jdot_f[3:]
        elif kind == K_POSE:
            p, R, J_f, jdot_f = point_kinematics(placements[f], J_world, dJ_world, v, supports[f], origin, with_jdot)
            ov, oe = orientation_kernel(R, row_in[IN_DESIRED + 3 : IN_DESIRED + 12].copy().reshape(3, 3))
            value[:3], value[3:], J[:], jdot[:] = p, ov, J_f, jdot_f
            error[:3], error[3:] = row_in[IN_DESIRED : IN_DESIRED + 3] - p, oe
        elif kind == K_POSTURE:
            # the joints after a floating root: [0 | I], its Jdot v zero
            q0, v0 = plan_i[k, I_FRAME], plan_i[k, I_FIRST_JOINT]
            for i in range(n):
                value[i] = q[q0 + i]
                error[i] = row_in[IN_DESIRED + i] - value[i]
                J[i, v0 + i] = 1.0
        elif kind == K_POINTING:
            _, R, J_f, jdot_f = point_kinematics(placements[f], J_world, dJ_world, v, supports[f], origin, with_jdot)
            pv, pJ, pjdot = pointing_kernel(
                R,
                J_f,
                jdot_f,
                v,
                plan_f[k, F_AXIS : F_AXIS + 3].copy(),
                row_in[in_direction : in_direction + 3].copy(),
                with_jdot,
            )
            value[0], J[0], jdot[0] = pv[0], pJ[0], pjdot[0]
            error[0] = row_in[IN_DESIRED] - pv[0]
        elif kind == K_MANIPULABILITY:
            _, _, J_f, _ = point_kinematics(placements[f], J_world, dJ_world, v, supports[f], origin, with_jdot)
            rows = frame_rows[k, : plan_i[k, I_FRAME_ROWS]].copy()
            mv, mJ = manipulability_task_kernel(J_f, plan_i[k, I_FIRST_JOINT], Rb, rows, plan_i[k, I_MEASURE])
            value[0], J[0] = mv, mJ[0]
            error[0] = 0.0 - mv  # (its desired value is 0: only its set matters)
        elif kind == K_JOINT_LIMITS:
            for s in range(n):
                i = plan_i[k, I_SB0] + s
                value[s] = q[sb_i[i, SB_Q]]
                J[s, sb_i[i, SB_V]] = 1.0
        else:  # the critical point's avoidance (TPM paper, eqs. 23, 28, 29; a distance in [eps1, inf) set-based)
            role = plan_i[k, I_ROLE]
            value[:] = 0.0
            if crit < 0 or (role == R_EQUALITY and not d_minimal < eps2):
                continue
            g = ctrl_f[G_BODY : G_BODY + 3]
            for s in range(n_pairs):
                # the critical pair always (as today), the next ones while below eps2: each its own row (eq. 29)
                # or set-based distance, each with its own repulsion (eq. 23) and obstacle feed-forward
                if s > 0 and not pair_d[s] < eps2:
                    break
                magnitude_s = magnitude_kernel(pair_d[s], g[0], g[1], g[2], eps2)
                direction_s = repulsion_direction(pair_normal[s]) if s > 0 or normal.shape[0] == 3 else empty
                if direction_s.shape[0] == 0 or not math.isfinite(magnitude_s):
                    codes[K_BAD_REPULSION] = 1
                    out[ctrl_i[O_SCALARS] + S_MAGNITUDE] = magnitude_s
                    if s > 0:  # the pair's direction is the one named
                        out[ctrl_i[O_NORMAL] : ctrl_i[O_NORMAL] + 3] = pair_normal[s]
                    elif normal.shape[0] != 3:
                        out[ctrl_i[O_NORMAL] : ctrl_i[O_NORMAL] + 3] = math.nan
                    return
                av_evaluated = True
                magnitudes[s], directions[s], n_active = magnitude_s, direction_s, s + 1
                # a pair read in its own thresholds' units (`Pair.scale`) moves at scale times its distance's rate
                c = pair_scale[s]
                if pair_obstacle[s] >= 0:
                    closings[s] = c * (direction_s @ velocities[pair_obstacle[s]])
                f_s = pair_frame[s]
                p_c, _, J_c, jdot_c = point_kinematics(
                    placements[f_s], J_world, dJ_world, v, supports[f_s], pair_offset[s].copy(), with_jdot
                )
                point_Js[s] = J_c[:3]
                if relaxed:
                    rv, rA, rjdot = relaxed_rows(direction_s, p_c, np.ascontiguousarray(J_c[:3]), jdot_c[:3].copy())
                    value[s], J[s], jdot[s] = rv[0], c * rA[0], c * rjdot[0]
                else:
                    value[:], J[:], jdot[:] = p_c, J_c[:3], jdot_c[:3]
                if role == R_SET_BASED:
                    value[s] = pair_d[s]  # the relaxed row n^T J_c is the distance's gradient
            magnitude, direction, closing = magnitudes[0], directions[0], closings[0]
    out[ctrl_i[O_DIRECTION] : ctrl_i[O_DIRECTION] + 3] = direction if direction.shape[0] == 3 else origin
    codes[K_AV_EVALUATED] = int(av_evaluated)
    scalars = ctrl_i[O_SCALARS]
    # the critical pair's own distance, as the proximity reports it (the controller acted on scale * d)
    d_reported = d_minimal / pair_scale[0]
    out[scalars + S_D_MINIMAL], out[scalars + S_D_MIN_EE], out[scalars + S_MAGNITUDE] = d_reported, d_min_ee, magnitude
    # ---- the manipulability reported
    manipulability = math.nan
    if ctrl_i[C_MONITOR] == 1 and ctrl_i[C_MONITOR_SHARED] >= 0:
        manipulability = out[plan_i[ctrl_i[C_MONITOR_SHARED], O_VALUE]]
    elif ctrl_i[C_MONITOR] == 1:
        f = ctrl_i[C_MONITOR_FRAME]
        _, _, J_f, _ = point_kinematics(placements[f], J_world, dJ_world, v, supports[f], origin, with_jdot)
        manipulability, _ = manipulability_task_kernel(
            J_f, ctrl_i[C_MONITOR_FIRST], Rb, monitor_rows, ctrl_i[C_MONITOR_MEASURE]
        )
    elif ctrl_i[C_MANIPULABILITY] >= 0:
        manipulability = out[plan_i[ctrl_i[C_MANIPULABILITY], O_VALUE]]
    out[scalars + S_MANIPULABILITY] = manipulability
    # ---- Jdot v by backward differences (the TPM paper's authors' discretisation), zero at the first step
    if ctrl_i[C_BACKWARD] == 1:
        for k in range(T):
            if k == av and not av_evaluated:
                continue
            n, d0 = plan_i[k, I_ROWS], plan_i[k, O_JDOT]
            J = out[plan_i[k, O_J] : plan_i[k, O_J] + n * nv].reshape(n, nv)
            if k == av:
                # each pair's point now, on the previous step's frames (it may have changed since)
                if has_prev[T] == 0:
                    out[d0 : d0 + n] = 0.0
                else:
                    for s in range(n_active):
                        f_s = pair_frame[s]
                        _, _, J_prev, _ = point_kinematics(
                            prev_placements[f_s],
                            prev_J_world,
                            prev_J_world,
                            np.zeros(nv),
                            supports[f_s],
                            pair_offset[s].copy(),
                            False,
                        )
                        jd = backward_jdot_v_kernel(point_Js[s], np.ascontiguousarray(J_prev[:3]), dt, v)
                        if relaxed:
                            out[d0 + s] = pair_scale[s] * (directions[s] @ jd)
                        else:
                            out[d0 : d0 + n] = jd
                continue
            if has_prev[k] == 0:
                out[d0 : d0 + n] = 0.0
            else:
                out[d0 : d0 + n] = backward_jdot_v_kernel(J, np.ascontiguousarray(prev_J[k, :n]), dt, v)
            prev_J[k, :n] = J
            has_prev[k] = 1
        prev_placements[:] = placements
        prev_J_world[:] = J_world
        has_prev[T] = 1
    # ---- references (TPM paper, eq. 12; set-based paper, eq. 7) of the entries in the stack
    in_levels = np.zeros(T, dtype=np.bool_)
    rates = np.zeros((T, prev_J.shape[1]))
    for k in range(T):
        role = plan_i[k, I_ROLE]
        in_levels[k] = (
            plan_i[k, I_ENABLED] == 1
            and not (k == av and not av_evaluated)
            and (role != R_INEQUALITY or out[plan_i[k, O_ERROR]] > 0.0)
        )
        if not in_levels[k] or role == R_SET_BASED:
            continue
        n, row_in = plan_i[k, I_ROWS], inputs[k]
        error, jdot = out[plan_i[k, O_ERROR] : plan_i[k, O_ERROR] + n], out[plan_i[k, O_JDOT] : plan_i[k, O_JDOT] + n]
        J = out[plan_i[k, O_J] : plan_i[k, O_J] + n * nv].reshape(n, nv)
        if k == av and relaxed:
            # a row per pair (TPM paper, eq. 29): its repulsion, less n^T Jdot v at the acceleration level (eq. 12),
            # and an approaching obstacle's feed-forward
            for s in range(n_active):
                rates[k, s] = magnitudes[s] - jdot[s] if acceleration else magnitudes[s]
                if closings[s] > 0.0:
                    rates[k, s] += avoidance_feedforward(
                        closings[s], directions[s], J[s : s + 1], v, True, acceleration
                    )[0]
        elif k == av:
            push = magnitude * direction  # eq. 28
            rates[k, :n] = push - jdot if acceleration else push
            if closing > 0.0:
                rates[k, :n] += avoidance_feedforward(closing, direction, J, v, relaxed, acceleration)
        elif acceleration:
            rates[k, :n] = acceleration_reference_kernel(
                row_in[in_acceleration : in_acceleration + n].copy(),
                plan_f[k, F_KD],
                row_in[in_rate : in_rate + n].copy(),
                J,
                v,
                plan_f[k, F_KP],
                error.copy(),
                jdot.copy(),
            )
        else:
            rates[k, :n] = row_in[in_rate : in_rate + n] + plan_f[k, F_K] * error
    ee = ctrl_i[C_EE_TASK]
    if (
        av >= 0
        and plan_i[av, I_ENABLED] == 1
        and ctrl_i[C_EE_REPULSION] == 1
        and n_ee.shape[0] != 0
        and ee >= 0
        and in_levels[ee]
        and plan_i[ee, I_ROLE] != R_SET_BASED
        and plan_i[ee, I_ROWS] == 3
    ):
        # TPM paper, eq. 30: the EE's repulsion on the EE task's reference
        g = ctrl_f[G_EE : G_EE + 3]
        rates[ee, :3] = rates[ee, :3] + magnitude_kernel(d_min_ee, g[0], g[1], g[2], eps_ee) * n_ee
    # ---- policy: Algorithm 1 (TPM paper) over position, avoidance and pointing, the rest after them; or as listed
    order = np.empty(T, dtype=np.int64)
    n_order, placement = 0, -1
    pos, pt = ctrl_i[C_POSITION], ctrl_i[C_POINTING]
    if ctrl_i[C_ALGORITHM1] == 1 and av >= 0 and pos >= 0 and in_levels[pos]:
        d_ee = d_min_ee if n_ee.shape[0] != 0 else ctrl_f[G_D_EE_ABSENT]
        slots, placement = algorithm1_kernel(in_levels[av], d_minimal, d_ee, pt >= 0 and in_levels[pt], ctrl_f[G_EPS1])
        for s in slots:
            order[n_order] = pos if s == POSITION_SLOT else (av if s == AVOIDANCE_SLOT else pt)
            n_order += 1
        for k in range(T):
            if in_levels[k] and k != pos and k != av and k != pt:
                order[n_order] = k
                n_order += 1
    else:
        for k in range(T):
            if in_levels[k]:
                order[n_order] = k
                n_order += 1
    # ---- the levels packed top first: an equality entry is one level, a set-based entry one per scalar
    n_levels, n_rows = 0, 0
    # the avoidance takes a row (or a set-based task) per pair acted on
    av_rows = n_active if relaxed else 3
    for k in order[:n_order]:
        if plan_i[k, I_ROLE] == R_SET_BASED:
            n_sb = av_rows if k == av else plan_i[k, I_N_SB]
            n_levels += n_sb
            n_rows += n_sb
        else:
            n_levels += 1
            n_rows += av_rows if k == av else plan_i[k, I_ROWS]
    A, b, ends = np.empty((n_rows, nv)), np.empty(n_rows), np.empty(n_levels, dtype=np.int64)
    sb = np.zeros((n_levels, SB_COLUMNS))  # per level, as PackedLevels has them
    level_codes = np.empty(n_levels, dtype=np.int64)
    sb_ids = np.full(n_levels, -1, dtype=np.int64)
    r, lv = 0, 0
    for k in order[:n_order]:
        n = plan_i[k, I_ROWS]
        J = out[plan_i[k, O_J] : plan_i[k, O_J] + n * nv].reshape(n, nv)
        if k == av:
            n = av_rows
        if plan_i[k, I_ROLE] == R_SET_BASED:
            for s in range(av_rows if k == av else plan_i[k, I_N_SB]):
                i = plan_i[k, I_SB0] + s
                # while frozen, a task with a hysteresis is held by bounds moved inside its set
                held = frozen_prev[i] == 1 and sb_f[i, SB_HAS_HELD] == 1.0
                lower = sb_f[i, SB_HELD_LOWER] if held else sb_f[i, SB_LOWER]
                upper = sb_f[i, SB_HELD_UPPER] if held else sb_f[i, SB_UPPER]
                sb[lv, 0], sb[lv, 1], sb[lv, 2], sb[lv, 3], sb[lv, 4] = (
                    1.0,
                    out[plan_i[k, O_VALUE] + s],
                    lower,
                    upper,
                    sb_f[i, SB_GAIN],
                )
                # the distance's rate at rest, -n^T v_obstacle; the set's own bounds; whether it has a hysteresis
                sb[lv, 5] = -closings[s] if k == av else 0.0
                sb[lv, 6], sb[lv, 7], sb[lv, 8] = sb_f[i, SB_LOWER], sb_f[i, SB_UPPER], sb_f[i, SB_HAS_HELD]
                if k == av:
                    # the distance's rate now and the deceleration the joints' limits allow it (it brakes in time)
                    sb[lv, 9], sb[lv, 10] = braking_columns(J[s], v, sb[lv, 5], ctrl_f[G_BRAKING])
                A[r], b[r] = J[s], 0.0
                r += 1
                ends[lv], level_codes[lv], sb_ids[lv] = r, k * LEVEL_BASE + s, i
                lv += 1
        else:
            A[r : r + n], b[r : r + n] = J[:n], rates[k, :n]
            r += n
            ends[lv], level_codes[lv] = r, k * LEVEL_BASE
            lv += 1
    # ---- solve
    solver, eps, lambda_max = ctrl_i[C_SOLVER], ctrl_f[G_TPM_EPS], ctrl_f[G_TPM_LAMBDA]
    mode = 0
    if acceleration:
        # TPM paper, eqs. 14-15: the null space of the stack damps the motion
        null_term = -ctrl_f[G_NULL_DAMPING] * v
        command = null_term if n_levels == 0 else solve_kernel(A, ends, b, solver, eps, lambda_max, null_term)
        if n_levels > 1:
            # the top level's own solution, which the saturation keeps whole while it scales the rest
            top = solve_kernel(A[: ends[0]], ends[:1], b[: ends[0]], solver, eps, lambda_max, null_term)
            out[ctrl_i[O_TOP] : ctrl_i[O_TOP] + nv] = top
            codes[K_HAS_TOP] = 1
    elif n_levels == 0:
        command = np.zeros(nv)
    else:
        # the set-based mode selection (set-based paper, section III-B)
        command, mode, frozen, _ = select_mode_kernel(A, ends, b, sb, solver, eps, lambda_max)
        frozen_prev[:] = 0
        for lv in range(n_levels):
            if frozen[lv]:
                frozen_prev[sb_ids[lv]] = 1
                level_codes[lv] += LEVEL_BASE // 2
        smoothing = ctrl_f[G_SMOOTHING]
        if smoothing > 0.0:
            # first-order filter against mode chattering (set-based paper, section V-B)
            command = smoothing * v + (1.0 - smoothing) * command
    out[ctrl_i[O_COMMAND] : ctrl_i[O_COMMAND] + nv] = command
    codes[K_N_LEVELS], codes[K_MODE], codes[K_PLACEMENT] = n_levels, mode, placement
    codes[K_LEVELS : K_LEVELS + n_levels] = level_codes
