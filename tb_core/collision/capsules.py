"""Collision shapes and body-obstacle distances (TPM paper, section III-B, eq. 22); the repulsion is in `repulsion`.

Robot bodies are capsules read from the URDF's collision cylinders (`capsules_from_urdf`) or control points
fixed in a frame; obstacles are points, spheres, boxes, capsules or triangle meshes. A pair whose obstacle is
a point or a sphere, and a control point against a capsule, are computed in closed form with numpy (exact,
vectorised over the bodies); the other pairs go through python-fcl, with one CollisionObject per shape kept
for the whole run and moved with `setTransform`.

python-fcl 0.7 conventions, found by probing and pinned by the tests:
- between primitives, `nearest_points` are in the world frame and in argument order; a penetration returns -1
  and zero points unless `enable_signed_distance`, which gives minus the depth and the deepest points p1, p2,
  so that (p1 - p2) / d moves o1 out of o2; but the signed request also reroutes separated pairs through GJK,
  which loses the exact sphere-box and capsule-capsule solvers (0.911 instead of 0.9 for a radius-0 sphere,
  2e-7 off for two parallel capsules), so the unsigned request is made first and the signed one only for a
  penetration;
- between a mesh (BVHModel) and a primitive, nearest_points[0] is the mesh point whatever the argument order;
  against a sphere both points are in their objects' local frames, against other primitives in the world
  frame; a touching or crossing returns no depth (-1, or ~0 with uninitialised points for a sphere); a mesh is
  a surface, so a point inside a closed mesh gets its distance to the surface;
- `fcl.distance` only ever lowers `result.min_distance`, so a reused DistanceResult must be reset before each
  call.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal, get_args

import fcl
import numpy as np
import pinocchio as pin
import trimesh

from tb_core.collision.swept_distance import body_segments, segment_distance, swept_distances
from tb_core.robot.model import RobotModel

log = logging.getLogger(__name__)

ObstacleKind = Literal["point", "sphere", "box", "capsule", "mesh"]
OBSTACLE_KINDS: tuple[str, ...] = get_args(ObstacleKind)

# obstacle kinds computed in closed form against every body
_POINT_LIKE = ("point", "sphere")
# a distance vector shorter than this has no usable direction
_EPS = 1e-12
# fcl's sphere-mesh distance reports a contact as a denormal with garbage points: below this it is a contact
_MESH_CONTACT = 1e-9
_Z = np.array([0.0, 0.0, 1.0])


# ------------------------------------------------------------------ validation
def _vector3(value: object, name: str) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite 3-vector, got {value!r}")
    return _frozen(arr)


def _rotation(value: object) -> np.ndarray:
    if value is None:
        return _frozen(np.eye(3))
    R = np.array(value, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"rotation must be a finite 3x3 matrix, got {value!r}")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0.0:
        raise ValueError(f"rotation must be orthonormal with determinant +1, got {R.tolist()}")
    return _frozen(R)


def _nonnegative(value: object, name: str) -> float:
    x = float(value)  # type: ignore[arg-type]
    if not np.isfinite(x) or x < 0.0:
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return x


def _frozen(arr: np.ndarray) -> np.ndarray:
    """Read-only array: a pose handed out without a copy cannot be edited behind fcl's back."""
    arr.flags.writeable = False
    return arr


# ------------------------------------------------------------------ obstacles
class Obstacle:
    """An obstacle shape at a pose, with its python-fcl object kept between steps.

    Sizes by kind: "point" none; "sphere" `radius`; "box" `half_extents` (half the side lengths along the
    local axes); "capsule" `radius` and `length`, the distance between the centres of its end caps, along the
    local z axis and centred on `position`; "mesh" a `trimesh.Trimesh` whose vertices are in the obstacle's
    local frame. Sizes that do not apply to the kind must be left at their defaults.
    """

    def __init__(
        self,
        kind: ObstacleKind,
        position: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
        rotation: np.ndarray | None = None,
        *,
        radius: float = 0.0,
        half_extents: Sequence[float] | np.ndarray | None = None,
        length: float = 0.0,
        mesh: trimesh.Trimesh | None = None,
        id: int | str = 0,
    ) -> None:
        if kind not in OBSTACLE_KINDS:
            raise ValueError(f"obstacle kind must be one of {OBSTACLE_KINDS}, got {kind!r}")
        unused = {
            "radius": radius != 0.0 and kind not in ("sphere", "capsule"),
            "half_extents": half_extents is not None and kind != "box",
            "length": length != 0.0 and kind != "capsule",
            "mesh": mesh is not None and kind != "mesh",
        }
        for name, given in unused.items():
            if given:
                raise ValueError(f"{name} does not apply to a {kind} obstacle (id {id!r})")
        self._kind = kind
        self._id = id
        self._position = _vector3(position, "position")
        self._rotation = _rotation(rotation)
        self._radius = _nonnegative(radius, "radius")
        self._length = _nonnegative(length, "length")
        self._half_extents: np.ndarray | None = None
        if kind == "box":
            if half_extents is None:
                raise ValueError(f"a box obstacle needs half_extents (id {id!r})")
            self._half_extents = _vector3(half_extents, "half_extents")
            if np.any(self._half_extents <= 0.0):
                raise ValueError(f"half_extents must be > 0, got {half_extents!r}")
        self._mesh: trimesh.Trimesh | None = None
        self._mesh_centre = np.zeros(3)
        if kind == "mesh":
            if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
                raise ValueError(f"a mesh obstacle needs a trimesh.Trimesh with faces, got {mesh!r}")
            if not np.all(np.isfinite(mesh.vertices)):
                raise ValueError(f"mesh vertices must be finite (id {id!r})")
            self._mesh = mesh
            self._mesh_centre = mesh.bounds.mean(axis=0)
        self._transform = fcl.Transform()
        self._fcl_object = fcl.CollisionObject(self._make_geometry(), self._transform)
        self._sync_transform()

    def __repr__(self) -> str:
        return f"Obstacle({self.kind!r}, id={self.id!r}, position={self._position.tolist()})"

    # ------------------------------------------------------------------ read-only state
    @property
    def kind(self) -> ObstacleKind:
        return self._kind

    @property
    def id(self) -> int | str:
        return self._id

    @property
    def position(self) -> np.ndarray:
        return self._position

    @property
    def rotation(self) -> np.ndarray:
        return self._rotation

    @property
    def radius(self) -> float:
        return self._radius

    @property
    def length(self) -> float:
        return self._length

    @property
    def half_extents(self) -> np.ndarray | None:
        return self._half_extents

    @property
    def mesh(self) -> trimesh.Trimesh | None:
        return self._mesh

    @property
    def fcl_object(self) -> fcl.CollisionObject:
        return self._fcl_object

    @property
    def centre(self) -> np.ndarray:
        """World centre: the position, or the centre of a mesh's bounding box."""
        if self.kind == "mesh":
            return self._rotation @ self._mesh_centre + self._position
        return self._position

    @property
    def axis_segment(self) -> np.ndarray:
        """World end points of the axis, (2, 3): the position twice for anything but a capsule."""
        return self._axis_segment

    def _make_geometry(self) -> fcl.CollisionGeometry:
        if self.kind in _POINT_LIKE:
            return fcl.Sphere(self._radius)
        if self.kind == "box":
            return fcl.Box(*(2.0 * self._half_extents))
        if self.kind == "capsule":
            return fcl.Capsule(self._radius, self._length)
        bvh = fcl.BVHModel()
        bvh.beginModel(len(self._mesh.faces), len(self._mesh.vertices))
        bvh.addSubModel(np.asarray(self._mesh.vertices, dtype=float), np.asarray(self._mesh.faces, dtype=int))
        bvh.endModel()
        return bvh

    def _sync_transform(self) -> None:
        half = (0.5 * self._length) * self._rotation[:, 2]
        self._axis_segment = _frozen(np.array([self._position - half, self._position + half]))
        self._transform.setRotation(self._rotation)
        self._transform.setTranslation(self._position)
        self._fcl_object.setTransform(self._transform)


# ------------------------------------------------------------------ robot bodies
class ControlPoint:
    """A point fixed in a robot frame (a control point p_ck of the TPM paper): a body of radius 0."""

    radius = 0.0

    def __init__(self, name: str, frame_id: int, offset: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0)) -> None:
        self.name = name
        self.frame_id = int(frame_id)
        self.offset = _vector3(offset, "offset")
        self.local_centre, self.local_axis = self.offset, np.zeros(3)  # its axis in its frame: a point
        self.centre = np.zeros(3)
        self._transform = fcl.Transform()
        # fcl's sphere-box distance is exact for radius 0, so a point needs no shape of its own
        self.fcl_object = fcl.CollisionObject(fcl.Sphere(0.0), self._transform)

    @property
    def start(self) -> np.ndarray:
        return self.centre

    @property
    def end(self) -> np.ndarray:
        return self.centre

    def update(self, data: pin.Data) -> None:
        """World position from the frame placements of the last `RobotModel.update`."""
        oMf = data.oMf[self.frame_id]
        self.centre = oMf.rotation @ self.offset + oMf.translation
        self._transform.setTranslation(self.centre)
        self.fcl_object.setTransform(self._transform)


class Capsule:
    """A capsule fixed to a robot frame, its axis along the local z of `placement` and centred on its origin.

    `placement` is the capsule's pose in the frame, so its world pose is `data.oMf[frame_id] * placement`;
    `length` is the distance between the centres of the end caps (a URDF cylinder's length).
    """

    def __init__(self, name: str, frame_id: int, placement: pin.SE3, radius: float, length: float) -> None:
        self.name = name
        self.frame_id = int(frame_id)
        self.placement = pin.SE3(placement)
        self.radius = _nonnegative(radius, "radius")
        self.length = _nonnegative(length, "length")
        # its axis in its frame: the centre and the direction of the capsule's local z
        self.local_centre = self.placement.translation.copy()
        self.local_axis = self.placement.rotation[:, 2].copy()
        self.centre = np.zeros(3)
        self.rotation = np.eye(3)
        self.start = np.zeros(3)
        self.end = np.zeros(3)
        self._transform = fcl.Transform()
        self.fcl_object = fcl.CollisionObject(fcl.Capsule(self.radius, self.length), self._transform)

    def __repr__(self) -> str:
        return f"Capsule({self.name!r}, frame {self.frame_id}, radius={self.radius}, length={self.length})"

    def update(self, data: pin.Data) -> None:
        """World pose and axis end points from the frame placements of the last `RobotModel.update`."""
        oMf = data.oMf[self.frame_id]
        R = oMf.rotation
        self.rotation = R @ self.placement.rotation
        self.centre = R @ self.placement.translation + oMf.translation
        half = (0.5 * self.length) * self.rotation[:, 2]
        self.start, self.end = self.centre - half, self.centre + half
        self._transform.setRotation(self.rotation)
        self._transform.setTranslation(self.centre)
        self.fcl_object.setTransform(self._transform)


Body = Capsule | ControlPoint


def capsules_from_urdf(robot: RobotModel) -> list[Capsule]:
    """One capsule per collision cylinder of the robot's URDF, of the same radius and length."""
    if robot.urdf_path is None:
        raise ValueError(f"robot {robot.name!r} was not loaded from a URDF")
    geom_model = pin.buildGeomFromUrdf(robot.model, str(robot.urdf_path), pin.GeometryType.COLLISION)
    capsules = []
    for geom in geom_model.geometryObjects:
        shape = geom.geometry
        # pinocchio hands out coal shapes; their class names are enough (coal is pinocchio's, not ours)
        if type(shape).__name__ not in ("Cylinder", "Capsule"):
            log.warning(
                "%s: collision geometry %r is a %s, not a cylinder; skipped",
                robot.name,
                geom.name,
                type(shape).__name__,
            )
            continue
        frame = robot.model.frames[geom.parentFrame]
        if frame.parentJoint != geom.parentJoint:
            raise ValueError(f"geometry {geom.name!r}: frame {frame.name!r} is not on joint {geom.parentJoint}")
        # pinocchio places geometry in the parent *joint*, and a link merged by a fixed joint is off the joint
        placement = frame.placement.inverse() * geom.placement
        capsules.append(Capsule(geom.name, geom.parentFrame, placement, shape.radius, 2.0 * shape.halfLength))
    log.debug("%s: %d collision capsules", robot.name, len(capsules))
    return capsules


# ------------------------------------------------------------------ distances
@dataclass(frozen=True)
class Distances:
    """Body-obstacle distances of one step: row i is body i, column j obstacle j.

    `normal[i, j]` is the unit vector from the obstacle's witness point toward the body's, the direction that
    moves body i away from obstacle j, and `body_point - obstacle_point = distance * normal` (to fcl's GJK
    tolerance, ~1e-6, on the fcl pairs). A negative distance is a penetration depth; its normal still moves
    the body out:
    - point/sphere obstacles and control points against capsules: from the obstacle's axis point (centre) to
      the body's nearest axis point, or any normal to the axis when they coincide (world z for two points);
    - boxes and capsules against capsule bodies, and boxes against points: fcl's signed distance (EPA);
    - meshes are surfaces: a touching or crossing reads 0, with both witness points at the crossing and the
      normal from the mesh centre to it.
    """

    distance: np.ndarray
    body_point: np.ndarray
    obstacle_point: np.ndarray
    normal: np.ndarray
    body_names: tuple[str, ...]
    obstacle_ids: tuple[int | str, ...]

    def minimum(self) -> tuple[np.ndarray, np.ndarray]:
        """D_min of every body (eq. 22) and the column of its nearest obstacle (inf and -1 without any)."""
        if self.distance.shape[1] == 0:
            n = self.distance.shape[0]
            return np.full(n, np.inf), np.full(n, -1)
        nearest = np.argmin(self.distance, axis=1)
        return self.distance[np.arange(len(nearest)), nearest], nearest


class DistanceField:
    """Distances between robot bodies and obstacles; every shape keeps one fcl object for the whole run."""

    def __init__(self, bodies: Sequence[Body], obstacles: Iterable[Obstacle] = ()) -> None:
        self.bodies = tuple(bodies)
        self._obstacles: dict[int | str, Obstacle] = {}
        for obstacle in obstacles:
            self.add_obstacle(obstacle)
        self._unsigned = fcl.DistanceRequest(enable_nearest_points=True)
        self._signed = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)
        self._result = fcl.DistanceResult()
        nb = len(self.bodies)
        self._start = np.zeros((nb, 3))
        self._end = np.zeros((nb, 3))
        self._body_radius = np.array([body.radius for body in self.bodies], dtype=float)
        # each body's axis in its frame, for `body_segments`: a capsule's centre and axis, a point's offset
        self._frame_ids = np.array([body.frame_id for body in self.bodies], dtype=np.int64)
        self._local_centre = np.array([body.local_centre for body in self.bodies], dtype=float).reshape(nb, 3)
        self._local_axis = np.array([body.local_axis for body in self.bodies], dtype=float).reshape(nb, 3)
        self._half_length = np.array([0.5 * getattr(body, "length", 0.0) for body in self.bodies], dtype=float)
        self._body_names = tuple(body.name for body in self.bodies)
        self._pairs_stale = True

    # ------------------------------------------------------------------ obstacles
    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        """Obstacles in column order."""
        return tuple(self._obstacles.values())

    def obstacle(self, obstacle_id: int | str) -> Obstacle:
        return self._obstacles[obstacle_id]

    def add_obstacle(self, obstacle: Obstacle) -> None:
        if obstacle.id in self._obstacles:
            raise ValueError(f"an obstacle with id {obstacle.id!r} is already in the field")
        self._obstacles[obstacle.id] = obstacle
        self._pairs_stale = True

    def remove_obstacle(self, obstacle_id: int | str) -> Obstacle:
        obstacle = self._obstacles.pop(obstacle_id)
        self._pairs_stale = True
        return obstacle

    def _sort_pairs(self) -> None:
        """Split the (body, obstacle) pairs into closed-form pairs (one axis a point) and fcl pairs, per obstacle
        change."""
        closed, self._fcl_pairs = [], []
        for j, obstacle in enumerate(self.obstacles):
            for i, body in enumerate(self.bodies):
                exact = obstacle.kind in _POINT_LIKE or (obstacle.kind == "capsule" and isinstance(body, ControlPoint))
                (closed if exact else self._fcl_pairs).append((i, j))
        self._closed_pairs = np.array(closed, dtype=np.int64).reshape(-1, 2)
        self._obstacle_ids = tuple(self._obstacles)
        # only the bodies of fcl pairs need their fcl objects moved each step
        self._fcl_bodies = sorted({i for i, _ in self._fcl_pairs})
        self._pairs_stale = False
        log.debug("distance pairs: %d closed-form, %d fcl", len(closed), len(self._fcl_pairs))

    # ------------------------------------------------------------------ per step
    def compute(self, robot: RobotModel) -> Distances:
        """Move the bodies to the robot's last `update(q)` and compute every (body, obstacle) distance."""
        if self._pairs_stale:
            self._sort_pairs()
        body_segments(
            robot.placements,
            self._frame_ids,
            self._local_centre,
            self._local_axis,
            self._half_length,
            self._start,
            self._end,
        )
        for i in self._fcl_bodies:
            self.bodies[i].update(robot.data)
        obstacles = self.obstacles
        nb, no = len(self.bodies), len(obstacles)
        distance = np.empty((nb, no))
        body_point = np.empty((nb, no, 3))
        obstacle_point = np.empty((nb, no, 3))
        normal = np.empty((nb, no, 3))
        if len(self._closed_pairs):
            segments = np.array([o.axis_segment for o in obstacles]).reshape(no, 2, 3)
            radii = np.array([o.radius for o in obstacles])
            # contiguous copies: a strided slice is 'A' layout, except with one obstacle, where numpy calls it 'C';
            # that second signature compiled in the loop (5 s) the first time a user removed all but one obstacle
            swept_distances(
                self._start,
                self._end,
                self._body_radius,
                np.ascontiguousarray(segments[:, 0]),
                np.ascontiguousarray(segments[:, 1]),
                radii,
                self._closed_pairs,
                distance,
                body_point,
                obstacle_point,
                normal,
            )
        for i, j in self._fcl_pairs:
            distance[i, j], body_point[i, j], obstacle_point[i, j], normal[i, j] = self._fcl_pair(
                self.bodies[i], obstacles[j]
            )
        return Distances(distance, body_point, obstacle_point, normal, self._body_names, self._obstacle_ids)

    def _fcl_pair(self, body: Body, obstacle: Obstacle) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        d = self._fcl_distance(body, obstacle, self._unsigned)
        if d < 0.0:
            # penetration: only the signed request has a depth (primitives) or a crossing point (meshes)
            d = self._fcl_distance(body, obstacle, self._signed)
        first, second = self._result.nearest_points
        if obstacle.kind != "mesh":
            return _witness_normal(d, first, second, body, obstacle)
        # mesh pairs: the mesh point comes first; against a sphere (control point) it is in the mesh frame
        if isinstance(body, ControlPoint):
            if d < _MESH_CONTACT:
                return _mesh_contact(body.centre, obstacle)
            mesh_point = obstacle.rotation @ first + obstacle.position
            return _witness_normal(
                float(np.linalg.norm(body.centre - mesh_point)), body.centre, mesh_point, body, obstacle
            )
        if d <= 0.0:
            # a crossing has no depth; fcl's crossing point is used when it really lies in the capsule
            inside = segment_distance(second, body.start, body.end) <= body.radius + 1e-6
            return _mesh_contact(second if inside else body.centre, obstacle)
        return _witness_normal(d, second, first, body, obstacle)

    def _fcl_distance(self, body: Body, obstacle: Obstacle, request: fcl.DistanceRequest) -> float:
        # python-fcl keeps the smaller of the old and the new distance
        self._result.min_distance = sys.float_info.max
        return fcl.distance(body.fcl_object, obstacle.fcl_object, request, self._result)


def _witness_normal(
    d: float, body_point: np.ndarray, obstacle_point: np.ndarray, body: Body, obstacle: Obstacle
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    gap = body_point - obstacle_point
    norm = np.linalg.norm(gap)
    if norm > _EPS:
        # for a penetration the deepest points are swapped w.r.t. the outside, hence the sign of d
        normal = gap / norm if d >= 0.0 else -gap / norm
    else:
        normal = _unit_or_z(body.centre - obstacle.centre)
    return d, body_point, obstacle_point, normal


def _mesh_contact(point: np.ndarray, obstacle: Obstacle) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    return 0.0, point.copy(), point.copy(), _unit_or_z(point - obstacle.centre)


def _unit_or_z(v: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v)
    return v / norm if norm > _EPS else _Z.copy()
