"""A simulation's control step in one compiled call: the controller's kernel (`controller.kernel.stack_kernel`), the
saturation stage, the trace row and the integration, on the controller's packed plan (`controller.packing`).

Before the call, Python runs what numba cannot: pinocchio's kinematics, the entries' inputs and python-fcl's
distances (`CompiledStep.sense`). The report's Python objects (`StepReport`, its evaluations and proximity) are
not built by the step: `CompiledStep.report_of_bank` builds them from the bank the step wrote when something reads
them (`Simulation.last`, a viewer at display rate).

The simulation's state lives in one buffer: q (xi for the planar base), qdot, qddot, pinocchio's configuration
(the planar base's, written before each step), the last mode and the count of mode switches. A failed step
(`STEP_*` codes) changes neither the state nor the mode count, except an integration that would leave the floats,
which keeps its row and mode count as the step by step path does.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tb_core.controller.kernel import stack_kernel
from tb_core.controller.layout import (
    C_ACCELERATION,
    C_IN_ACCELERATION,
    C_IN_RATE,
    C_SATURATION,
    IN_DESIRED,
    K_BAD_REPULSION,
    K_HAS_TOP,
    K_MODE,
    K_TOP_ROWS,
    O_COMMAND,
    O_SATURATED,
    O_TOP,
    O_TOP_ROWS,
    P_CODES,
    P_CP_FRAMES,
    P_CP_OFFSETS,
    P_CTRL_F,
    P_CTRL_I,
    P_FRAME_ROWS,
    P_FROZEN_PREV,
    P_HAS_PREV,
    P_INPUTS,
    P_MONITOR_ROWS,
    P_OUT,
    P_PLAN_F,
    P_PLAN_I,
    P_PREV_J,
    P_PREV_J_WORLD,
    P_PREV_PLACEMENTS,
    P_PROX_F,
    P_PROX_I,
    P_RB,
    P_SAT_ACCELERATION,
    P_SAT_LOWER,
    P_SAT_Q,
    P_SAT_UPPER,
    P_SAT_V,
    P_SAT_VELOCITY,
    P_SB_F,
    P_SB_I,
)
from tb_core.controller.packing import (
    float_view1,
    float_view2,
    float_view2_fortran,
    float_view3,
    int_view1,
    int_view2,
)
from tb_core.controller.saturation import clip_kernel
from tb_core.scenario.trace_layout import (
    LAYOUT_ARM,
    LAYOUT_PLANAR,
    RP_LAYOUT,
    RP_SCHEDULE,
    arm_row_kernel,
    planar_row_kernel,
)

# what a step returns: done, or why it stopped
STEP_DONE, STEP_BAD_REPULSION, STEP_NON_FINITE_COMMAND, STEP_STATE_OVERFLOW = range(4)
# the last three numbers of the state buffer
LAST_MODE, HAS_LAST_MODE, MODE_SWITCHES, N_MODE_STATE = range(4)


def state_size(n_state: int, nv: int, nq: int) -> int:
    """Length of a simulation's state buffer: q, qdot, qddot, pinocchio's q, the mode state."""
    return n_state + 2 * nv + nq + N_MODE_STATE


@njit(cache=True)
def integrate_joints(
    q: np.ndarray, qdot: np.ndarray, command: np.ndarray, dt: float, acceleration: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, qdot, qddot) after one step of a joint command, compiled.

    An acceleration command runs the double integrator q += qdot dt + qddot dt^2 / 2, qdot += qddot dt; a velocity
    command is qdot itself (q += qdot dt) and its qddot is the change of qdot over the step.
    """
    if acceleration:
        return q + qdot * dt + 0.5 * command * dt * dt, qdot + command * dt, command
    return q + command * dt, command, (command - qdot) / dt


@njit(cache=True)
def integrate_planar(xi: np.ndarray, zeta: np.ndarray, dt: float) -> np.ndarray:
    """Explicit Euler on xi = (x_b, y_b, psi_b, q) through J_xi (set-based paper, eq. 1), (u, v) in the base frame:
    x_b += dt (cos psi u - sin psi v), y_b += dt (sin psi u + cos psi v), psi_b += dt r, q += dt qd; compiled."""
    c, s = math.cos(xi[2]), math.sin(xi[2])
    u, v = zeta[0], zeta[1]
    out = xi + dt * zeta
    out[0] = xi[0] + dt * (c * u - s * v)
    out[1] = xi[1] + dt * (s * u + c * v)
    return out


@njit(cache=True)
def ellipse_kernel(axes: np.ndarray, omega: float, t: float) -> np.ndarray:
    """Rows p_d, pd_d, pdd_d of p_d(t) = center + cos(omega t) a + sin(omega t) b, axes = (center, a, b)."""
    c, s = math.cos(omega * t), math.sin(omega * t)
    center, a, b = axes[0], axes[1], axes[2]
    out = np.empty((3, 3))
    out[0] = center + a * c + b * s
    out[1] = omega * (b * c - a * s)
    out[2] = -omega * omega * (a * c + b * s)
    return out


@njit(cache=True)
def _finite(x: np.ndarray) -> bool:
    for xi in x:  # noqa: SIM110 (a loop numba compiles; all() over a generator it does not)
        if not math.isfinite(xi):
            return False
    return True


@njit(cache=True)
def fused_step(
    ints: np.ndarray,
    floats: np.ndarray,
    bank: int,
    supports: np.ndarray,
    placements: np.ndarray,
    J_world: np.ndarray,
    dJ_world: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    velocities: np.ndarray,
    state: np.ndarray,
    n_state: int,
    planar: bool,
    row: np.ndarray,
    row_plan: np.ndarray,
    schedule: np.ndarray,
    dt: float,
    t: float,
) -> int:
    """One step (see the module), its outputs into `bank` of the plan's OUT and CODES; a STEP_* code. `schedule`
    is an ellipse's omega and axes (center, a, b), fed to the entry the row plan names (RP_SCHEDULE)."""
    prev_J_world = float_view2_fortran(ints, floats, P_PREV_J_WORLD)
    nv = prev_J_world.shape[1]
    nq = n_state + 1 if planar else n_state
    q = state[:n_state]
    v = state[n_state : n_state + nv]
    qddot = state[n_state + nv : n_state + 2 * nv]
    q_pin = state[n_state + 2 * nv : n_state + 2 * nv + nq] if planar else q
    modes = state[n_state + 2 * nv + nq :]
    plan_i, ctrl_i = int_view2(ints, P_PLAN_I), int_view1(ints, P_CTRL_I)
    plan_f, ctrl_f = float_view2(ints, floats, P_PLAN_F), float_view1(ints, floats, P_CTRL_F)
    frame_rows, inputs = int_view2(ints, P_FRAME_ROWS), float_view2(ints, floats, P_INPUTS)
    out, codes = float_view2(ints, floats, P_OUT)[bank], int_view2(ints, P_CODES)[bank]
    codes[:] = 0
    scheduled = row_plan[RP_SCHEDULE]
    if scheduled >= 0:  # the task's desired value, rate and acceleration: its reference follows (TPM paper, eq. 12)
        p = ellipse_kernel(schedule[1:10].reshape((3, 3)), schedule[0], t)
        rate, acc = ctrl_i[C_IN_RATE], ctrl_i[C_IN_ACCELERATION]
        inputs[scheduled, IN_DESIRED : IN_DESIRED + 3] = p[0]
        inputs[scheduled, rate : rate + 3], inputs[scheduled, acc : acc + 3] = p[1], p[2]
    stack_kernel(
        placements,
        J_world,
        dJ_world,
        supports,
        q_pin,
        v,
        dt,
        float_view2(ints, floats, P_RB),
        plan_i,
        plan_f,
        frame_rows,
        int_view2(ints, P_SB_I),
        float_view2(ints, floats, P_SB_F),
        ctrl_i,
        ctrl_f,
        int_view1(ints, P_MONITOR_ROWS),
        inputs,
        int_view1(ints, P_CP_FRAMES),
        float_view2(ints, floats, P_CP_OFFSETS),
        centres,
        radii,
        velocities,
        int_view1(ints, P_PROX_I),
        float_view1(ints, floats, P_PROX_F),
        float_view3(ints, floats, P_PREV_J),
        float_view2(ints, floats, P_PREV_PLACEMENTS),
        prev_J_world,
        int_view1(ints, P_HAS_PREV),
        int_view1(ints, P_FROZEN_PREV),
        out,
        codes,
    )
    if codes[K_BAD_REPULSION] == 1:
        return STEP_BAD_REPULSION
    command = out[ctrl_i[O_COMMAND] : ctrl_i[O_COMMAND] + nv]
    if not _finite(command):
        return STEP_NON_FINITE_COMMAND
    acceleration = ctrl_i[C_ACCELERATION] == 1
    saturated = out[ctrl_i[O_SATURATED] : ctrl_i[O_SATURATED] + nv]
    if ctrl_i[C_SATURATION] == 1:
        # Saturation.clip, with the top level's own command and rows when the stack has them
        has_top, m, at_rows = codes[K_HAS_TOP] == 1, codes[K_TOP_ROWS], ctrl_i[O_TOP_ROWS]
        top = out[ctrl_i[O_TOP] : ctrl_i[O_TOP] + nv] if has_top else np.zeros(0)
        top_rows = out[at_rows : at_rows + m * nv].reshape(m, nv) if has_top else np.zeros((0, nv))
        saturated[:] = clip_kernel(
            command,
            top,
            top_rows,
            q_pin,
            v,
            dt,
            acceleration,
            float_view1(ints, floats, P_SAT_VELOCITY),
            float_view1(ints, floats, P_SAT_ACCELERATION),
            int_view1(ints, P_SAT_Q),
            int_view1(ints, P_SAT_V),
            float_view1(ints, floats, P_SAT_LOWER),
            float_view1(ints, floats, P_SAT_UPPER),
        )
    else:
        saturated[:] = command
    mode = codes[K_MODE]
    if modes[HAS_LAST_MODE] == 1.0 and mode != modes[LAST_MODE]:
        modes[MODE_SWITCHES] += 1.0
    modes[LAST_MODE], modes[HAS_LAST_MODE] = mode, 1.0
    layout = row_plan[RP_LAYOUT]
    if layout == LAYOUT_ARM:
        arm_row_kernel(
            row,
            row_plan,
            t,
            q,
            v,
            saturated,
            acceleration,
            dt,
            placements,
            J_world,
            supports,
            plan_i,
            ctrl_i,
            ctrl_f,
            frame_rows,
            inputs,
            out,
            codes,
            centres,
            radii,
        )
    elif layout == LAYOUT_PLANAR:
        planar_row_kernel(row, row_plan, t, q, modes[MODE_SWITCHES], plan_i, ctrl_i, inputs, out, codes)
    if planar:
        q_next, v_next, qddot_next = integrate_planar(q, saturated, dt), saturated.copy(), qddot.copy()
    else:
        q_next, v_next, qddot_next = integrate_joints(q, v, saturated, dt, acceleration)
    if not (_finite(q_next) and _finite(v_next)):
        return STEP_STATE_OVERFLOW
    q[:], v[:], qddot[:] = q_next, v_next, qddot_next
    return STEP_DONE
