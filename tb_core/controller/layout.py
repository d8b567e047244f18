"""The compiled step's layout: where each number sits in the arrays the planner fills and the kernel reads.

The plan is one row per stack entry (`plan_i`, `plan_f`), one per set-based scalar (`sb_i`, `sb_f`) and the
controller's settings (`ctrl_i`, `ctrl_f`); the step writes what it measured into `out` (offsets kept in `plan_i`
and `ctrl_i`) and what it decided into `codes`. A leaf: the task kinds' rows (`kinds`), the planner (`plan`), the
kernel (`kernel`), the fused simulation step and the trace layout all read it.
"""

# task kinds and roles, as the kernel numbers them
(
    K_POSITION,
    K_PLANAR_POSE,
    K_ORIENTATION,
    K_POSE,
    K_POSTURE,
    K_POINTING,
    K_MANIPULABILITY,
    K_JOINT_LIMITS,
    K_AVOIDANCE,
) = range(9)
R_EQUALITY, R_INEQUALITY, R_SET_BASED = range(3)
# plan_i, a row per entry: what it is, where its frame and rows are, where its outputs go
(
    I_KIND,
    I_ROLE,
    I_ENABLED,
    I_FRAME,
    I_ROWS,
    I_FRAME_ROWS,
    I_SHARES,
    I_SB0,
    I_N_SB,
    I_REACH,
    I_MEASURE,
    I_FIRST_JOINT,
    O_VALUE,
    O_ERROR,
    O_J,
    O_JDOT,
    N_PLAN_I,
) = range(12 + 4 + 1)
# plan_f, a row per entry: gains, reach, the pointing axis
F_KP, F_KD, F_K, F_REACH, F_REACH_MIN, F_REACH_MAX, F_AXIS, N_PLAN_F = 0, 1, 2, 3, 6, 7, 8, 11
# sb_i / sb_f, a row per set-based scalar: the joint of a joint limit; bounds, gain, bounds while frozen
SB_Q, SB_V, N_SB_I = 0, 1, 2
SB_LOWER, SB_UPPER, SB_GAIN, SB_HELD_LOWER, SB_HELD_UPPER, SB_HAS_HELD, N_SB_F = range(7)
# ctrl_i / ctrl_f: the controller's settings
(
    C_ACCELERATION,
    C_WITH_JDOT,
    C_BACKWARD,
    C_SOLVER,
    C_ALGORITHM1,
    C_POSITION,
    C_POINTING,
    C_AVOIDANCE,
    C_EE_TASK,
    C_FIXED_POINTS,
    C_AV_RELAXED,
    C_AV_MEAN,
    C_EE_REPULSION,
    C_MANIPULABILITY,
    C_MONITOR,
    C_MONITOR_SHARED,
    C_MONITOR_FRAME,
    C_MONITOR_MEASURE,
    C_MONITOR_FIRST,
    C_IN_RATE,
    C_IN_ACCELERATION,
    C_IN_DIRECTION,
    C_SATURATION,
    O_COMMAND,
    O_POINTS,
    O_NORMAL,
    O_N_EE,
    O_DIRECTION,
    O_SCALARS,
    O_TOP,
    O_TOP_ROWS,
    O_SATURATED,
    N_CTRL_I,
) = range(23 + 9 + 1)
(
    G_NULL_DAMPING,
    G_TPM_EPS,
    G_TPM_LAMBDA,
    G_SMOOTHING,
    G_EPS1,
    G_EPS2,
    G_EPS_EE,
    G_D_EE_ABSENT,
    G_BODY,
    G_EE,
    G_BRAKING,
    N_CTRL_F,
) = 0, 1, 2, 3, 4, 5, 6, 7, 8, 11, 14, 15
# the scalars at out[O_SCALARS:]
S_D_MINIMAL, S_D_MIN_EE, S_MAGNITUDE, S_MANIPULABILITY, N_SCALARS = range(5)
# codes: what the step decided; the levels in order from K_LEVELS on, each as entry * LEVEL_BASE + scalar
(
    K_N_LEVELS,
    K_MODE,
    K_PLACEMENT,
    K_CRITICAL,
    K_NEAREST,
    K_AV_EVALUATED,
    K_HAS_NORMAL,
    K_HAS_N_EE,
    K_BAD_REPULSION,
    K_HAS_TOP,
    K_TOP_ROWS,
    K_LEVELS,
) = range(12)
LEVEL_BASE = 1024
# the dynamic inputs of an entry, a row per entry: its desired value first (a pose's position and rotation are 12
# numbers), then its rate, its acceleration and a direction, where ctrl_i's C_IN_* say
IN_DESIRED = 0
ROLES = {"equality": R_EQUALITY, "inequality": R_INEQUALITY, "set-based": R_SET_BASED}
# the plan and the step's state packed for one call (`packing`): the int slots, then the float slots, in this order;
# OUT and CODES hold two banks, the step writing one while a report may still be read from the other
(
    P_PLAN_I,
    P_FRAME_ROWS,
    P_SB_I,
    P_CTRL_I,
    P_MONITOR_ROWS,
    P_CP_FRAMES,
    P_HAS_PREV,
    P_FROZEN_PREV,
    P_PROX_I,
    P_CODES,
    P_SAT_Q,
    P_SAT_V,
) = range(12)
(
    P_PLAN_F,
    P_SB_F,
    P_CTRL_F,
    P_CP_OFFSETS,
    P_INPUTS,
    P_PREV_J,
    P_PREV_PLACEMENTS,
    P_PREV_J_WORLD,
    P_OUT,
    P_PROX_F,
    P_RB,
    P_SAT_VELOCITY,
    P_SAT_ACCELERATION,
    P_SAT_LOWER,
    P_SAT_UPPER,
) = range(15)

# a proximity packed for the kernel, ints: (critical, frame id, has normal, has n_ee, obstacle, pairs), then per pair
# after the critical (frame id, obstacle); floats: (d_minimal, d_min_ee, offset, normal, n_ee, scale, the critical
# pair's own distance), then per pair after the critical (distance, scale, offset, normal). The distances are those
# the controller acts on (`Pair.acted`), the own distance the one reported.
PX_I_PAIRS, PX_I_STRIDE, PX_F_SCALE, PX_F_DISTANCE, PX_F_PAIRS, PX_F_STRIDE = 6, 2, 11, 12, 13, 8
