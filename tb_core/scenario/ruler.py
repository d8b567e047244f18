"""The ruler: one signed distance from an obstacle sphere to EVERY collision shape of an arm (the fixed base's
included), on a pinocchio data of its own, independent of any controller's proximity (which measures only the
moving links and acts on the one nearest pair).

python-fcl (`tb_core.collision.link_shapes.distance`, signed: a penetration is minus its depth) for the URDF arms'
collision geometry as convex hulls and primitives (`collision_shapes`); the LWR's collision cylinders as capsules
(`capsules_from_urdf`) in closed form. Each shape has a bounding sphere, so that a query can skip the shapes that
cannot beat a distance already found. `bench/avoidance.py` measures its runs with it, and a scenario with
`"ruler": true` records it as the trace column `d_ruler` (`tb_core.scenario.simulation`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import fcl
import numpy as np
import pinocchio as pin

from tb_core.collision.link_shapes import distance
from tb_core.robot.model import placements_view

SPHERE_RADIUS = 0.03  # m: the default obstacle sphere (the arm-teleop scenarios' and the bench's)


@dataclass
class _Shape:
    """A collision shape fixed in a frame, with its own fcl object and a bounding sphere (both in the frame)."""

    name: str
    joint_id: int
    frame_id: int
    rotation: np.ndarray
    translation: np.ndarray
    body: fcl.CollisionObject
    centre: np.ndarray
    radius: float
    half_length: float = -1.0  # a capsule's (its axis the local z, radius `capsule_radius`); < 0: not a capsule
    capsule_radius: float = 0.0


class Ruler:
    """Signed distances over every collision shape of an arm (base included), on a pinocchio data of its own."""

    def __init__(self, robot: Any, ee_frame_id: int, sphere_radius: float = SPHERE_RADIUS) -> None:
        self.model = robot.model
        self.data = self.model.createData()
        self.shapes = _shapes(robot)
        self.centres_local = np.array([s.centre for s in self.shapes])
        self.radii = np.array([s.radius for s in self.shapes])
        self.sphere_radius = sphere_radius
        self.sphere = fcl.CollisionObject(fcl.Sphere(sphere_radius), fcl.Transform())
        self._spheres = {sphere_radius: self.sphere}  # one fcl sphere per obstacle radius asked for
        self.result = fcl.DistanceResult()
        self.ee_frame_id = ee_frame_id
        self.velocity_limit = np.array(self.model.velocityLimit, dtype=float)
        # every frame's placement as rows (rotation column-major, then translation), a live view of the data
        self.placements = placements_view(self.model, self.data)
        self.frame_ids = np.array([s.frame_id for s in self.shapes], dtype=np.int64)
        self.rotations = np.array([s.rotation for s in self.shapes]).reshape(-1, 3, 3)
        self.translations = np.array([s.translation for s in self.shapes]).reshape(-1, 3)
        self._placed: list[bool] = []
        self.world_rotations = np.zeros((0, 3, 3))
        self.world_translations = self.bounds_centres = np.zeros((0, 3))

    def place(self, q: np.ndarray) -> None:
        """The arm at q: every shape's world pose and bounding-sphere centre (fcl poses set on demand)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        P = self.placements[self.frame_ids]
        R_f = P[:, :9].reshape(-1, 3, 3).transpose(0, 2, 1)  # rows store rotations column-major
        self.world_rotations = R_f @ self.rotations
        self.world_translations = (R_f @ self.translations[:, :, None])[:, :, 0] + P[:, 9:12]
        self.bounds_centres = (R_f @ self.centres_local[:, :, None])[:, :, 0] + P[:, 9:12]
        self._placed = [False] * len(self.shapes)

    def _body(self, i: int) -> fcl.CollisionObject:
        if not self._placed[i]:
            self.shapes[i].body.setTransform(fcl.Transform(self.world_rotations[i], self.world_translations[i]))
            self._placed[i] = True
        return self.shapes[i].body

    def ee(self) -> np.ndarray:
        return np.array(self.data.oMf[self.ee_frame_id].translation)

    def to_sphere(
        self,
        centre: np.ndarray,
        below: float = math.inf,
        only: Sequence[int] | None = None,
        radius: float | None = None,
    ) -> tuple[float, int, np.ndarray, np.ndarray] | None:
        """(d, shape, link point, sphere point) of the nearest shape to the sphere at `centre` (of `radius`, default
        the ruler's sphere_radius), among the shapes whose bounding-sphere bound is below `below` (None when none
        is): at the last `place`."""
        r = self.sphere_radius if radius is None else radius
        sphere = self._spheres.get(r)
        if sphere is None:
            sphere = self._spheres[r] = fcl.CollisionObject(fcl.Sphere(r), fcl.Transform())
        self.sphere = sphere
        index = range(len(self.shapes)) if only is None else only
        self.sphere.setTranslation(centre)
        all_bounds = np.linalg.norm(self.bounds_centres - centre, axis=1) - self.radii - r
        bounds = {i: float(all_bounds[i]) for i in index}
        best: tuple[float, int, np.ndarray, np.ndarray] | None = None
        for i in sorted(bounds, key=bounds.__getitem__):
            limit = below if best is None else min(below, best[0])
            if bounds[i] >= limit:
                break
            d, p_link, p_sphere = self._to_sphere(i, centre, r)
            if best is None or d < best[0]:
                best = (d, i, p_link, p_sphere)
        return best

    def nearest(self, centres: np.ndarray, radii: np.ndarray) -> float:
        """The smallest signed distance from any of the spheres (centres, radii) to any shape at the last
        `place`; NaN without a sphere."""
        best = math.inf
        for centre, radius in zip(centres, radii, strict=True):
            found = self.to_sphere(centre, below=best, radius=float(radius))
            if found is not None:
                best = min(best, found[0])
        return best if len(radii) else math.nan

    def _segment(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        half = self.shapes[i].half_length * self.world_rotations[i][:, 2]
        t = self.world_translations[i]
        return t - half, t + half

    def _to_sphere(self, i: int, centre: np.ndarray, r: float) -> tuple[float, np.ndarray, np.ndarray]:
        """Shape i against the sphere (placed at `centre`, of radius r): (signed distance, link point, sphere
        point)."""
        s = self.shapes[i]
        if s.half_length < 0.0:
            d = distance(self._body(i), self.sphere, self.result)
            p_link, p_sphere = self.result.nearest_points
            return d, np.array(p_link), np.array(p_sphere)
        # a capsule in closed form: its axis's nearest point, then the radii along the axis-to-centre line (which
        # keeps its direction inside the capsule too, where fcl's signed request would need EPA)
        a, b = self._segment(i)
        on_axis = a + _clamped(centre - a, b - a) * (b - a)
        n = unit(centre - on_axis)
        gap = float(np.linalg.norm(centre - on_axis))
        return gap - s.capsule_radius - r, on_axis + s.capsule_radius * n, centre - r * n

    def pair(self, a: int, b: int) -> float:
        """The signed distance of shapes a and b (capsules in closed form: fcl's signed capsule pair can hang)."""
        sa, sb = self.shapes[a], self.shapes[b]
        if sa.half_length < 0.0 or sb.half_length < 0.0:
            return distance(self._body(a), self._body(b), self.result)
        return _segment_gap(*self._segment(a), *self._segment(b)) - sa.capsule_radius - sb.capsule_radius

    def between(self, pairs: Sequence[tuple[int, int]], below: float = math.inf) -> tuple[float, int] | None:
        """(d, pair index) of the nearest of `pairs` (shape indices) whose bound is below `below`."""
        c, r = self.bounds_centres, self.radii
        a, b = np.array(pairs, dtype=np.int64).reshape(-1, 2).T
        bounds = (np.linalg.norm(c[a] - c[b], axis=1) - r[a] - r[b]).tolist()
        best: tuple[float, int] | None = None
        for m in np.argsort(bounds).tolist():
            limit = below if best is None else min(below, best[0])
            if bounds[m] >= limit:
                break
            a, b = pairs[m]
            d = self.pair(a, b)
            if best is None or d < best[0]:
                best = (d, m)
        return best

    def immovable(self) -> list[int]:
        """The shapes that cannot move away from an obstacle: on the fixed base, or on the first joint's body (it
        only turns about its own axis, which runs through it on these arms)."""
        parents = self.model.parents
        return [i for i, s in enumerate(self.shapes) if s.joint_id == 0 or parents[s.joint_id] == 0]

    def escape(
        self, q: np.ndarray, found: tuple[float, int, np.ndarray, np.ndarray], centre: np.ndarray, velocity: np.ndarray
    ) -> tuple[float, float]:
        """(n^T v_o, v_esc) of a `to_sphere` result `found` at q, for a sphere at `centre` moving at `velocity`: its
        speed toward the link along the witness normal n, and the fastest the link point can move away along n."""
        _, shape, p_link, p_sphere = found
        gap = p_link - p_sphere
        normal = gap / np.linalg.norm(gap) if np.linalg.norm(gap) > 1e-9 else unit(p_link - centre)
        return float(normal @ velocity), self.escape_speed(q, shape, p_link, normal)

    def escape_speed(self, q: np.ndarray, shape: int, point: np.ndarray, normal: np.ndarray) -> float:
        """v_esc = sum_i |J_n,i| qd_max,i of the link point `point` of `shape` along the unit `normal`."""
        joint = self.shapes[shape].joint_id
        if joint == 0:
            return 0.0
        pin.computeJointJacobians(self.model, self.data, q)
        J = pin.getJointJacobian(self.model, self.data, joint, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        lever = point - self.data.oMi[joint].translation
        # a point's velocity is the joint origin's plus omega x lever: J_p = J_v - [lever]x J_w
        J_p = J[:3] - pin.skew(lever) @ J[3:]
        return float(np.abs(normal @ J_p) @ self.velocity_limit)


def _shapes(robot: Any) -> list[_Shape]:
    """The arm's collision shapes as the library loads them, each with an fcl object of the ruler's own."""
    frames = robot.model.frames
    shapes = []
    if robot.source is not None:  # a URDF arm: primitives and convex hulls
        from tb_core.collision.link_shapes import collision_shapes

        for s in collision_shapes(robot.source, robot):
            shapes.append(
                _Shape(
                    s.name, s.joint_id, s.frame_id, s.rotation, s.translation, s.fcl_object, s.centre_local, s.radius
                )
            )
        return shapes
    from tb_core.collision.capsules import capsules_from_urdf  # the LWR: its collision cylinders as capsules

    for c in capsules_from_urdf(robot):
        body = fcl.CollisionObject(fcl.Capsule(c.radius, c.length), fcl.Transform())
        joint = frames[c.frame_id].parentJoint
        placement = c.placement
        centre = placement.translation.copy()
        shapes.append(
            _Shape(
                c.name,
                joint,
                c.frame_id,
                placement.rotation.copy(),
                centre,
                body,
                centre,
                c.radius + 0.5 * c.length,
                0.5 * c.length,
                c.radius,
            )
        )
    return shapes


def _clamped(v: np.ndarray, axis: np.ndarray) -> float:
    """The parameter in [0, 1] of v's projection on a segment `axis` (0 for a degenerate one)."""
    n2 = float(axis @ axis)
    return 0.0 if n2 < 1e-18 else min(1.0, max(0.0, float(v @ axis) / n2))


def _segment_gap(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """The distance between segments p0p1 and q0q1: minimise |p(s) - q(t)| over the unit square, the interior
    stationary point first, then each edge of the square (one parameter at 0 or 1, the other clamped)."""
    u, v, w = p1 - p0, q1 - q0, p0 - q0
    a, b, c, d, e = float(u @ u), float(u @ v), float(v @ v), float(u @ w), float(v @ w)
    candidates = []
    den = a * c - b * b
    if den > 1e-12 * max(a * c, 1e-18):  # not parallel: the lines' nearest points, if both lie on the segments
        s, t = (b * e - c * d) / den, (a * e - b * d) / den
        if 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0:
            candidates.append((s, t))
    for t in (0.0, 1.0):  # q at an end: p's nearest parameter to it
        candidates.append((_clamped(q0 + t * v - p0, u), t))
    for s in (0.0, 1.0):
        candidates.append((s, _clamped(p0 + s * u - q0, v)))
    return min(float(np.linalg.norm(p0 + s * u - q0 - t * v)) for s, t in candidates)


def unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else np.array([0.0, 0.0, 1.0])
