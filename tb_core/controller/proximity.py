"""The sense phase's distances: the critical body point, its distance and repulsion direction, and the EE's.

Two ways to measure them, one result:
- `WitnessProximity` (`witness.py`): python-fcl / closed-form distances between the links' collision capsules
  and the obstacles; the witness point on the nearest link is the control point (the one the relaxed avoidance
  task moves);
- `PointProximity`: fixed control points against sphere obstacles in numpy (the TPM paper's eight points), with
  the nearest obstacle's direction or the mean of the TPM paper's eqs. 25-26.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from tb_core.config import AvoidanceEntry
from tb_core.obstacles import Obstacles
from tb_core.repulsion import mean_direction
from tb_core.robot import RobotModel


class Proximity(NamedTuple):
    """Distances of one step. The critical point is that of the body nearest to any obstacle (TPM paper, eq. 22)."""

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


NO_OBSTACLE = Proximity(-1, math.inf, -1, None, None, None, None, math.inf, None, None)


class PointProximity:
    """Fixed control points and the EE point against sphere obstacles (centre distance minus radius)."""

    def __init__(self, robot: RobotModel, entry: AvoidanceEntry, ee_frame_id: int) -> None:
        assert not isinstance(entry.control_points, str)
        # control points grouped by frame (in order), so that each frame's points are placed at once
        self.groups: list[tuple[int, np.ndarray]] = []
        for cp in entry.control_points:
            fid = robot.frame_id(cp.frame)
            offset = np.array(cp.offset, dtype=float)
            if self.groups and self.groups[-1][0] == fid:
                self.groups[-1] = (fid, np.vstack((self.groups[-1][1], offset)))
            else:
                self.groups.append((fid, offset[None, :]))
        self.index = [(fid, offset) for fid, offsets in self.groups for offset in offsets]
        self.ee_frame_id = ee_frame_id
        self.rule = entry.direction_rule

    def measure(self, robot: RobotModel, obstacles: Obstacles, eps2: float, eps_ee: float,
                always_normal: bool) -> Proximity:  # fmt: skip
        # the control points and the EE (last row), placed in one call
        placed = [robot.frame(fid) for fid, _ in self.groups]
        points = np.concatenate([*(fk.position + offsets @ fk.rotation.T
                                   for fk, (_, offsets) in zip(placed, self.groups, strict=True)),
                                 robot.frame(self.ee_frame_id).position[None, :]])  # fmt: skip
        C = points[:-1]
        O, radii = obstacles.centres, obstacles.radii
        if not len(O):
            return NO_OBSTACLE._replace(control_points=C)
        # every point against every obstacle at once
        centre = np.linalg.norm(points[:, None, :] - O, axis=2)
        D_all = centre - radii
        D, d_ee_all = D_all[:-1], D_all[-1]
        d_cp = D.min(axis=1)
        crit = int(np.argmin(d_cp))  # lowest index on a tie
        d_minimal = float(d_cp[crit])
        nearest = int(np.argmin(D[crit]))
        normal = None
        if d_minimal < eps2 or always_normal:
            normal = self._direction(C[crit], D[crit], centre[crit], O, nearest, eps2)
        d_min_ee = float(d_ee_all.min())
        n_ee = None
        if d_min_ee < eps_ee:
            n_ee = self._direction(points[-1], d_ee_all, centre[-1], O, int(np.argmin(d_ee_all)), eps_ee)
        fid, offset = self.index[crit]
        return Proximity(crit, d_minimal, fid, offset, normal, C[crit], O[nearest], d_min_ee, n_ee, C)

    def _direction(self, point: np.ndarray, distances: np.ndarray, centre: np.ndarray, O: np.ndarray,
                   nearest: int, surveillance: float) -> np.ndarray:  # fmt: skip
        """Unit direction away from the nearest obstacle's centre, or the mean of eqs. 25-26."""
        if self.rule == "nearest":
            return (point - O[nearest]) / centre[nearest]
        return mean_direction(distances, (point - O) / centre[:, None], surveillance)


def make_proximity(robot: RobotModel, entry: AvoidanceEntry, ee_frame_id: int) -> Any:
    """The distance measure an avoidance entry asks for (a `PointProximity` or a `WitnessProximity`)."""
    if entry.control_points == "witness":
        # python-fcl and trimesh load only for witness points: fixed points need numpy alone
        from tb_core.controller.witness import WitnessProximity

        return WitnessProximity(robot, ee_frame_id)
    return PointProximity(robot, entry, ee_frame_id)
