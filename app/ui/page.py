"""The composition root: builds the panel and the scene, and redraws them from the session's snapshots."""

from __future__ import annotations

import concurrent.futures
import functools
import logging
import threading
import time
from typing import Any, Protocol

import viser

from app.session_like import SessionLike
from app.state_block import Snapshot
from app.ui.avoidance import AvoidanceDrawing
from app.ui.commands import Commands, always
from app.ui.cone import PointingCone
from app.ui.controls import Controls
from app.ui.ghost_drawing import GhostDrawing
from app.ui.ghost_panel import GhostPanel
from app.ui.handle_switch import HandleSwitch
from app.ui.hierarchy_panel import HierarchyPanel
from app.ui.intro import Intro
from app.ui.obstacles import ObstaclePanel
from app.ui.params_panel import ParamsPanel
from app.ui.plots import LivePlots
from app.ui.record_panel import RecordPanel
from app.ui.scene import SceneDrawing, frame_camera
from app.ui.share_panel import SharePanel, Sharing
from app.ui.shortcuts import Shortcuts
from app.ui.stale import StaleNotice
from app.ui.status import StatusPanel
from app.ui.task_panel import TaskPanel
from app.ui.viser_loop import ViserLoop

log = logging.getLogger(__name__)

FRAME_HZ = 30.0
PLOT_EVERY = 3  # frames between panel and plot updates (10 Hz; the plots send less, app/ui/plots.py)
PANEL_DELAY = 0.005  # s after a frame's pose: viser sends the pose's window before the panel's
HEARTBEAT_SECONDS = 0.5  # between beats of the stale-view notice, with or without new snapshots


class _Rebuilt(Protocol):
    """A scenario-dependent part: rebuilt when its key changes, and for every new scenario."""

    def key(self, snap: Snapshot) -> Any: ...
    def rebuild(self, snap: Snapshot) -> None: ...


class UI:
    """The page of one session, drawn at FRAME_HZ from the latest snapshot by a thread of its own; every write to
    viser runs on viser's event loop (`viser_loop`).

    Without `client` the page is the server's, the same for every browser (a shared session); with one it is that
    browser's alone (a visitor's session, app/ui/visitor_pages.py), and `sharing` adds its share panel."""

    def __init__(
        self,
        server: viser.ViserServer,
        session: SessionLike,
        client: viser.ClientHandle | None = None,
        sharing: Sharing | None = None,
    ) -> None:
        self.server = server
        self.view: viser.ViserServer | viser.ClientHandle = server if client is None else client
        self.session = session
        self.sharing = sharing
        self.viser_loop = ViserLoop(server)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._keys: dict[_Rebuilt, Any] = {}  # the key each part was last built for
        self._scenario: str | None = None
        self._last_t = -1.0
        self._frame_count = 0
        self.viser_loop.run(self._build)

    def _build(self) -> None:
        may_drive = always if self.sharing is None else self.sharing.may_drive
        commands = Commands(self.session, self.viser_loop, may_drive)
        gui, scene = self.view.gui, self.view.scene
        gui.configure_theme(
            show_share_button=False,
            control_width="large",
            titlebar_content={
                "buttons": ({"text": "API docs", "icon": "Description", "href": "/docs"},),
                "image": None,
            },
        )
        scene.set_up_direction("+z")
        self.grid = scene.add_grid("/grid", width=6.0, height=6.0, cell_size=0.25, section_size=1.0)
        # the panel, top to bottom
        self.intro = Intro(gui)
        self.share = None if self.sharing is None else SharePanel(gui, self.sharing)
        self.stale = StaleNotice(gui)
        self.controls = Controls(gui, commands)
        # below the run controls; the drawings it shows are made further down
        self.handles = HandleSwitch(
            gui, lambda on: self.cone.show_handles(on), lambda on: self.avoidance.show_handles(on)
        )
        self.status = StatusPanel(gui)
        self.tasks = TaskPanel(gui, commands)
        self.hierarchy = HierarchyPanel(gui, scene, self.session, self.viser_loop)
        recorded = self.session if self.sharing is None else self.sharing.session  # a viewer's: its owner's session
        self.record = RecordPanel(gui, self.server, self.session, recorded, self.viser_loop)
        self.params = ParamsPanel(gui, commands)
        self.obstacles = ObstaclePanel(gui, scene, commands)
        self.ghost_panel = GhostPanel(gui, commands)
        self.plots = LivePlots(gui)
        self.drawing = SceneDrawing(scene, commands, gui)
        self.cone = PointingCone(scene, commands)
        self.avoidance = AvoidanceDrawing(scene, commands)
        self.ghost = GhostDrawing(scene)
        self.shortcuts = Shortcuts(gui, commands, self._deselect)
        self._rebuilt: tuple[_Rebuilt, ...] = (
            self.tasks,
            self.params,
            self.obstacles,
            self.plots,
            self.cone,
            self.avoidance,
            self.ghost_panel,
            self.ghost,
        )

    def _deselect(self) -> None:
        """Esc: no obstacle selected (its arrows hidden), no level highlighted."""
        self.obstacles.deselect()
        self.hierarchy.deselect()

    @property
    def target(self) -> viser.TransformControlsHandle:
        """The target gizmo (the browser test drags it)."""
        return self.drawing.target.handle

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="tb-ui", daemon=True)
        self._thread.start()
        self.hierarchy.start()

    def stop(self) -> None:
        self._stop.set()
        self.hierarchy.stop()
        self.record.stop()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        period = 1.0 / FRAME_HZ
        next_t = time.perf_counter()
        next_beat = next_t
        last_seq = -1
        drawing: concurrent.futures.Future[None] | None = None
        while not self._stop.is_set():
            # one frame at a time: while viser's loop is still drawing the last one (a starved machine), queueing
            # more would only pile older frames up in front of the browsers' own messages
            if drawing is None or drawing.done():
                if drawing is not None and drawing.exception() is not None:  # a drawing problem must not stop the page
                    log.error("UI frame failed", exc_info=drawing.exception())
                snap = self.session.snapshot
                now = time.perf_counter()
                new, beat = snap.seq != last_seq, now >= next_beat
                last_seq = snap.seq
                if beat:
                    next_beat = now + HEARTBEAT_SECONDS
                drawing = None
                if new or beat:
                    drawing = self.viser_loop.submit(functools.partial(self._draw, snap, new, beat))
            next_t = max(next_t + period, time.perf_counter())
            self._stop.wait(max(0.0, next_t - time.perf_counter()))

    def _draw(self, snap: Snapshot, new: bool, beat: bool) -> None:
        if new:
            self._frame(snap)
        if beat:
            self.stale.beat()
            if self.share is not None:
                self.share.follow()

    # ------------------------------------------------------------------ one display frame
    def _frame(self, snap: Snapshot) -> None:
        self._rebuild(snap)
        if snap.t < self._last_t:  # reset: start the plots and trails again
            self.plots.clear()
            self.drawing.trails.clear()
            self.ghost.clear()
        self._last_t = snap.t
        self._frame_count += 1
        self.plots.record(snap)
        self.drawing.record(snap)
        self.ghost.record(snap)
        # a paused loop publishes only after commands: each of those snapshots is the last one for a while
        with self.view.atomic():  # the robot first, every frame, in a message of its own
            self.drawing.update(snap)
            self.cone.update(snap)
            self.avoidance.update(snap)
            self.obstacles.update(snap)
            self.ghost.update(snap)
        if self._frame_count % PLOT_EVERY == 0 or snap.paused:  # after the pose's message has left
            self.viser_loop.loop.call_later(PANEL_DELAY, self._panel, snap)

    def _panel(self, snap: Snapshot) -> None:
        if self._stop.is_set() or snap.scenario != self._scenario:  # stopped, or a new scenario drawn since
            return
        with self.view.atomic():
            self.status.update(snap)
            self.tasks.update(snap)
            self.controls.update(snap)
            self.params.update(snap)
            self.plots.update(snap)
            self.ghost_panel.update(snap)

    def _rebuild(self, snap: Snapshot) -> None:
        """Rebuild the scenario-dependent parts whose key changed; all of them for a new scenario."""
        new_scenario = snap.scenario != self._scenario
        if new_scenario:
            self._scenario = snap.scenario
            robot = self.drawing.new_scenario(snap)
            self.grid.position = (0.0, 0.0, robot.floor_z)
            frame_camera(self.view, robot.base_position, snap.ee_position)
            self.plots.clear()
            self.controls.show_scenario(snap)
        for part in self._rebuilt:
            key = part.key(snap)
            if new_scenario or self._keys.get(part) != key:
                part.rebuild(snap)
                self._keys[part] = key
