"""Trace columns and how one step fills them: the arm's (TPM paper's figures) and the planar base's (set-based
paper's figures). Filled in place from the controller's report, in column order.

Both also record what a viewer changes (the target, the pointing direction, the obstacles: the first
TRACE_OBSTACLES of them, NaN for the absent ones), so that a live run can be replayed from its trace.

Each layout fills a row twice over: `fill` from a step's report (any stepper), and `arm_row_kernel` /
`planar_row_kernel` inside the compiled step (`tb_core.scenario.fused_step`) from the kernel's own outputs, with
the `row_plan` the layout gives for a controller. Both write the same numbers, to the last bit
(`tests/core/test_fused_step.py`); `norm_kernel` is Python's `math.hypot` to the last bit.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numba import njit

from tb_core.collision.obstacles import Obstacles
from tb_core.controller import Controller, StepReport
from tb_core.controller.compiled_step import CompiledStep
from tb_core.controller.layout import (
    C_AVOIDANCE,
    C_FIXED_POINTS,
    C_IN_DIRECTION,
    C_POINTING,
    C_POSITION,
    G_EPS2,
    I_ROLE,
    I_ROWS,
    IN_DESIRED,
    K_CRITICAL,
    K_HAS_N_EE,
    K_LEVELS,
    K_MODE,
    K_N_LEVELS,
    K_PLACEMENT,
    LEVEL_BASE,
    O_ERROR,
    O_SCALARS,
    O_VALUE,
    R_SET_BASED,
    S_D_MIN_EE,
    S_D_MINIMAL,
    S_MANIPULABILITY,
)
from tb_core.controller.policy import CA_ABOVE_POSITION, CA_BELOW_POSITION, CA_LAST, CA_NONE
from tb_core.robot.model import RobotModel, point_kinematics
from tb_core.scenario.schema import ScenarioConfig


class Stepped(Protocol):
    """What a layout reads of the running simulation at each step (`tb_core.scenario.simulation.Simulation`)."""

    robot: RobotModel
    config: ScenarioConfig
    obstacles: Obstacles
    planar: bool
    dt: float
    q: np.ndarray
    v: np.ndarray
    mode_switches: int

    @property
    def t(self) -> float: ...

    @property
    def controller(self) -> Controller: ...


TRACE_OBSTACLES = 8  # obstacle slots in the arm's trace (a live run may add more; those are not recorded)
OBSTACLE_COLUMNS = tuple(f"obs{i}_{k}" for i in range(1, TRACE_OBSTACLES + 1) for k in ("x", "y", "z", "r"))
# a scenario with `ruler` on: the arm's last column, every obstacle's signed distance to every collision shape (the
# simulation fills it, `tb_core.scenario.ruler`)
RULER_COLUMN = "d_ruler"
# a row plan: which layout, the EE frame, the planar pose's entry, how many frozen flags, the entry an ellipse
# schedule feeds inside the compiled step (-1: none; the simulation sets it), the scalars per entry, then per
# (entry, scalar) the names (as bits of the watched names below) its level carries
RP_LAYOUT, RP_EE_FRAME, RP_POSE, RP_N_FROZEN, RP_SCHEDULE, RP_SCALARS, RP_TABLE = range(7)
LAYOUT_ARM, LAYOUT_PLANAR = 1, 2
# the watched names: the pointing task, the avoidance task, the position task, then the planar layout's frozen flags
W_POINTING, W_AVOIDANCE, W_POSITION, W_FROZEN = range(4)


def row_plan(layout: int, step: CompiledStep, watched: list[str], ee_frame: int = 0, pose: int = -1) -> np.ndarray:
    """The plan `arm_row_kernel` / `planar_row_kernel` read: each level name of the stack matched to `watched`
    (pointing, avoidance, position, then the frozen flags' names)."""
    names = step.level_names
    scalars = max(1, *(len(n) for n in names)) if names else 1
    plan = np.zeros(RP_TABLE + len(names) * scalars, dtype=np.int64)
    plan[RP_LAYOUT], plan[RP_EE_FRAME], plan[RP_POSE] = layout, ee_frame, pose
    plan[RP_N_FROZEN], plan[RP_SCALARS], plan[RP_SCHEDULE] = len(watched) - W_FROZEN, scalars, -1
    for k, entry_names in enumerate(names):
        for s, name in enumerate(entry_names):
            bits = sum(1 << w for w, watch in enumerate(watched) if watch and watch == name)
            plan[RP_TABLE + k * scalars + s] = bits
    return plan


class ArmLayout:
    def __init__(self, sim: Stepped) -> None:
        n = sim.robot.nv
        self.n = n
        self.columns = (
            "t",
            *(f"q{i}" for i in range(1, n + 1)),
            *(f"qd{i}" for i in range(1, n + 1)),
            *(f"qdd{i}" for i in range(1, n + 1)),
            "px",
            "py",
            "pz",
            "e_norm",
            "alpha_deg",
            "point_active",
            "d_minimal",
            "d_min_ee",
            "active_cp",
            "ca_priority",
            "ee_rep_active",
            "manipulability",
            "mode",
            # d_min_ee is the paper's (NaN while the EE repulsion is off); d_ee is the EE's distance on every row
            "d_ee",
            "target_x",
            "target_y",
            "target_z",
            "dir_x",
            "dir_y",
            "dir_z",
            *OBSTACLE_COLUMNS,
        )
        self._viewer = len(self.columns) - 7 - len(OBSTACLE_COLUMNS)  # where the viewer's columns start
        if sim.config.ruler:
            self.columns = (*self.columns, RULER_COLUMN)
        self._obstacles = _ObstacleCells()

    def fill(self, row: np.ndarray, sim: Stepped, report: StepReport) -> None:
        n, c = self.n, sim.controller
        acc = c.acceleration
        row[0] = sim.t
        row[1 : n + 1], row[n + 1 : 2 * n + 1] = sim.q, sim.v
        row[2 * n + 1 : 3 * n + 1] = report.command if acc else (report.command - sim.v) / sim.dt
        ev = report.evaluations.get(c.position_name)
        if ev is not None and len(ev.value) == 3:
            row[3 * n + 1 : 3 * n + 4] = ev.value
            e_norm = math.hypot(*ev.error)
        else:
            row[3 * n + 1 : 3 * n + 4] = c.robot.frame(c.ee_frame_id).position
            e_norm = math.nan
        pointing = c.pointing_name
        ev_pt = report.evaluations.get(pointing)
        alpha = math.nan if ev_pt is None else math.degrees(math.acos(min(1.0, max(-1.0, float(ev_pt.value[0])))))
        prox, avoid = report.proximity, c.avoidance
        if prox is not None and avoid is not None:
            has_critical = prox.critical >= 0 and prox.d_minimal < avoid.entry.eps2
            ee_on = prox.n_ee is not None
            d_minimal = prox.d_minimal if has_critical else math.nan
            d_ee, cp = (prox.d_min_ee if ee_on else math.nan), (prox.critical + 1 if has_critical else -1)
        else:
            ee_on, d_minimal, d_ee, cp = False, math.nan, math.nan, -1
        v = self._viewer
        row[3 * n + 4 : v] = (
            e_norm,
            alpha,
            pointing in report.order,
            d_minimal,
            d_ee,
            cp,
            report.placement,
            ee_on,
            report.manipulability,
            report.mode,
        )
        row[v] = prox.d_min_ee if prox is not None else math.nan
        target = c.by_name.get(c.position_name)
        if target is not None and len(target.task.desired) == 3:  # type: ignore[attr-defined]
            row[v + 1 : v + 4] = target.task.desired  # type: ignore[attr-defined]
        else:  # none, or on some axes only: NaN on the others
            row[v + 1 : v + 4] = math.nan
            if target is not None:
                row[v + 1 + target.task.axes] = target.task.desired  # type: ignore[attr-defined]
        pointing_task = c.by_name.get(pointing)
        row[v + 4 : v + 7] = pointing_task.task.direction if pointing_task is not None else math.nan  # type: ignore[attr-defined]
        row[v + 7 : v + 7 + len(OBSTACLE_COLUMNS)] = self._obstacles.cells(sim)

    def row_plan(self, c: Controller) -> np.ndarray:
        avoidance = c.avoidance.name if c.avoidance is not None else ""
        watched = [c.pointing_name, avoidance, c.position_name]
        return row_plan(LAYOUT_ARM, c.stepper, watched, ee_frame=c.ee_frame_id)  # type: ignore[arg-type]


class PlanarLayout:
    def __init__(self, sim: Stepped) -> None:
        n = sim.robot.nv - 3
        self.n = n
        schedule = sim.config.schedule
        c = sim.controller
        self.pose = schedule.task if schedule is not None else next(t.name for t in c.tasks if t.kind == "planar_pose")
        self.set_based = [t.name for t in c.tasks if t.role == "set-based"]
        self.columns = (
            "t",
            "x_b",
            "y_b",
            "psi_b",
            *(f"q{i}" for i in range(1, n + 1)),
            "x_e",
            "y_e",
            "psi_e",
            "e_pos",
            "e_heading",
            "manipulability",
            "mode",
            "mode_switches",
            *(f"{name}_frozen" for name in self.set_based),
            "target_x",
            "target_y",
            "target_heading",
        )

    def fill(self, row: np.ndarray, sim: Stepped, report: StepReport) -> None:
        n = self.n
        row[0] = sim.t
        row[1 : n + 4] = sim.q
        ev = report.evaluations[self.pose]
        assert ev is not None
        value, error = ev.value, ev.error
        row[n + 4 : -3] = (
            value[0],
            value[1],
            value[2],
            math.hypot(error[0], error[1]),
            error[2],
            report.manipulability,
            report.mode,
            sim.mode_switches,
            *(name in report.frozen for name in self.set_based),
        )
        row[-3:] = sim.controller.by_name[self.pose].task.desired[:3]  # type: ignore[attr-defined]

    def row_plan(self, c: Controller) -> np.ndarray | None:
        """None when the controller has no entry of the pose's name (its Python fill raises the KeyError)."""
        pose = next((k for k, t in enumerate(c.tasks) if t.name == self.pose), -1)
        if pose < 0:
            return None
        return row_plan(LAYOUT_PLANAR, c.stepper, ["", "", "", *self.set_based], pose=pose)  # type: ignore[arg-type]


class _ObstacleCells:
    """x, y, z, r of the first TRACE_OBSTACLES obstacles, NaN in the slots left: rebuilt only when the obstacles
    change (their version), copied into every row."""

    def __init__(self) -> None:
        self._version = -1
        self._cells = np.full(4 * TRACE_OBSTACLES, math.nan)

    def cells(self, sim: Stepped) -> np.ndarray:
        obstacles = sim.obstacles
        if obstacles.version != self._version:
            k = min(len(obstacles), TRACE_OBSTACLES)
            slots = np.full((TRACE_OBSTACLES, 4), math.nan)
            slots[:k, :3] = obstacles.centres[:k]
            slots[:k, 3] = obstacles.radii[:k]
            self._cells, self._version = slots.ravel(), obstacles.version
        return self._cells


def layout_for(sim: Stepped) -> ArmLayout | PlanarLayout:
    return PlanarLayout(sim) if sim.planar else ArmLayout(sim)


@njit(cache=True)
def _two_product(a: float, b: float) -> tuple[float, float]:
    """a b = p + e exactly (Dekker's product)."""
    p = a * b
    split = 134217729.0 * a  # 2^27 + 1
    a_hi = split - (split - a)
    a_lo = a - a_hi
    split = 134217729.0 * b
    b_hi = split - (split - b)
    b_lo = b - b_hi
    return p, ((a_hi * b_hi - p) + a_hi * b_lo + a_lo * b_hi) + a_lo * b_lo


@njit(cache=True)
def _two_sum(a: float, b: float) -> tuple[float, float]:
    """a + b = s + e exactly (Knuth's sum)."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


@njit(cache=True)
def norm_kernel(x: np.ndarray) -> float:
    """The Euclidean norm as Python's `math.hypot(*x)` gives it, correctly rounded: the squares summed exactly (in
    two doubles) at a power-of-two scale, the square root corrected once by the residual of its square."""
    m, found_nan = 0.0, False
    for xi in x:
        if math.isinf(xi):  # an infinity wins over a NaN, as in Python
            return math.inf
        if math.isnan(xi):
            found_nan = True
        else:
            m = max(m, abs(xi))
    if found_nan:
        return math.nan
    if m == 0.0 or x.shape[0] <= 1:
        return m
    _, e = math.frexp(m)
    hi, lo = 0.0, 0.0
    for xi in x:
        y = math.ldexp(xi, -e)
        p, p_lo = _two_product(y, y)
        hi, s_lo = _two_sum(hi, p)
        lo += p_lo + s_lo
    h = math.sqrt(hi + lo)
    p, p_lo = _two_product(h, h)
    h += (((hi - p) - p_lo) + lo) / (2.0 * h)
    return math.ldexp(h, e)


@njit(cache=True)
def _watched(plan: np.ndarray, codes: np.ndarray, plan_i: np.ndarray, in_order: np.ndarray, frozen: np.ndarray) -> int:
    """Per watched name, its index in the solved order (-1: absent) and whether it is frozen; the order's length.
    The solved order is the report's: every equality level and the frozen set-based ones, top first."""
    in_order[:] = -1
    frozen[:] = 0
    scalars, n_order = plan[RP_SCALARS], 0
    for lv in range(codes[K_N_LEVELS]):
        entry, scalar = divmod(codes[K_LEVELS + lv], LEVEL_BASE)
        is_frozen = scalar >= LEVEL_BASE // 2
        bits = plan[RP_TABLE + entry * scalars + scalar % (LEVEL_BASE // 2)]
        ordered = plan_i[entry, I_ROLE] != R_SET_BASED or is_frozen
        for w in range(in_order.shape[0]):
            if bits >> w & 1:
                if ordered and in_order[w] < 0:
                    in_order[w] = n_order
                if is_frozen:
                    frozen[w] = 1
        if ordered:
            n_order += 1
    return n_order


@njit(cache=True)
def _bounded(x: float) -> float:
    """min(1.0, max(-1.0, x)) as Python evaluates it (NaN gives -1)."""
    r = x if x > -1.0 else -1.0
    return r if r < 1.0 else 1.0


@njit(cache=True)
def arm_row_kernel(
    row: np.ndarray,
    plan: np.ndarray,
    t: float,
    q: np.ndarray,
    v: np.ndarray,
    command: np.ndarray,
    acceleration: bool,
    dt: float,
    placements: np.ndarray,
    J_world: np.ndarray,
    supports: np.ndarray,
    plan_i: np.ndarray,
    ctrl_i: np.ndarray,
    ctrl_f: np.ndarray,
    frame_rows: np.ndarray,
    inputs: np.ndarray,
    out: np.ndarray,
    codes: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
) -> None:
    """`ArmLayout.fill` from the compiled step's outputs (the command saturated, q and v before the step)."""
    n = v.shape[0]
    row[0] = t
    row[1 : n + 1], row[n + 1 : 2 * n + 1] = q, v
    for i in range(n):
        row[2 * n + 1 + i] = command[i] if acceleration else (command[i] - v[i]) / dt
    pos, pt, av = ctrl_i[C_POSITION], ctrl_i[C_POINTING], ctrl_i[C_AVOIDANCE]
    if pos >= 0 and plan_i[pos, I_ROWS] == 3:
        row[3 * n + 1 : 3 * n + 4] = out[plan_i[pos, O_VALUE] : plan_i[pos, O_VALUE] + 3]
        e_norm = norm_kernel(out[plan_i[pos, O_ERROR] : plan_i[pos, O_ERROR] + 3])
    else:
        f = plan[RP_EE_FRAME]
        p, _, _, _ = point_kinematics(placements[f], J_world, J_world, v, supports[f], np.zeros(3), False)
        row[3 * n + 1 : 3 * n + 4] = p
        e_norm = math.nan
    alpha = math.nan if pt < 0 else math.degrees(math.acos(_bounded(out[plan_i[pt, O_VALUE]])))
    in_order, frozen = np.empty(W_FROZEN, dtype=np.int64), np.empty(W_FROZEN, dtype=np.int64)
    n_order = _watched(plan, codes, plan_i, in_order, frozen)
    ee_on, d_minimal, d_ee, cp, d_min_ee = False, math.nan, math.nan, -1, math.nan
    if av >= 0:
        crit = codes[K_CRITICAL]
        scalars = ctrl_i[O_SCALARS]
        if crit < 0 and ctrl_i[C_FIXED_POINTS] == 1:  # no obstacle: collision.NO_OBSTACLE
            d_min, d_min_ee = math.inf, math.inf
        else:
            d_min, d_min_ee = out[scalars + S_D_MINIMAL], out[scalars + S_D_MIN_EE]
            ee_on = codes[K_HAS_N_EE] == 1
        if crit >= 0 and d_min < ctrl_f[G_EPS2]:
            d_minimal, cp = d_min, crit + 1
        if ee_on:
            d_ee = d_min_ee
    placement = codes[K_PLACEMENT]
    if placement < 0:  # policy.avoidance_placement on the solved order
        a, p_at = in_order[W_AVOIDANCE], in_order[W_POSITION]
        if av < 0 or a < 0:
            placement = CA_NONE
        else:
            p_at = n_order if p_at < 0 else p_at
            placement = CA_ABOVE_POSITION if a < p_at else (CA_BELOW_POSITION if a == p_at + 1 else CA_LAST)
    scalars = ctrl_i[O_SCALARS]
    v0 = 3 * n + 4
    row[v0], row[v0 + 1], row[v0 + 3], row[v0 + 4] = e_norm, alpha, d_minimal, d_ee
    row[v0 + 2] = 1.0 if in_order[W_POINTING] >= 0 else 0.0
    row[v0 + 5], row[v0 + 6], row[v0 + 7] = cp, placement, 1.0 if ee_on else 0.0
    row[v0 + 8], row[v0 + 9] = out[scalars + S_MANIPULABILITY], codes[K_MODE]
    w = v0 + 10  # the viewer's columns
    row[w] = d_min_ee
    row[w + 1 : w + 4] = math.nan
    if pos >= 0:
        rows = plan_i[pos, I_ROWS]
        for i in range(rows):
            row[w + 1 + (i if rows == 3 else frame_rows[pos, i])] = inputs[pos, IN_DESIRED + i]
    row[w + 4 : w + 7] = math.nan
    if pt >= 0:
        row[w + 4 : w + 7] = inputs[pt, ctrl_i[C_IN_DIRECTION] : ctrl_i[C_IN_DIRECTION] + 3]
    cells = row[w + 7 : w + 7 + 4 * TRACE_OBSTACLES]
    cells[:] = math.nan
    for i in range(min(radii.shape[0], TRACE_OBSTACLES)):
        cells[4 * i : 4 * i + 3] = centres[i]
        cells[4 * i + 3] = radii[i]


@njit(cache=True)
def planar_row_kernel(
    row: np.ndarray,
    plan: np.ndarray,
    t: float,
    xi: np.ndarray,
    mode_switches: float,
    plan_i: np.ndarray,
    ctrl_i: np.ndarray,
    inputs: np.ndarray,
    out: np.ndarray,
    codes: np.ndarray,
) -> None:
    """`PlanarLayout.fill` from the compiled step's outputs (xi before the step)."""
    n = xi.shape[0] - 3
    k = plan[RP_POSE]
    value, error = out[plan_i[k, O_VALUE] : plan_i[k, O_VALUE] + 3], out[plan_i[k, O_ERROR] : plan_i[k, O_ERROR] + 3]
    in_order = np.empty(W_FROZEN + plan[RP_N_FROZEN], dtype=np.int64)
    frozen = np.empty_like(in_order)
    _watched(plan, codes, plan_i, in_order, frozen)
    row[0] = t
    row[1 : n + 4] = xi
    row[n + 4], row[n + 5], row[n + 6] = value[0], value[1], value[2]
    row[n + 7], row[n + 8] = norm_kernel(error[:2]), error[2]
    row[n + 9], row[n + 10], row[n + 11] = out[ctrl_i[O_SCALARS] + S_MANIPULABILITY], codes[K_MODE], mode_switches
    for i in range(plan[RP_N_FROZEN]):
        row[n + 12 + i] = frozen[W_FROZEN + i]
    row[-3:] = inputs[k, IN_DESIRED : IN_DESIRED + 3]
