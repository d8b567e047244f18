"""The TPM paper's stack as one compiled call: a position task, a pointing cone and the relaxed (or 3-D) avoidance
of fixed control points, at either level, with Algorithm 1 or the user's order.

`CompiledStep.plan(controller)` packs a controller whose stack is of that family (or answers None), once per
configuration; `step` then runs sense, references, policy and solve in one numba call on pinocchio's live arrays
(the saturation stage, when configured, stays the controller's). The kernel calls the same compiled functions as
the phase-by-phase path (`point_kinematics`, `pointing_kernel`, `point_proximity`, `relaxed_rows`, the references,
`algorithm1_kernel`, `solve_kernel`), so the math has one source; `tests/test_compiled_stack.py` runs both on the
same scenarios and checks that they agree step by step.

What the step measured comes back in one array (`out`, laid out by `_Layout`) and one array of codes, from which
the report's evaluations and proximity are views: one numba call and a dozen views instead of some fifty calls.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numba import njit

from tb_core.controller.proximity import NO_OBSTACLE, Proximity, point_proximity
from tb_core.controller.report import StepReport
from tb_core.controller.stack_tasks import backward_jdot_v_kernel
from tb_core.repulsion import magnitude_kernel
from tb_core.robot import point_kinematics
from tb_core.solvers.set_based import SOLVER_CODES, solve_kernel
from tb_core.stack_policy import (
    AVOIDANCE_SLOT,
    CA_NONE,
    POINTING_SLOT,
    POSITION_SLOT,
    algorithm1_kernel,
    avoidance_placement,
)
from tb_core.tasks import TaskEval
from tb_core.tasks.base import acceleration_reference_kernel
from tb_core.tasks.collision import relaxed_rows, repulsion_direction
from tb_core.tasks.frame_position import nearest_reachable
from tb_core.tasks.pointing import pointing_kernel
from tb_core.validation import all_finite

if TYPE_CHECKING:
    from tb_core.controller.controller import Controller

# plan_i: the integers of a plan
(ACCELERATION, WITH_JDOT, BACKWARD, SOLVER, ALGORITHM1, POS_FRAME, POS_ROW, POS_DIM, POS_ENABLED, POS_REACH,
 HAS_POINTING, PT_FRAME, PT_ENABLED, PT_EQUALITY, HAS_AVOIDANCE, AV_ENABLED, AV_RELAXED, AV_MEAN, AV_EE_REPULSION,
 LISTED0, LISTED1, LISTED2, N_LISTED,
 # where each output starts in `out`
 O_COMMAND, O_POS_VALUE, O_POS_ERROR, O_POS_J, O_POS_JDOT, O_PT_VALUE, O_PT_ERROR, O_PT_J, O_PT_JDOT, O_AV_VALUE,
 O_AV_J, O_AV_JDOT, O_AV_DIRECTION, O_POINTS, O_NORMAL, O_N_EE, O_SCALARS, N_PLAN_I) = range(41)  # fmt: skip
# plan_f: the numbers of a plan
(NULL_DAMPING, TPM_EPS, TPM_LAMBDA, SMOOTHING, POS_KP, POS_KD, POS_K, REACH_X, REACH_Y, REACH_Z, REACH_MIN,
 REACH_MAX, PT_KP, PT_KD, PT_K, AXIS_X, AXIS_Y, AXIS_Z, EPS1, EPS2, EPS_EE, D_EE_ABSENT, BODY_RMAX, BODY_RHO,
 BODY_GAMMA, EE_RMAX, EE_RHO, EE_GAMMA, N_PLAN_F) = range(29)  # fmt: skip
# the scalars at out[O_SCALARS:]
S_D_MINIMAL, S_D_MIN_EE, S_MAGNITUDE, N_SCALARS = range(4)
# codes: what the step decided
(C_N_ORDER, C_ORDER0, C_ORDER1, C_ORDER2, C_PLACEMENT, C_CRITICAL, C_NEAREST, C_AV_EVALUATED, C_HAS_NORMAL,
 C_HAS_N_EE, C_BAD_REPULSION, N_CODES) = range(12)  # fmt: skip
# rows of prev_J: the position's and the pointing's Jacobians at the previous step
_PREV_POSITION, _PREV_POINTING = 0, 1


class _Views(NamedTuple):
    """Which task is which, by name, for the report."""

    position: str
    pointing: str
    avoidance: str


class _NoPointing(NamedTuple):
    direction: np.ndarray
    desired: np.ndarray
    desired_rate: np.ndarray
    desired_acceleration: np.ndarray


class CompiledStep:
    """A controller of the TPM paper's family, stepped in one compiled call."""

    def __init__(self, controller: Controller, plan_i: np.ndarray, plan_f: np.ndarray, size: int,
                 views: dict[int, slice]) -> None:  # fmt: skip
        self.c = controller
        self.plan_i, self.plan_f, self.size = plan_i, plan_f, size
        self.views = views  # where each output sits in `out`
        robot = controller.robot
        tasks = controller.by_name
        self.position = tasks[controller.position_name]
        self.pointing = tasks.get(controller.pointing_name)
        self.avoidance = controller.avoidance
        self.names = _Views(controller.position_name, controller.pointing_name,
                            "" if self.avoidance is None else self.avoidance.name)  # fmt: skip
        proximity = controller._proximity
        self.cp_frames = proximity.frame_ids if proximity is not None else np.zeros(0, dtype=np.int64)
        self.cp_offsets = proximity.offsets if proximity is not None else np.zeros((0, 3))
        nv = robot.nv
        self.prev_J = np.zeros((2, 3, nv))
        self.prev_placements = np.zeros_like(robot.placements)
        self.prev_J_world = np.zeros((6, nv), order="F")
        self.has_prev = np.zeros(3, dtype=np.int64)
        self.acceleration = bool(plan_i[ACCELERATION])
        self.avoidance_rows = 1 if plan_i[AV_RELAXED] else 3  # eq. 29 or eq. 28
        # what the kernel reads of a pointing task, unread without one
        self._no_pointing = _NoPointing(np.zeros(3), np.ones(1), np.zeros(1), np.zeros(1))

    @classmethod
    def plan(cls, c: Controller) -> CompiledStep | None:
        """The compiled step of a controller, or None when its stack is not of the family this kernel runs."""
        robot, config = c.robot, c.config
        if robot.root != "fixed" or c.monitor is not None or c.manipulability_name:
            return None
        kinds = [t.kind for t in c.tasks]
        if any(k not in ("position", "pointing", "avoidance") for k in kinds) or kinds.count("position") != 1 \
                or kinds.count("pointing") > 1:  # fmt: skip
            return None
        position = next(t for t in c.tasks if t.kind == "position")
        avoidance, pointing = c.avoidance, c.by_name.get(c.pointing_name)
        rows = position.task._rows  # type: ignore[attr-defined]
        if not isinstance(rows, slice) or position.name != c.position_name:
            return None
        if pointing is not None and pointing.role == "set-based":
            return None
        if avoidance is not None and (avoidance.role != "equality" or isinstance(avoidance.entry.control_points, str)):
            return None
        i = np.zeros(N_PLAN_I, dtype=np.int64)
        f = np.zeros(N_PLAN_F)
        acceleration = config.level == "acceleration"
        i[ACCELERATION], i[WITH_JDOT] = acceleration, c.with_jdot
        i[BACKWARD] = acceleration and config.jdot == "backward"
        i[SOLVER], i[ALGORITHM1] = SOLVER_CODES[config.solver], config.policy == "algorithm1"
        f[NULL_DAMPING], f[TPM_EPS], f[TPM_LAMBDA] = config.null_space_damping, config.tpm.eps, config.tpm.lambda_max
        f[SMOOTHING] = config.smoothing
        task = position.task
        i[POS_FRAME], i[POS_ROW], i[POS_DIM] = task.frame_id, rows.start, rows.stop - rows.start  # type: ignore[attr-defined]
        i[POS_ENABLED] = position.entry.enabled
        f[POS_KP], f[POS_KD], f[POS_K] = task.gain, task.damping, task.velocity_gain
        reach = task.reach  # type: ignore[attr-defined]
        if reach is not None:
            i[POS_REACH] = 1
            f[REACH_X : REACH_Z + 1], f[REACH_MIN], f[REACH_MAX] = reach
        if pointing is not None:
            pt = pointing.task
            i[HAS_POINTING], i[PT_FRAME] = 1, pt.frame_id  # type: ignore[attr-defined]
            i[PT_ENABLED], i[PT_EQUALITY] = pointing.entry.enabled, pointing.role == "equality"
            f[PT_KP], f[PT_KD], f[PT_K] = pt.gain, pt.damping, pt.velocity_gain
            f[AXIS_X : AXIS_Z + 1] = pt.axis_local  # type: ignore[attr-defined]
        n_points = 0
        if avoidance is not None:
            e = avoidance.entry
            n_points = len(e.control_points) + 1  # and the EE point
            i[HAS_AVOIDANCE], i[AV_ENABLED], i[AV_RELAXED] = 1, e.enabled, e.form == "relaxed"
            i[AV_MEAN] = e.direction_rule == "mean"
            f[EPS1], f[EPS2], f[EPS_EE], f[D_EE_ABSENT] = e.eps1, e.eps2, e.eps_ee, avoidance.d_ee_absent
            f[BODY_RMAX : BODY_GAMMA + 1] = avoidance.body_repulsion
            if avoidance.ee_repulsion_params is not None:
                i[AV_EE_REPULSION] = 1
                f[EE_RMAX : EE_GAMMA + 1] = avoidance.ee_repulsion_params
        slot = {c.position_name: POSITION_SLOT, c.pointing_name: POINTING_SLOT}
        if avoidance is not None:
            slot[avoidance.name] = AVOIDANCE_SLOT
        listed = [slot[t.name] for t in c.tasks]
        i[LISTED0 : LISTED0 + len(listed)], i[N_LISTED] = listed, len(listed)
        # the outputs' layout
        nv, dim = robot.nv, int(i[POS_DIM])
        m = 1 if i[AV_RELAXED] else 3
        sizes = ((O_COMMAND, nv), (O_POS_VALUE, dim), (O_POS_ERROR, dim), (O_POS_J, dim * nv), (O_POS_JDOT, dim),
                 (O_PT_VALUE, 1), (O_PT_ERROR, 1), (O_PT_J, nv), (O_PT_JDOT, 1), (O_AV_VALUE, m), (O_AV_J, m * nv),
                 (O_AV_JDOT, m), (O_AV_DIRECTION, 3), (O_POINTS, 3 * n_points), (O_NORMAL, 3), (O_N_EE, 3),
                 (O_SCALARS, N_SCALARS))  # fmt: skip
        start = 0
        views = {}
        for key, size in sizes:
            i[key] = start
            views[key] = slice(start, start + size)
            start += size
        return cls(c, i, f, start, views)

    def reset(self) -> None:
        """Forget the previous step (the backward differences start again from zero)."""
        self.has_prev[:] = 0

    def step(self, q: np.ndarray, v: np.ndarray, dt: float) -> StepReport:
        c, robot = self.c, self.c.robot
        robot.update(q, v, with_jdot=c.with_jdot)
        position = self.position.task
        pointing = self.pointing.task if self.pointing is not None else self._no_pointing
        obstacles = c.obstacles
        out, codes = np.empty(self.size), np.zeros(N_CODES, dtype=np.int64)
        point_stack_kernel(robot.placements, robot.joint_jacobians, robot.joint_jacobian_rates, robot._supports,
                           robot.v, dt, self.plan_i, self.plan_f, self.cp_frames, self.cp_offsets, position.desired,
                           position.desired_rate, position.desired_acceleration,
                           pointing.direction, pointing.desired, pointing.desired_rate, pointing.desired_acceleration,
                           obstacles.centres, obstacles.radii, self.prev_J, self.prev_placements, self.prev_J_world,
                           self.has_prev, out, codes)  # fmt: skip
        code = codes.tolist()
        if code[C_BAD_REPULSION]:
            d = out[self.views[O_NORMAL]]
            raise ValueError(f"{self.names.avoidance}: bad repulsion direction {d.tolist()}")
        evaluations, proximity = self._evaluations(out, code)
        command = out[: robot.nv]
        if not all_finite(command):
            raise FloatingPointError(f"{c.config.solver} returned a non-finite command {command.tolist()}")
        slot_names = (self.names.position, self.names.avoidance, self.names.pointing)
        order = tuple(slot_names[s] for s in code[C_ORDER0 : C_ORDER0 + code[C_N_ORDER]])
        placement = code[C_PLACEMENT]
        if placement < 0:
            placement = CA_NONE if self.avoidance is None else avoidance_placement(order, self.names.avoidance,
                                                                                   self.names.position)  # fmt: skip
        return StepReport(c.saturate(command, q, v, dt), order, 0, (), proximity, placement, math.nan, evaluations,
                          c.tasks)  # fmt: skip

    def _evaluations(self, out: np.ndarray, code: list[int]) -> tuple[dict[str, TaskEval | None], Proximity | None]:
        """The step's evaluations and proximity, as views of `out`."""
        at, nv, acc = self.views, self.c.robot.nv, self.acceleration
        names = self.names
        evaluations: dict[str, TaskEval | None] = {
            names.position: TaskEval(out[at[O_POS_VALUE]], out[at[O_POS_ERROR]], out[at[O_POS_J]].reshape(-1, nv),
                                     out[at[O_POS_JDOT]] if acc else None)}  # fmt: skip
        if self.pointing is not None:
            evaluations[names.pointing] = TaskEval(out[at[O_PT_VALUE]], out[at[O_PT_ERROR]],
                                                   out[at[O_PT_J]].reshape(1, nv),
                                                   out[at[O_PT_JDOT]] if acc else None)  # fmt: skip
        avoidance = self.avoidance
        if avoidance is None:
            return evaluations, None
        d_minimal, d_min_ee, magnitude = out[at[O_SCALARS]].tolist()
        C = out[at[O_POINTS]].reshape(-1, 3)[:-1]
        critical = code[C_CRITICAL]
        if critical < 0:
            evaluations[names.avoidance] = None
            return evaluations, NO_OBSTACLE._replace(control_points=C)
        n_ee = out[at[O_N_EE]] if code[C_HAS_N_EE] else None
        normal = out[at[O_NORMAL]] if code[C_HAS_NORMAL] else None
        offset = self.cp_offsets[critical]
        proximity = Proximity(critical, d_minimal, int(self.cp_frames[critical]), offset, normal, C[critical],
                              self.c.obstacles.centres[code[C_NEAREST]], d_min_ee, n_ee, C)  # fmt: skip
        ev = None
        if code[C_AV_EVALUATED]:
            ev = TaskEval(out[at[O_AV_VALUE]], np.zeros(self.avoidance_rows),
                          out[at[O_AV_J]].reshape(-1, nv), out[at[O_AV_JDOT]] if acc else None)  # fmt: skip
            # the task's repulsion, for viewers (repulsion_vector)
            task = avoidance.task
            task.set_point(proximity.frame_id, offset)  # type: ignore[attr-defined]
            task.direction, task.magnitude = out[at[O_AV_DIRECTION]], magnitude  # type: ignore[attr-defined]
        evaluations[names.avoidance] = ev
        return evaluations, proximity


@njit(cache=True)
def point_stack_kernel(placements: np.ndarray, J_world: np.ndarray, dJ_world: np.ndarray, supports: np.ndarray,
                       v: np.ndarray, dt: float, plan_i: np.ndarray, plan_f: np.ndarray, cp_frames: np.ndarray,
                       cp_offsets: np.ndarray, p_d: np.ndarray, pd_d: np.ndarray, pdd_d: np.ndarray, z_d: np.ndarray,
                       pt_desired: np.ndarray, pt_rate: np.ndarray, pt_acceleration: np.ndarray, O: np.ndarray,
                       radii: np.ndarray, prev_J: np.ndarray, prev_placements: np.ndarray, prev_J_world: np.ndarray,
                       has_prev: np.ndarray, out: np.ndarray, codes: np.ndarray) -> None:  # fmt: skip
    """One step of the family (see the module): sense, references, policy and solve, into `out` and `codes`."""
    nv = v.shape[0]
    origin, empty = np.zeros(3), np.zeros(0)
    acceleration, with_jdot = plan_i[ACCELERATION] == 1, plan_i[WITH_JDOT] == 1
    backward = plan_i[BACKWARD] == 1
    # ---- sense: the position task
    f = plan_i[POS_FRAME]
    p, R, J_frame, jdot_frame = point_kinematics(placements[f], J_world, dJ_world, v, supports[f], origin,
                                                 with_jdot)  # fmt: skip
    r0, dim = plan_i[POS_ROW], plan_i[POS_DIM]
    pos_value = p[r0 : r0 + dim].copy()
    pos_J = np.ascontiguousarray(J_frame[r0 : r0 + dim])
    pos_jdot = jdot_frame[r0 : r0 + dim].copy()
    target = p_d
    if plan_i[POS_REACH] == 1:
        target = nearest_reachable(p_d, pos_value, plan_f[REACH_X : REACH_Z + 1], plan_f[REACH_MIN],
                                   plan_f[REACH_MAX])  # fmt: skip
    pos_error = target - pos_value
    # ---- the pointing cone (TPM paper, eqs. 16-21)
    has_pointing = plan_i[HAS_POINTING] == 1
    pt_value, pt_J, pt_jdot = np.zeros(1), np.zeros((1, nv)), np.zeros(1)
    if has_pointing:
        g = plan_i[PT_FRAME]
        if g != f:
            _, R, J_frame, jdot_frame = point_kinematics(placements[g], J_world, dJ_world, v, supports[g], origin,
                                                         with_jdot)  # fmt: skip
        pt_value, pt_J, pt_jdot = pointing_kernel(R, J_frame, jdot_frame, v, plan_f[AXIS_X : AXIS_Z + 1], z_d,
                                                  with_jdot)  # fmt: skip
    pt_error = pt_desired - pt_value
    # ---- the critical point (TPM paper, eq. 22) and its avoidance (eqs. 23, 28, 29)
    has_avoidance = plan_i[HAS_AVOIDANCE] == 1
    relaxed = plan_i[AV_RELAXED] == 1
    m = 1 if relaxed else 3
    crit, d_minimal, d_min_ee = -1, math.inf, math.inf
    n_ee, magnitude, direction = empty, 0.0, np.zeros(3)
    av_evaluated = False
    av_value, av_J, av_jdot = np.zeros(m), np.zeros((m, nv)), np.zeros(m)
    point_J = np.zeros((3, nv))
    frame, offset = 0, origin
    eps2, eps_ee = plan_f[EPS2], plan_f[EPS_EE]
    if has_avoidance:
        points, crit, d_minimal, nearest, normal, d_min_ee, n_ee = point_proximity(
            placements, cp_frames, cp_offsets, O, radii, eps2, eps_ee, False, plan_i[AV_MEAN] == 1)
        out[plan_i[O_POINTS] : plan_i[O_POINTS] + points.size] = points.ravel()
        codes[C_CRITICAL], codes[C_NEAREST] = crit, nearest
        codes[C_HAS_NORMAL], codes[C_HAS_N_EE] = int(normal.shape[0] != 0), int(n_ee.shape[0] != 0)
        if normal.shape[0] != 0:
            out[plan_i[O_NORMAL] : plan_i[O_NORMAL] + 3] = normal
        if n_ee.shape[0] != 0:
            out[plan_i[O_N_EE] : plan_i[O_N_EE] + 3] = n_ee
        if crit >= 0 and d_minimal < eps2:
            frame, offset = cp_frames[crit], cp_offsets[crit]
            magnitude = magnitude_kernel(d_minimal, plan_f[BODY_RMAX], plan_f[BODY_RHO], plan_f[BODY_GAMMA], eps2)
            direction = repulsion_direction(normal)
            if direction.shape[0] == 0 or not math.isfinite(magnitude):
                codes[C_BAD_REPULSION] = 1
                return
            av_evaluated = True
            p_c, _, J_c, jdot_c = point_kinematics(placements[frame], J_world, dJ_world, v, supports[frame], offset,
                                                   with_jdot)  # fmt: skip
            point_J = np.ascontiguousarray(J_c[:3])
            if relaxed:
                av_value, av_J, av_jdot = relaxed_rows(direction, p_c, point_J, jdot_c[:3].copy())
            else:
                av_value, av_J, av_jdot = p_c, point_J, jdot_c[:3].copy()
    # ---- Jdot v by backward differences (the TPM paper's authors' discretisation), zero at the first step
    if backward:
        pos_jdot = np.zeros(dim) if has_prev[0] == 0 else backward_jdot_v_kernel(pos_J, prev_J[_PREV_POSITION, :dim],
                                                                                  dt, v)  # fmt: skip
        prev_J[_PREV_POSITION, :dim] = pos_J
        has_prev[0] = 1
        if has_pointing:
            pt_jdot = np.zeros(1) if has_prev[1] == 0 else backward_jdot_v_kernel(pt_J, prev_J[_PREV_POINTING, :1],
                                                                                   dt, v)  # fmt: skip
            prev_J[_PREV_POINTING, :1] = pt_J
            has_prev[1] = 1
        if av_evaluated:
            if has_prev[2] == 0:
                av_jdot = np.zeros(m)
            else:
                # the point critical now, on the previous step's frames (it may have changed since)
                _, _, J_prev, _ = point_kinematics(prev_placements[frame], prev_J_world, prev_J_world, np.zeros(nv),
                                                   supports[frame], offset, False)  # fmt: skip
                jdot = backward_jdot_v_kernel(point_J, np.ascontiguousarray(J_prev[:3]), dt, v)
                av_jdot = np.array([direction @ jdot]) if relaxed else jdot
        prev_placements[:] = placements
        prev_J_world[:] = J_world
        has_prev[2] = 1
    # ---- references (TPM paper, eq. 12; set-based paper, eq. 7) of the tasks in the stack
    pos_in = plan_i[POS_ENABLED] == 1
    pt_in = has_pointing and plan_i[PT_ENABLED] == 1 and (plan_i[PT_EQUALITY] == 1 or pt_error[0] > 0.0)
    av_in = has_avoidance and plan_i[AV_ENABLED] == 1 and av_evaluated
    if acceleration:
        pos_rate = acceleration_reference_kernel(pdd_d, plan_f[POS_KD], pd_d, pos_J, v, plan_f[POS_KP], pos_error,
                                                 pos_jdot)  # fmt: skip
        pt_rate_ = acceleration_reference_kernel(pt_acceleration, plan_f[PT_KD], pt_rate, pt_J, v, plan_f[PT_KP],
                                                 pt_error, pt_jdot)  # fmt: skip
        av_rate = (np.array([magnitude]) if relaxed else magnitude * direction) - av_jdot
    else:
        pos_rate = pd_d + plan_f[POS_K] * pos_error
        pt_rate_ = pt_rate + plan_f[PT_K] * pt_error
        av_rate = np.array([magnitude]) if relaxed else magnitude * direction
    if has_avoidance and plan_i[AV_ENABLED] == 1 and plan_i[AV_EE_REPULSION] == 1 and n_ee.shape[0] != 0 \
            and pos_in and dim == 3:  # fmt: skip
        # TPM paper, eq. 30: the EE's repulsion on the position task's reference
        pos_rate = pos_rate + magnitude_kernel(d_min_ee, plan_f[EE_RMAX], plan_f[EE_RHO], plan_f[EE_GAMMA],
                                               eps_ee) * n_ee  # fmt: skip
    # ---- policy: Algorithm 1 (TPM paper) or the user's order
    if plan_i[ALGORITHM1] == 1 and has_avoidance and pos_in:
        d_ee = d_min_ee if n_ee.shape[0] != 0 else plan_f[D_EE_ABSENT]
        order, placement = algorithm1_kernel(av_in, d_minimal, d_ee, pt_in, plan_f[EPS1])
    else:
        order = np.empty(plan_i[N_LISTED], dtype=np.int64)
        n = 0
        for k in range(plan_i[N_LISTED]):
            s = plan_i[LISTED0 + k]
            if (s == POSITION_SLOT and pos_in) or (s == POINTING_SLOT and pt_in) or (s == AVOIDANCE_SLOT and av_in):
                order[n] = s
                n += 1
        order, placement = order[:n], -1
    # ---- solve: the levels packed top first
    rows = 0
    for s in order:
        rows += dim if s == POSITION_SLOT else (1 if s == POINTING_SLOT else m)
    A, b, ends = np.empty((rows, nv)), np.empty(rows), np.empty(order.shape[0], dtype=np.int64)
    r = 0
    for k in range(order.shape[0]):
        s = order[k]
        J_s, rate_s = (pos_J, pos_rate) if s == POSITION_SLOT else ((pt_J, pt_rate_) if s == POINTING_SLOT
                                                                     else (av_J, av_rate))  # fmt: skip
        A[r : r + J_s.shape[0]] = J_s
        b[r : r + J_s.shape[0]] = rate_s
        r += J_s.shape[0]
        ends[k] = r
    solver, eps, lambda_max = plan_i[SOLVER], plan_f[TPM_EPS], plan_f[TPM_LAMBDA]
    if acceleration:
        # TPM paper, eqs. 14-15: the null space of the stack damps the motion
        null_term = -plan_f[NULL_DAMPING] * v
        command = null_term if rows == 0 else solve_kernel(A, ends, b, solver, eps, lambda_max, null_term)
    elif rows == 0:
        command = np.zeros(nv)
    else:
        command = solve_kernel(A, ends, b, solver, eps, lambda_max, empty)
        if plan_f[SMOOTHING] > 0.0:
            # first-order filter against mode chattering (set-based paper, section V-B)
            command = plan_f[SMOOTHING] * v + (1.0 - plan_f[SMOOTHING]) * command
    # ---- outputs
    out[plan_i[O_COMMAND] : plan_i[O_COMMAND] + nv] = command
    out[plan_i[O_POS_VALUE] : plan_i[O_POS_VALUE] + dim] = pos_value
    out[plan_i[O_POS_ERROR] : plan_i[O_POS_ERROR] + dim] = pos_error
    out[plan_i[O_POS_J] : plan_i[O_POS_J] + dim * nv] = pos_J.ravel()
    out[plan_i[O_POS_JDOT] : plan_i[O_POS_JDOT] + dim] = pos_jdot
    out[plan_i[O_PT_VALUE]], out[plan_i[O_PT_ERROR]] = pt_value[0], pt_error[0]
    out[plan_i[O_PT_J] : plan_i[O_PT_J] + nv] = pt_J.ravel()
    out[plan_i[O_PT_JDOT]] = pt_jdot[0]
    out[plan_i[O_AV_VALUE] : plan_i[O_AV_VALUE] + m] = av_value
    out[plan_i[O_AV_J] : plan_i[O_AV_J] + m * nv] = np.ascontiguousarray(av_J).ravel()
    out[plan_i[O_AV_JDOT] : plan_i[O_AV_JDOT] + m] = av_jdot
    out[plan_i[O_AV_DIRECTION] : plan_i[O_AV_DIRECTION] + 3] = direction
    scalars = plan_i[O_SCALARS]
    out[scalars + S_D_MINIMAL], out[scalars + S_D_MIN_EE], out[scalars + S_MAGNITUDE] = d_minimal, d_min_ee, magnitude
    codes[C_N_ORDER], codes[C_PLACEMENT], codes[C_AV_EVALUATED] = order.shape[0], placement, int(av_evaluated)
    for k in range(order.shape[0]):
        codes[C_ORDER0 + k] = order[k]
