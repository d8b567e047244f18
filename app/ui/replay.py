"""A replay drawn from snapshots (issue 24, items 3 and 4), for `tb-demo record` (app/recording.py) and for the
page's Record toggle (app/ui/record_panel.py) alike.

`SceneRecorder` draws snapshots with the page's own drawings (app/ui/scene.py, app/ui/robot_meshes.py) on a viser
server that no browser opens; viser's scene serializer keeps every scene message with its time, and `as_html()`
puts the recording into viser's own client as one HTML file that plays, pauses and scrubs it. `replay_files` is the
replay's folder: `scene.html` (the replay, one file that needs no other and no network), `index.html` (the replay
beside the run's figure, the page to put on a course site) and `trace.csv`. `LiveRecording` records what a live
session does, from its snapshots, by a thread of its own.

Bounds: at most MAX_SECONDS, FPS_RANGE frames per second, and MAX_BYTES for the replay (a live recording: held in
memory before compression, which bounds the file too).
"""

from __future__ import annotations

import contextlib
import functools
import html
import io
import logging
import math
import threading
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import msgspec
import numpy as np
import viser

from app.ports import free_port
from app.state_block import Snapshot
from app.transport import SessionError
from app.ui.deadband import place
from app.ui.robot_meshes import MeshRobotDrawing
from app.ui.scene import CAMERA_OFFSET, EEFrame, ManipulabilityDrawing, RobotDrawing, TargetMarker, Trails
from app.ui.viser_loop import ViserLoop
from tb_core.scenario.trace import rows_to_csv

log = logging.getLogger(__name__)

MAX_SECONDS = 600.0  # of replay time (simulated for `tb-demo record`, wall-clock live): a lecture's demo
FPS_RANGE = (1, 60)
DEFAULT_FPS = 30
MAX_BYTES = 100 * 2**20  # the replay file, which a browser loads whole (live: what it holds, uncompressed)
OBSTACLE_RGB = (150, 150, 160)
MESH_TIMEOUT = 60.0  # s: an arm's visual meshes, read in a thread
PROGRESS_PERIOD = 0.5  # s between a live recording's progress reports
TRACE_TIMEOUT = 30.0  # s: the loop copies its trace for a live recording's zip
CLOSE_TIMEOUT = 30.0  # s: a live recording that is packing finishes first


class RecordingError(ValueError):
    """A recording that cannot be made as asked (the message says which bound or which file)."""


class ReplayDrawing:
    """The page's scene without its handles (a replay is watched, not dragged): the robot, the EE axes, the target,
    the trails, the manipulability ellipsoid and the obstacles, placed from snapshots."""

    def __init__(self, server: viser.ViserServer, first: Snapshot) -> None:
        scene = server.scene
        self.robot = RobotDrawing(scene, first) if first.robot_source is None else MeshRobotDrawing(scene, None, first)
        self.ee_frame = EEFrame(scene)
        self.target = TargetMarker(scene)
        self.trails = Trails(scene)
        self.manipulability = ManipulabilityDrawing(scene)
        self.obstacles: dict[str, viser.IcosphereHandle] = {}
        self.server, self.scene = server, scene
        self.scenario = (first.scenario, first.urdf_path, first.root)  # another one is drawn anew
        self.last_t = first.t
        base, ee = self.robot.base_position, np.asarray(first.ee_position)
        reach = max(0.6, float(np.linalg.norm(ee - base)))
        look_at = 0.5 * (base + ee)
        server.initial_camera.position = look_at + reach * CAMERA_OFFSET
        server.initial_camera.look_at = look_at

    def update(self, snap: Snapshot) -> None:
        """One frame, on viser's loop."""
        with self.server.atomic():
            self._update(snap)

    def _update(self, snap: Snapshot) -> None:
        if snap.t < self.last_t:  # a reset: the trails start again, as on the page
            self.trails.clear()
        self.last_t = snap.t
        J = self.robot.update(snap)
        self.ee_frame.update(snap)
        self.target.update(snap)
        self.trails.record(snap)
        self.trails.update(snap.path)
        self.manipulability.update(snap, J)
        shown = {o["id"]: o for o in snap.obstacles}
        for gone in set(self.obstacles) - set(shown):
            self.obstacles.pop(gone).remove()
        for oid, o in shown.items():
            handle = self.obstacles.get(oid)
            if handle is None or not math.isclose(handle.radius, o["radius"]):
                if handle is not None:
                    handle.remove()
                handle = self.scene.add_icosphere(
                    f"/obstacles/{oid}", radius=o["radius"], color=OBSTACLE_RGB, cast_shadow=False
                )
                self.obstacles[oid] = handle
            place(handle, np.asarray(o["position"]))

    def remove(self) -> None:
        """Off the scene (on viser's loop): another scenario is drawn in its place."""
        for part in (self.robot, self.ee_frame, self.target, self.trails, self.manipulability):
            part.remove()
        for handle in self.obstacles.values():
            handle.remove()
        self.obstacles.clear()


class SceneRecorder:
    """Snapshots drawn with the page's drawings on a private viser server that no browser opens, kept with their
    times by viser's scene serializer: the one drawing and serializing path of `record` and of the page's Record
    toggle (`LiveRecording`). Not thread-safe: one thread feeds it (it waits on viser's loop, never runs on it)."""

    def __init__(self, first: Snapshot) -> None:
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints its address: no one is to open it
            self.server = viser.ViserServer("127.0.0.1", free_port(), verbose=False)
        self.loop = ViserLoop(self.server)  # every write to viser on its own loop, as the page's
        self._held = 0  # bytes of the messages and buffers counted so far
        self._counted = (0, 0)  # how many of the serializer's messages and buffers are in `_held`
        try:
            self.serializer = self.server.get_scene_serializer()
            self._drawing = self._new_drawing(first)
        except BaseException:
            self.close()
            raise

    def _new_drawing(self, snap: Snapshot) -> ReplayDrawing:
        drawing = self.loop.run(lambda: ReplayDrawing(self.server, snap))
        if isinstance(drawing.robot, MeshRobotDrawing):  # its meshes load in a thread: the replay starts with them
            drawing.robot.loaded.result(timeout=MESH_TIMEOUT)
            self.loop.run(lambda: None)  # after the meshes' handles, which were queued on the loop when they loaded
        self.loop.run(lambda: drawing.update(snap))
        return drawing

    def add(self, snap: Snapshot, after: float) -> None:
        """Show `snap` `after` seconds of replay time after the last frame; a new scenario is drawn anew, a reset
        (time going back) starts the trails again, as on the page."""
        self.hold(after)
        drawing = self._drawing
        if drawing.scenario != (snap.scenario, snap.urdf_path, snap.root):
            self.loop.run(drawing.remove)
            self._drawing = self._new_drawing(snap)
        else:
            self.loop.run(functools.partial(drawing.update, snap))

    def hold(self, seconds: float) -> None:
        """Let `seconds` of replay time pass with the scene as it is."""
        self.serializer.insert_sleep(seconds)

    @property
    def held_bytes(self) -> int:
        """The recording's size before compression (its msgpack messages and binary buffers), what it holds in
        memory; the replay file is smaller (zstd, then base64)."""
        # viser 1.1.1's serializer has no public size: its lists, read after the frames were drawn
        messages, buffers = self.serializer._messages, self.serializer._binary_buffers
        n_messages, n_buffers = self._counted
        self._held += sum(len(msgspec.msgpack.encode(m)) for m in messages[n_messages:])
        self._held += sum(b.nbytes for b in buffers[n_buffers:])
        self._counted = (len(messages), len(buffers))
        return self._held

    def finish(self) -> str:
        """The replay as one HTML file (viser's client with the recording inside); the server is stopped."""
        try:
            return self.serializer.as_html()
        finally:
            self.close()

    def close(self) -> None:
        """Stop the private server (again: nothing)."""
        with contextlib.redirect_stdout(io.StringIO()):
            self.server.stop()


def check_fps(fps: int) -> None:
    """RecordingError unless `fps` is a whole number in FPS_RANGE."""
    if not (isinstance(fps, int) and FPS_RANGE[0] <= fps <= FPS_RANGE[1]):
        raise RecordingError(f"fps must be a whole number in {FPS_RANGE[0]}..{FPS_RANGE[1]}, got {fps!r}")


def check_size(replay: str) -> int:
    """The replay file's size in bytes; RecordingError if it is over MAX_BYTES."""
    size = len(replay.encode())
    if size > MAX_BYTES:
        raise RecordingError(
            f"the replay would take {size / 2**20:.0f} MiB, over {MAX_BYTES / 2**20:.0f} MiB: record fewer seconds "
            f"or fewer frames per second"
        )
    return size


def replay_files(
    scenario: str, description: str, seconds: float, replay: str, trace_csv: str | None, *, figure: bool
) -> dict[str, bytes]:
    """A replay's folder as names and contents: `scene.html`, `index.html` and `trace.csv` when there is a trace
    (`figure.png`, when `figure`, is written by the caller: `index.html` shows it)."""
    files = {
        "scene.html": replay.encode(),
        "index.html": _index_page(scenario, description, seconds, trace_csv is not None, figure).encode(),
    }
    if trace_csv is not None:
        files["trace.csv"] = trace_csv.encode()
    return files


def _index_page(scenario: str, description: str, seconds: float, trace: bool, figure: bool) -> str:
    """The replay beside the run's figure; every path relative, so the folder can be put anywhere."""
    title = html.escape(f"tb-demo replay: {scenario}")
    trace_link = ' <a href="trace.csv">The trace (CSV)</a>.' if trace else ""
    figure_img = '\n<img src="figure.png" alt="the run\'s figure: the scenario\'s plots over time">' if figure else ""
    return f"""<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
body {{ font-family: sans-serif; margin: 1em; }}
main {{ display: flex; flex-wrap: wrap; gap: 1em; }}
iframe {{ width: 720px; height: 540px; border: 1px solid #ccc; }}
img {{ max-width: 720px; }}
</style>
</head>
<body>
<h1>{title}</h1>
<p>{html.escape(description)} ({seconds:.1f} s). Play, pause and scrub with the bar under the scene;
space pauses.{trace_link}</p>
<main>
<iframe src="scene.html" title="the replay"></iframe>{figure_img}
</main>
</body>
</html>
"""


class Watched(Protocol):
    """What a live recording reads of a session (every session kind has it: `Session`, `VisitorSession`,
    `WatchedSession`): its latest snapshot, read from its state block, and a call for its trace at the end."""

    @property
    def snapshot(self) -> Snapshot: ...

    def call(self, op: str, timeout: float | None = None, **kwargs: Any) -> Any: ...


@dataclass(frozen=True)
class Progress:
    """Where a live recording is: `state` is "starting" (building its scene), "recording", "packing" (serializing
    and zipping), "done" or "failed"; `message` says why it stopped (a bound, or a failure) when it did not stop
    because it was asked to."""

    state: str
    seconds: float  # of wall-clock time recorded
    held_bytes: int
    max_seconds: float
    max_bytes: int
    message: str | None = None


class LiveRecording:
    """What a session does from now, until `stop()` or a bound: a thread of its own reads the session's snapshot
    `fps` times a second (from its state block, as the page does: the loop is asked nothing until the end, when its
    trace is read once) and feeds a `SceneRecorder`; a new snapshot is a frame, time without one is held. The
    replay keeps wall-clock time, as the page showed it. At most `max_seconds`, and `max_bytes` held in memory
    (the recording before compression: the file is smaller). The result is a zip of the replay's folder."""

    def __init__(
        self,
        session: Watched,
        *,
        fps: int = DEFAULT_FPS,
        max_seconds: float = MAX_SECONDS,
        max_bytes: int = MAX_BYTES,
        on_progress: Callable[[Progress], None] = lambda _: None,
        progress_every: float = PROGRESS_PERIOD,
    ) -> None:
        check_fps(fps)
        if not (math.isfinite(max_seconds) and 0.0 < max_seconds <= MAX_SECONDS):
            raise RecordingError(f"max_seconds must be in (0, {MAX_SECONDS:.0f}] s, got {max_seconds!r}")
        if not (isinstance(max_bytes, int) and 0 < max_bytes <= MAX_BYTES):
            raise RecordingError(f"max_bytes must be a whole number in 1..{MAX_BYTES}, got {max_bytes!r}")
        self.session, self.fps = session, fps
        self.max_seconds, self.max_bytes = max_seconds, max_bytes
        self._on_progress, self._progress_every = on_progress, progress_every
        first = session.snapshot
        self.scenario, self.description = first.scenario, first.description
        self.started = time.time()
        self._stop = threading.Event()
        self._discard = threading.Event()  # closed: nothing to pack
        self.done = threading.Event()
        self.zip: bytes | None = None  # the replay's folder, zipped, once done
        self.progress = Progress("starting", 0.0, 0, max_seconds, max_bytes)
        self._thread = threading.Thread(target=self._run, args=(first,), name="tb-recording", daemon=True)
        self._thread.start()

    @property
    def filename(self) -> str:
        """The zip's name; its folder inside has the same stem."""
        return f"tb-demo-{self.scenario}-{time.strftime('%Y%m%d-%H%M%S', time.localtime(self.started))}.zip"

    def stop(self) -> None:
        """Finish: the zip follows (`done`, `on_progress`) once packed. Does not wait."""
        self._stop.set()

    def close(self) -> None:
        """Stop, wait for the thread, and let the recording and the zip go."""
        self._discard.set()
        self._stop.set()
        self._thread.join(timeout=CLOSE_TIMEOUT)
        self.zip = None

    def _report(self, progress: Progress) -> None:
        self.progress = progress
        try:
            self._on_progress(progress)
        except Exception:  # the page's readout must not stop the recording
            log.exception("recording progress readout failed")

    def _run(self, first: Snapshot) -> None:
        seconds, held, message = 0.0, 0, None
        try:
            recorder = SceneRecorder(first)
        except Exception as exc:
            log.exception("live recording could not start")
            self._report(Progress("failed", 0.0, 0, self.max_seconds, self.max_bytes, f"could not start: {exc}"))
            self.done.set()
            return
        try:
            self._report(Progress("recording", 0.0, recorder.held_bytes, self.max_seconds, self.max_bytes))
            # the replay's time starts once its scene is built (a second or two): with the session as it is then
            t0, snap = time.monotonic(), self.session.snapshot
            recorder.add(snap, 0.0)
            t_start, t_end, reset, last_seq, shown_at, reported = snap.t, snap.t, False, snap.seq, 0.0, 0.0
            period, tick = 1.0 / self.fps, 1
            while not self._stop.wait(max(0.0, t0 + tick * period - time.monotonic())):
                tick += 1
                seconds = time.monotonic() - t0
                if seconds >= self.max_seconds:
                    seconds, message = self.max_seconds, f"stopped at the time bound, {self.max_seconds:.0f} s"
                    break
                snap = self.session.snapshot
                if snap.seq != last_seq:  # a paused loop publishes nothing new: its time is held, not drawn
                    reset = reset or snap.t < t_end
                    recorder.add(snap, seconds - shown_at)
                    last_seq, shown_at, t_end = snap.seq, seconds, snap.t
                held = recorder.held_bytes
                if held >= self.max_bytes:
                    message = f"stopped at the size bound, {self.max_bytes / 2**20:.3g} MiB held"
                    break
                if seconds - reported >= self._progress_every:
                    reported = seconds
                    self._report(Progress("recording", seconds, held, self.max_seconds, self.max_bytes))
            else:
                seconds = time.monotonic() - t0
            if self._discard.is_set():
                return
            self._report(Progress("packing", seconds, held, self.max_seconds, self.max_bytes, message))
            recorder.hold(max(0.0, min(seconds, self.max_seconds) - shown_at))
            replay = recorder.finish()
            check_size(replay)
            self.zip = self._zip(replay, self._trace(None if reset else t_start, t_end))
            self._report(Progress("done", seconds, held, self.max_seconds, self.max_bytes, message))
        except Exception as exc:
            log.exception("live recording failed")
            self._report(Progress("failed", seconds, held, self.max_seconds, self.max_bytes, str(exc)))
        finally:
            recorder.close()
            self.done.set()

    def _trace(self, since: float | None, until: float) -> str | None:
        """The session's trace over the recording (`since` to `until`, of simulated time; from the last reset when
        there was one) at the
        replay's frame rate (a row a step would be 1000 rows a second), read once from the loop; None, and said,
        when the loop does not give it."""
        try:
            columns, data = self.session.call("trace", timeout=TRACE_TIMEOUT)
        except (SessionError, ValueError) as exc:
            log.warning("a live recording without its trace: %s", exc)
            return None
        columns = list(columns)
        if "t" in columns and len(data) > 1:
            t = data[:, columns.index("t")]
            shown = (t <= until) if since is None else (t >= since) & (t <= until)
            data, t = data[shown], t[shown]
            if len(data) > 1:
                every = max(1, round(1.0 / (self.fps * float(np.median(np.diff(t))))))
                data = data[::every]
        return rows_to_csv(columns, data)

    def _zip(self, replay: str, trace_csv: str | None) -> bytes:
        """The replay's folder (`replay_files`: no figure, which takes a simulation), zipped in a folder of the
        zip's name."""
        stem = self.filename.removesuffix(".zip")
        files = replay_files(self.scenario, self.description, self.progress.seconds, replay, trace_csv, figure=False)
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
            for name, content in files.items():
                archive.writestr(f"{stem}/{name}", content)
        return buffer.getvalue()
