"""The "Compare with..." panel: turns the ghost controller on with a preset or typed overrides, off again, shows
a refusal where it was asked, and reads out how far the ghost is from the robot."""

from __future__ import annotations

import json
import logging
from typing import Any

import viser

from app.session import SessionError, Snapshot
from app.ui.commands import SLOW_TIMEOUT, Commands

log = logging.getLogger(__name__)

OFF = "off"
TYPED = "the overrides typed below"
DISTANCES = 3  # the preset's number of distances the avoidance takes (schema: `distances`)


def presets(snap: Snapshot) -> dict[str, dict[str, Any]]:
    """Label -> overrides: the robot's own configuration, each other controller, each other solver of the robot's
    controller, the avoidance on DISTANCES distances, and each task but the target's disabled."""
    active = snap.controller
    out: dict[str, dict[str, Any]] = {}
    controllers = snap.param_choices.get("controller", ())
    same = {"controller": active} if controllers else {}
    out["the same as the robot"] = same
    for name in controllers:
        if name != active:
            out[f"controller {name}"] = {"controller": name}
    for solver in snap.param_choices.get("solver", ()):
        if solver != snap.params.get("solver"):
            out[f"solver {solver}"] = {**same, f"controllers.{active}.solver": solver}
    entries = {e["name"]: e for e in snap.stack}
    if any(e["kind"] == "avoidance" for e in entries.values()) and snap.params.get("distances", 1) != DISTANCES:
        out[f"{DISTANCES} distances"] = {**same, f"controllers.{active}.distances": DISTANCES}
    for name, entry in entries.items():
        if entry["kind"] not in ("position", "planar_pose") and entry.get("enabled", True):
            out[f"without {name}"] = {**same, f"controllers.{active}.stack.{name}.enabled": False}
    return out


def parse_overrides(text: str) -> dict[str, Any]:
    """`KEY=VALUE KEY=VALUE` (values in JSON where they parse as JSON, else names) as overrides; ValueError naming
    an item without `=`."""
    out: dict[str, Any] = {}
    for item in text.split():
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"{item!r}: write KEY=VALUE (for example controller=set-based)")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


class GhostPanel:
    def __init__(self, gui: viser.GuiApi, commands: Commands) -> None:
        self.commands = commands
        self._presets: dict[str, dict[str, Any]] = {}
        with gui.add_folder("Compare with...", expand_by_default=False):
            self.choice = gui.add_dropdown(
                "Ghost",
                options=(OFF,),
                initial_value=OFF,
                hint="a second controller run beside the robot from its state, on its targets and obstacles",
            )
            self.typed = gui.add_text(
                "Overrides", initial_value="", hint="KEY=VALUE ... as `tb-demo run --set` takes them"
            )
            self.compare = gui.add_button("Compare with these overrides")
            self.readout = gui.add_markdown("No ghost.")
            self.error = gui.add_markdown("")
        self.choice.on_update(self._on_choice)
        self.compare.on_click(self._on_compare)

    @staticmethod
    def key(snap: Snapshot) -> Any:
        return (snap.scenario, snap.controller, tuple(e["name"] for e in snap.stack), snap.params.get("solver"))

    def rebuild(self, snap: Snapshot) -> None:
        self._presets = presets(snap)
        options = (OFF, *self._presets, TYPED)
        if tuple(self.choice.options) != options:
            self.choice.options = options

    def _on_choice(self, event: viser.GuiEvent) -> None:
        if event.client is None:  # set from code (new options that lack the value): no one chose it
            return
        label = self.choice.value
        if label == OFF:
            self._send(event.client, "ghost_off", {})
        elif label == TYPED:
            self._on_compare(event)
        elif label in self._presets:
            self._send(event.client, "ghost", {"overrides": self._presets[label]})

    def _on_compare(self, event: viser.GuiEvent) -> None:
        try:
            overrides = parse_overrides(self.typed.value)
        except ValueError as exc:
            self._refused(str(exc))
            return
        self._send(event.client, "ghost", {"overrides": overrides})

    def _send(self, client: viser.ClientHandle | None, op: str, kwargs: dict[str, Any]) -> None:
        """The command; a refusal (the field named) shows under the readout, and nothing changed."""
        if not self.commands.may_drive():
            self.commands.send(client, op, **kwargs)  # says why a viewer's page sends nothing
            return
        try:
            self.commands.session.call(op, timeout=SLOW_TIMEOUT, **kwargs)
        except (ValueError, SessionError) as exc:
            log.info("ghost %s refused: %s", op, exc)
            self._refused(str(exc))
            return
        self.commands.show(lambda: setattr(self.error, "content", ""))

    def _refused(self, message: str) -> None:
        text = f"**Refused:** {message}"
        self.commands.show(lambda: setattr(self.error, "content", text))

    def update(self, snap: Snapshot) -> None:
        ghost = snap.ghost
        if ghost is None:
            text = "No ghost."
        else:
            overrides = " ".join(f"`{k}={json.dumps(v)}`" for k, v in ghost.overrides.items()) or "none"
            text = (
                f"Ghost ({ghost.controller}; overrides {overrides}): EE {ghost.ee_gap * 1e3:.1f} mm and joints "
                f"{ghost.joint_gap:.3f} rad from the robot"
            )
            if ghost.fault:
                text += f"; its step failed: {ghost.fault}"
        if self.readout.content != text:
            self.readout.content = text
