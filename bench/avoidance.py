"""A sphere driven onto an arm at rest, and the arm folded toward itself: how close each controller lets them come.

`python -m bench.avoidance [--quick] [--json OUT] [--markdown OUT] [--speeds ...] [--arms ...] [--controllers ...]
[--jobs N] [--distances K] [--folds N]` (issue 21, item 5): headless, the real controllers, no server.
`--distances K` sets the controllers' `distances` (the nearest pairs they act on, issue 21 item 2) in every run; by
default each scenario's own (`tb_core.scenario.arm_teleop.DISTANCES` for the arm-teleop arms, 1 for lwr-teleop).

The scenarios are the ones `tb-demo serve` runs (`lwr-teleop`, and `panda-teleop` / `ur5-teleop`, which
`tb-demo serve --robot panda` loads as `scenarios.load("panda-teleop")`: the `arm-teleop` expansion of its file).
Every run starts from `Simulation.reset()` (the scenario's rest posture, at rest), switches the controller with
`set_params({"controller": ...})` (the path `PUT /api/params` takes), removes the scenario's own three spheres (so
that the minimum distance and the controller's single critical distance are about the one sphere driven; the
LWR's sit 6 cm from the arm at rest and would otherwise be the nearest obstacle in many runs) and puts the target
at the EE's current position and the pointing direction at its current axis, so the arm has nothing to do.

Obstacle runs. A 3 cm sphere is added START_DISTANCE (0.35 m) from a point of the arm, along one of the 26
directions of a cube's faces, edges and corners, around each of three points: the elbow (the origin of the elbow
joint), the forearm (midway between the elbow's and the wrist's joint origins) and the EE (its frame's origin).
It is moved straight onto the point at 0.1, 0.3 or 0.5 m/s by `Simulation.move_obstacle` (the live edit
`PUT /api/obstacles/{id}` and the page's drag call) every MOVE_PERIOD (10 ms) of simulated time, as a page drag
sends its moves, the simulation stepping at its own dt (1 ms) in between; it ends where the point was at rest and is
held there HOLD (1 s) with no further move (a held drag sends none). Only `add_obstacle`, `move_obstacle`,
`remove_obstacle` and `obstacle_list` are used, so the same script runs on code that tracks the obstacle's velocity
behind them.

Fold runs. No obstacle; the EE target is dragged (`set_target` every 10 ms, FOLD_SPEED 0.1 m/s) from the EE
toward one of 8 points around the arm's base, FOLD_RADIUS from the first joint's axis at FOLD_DROP below the
first joint's origin, at azimuths 0, 45, ..., 315 degrees from the EE's (0: in front, 180: behind), then held
FOLD_HOLD (2 s): self pairs close in (the position task's reach shell may stop the target short; that is the
product's behaviour and is measured as it is).

The ruler (`tb_core.scenario.ruler`). One distance for every run and both controllers, independent of the
controller's proximity: python-fcl (`tb_core.collision.link_shapes.distance`, signed: a penetration is minus its
depth) between the sphere and EVERY collision shape of the arm, the fixed base's included (the controllers measure
only the moving links, and act on the one nearest pair), on a pinocchio data of its own, at the state every step
starts from (the sphere's move at that step made; a sphere run's last sample is the state after its last step,
t = the end of the hold), as the trace column `d_ruler` of a scenario with `"ruler": true` records it. The shapes
are the library's: the URDF's collision geometry as convex hulls and primitives (`collision_shapes`) for the URDF
arms, the capsules of the LWR's collision cylinders (`capsules_from_urdf`) for the LWR. Self pairs: every pair of
shapes on two bodies that are neither one body (fixed joints) nor parent and child, less the pairs closer than eps1
at the rest posture (they start below the threshold whatever a controller does; listed in the JSON per arm). The
LWR's controllers measure no self pair at all; its fold runs show what that gives.

Per run: the minimum ruler distance against eps1 (the avoidance entry's, read from the scenario's controller),
whether it is below eps1 - MARGIN (5 mm) and below 0 (inside a link); the peak joint speed |qd|_inf and
acceleration |qdd|_inf (the integrator's qdd); the largest EE position error to the target meanwhile; the largest
joint excursion from the rest posture; the controller's own smallest `d_minimal`; steps that raised (held, as the
live loop holds them).

Left out: a start point inside or within eps1 of any link at the rest posture (the arm would start in violation).

Infeasible (marked, kept in the JSON, left out of the "below eps1 - 5 mm" count), either of:
- fixed end: the sphere's end point lies within eps1 of a shape that cannot move away from it, one on the fixed base
  or on the first joint's body (it only turns about its own axis, which runs through it on these arms);
- escape speed: at the closest approach outside the links (the smallest non-negative ruler distance; for a run that
  enters a link, the last sample before it did), the sphere's speed toward the link along the witness normal n
  (n^T v_o, v_o the drag's velocity, 0 during the hold) exceeds v_esc = sum_i |J_n,i| qd_max,i, with J_n = n^T J_p
  the witness point's linear Jacobian row and qd_max the URDF's joint speed limits (the saturation stage's): no
  joint velocity within the limits moves the link away as fast as the sphere comes.
The acceleration limits are not judged (an arm at rest needs time to reach v_esc); a run they forbid shows as a
feasible run below eps1 - 5 mm.

The sphere runs are also the sweep spec `assets/sweeps/moving-obstacles.json` (the sphere an `approach` motion of
the scenario, the rules `tb_core.sweep.merits` functions); `tests/core/test_moving_obstacle_sweep.py` checks that a
case of it gives this module's minimum distance to the bit.

Output: every run (JSON) and markdown tables per arm x controller x speed and per arm x controller for the folds.
`run_case` and `run_fold` are the per-run functions, for tests.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import logging
import math
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench import report
from tb_core.scenario import files as scenarios
from tb_core.scenario.ruler import SPHERE_RADIUS, Ruler
from tb_core.scenario.simulation import Simulation
from tb_core.sweep.merits import MARGIN  # m: a run "below eps1 - 5 mm" is below eps1 - MARGIN

log = logging.getLogger("bench.avoidance")

ARMS = ("lwr-teleop", "panda-teleop", "ur5-teleop")
CONTROLLERS = ("set-based", "tpm-paper")
SPEEDS = (0.1, 0.3, 0.5)
POINTS = ("elbow", "forearm", "ee")
# the elbow's and the wrist's joints of each arm (the forearm is midway between their origins)
ELBOW_WRIST = {
    "lwr-teleop": ("joint4", "joint6"),
    "panda-teleop": ("panda_joint4", "panda_joint6"),
    "ur5-teleop": ("elbow_joint", "wrist_1_joint"),
}
START_DISTANCE = 0.35  # m from the point
MOVE_PERIOD = 0.01  # s of simulated time between two moves, as a page drag sends them
HOLD = 1.0  # s at the end point
DEFAULT_DISTANCES = "their scenarios' number of"  # the table's words when no --distances is given
FOLD_DIRECTIONS = 8
FOLD_SPEED = 0.1  # m/s of the dragged target
FOLD_RADIUS = 0.25  # m from the first joint's axis
FOLD_DROP = 0.15  # m below the first joint's origin
FOLD_HOLD = 2.0  # s
# quick: 6 face directions around the elbow and the EE, at the first speed, and two folds
QUICK_DIRECTIONS = 6
QUICK_FOLDS = 2


FAMILIES = {"faces": 1, "edges": 2, "corners": 3}  # non-zero components of a family's directions


def cube_directions(families: Sequence[str] = tuple(FAMILIES)) -> list[np.ndarray]:
    """The unit directions from a cube's centre to its faces (6), edges (12) and corners (8), in that order."""
    counts = sorted(FAMILIES[f] for f in families)
    steps = [np.array(v, dtype=float) for v in itertools.product((-1, 0, 1), repeat=3) if any(v)]
    steps = [v for v in steps if int(np.count_nonzero(v)) in counts]
    steps.sort(key=lambda v: int(np.count_nonzero(v)))
    return [v / np.linalg.norm(v) for v in steps]


# ---------------------------------------------------------------------------------------------------------- arms
@dataclass
class ArmBench:
    """One arm's simulation and what every run on it needs."""

    name: str
    sim: Simulation
    ruler: Ruler
    q_rest: np.ndarray
    points: dict[str, np.ndarray]  # at the rest posture
    self_pairs: list[tuple[int, int]]
    self_pairs_excluded: list[tuple[str, str, float]]  # below eps1 at rest: (shape, shape, distance)
    immovable: list[int]  # shapes on the base or the first joint's body
    distances: dict[str, int]  # per controller, the pairs its scenario acts on


@functools.lru_cache(maxsize=len(ARMS))
def arm_bench(name: str) -> ArmBench:
    """The arm's scenario built as `tb-demo serve` builds it, its ruler and its points (cached per process)."""
    sim = scenarios.load(name)
    ruler = Ruler(sim.robot, sim.controller.ee_frame_id, SPHERE_RADIUS)
    q_rest = sim.q_pin().copy()
    ruler.place(q_rest)
    model, data = ruler.model, ruler.data
    elbow, wrist = (np.array(data.oMi[model.getJointId(j)].translation) for j in ELBOW_WRIST[name])
    points = {"elbow": elbow, "forearm": 0.5 * (elbow + wrist), "ee": ruler.ee()}
    eps1 = min(_eps1(sim, c) for c in sim.controllers)
    pairs, excluded = [], []
    shapes = ruler.shapes
    for a, b in itertools.combinations(range(len(shapes)), 2):
        ja, jb = shapes[a].joint_id, shapes[b].joint_id
        if ja == jb or model.parents[ja] == jb or model.parents[jb] == ja:
            continue
        d = ruler.pair(a, b)
        if d < eps1:
            excluded.append((shapes[a].name, shapes[b].name, round(d, 4)))
        else:
            pairs.append((a, b))
    immovable = ruler.immovable()
    distances = {name: c.config.distances for name, c in sim.controllers.items()}
    return ArmBench(name, sim, ruler, q_rest, points, pairs, excluded, immovable, distances)


def _eps1(sim: Simulation, controller: str) -> float:
    avoid = sim.controllers[controller].avoidance
    if avoid is None:
        raise ValueError(f"{sim.name}: controller {controller!r} has no avoidance task")
    return float(avoid.entry.eps1)


def _prepare(arm: ArmBench, controller: str, distances: int | None = None) -> float:
    """The scenario reset, `controller` switched in (acting on `distances` pairs, None: the scenario's number), no
    obstacle, the target at the EE; its eps1."""
    sim = arm.sim
    sim.reset()
    # (the scenario's own number again when None: a cached arm keeps what an earlier run set)
    k = arm.distances[controller] if distances is None else distances
    sim.set_params({"controller": controller, "distances": k})
    for ob in sim.obstacle_list():
        sim.remove_obstacle(ob["id"])
    sim.target_to_ee()
    return _eps1(sim, controller)


class _Figures:
    """Peak joint speed, acceleration, excursion, EE error, controller's own distance, faults of one run."""

    def __init__(self, arm: ArmBench, target: np.ndarray) -> None:
        self.arm, self.target = arm, target
        self.peak_qd = self.peak_qdd = self.excursion = self.ee_error = 0.0
        self.controller_d = math.inf
        self.faults = 0

    def step(self) -> None:
        """One control step (a fault holds the robot, as the live loop does), then the ruler at the new state."""
        sim = self.arm.sim
        try:
            sim.step()
        except Exception as exc:  # a fault is a figure of the run, not the end of the bench
            self.faults += 1
            log.debug("%s: fault at t=%.3f: %s", sim.name, sim.t, exc)
            sim.safe_command()
        self.peak_qd = max(self.peak_qd, float(np.abs(sim.v).max()))
        self.peak_qdd = max(self.peak_qdd, float(np.abs(sim.qddot).max()))
        q = sim.q_pin()
        self.excursion = max(self.excursion, float(np.abs(q - self.arm.q_rest).max()))
        if sim.last is not None and sim.last.proximity is not None:
            self.controller_d = min(self.controller_d, float(sim.last.proximity.d_minimal))
        self.arm.ruler.place(q)
        self.ee_error = max(self.ee_error, float(np.linalg.norm(self.arm.ruler.ee() - self.target)))

    def as_dict(self) -> dict[str, Any]:
        return {
            "peak_qd": self.peak_qd,
            "peak_qdd": self.peak_qdd,
            "max_excursion_rad": self.excursion,
            "max_ee_error": self.ee_error,
            "controller_d_minimal_min": self.controller_d if math.isfinite(self.controller_d) else None,
            "faults": self.faults,
        }


def run_case(
    arm_name: str,
    controller: str,
    point: str,
    direction: Sequence[float],
    speed: float,
    distances: int | None = None,
    fold_count: int | None = None,
) -> dict[str, Any]:
    """One sphere run: the sphere driven from START_DISTANCE along `direction` (a unit vector, away from the
    point) onto the arm's `point` at `speed` m/s, held HOLD; its figures (see the module's docstring). The
    controller acts on `distances` pairs (None: the scenario's number)."""
    arm = arm_bench(arm_name)
    sim, ruler = arm.sim, arm.ruler
    eps1 = _eps1(sim, controller)
    u = np.asarray(direction, dtype=float)
    u = u / np.linalg.norm(u)
    end = arm.points[point]
    start = end + START_DISTANCE * u
    record: dict[str, Any] = {
        "arm": arm_name,
        "controller": controller,
        "point": point,
        "direction": [round(float(x), 4) for x in u],
        "speed": speed,
        "eps1": eps1,
        "distances": arm.distances[controller] if distances is None else distances,
    }
    ruler.place(arm.q_rest)
    at_start = ruler.to_sphere(start)
    assert at_start is not None
    record["start_distance"] = at_start[0]
    if at_start[0] < eps1:
        return record | {"left_out": True}
    fixed_end = ruler.to_sphere(end, only=arm.immovable)
    fixed_end_d = math.inf if fixed_end is None else fixed_end[0]

    eps1 = _prepare(arm, controller, distances)
    target = ruler.ee()
    oid = sim.add_obstacle(start, SPHERE_RADIUS)
    figures = _Figures(arm, target)
    per_move = round(MOVE_PERIOD / sim.dt)
    moves = math.ceil(START_DISTANCE / (speed * MOVE_PERIOD) - 1e-9)
    n_steps = moves * per_move + round(HOLD / sim.dt)
    d_min, outside_min = math.inf, math.inf
    # at the closest approach outside the links: (t, the ruler's result, sphere centre and velocity, q)
    closest: tuple[float, Any, np.ndarray, np.ndarray, np.ndarray] | None = None
    centre, velocity = start, np.zeros(3)
    # the ruler at the state each step starts from (the trace row's: t_k = k dt, the sphere's move at t_k made),
    # t = 0 to the end of the hold, both included
    for k in range(n_steps + 1):
        if k % per_move == 0 and k // per_move < moves:
            travelled = min(speed * (k // per_move + 1) * MOVE_PERIOD, START_DISTANCE)
            centre = start - travelled * u
            # the drag's velocity over the coming period: what the sphere does until the next move
            velocity = -speed * u if travelled < START_DISTANCE else np.zeros(3)
            sim.move_obstacle(oid, centre)
        elif k // per_move >= moves:
            velocity = np.zeros(3)
        # only a step that can beat the smallest outside distance needs fcl (and every step inside a link)
        found = ruler.to_sphere(centre, below=outside_min)
        if found is not None:
            d = found[0]
            d_min = min(d_min, d)
            if d >= 0.0 and d < outside_min:
                outside_min = d
                closest = (k * sim.dt, found, centre, velocity.copy(), sim.q_pin().copy())
        if k < n_steps:
            figures.step()  # (places the ruler at the state after the step)
    record |= figures.as_dict()
    record |= {"left_out": False, "min_distance": d_min, "fixed_end_distance": fixed_end_d}
    record["below_eps1_margin"] = d_min < eps1 - MARGIN
    record["inside_link"] = d_min < 0.0
    infeasible = []
    if fixed_end_d < eps1:
        infeasible.append("fixed end")
    if closest is not None:
        t, found, centre, v_o, q_closest = closest
        approach, v_esc = ruler.escape(q_closest, found, centre, v_o)
        record |= {
            "closest_t": t,
            "closest_link": ruler.shapes[found[1]].name,
            "closest_approach_speed": approach,
            "v_esc": v_esc,
        }
        if approach > v_esc:
            infeasible.append("escape speed")
    record["infeasible"] = infeasible
    return record


def fold_targets(arm_name: str) -> list[np.ndarray]:
    """The 8 fold targets around the first joint's axis, from the EE's azimuth (0: in front) on."""
    arm = arm_bench(arm_name)
    model, data = arm.ruler.model, arm.ruler.data
    arm.ruler.place(arm.q_rest)
    base = np.array(data.oMi[1].translation)
    ee = arm.points["ee"]
    phi = math.atan2(ee[1] - base[1], ee[0] - base[0])
    out = []
    for k in range(FOLD_DIRECTIONS):
        a = phi + 2.0 * math.pi * k / FOLD_DIRECTIONS
        out.append(base + np.array([FOLD_RADIUS * math.cos(a), FOLD_RADIUS * math.sin(a), -FOLD_DROP]))
    assert model.njoints > 1
    return out


def run_fold(arm_name: str, controller: str, index: int, distances: int | None = None) -> dict[str, Any]:
    """One fold run: the EE target dragged at FOLD_SPEED to fold target `index` (of `fold_targets`), held
    FOLD_HOLD; the smallest self-pair distance over the arm's measured pairs, and the run's figures. The
    controller acts on `distances` pairs (None: the scenario's number)."""
    arm = arm_bench(arm_name)
    sim, ruler = arm.sim, arm.ruler
    eps1 = _prepare(arm, controller, distances)
    goal = fold_targets(arm_name)[index]
    ruler.place(arm.q_rest)
    start = ruler.ee()
    path = goal - start
    length = float(np.linalg.norm(path))
    per_move = round(MOVE_PERIOD / sim.dt)
    moves = math.ceil(length / (FOLD_SPEED * MOVE_PERIOD) - 1e-9)
    n_steps = moves * per_move + round(FOLD_HOLD / sim.dt)
    figures = _Figures(arm, start)
    d_min, pair = math.inf, -1
    for k in range(n_steps):
        if k % per_move == 0 and k // per_move < moves:
            travelled = min(FOLD_SPEED * (k // per_move + 1) * MOVE_PERIOD, length)
            figures.target = start + path * (travelled / length)
            sim.set_target(figures.target)
        figures.step()
        found = ruler.between(arm.self_pairs, below=d_min)
        if found is not None and found[0] < d_min:
            d_min, pair = found
    record = {
        "arm": arm_name,
        "controller": controller,
        "fold": index,
        "azimuth_deg": 360.0 * index / FOLD_DIRECTIONS,
        "target": [round(float(x), 4) for x in goal],
        "eps1": eps1,
        "distances": arm.distances[controller] if distances is None else distances,
    }
    record |= figures.as_dict()
    a, b = arm.self_pairs[pair] if pair >= 0 else (-1, -1)
    record |= {
        "min_self_distance": d_min,
        "min_self_pair": [ruler.shapes[a].name, ruler.shapes[b].name] if pair >= 0 else None,
        "final_ee_error": float(np.linalg.norm(ruler.ee() - goal)),
        "below_eps1_margin": d_min < eps1 - MARGIN,
        "inside_link": d_min < 0.0,
    }
    return record


# ---------------------------------------------------------------------------------------------------------- driver
def _case(job: tuple[str, tuple[Any, ...]]) -> dict[str, Any]:
    """A job of either kind (a module-level function: the worker processes pickle it by name)."""
    kind, args = job
    return run_case(*args) if kind == "case" else run_fold(*args)


def jobs(
    arms: Sequence[str],
    controllers: Sequence[str],
    speeds: Sequence[float],
    *,
    quick: bool = False,
    folds: bool = True,
    families: Sequence[str] = tuple(FAMILIES),
    fast_families: Sequence[str] | None = None,
    distances: int | None = None,
    fold_count: int | None = None,
) -> list[tuple[str, tuple[Any, ...]]]:
    """Every run to make, longest first (the slowest speed, then the folds), for the workers to share evenly.
    `fast_families`: the direction families at the speeds above the slowest (default: `families`); `fold_count`:
    the first of the FOLD_DIRECTIONS folds (default: all, QUICK_FOLDS when quick)."""
    slowest = min(speeds)
    points = ("elbow", "ee") if quick else POINTS
    out: list[tuple[str, tuple[Any, ...]]] = []
    for speed in sorted(speeds):
        chosen = families if speed == slowest or fast_families is None else fast_families
        directions = cube_directions(chosen)[:QUICK_DIRECTIONS] if quick else cube_directions(chosen)
        for arm in arms:
            for controller in controllers:
                for point in points:
                    out.extend(
                        ("case", (arm, controller, point, tuple(map(float, u)), speed, distances)) for u in directions
                    )
        if speed == slowest and folds:
            for arm in arms:
                for controller in controllers:
                    n = (QUICK_FOLDS if quick else FOLD_DIRECTIONS) if fold_count is None else fold_count
                    out.extend(("fold", (arm, controller, i, distances)) for i in range(n))
    return out


def summarise(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per arm x controller x speed: the counts and figures of the summary table."""
    rows = []
    keys = sorted({(r["arm"], r["controller"], r["speed"]) for r in runs}, key=lambda k: (ARMS.index(k[0]), *k[1:]))
    for arm, controller, speed in keys:
        group = [r for r in runs if (r["arm"], r["controller"], r["speed"]) == (arm, controller, speed)]
        done = [r for r in group if not r["left_out"]]
        feasible = [r for r in done if not r["infeasible"]]
        d = [r["min_distance"] for r in done]
        rows.append(
            {
                "arm": arm,
                "controller": controller,
                "speed": speed,
                "runs": len(done),
                "left_out": len(group) - len(done),
                "infeasible": len(done) - len(feasible),
                "inside_link": sum(r["inside_link"] for r in done),
                "below_eps1_margin_feasible": sum(r["below_eps1_margin"] for r in feasible),
                "worst_min_distance": min(d) if d else None,
                "median_min_distance": float(np.median(d)) if d else None,
                "peak_qd": max((r["peak_qd"] for r in done), default=None),
                "peak_qdd": max((r["peak_qdd"] for r in done), default=None),
                "max_ee_error": max((r["max_ee_error"] for r in done), default=None),
                "arm_still": sum(r["peak_qd"] < 0.05 for r in done),
            }
        )
    return rows


def summarise_folds(folds: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    keys = sorted({(r["arm"], r["controller"]) for r in folds}, key=lambda k: (ARMS.index(k[0]), k[1]))
    for arm, controller in keys:
        group = [r for r in folds if (r["arm"], r["controller"]) == (arm, controller)]
        d = [r["min_self_distance"] for r in group]
        rows.append(
            {
                "arm": arm,
                "controller": controller,
                "runs": len(group),
                "inside_link": sum(r["inside_link"] for r in group),
                "below_eps1_margin": sum(r["below_eps1_margin"] for r in group),
                "worst_min_self_distance": min(d),
                "median_min_self_distance": float(np.median(d)),
                "peak_qd": max(r["peak_qd"] for r in group),
                "peak_qdd": max(r["peak_qdd"] for r in group),
                "max_final_ee_error": max(r["final_ee_error"] for r in group),
            }
        )
    return rows


def _m(x: float | None) -> str:
    return "-" if x is None else f"{x:.4f}"


def markdown(results: dict[str, Any]) -> str:
    """The summary tables as markdown."""
    lines = [
        f"Sphere runs (3 cm sphere, 10 ms moves from {START_DISTANCE} m onto the elbow, forearm and EE along the "
        f"cube's {'+'.join(results['direction_families'])} at the slowest speed and its "
        f"{'+'.join(results['fast_direction_families'])} above it, held {HOLD:g} s; distances in m by one ruler over "
        f"every link, the base's included; commit {results['commit']}{', quick' if results['quick'] else ''}; "
        f"eps1 - 5 mm = "
        f"{results['eps1'] - MARGIN:.3f} m; the controllers act on "
        f"{results['distances'] or DEFAULT_DISTANCES} nearest pairs). `below` counts feasible runs "
        "only; `still`: runs whose peak joint speed stayed below 0.05 rad/s.",
        "",
        "| arm | controller | m/s | runs | left out | infeasible | inside a link | below eps1 - 5 mm | worst min d "
        "| median min d | peak qd rad/s | peak qdd rad/s^2 | max EE error m | still |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results["summary"]:
        lines.append(
            f"| {r['arm']} | {r['controller']} | {r['speed']:g} | {r['runs']} | {r['left_out']} | {r['infeasible']} "
            f"| {r['inside_link']} | {r['below_eps1_margin_feasible']} | {_m(r['worst_min_distance'])} "
            f"| {_m(r['median_min_distance'])} | {r['peak_qd']:.3g} | {r['peak_qdd']:.3g} "
            f"| {_m(r['max_ee_error'])} | {r['arm_still']} |"
        )
    if results["fold_summary"]:
        lines += [
            "",
            f"Fold runs (EE target dragged at {FOLD_SPEED} m/s to {FOLD_DIRECTIONS} points {FOLD_RADIUS} m around "
            f"the first joint's axis, {FOLD_DROP} m below its origin, held {FOLD_HOLD:g} s; minimum self-pair "
            "distance over the measured pairs).",
            "",
            "| arm | controller | runs | inside a link | below eps1 - 5 mm | worst min self d | median min self d "
            "| peak qd rad/s | peak qdd rad/s^2 | max final EE error m |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in results["fold_summary"]:
            lines.append(
                f"| {r['arm']} | {r['controller']} | {r['runs']} | {r['inside_link']} | {r['below_eps1_margin']} "
                f"| {_m(r['worst_min_self_distance'])} | {_m(r['median_min_self_distance'])} | {r['peak_qd']:.3g} "
                f"| {r['peak_qdd']:.3g} | {_m(r['max_final_ee_error'])} |"
            )
    return "\n".join(lines) + "\n"


def _commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return out.stdout.strip()


def _order(r: dict[str, Any], arms: Sequence[str], controllers: Sequence[str]) -> tuple[Any, ...]:
    kind = (1, r["fold"]) if "fold" in r else (0, r["speed"], POINTS.index(r["point"]), r["direction"])
    return (arms.index(r["arm"]), controllers.index(r["controller"]), *kind)


def run(
    arms: Sequence[str] = ARMS,
    controllers: Sequence[str] = CONTROLLERS,
    speeds: Sequence[float] = SPEEDS,
    *,
    quick: bool = False,
    folds: bool = True,
    workers: int = 1,
    families: Sequence[str] = tuple(FAMILIES),
    fast_families: Sequence[str] | None = None,
    distances: int | None = None,
    fold_count: int | None = None,
) -> dict[str, Any]:
    """Every run, with a progress bar; the results (runs, folds, summaries, arms' pairs, wall time)."""
    from tqdm import tqdm

    todo = jobs(
        arms,
        controllers,
        speeds,
        quick=quick,
        folds=folds,
        families=families,
        fast_families=fast_families,
        distances=distances,
        fold_count=fold_count,
    )
    t0 = time.perf_counter()
    done: list[dict[str, Any]] = []
    with tqdm(total=len(todo), desc="avoidance", unit="run", disable=None, file=sys.stderr) as bar:
        if workers > 1:
            # each worker builds each arm once (its cache), and takes the next run as it finishes one
            with ProcessPoolExecutor(workers) as pool:
                for future in as_completed([pool.submit(_case, job) for job in todo]):
                    done.append(future.result())
                    bar.update(1)
        else:
            for job in todo:
                done.append(_case(job))
                bar.update(1)
    wall = time.perf_counter() - t0
    # the workers finish in any order: the table's order is the jobs'
    done.sort(key=lambda r: _order(r, arms, controllers))
    cases = [r for r in done if "point" in r]
    fold_runs = [r for r in done if "fold" in r]
    arms_info = {}
    for name in arms:
        arm = arm_bench(name)
        arms_info[name] = {
            "points": {k: [round(float(x), 4) for x in v] for k, v in arm.points.items()},
            "shapes": [s.name for s in arm.ruler.shapes],
            "immovable_shapes": [arm.ruler.shapes[i].name for i in arm.immovable],
            "self_pairs": len(arm.self_pairs),
            "self_pairs_excluded_below_eps1_at_rest": arm.self_pairs_excluded,
        }
    eps1 = min(r["eps1"] for r in done) if done else 0.05
    return {
        "machine": report.machine(),
        "commit": _commit(),
        "quick": quick,
        "direction_families": list(families),
        "fast_direction_families": list(families if fast_families is None else fast_families),
        "workers": workers,
        "wall_s": wall,
        "eps1": eps1,
        "distances": distances,
        "arms": arms_info,
        "summary": summarise(cases),
        "fold_summary": summarise_folds(fold_runs),
        "runs": cases,
        "folds": fold_runs,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.avoidance", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="6 directions at the elbow and the EE, 2 folds")
    parser.add_argument("--json", type=Path, metavar="OUT", help="write every run and the summaries as JSON")
    parser.add_argument("--markdown", type=Path, metavar="OUT", help="write the summary tables as markdown")
    parser.add_argument("--speeds", type=float, nargs="+", default=list(SPEEDS), help="sphere speeds, m/s")
    parser.add_argument("--arms", nargs="+", choices=ARMS, default=list(ARMS), help="arm scenarios")
    parser.add_argument("--controllers", nargs="+", choices=CONTROLLERS, default=list(CONTROLLERS))
    parser.add_argument("--no-folds", action="store_true", help="leave out the fold runs")
    parser.add_argument(
        "--folds",
        type=int,
        choices=range(FOLD_DIRECTIONS + 1),
        metavar="N",
        help=f"the first N of the {FOLD_DIRECTIONS} fold directions (default: all, {QUICK_FOLDS} with --quick)",
    )
    parser.add_argument("--jobs", type=int, default=1, help="worker processes")
    parser.add_argument(
        "--distances", type=int, metavar="K", help="the nearest pairs each controller acts on (default: the scenario's)"
    )
    parser.add_argument(
        "--directions", nargs="+", choices=FAMILIES, default=list(FAMILIES), help="cube direction families"
    )
    parser.add_argument(
        "--fast-directions", nargs="+", choices=FAMILIES, help="the families above the slowest speed (default: all)"
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)
    results = run(
        args.arms,
        args.controllers,
        args.speeds,
        quick=args.quick,
        folds=not args.no_folds,
        workers=max(1, args.jobs),
        families=args.directions,
        fast_families=args.fast_directions,
        distances=args.distances,
        fold_count=args.folds,
    )
    table = markdown(results)
    print(table)
    log.info(
        "avoidance done in %.0f s (%d sphere runs, %d folds)",
        results["wall_s"],
        len(results["runs"]),
        len(results["folds"]),
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1) + "\n")
        log.info("runs written to %s", args.json)
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(table)
        log.info("table written to %s", args.markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
