"""The 3D scene: one small class per drawing, each owning its scene handles, with `update(...)` and `remove()`.

The shape follows PyRoKi's `viewer/_manipulability_ellipse.py`: the constructor adds the handles, `update` moves
them from a snapshot, `remove` takes them off the scene. `SceneDrawing` composes the ones every scenario has.
Obstacle gizmos live in `obstacles.py` with the obstacle widgets they share a selection with, the pointing cone and
its handles in `cone.py`, the critical pair and the avoidance distances in `avoidance.py`.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import trimesh
import viser

from app.state_block import Snapshot
from app.ui.commands import Commands
from app.ui.deadband import POSITION_M, place, set_points, visibly_different
from app.ui.geometry import heading_to_quat, matrix_to_quat, polyline, quat_to_matrix
from app.ui.robot_meshes import MeshRobotDrawing
from app.ui.trail import GrowingPolyline
from tb_core.robot.model import RobotModel

TRAIL_POINTS = 300
ELLIPSOID_SCALE = 0.15  # m per unit singular value of the EE position Jacobian, for display only
CAMERA_OFFSET = np.array([1.0, -1.4, 1.1])  # from the look-at point, in units of the robot's reach
PANEL_SHIFT = 0.45  # of the reach: the look-at point's shift to the right of the robot


JOINT_RGB = (70, 70, 78)  # the joint housings between the links
JOINT_SCALE = 1.08  # a housing's radius over its link's: it covers where two links meet, without a seam


def link_mesh(radius: float, length: float, rgb: tuple[int, int, int]) -> trimesh.Trimesh:
    """A link as the robot's makers draw it: a smooth cylinder of the link's colour between two joint housings
    (spheres of one colour, so that where two links overlap, only one colour shows), centred on its axis (z)."""
    body = trimesh.creation.cylinder(radius=radius, height=length, sections=40)
    body.visual.vertex_colors = (*rgb, 255)
    parts = [body]
    for end in (-0.5 * length, 0.5 * length):
        joint = trimesh.creation.icosphere(subdivisions=3, radius=JOINT_SCALE * radius)
        joint.apply_translation((0.0, 0.0, end))
        joint.visual.vertex_colors = (*JOINT_RGB, 255)
        parts.append(joint)
    return trimesh.util.concatenate(parts)


class RobotDrawing:
    """The papers' robots, drawn from their URDF's visual cylinders (the controller's capsules) as links in their
    material's colour (KUKA orange and grey for the LWR) between joint housings, placed from the snapshot's
    pinocchio configuration."""

    def __init__(self, scene: viser.SceneApi, snap: Snapshot) -> None:
        root = snap.root if snap.root in ("fixed", "planar", "freeflyer") else "fixed"
        self.robot = RobotModel.from_urdf(snap.urdf_path, root=root)  # type: ignore[arg-type]
        model = self.robot.model
        self.geom = pin.buildGeomFromUrdf(model, snap.urdf_path, pin.GeometryType.VISUAL)
        self.geom_data = self.geom.createData()
        self.handles = []
        for i, obj in enumerate(self.geom.geometryObjects):
            radius = float(getattr(obj.geometry, "radius", 0.03))
            length = 2.0 * float(getattr(obj.geometry, "halfLength", 0.0))
            rgb = tuple(round(255 * float(c)) for c in obj.meshColor[:3])
            self.handles.append(
                scene.add_mesh_trimesh(
                    f"/robot/g{i}",
                    link_mesh(radius, length, rgb),  # type: ignore[arg-type]
                    cast_shadow=False,
                    receive_shadow=False,
                )
            )
        self.robot.update(snap.q_pin)
        pin.updateGeometryPlacements(model, self.robot.data, self.geom, self.geom_data)
        self.floor_z = _lowest_point(self.geom, self.geom_data)
        # the EE frame: the frame at the reported EE position (the last one when several coincide)
        dists = [np.linalg.norm(self.robot.data.oMf[f].translation - snap.ee_position) for f in range(model.nframes)]
        self.ee_frame = int(len(dists) - 1 - int(np.argmin(dists[::-1])))

    @property
    def base_position(self) -> np.ndarray:
        """Where the first joint is, at the configuration last drawn (for framing the camera)."""
        return np.asarray(self.robot.data.oMi[1].translation)

    def update(self, snap: Snapshot) -> np.ndarray:
        """Place the links; return the 3 x nv linear Jacobian of the EE (for the manipulability ellipsoid)."""
        self.robot.update(snap.q_pin)
        pin.updateGeometryPlacements(self.robot.model, self.robot.data, self.geom, self.geom_data)
        for handle, placement in zip(self.handles, self.geom_data.oMg, strict=True):
            place(handle, placement.translation, matrix_to_quat(placement.rotation))
        return self.robot.frame(self.ee_frame).jacobian[:3]

    def remove(self) -> None:
        for h in self.handles:
            h.remove()


def _lowest_point(geom: pin.GeometryModel, geom_data: pin.GeometryData) -> float:
    """The lowest z of the links (capsules along their local z, as pinocchio places them): where the floor grid
    goes."""
    low = math.inf
    for obj, placement in zip(geom.geometryObjects, geom_data.oMg, strict=True):
        half, radius = float(getattr(obj.geometry, "halfLength", 0.0)), float(getattr(obj.geometry, "radius", 0.03))
        for end in (-half, half):
            low = min(low, float(placement.act(np.array([0.0, 0.0, end]))[2]) - radius)
    return low if math.isfinite(low) else 0.0


class EEFrame:
    """The axes of the end effector."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self.handle = scene.add_frame("/ee", axes_length=0.1, axes_radius=0.006)

    def update(self, snap: Snapshot) -> None:
        place(self.handle, snap.ee_position, matrix_to_quat(snap.ee_rotation))

    def remove(self) -> None:
        self.handle.remove()


class TargetMarker:
    """A red ball where the controller's target is, also in scenarios whose target cannot be dragged."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self.handle = scene.add_icosphere("/target_marker", radius=0.025, color=(220, 40, 40), cast_shadow=False)

    def update(self, snap: Snapshot) -> None:
        place(self.handle, snap.target_position)

    def remove(self) -> None:
        self.handle.remove()


class Trails:
    """The EE's trail and the target's path: the scenario's own path if it publishes one, else the target's trail.

    The trails grow by appended points (app/ui/trail.py), one wherever the EE or the target has moved a visible
    distance since the last: a still arm sends nothing."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self.ee = GrowingPolyline(scene, "/ee_trail", (40, 120, 220), 0.008, TRAIL_POINTS, POSITION_M)
        self.target = GrowingPolyline(scene, "/target_trail", (220, 40, 40), 0.006, TRAIL_POINTS, POSITION_M)
        self.path = scene.add_line_segments(
            "/path", polyline(np.zeros((2, 3))), colors=(220, 40, 40), thickness=0.006, visible=False
        )

    def record(self, snap: Snapshot) -> None:
        """Add the snapshot's EE and target positions where they moved visibly."""
        self.ee.append(snap.ee_position)
        if snap.path is None:
            self.target.append(np.asarray(snap.target_position, dtype=float))

    def clear(self) -> None:
        self.ee.clear()
        self.target.clear()

    def update(self, path: np.ndarray | None) -> None:
        self.ee.draw()
        self.target.draw()
        if path is not None and len(path) >= 2:
            self.path.points = polyline(path)  # viser sends it only when it changed
        if self.path.visible != (path is not None):
            self.path.visible = path is not None

    def remove(self) -> None:
        self.ee.remove()
        self.target.remove()
        self.path.remove()


class ManipulabilityDrawing:
    """The EE velocity ellipse (planar robots) or ellipsoid (spatial ones), at the EE, scaled by ELLIPSOID_SCALE."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self.ellipse = scene.add_line_segments(
            "/ellipse", polyline(np.zeros((2, 3))), colors=(60, 160, 60), thickness=0.008, visible=False
        )
        self.ellipsoid = scene.add_icosphere(
            "/ellipsoid",
            radius=1.0,
            color=(60, 160, 60),
            opacity=0.35,
            subdivisions=2,
            cast_shadow=False,
            visible=False,
        )

    def update(self, snap: Snapshot, J: np.ndarray) -> None:
        """`J` is the 3 x nv linear Jacobian of the EE."""
        if snap.root == "planar":
            # the EE velocity ellipse in the plane: J_xy J_xy^T (set-based paper, manipulability of the EE)
            w, V = np.linalg.eigh(J[:2] @ J[:2].T)
            s = np.linspace(0.0, 2 * np.pi, 49)
            axes = V * (ELLIPSOID_SCALE * np.sqrt(np.maximum(w, 0.0)))
            ring = (axes @ np.vstack((np.cos(s), np.sin(s)))).T
            pts = np.column_stack((ring, np.zeros(len(s)))) + snap.ee_position
            set_points(self.ellipse, polyline(pts))
            self.ellipse.visible = True
            self.ellipsoid.visible = False
        else:
            w, V = np.linalg.eigh(J @ J.T)
            if np.linalg.det(V) < 0:
                V[:, 0] = -V[:, 0]
            place(self.ellipsoid, snap.ee_position, matrix_to_quat(V))
            scale = ELLIPSOID_SCALE * np.sqrt(np.maximum(w, 1e-8))
            if visibly_different(np.asarray(self.ellipsoid.scale, dtype=float), scale):
                self.ellipsoid.scale = tuple(float(x) for x in scale)
            self.ellipsoid.visible = True
            self.ellipse.visible = False

    def remove(self) -> None:
        self.ellipse.remove()
        self.ellipsoid.remove()


class TargetGizmo:
    """The draggable target: a drag sends `set_target`; the snapshot moves it only while nobody drags it.

    The arrows stay along the world axes. On the planar robot the gizmo's own yaw is the target heading; on a 3-D arm
    the pointing direction has its own rings, at the cone's apex (app/ui/cone.py).
    """

    def __init__(self, scene: viser.SceneApi, commands: Commands) -> None:
        self.scene = scene
        self.commands = commands
        self._dragging = False
        self._followed: tuple | None = None  # the snapshot's target the gizmo last followed
        self.handle = scene.add_transform_controls("/target", scale=0.3, visible=False)
        self.handle.on_update(self._on_drag)

    def rebuild(self, snap: Snapshot) -> None:
        """A new scenario: size, axes and visibility depend on the robot and on whether the target is movable."""
        planar = snap.root == "planar"
        movable = snap.controls.get("target", False)
        self.remove()
        self._followed = None
        self.handle = self.scene.add_transform_controls(
            "/target",
            scale=0.5 if planar else 0.25,
            active_axes=(True, True, not planar),
            disable_rotations=not planar,
            visible=movable,
            position=snap.target_position,
            wxyz=heading_to_quat(snap.target_heading) if snap.target_heading is not None else (1.0, 0.0, 0.0, 0.0),
        )
        self.handle.on_update(self._on_drag)

    def update(self, snap: Snapshot) -> None:
        """Follow targets set elsewhere (API, other browsers); the heading too.

        Only a change of the snapshot's target moves the gizmo, never a difference from it: a browser's drag moves
        the gizmo before its callback marks the drag, and a frame in between must not pull it back.
        """
        target = (tuple(snap.target_position), snap.target_heading)
        if self._dragging or not self.handle.visible or target == self._followed:
            return
        self._followed = target
        if np.linalg.norm(np.asarray(self.handle.position) - snap.target_position) > 1e-6:
            self.handle.position = snap.target_position
        if snap.target_heading is not None:
            _follow_rotation(self.handle, heading_to_quat(snap.target_heading))

    def _on_drag(self, event: viser.TransformControlsEvent) -> None:
        phase = getattr(event, "phase", "update")
        if phase == "start":
            self._dragging = True
        pos = np.asarray(self.handle.position, dtype=float)
        if self.commands.snapshot.root == "planar":
            R = quat_to_matrix(np.asarray(self.handle.wxyz))
            self.commands.send_target(
                event.client, [float(pos[0]), float(pos[1])], heading=float(math.atan2(R[1, 0], R[0, 0]))
            )
        else:
            self.commands.send_target(event.client, pos.tolist())
        if phase == "end":
            self._dragging = False

    def remove(self) -> None:
        self.handle.remove()


def _follow_rotation(handle: viser.TransformControlsHandle, wxyz: np.ndarray) -> None:
    if abs(abs(float(np.dot(wxyz, handle.wxyz))) - 1.0) > 1e-9:
        handle.wxyz = wxyz


def frame_camera(view: viser.ViserServer | viser.ClientHandle, base: np.ndarray, ee_position: np.ndarray) -> None:
    """Point a page's cameras at a robot from `base` to its EE: one browser's, or every browser's of the server
    and the initial one of browsers to come."""
    middle = 0.5 * (np.asarray(base) + ee_position)
    reach = max(0.6, float(np.linalg.norm(ee_position - base)))
    # look to the right of the robot, so that it shows left of the panel that covers the view's right side
    right = np.cross(-CAMERA_OFFSET, (0.0, 0.0, 1.0))
    look_at = middle + PANEL_SHIFT * reach * right / np.linalg.norm(right)
    position = look_at + reach * CAMERA_OFFSET
    if isinstance(view, viser.ClientHandle):
        clients = [view]
    else:
        view.initial_camera.position = position
        view.initial_camera.look_at = look_at
        clients = list(view.get_clients().values())
    for client in clients:
        # position first: the browser keeps its orbit offset when only the look-at point changes
        client.camera.position = position
        client.camera.look_at = look_at


class SceneDrawing:
    """Every drawing but the obstacles: the robot (per scenario) and the parts that every scenario has."""

    def __init__(self, scene: viser.SceneApi, commands: Commands, gui: viser.GuiApi | None = None) -> None:
        self.scene = scene
        self.gui = gui  # for the mesh robot's collision-shapes toggle
        self.robot: RobotDrawing | MeshRobotDrawing | None = None
        self.ee_frame = EEFrame(scene)
        self.target_marker = TargetMarker(scene)
        self.trails = Trails(scene)
        self.manipulability = ManipulabilityDrawing(scene)
        self.target = TargetGizmo(scene, commands)

    def new_scenario(self, snap: Snapshot) -> RobotDrawing | MeshRobotDrawing:
        """Draw the scenario's robot (returned), forget the trails and rebuild the target gizmo."""
        if self.robot is not None:
            self.robot.remove()
        # an arm from a URDF is drawn with its meshes (app/ui/robot_meshes.py), the papers' robots as capsules
        self.robot = (
            RobotDrawing(self.scene, snap)
            if snap.robot_source is None
            else MeshRobotDrawing(self.scene, self.gui, snap)
        )
        self.trails.clear()
        self.target.rebuild(snap)
        return self.robot

    def record(self, snap: Snapshot) -> None:
        self.trails.record(snap)

    def update(self, snap: Snapshot) -> None:
        assert self.robot is not None, "new_scenario() first"
        J = self.robot.update(snap)
        self.ee_frame.update(snap)
        self.target_marker.update(snap)
        self.target.update(snap)
        self.trails.update(snap.path)
        self.manipulability.update(snap, J)

    def remove(self) -> None:
        parts = (self.ee_frame, self.target_marker, self.trails, self.manipulability, self.target)
        for part in (*parts, *((self.robot,) if self.robot is not None else ())):
            part.remove()
        self.robot = None
