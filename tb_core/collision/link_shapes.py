"""An arm's collision shapes from its URDF, as python-fcl objects: primitives as they are (cylinder, capsule,
sphere, box) and meshes as their convex hulls (trimesh computes them), each fixed to a frame of the arm.

Every shape also carries a bounding sphere (centre and radius in its frame), which bounds its distance from below
(|c - o| - r - r_o <= d), so that a proximity query computes fcl distances only for the pairs that can be nearest
(`tb_core.collision.shape_proximity`), and a display mesh of the same geometry, for the page's collision view.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass

import fcl
import numpy as np
import pinocchio as pin
import trimesh

from tb_core.robot.model import RobotModel
from tb_core.robot.urdf import RobotSource, UrdfError, geometry_model

log = logging.getLogger(__name__)

_PRIMITIVES = ("Cylinder", "Capsule", "Sphere", "Box")
_UNSIGNED = fcl.DistanceRequest(enable_nearest_points=True)
_SIGNED = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)


@dataclass
class LinkShape:
    """One collision shape fixed in frame `frame_id` at `placement` (its pose in that frame)."""

    name: str
    frame_id: int
    joint_id: int  # the joint whose body carries the frame (0: the fixed base)
    rotation: np.ndarray  # placement in the frame
    translation: np.ndarray
    fcl_object: fcl.CollisionObject
    centre_local: np.ndarray  # bounding sphere, in the frame
    radius: float
    mesh: trimesh.Trimesh  # the same geometry in the shape's own frame, for display

    @property
    def moving(self) -> bool:
        """On a link that a joint moves (the base's shapes are not)."""
        return self.joint_id > 0

    def place(self, placement_row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Move the fcl object to the frame's placement (a `RobotModel.placements` row); its world pose."""
        R_f = placement_row[:9].reshape(3, 3).T  # stored column-major
        R = R_f @ self.rotation
        t = R_f @ self.translation + placement_row[9:12]
        self.fcl_object.setTransform(fcl.Transform(R, t))
        return R, t


def distance(body: fcl.CollisionObject, other: fcl.CollisionObject, result: fcl.DistanceResult) -> float:
    """fcl's distance of two placed objects, a penetration as minus its depth; the witness points (body's, other's)
    are left in `result.nearest_points`."""
    result.min_distance = sys.float_info.max  # fcl keeps the smaller of the old and the new distance
    d = fcl.distance(body, other, _UNSIGNED, result)
    if d < 0.0:  # penetration: only the signed request has a depth
        result.min_distance = sys.float_info.max
        d = fcl.distance(body, other, _SIGNED, result)
    return d


def _convex(mesh: trimesh.Trimesh) -> fcl.Convex:
    faces = np.hstack([np.full((len(mesh.faces), 1), 3), mesh.faces]).ravel()
    return fcl.Convex(np.asarray(mesh.vertices, dtype=float), len(mesh.faces), faces)


def shape_of(geom: pin.GeometryObject, urdf: str) -> tuple[fcl.CollisionGeometry, trimesh.Trimesh]:
    """The fcl geometry and the display mesh of one pinocchio (coal) collision geometry."""
    shape = geom.geometry
    kind = type(shape).__name__
    if kind == "Cylinder":
        length = 2.0 * shape.halfLength
        return fcl.Cylinder(shape.radius, length), trimesh.creation.cylinder(shape.radius, length, sections=16)
    if kind == "Capsule":
        length = 2.0 * shape.halfLength
        return fcl.Capsule(shape.radius, length), trimesh.creation.capsule(length, shape.radius, count=[8, 8])
    if kind == "Sphere":
        return fcl.Sphere(shape.radius), trimesh.creation.icosphere(2, shape.radius)
    if kind == "Box":
        size = 2.0 * np.asarray(shape.halfSide)
        return fcl.Box(*size), trimesh.creation.box(size)
    if kind.startswith("BVHModel") or kind == "Convex":
        try:
            mesh = trimesh.load(geom.meshPath, force="mesh")
        except (ValueError, OSError) as exc:
            raise UrdfError(f"{urdf}: collision mesh {geom.meshPath!r} of {geom.name!r} does not load: {exc}") from None
        mesh.apply_scale(np.asarray(geom.meshScale, dtype=float))
        if len(mesh.faces) == 0:
            raise UrdfError(f"{urdf}: collision mesh {geom.meshPath!r} of {geom.name!r} has no faces")
        hull = mesh.convex_hull
        return _convex(hull), hull
    raise UrdfError(f"{urdf}: collision geometry {geom.name!r} is a {kind}, which has no distance here")


def collision_shapes(source: RobotSource, robot: RobotModel) -> list[LinkShape]:
    """Every collision geometry of the arm's URDF as a `LinkShape` on the frame it hangs from."""
    geom_model = geometry_model(source, pin.GeometryType.COLLISION)
    shapes = []
    for geom in geom_model.geometryObjects:
        geometry, mesh = shape_of(geom, str(source.urdf))
        frame = robot.model.frames[geom.parentFrame]
        if frame.parentJoint != geom.parentJoint:
            raise UrdfError(
                f"{source.urdf}: collision geometry {geom.name!r}: frame {frame.name!r} is not on joint "
                f"{robot.model.names[geom.parentJoint]!r}"
            )
        # pinocchio places geometry in its parent joint; the frame it names may sit off the joint (fixed links)
        placement = frame.placement.inverse() * geom.placement
        vertices = np.asarray(mesh.vertices)
        centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
        radius = float(np.max(np.linalg.norm(vertices - centre, axis=1)))
        if type(geom.geometry).__name__ in _PRIMITIVES:  # the display mesh is inscribed in a curved primitive
            radius = max(radius, _primitive_radius(geom.geometry))
        R, t = placement.rotation.copy(), placement.translation.copy()
        body = fcl.CollisionObject(geometry, fcl.Transform())
        shapes.append(
            LinkShape(geom.name, geom.parentFrame, geom.parentJoint, R, t, body, R @ centre + t, radius, mesh)
        )
    log.debug("%s: %d collision shapes", robot.name, len(shapes))
    return shapes


def _primitive_radius(shape: object) -> float:
    kind = type(shape).__name__
    if kind == "Cylinder":
        return float(np.hypot(shape.radius, shape.halfLength))  # type: ignore[attr-defined]
    if kind == "Capsule":
        return float(shape.radius + shape.halfLength)  # type: ignore[attr-defined]
    if kind == "Sphere":
        return float(shape.radius)  # type: ignore[attr-defined]
    return float(np.linalg.norm(shape.halfSide))  # type: ignore[attr-defined]
