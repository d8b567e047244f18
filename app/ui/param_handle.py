"""A scene handle for one live parameter: an arrow that slides along its parent's x axis and sends `set_params`.

The handle follows a change of the snapshot's value, never a difference from it (a drag moves the handle before
its command is applied); after a drag it goes back to the value that holds, so a rejected or rounded value shows
as the session has it. The session validates, as for the number field, and the browser that dragged sees a
rejection; after one, the drag sends nothing more until its release sends the final value.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import viser

from app.state_block import Snapshot
from app.ui.commands import Commands


class ParamHandle:
    """`position(value)` places the handle (in its parent's frame) for a value; `value(position)` reads the value
    a dragged position means, rounded to what the parameter's number field steps by."""

    def __init__(
        self,
        scene: viser.SceneApi,
        name: str,
        commands: Commands,
        param: str,
        position: Callable[[float], np.ndarray],
        value: Callable[[np.ndarray], float],
        *,
        scale: float,
        movable: bool,
        shown: bool = True,
    ) -> None:
        self.commands = commands
        self.movable = movable
        self.param = param
        self._position, self._value = position, value
        self._dragging = False
        self._rejected = False  # a command of this drag was rejected: the rest of the drag sends none
        self._followed: float | None = None  # the snapshot's value the handle last followed
        self.handle = scene.add_transform_controls(
            name,
            scale=scale,
            active_axes=(True, False, False),
            disable_rotations=True,
            disable_sliders=True,
            visible=movable and shown,
            depth_test=False,
        )
        self.handle.on_update(self._on_drag)

    @property
    def dragging(self) -> bool:
        return self._dragging

    def show(self, shown: bool) -> None:
        """Show the handle (where the parameter is movable) or hide it."""
        visible = self.movable and shown
        if self.handle.visible != visible:
            self.handle.visible = visible

    def update(self, value: float) -> None:
        """Follow the parameter's value `value` (from a snapshot) unless it is being dragged."""
        if self._dragging or value == self._followed:
            return
        self._followed = value
        p = self._position(value)
        if np.linalg.norm(np.asarray(self.handle.position) - p) > 1e-6:
            self.handle.position = p

    def _on_drag(self, event: viser.TransformControlsEvent) -> None:
        if event.phase == "start":
            self._dragging, self._rejected = True, False
        value = self._value(np.asarray(self.handle.position, dtype=float))
        current = param_value(self.commands.snapshot, self.param)
        if current is not None and value != current and (not self._rejected or event.phase == "end"):
            self._rejected = not self.commands.send(event.client, "set_params", values={self.param: value})
        if event.phase == "end":
            self._dragging = False
            self._followed = None
            held = param_value(self.commands.snapshot, self.param)
            if held is not None:  # at once: a paused loop draws no frame until its next command
                self.commands.show(lambda: self.update(held))

    def remove(self) -> None:
        self.handle.remove()


def param_value(snap: Snapshot, param: str) -> float | None:
    """A numeric parameter's value in a snapshot (None when absent or not a number)."""
    value = snap.params.get(param)
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else None
