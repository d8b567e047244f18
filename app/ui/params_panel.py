"""The Parameters folder: one widget per live parameter of the scenario, typed from the parameter's value."""

from __future__ import annotations

import math
from typing import Any

import viser

from app.session import Snapshot
from app.ui.commands import Commands


class ParamsPanel:
    """Reads `snap.params` (names, values) and `snap.param_choices`; a change sends `set_params` for one name."""

    def __init__(self, gui: viser.GuiApi, commands: Commands) -> None:
        self.gui = gui
        self.commands = commands
        self.folder = gui.add_folder("Parameters", expand_by_default=False)
        self._widgets: dict[str, Any] = {}
        self._shown: dict[str, Any] = {}  # the snapshot's value each widget last followed

    @staticmethod
    def key(snap: Snapshot) -> tuple[str, ...]:
        return tuple(sorted(snap.params))

    def rebuild(self, snap: Snapshot) -> None:
        self._clear()
        gui = self.gui
        with self.folder:
            for name, value in snap.params.items():
                if isinstance(value, bool):
                    handle: Any = gui.add_checkbox(name, initial_value=value)
                elif name.startswith("half_angle"):
                    top = 90.0 if name.endswith("deg") else math.pi / 2
                    handle = gui.add_slider(name, min=0.0, max=top, step=top / 180, initial_value=float(value))
                elif isinstance(value, int | float):
                    handle = gui.add_number(name, initial_value=float(value), step=0.001)
                elif isinstance(value, str):
                    options = tuple(dict.fromkeys((value, *snap.param_choices.get(name, ()))))
                    handle = gui.add_dropdown(name, options, initial_value=value)
                else:
                    continue
                handle.on_update(lambda event, name=name, handle=handle: self._set(event, name, handle))
                self._widgets[name] = handle
                self._shown[name] = value

    def update(self, snap: Snapshot) -> None:
        """Show changes made elsewhere (API, other browsers): a change of the snapshot's value, never a difference
        from it. A browser's choice differs from the snapshot until its command is applied; writing the old value
        back would undo it on the page, and reach widgets that the new controller's panel is about to remove."""
        for name, handle in self._widgets.items():
            value = snap.params.get(name)
            if value is None or value == self._shown.get(name):
                continue
            self._shown[name] = value
            if handle.value != value:
                handle.value = value  # its callback sees client None: no command

    def remove(self) -> None:
        self._clear()
        self.folder.remove()

    def _clear(self) -> None:
        for handle in self._widgets.values():
            handle.remove()
        self._widgets, self._shown = {}, {}

    def _set(self, event: viser.GuiEvent, name: str, handle: Any) -> None:
        """A browser's change only: `update` sets values from an older snapshot than `commands.snapshot`, and
        sending those would apply one controller's solver or level to another after a controller switch."""
        if event.client is None:
            return
        value = handle.value
        current = self.commands.snapshot.params.get(name)
        if value == current:
            return
        if not self.commands.send(event.client, "set_params", values={name: value}):
            self.commands.show(lambda: setattr(handle, "value", current))  # rejected: show the value that holds
