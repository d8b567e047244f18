"""The 3D scene: one small class per drawing, each owning its scene handles, with `update(...)` and `remove()`.

The shape follows PyRoKi's `viewer/_manipulability_ellipse.py`: the constructor adds the handles, `update` moves
them from a snapshot, `remove` takes them off the scene. `SceneDrawing` composes the ones every scenario has.
Obstacle gizmos live in `obstacles.py` with the obstacle widgets they share a selection with.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import trimesh
import viser

from app.session import Snapshot
from app.ui.commands import Commands
from app.ui.geometry import heading_to_quat, matrix_to_quat, polyline, quat_to_matrix, rotation_from_z
from app.ui.robot_meshes import MeshRobotDrawing
from tb_core.robot import RobotModel

TRAIL_POINTS = 300
ELLIPSOID_SCALE = 0.15  # m per unit singular value of the EE position Jacobian, for display only
CONE_HEIGHT = 0.2  # m, display only
CONE_MAX_HALF_ANGLE = 1.4  # rad: a wider cone would be a huge flat disc
CAMERA_OFFSET = np.array([1.0, -1.4, 1.1])  # from the look-at point, in units of the robot's reach
PANEL_SHIFT = 0.45  # of the reach: the look-at point's shift to the right of the robot
REPULSION_ARROW = 0.1  # m: the arrow's length when the scenario publishes a direction only


@dataclass(frozen=True)
class SceneExtras:
    """What the scene draws from the scenario-specific parts of a snapshot; None (or empty) when not published."""

    pointing_direction: np.ndarray | None  # the pointing task's desired EE z axis
    half_angle: float | None  # rad, the pointing cone's half-angle
    path: np.ndarray | None  # (N, 3) the desired path, when the scenario has one
    control_points: np.ndarray  # (K, 3) the paper's fixed control points on the robot
    critical: int  # index into control_points of the critical one; -1 for none
    witness: tuple[np.ndarray, np.ndarray] | None  # (robot point, obstacle point) of the minimum distance
    repulsion: np.ndarray | None  # (3,) the repulsion acceleration at the critical point


def scene_extras(snap: Snapshot) -> SceneExtras:
    """What the scene draws beyond the robot, from the snapshot's typed fields."""
    cps = snap.control_points
    return SceneExtras(
        pointing_direction=snap.pointing_direction, half_angle=snap.half_angle, path=snap.path,
        control_points=np.zeros((0, 3)) if cps is None else cps, critical=snap.active_cp - 1,
        witness=None if snap.witness is None or snap.witness_obstacle is None else (snap.witness,
                                                                                   snap.witness_obstacle),
        repulsion=snap.repulsion,
    )  # fmt: skip


class RobotDrawing:
    """Capsules of the URDF collision cylinders, placed from the snapshot's pinocchio configuration."""

    def __init__(self, scene: viser.SceneApi, snap: Snapshot) -> None:
        root = snap.root if snap.root in ("fixed", "planar", "freeflyer") else "fixed"
        self.robot = RobotModel.from_urdf(snap.urdf_path, root=root)  # type: ignore[arg-type]
        model = self.robot.model
        self.geom = pin.buildGeomFromUrdf(model, snap.urdf_path, pin.GeometryType.COLLISION)
        self.geom_data = self.geom.createData()
        self.handles = []
        for i, obj in enumerate(self.geom.geometryObjects):
            radius = float(getattr(obj.geometry, "radius", 0.03))
            length = 2.0 * float(getattr(obj.geometry, "halfLength", 0.0))
            mesh = trimesh.creation.capsule(height=length, radius=radius, count=[10, 10])
            color = (230, 180, 30) if i % 2 == 0 else (240, 130, 40)
            self.handles.append(scene.add_mesh_simple(f"/robot/g{i}", mesh.vertices, mesh.faces, color=color,
                                                      cast_shadow=False, receive_shadow=False))  # fmt: skip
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
        """Place the capsules; return the 3 x nv linear Jacobian of the EE (for the manipulability ellipsoid)."""
        self.robot.update(snap.q_pin)
        pin.updateGeometryPlacements(self.robot.model, self.robot.data, self.geom, self.geom_data)
        for handle, placement in zip(self.handles, self.geom_data.oMg, strict=True):
            handle.position = placement.translation
            handle.wxyz = matrix_to_quat(placement.rotation)
        return self.robot.frame(self.ee_frame).jacobian[:3]

    def remove(self) -> None:
        for h in self.handles:
            h.remove()


def _lowest_point(geom: pin.GeometryModel, geom_data: pin.GeometryData) -> float:
    """The lowest z of the capsules (along their local z, as pinocchio places them): where the floor grid goes."""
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
        self.handle.position = snap.ee_position
        self.handle.wxyz = matrix_to_quat(snap.ee_rotation)

    def remove(self) -> None:
        self.handle.remove()


class TargetMarker:
    """A red ball where the controller's target is, also in scenarios whose target cannot be dragged."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self.handle = scene.add_icosphere("/target_marker", radius=0.025, color=(220, 40, 40), cast_shadow=False)

    def update(self, snap: Snapshot) -> None:
        self.handle.position = snap.target_position

    def remove(self) -> None:
        self.handle.remove()


class Trails:
    """The EE's trail and the target's path: the scenario's own path if it publishes one, else the target's trail."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self.ee = scene.add_line_segments("/ee_trail", polyline(np.zeros((2, 3))), colors=(40, 120, 220),
                                          thickness=0.008)  # fmt: skip
        self.path = scene.add_line_segments("/path", polyline(np.zeros((2, 3))), colors=(220, 40, 40),
                                            thickness=0.006)  # fmt: skip
        self._ee_points: deque[np.ndarray] = deque(maxlen=TRAIL_POINTS)
        self._target_points: deque[np.ndarray] = deque(maxlen=TRAIL_POINTS)
        self._last_t: float | None = None

    def record(self, snap: Snapshot) -> None:
        """Add the snapshot's EE and target positions, once per simulated time."""
        if snap.t == self._last_t:
            return
        self._last_t = snap.t
        self._ee_points.append(snap.ee_position.copy())
        self._target_points.append(np.asarray(snap.target_position, dtype=float).copy())

    def clear(self) -> None:
        self._ee_points.clear()
        self._target_points.clear()
        self._last_t = None

    def update(self, path: np.ndarray | None) -> None:
        if len(self._ee_points) >= 2:
            self.ee.points = polyline(np.array(self._ee_points))
        points = path if path is not None else np.array(self._target_points)
        if len(points) >= 2:
            self.path.points = polyline(points)

    def remove(self) -> None:
        self.ee.remove()
        self.path.remove()


class ManipulabilityDrawing:
    """The EE velocity ellipse (planar robots) or ellipsoid (spatial ones), at the EE, scaled by ELLIPSOID_SCALE."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self.ellipse = scene.add_line_segments("/ellipse", polyline(np.zeros((2, 3))), colors=(60, 160, 60),
                                               thickness=0.008, visible=False)  # fmt: skip
        self.ellipsoid = scene.add_icosphere("/ellipsoid", radius=1.0, color=(60, 160, 60), opacity=0.35,
                                             subdivisions=2, cast_shadow=False, visible=False)  # fmt: skip

    def update(self, snap: Snapshot, J: np.ndarray) -> None:
        """`J` is the 3 x nv linear Jacobian of the EE."""
        if snap.root == "planar":
            # the EE velocity ellipse in the plane: J_xy J_xy^T (set-based paper, manipulability of the EE)
            w, V = np.linalg.eigh(J[:2] @ J[:2].T)
            s = np.linspace(0.0, 2 * np.pi, 49)
            axes = V * (ELLIPSOID_SCALE * np.sqrt(np.maximum(w, 0.0)))
            ring = (axes @ np.vstack((np.cos(s), np.sin(s)))).T
            pts = np.column_stack((ring, np.zeros(len(s)))) + snap.ee_position
            self.ellipse.points = polyline(pts)
            self.ellipse.visible = True
            self.ellipsoid.visible = False
        else:
            w, V = np.linalg.eigh(J @ J.T)
            if np.linalg.det(V) < 0:
                V[:, 0] = -V[:, 0]
            self.ellipsoid.position = snap.ee_position
            self.ellipsoid.wxyz = matrix_to_quat(V)
            self.ellipsoid.scale = tuple(float(x) for x in ELLIPSOID_SCALE * np.sqrt(np.maximum(w, 1e-8)))
            self.ellipsoid.visible = True
            self.ellipse.visible = False

    def remove(self) -> None:
        self.ellipse.remove()
        self.ellipsoid.remove()


class ProximityDrawing:
    """The control points, the critical pair (robot point to nearest obstacle point) and the repulsion arrow."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self.points = scene.add_point_cloud("/control_points", np.zeros((1, 3)), colors=(30, 30, 30),
                                            point_size=0.02, visible=False)  # fmt: skip
        self.critical = scene.add_line_segments("/critical", polyline(np.zeros((2, 3))), colors=(230, 0, 0),
                                                thickness=0.012, visible=False)  # fmt: skip
        self.repulsion = scene.add_arrows("/repulsion", np.zeros((1, 2, 3)), colors=(230, 0, 230),
                                          shaft_radius=0.004, head_radius=0.01, head_length=0.02,
                                          visible=False)  # fmt: skip

    def update(self, snap: Snapshot, extras: SceneExtras) -> None:
        C = extras.control_points
        self.points.visible = len(C) > 0
        if len(C):
            self.points.points = C
        # the witness pair (lwr-teleop), or the critical one of the paper's fixed control points and the nearest
        # obstacle centre
        pair = extras.witness
        if pair is None:
            O = np.array([o["position"] for o in snap.obstacles], dtype=float).reshape(-1, 3)
            crit = extras.critical
            if 0 <= crit < len(C) and len(O):
                pair = C[crit], O[int(np.argmin(np.linalg.norm(O - C[crit], axis=1)))]
        self.critical.visible = self.repulsion.visible = pair is not None
        if pair is not None:
            c, nearest = pair
            self.critical.points = polyline(np.array([c, nearest]))
            if extras.repulsion is not None:
                vec = extras.repulsion
            else:  # direction only: the magnitude is not published
                away = c - nearest
                vec = REPULSION_ARROW * away / (np.linalg.norm(away) or 1.0)
            self.repulsion.points = np.array([[c, c + vec]])

    def remove(self) -> None:
        for h in (self.points, self.critical, self.repulsion):
            h.remove()


class PointingCone:
    """The pointing task's cone at the EE, around its desired axis; rebuilt when the half-angle changes."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self.scene = scene
        self.handle: viser.MeshHandle | None = None
        self._half_angle = math.nan

    def update(self, snap: Snapshot, extras: SceneExtras, fallback_axis: np.ndarray) -> None:
        """`fallback_axis` is used when the scenario publishes no pointing direction (the target gizmo's z)."""
        half = extras.half_angle
        if half is None or snap.root == "planar":
            if self.handle is not None:
                self.handle.visible = False
            return
        if self.handle is None or half != self._half_angle:
            if self.handle is not None:
                self.handle.remove()
            mesh = trimesh.creation.cone(radius=CONE_HEIGHT * math.tan(min(half, CONE_MAX_HALF_ANGLE)),
                                         height=CONE_HEIGHT, sections=24)  # fmt: skip
            verts = np.array(mesh.vertices)
            verts[:, 2] = CONE_HEIGHT - verts[:, 2]  # apex at the origin, opening along +z
            self.handle = self.scene.add_mesh_simple("/cone", verts, mesh.faces, color=(250, 200, 60), opacity=0.35,
                                                     side="double", cast_shadow=False)  # fmt: skip
            self._half_angle = half
        axis = extras.pointing_direction if extras.pointing_direction is not None else fallback_axis
        self.handle.position = snap.ee_position
        self.handle.wxyz = matrix_to_quat(rotation_from_z(axis))
        self.handle.visible = True

    def remove(self) -> None:
        if self.handle is not None:
            self.handle.remove()
            self.handle = None
        self._half_angle = math.nan


class TargetGizmo:
    """The draggable target: a drag sends `set_target`; the snapshot moves it only while nobody drags it.

    The arrows stay along the world axes. On a 3-D arm a second, rotation-only gizmo on the target turns the pointing
    direction (its z axis); on the planar robot the gizmo's own yaw is the target heading.
    """

    def __init__(self, scene: viser.SceneApi, commands: Commands) -> None:
        self.scene = scene
        self.commands = commands
        self._dragging = False
        self._followed: tuple | None = None  # the snapshot's target the gizmo last followed
        self.handle = scene.add_transform_controls("/target", scale=0.3, visible=False)
        self.pointing: viser.TransformControlsHandle | None = None
        self.handle.on_update(self._on_drag)

    def rebuild(self, snap: Snapshot, extras: SceneExtras) -> None:
        """A new scenario: size, axes and visibility depend on the robot and on whether the target is movable."""
        planar = snap.root == "planar"
        movable = snap.controls.get("target", False)
        self.remove()
        self._followed = None
        self.handle = self.scene.add_transform_controls(
            "/target", scale=0.5 if planar else 0.25, active_axes=(True, True, not planar),
            disable_rotations=not planar, visible=movable, position=snap.target_position,
            wxyz=heading_to_quat(snap.target_heading) if snap.target_heading is not None else (1.0, 0.0, 0.0, 0.0),
        )  # fmt: skip
        self.handle.on_update(self._on_drag)
        if not planar and extras.pointing_direction is not None:
            self.pointing = self.scene.add_transform_controls(
                "/target/pointing", scale=0.15, disable_axes=True, disable_sliders=True, visible=movable,
                wxyz=matrix_to_quat(rotation_from_z(extras.pointing_direction)),
            )  # fmt: skip
            self.pointing.on_update(self._on_drag)

    def axis(self) -> np.ndarray:
        """The pointing direction the user is giving (the pointing gizmo's z axis)."""
        handle = self.pointing if self.pointing is not None else self.handle
        return quat_to_matrix(np.asarray(handle.wxyz))[:, 2]

    def update(self, snap: Snapshot, extras: SceneExtras) -> None:
        """Follow targets set elsewhere (API, other browsers); the heading or pointing direction too.

        Only a change of the snapshot's target moves the gizmo, never a difference from it: a browser's drag moves
        the gizmo before its callback marks the drag, and a frame in between must not pull it back.
        """
        target = (tuple(snap.target_position), snap.target_heading,
                  None if extras.pointing_direction is None else tuple(extras.pointing_direction))  # fmt: skip
        if self._dragging or not self.handle.visible or target == self._followed:
            return
        self._followed = target
        if np.linalg.norm(np.asarray(self.handle.position) - snap.target_position) > 1e-6:
            self.handle.position = snap.target_position
        if snap.target_heading is not None:
            _follow_rotation(self.handle, heading_to_quat(snap.target_heading))
        direction = extras.pointing_direction
        if self.pointing is not None and direction is not None and float(np.dot(self.axis(), direction)) < 1 - 1e-9:
            _follow_rotation(self.pointing, matrix_to_quat(rotation_from_z(extras.pointing_direction)))

    def _on_drag(self, event: viser.TransformControlsEvent) -> None:
        phase = getattr(event, "phase", "update")
        if phase == "start":
            self._dragging = True
        pos = np.asarray(self.handle.position, dtype=float)
        if self.commands.snapshot.root == "planar":
            R = quat_to_matrix(np.asarray(self.handle.wxyz))
            self.commands.send(event.client, "set_target", position=[float(pos[0]), float(pos[1])],
                               heading=float(math.atan2(R[1, 0], R[0, 0])))  # fmt: skip
        else:
            direction = None if self.pointing is None else self.axis().tolist()
            self.commands.send(event.client, "set_target", position=pos.tolist(), direction=direction)
        if phase == "end":
            self._dragging = False

    def remove(self) -> None:
        if self.pointing is not None:
            self.pointing.remove()
            self.pointing = None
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
        self.proximity = ProximityDrawing(scene)
        self.cone = PointingCone(scene)
        self.target = TargetGizmo(scene, commands)

    def new_scenario(self, snap: Snapshot) -> RobotDrawing | MeshRobotDrawing:
        """Draw the scenario's robot (returned), forget the trails and rebuild the target gizmo."""
        if self.robot is not None:
            self.robot.remove()
        # an arm from a URDF is drawn with its meshes (app/ui/robot_meshes.py), the papers' robots as capsules
        self.robot = RobotDrawing(self.scene, snap) if snap.robot_source is None else \
            MeshRobotDrawing(self.scene, self.gui, snap)  # fmt: skip
        self.trails.clear()
        self.target.rebuild(snap, scene_extras(snap))
        return self.robot

    def record(self, snap: Snapshot) -> None:
        self.trails.record(snap)

    def update(self, snap: Snapshot) -> None:
        assert self.robot is not None, "new_scenario() first"
        extras = scene_extras(snap)
        J = self.robot.update(snap)
        self.ee_frame.update(snap)
        self.target_marker.update(snap)
        self.target.update(snap, extras)
        self.trails.update(extras.path)
        self.manipulability.update(snap, J)
        self.proximity.update(snap, extras)
        self.cone.update(snap, extras, self.target.axis())

    def remove(self) -> None:
        parts = (self.ee_frame, self.target_marker, self.trails, self.manipulability, self.proximity, self.cone,
                 self.target)  # fmt: skip
        for part in (*parts, *((self.robot,) if self.robot is not None else ())):
            part.remove()
        self.robot = None
