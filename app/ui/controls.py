"""The run controls at the top of the panel: scenario, Run/Pause/Step/Reset, speed and the trace download."""

from __future__ import annotations

import logging

import viser

from app.state_block import Snapshot
from app.transport import SessionError
from app.ui.commands import SLOW_TIMEOUT, Commands
from tb_core.scenario import files as scenarios
from tb_core.scenario.files import is_interactive
from tb_core.scenario.trace import rows_to_csv

log = logging.getLogger(__name__)

SPEED_MIN, SPEED_MAX = 0.1, 4.0  # the slider's range, inside the session's own limits


def run_pause_enabled(snap: Snapshot) -> tuple[bool, bool]:
    """Whether Run and Pause can change anything: Run a paused run, Pause a running one. A finished run is paused
    and has nothing left to run (Reset starts it again)."""
    return snap.paused and not snap.finished, not snap.paused


class Controls:
    """Widgets that drive the session loop itself, whatever the scenario."""

    def __init__(self, gui: viser.GuiApi, commands: Commands) -> None:
        self.commands = commands
        snap = commands.snapshot
        names = scenarios.scenario_names()
        ordered = [n for n in names if is_interactive(n)] + [n for n in names if not is_interactive(n)]
        self.scenario = gui.add_dropdown("Scenario", ordered, initial_value=snap.scenario)

        @self.scenario.on_update
        def _(event: viser.GuiEvent) -> None:
            # client None: set from code to show a snapshot, not a choice (also below and in every panel)
            if event.client is not None and self.scenario.value != commands.snapshot.scenario:
                commands.send(event.client, "scenario", name=self.scenario.value)

        # Run and Pause show the run state from the page alone: the one that would change nothing is disabled
        # (greyed), the other keeps its colour
        run, pause = run_pause_enabled(snap)
        self.run = gui.add_button("Run", color="green", hint="run the control loop", disabled=not run)
        self.pause = gui.add_button("Pause", color="orange", hint="pause the control loop", disabled=not pause)
        for button, op in ((self.run, "resume"), (self.pause, "pause")):
            button.on_click(lambda event, op=op: commands.send(event.client, op))
        for label, op in (("Step", "step"), ("Reset", "reset")):
            gui.add_button(label).on_click(lambda event, op=op: commands.send(event.client, op))
        self.speed = gui.add_slider("Speed", min=SPEED_MIN, max=SPEED_MAX, step=0.1, initial_value=1.0)

        @self.speed.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None and abs(self.speed.value - commands.snapshot.speed) > 1e-9:
                commands.send(event.client, "speed", factor=float(self.speed.value))

        self.download = gui.add_button("Download trace (CSV)")
        self.download.on_click(self._download)

    def _download(self, event: viser.GuiEvent) -> None:
        """Send the run's trace as CSV to the browser that asked."""
        session = self.commands.session
        try:
            columns, data = session.call("trace", timeout=SLOW_TIMEOUT)
        except (ValueError, SessionError) as exc:
            log.warning("trace download failed: %s", exc)
            return
        client = event.client
        if client is not None:
            content = rows_to_csv(columns, data).encode()
            # saved at once: without it viser shows a link to click, a second click for the same download
            name = f"{session.snapshot.scenario}.csv"
            self.commands.show(lambda: client.send_file_download(name, content, save_immediately=True))

    def show_scenario(self, snap: Snapshot) -> None:
        """A new scenario, chosen here or elsewhere; the callback then sees it equal to the snapshot: no command."""
        if self.scenario.value != snap.scenario:
            self.scenario.value = snap.scenario

    def update(self, snap: Snapshot) -> None:
        """Show the run state on Run and Pause, and a speed set elsewhere (API, other browsers) when the slider can
        show it."""
        run, pause = run_pause_enabled(snap)
        if self.run.disabled == run:
            self.run.disabled = not run
        if self.pause.disabled == pause:
            self.pause.disabled = not pause
        if abs(self.speed.value - snap.speed) > 1e-9 and SPEED_MIN <= snap.speed <= SPEED_MAX:
            self.speed.value = snap.speed
