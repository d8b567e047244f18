"""Obstacles: a sphere and a gizmo per obstacle in the scene, and the Obstacles folder to add, resize and remove.

The spheres are solid blue and drawn at their radius; only the selected obstacle shows its arrows (a click on a
sphere selects it, as the folder's dropdown does), sized to the sphere, so that no gizmo hides what it moves.
"""

from __future__ import annotations

import numpy as np
import viser

from app.state_block import Snapshot
from app.ui.commands import Commands

NEW_OBSTACLE_OFFSET = np.array([0.0, 0.0, 0.25])  # m above the target: near the robot, not on the target
MIN_DRAWN_RADIUS = 0.015  # m: point obstacles (radius 0) stay visible
NONE = "none"  # the dropdown's choice of no obstacle: no arrows shown
COLOR, SELECTED_COLOR = (50, 90, 210), (40, 170, 255)


def gizmo_scale(radius: float) -> float:
    """The arrows' length (m): beyond the sphere, and not much larger than it."""
    return max(0.1, 3.0 * radius)


class ObstaclePanel:
    """The folder is visible only where obstacles are movable; elsewhere the spheres stay put, without arrows."""

    def __init__(self, gui: viser.GuiApi, scene: viser.SceneApi, commands: Commands) -> None:
        self.scene = scene
        self.commands = commands
        self.folder = gui.add_folder("Obstacles", expand_by_default=False)
        with self.folder:
            # two fields: the radius of an obstacle still to add is not the radius of the one selected
            self.select = gui.add_dropdown("Selected obstacle", (NONE,), hint="or click an obstacle in the view")
            self.radius = gui.add_number(
                "Selected obstacle radius (m)", initial_value=0.05, min=0.005, max=1.0, step=0.005
            )
            remove = gui.add_button("Remove obstacle")
            self.new_radius = gui.add_number(
                "New obstacle radius (m)", initial_value=0.05, min=0.005, max=1.0, step=0.005
            )
            add = gui.add_button("Add obstacle")
        add.on_click(self._add)
        remove.on_click(self._remove)
        self.radius.on_update(self._resize)
        self.select.on_update(self._on_select)
        self._gizmos: dict[str, viser.TransformControlsHandle] = {}
        self._spheres: dict[str, viser.IcosphereHandle] = {}
        self._radii: dict[str, float] = {}  # the radius each sphere shows
        self._with_arrows: str | None = None  # the obstacle whose arrows show
        self._dragging: set[str] = set()
        self._shown: tuple[str, float] | None = None  # the (selected obstacle, radius) the radius field last followed

    @staticmethod
    def key(snap: Snapshot) -> tuple[str, ...]:
        return tuple(str(o.get("id")) for o in snap.obstacles)

    def rebuild(self, snap: Snapshot) -> None:
        self._clear()
        self._shown = None
        movable = snap.controls.get("obstacles", False)
        for obs in snap.obstacles:
            oid = str(obs.get("id"))
            radius = max(float(obs.get("radius", 0.0)), MIN_DRAWN_RADIUS)
            # the arrows are hidden by disabling them: a hidden gizmo would hide its sphere too
            gizmo = self.scene.add_transform_controls(
                f"/obstacles/{oid}",
                scale=gizmo_scale(radius),
                disable_rotations=True,
                disable_sliders=True,
                disable_axes=True,
                position=np.asarray(obs["position"], dtype=float),
                fixed=not movable,
            )
            sphere = self.scene.add_icosphere(
                f"/obstacles/{oid}/sphere", radius=1.0, scale=radius, color=COLOR, cast_shadow=False
            )
            if movable:
                gizmo.on_update(lambda event, oid=oid: self._on_drag(event, oid))
                sphere.on_click(lambda event, oid=oid: self._on_click(event, oid))
            self._gizmos[oid], self._spheres[oid], self._radii[oid] = gizmo, sphere, radius
        self.select.options = (NONE, *self._gizmos)
        self.folder.visible = movable

    def update(self, snap: Snapshot) -> None:
        """Follow obstacles moved or resized elsewhere (API, other browsers), except the ones being dragged here;
        show the selected obstacle's arrows."""
        self._show_selected(snap)
        self._show_arrows()
        for obs in snap.obstacles:
            oid = str(obs.get("id"))
            gizmo = self._gizmos.get(oid)
            if gizmo is None:
                continue
            if oid not in self._dragging:
                p = np.asarray(obs["position"], dtype=float)
                if np.linalg.norm(np.asarray(gizmo.position) - p) > 1e-6:
                    gizmo.position = p
            radius = max(float(obs.get("radius", 0.0)), MIN_DRAWN_RADIUS)
            if radius != self._radii[oid]:
                self._radii[oid] = radius
                self._spheres[oid].scale = radius
                gizmo.scale = gizmo_scale(radius)

    def _show_arrows(self) -> None:
        chosen = self.select.value if self.select.value in self._gizmos else None
        if chosen == self._with_arrows:
            return
        for oid, on in ((self._with_arrows, False), (chosen, True)):
            if oid is not None and oid in self._gizmos:
                self._gizmos[oid].disable_axes = not on
                self._spheres[oid].color = SELECTED_COLOR if on else COLOR
        self._with_arrows = chosen

    def remove(self) -> None:
        self._clear()
        self.folder.remove()

    def _clear(self) -> None:
        for sphere in self._spheres.values():
            sphere.remove()
        for gizmo in self._gizmos.values():
            gizmo.remove()
        self._gizmos, self._spheres, self._radii, self._with_arrows = {}, {}, {}, None

    def deselect(self) -> None:
        """No obstacle selected (on viser's event loop); its callback sees client None: no command."""
        self.select.value = NONE

    def _on_click(self, _: viser.SceneNodePointerEvent, oid: str) -> None:
        """A click on a sphere selects its obstacle (its callback sees client None: no command)."""
        self.commands.show(lambda: setattr(self.select, "value", oid))

    async def _on_select(self, _: viser.GuiEvent) -> None:
        # async: viser runs it on its loop in message order, so a radius typed right after the choice is not
        # overwritten by the chosen obstacle's radius
        self._show_selected(self.commands.snapshot)
        self._show_arrows()

    def _show_selected(self, snap: Snapshot) -> None:
        """The radius field follows a new selection or a new radius of the selected obstacle, never a difference
        from it: a typed radius differs until its command is applied, and writing the old one back would undo it.
        Its callback sees client None: no command."""
        current = {str(o.get("id")): o for o in snap.obstacles}
        chosen = current.get(self.select.value)
        if chosen is None:
            return
        shown = (self.select.value, float(chosen.get("radius", 0.0)))
        if shown == self._shown:
            return
        self._shown = shown
        if abs(shown[1] - self.radius.value) > 1e-9:
            self.radius.value = shown[1]

    def _on_drag(self, event: viser.TransformControlsEvent, oid: str) -> None:
        phase = getattr(event, "phase", "update")
        if phase == "start":
            self._dragging.add(oid)
        gizmo = self._gizmos.get(oid)
        if gizmo is not None:
            if self.select.value != oid:
                self.commands.show(lambda: setattr(self.select, "value", oid))
            self.commands.send(event.client, "move_obstacle", id=oid, position=np.asarray(gizmo.position).tolist())
        if phase == "end":
            self._dragging.discard(oid)

    def _resize(self, event: viser.GuiEvent) -> None:
        if event.client is None:  # set from code to show the selected obstacle
            return
        chosen = self.select.value
        current = {str(o.get("id")): o for o in self.commands.snapshot.obstacles}
        if chosen in current and abs(float(current[chosen].get("radius", 0.0)) - self.radius.value) > 1e-9:
            self.commands.send(event.client, "move_obstacle", id=chosen, position=None, radius=float(self.radius.value))

    def _add(self, event: viser.GuiEvent) -> None:
        position = np.asarray(self.commands.snapshot.target_position, dtype=float) + NEW_OBSTACLE_OFFSET
        self.commands.send(
            event.client, "add_obstacle", position=position.tolist(), radius=float(self.new_radius.value)
        )

    def _remove(self, event: viser.GuiEvent) -> None:
        chosen = self.select.value
        if chosen in self._gizmos:
            self.commands.send(event.client, "remove_obstacle", id=chosen)
