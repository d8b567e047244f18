"""The pointing cone at the end effector, with its two handles: rings at the apex turn its axis (the pointing task's
desired direction z_d, TPM paper eqs. 16-21) and an arrow on its rim sets its half-angle (`<task>.half_angle_deg`).

The axis is sent as `set_target`'s direction (the target gizmo keeps the position), the half-angle as `set_params`,
the same commands as the API and the panel's number field: the field and the cone follow each other through the
session's snapshots.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import trimesh
import viser

from app.state_block import Snapshot
from app.ui.commands import Commands
from app.ui.deadband import place
from app.ui.geometry import matrix_to_quat, quat_to_matrix, rotation_from_z
from app.ui.param_handle import ParamHandle, param_value

CONE_HEIGHT = 0.2  # m, display only: the rim handle slides on the circle at this height above the apex
CONE_MAX_HALF_ANGLE = 80.0  # deg: the widest cone drawn and dragged (a wider one is a huge flat disc)
HALF_ANGLE_STEP = 0.5  # deg: a drag sets whole half degrees
COLOR = (250, 200, 60)
# the rings' size (m): their radius, 0.65 of it, clears the target gizmo's plane squares (at most 0.09 m from its
# centre), which sit on the apex once the EE has reached the target
TURN_SCALE = 0.3


def pointing_task(snap: Snapshot) -> str | None:
    """The name of the pointing task the controller shows (its first of kind pointing), None without one."""
    return next((e["name"] for e in snap.stack if e.get("kind") == "pointing"), None)


def turned_to(R: np.ndarray, z: np.ndarray) -> np.ndarray:
    """`R` turned by the smallest rotation that takes its z axis to `z`: the rim handle keeps its side of the cone
    while the axis turns."""
    z = np.asarray(z, dtype=float) / (np.linalg.norm(z) or 1.0)
    return pin.Quaternion.FromTwoVectors(R[:, 2], z).matrix() @ R


def rim_position(half_angle_deg: float) -> np.ndarray:
    """Where the rim handle sits in the cone's frame (apex at the origin, axis +z) for a half-angle."""
    half = math.radians(min(max(half_angle_deg, 0.0), CONE_MAX_HALF_ANGLE))
    return np.array([CONE_HEIGHT * math.tan(half), 0.0, CONE_HEIGHT])


def rim_half_angle(position: np.ndarray) -> float:
    """The half-angle (deg, in HALF_ANGLE_STEP steps) that a rim handle dragged to `position` means."""
    deg = math.degrees(math.atan2(max(float(position[0]), 0.0), CONE_HEIGHT))
    return round(min(deg, CONE_MAX_HALF_ANGLE) / HALF_ANGLE_STEP) * HALF_ANGLE_STEP


class PointingCone:
    """`/cone` at the EE holds the turn gizmo and `/cone/axis` (the axis's rotation), which holds the cone mesh
    (a unit cone scaled to the half-angle) and the rim handle. While a handle is dragged the cone stays where the
    drag started, so that the handle does not move under the pointer.

    The two handles show only while the page's "Drag handles" switch is on (app/ui/handle_switch.py): at the EE
    they would cover the target gizmo, which is always there."""

    def __init__(self, scene: viser.SceneApi, commands: Commands) -> None:
        self.scene = scene
        self.commands = commands
        mesh = trimesh.creation.cone(radius=1.0, height=1.0, sections=32)
        self._verts, self._faces = np.array(mesh.vertices), np.array(mesh.faces)
        self._verts[:, 2] = 1.0 - self._verts[:, 2]  # apex at the origin, opening along +z
        # `/cone` lives as long as the page, hidden without a cone: a top-level node removed at a scenario switch
        # makes viser's client log "(OK) Attempted to update attributes of non-existent node" (its scene tree
        # table's row outlives the node); the parts below it come and go with the pointing task
        self.frame = scene.add_frame("/cone", show_axes=False, visible=False)
        self._parts: list[viser.SceneNodeHandle] = []
        self.turn: viser.TransformControlsHandle | None = None
        self.rim: ParamHandle | None = None
        self._R = np.eye(3)  # the axis frame's rotation, z the pointing direction
        self._turn_dragging = False
        self._followed: tuple | None = None  # the (direction, half-angle) the drawing last followed
        self._handles_shown = False
        self._turn_movable = False

    @staticmethod
    def key(snap: Snapshot) -> tuple:
        return (
            pointing_task(snap),
            snap.root == "planar",
            snap.controls.get("target", False),
            snap.controls.get("params", False),
        )

    def rebuild(self, snap: Snapshot) -> None:
        self._clear()
        task = pointing_task(snap)
        shown = task is not None and snap.root != "planar"
        if self.frame.visible != shown:
            self.frame.visible = shown
        if task is None or not shown:
            return
        scene = self.scene
        direction = snap.pointing_direction
        self._R = np.eye(3) if direction is None else rotation_from_z(direction)
        self._turn_dragging, self._followed = False, None
        self.frame.position = snap.ee_position
        self.axis = scene.add_frame("/cone/axis", show_axes=False)
        self.mesh = scene.add_mesh_simple(
            "/cone/axis/mesh",
            self._verts,
            self._faces,
            color=COLOR,
            opacity=0.35,
            side="double",
            cast_shadow=False,
            receive_shadow=False,
        )
        self.rim = ParamHandle(
            scene,
            "/cone/axis/rim",
            self.commands,
            f"{task}.half_angle_deg",
            rim_position,
            rim_half_angle,
            scale=0.08,
            movable=snap.controls.get("params", False),
            shown=self._handles_shown,
        )
        self._turn_movable = snap.controls.get("target", False)
        self.turn = scene.add_transform_controls(
            "/cone/turn",
            scale=TURN_SCALE,
            disable_axes=True,
            disable_sliders=True,
            visible=self._turn_movable and self._handles_shown,
            depth_test=False,
        )
        self.turn.on_update(self._on_turn)
        self._parts = [self.axis, self.mesh]
        self.update(snap)

    def update(self, snap: Snapshot) -> None:
        if self.rim is None or self.turn is None:
            return
        direction, half = snap.pointing_direction, snap.half_angle
        if direction is None or half is None:
            return
        if not (self._turn_dragging or self.rim.dragging):
            place(self.frame, snap.ee_position)
        followed = (tuple(direction), half)
        if followed != self._followed:
            self._followed = followed
            self._R = turned_to(self._R, direction)
            wxyz = matrix_to_quat(self._R)
            self.axis.wxyz = wxyz
            if not self._turn_dragging:
                self.turn.wxyz = wxyz
            radius = CONE_HEIGHT * math.tan(min(half, math.radians(CONE_MAX_HALF_ANGLE)))
            self.mesh.scale = (max(radius, 1e-4), max(radius, 1e-4), CONE_HEIGHT)
        value = param_value(snap, self.rim.param)
        if value is not None:
            self.rim.update(value)

    def show_handles(self, shown: bool) -> None:
        """Show or hide the rings and the rim arrow (each only where what it sets is movable)."""
        self._handles_shown = shown
        if self.rim is not None:
            self.rim.show(shown)
        if self.turn is not None and self.turn.visible != (self._turn_movable and shown):
            self.turn.visible = self._turn_movable and shown

    def _on_turn(self, event: viser.TransformControlsEvent) -> None:
        """A turn of the rings: the gizmo's z axis is the new pointing direction, the target keeps its position."""
        if event.phase == "start":
            self._turn_dragging = True
        assert self.turn is not None
        direction = quat_to_matrix(np.asarray(self.turn.wxyz))[:, 2]
        target = np.asarray(self.commands.snapshot.target_position, dtype=float)
        self.commands.send_target(event.client, target.tolist(), direction=direction.tolist())
        if event.phase == "end":
            self._turn_dragging = False
            self._followed = None  # the next frame shows the direction that holds

    def remove(self) -> None:
        self._clear()
        self.frame.remove()

    def _clear(self) -> None:
        """Remove the parts of the last build, keeping `/cone`."""
        if self.turn is not None:
            self.turn.remove()
            self.turn = None
        if self.rim is not None:
            self.rim.remove()
            self.rim = None
        for part in reversed(self._parts):
            part.remove()
        self._parts = []
