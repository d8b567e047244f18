"""The compiled step's kernel: one control step in compiled stages, on pinocchio's live arrays and the plan
(`plan`, laid out as `layout` says), into `out` and `codes`.

The stages, in the order `stack_kernel` calls them: `sense` (the critical point and the pairs the avoidance acts on),
`evaluate` (every entry's value, error, Jacobian and Jdot v, one branch per task kind; the manipulability reported),
`backward_differences` (Jdot v as the TPM paper's authors discretise it), `references` (each entry's desired rate or
acceleration), `policy` (the levels in the stack, in order), `pack` (the levels as rows for the solver) and `solve`.
They call the same compiled functions as the phase-by-phase path (`tests/support/phased_step.py`), so the math has
one source. The stages are inlined into `stack_kernel` in numba's IR (`inline="always"`), so that it compiles to
one function as a kernel written whole does: called as compiled functions, they made the step 4-12% slower. Its
compiler pipeline (`stage_pipeline.StagePipeline`) then has the inlined stages read the kernel's arguments
themselves, not copies of them, which cost the step reference counts the whole kernel did not make.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tb_core.collision.proximity import point_proximity
from tb_core.collision.repulsion import magnitude_kernel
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
    K_TOP_ROWS,
    LEVEL_BASE,
    O_COMMAND,
    O_DIRECTION,
    O_ERROR,
    O_J,
    O_JDOT,
    O_N_EE,
    O_NORMAL,
    O_POINTS,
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
    R_EQUALITY,
    R_INEQUALITY,
    R_SET_BASED,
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
from tb_core.controller.policy import AVOIDANCE_SLOT, POSITION_SLOT, algorithm1_kernel
from tb_core.controller.stack_tasks import backward_jdot_v_kernel
from tb_core.robot.model import point_kinematics
from tb_core.solvers.set_based import SB_COLUMNS, braking_columns, select_mode_kernel, solve_kernel
from tb_core.tasks.base import acceleration_reference_kernel, wrap_scalar
from tb_core.tasks.collision import avoidance_feedforward, feedforward_travel, relaxed_rows, repulsion_direction
from tb_core.tasks.frame_orientation import orientation_kernel
from tb_core.tasks.frame_position import nearest_reachable
from tb_core.tasks.manipulability import manipulability_task_kernel
from tb_core.tasks.pointing import pointing_kernel

try:
    from tb_core.controller.stage_pipeline import StagePipeline as KernelPipeline
except ImportError:  # numba's compiler internals moved: its own pipeline, the same results a few percent slower
    from numba.core.compiler import Compiler as KernelPipeline


@njit(cache=True, pipeline_class=KernelPipeline)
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
    """One control step (see the module), into `out` and `codes`; a bad repulsion stops it after `evaluate`
    (`codes[K_BAD_REPULSION]`)."""
    # the zero offset and the empty array the stages read (never write), made once a step
    origin, empty = np.zeros(3), np.zeros(0)
    crit, d_minimal, d_min_ee, normal, n_ee, n_pairs, pairs = sense(
        placements,
        plan_i,
        ctrl_i,
        ctrl_f,
        cp_frames,
        cp_offsets,
        centres,
        radii,
        prox_i,
        prox_f,
        origin,
        empty,
        out,
        codes,
    )
    ok, av_evaluated, n_active, repulsion, repulsions, point_Js = evaluate(
        placements,
        J_world,
        dJ_world,
        supports,
        q,
        v,
        Rb,
        plan_i,
        plan_f,
        frame_rows,
        sb_i,
        ctrl_i,
        ctrl_f,
        monitor_rows,
        inputs,
        velocities,
        crit,
        d_minimal,
        d_min_ee,
        normal,
        n_pairs,
        pairs,
        origin,
        empty,
        out,
        codes,
    )
    if not ok:
        return
    if ctrl_i[C_BACKWARD] == 1:
        backward_differences(
            placements,
            J_world,
            supports,
            v,
            dt,
            plan_i,
            ctrl_i,
            av_evaluated,
            n_active,
            pairs,
            repulsions,
            point_Js,
            prev_J,
            prev_placements,
            prev_J_world,
            has_prev,
            out,
        )
    in_levels, rates = references(
        v,
        plan_i,
        plan_f,
        ctrl_i,
        ctrl_f,
        inputs,
        prev_J.shape[1],
        av_evaluated,
        n_active,
        repulsion,
        repulsions,
        d_min_ee,
        n_ee,
        out,
    )
    margin = braking_margin(v, plan_i, ctrl_i, ctrl_f, in_levels, d_minimal, n_active, pairs[2], repulsions[2], out)
    order, n_order, placement = policy(ctrl_i, ctrl_f, in_levels, d_minimal, d_min_ee, n_ee, margin)
    A, b, ends, sb, level_codes, sb_ids, n_levels = pack(
        plan_i, sb_f, ctrl_i, ctrl_f, frozen_prev, out, rates, order, n_order, n_active, repulsions, v
    )
    solve(A, b, ends, sb, level_codes, sb_ids, n_levels, v, ctrl_i, ctrl_f, frozen_prev, placement, out, codes)


@njit(cache=True, inline="always")
def sense(
    placements: np.ndarray,
    plan_i: np.ndarray,
    ctrl_i: np.ndarray,
    ctrl_f: np.ndarray,
    cp_frames: np.ndarray,
    cp_offsets: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    prox_i: np.ndarray,
    prox_f: np.ndarray,
    origin: np.ndarray,
    empty: np.ndarray,
    out: np.ndarray,
    codes: np.ndarray,
) -> tuple:
    """The critical point (TPM paper, eq. 22), measured here on fixed points, else as python-fcl measured it
    (`prox_i`, `prox_f`): (critical, d_minimal, d_min_ee, normal, n_ee, the pairs acted on, and the pairs: frame,
    obstacle, distance, scale, offset, normal each)."""
    av = ctrl_i[C_AVOIDANCE]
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
    # the critical pair's own distance, as the proximity reports it (the controller acts on `Pair.acted`)
    fed = av >= 0 and ctrl_i[C_FIXED_POINTS] != 1
    out[ctrl_i[O_SCALARS] + S_D_MINIMAL] = prox_f[PX_F_DISTANCE] if fed else d_minimal
    pairs = (pair_frame, pair_obstacle, pair_d, pair_scale, pair_offset, pair_normal)
    return crit, d_minimal, d_min_ee, normal, n_ee, n_pairs, pairs


@njit(cache=True, inline="always")
def evaluate(
    placements: np.ndarray,
    J_world: np.ndarray,
    dJ_world: np.ndarray,
    supports: np.ndarray,
    q: np.ndarray,
    v: np.ndarray,
    Rb: np.ndarray,
    plan_i: np.ndarray,
    plan_f: np.ndarray,
    frame_rows: np.ndarray,
    sb_i: np.ndarray,
    ctrl_i: np.ndarray,
    ctrl_f: np.ndarray,
    monitor_rows: np.ndarray,
    inputs: np.ndarray,
    velocities: np.ndarray,
    crit: int,
    d_minimal: float,
    d_min_ee: float,
    normal: np.ndarray,
    n_pairs: int,
    pairs: tuple,
    origin: np.ndarray,
    empty: np.ndarray,
    out: np.ndarray,
    codes: np.ndarray,
) -> tuple:
    """Every entry evaluated (value, error, Jacobian and Jdot v, into its place in `out`), a branch per task kind,
    then the manipulability reported: (whether the repulsion was sound, whether the avoidance was evaluated, the
    pairs it acts on, the critical pair's repulsion (magnitude, direction, closing speed), each pair's, and each
    pair's point Jacobian)."""
    nv, T = v.shape[0], plan_i.shape[0]
    with_jdot, in_direction = ctrl_i[C_WITH_JDOT] == 1, ctrl_i[C_IN_DIRECTION]
    relaxed, eps2 = ctrl_i[C_AV_RELAXED] == 1, ctrl_f[G_EPS2]
    pair_frame, pair_obstacle, pair_d, pair_scale, pair_offset, pair_normal = pairs
    most_pairs, closing = pair_d.shape[0], 0.0
    av_evaluated, magnitude, direction = False, 0.0, origin  # (rebound, never written, when a pair is acted on)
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
                    return (
                        False,
                        av_evaluated,
                        n_active,
                        (magnitude, direction, closing),
                        (magnitudes, directions, closings),
                        point_Js,
                    )
                av_evaluated = True
                magnitudes[s], directions[s], n_active = magnitude_s, direction_s, s + 1
                # a pair in thresholds of its own moves at `Pair.scale` times its distance's rate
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
    out[scalars + S_D_MIN_EE], out[scalars + S_MAGNITUDE] = d_min_ee, magnitude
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
    return True, av_evaluated, n_active, (magnitude, direction, closing), (magnitudes, directions, closings), point_Js


@njit(cache=True, inline="always")
def backward_differences(
    placements: np.ndarray,
    J_world: np.ndarray,
    supports: np.ndarray,
    v: np.ndarray,
    dt: float,
    plan_i: np.ndarray,
    ctrl_i: np.ndarray,
    av_evaluated: bool,
    n_active: int,
    pairs: tuple,
    repulsions: tuple,
    point_Js: np.ndarray,
    prev_J: np.ndarray,
    prev_placements: np.ndarray,
    prev_J_world: np.ndarray,
    has_prev: np.ndarray,
    out: np.ndarray,
) -> None:
    """Each entry's Jdot v as (J_k - J_k-1) / dt v (the TPM paper's authors' discretisation), zero at the first
    step; this step's Jacobians and kinematics kept for the next."""
    nv, T = v.shape[0], plan_i.shape[0]
    av, relaxed = ctrl_i[C_AVOIDANCE], ctrl_i[C_AV_RELAXED] == 1
    pair_frame, pair_offset, pair_scale = pairs[0], pairs[4], pairs[3]
    directions = repulsions[1]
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


@njit(cache=True, inline="always")
def references(
    v: np.ndarray,
    plan_i: np.ndarray,
    plan_f: np.ndarray,
    ctrl_i: np.ndarray,
    ctrl_f: np.ndarray,
    inputs: np.ndarray,
    most: int,
    av_evaluated: bool,
    n_active: int,
    repulsion: tuple,
    repulsions: tuple,
    d_min_ee: float,
    n_ee: np.ndarray,
    out: np.ndarray,
) -> tuple:
    """Which entries are in the stack this step, and the references (TPM paper, eq. 12; set-based paper, eq. 7) of
    those that are: (in_levels, rates), `most` rates a row."""
    nv, T = v.shape[0], plan_i.shape[0]
    acceleration = ctrl_i[C_ACCELERATION] == 1
    in_rate, in_acceleration = ctrl_i[C_IN_RATE], ctrl_i[C_IN_ACCELERATION]
    av, relaxed, eps_ee = ctrl_i[C_AVOIDANCE], ctrl_i[C_AV_RELAXED] == 1, ctrl_f[G_EPS_EE]
    magnitude, direction, closing = repulsion
    magnitudes, directions, closings = repulsions
    in_levels = np.zeros(T, dtype=np.bool_)
    rates = np.zeros((T, most))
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
            # and an approaching obstacle's feed-forward; under joint limits the arm's own approach too (a still
            # obstacle's closing speed being 0: `avoidance_feedforward` servos the distance's rate up to it)
            brakes = acceleration and ctrl_f[G_BRAKING] > 0.0
            for s in range(n_active):
                rates[k, s] = magnitudes[s] - jdot[s] if acceleration else magnitudes[s]
                if closings[s] > 0.0 or brakes:
                    rates[k, s] += avoidance_feedforward(
                        closings[s], directions[s], J[s : s + 1], v, True, acceleration
                    )[0]
        elif k == av:
            push = magnitude * direction  # eq. 28
            rates[k, :n] = push - jdot if acceleration else push
            if closing > 0.0:
                rates[k, :n] += avoidance_feedforward(closing, direction, J, v, relaxed, acceleration)
        elif acceleration:
            # (it reads its arguments only: the views, not copies of them)
            rates[k, :n] = acceleration_reference_kernel(
                row_in[in_acceleration : in_acceleration + n],
                plan_f[k, F_KD],
                row_in[in_rate : in_rate + n],
                J,
                v,
                plan_f[k, F_KP],
                error,
                jdot,
            )
        else:
            # element by element: the same sum as the array expression, without its temporaries
            gain = plan_f[k, F_K]
            for i in range(n):
                rates[k, i] = row_in[in_rate + i] + gain * error[i]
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
    return in_levels, rates


@njit(cache=True, inline="always")
def braking_margin(
    v: np.ndarray,
    plan_i: np.ndarray,
    ctrl_i: np.ndarray,
    ctrl_f: np.ndarray,
    in_levels: np.ndarray,
    d_minimal: float,
    n_active: int,
    pair_d: np.ndarray,
    closings: np.ndarray,
    out: np.ndarray,
) -> float:
    """What Algorithm 1 raises eps1 by, so that the avoidance goes above the EE task while every pair it acts on can
    still stop by eps1, not once one is there (where eq. 23's repulsion alone takes millimetres to stop it); beyond
    the papers. A pair at distance d closing at rate r, n^T (J_c qdot - v_obstacle), still travels t(r) while the
    relaxed row's feed-forward brakes it (`feedforward_travel`: a servo limited to a = 0.5 A sum_i |n^T J_c,i|, the
    deceleration the joints' acceleration limit A allows it, as the set-based distance brakes; never less than
    r^2 / (2 a)); the margin is the largest t(r) - (d - d_minimal), so that d_minimal <= eps1 + margin once any
    pair's d - t(r) <= eps1. 0 without joint limits (the papers' scenarios), at the velocity level, or for a
    set-based or 3-D avoidance."""
    av = ctrl_i[C_AVOIDANCE]
    if (
        av < 0
        or not in_levels[av]
        or ctrl_f[G_BRAKING] <= 0.0
        or ctrl_i[C_ACCELERATION] != 1
        or ctrl_i[C_AV_RELAXED] != 1
        or plan_i[av, I_ROLE] != R_EQUALITY
    ):
        return 0.0
    nv, margin = v.shape[0], 0.0
    j0 = plan_i[av, O_J]
    for s in range(max(n_active, 1)):  # the critical pair's row first
        row = out[j0 + s * nv : j0 + (s + 1) * nv]
        rate, deceleration = braking_columns(row, v, -closings[s], ctrl_f[G_BRAKING])
        if rate < 0.0:
            ahead = (pair_d[s] if s > 0 else d_minimal) - d_minimal
            margin = max(margin, feedforward_travel(rate, deceleration) - ahead)
    return margin


@njit(cache=True, inline="always")
def policy(
    ctrl_i: np.ndarray,
    ctrl_f: np.ndarray,
    in_levels: np.ndarray,
    d_minimal: float,
    d_min_ee: float,
    n_ee: np.ndarray,
    margin: float,
) -> tuple:
    """Algorithm 1 (TPM paper) over position, avoidance and pointing, the rest after them; or as listed: (the entries
    in order, how many, Algorithm 1's placement of the avoidance or -1). The avoidance's eps1 is raised by its
    braking margin (`braking_margin`)."""
    T, av = in_levels.shape[0], ctrl_i[C_AVOIDANCE]
    order = np.empty(T, dtype=np.int64)
    n_order, placement = 0, -1
    pos, pt = ctrl_i[C_POSITION], ctrl_i[C_POINTING]
    if ctrl_i[C_ALGORITHM1] == 1 and av >= 0 and pos >= 0 and in_levels[pos]:
        d_ee = d_min_ee if n_ee.shape[0] != 0 else ctrl_f[G_D_EE_ABSENT]
        eps1 = ctrl_f[G_EPS1] + margin
        slots, placement = algorithm1_kernel(in_levels[av], d_minimal, d_ee, pt >= 0 and in_levels[pt], eps1)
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
    return order, n_order, placement


@njit(cache=True, inline="always")
def pack(
    plan_i: np.ndarray,
    sb_f: np.ndarray,
    ctrl_i: np.ndarray,
    ctrl_f: np.ndarray,
    frozen_prev: np.ndarray,
    out: np.ndarray,
    rates: np.ndarray,
    order: np.ndarray,
    n_order: int,
    n_active: int,
    repulsions: tuple,
    v: np.ndarray,
) -> tuple:
    """The levels packed top first, an equality entry one level, a set-based entry one per scalar: (A, b, each
    level's end, the set-based columns, each level's code, each level's set-based scalar, the number of levels)."""
    nv, av, relaxed = v.shape[0], ctrl_i[C_AVOIDANCE], ctrl_i[C_AV_RELAXED] == 1
    closings = repulsions[2]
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
    return A, b, ends, sb, level_codes, sb_ids, n_levels


@njit(cache=True, inline="always")
def solve(
    A: np.ndarray,
    b: np.ndarray,
    ends: np.ndarray,
    sb: np.ndarray,
    level_codes: np.ndarray,
    sb_ids: np.ndarray,
    n_levels: int,
    v: np.ndarray,
    ctrl_i: np.ndarray,
    ctrl_f: np.ndarray,
    frozen_prev: np.ndarray,
    placement: int,
    out: np.ndarray,
    codes: np.ndarray,
) -> None:
    """The command, with the set-based mode selection at the velocity level, into `out`; the step's codes."""
    nv, acceleration = v.shape[0], ctrl_i[C_ACCELERATION] == 1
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
            rows = ctrl_i[O_TOP_ROWS]
            for r in range(ends[0]):  # (row by row: no temporary)
                out[rows + r * nv : rows + (r + 1) * nv] = A[r]
            codes[K_HAS_TOP], codes[K_TOP_ROWS] = 1, ends[0]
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
