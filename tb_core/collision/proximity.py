"""The sense phase's distances: the critical body point, its distance and repulsion direction, and the EE's.

Two ways to measure them, one result:
- `WitnessProximity` (`capsule_proximity.py`): python-fcl / closed-form distances between the links' collision capsules
  and the obstacles; the witness point on the nearest link is the control point (the one the relaxed avoidance
  task moves);
- `PointProximity`: fixed control points against sphere obstacles in numpy (the TPM paper's eight points), with
  the nearest obstacle's direction or the mean of the TPM paper's eqs. 25-26.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from tb_core.collision.obstacles import Obstacles
from tb_core.collision.repulsion import mean_direction
from tb_core.robot.model import RobotModel
from tb_core.scenario.schema import AvoidanceEntry

PAIR_KEY_BASE = 1 << 16  # a (body, obstacle) pair's key: body * PAIR_KEY_BASE + obstacle; a self pair's -1 - index


class Pair(NamedTuple):
    """One measured pair (a link against an obstacle or another link) the avoidance may act on: its distance, the
    distance the controller compares with its thresholds (`acted`, the distance itself but for a self pair near at
    rest, see `shape_proximity.rest_thresholds`) and d acted / d distance (`scale`, which its row is scaled by), its
    control point (frame and offset), its repulsion direction, witness points, obstacle (-1 for a link pair) and a
    key that names the pair from one step to the next (a set-based task's frozen state follows it)."""

    distance: float
    acted: float
    scale: float
    frame_id: int
    offset_local: np.ndarray
    normal: np.ndarray
    witness: np.ndarray
    witness_other: np.ndarray
    obstacle: int
    key: int


class Proximity(NamedTuple):
    """Distances of one step. The critical point is that of the body nearest to any obstacle (TPM paper, eq. 22);
    `pairs` are the pairs the avoidance acts on, the critical first (witness points; empty for fixed points)."""

    critical: int  # index of the critical body, -1 without obstacles
    d_minimal: float  # its distance (inf without obstacles)
    frame_id: int  # the critical point, fixed in this frame at this local offset
    offset_local: np.ndarray | None
    normal: np.ndarray | None  # unit repulsion direction at the critical point (None when not needed)
    witness: np.ndarray | None  # the critical point and its nearest obstacle point, in the world
    witness_obstacle: np.ndarray | None
    d_min_ee: float  # the EE point's distance (TPM paper, eq. 31)
    n_ee: np.ndarray | None  # its repulsion direction, only while d_min_ee < eps_ee
    control_points: np.ndarray | None  # every fixed control point (world), for viewers
    obstacle: int = -1  # the critical pair's obstacle (its index in the scene's), -1 for a link pair or none
    pairs: tuple[Pair, ...] = ()


NO_OBSTACLE = Proximity(-1, math.inf, -1, None, None, None, None, math.inf, None, None)


class PointProximity:
    """Fixed control points and the EE point against sphere obstacles (centre distance minus radius)."""

    def __init__(self, robot: RobotModel, entry: AvoidanceEntry, ee_frame_id: int) -> None:
        assert not isinstance(entry.control_points, str)
        # the control points, then the EE point (last row), each a frame and an offset in it
        self.frame_ids = np.array(
            [*(robot.frame_id(cp.frame) for cp in entry.control_points), ee_frame_id], dtype=np.int64
        )
        self.offsets = np.array([*(cp.offset for cp in entry.control_points), (0.0, 0.0, 0.0)], dtype=float)
        self.mean_rule = entry.direction_rule == "mean"

    def measure(
        self,
        robot: RobotModel,
        obstacles: Obstacles,
        eps2: float,
        eps_ee: float,
        always_normal: bool,
        count: int = 1,
        eps1: float | None = None,
    ) -> Proximity:
        """The critical point (fixed points measure one: `count` is refused above 1 by the schema, and they have no
        self pairs for `eps1` to give thresholds of their own)."""
        O, radii = obstacles.centres, obstacles.radii
        points, crit, d_minimal, nearest, normal, d_min_ee, n_ee = point_proximity(
            robot.placements, self.frame_ids, self.offsets, O, radii, eps2, eps_ee, always_normal, self.mean_rule
        )
        C = points[:-1]
        if crit < 0:
            return NO_OBSTACLE._replace(control_points=C)
        return Proximity(
            crit,
            d_minimal,
            int(self.frame_ids[crit]),
            self.offsets[crit],
            normal if normal.shape[0] else None,
            C[crit],
            O[nearest],
            d_min_ee,
            n_ee if n_ee.shape[0] else None,
            C,
            int(nearest),
        )


@njit(cache=True)
def point_proximity(
    placements: np.ndarray,
    frame_ids: np.ndarray,
    offsets: np.ndarray,
    O: np.ndarray,
    radii: np.ndarray,
    eps2: float,
    eps_ee: float,
    always_normal: bool,
    mean_rule: bool,
) -> tuple[np.ndarray, int, float, int, np.ndarray, float, np.ndarray]:
    """The points placed in the world (the EE last), the critical one (TPM paper, eq. 22; -1 without obstacles)
    with its distance, nearest obstacle and repulsion direction (empty unless below eps2 or asked for), and the
    EE's distance (eq. 31) with its direction (empty unless below eps_ee)."""
    k1, h = frame_ids.shape[0], O.shape[0]
    points = np.empty((k1, 3))
    for i in range(k1):
        row, off = placements[frame_ids[i]], offsets[i]
        for r in range(3):  # p + R off, R stored column-major
            points[i, r] = row[9 + r] + (row[r] * off[0] + row[3 + r] * off[1] + row[6 + r] * off[2])
    if h == 0:
        return points, -1, math.inf, -1, np.zeros(0), math.inf, np.zeros(0)
    # every point against every obstacle: centre distance, then surface distance
    centre = np.empty((k1, h))
    for i in range(k1):
        for j in range(h):
            dx, dy, dz = points[i, 0] - O[j, 0], points[i, 1] - O[j, 1], points[i, 2] - O[j, 2]
            centre[i, j] = math.sqrt(dx * dx + dy * dy + dz * dz)
    D = centre - radii
    crit, d_minimal = 0, math.inf
    for i in range(k1 - 1):  # lowest index on a tie
        d = D[i].min()
        if d < d_minimal:
            crit, d_minimal = i, d
    nearest = int(np.argmin(D[crit]))
    normal = np.zeros(0)
    if d_minimal < eps2 or always_normal:
        normal = _direction(points[crit], D[crit], centre[crit], O, nearest, eps2, mean_rule)
    d_min_ee = D[k1 - 1].min()
    n_ee = np.zeros(0)
    if d_min_ee < eps_ee:
        n_ee = _direction(points[k1 - 1], D[k1 - 1], centre[k1 - 1], O, int(np.argmin(D[k1 - 1])), eps_ee, mean_rule)
    return points, crit, d_minimal, nearest, normal, d_min_ee, n_ee


@njit(cache=True)
def _direction(
    point: np.ndarray,
    distances: np.ndarray,
    centre: np.ndarray,
    O: np.ndarray,
    nearest: int,
    surveillance: float,
    mean_rule: bool,
) -> np.ndarray:
    """Unit direction away from the nearest obstacle's centre, or the mean of eqs. 25-26."""
    if not mean_rule:
        return (point - O[nearest]) / centre[nearest]
    directions = np.empty((O.shape[0], 3))
    for j in range(O.shape[0]):
        directions[j] = (point - O[j]) / centre[j]
    return mean_direction(distances, directions, surveillance)
