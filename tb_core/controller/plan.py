"""The plan of a controller's stack for the compiled step: what the kernel reads, laid out once per configuration.

`StackPlan(setup)` fills one plan row per entry (`plan_i`, `plan_f`, each kind's part from its registry row,
`kinds`), one row per set-based scalar (`sb_i`, `sb_f`), the controller's settings (`ctrl_i`, `ctrl_f`), where each
output goes in `out` and the inputs' layout (`layout`), and the feeds that copy each entry's desired value, rate and
acceleration into its row of the inputs. Everything is then packed into two buffers (`ints`, `floats`; the attributes
are views of them), on which a simulation runs the kernel inside its one compiled step (`scenario.fused_step`).
"""

from __future__ import annotations

import math
from operator import attrgetter, is_
from typing import TYPE_CHECKING, Any

import numpy as np

from tb_core.collision.proximity import PointProximity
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
    F_K,
    F_KD,
    F_KP,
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
    I_FRAME_ROWS,
    I_KIND,
    I_N_SB,
    I_ROLE,
    I_ROWS,
    I_SB0,
    I_SHARES,
    K_LEVELS,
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
    O_TOP_ROWS,
    O_VALUE,
    PX_F_DISTANCE,
    PX_F_PAIRS,
    PX_F_SCALE,
    PX_F_STRIDE,
    PX_I_PAIRS,
    PX_I_STRIDE,
    ROLES,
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
from tb_core.solvers.set_based import SOLVER_CODES
from tb_core.tasks import JointPositionTask
from tb_core.tasks.manipulability import MEASURES

if TYPE_CHECKING:
    from tb_core.controller.setup import StackSetup
    from tb_core.controller.stack_tasks import StackTask
    from tb_core.tasks import SetBasedTask

IDENTITY = np.eye(3)


class StackPlan:
    """A controller's stack planned for the kernel (see the module)."""

    def __init__(self, setup: StackSetup) -> None:
        self.setup = setup
        self.no_prox_i, self.no_prox_f = no_proximity(setup.config.distances)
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
        self.level_names: list[list[str]] = []  # per entry, its levels' names (a joint limit's per joint)
        # per entry, the rows it takes of its frame's (6 x nv) Jacobian: a position's axes, a manipulability's rows
        frame_rows: list[list[int]] = []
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
        most = max(3, *self.rows)  # rows of the largest entry
        for key, n in (
            (O_COMMAND, nv),
            (O_POINTS, 3 * len(self.cp_frames)),
            (O_NORMAL, 3),
            (O_N_EE, 3),
            (O_DIRECTION, 3),
            (O_SCALARS, N_SCALARS),
            (O_TOP, nv),
            (O_TOP_ROWS, most * nv),  # the top level's rows (one entry's), for the saturation
            (O_SATURATED, nv),
        ):
            c[key] = self.size
            self.size += n
        self.codes_size = K_LEVELS + max(1, sum(len(n) for n in self.level_names))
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
                IDENTITY,  # the base's rotation (a floating base's loaded every step)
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

    def _at(self, key: int, n: int) -> slice:
        start = int(self.ctrl_i[key])
        return slice(start, start + n)

    def _plan_globals(self) -> None:
        """Where the step's outputs other than the entries' are in `out`."""
        nv, at = self.setup.robot.nv, self._at
        self.at_command, self.at_normal, self.at_n_ee = at(O_COMMAND, nv), at(O_NORMAL, 3), at(O_N_EE, 3)
        self.at_direction, self.at_points = at(O_DIRECTION, 3), at(O_POINTS, 3 * len(self.cp_frames))
        self.at_scalars, self.at_top, self.at_saturated = at(O_SCALARS, N_SCALARS), at(O_TOP, nv), at(O_SATURATED, nv)
        self.at_top_rows = int(self.ctrl_i[O_TOP_ROWS])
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


def no_proximity(count: int) -> tuple[np.ndarray, np.ndarray]:
    """The packed proximity of `count` pairs with no pair (and what fixed points leave unread)."""
    i = np.zeros(PX_I_PAIRS + PX_I_STRIDE * (count - 1), dtype=np.int64)
    i[0], i[4] = -1, -1
    f = np.zeros(PX_F_PAIRS + PX_F_STRIDE * (count - 1))
    f[0], f[1], f[PX_F_SCALE], f[PX_F_DISTANCE] = math.inf, math.inf, 1.0, math.inf
    return i, f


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
