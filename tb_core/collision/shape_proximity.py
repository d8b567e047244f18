"""Witness points on a URDF arm's collision shapes (python-fcl primitives and convex hulls) against the sphere
obstacles and against each other: the point on the nearest link is the control point the avoidance task moves (TPM
paper, eqs. 22, 29).

Only the minimum over every pair is needed (eq. 22), so the pairs are visited by their bounding-sphere lower bound,
nearest first, and fcl computes a distance only while a pair's bound is below the best distance found: a few fcl calls
a step (about four for the Panda among three spheres) instead of one per pair (48). The link-link pairs
(`tb_core.collision.self_collision`) share that minimum with the obstacles: a self pair's control point is the witness
on the body nearer the tool, on its frame relative to the other body (`tb_core.robot.relative_frames`), whose relaxed
avoidance row n^T J is the self distance's Jacobian, so eq. 29 and the set-based distance task hold it as any obstacle
distance. The EE point's distance (eq. 31) is closed form.
"""

from __future__ import annotations

import bisect
import math

import fcl
import numpy as np

from tb_core.collision.link_shapes import LinkShape, distance
from tb_core.collision.obstacles import Obstacles
from tb_core.collision.proximity import NO_OBSTACLE, PAIR_KEY_BASE, Pair, Proximity
from tb_core.collision.self_collision import self_collision_pairs
from tb_core.robot.model import RobotModel

_EPS = 1e-12
# a self pair within eps2 at the reference posture enters the avoidance once this much closer than there
REST_FRACTION = 0.9
_Z = np.array([0.0, 0.0, 1.0])


class _SelfPairs:
    """The measured link-link pairs of an arm: shape indices (the deeper body's first) and the control point's frame."""

    def __init__(self, shapes: list[LinkShape], robot: RobotModel) -> None:
        index = {s.name: i for i, s in enumerate(shapes)}
        chosen = self_collision_pairs(robot.source)
        pairs = chosen.pairs
        self.a = np.array([index[a] for a, _ in pairs], dtype=np.int64)
        self.b = np.array([index[b] for _, b in pairs], dtype=np.int64)
        self.a_list, self.b_list = self.a.tolist(), self.b.tolist()
        self.at_rest = np.array(chosen.reference_distances)  # each pair's distance at the reference posture
        self._thresholds: tuple[float, float, np.ndarray, np.ndarray] | None = None  # the last (eps1, eps2)'s
        # against the fixed base a link's own frame is relative to it; else the frame relative to the other body
        self.frame_ids = [
            shapes[a].frame_id
            if shapes[b].joint_id == 0
            else robot.relative_frame(shapes[a].joint_id, shapes[b].joint_id)  # type: ignore[attr-defined]
            for a, b in zip(self.a, self.b, strict=True)
        ]

    def thresholds(self, eps1: float, eps2: float) -> tuple[np.ndarray, np.ndarray]:
        """`rest_thresholds` of these pairs, computed again only when eps1 or eps2 changed (a live edit)."""
        held = self._thresholds
        if held is None or held[0] != eps1 or held[1] != eps2:
            held = self._thresholds = (eps1, eps2, *rest_thresholds(self.at_rest, eps1, eps2))
        return held[2], held[3]


class ShapeProximity:
    """The moving links' collision shapes and the EE point against the scene's sphere obstacles, and the links'
    shapes against each other (unless `self_collision` is off)."""

    def __init__(self, shapes: list[LinkShape], ee_frame_id: int, *, self_collision: bool = True) -> None:
        self.all_shapes = shapes
        # against obstacles only the moving links' shapes: the base cannot move away from anything
        self.moving = np.array([i for i, s in enumerate(shapes) if s.moving], dtype=np.int64)
        self.shapes = [shapes[i] for i in self.moving]
        self._moving_list = self.moving.tolist()
        self._moving_index = {i: k for k, i in enumerate(self._moving_list)}  # shape index -> index in self.shapes
        self.ee_frame_id = ee_frame_id
        self.frame_ids = np.array([s.frame_id for s in shapes], dtype=np.int64)
        self.centres_local = np.array([s.centre_local for s in shapes]).reshape(-1, 3)
        self.radii = np.array([s.radius for s in shapes])
        self.rotations = np.array([s.rotation for s in shapes]).reshape(-1, 3, 3)
        self.translations = np.array([s.translation for s in shapes]).reshape(-1, 3)
        self._R, self._t = np.empty((0, 3, 3)), np.empty((0, 3))  # the shapes' world poses at the last measure
        self._centres, self._R_last = np.empty((0, 3)), np.empty((0, 3, 3))  # at the last measure, for _motion
        self._known = self._slack = np.empty(0)  # per self pair: fcl's last distance, and the motion since
        self._last_pair = -1  # the self pair nearest when one last was (index in the pairs; -1: none yet)
        self.self_collision = self_collision
        self._pairs: _SelfPairs | None = None  # bound at the first measure: the pairs' frames need the robot
        self._spheres: dict[int, tuple[fcl.CollisionObject, float]] = {}
        self._result = fcl.DistanceResult()
        self.fcl_calls = 0  # since construction: what the bound saves is read here (tests, bench)

    def _sphere(self, j: int, centre: np.ndarray, radius: float) -> fcl.CollisionObject:
        """Obstacle j's fcl sphere, kept between steps (rebuilt when its radius changes), moved to `centre`."""
        held = self._spheres.get(j)
        if held is None or held[1] != radius:
            held = self._spheres[j] = (fcl.CollisionObject(fcl.Sphere(radius), fcl.Transform()), radius)
        held[0].setTranslation(centre)
        return held[0]

    def _distance(self, body: fcl.CollisionObject, other: fcl.CollisionObject) -> tuple[float, np.ndarray, np.ndarray]:
        self.fcl_calls += 1
        d = distance(body, other, self._result)
        p_body, p_other = self._result.nearest_points
        return d, np.array(p_body), np.array(p_other)

    def pairs(self, robot: RobotModel) -> _SelfPairs | None:
        """The measured link-link pairs (None with self-collision off)."""
        if self.self_collision and self._pairs is None:
            self._pairs = _SelfPairs(self.all_shapes, robot)
            self._known, self._slack = np.full(len(self._pairs.a), -math.inf), np.zeros(len(self._pairs.a))
        return self._pairs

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
        """The nearest pair (TPM paper, eq. 22) and up to `count` - 1 more pairs below eps2, nearest first.

        With `eps1`, a self pair that sits within eps2 / REST_FRACTION at the reference posture has thresholds of its
        own (`rest_thresholds`): the controller acts on an affine map of its distance (`Pair.acted`, its row scaled
        by the map's slope). Pairs are ranked by the distance the controller acts on."""
        O, R_o = obstacles.centres, obstacles.radii
        pairs = self.pairs(robot)
        has_pairs = pairs is not None and len(pairs.a) > 0
        if (len(O) == 0 and not has_pairs) or not self.shapes:
            return NO_OBSTACLE
        P = robot.placements[self.frame_ids]
        rot = P[:, :9].reshape(-1, 3, 3).transpose(0, 2, 1)  # rows store rotations column-major
        centres = (rot @ self.centres_local[:, :, None])[:, :, 0] + P[:, 9:12]
        # every shape's world pose, handed to fcl only for the shapes a visited pair needs
        self._R = rot @ self.rotations
        self._t = (rot @ self.translations[:, :, None])[:, :, 0] + P[:, 9:12]
        best, placed = math.inf, [False] * len(self.all_shapes)
        # every pair fcl measured: (acted d, d, scale, shape k, witness, other witness, normal, frame, obstacle, key)
        found: list[tuple] = []
        # the `count` smallest acted d below eps2 so far: a pair whose bound is at or beyond both the nearest and
        # the count-th of them cannot be chosen, so fcl measures only pairs whose bound is below one of them
        extra = _Extra(count, eps2)
        if len(O):
            moving = self.moving
            bounds = np.linalg.norm(centres[moving, None, :] - O[None], axis=2) - self.radii[moving, None] - R_o[None]
            flat_bounds = bounds.ravel().tolist()  # python floats: the loop reads them one by one
            for flat in np.argsort(bounds, axis=None).tolist():
                if flat_bounds[flat] >= max(best, extra.cap):
                    break
                k, j = divmod(flat, len(O))
                i = self._moving_list[k]
                self._place(i, placed)
                sphere = self._sphere(j, O[j], float(R_o[j]))
                d, p_body, p_sphere = self._distance(self.all_shapes[i].fcl_object, sphere)
                normal = _unit(p_body - O[j], centres[i] - O[j])  # away from the obstacle's centre
                found.append((d, d, 1.0, k, p_body, p_sphere, normal, -1, j, i * PAIR_KEY_BASE + j))
                extra.add(d)
                best = min(best, d)
        if has_pairs:
            assert pairs is not None
            a, b = pairs.a, pairs.b
            # each pair's distance when fcl last computed it, less how far any point of either shape has moved
            # since (a distance between two sets moves no faster than their points): at 1 kHz a bound within a
            # millimetre of the distance, which leaves fcl the one or two pairs that can be nearest
            motion = self._motion(centres)
            self._slack += motion[a] + motion[b]
            raw = np.maximum(
                np.linalg.norm(centres[a] - centres[b], axis=1) - self.radii[a] - self.radii[b],
                self._known - self._slack,
            )
            if eps1 is None:
                scale, floor, bounds = np.ones(len(a)), np.zeros(len(a)), raw
            else:
                scale, floor = pairs.thresholds(eps1, eps2)
                bounds = acted_distances(raw, scale, floor, eps1)  # increasing in d: still a lower bound
            # last step's nearest pair first: it is likely still the nearest, and its distance prunes the rest
            last, pair_bounds, order = self._last_pair, bounds.tolist(), np.argsort(bounds).tolist()
            scales, floors = scale.tolist(), floor.tolist()
            if last >= 0:
                order.remove(last)
                order.insert(0, last)
            for m in order:
                if pair_bounds[m] >= max(best, extra.cap):
                    if m == last:
                        continue
                    break
                ia, ib = pairs.a_list[m], pairs.b_list[m]
                self._place(ia, placed)
                self._place(ib, placed)
                d, p_a, p_b = self._distance(self.all_shapes[ia].fcl_object, self.all_shapes[ib].fcl_object)
                self._known[m], self._slack[m] = d, 0.0
                # from the other link's witness (its shape's centre once they overlap)
                normal = (p_a - p_b) / d if d > 1e-9 else _unit(centres[ia] - centres[ib], _Z)
                c = scales[m]
                acted = d if c == 1.0 else eps1 + c * (d - floors[m])  # type: ignore[operator]
                found.append((acted, d, c, self._moving_index[ia], p_a, p_b, normal, pairs.frame_ids[m], -1, -1 - m))
                extra.add(acted)
                if acted < best:
                    best = acted
                    self._last_pair = m
        ee_distance, n_ee = _ee_distance(robot.placements[self.ee_frame_id][9:12], O, R_o, eps_ee)
        assert found  # the first pair visited has a finite bound
        # the nearest (the first measured on a tie), then the next nearest below eps2; these ranked to the nanometre,
        # then by key, so that twin pairs (the Panda's two fingers against link5) come in one order whatever the
        # last bits of their distances
        nearest = min(found, key=lambda f: f[0])
        others = sorted((f for f in found if f is not nearest and f[0] < eps2), key=lambda f: (round(f[0], 9), f[9]))
        chosen = [nearest, *others][:count]
        measured = tuple(self._pair(robot, f) for f in chosen)
        first, k = measured[0], chosen[0][3]
        return Proximity(
            k,
            first.distance,
            first.frame_id,
            first.offset_local,
            first.normal,
            first.witness,
            first.witness_other,
            ee_distance,
            n_ee,
            None,
            first.obstacle,
            measured,
        )

    def _pair(self, robot: RobotModel, f: tuple) -> Pair:
        acted, d, scale, k, witness, witness_other, normal, frame_id, obstacle, key = f
        frame_id = self.shapes[k].frame_id if frame_id < 0 else frame_id
        row = robot.placements[frame_id]
        offset = row[:9].reshape(3, 3) @ (witness - row[9:12])  # R^T (w - t): the column-major rotation read by rows
        return Pair(float(d), float(acted), scale, frame_id, offset, normal, witness, witness_other, obstacle, key)

    def _motion(self, centres: np.ndarray) -> np.ndarray:
        """Per shape, a bound on how far any of its points moved since the last measure: |dc| + ||dR||_F r."""
        if len(self._centres) != len(centres):
            self._centres, self._R_last = centres, self._R
            return np.zeros(len(centres))
        turn = np.sqrt(np.einsum("kij,kij->k", self._R - self._R_last, self._R - self._R_last))
        motion = np.linalg.norm(centres - self._centres, axis=1) + turn * self.radii
        self._centres, self._R_last = centres, self._R
        return motion

    def _place(self, i: int, placed: list[bool]) -> None:
        if not placed[i]:
            self.all_shapes[i].fcl_object.setTransform(fcl.Transform(self._R[i], self._t[i]))
            placed[i] = True


def rest_thresholds(at_rest: np.ndarray, eps1: float, eps2: float) -> tuple[np.ndarray, np.ndarray]:
    """Per self pair, the slope a and floor p of the distance the avoidance acts on, eps1 + a (d - p) (a = 1,
    p = eps1: the distance itself, for a pair beyond eps2 / REST_FRACTION at the reference posture).

    A pair within eps2 there would sit in the stack at rest: the TPM's relaxed avoidance (TPM paper, eq. 29) asking
    for a distance the EE task leaves no room for, and, for either controller, taking one of the `distances` slots
    from a pair that closes in. Its thresholds are moved instead: it enters the stack at e = REST_FRACTION d_ref
    (acted eps2) and is held at p = eps1 (acted eps1: Algorithm 1 puts it on top, the set-based distance's set
    begins), eps1 kept where it is in metres, or at REST_FRACTION e for a pair that rests nearer than
    eps1 / REST_FRACTION. Between them the map is affine, so that a pair near at rest is held as firmly as any
    other, in a band of its own."""
    enter = REST_FRACTION * at_rest
    near = enter < eps2
    floor = np.where(near, np.minimum(eps1, REST_FRACTION * enter), eps1)
    slope = np.where(near, (eps2 - eps1) / np.maximum(enter - floor, _EPS), 1.0)
    return slope, floor


def acted_distances(d: np.ndarray, scale: np.ndarray, floor: np.ndarray, eps1: float) -> np.ndarray:
    """The distances the controller acts on (`rest_thresholds`), each pair's own exactly where its slope is 1."""
    return np.where(scale == 1.0, d, eps1 + scale * (d - floor))


class _Extra:
    """The `count` smallest values below eps2 added so far: `cap` is the bound a pair must be under to be among them
    (eps2 until there are `count`; -inf with `count` 1: no pair beyond the nearest is wanted)."""

    def __init__(self, count: int, eps2: float) -> None:
        self.wanted, self.eps2 = count, eps2
        self.values: list[float] = []
        self.cap = -math.inf if count == 1 else eps2

    def add(self, value: float) -> None:
        if self.wanted == 1 or not value < self.cap:
            return
        bisect.insort(self.values, value)
        del self.values[self.wanted :]
        if len(self.values) == self.wanted:
            self.cap = self.values[-1]


def _ee_distance(ee: np.ndarray, O: np.ndarray, R_o: np.ndarray, eps_ee: float) -> tuple[float, np.ndarray | None]:
    """The EE point against every obstacle (TPM paper, eq. 31) and its repulsion direction while below eps_ee."""
    if len(O) == 0:
        return math.inf, None
    d_all = np.linalg.norm(O - ee, axis=1) - R_o
    k = int(np.argmin(d_all))
    d = float(d_all[k])
    return d, (_unit(ee - O[k], _Z) if d < eps_ee else None)


def _unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n > _EPS:
        return v / n
    m = float(np.linalg.norm(fallback))
    return fallback / m if m > _EPS else _Z.copy()
