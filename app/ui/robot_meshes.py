"""A URDF arm drawn from its visual meshes, with the collision shapes the avoidance measures shown on demand.

The URDF's `<visual>` elements (read here with ElementTree, their meshes resolved by the loader's `resolve_mesh`)
placed on the link frames of the controller's own reduced model (gripper joints held), not viser's `ViserUrdf`
(a second URDF parser, yourdfpy) nor pinocchio's visual GeometryModel: coal reads every mesh file for it in one C
call that holds the GIL (about 1.4 s for the Panda), which would stall viser's loop even from a worker thread.
Each visual is one trimesh with its materials' colours (one scene handle per URDF visual, decimated for the
browser), and each frame pushes the link frames' placements to the handles. The collision view draws
`tb_core.collision.link_shapes`'s shapes: the primitives and the convex hulls python-fcl computes distances to. The mesh
files load in a worker thread, off viser's loop (`MeshRobotDrawing`).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import functools
import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
import trimesh
import viser

from app.state_block import Snapshot
from app.ui.deadband import place
from app.ui.geometry import matrix_to_quat
from tb_core.collision.link_shapes import LinkShape, collision_shapes
from tb_core.robot.model import RobotModel
from tb_core.robot.urdf import RobotSource, UrdfError, load_arm, resolve_mesh

log = logging.getLogger(__name__)

COLLISION_COLOR = (230, 120, 30)
COLLISION_OPACITY = 0.45
DEFAULT_COLOR = (200, 200, 200, 255)
# software-rendered browsers draw a full Panda (135k faces) at a few frames a second: meshes are decimated
# (fast-simplification's quadric decimation, through trimesh) to about this many faces each
FACES_PER_MESH = 1500
# the page is white: a link lighter than this (relative luminance, 0-1) is drawn as dark as this instead, so that a
# white arm (the Panda) stands out from it; darker colours are kept
LIGHTEST = 0.62
# one thread loads the meshes of every drawing, in the order asked (a quick switch back and forth queues two loads)
_LOADER = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="tb-meshes")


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
        # a Collada file gives each triangle its own vertices: merged, the decimation collapses edges of a surface
        # (kept whole) instead of dropping unconnected triangles (a tenth of the Panda's link area was left)
        plain.merge_vertices()
        if len(plain.faces) > budget:
            plain = plain.simplify_quadric_decimation(face_count=budget)
        plain.visual.face_colors = colour if colour is not None else DEFAULT_COLOR
        coloured.append(plain)
    return trimesh.util.concatenate(coloured)


@dataclass(frozen=True)
class Visual:
    """One `<visual>` of a URDF link: its geometry, its pose in the link's frame and its colour (None: the mesh
    file's own materials)."""

    link: str
    origin: pin.SE3
    kind: str  # mesh, box, cylinder or sphere
    size: tuple[float, ...]  # the mesh's scale, the box's sides, (radius, length), (radius,)
    path: Path | None  # the mesh file
    rgba: tuple[float, ...] | None


def urdf_visuals(source: RobotSource) -> list[Visual]:
    """Every `<visual>` of the URDF (meshes resolved as the loader resolves them); an element this drawing cannot
    show (another geometry, a mesh that is not there) raises a UrdfError naming the link."""
    root = ET.parse(source.urdf).getroot()
    named = {m.get("name"): _rgba(m) for m in root.findall("material")}
    visuals = []
    for link in root.iter("link"):
        for element in link.findall("visual"):
            origin = element.find("origin")
            xyz = _floats(origin, "xyz", 3) if origin is not None else (0.0, 0.0, 0.0)
            rpy = _floats(origin, "rpy", 3) if origin is not None else (0.0, 0.0, 0.0)
            placement = pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(xyz))
            material = element.find("material")
            rgba = None if material is None else (_rgba(material) or named.get(material.get("name")))
            geometry = element.find("geometry")
            shape = None if geometry is None or len(geometry) == 0 else geometry[0]
            name = link.get("name", "")
            if shape is None:
                raise UrdfError(f"{source.urdf}: link {name!r}: a visual without a geometry")
            path = None
            if shape.tag == "mesh":
                size = _floats(shape, "scale", 3) if shape.get("scale") else (1.0, 1.0, 1.0)
                path = resolve_mesh(shape.get("filename", ""), source.urdf.parent, source.package_dirs)
                if path is None:
                    raise UrdfError(f"{source.urdf}: link {name!r}: visual mesh {shape.get('filename')!r} not found")
            elif shape.tag == "box":
                size = _floats(shape, "size", 3)
            elif shape.tag == "cylinder":
                size = (float(shape.get("radius", "0")), float(shape.get("length", "0")))
            elif shape.tag == "sphere":
                size = (float(shape.get("radius", "0")),)
            else:
                raise UrdfError(f"{source.urdf}: link {name!r}: a visual <{shape.tag}> cannot be drawn")
            visuals.append(Visual(name, placement, shape.tag, size, path, rgba))
    return visuals


def _floats(element: ET.Element, key: str, n: int) -> tuple[float, ...]:
    values = tuple(float(x) for x in element.get(key, " ".join(["0"] * n)).split())
    if len(values) != n:
        raise UrdfError(f"<{element.tag} {key}={element.get(key)!r}>: {n} numbers expected")
    return values


def _rgba(material: ET.Element) -> tuple[float, ...] | None:
    colour = material.find("color")
    return None if colour is None else _floats(colour, "rgba", 4)


def visual_mesh(visual: Visual) -> trimesh.Trimesh:
    """The display mesh of one visual in its own frame (mesh files scaled, primitives built)."""
    if visual.kind == "mesh":
        assert visual.path is not None
        mesh = _mesh_file(str(visual.path)).copy()
        mesh.apply_scale(np.asarray(visual.size))
    elif visual.kind == "box":
        mesh = trimesh.creation.box(visual.size)
    elif visual.kind == "cylinder":
        mesh = trimesh.creation.cylinder(visual.size[0], visual.size[1], sections=24)
    else:
        mesh = trimesh.creation.icosphere(2, visual.size[0])
    if visual.rgba is not None or visual.kind != "mesh":
        rgba = np.asarray(visual.rgba) * 255 if visual.rgba is not None else DEFAULT_COLOR
        mesh.visual.face_colors = np.asarray(rgba).astype(np.uint8)
    mesh.visual.face_colors = against_the_page(np.asarray(mesh.visual.face_colors))
    return mesh


def against_the_page(rgba: np.ndarray) -> np.ndarray:
    """Colours (n x 4, 0-255) with every one lighter than LIGHTEST scaled down to it (hue and alpha kept)."""
    rgb = rgba[:, :3].astype(float) / 255.0
    luminance = rgb @ np.array([0.2126, 0.7152, 0.0722])  # ITU-R BT.709 weights, on the colours as stored
    factor = np.where(luminance > LIGHTEST, LIGHTEST / np.maximum(luminance, 1e-9), 1.0)
    out = rgba.copy()
    out[:, :3] = np.round(rgb * factor[:, None] * 255.0).astype(np.uint8)
    return out


@dataclass
class _Visuals:
    """An arm's visuals, their link frames in the arm's model and their display meshes, loaded off viser's loop."""

    visuals: list[Visual]
    frame_ids: list[int]
    meshes: list[trimesh.Trimesh]

    def placements(self, robot: RobotModel) -> list[pin.SE3]:
        """Each visual's pose in the world at the robot's last update."""
        return [robot.data.oMf[f] * v.origin for f, v in zip(self.frame_ids, self.visuals, strict=True)]


def load_visuals(source: RobotSource, robot: RobotModel) -> _Visuals:
    """The URDF's visuals on the links of the arm's model and one display mesh per visual: seconds for a Panda, in
    python (trimesh, pycollada), which lets viser's loop run meanwhile."""
    visuals = urdf_visuals(source)
    frame_ids = [robot.model.getFrameId(v.link, pin.FrameType.BODY) for v in visuals]
    return _Visuals(visuals, frame_ids, [visual_mesh(v) for v in visuals])


class MeshRobotDrawing:
    """The arm's visual meshes (and, toggled, its collision shapes), placed from the snapshot's configuration.

    Built on viser's loop (as every viser write is, `app.ui.viser_loop`), which must not wait seconds for mesh
    files: the visual meshes load in the `_LOADER` thread, and their handles are added on the loop once they are
    there; until then the drawing has the collision shapes (read at once: small hulls, about 0.1 s for a Panda),
    which also give the floor's height, and `update` places whatever exists."""

    def __init__(self, scene: viser.SceneApi, gui: viser.GuiApi | None, snap: Snapshot) -> None:
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            raise RuntimeError("MeshRobotDrawing is built on viser's event loop (app.ui.viser_loop)") from None
        source: RobotSource = snap.robot_source
        arm = load_arm(source)
        self.scene = scene
        self.robot = arm.robot
        self.ee_frame = self.robot.frame_id(arm.ee_frame)
        self.visual: _Visuals | None = None
        self.handles: list[viser.MeshHandle] = []
        self._removed = False
        self.shapes = collision_shapes(source, self.robot)
        self.collision = [
            scene.add_mesh_simple(
                f"/robot/collision/{i}",
                s.mesh.vertices,
                s.mesh.faces,
                color=COLLISION_COLOR,
                opacity=COLLISION_OPACITY,
                visible=False,
                cast_shadow=False,
                receive_shadow=False,
            )
            for i, s in enumerate(self.shapes)
        ]
        self.toggle = (
            None
            if gui is None
            else gui.add_checkbox(
                "Collision shapes", initial_value=False, hint="the shapes the avoidance task measures"
            )
        )
        if self.toggle is not None:
            toggle = self.toggle

            async def on_toggle(_: object) -> None:  # async: on viser's loop, as every write to viser is
                self.show_collision(bool(toggle.value))

            toggle.on_update(on_toggle)
        self.robot.update(snap.q_pin)
        # the floor under the arm's lowest collision point at its initial posture
        self.floor_z = _lowest_point(self.shapes, self.robot)
        self.loaded: concurrent.futures.Future[_Visuals] = _LOADER.submit(load_visuals, source, arm.robot)
        self.loaded.add_done_callback(lambda done: loop.call_soon_threadsafe(self._attach, done))

    def _attach(self, done: concurrent.futures.Future[_Visuals]) -> None:
        """On the loop: the loaded meshes' handles, placed at the configuration last drawn."""
        if self._removed:
            return
        if done.exception() is not None:
            log.error("%s: the visual meshes did not load", self.robot.name, exc_info=done.exception())
            return
        visual = done.result()
        self.handles = [
            self.scene.add_mesh_trimesh(
                f"/robot/visual/{i}",
                mesh,
                position=p.translation,
                wxyz=matrix_to_quat(p.rotation),
                cast_shadow=False,
                receive_shadow=False,
            )
            for i, (mesh, p) in enumerate(zip(visual.meshes, visual.placements(self.robot), strict=True))
        ]
        self.visual = visual
        log.info("%s: %d visual meshes drawn", self.robot.name, len(self.handles))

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
        if self.visual is not None:
            for handle, placement in zip(self.handles, self.visual.placements(robot), strict=True):
                place(handle, placement.translation, matrix_to_quat(placement.rotation))
        if self.collision and self.collision[0].visible:
            for handle, shape in zip(self.collision, self.shapes, strict=True):
                R, t = shape.place(robot.placements[shape.frame_id])
                place(handle, t, matrix_to_quat(R))
        return robot.frame(self.ee_frame).jacobian[:3]

    def remove(self) -> None:
        self._removed = True  # meshes still loading are dropped when they arrive
        for handle in (*self.handles, *self.collision):
            handle.remove()
        if self.toggle is not None:
            self.toggle.remove()


def _lowest_point(shapes: list[LinkShape], robot: RobotModel) -> float:
    """The lowest point (z) of the collision shapes at the robot's last update."""
    lowest = np.inf
    for shape in shapes:
        R, t = shape.place(robot.placements[shape.frame_id])
        lowest = min(lowest, float((shape.mesh.vertices @ R.T + t)[:, 2].min()))
    return float(lowest)
