"""The Parameters folder: one widget per live parameter of the scenario, typed from the parameter's value."""

from __future__ import annotations

import math
from typing import Any

import viser

from app.state_block import Snapshot
from app.ui.commands import Commands


def widget_spec(name: str, value: Any, snap: Snapshot) -> tuple | None:
    """The widget a parameter gets, typed from its value: ("checkbox",), ("slider", top), ("number",) or
    ("dropdown", options sorted, whichever is chosen); None for a value no widget shows."""
    if isinstance(value, bool):
        return ("checkbox",)
    if name.startswith("half_angle"):
        return ("slider", 90.0 if name.endswith("deg") else math.pi / 2)
    if isinstance(value, int | float):
        return ("number",)
    if isinstance(value, str):
        return ("dropdown", tuple(sorted(dropdown_options(name, value, snap))))
    return None


def dropdown_options(name: str, value: str, snap: Snapshot) -> tuple[str, ...]:
    """A string parameter's options: its value first, then the other allowed values."""
    return tuple(dict.fromkeys((value, *snap.param_choices.get(name, ()))))


class ParamsPanel:
    """Reads `snap.params` (names, values) and `snap.param_choices`; a change sends `set_params` for one name."""

    def __init__(self, gui: viser.GuiApi, commands: Commands) -> None:
        self.gui = gui
        self.commands = commands
        self.folder = gui.add_folder("Parameters", expand_by_default=False)
        self._widgets: dict[str, Any] = {}
        self._shown: dict[str, Any] = {}  # the snapshot's value each widget last followed
        self._specs: dict[str, tuple] = {}  # the kind of widget each parameter has (`widget_spec`)

    @staticmethod
    def key(snap: Snapshot) -> tuple[str, ...]:
        return tuple(sorted(snap.params))

    def rebuild(self, snap: Snapshot) -> None:
        """Widgets for a new set of parameters (a scenario, a controller). A parameter that stays, of the same kind,
        keeps its widget: the controller dropdown that was just used, and the solver and level the two controllers
        share, are not removed at a controller switch (removing a widget the browser is still updating makes it log
        "Tried to update non-existent component")."""
        specs = {name: spec for name, value in snap.params.items() if (spec := widget_spec(name, value, snap))}
        for name in [n for n, handle in self._widgets.items() if self._specs.get(n) != specs.get(n)]:
            self._widgets.pop(name).remove()
            self._shown.pop(name, None)
        for order, (name, spec) in enumerate(specs.items()):
            value = snap.params[name]
            handle = self._widgets.get(name)
            if handle is None:
                with self.folder:
                    handle = self._widgets[name] = self._add(name, value, spec, float(order), snap)
                handle.on_update(lambda event, name=name, handle=handle: self._set(event, name, handle))
            else:
                if handle.order != order:
                    handle.order = float(order)
                if handle.value != value:
                    handle.value = value  # its callback sees client None: no command
            self._shown[name] = value
        self._specs = specs

    def _add(self, name: str, value: Any, spec: tuple, order: float, snap: Snapshot) -> Any:
        gui, kind = self.gui, spec[0]
        if kind == "checkbox":
            return gui.add_checkbox(name, initial_value=value, order=order)
        if kind == "slider":
            top = spec[1]
            return gui.add_slider(name, min=0.0, max=top, step=top / 180, initial_value=float(value), order=order)
        if kind == "number":
            return gui.add_number(name, initial_value=float(value), step=0.001, order=order)
        return gui.add_dropdown(name, dropdown_options(name, value, snap), initial_value=value, order=order)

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
        self._widgets, self._shown, self._specs = {}, {}, {}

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
