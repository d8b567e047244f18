"""Set-based mode selection over any hierarchical solver (set-based paper, section III-B; Moe et al. 2016), compiled.

Each set-based task is off or frozen. Mode m = 0 .. 2^j - 1 freezes the k-th set-based task (k = 1..j in priority
order) when bit (j - k) of m is set, so higher-priority tasks are the more significant bits: for two tasks a above b
the order is {}, {b}, {a}, {a, b}. A task may be frozen only at or beyond a bound; a frozen task enters the stack
at its own priority as an equality task holding it at that bound. The first mode in which every set-based task
that is not frozen has its rate in the tangent cone (eq. 8) wins; if none does, the last mode tried is used.

Beyond the paper (whose sets are fixed in the robot's space), a task may drift: its value changes at `drift` with
the robot at rest (a distance to a moving obstacle: -n^T v_obstacle). The tangent cone then tests the total rate
J qdot + drift, and a frozen task's reference is met by J qdot = gain (bound - sigma) - drift. A task with a
hysteresis band (`reference`: the set's own bounds, while `task` holds the band's) is held where it froze inside
the band rather than pulled to the band's edge, and beyond its own bound it stays free only while it returns at
least at the frozen rate (a task left below its bound at rest is brought back, not kept there by a zero rate).
A drifting task meets its bound PREDICTION_HORIZON early (the bound it drifts toward moves in by the horizon times
the drift), so that an obstacle moving in steps, as a drag moves it, does not cross eps1 before the task is frozen.

Also beyond the paper (whose velocity commands take effect at once): under a saturation stage a joint's speed changes
by at most its acceleration limit, so a task approaching its bound at rate r cannot stop short of it unless frozen
r^2 / (2 a) early, with a the deceleration of its value the limits allow. A task given that deceleration (`braking`,
with `rate`, its rate at the current joint velocity J qdot + drift) meets the bound it approaches that much early, as
the saturation's braking curve keeps a joint off its position limit (`tb_core.controller.saturation`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, NamedTuple

import numpy as np
from numba import njit

from tb_core.solvers.pack import pack
from tb_core.solvers.pinv import RTOL, pinv_kernel
from tb_core.solvers.recursive import recursive_kernel
from tb_core.solvers.srmtp import srmtp_kernel
from tb_core.solvers.tpm import tpm_kernel
from tb_core.tasks.set_based import SetBasedTask

SolverName = Literal["tpm", "srmtp", "recursive"]
SOLVER_CODES: dict[str, int] = {"tpm": 0, "srmtp": 1, "recursive": 2}
_ZERO_RATE = np.zeros(1)
SB_COLUMNS = 11
# s: how far ahead a drifting task's bound is met: a page drag's period (30 Hz) and the velocity estimate's lag
PREDICTION_HORIZON = 0.05
_EQUALITY = (0.0,) * SB_COLUMNS


class EqualityLevel(NamedTuple):
    """One level of the stack: a Jacobian and its desired rate (velocity or acceleration reference)."""

    name: str
    jacobian: np.ndarray
    rate: np.ndarray


class SetBasedLevel(NamedTuple):
    """A set-based task evaluated at this step: its value, 1 x n Jacobian and the task that knows its interval;
    its drift (rate at rest), for a task with a hysteresis its set's own bounds, and for a task that brakes its rate
    at the current joint velocity and the deceleration of its value the joints' limits allow (see the module)."""

    task: SetBasedTask
    value: float
    jacobian: np.ndarray
    drift: float = 0.0
    reference: tuple[float, float] | None = None
    rate: float = 0.0
    braking: float = 0.0

    @property
    def name(self) -> str:
        return self.task.name


Level = EqualityLevel | SetBasedLevel


class ModeResult(NamedTuple):
    """The command of the chosen mode, the mode number m and the names of the frozen tasks."""

    command: np.ndarray
    mode: int
    frozen: tuple[str, ...]
    modes_tried: int


class PackedLevels(NamedTuple):
    """Levels packed for the compiled solvers: the rows of every level top first (`ends` after each), the rates
    of the equality levels, and per level (is set-based, value, lower, upper, gain, drift, the set's own lower and
    upper bounds, has a hysteresis, rate now, braking deceleration) (`SB_COLUMNS`)."""

    A: np.ndarray
    ends: np.ndarray
    b: np.ndarray
    set_based: np.ndarray


def frozen_set(mode: int, n_set_based: int) -> list[bool]:
    """Which of the j set-based tasks (priority order) mode m freezes: task k when bit (j - k) is set."""
    return [bool((mode >> (n_set_based - 1 - k)) & 1) for k in range(n_set_based)]


def pack_levels(levels: Sequence[Level]) -> PackedLevels:
    """The levels as arrays; a set-based level's rate is zero here (the mode decides it)."""
    rates, set_based = [], []
    for lv in levels:
        if type(lv) is SetBasedLevel:
            t = lv.task
            rates.append(_ZERO_RATE)
            own = (t.lower, t.upper) if lv.reference is None else lv.reference
            set_based.append(
                (1.0, lv.value, t.lower, t.upper, t.gain, lv.drift, *own, lv.reference is not None, lv.rate, lv.braking)
            )
        else:
            rates.append(lv.rate)
            set_based.append(_EQUALITY)
    A, ends, b = pack([lv.jacobian for lv in levels], rates)
    return PackedLevels(A, ends, b, np.array(set_based))


@njit(cache=True)
def braking_distance(rate: float, deceleration: float) -> float:
    """How far a value moving at `rate` travels while braked at `deceleration` to a stop, rate^2 / (2 deceleration);
    zero without a deceleration (no limits known: the command takes effect at once, as in the paper)."""
    if not deceleration > 0.0:
        return 0.0
    return rate * rate / (2.0 * deceleration)


@njit(cache=True)
def braking_columns(row: np.ndarray, v: np.ndarray, drift: float, acceleration_limit: float) -> tuple[float, float]:
    """A set-based task's (rate, braking) columns: its rate at the joint velocity v, row . v + drift, and the
    deceleration of its value half the joints' acceleration limit allows, 0.5 A sum_i |row_i| (the best a box of
    joint accelerations |qddot_i| <= A gives, halved as the saturation's braking curve halves it); (rate, 0) with
    no limit (A = 0)."""
    rate = drift
    total = 0.0
    for i in range(row.shape[0]):
        rate += row[i] * v[i]
        total += abs(row[i])
    return rate, 0.5 * acceleration_limit * total


@njit(cache=True)
def in_tangent_cone(value: float, rate: float, lower: float, upper: float) -> bool:
    """Set-based paper, eq. 8: [0, inf) at or below the lower bound, R inside, (-inf, 0] at or above the upper."""
    if value <= lower:
        return rate >= 0.0
    if value >= upper:
        return rate <= 0.0
    return True


@njit(cache=True)
def in_returning_cone(
    value: float, rate: float, lower: float, upper: float, own_lower: float, own_upper: float, gain: float
) -> bool:
    """The tangent cone of a task with a hysteresis: beyond its set's own bound it must return at least at the
    frozen rate; within them, eq. 8 on the bounds in use (the band's while it is held)."""
    if value < own_lower:
        return rate >= gain * (own_lower - value)
    if value > own_upper:
        return rate <= gain * (own_upper - value)
    return in_tangent_cone(value, rate, lower, upper)


@njit(cache=True)
def frozen_rate(value: float, lower: float, upper: float, gain: float, own_lower: float, own_upper: float) -> float:
    """Velocity reference of a task frozen at the bound it reached: gain * (bound - sigma) beyond the set's own
    bounds (the bounds in use, without a hysteresis); zero between them and a band's bounds (held where it is)."""
    if value <= lower:
        return gain * max(own_lower - value, 0.0)
    return gain * min(own_upper - value, 0.0)


@njit(cache=True)
def solve_kernel(
    A: np.ndarray,
    ends: np.ndarray,
    b: np.ndarray,
    solver: int,
    eps: float,
    lambda_max: float,
    null_space_term: np.ndarray,
) -> np.ndarray:
    """The solver's answer for a packed stack of equality levels, with (I - J^+ J) z added when z is not empty
    (TPM paper, eq. 14; the TPM's own J^# for the TPM)."""
    if solver == 0:
        return tpm_kernel(A, ends, b, null_space_term, eps, lambda_max)
    x = srmtp_kernel(A, ends, b, RTOL) if solver == 1 else recursive_kernel(A, ends, b, np.zeros(0))
    z = null_space_term
    if z.shape[0] != 0:
        x = x + z - pinv_kernel(A, RTOL, 0.0) @ (A @ z)
    return x


@njit(cache=True)
def select_mode_kernel(
    A: np.ndarray, ends: np.ndarray, b: np.ndarray, sb: np.ndarray, solver: int, eps: float, lambda_max: float
) -> tuple[np.ndarray, int, np.ndarray, int]:
    """(command, mode, frozen per level, modes tried): the first mode whose free set-based tasks stay in their
    tangent cones (set-based paper, eq. 8), else the last mode tried. `sb` holds per level the `SB_COLUMNS` of
    `PackedLevels`."""
    set_based = sb[:, 0] != 0.0
    value, lower, upper, gain = sb[:, 1], sb[:, 2], sb[:, 3], sb[:, 4]
    drift, own_lower, own_upper, returning = sb[:, 5], sb[:, 6], sb[:, 7], sb[:, 8] != 0.0
    # a drifting task is met a horizon early: the bound it drifts toward moves in by PREDICTION_HORIZON |drift|
    lower = lower - PREDICTION_HORIZON * np.minimum(drift, 0.0)
    upper = upper - PREDICTION_HORIZON * np.maximum(drift, 0.0)
    n_levels, n = len(ends), A.shape[1]
    # a braking task is met its braking distance early: the bound it approaches moves in by rate^2 / (2 a)
    for k in range(n_levels):
        margin = braking_distance(sb[k, 9], sb[k, 10])
        if sb[k, 9] < 0.0:
            lower[k] += margin
        elif sb[k, 9] > 0.0:
            upper[k] -= margin
    starts = np.zeros(n_levels, dtype=np.int64)
    starts[1:] = ends[:-1]
    j = 0
    for k in range(n_levels):
        j += set_based[k]
    frozen = np.zeros(n_levels, dtype=np.bool_)
    best_x, best_mode, best_frozen, tried = np.zeros(n), 0, frozen.copy(), 0
    for mode in range(2**j):
        # which levels this mode freezes; a task inside its set cannot be frozen
        allowed = True
        bit = j - 1
        rows = 0
        for k in range(n_levels):
            frozen[k] = False
            if set_based[k]:
                frozen[k] = (mode >> bit) & 1 == 1
                bit -= 1
                if frozen[k] and lower[k] < value[k] < upper[k]:
                    allowed = False
                if frozen[k]:
                    rows += 1
            else:
                rows += ends[k] - starts[k]
        if not allowed:
            continue
        A_m, b_m = np.empty((rows, n)), np.empty(rows)
        ends_m = np.empty(n_levels, dtype=np.int64)
        r, n_m = 0, 0
        for k in range(n_levels):
            if set_based[k] and not frozen[k]:
                continue
            for i in range(starts[k], ends[k]):
                A_m[r] = A[i]
                b_m[r] = b[i]
                r += 1
            if set_based[k]:
                b_m[r - 1] = frozen_rate(value[k], lower[k], upper[k], gain[k], own_lower[k], own_upper[k]) - drift[k]
            ends_m[n_m] = r
            n_m += 1
        x = solve_kernel(A_m, ends_m[:n_m], b_m, solver, eps, lambda_max, np.zeros(0)) if rows else np.zeros(n)
        tried += 1
        best_x, best_mode, best_frozen = x, mode, frozen.copy()
        in_cones = True
        for k in range(n_levels):
            if set_based[k] and not frozen[k]:
                rate = np.dot(A[starts[k]], x) + drift[k]
                if returning[k]:
                    inside = in_returning_cone(value[k], rate, lower[k], upper[k], own_lower[k], own_upper[k], gain[k])
                else:
                    inside = in_tangent_cone(value[k], rate, lower[k], upper[k])
                in_cones = in_cones and inside
        if in_cones:
            break
    return best_x, best_mode, best_frozen, tried


def select_mode(
    levels: Sequence[Level], solver: SolverName = "srmtp", *, eps: float = 0.1, lambda_max: float = 0.05
) -> ModeResult:
    """Try the modes in order and return the first whose free set-based tasks stay in their tangent cones.

    `eps` and `lambda_max` are the TPM's damping (TPM paper, section II), used by solver "tpm" only.
    """
    if not levels:
        raise ValueError("empty task stack: no level to solve")
    if solver not in SOLVER_CODES:
        raise ValueError(f"solver must be one of {sorted(SOLVER_CODES)}, got {solver!r}")
    p = pack_levels(levels)
    x, mode, frozen, tried = select_mode_kernel(*p, SOLVER_CODES[solver], eps, lambda_max)
    names = tuple(lv.name for lv, f in zip(levels, frozen, strict=True) if f)
    return ModeResult(x, int(mode), names, int(tried))


def solve_equalities(
    levels: Sequence[EqualityLevel],
    solver: SolverName,
    null_space_term: np.ndarray,
    *,
    eps: float = 0.1,
    lambda_max: float = 0.05,
) -> np.ndarray:
    """The solver's answer for equality levels plus (I - J^+ J) null_space_term (TPM paper, eqs. 14-15)."""
    A, ends, b = pack([lv.jacobian for lv in levels], [lv.rate for lv in levels])
    return solve_kernel(A, ends, b, SOLVER_CODES[solver], eps, lambda_max, null_space_term)
