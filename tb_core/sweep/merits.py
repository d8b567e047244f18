"""Figures of merit: named functions of one run's trace (`tb_core.scenario.trace_layout`'s columns), one number each.

A merit a trace cannot give (no avoidance task, no set-based task, no EE error column) is NaN, so one spec can sweep
an arm and the planar manipulator alike. Distances are the controller's critical distance `d_minimal`, which the
arm's trace records only while it is below eps2 (NaN rows otherwise, TPM paper, section III-B); the EE's own distance
`d_ee` is on every row; with the scenario's `ruler` on, `d_ruler` (every obstacle to every shape, the base's
included) is too, and the avoidance bench's rules (a start within eps1, a fixed end, the escape speed) are merits
over it and the obstacles' motions (`Scene`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from tb_core.scenario.obstacle_motion import ObstacleMoves
from tb_core.scenario.ruler import Ruler
from tb_core.scenario.trace_layout import RULER_COLUMN

MARGIN = 0.005  # m: a run "below eps1 - 5 mm" (the avoidance issue's count) is below eps1 - MARGIN


@dataclass(frozen=True)
class Scene:
    """What the ruler's merits need besides the trace: the ruler (`tb_core.scenario.ruler`), the initial posture,
    and per scenario obstacle its motion's moves (None: still) and radius."""

    ruler: Ruler
    q0: np.ndarray
    motions: tuple[ObstacleMoves | None, ...]
    radii: tuple[float, ...]


@dataclass(frozen=True)
class RunTrace:
    """One run's trace as columns, with what the merits compare it with."""

    columns: Mapping[str, np.ndarray]
    dt: float
    eps1: float = math.nan  # the active controller's avoidance thresholds (TPM paper, Algorithm 1)
    eps2: float = math.nan
    faults: int = 0  # steps that raised (each held by the safe command, as the live loop holds them)
    settle_tolerance: float = 0.01
    set_based: tuple[str, ...] = field(default_factory=tuple)  # the set-based tasks with a `<name>_frozen` column
    scene: Scene | None = None  # the robot's ruler and the obstacles' motions (a scenario with `ruler` on)

    @property
    def duration(self) -> float:
        t = self.columns.get("t")
        return math.nan if t is None or len(t) == 0 else float(t[-1] - t[0] + self.dt)


Merit = Callable[[RunTrace], float | dict[str, float]]


def _ee_error(run: RunTrace) -> np.ndarray | None:
    """The EE position error norm: the arm's e_norm, the planar manipulator's e_pos."""
    for name in ("e_norm", "e_pos"):
        if name in run.columns:
            return run.columns[name]
    return None


def _joints(run: RunTrace, prefix: str) -> np.ndarray | None:
    """The columns prefix1, prefix2, ... as one (rows x joints) array, or None."""
    names = sorted((c for c in run.columns if re.fullmatch(rf"{prefix}\d+", c)), key=lambda c: int(c[len(prefix) :]))
    return np.column_stack([run.columns[c] for c in names]) if names else None


def _joint_rates(run: RunTrace) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(qd, qdd) as recorded by the arm's trace; the planar trace has only q, whose explicit Euler steps give the
    commanded rate (q_{k+1} - q_k) / dt exactly (set-based paper, eq. 1) and its change per step."""
    qd, qdd = _joints(run, "qd"), _joints(run, "qdd")
    if qd is not None:
        return qd, qdd
    q = _joints(run, "q")
    if q is None or len(q) < 2:
        return None, None
    qd = np.diff(q, axis=0) / run.dt
    return qd, np.diff(qd, axis=0) / run.dt if len(qd) > 1 else None


def _finite_min(x: np.ndarray | None) -> float:
    if x is None:
        return math.nan
    x = x[~np.isnan(x)]
    return float(x.min()) if len(x) else math.nan


def min_critical_distance(run: RunTrace) -> float:
    """Smallest critical distance d_minimal (m) of the run; +inf when it never came below eps2 (the trace records it
    only below eps2), NaN without an avoidance task."""
    d = run.columns.get("d_minimal")
    if d is None or math.isnan(run.eps2):
        return math.nan
    found = _finite_min(d)
    return math.inf if math.isnan(found) else found


def time_below_eps1(run: RunTrace) -> float:
    """Seconds with the critical distance below eps1 (rows x dt): the TPM paper's threshold of Algorithm 1, under
    which the avoidance task has top priority."""
    d = run.columns.get("d_minimal")
    if d is None or math.isnan(run.eps1):
        return math.nan
    return float(np.count_nonzero(d < run.eps1)) * run.dt


def min_ee_distance(run: RunTrace) -> float:
    """Smallest distance (m) of the EE to an obstacle, `d_ee`, recorded on every row."""
    return _finite_min(run.columns.get("d_ee"))


def peak_ee_error(run: RunTrace) -> float:
    """Largest EE position error norm (m)."""
    e = _ee_error(run)
    return math.nan if e is None or not len(e) else float(np.nanmax(e))


def rms_ee_error(run: RunTrace) -> float:
    """Root mean square of the EE position error norm (m) over the run's rows."""
    e = _ee_error(run)
    return math.nan if e is None or not len(e) else float(np.sqrt(np.nanmean(e * e)))


def settle_time(run: RunTrace) -> float:
    """Time (s) from which the EE error stays within the spec's settle_tolerance to the end; NaN if it ends above
    it. With setpoints, the settling after the last one counts."""
    e, t = _ee_error(run), run.columns.get("t")
    if e is None or t is None or not len(e):
        return math.nan
    outside = np.flatnonzero(~(e <= run.settle_tolerance))
    if not len(outside):
        return float(t[0])
    last = int(outside[-1])
    return math.nan if last == len(e) - 1 else float(t[last + 1])


def peak_joint_speed(run: RunTrace) -> float:
    """Largest joint speed |qd_i| (rad/s), over the joints and the run (the planar manipulator's joints, not its
    base)."""
    qd, _ = _joint_rates(run)
    return math.nan if qd is None or not qd.size else float(np.abs(qd).max())


def peak_joint_acceleration(run: RunTrace) -> float:
    """Largest joint acceleration |qdd_i| (rad/s^2), over the joints and the run."""
    _, qdd = _joint_rates(run)
    return math.nan if qdd is None or not qdd.size else float(np.abs(qdd).max())


def mode_switches_per_second(run: RunTrace) -> float:
    """Changes of the controller's mode (the set-based paper's mode selection, the TPM's Algorithm 1 placement) per
    second of the run: how much it chatters."""
    mode = run.columns.get("mode")
    if mode is None or len(mode) < 2:
        return math.nan
    return float(np.count_nonzero(np.diff(mode) != 0)) / run.duration


def placement_switches_per_second(run: RunTrace) -> float:
    """Changes of the avoidance task's place in the stack per second (TPM paper, Algorithm 1: out of the stack below
    eps2, under the EE task, on top below eps1): the `ca_priority` column's changes."""
    placement = run.columns.get("ca_priority")
    if placement is None or len(placement) < 2:
        return math.nan
    return float(np.count_nonzero(np.diff(placement) != 0)) / run.duration


def time_frozen(run: RunTrace) -> dict[str, float]:
    """Seconds each set-based task spent frozen at its bound (set-based paper, eq. 8): `time_frozen.<task>`."""
    return {
        name: float(np.count_nonzero(run.columns[f"{name}_frozen"] > 0.5)) * run.dt
        for name in run.set_based
        if f"{name}_frozen" in run.columns
    }


def min_manipulability(run: RunTrace) -> float:
    """Smallest manipulability measure of the run (the scenario's monitor, set-based paper, eqs. 11-13)."""
    return _finite_min(run.columns.get("manipulability"))


def min_ruler_distance(run: RunTrace) -> float:
    """Smallest ruler distance `d_ruler` (m): any obstacle to any collision shape of the arm, the base's included
    (`tb_core.scenario.ruler`), at every row; negative inside a link. NaN without the column (`ruler` off)."""
    return _finite_min(run.columns.get(RULER_COLUMN))


def time_below_eps1_margin(run: RunTrace) -> float:
    """Seconds with the ruler distance below eps1 - 5 mm (`MARGIN`): the avoidance issue's count of a run that went
    clearly under the TPM paper's eps1 (Algorithm 1), whatever the controller measured."""
    d = run.columns.get(RULER_COLUMN)
    if d is None or math.isnan(run.eps1):
        return math.nan
    return float(np.count_nonzero(d < run.eps1 - MARGIN)) * run.dt


def starts_within_eps1(run: RunTrace) -> float:
    """1 when a moving obstacle starts within eps1 of a collision shape at the initial posture (the run starts in
    violation, whatever a controller does: the bench leaves it out), else 0; NaN without a scene or a motion."""
    scene = run.scene
    if scene is None or not any(m is not None for m in scene.motions) or math.isnan(run.eps1):
        return math.nan
    scene.ruler.place(scene.q0)
    d = [
        scene.ruler.to_sphere(m.start, radius=r)
        for m, r in zip(scene.motions, scene.radii, strict=True)
        if m is not None
    ]
    return float(min(found[0] for found in d if found is not None) < run.eps1)


def fixed_end(run: RunTrace) -> float:
    """1 when a moving obstacle's end point (where its motion holds it) lies within eps1 of a shape that cannot move
    away from it: one on the fixed base or on the first joint's body (it only turns about its own axis), at the
    initial posture; such a run is infeasible for any controller. Else 0; NaN without a scene or a motion."""
    scene = run.scene
    if scene is None or not any(m is not None for m in scene.motions) or math.isnan(run.eps1):
        return math.nan
    ruler = scene.ruler
    ruler.place(scene.q0)
    fixed = ruler.immovable()
    for motion, radius in zip(scene.motions, scene.radii, strict=True):
        if motion is not None and len(motion.positions):
            found = ruler.to_sphere(motion.positions[-1], only=fixed, radius=radius)
            if found is not None and found[0] < run.eps1:
                return 1.0
    return 0.0


def escape_speed_exceeded(run: RunTrace) -> float:
    """1 when, at the closest approach outside the links (the first row of the smallest non-negative `d_ruler`),
    the nearest obstacle comes toward the link along the witness normal n faster than any joint velocity within
    the limits can move the link away: n^T v_o > v_esc = sum_i |J_n,i| qd_max,i (`Ruler.escape`; v_o the motion's
    velocity over the coming move period, 0 once held). Else 0; NaN without a scene or a row outside the links."""
    scene, d = run.scene, run.columns.get(RULER_COLUMN)
    if scene is None or d is None:
        return math.nan
    outside = np.flatnonzero(d >= 0.0)
    if not len(outside):
        return math.nan
    k = int(outside[np.argmin(d[outside])])
    q = _joints(run, "q")
    assert q is not None
    ruler = scene.ruler
    ruler.place(q[k])
    best: tuple[float, float, float] | None = None  # (d, approach speed, v_esc)
    for i, (motion, radius) in enumerate(zip(scene.motions, scene.radii, strict=True)):
        centre = np.array([run.columns[f"obs{i + 1}_{c}"][k] for c in "xyz"])
        found = ruler.to_sphere(centre, radius=radius)
        if found is None or (best is not None and found[0] >= best[0]):
            continue
        velocity = np.zeros(3) if motion is None else motion.velocity(k)
        best = (found[0], *ruler.escape(q[k], found, centre, velocity))
    return math.nan if best is None else float(best[1] > best[2])


def faults(run: RunTrace) -> float:
    """Steps that raised (a state that would leave the floats, a solver's error), each held by the safe command."""
    return float(run.faults)


MERITS: dict[str, Merit] = {
    f.__name__: f
    for f in (
        min_critical_distance,
        time_below_eps1,
        min_ee_distance,
        peak_ee_error,
        rms_ee_error,
        settle_time,
        peak_joint_speed,
        peak_joint_acceleration,
        mode_switches_per_second,
        placement_switches_per_second,
        time_frozen,
        min_manipulability,
        faults,
        min_ruler_distance,
        time_below_eps1_margin,
        starts_within_eps1,
        fixed_end,
        escape_speed_exceeded,
    )
}
STATISTICS: dict[str, Callable[[np.ndarray], float]] = {
    "min": _finite_min,
    "max": lambda x: -_finite_min(-x),
    "mean": lambda x: float(np.nanmean(x)) if np.any(~np.isnan(x)) else math.nan,
    "final": lambda x: float(x[-1]) if len(x) else math.nan,
}


def evaluate(run: RunTrace, merits: list[str], columns: Mapping[str, list[str]]) -> dict[str, float]:
    """The named merits and column statistics of one run, as row entries: `name`, `name.<task>`, `column.stat`.
    A column the trace lacks gives NaN statistics."""
    out: dict[str, float] = {}
    for name in merits:
        value = MERITS[name](run)
        if isinstance(value, dict):
            out.update({f"{name}.{task}": v for task, v in value.items()})
        else:
            out[name] = value
    for column, stats in columns.items():
        x = run.columns.get(column)
        for stat in stats:
            out[f"{column}.{stat}"] = math.nan if x is None else STATISTICS[stat](x)
    return out
