"""A URDF arm drawn from its visual meshes, with the collision shapes the avoidance measures shown on demand.

Pinocchio's visual GeometryModel, not viser's `ViserUrdf`: the meshes are resolved and placed by the same loader
and the same reduced model (gripper joints held) as the controller's, so what the page shows is what the controller
computes, and no second URDF parser (yourdfpy) is needed. Each visual is one trimesh with its materials' colours
(one scene handle per URDF visual, decimated for the browser), and each frame pushes the placements of
`updateGeometryPlacements` to the handles (about 1.7 ms a frame for 11 meshes). The collision view draws
`tb_core.collision_model`'s shapes: the primitives and the convex hulls python-fcl computes distances to.
"""

from __future__ import annotations

import functools
import logging

import numpy as np
import pinocchio as pin
import trimesh
import viser

from app.session import Snapshot
from app.ui.geometry import matrix_to_quat
from tb_core.collision_model import collision_shapes
from tb_core.urdf_robots import RobotSource, geometry_model, load_arm

log = logging.getLogger(__name__)

COLLISION_COLOR = (230, 120, 30)
COLLISION_OPACITY = 0.45
DEFAULT_COLOR = (200, 200, 200, 255)
# software-rendered browsers draw a full Panda (135k faces) at a few frames a second: meshes are decimated
# (fast-simplification's quadric decimation, through trimesh) to about this many faces each
FACES_PER_MESH = 1500


@functools.lru_cache(maxsize=64)
def _mesh_file(path: str) -> trimesh.Trimesh:
    """A mesh file as one mesh of at most about FACES_PER_MESH faces, each part coloured by its material (a Collada
    file has several); loaded once a process."""
    loaded = trimesh.load(path)
    parts = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]
    total = sum(len(p.faces) for p in parts)
    coloured = []
    for part in parts:
        material = getattr(part.visual, "material", None)
        colour = getattr(material, "main_color", None)
        if colour is None and part.visual.kind == "face":
            colour = part.visual.face_colors[0]  # decimation keeps no colours: one per part
        budget = max(8, FACES_PER_MESH * len(part.faces) // max(total, 1))
        plain = trimesh.Trimesh(part.vertices, part.faces, process=False)
        if len(plain.faces) > budget:
            plain = plain.simplify_quadric_decimation(face_count=budget)
        plain.visual.face_colors = colour if colour is not None else DEFAULT_COLOR
        coloured.append(plain)
    return trimesh.util.concatenate(coloured)


def visual_mesh(geom: pin.GeometryObject) -> trimesh.Trimesh:
    """The display mesh of one visual geometry in its own frame (mesh files scaled, primitives built)."""
    shape = geom.geometry
    kind = type(shape).__name__
    if kind == "Box":
        mesh = trimesh.creation.box(2.0 * np.asarray(shape.halfSide))
    elif kind == "Cylinder":
        mesh = trimesh.creation.cylinder(shape.radius, 2.0 * shape.halfLength, sections=24)
    elif kind == "Capsule":
        mesh = trimesh.creation.capsule(2.0 * shape.halfLength, shape.radius)
    elif kind == "Sphere":
        mesh = trimesh.creation.icosphere(2, shape.radius)
    else:
        mesh = _mesh_file(geom.meshPath).copy()
        mesh.apply_scale(np.asarray(geom.meshScale, dtype=float))
        if geom.overrideMaterial:
            mesh.visual.face_colors = (np.asarray(geom.meshColor) * 255).astype(np.uint8)
        return mesh
    mesh.visual.face_colors = (np.asarray(geom.meshColor) * 255).astype(np.uint8)
    return mesh


class MeshRobotDrawing:
    """The arm's visual meshes (and, toggled, its collision shapes), placed from the snapshot's configuration."""

    def __init__(self, scene: viser.SceneApi, gui: viser.GuiApi | None, snap: Snapshot) -> None:
        source: RobotSource = snap.robot_source
        arm = load_arm(source)
        self.robot = arm.robot
        self.ee_frame = self.robot.frame_id(arm.ee_frame)
        self.visual = geometry_model(source, pin.GeometryType.VISUAL)
        self.visual_data = self.visual.createData()
        meshes = [visual_mesh(g) for g in self.visual.geometryObjects]
        self.handles = [scene.add_mesh_trimesh(f"/robot/visual/{i}", mesh, cast_shadow=False, receive_shadow=False)
                        for i, mesh in enumerate(meshes)]  # fmt: skip
        self.shapes = collision_shapes(source, self.robot)
        self.collision = [scene.add_mesh_simple(f"/robot/collision/{i}", s.mesh.vertices, s.mesh.faces,
                                                color=COLLISION_COLOR, opacity=COLLISION_OPACITY, visible=False,
                                                cast_shadow=False, receive_shadow=False)
                          for i, s in enumerate(self.shapes)]  # fmt: skip
        self.toggle = None if gui is None else gui.add_checkbox("Collision shapes", initial_value=False,
                                                                hint="the shapes the avoidance task measures")
        if self.toggle is not None:
            toggle = self.toggle

            async def on_toggle(_: object) -> None:  # async: on viser's loop, as every write to viser is
                self.show_collision(bool(toggle.value))

            toggle.on_update(on_toggle)
        self.robot.update(snap.q_pin)
        pin.updateGeometryPlacements(self.robot.model, self.robot.data, self.visual, self.visual_data)
        # the floor under the arm's lowest visual point at its initial posture
        self.floor_z = min(float((m.vertices @ p.rotation.T + p.translation)[:, 2].min())
                           for m, p in zip(meshes, self.visual_data.oMg, strict=True))  # fmt: skip

    @property
    def base_position(self) -> np.ndarray:
        """Where the first joint is, at the configuration last drawn (for framing the camera)."""
        return np.asarray(self.robot.data.oMi[1].translation)

    def show_collision(self, visible: bool) -> None:
        for handle in self.collision:
            handle.visible = visible

    def update(self, snap: Snapshot) -> np.ndarray:
        """Place the meshes (and the collision shapes when shown); the EE's 3 x nv linear Jacobian."""
        robot = self.robot
        robot.update(snap.q_pin)
        pin.updateGeometryPlacements(robot.model, robot.data, self.visual, self.visual_data)
        for handle, placement in zip(self.handles, self.visual_data.oMg, strict=True):
            handle.position = placement.translation
            handle.wxyz = matrix_to_quat(placement.rotation)
        if self.collision and self.collision[0].visible:
            for handle, shape in zip(self.collision, self.shapes, strict=True):
                R, t = shape.place(robot.placements[shape.frame_id])
                handle.position = t
                handle.wxyz = matrix_to_quat(R)
        return robot.frame(self.ee_frame).jacobian[:3]

    def remove(self) -> None:
        for handle in (*self.handles, *self.collision):
            handle.remove()
        if self.toggle is not None:
            self.toggle.remove()
