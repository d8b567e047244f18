"""Witness points on a URDF arm's collision shapes (python-fcl primitives and convex hulls) against the sphere
obstacles: the point on the nearest link is the control point the avoidance task moves (TPM paper, eqs. 22, 29).

Only the minimum over every (shape, obstacle) pair is needed (eq. 22), so the pairs are visited by their bounding-
sphere lower bound, nearest first, and fcl computes a distance only while a pair's bound is below the best distance
found: a few fcl calls a step (about four for the Panda among three spheres) instead of one per pair (48). The EE
point's distance (eq. 31) is closed form.
"""

from __future__ import annotations

import math
import sys

import fcl
import numpy as np

from tb_core.collision_model import LinkShape
from tb_core.controller.proximity import NO_OBSTACLE, Proximity
from tb_core.obstacles import Obstacles
from tb_core.robot import RobotModel

_EPS = 1e-12
_Z = np.array([0.0, 0.0, 1.0])


class ShapeProximity:
    """The moving links' collision shapes and the EE point against the scene's sphere obstacles."""

    def __init__(self, shapes: list[LinkShape], ee_frame_id: int) -> None:
        self.shapes = [s for s in shapes if s.moving]  # the base cannot move away from anything
        self.ee_frame_id = ee_frame_id
        self.frame_ids = np.array([s.frame_id for s in self.shapes], dtype=np.int64)
        self.centres_local = np.array([s.centre_local for s in self.shapes]).reshape(-1, 3)
        self.radii = np.array([s.radius for s in self.shapes])
        self._spheres: dict[int, tuple[fcl.CollisionObject, float]] = {}
        self._unsigned = fcl.DistanceRequest(enable_nearest_points=True)
        self._signed = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)
        self._result = fcl.DistanceResult()
        self.fcl_calls = 0  # since construction: what the bound saves is read here (tests, bench)

    def _sphere(self, j: int, centre: np.ndarray, radius: float) -> fcl.CollisionObject:
        """Obstacle j's fcl sphere, kept between steps (rebuilt when its radius changes), moved to `centre`."""
        held = self._spheres.get(j)
        if held is None or held[1] != radius:
            held = self._spheres[j] = (fcl.CollisionObject(fcl.Sphere(radius), fcl.Transform()), radius)
        held[0].setTranslation(centre)
        return held[0]

    def pair(self, i: int, centre: np.ndarray, radius: float, j: int = 0) -> tuple[float, np.ndarray, np.ndarray]:
        """fcl's distance of shape i (placed) to a sphere and the witness points (shape's, sphere's); a penetration
        is minus its depth."""
        body, sphere = self.shapes[i].fcl_object, self._sphere(j, centre, radius)
        self.fcl_calls += 1
        self._result.min_distance = sys.float_info.max  # fcl keeps the smaller of the old and the new distance
        d = fcl.distance(body, sphere, self._unsigned, self._result)
        if d < 0.0:  # penetration: only the signed request has a depth
            self._result.min_distance = sys.float_info.max
            d = fcl.distance(body, sphere, self._signed, self._result)
        p_body, p_sphere = self._result.nearest_points
        return d, np.array(p_body), np.array(p_sphere)

    def measure(self, robot: RobotModel, obstacles: Obstacles, eps2: float, eps_ee: float,
                always_normal: bool) -> Proximity:  # fmt: skip
        O, R_o = obstacles.centres, obstacles.radii
        if len(O) == 0 or not self.shapes:
            return NO_OBSTACLE
        P = robot.placements[self.frame_ids]
        rot = P[:, :9].reshape(-1, 3, 3).transpose(0, 2, 1)  # rows store rotations column-major
        centres = np.einsum("kij,kj->ki", rot, self.centres_local) + P[:, 9:12]
        gaps = np.linalg.norm(centres[:, None, :] - O[None], axis=2)
        bounds = gaps - self.radii[:, None] - R_o[None]
        order = np.argsort(bounds, axis=None)
        best, best_pair, points = math.inf, (-1, -1), (np.zeros(3), np.zeros(3))
        placed: set[int] = set()
        for flat in order:
            i, j = divmod(int(flat), len(O))
            if bounds[i, j] >= best:
                break
            if i not in placed:
                self.shapes[i].place(robot.placements[self.shapes[i].frame_id])
                placed.add(i)
            d, p_body, p_sphere = self.pair(i, O[j], float(R_o[j]), j)
            if d < best:
                best, best_pair, points = d, (i, j), (p_body, p_sphere)
        crit, j = best_pair
        witness, witness_obstacle = points
        shape = self.shapes[crit]
        normal = _unit(witness - O[j], centres[crit] - O[j])  # away from the obstacle's centre
        row = robot.placements[shape.frame_id]
        R_f = row[:9].reshape(3, 3).T
        offset = R_f.T @ (witness - row[9:12])
        # the EE point against every obstacle (eq. 31)
        ee = robot.placements[self.ee_frame_id][9:12]
        ee_centre = np.linalg.norm(O - ee, axis=1)
        d_ee_all = ee_centre - R_o
        k = int(np.argmin(d_ee_all))
        d_min_ee = float(d_ee_all[k])
        n_ee = _unit(ee - O[k], _Z) if d_min_ee < eps_ee else None
        return Proximity(crit, float(best), shape.frame_id, offset, normal, witness, witness_obstacle, d_min_ee, n_ee,
                         None)  # fmt: skip


def _unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n > _EPS:
        return v / n
    m = float(np.linalg.norm(fallback))
    return fallback / m if m > _EPS else _Z.copy()
