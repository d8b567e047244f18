"""A run recorded as a replay that plays in any browser, with no server (issue 24, item 3).

`record(...)` runs a scenario headless (as `tb-demo run` does: a recording of any duration takes the time its steps
take, not the simulated time), reads a snapshot per frame as the page does and draws it with the page's own
drawings (`app/ui/scene.py`, `app/ui/robot_meshes.py`) on a viser server that no browser opens. viser's scene
serializer keeps every scene message with its time; `as_html()` puts the recording into viser's own client as one
HTML file that plays, pauses and scrubs it. The folder it writes:
- `scene.html`: the replay, one file (it needs no other and no network);
- `index.html`: the replay beside the run's figure, the page to put on a course site;
- `trace.csv` and `figure.png`: the run's trace and figure, as `tb-demo run` writes them.

Bounds: at most MAX_SECONDS of simulated time, FPS_RANGE frames per second, and MAX_BYTES for the replay; a folder
that exists and is not empty is refused unless `overwrite`.
"""

from __future__ import annotations

import contextlib
import functools
import html
import io
import logging
import math
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser
from tqdm import tqdm

from app.server import free_port
from app.state_block import LoopState, LoopStats, Snapshot, StateBlock, StateReader, StateWriter, document_of
from app.ui.deadband import place
from app.ui.robot_meshes import MeshRobotDrawing
from app.ui.scene import CAMERA_OFFSET, EEFrame, ManipulabilityDrawing, RobotDrawing, TargetMarker, Trails
from app.ui.viser_loop import ViserLoop
from tb_core.scenario import files as scenarios
from tb_core.scenario.simulation import Simulation

log = logging.getLogger(__name__)

MAX_SECONDS = 600.0  # of simulated time: ten minutes of a lecture's demo
FPS_RANGE = (1, 60)
DEFAULT_FPS = 30
MAX_BYTES = 100 * 2**20  # the replay file: a browser loads it whole
OBSTACLE_RGB = (150, 150, 160)
MESH_TIMEOUT = 60.0  # s: an arm's visual meshes, read in a thread


class RecordingError(ValueError):
    """A recording that cannot be made as asked (the message says which bound or which file)."""


@dataclass(frozen=True)
class Recording:
    """What `record` wrote."""

    folder: Path
    frames: int
    seconds: float  # of simulated time
    replay_bytes: int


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


def record(
    scenario: str,
    folder: Path,
    *,
    duration: float | None = None,
    fps: int = DEFAULT_FPS,
    overrides: Sequence[str] = (),
    overwrite: bool = False,
    progress: tqdm | None = None,
) -> Recording:
    """Run `scenario` (with `--set` style `overrides`) for `duration` s of simulated time (the scenario's headless
    run duration by default) and write its replay, trace and figure into `folder`. RecordingError names a bound or a
    folder that is refused; a bad scenario or override is the ValueError/KeyError that `scenarios.load` raises."""
    if not (isinstance(fps, int) and FPS_RANGE[0] <= fps <= FPS_RANGE[1]):
        raise RecordingError(f"fps must be a whole number in {FPS_RANGE[0]}..{FPS_RANGE[1]}, got {fps!r}")
    config = scenarios.load_config(scenario)
    if duration is None:
        duration = scenarios.headless_duration(config)
    if not (math.isfinite(duration) and 0.0 < duration <= MAX_SECONDS):
        raise RecordingError(f"duration must be in (0, {MAX_SECONDS:.0f}] s, got {duration!r}")
    folder = Path(folder)
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())) and not overwrite:
        raise RecordingError(f"{folder} exists and is not an empty folder: --overwrite (overwrite=True) replaces it")
    sim = scenarios.load(scenario, [*overrides, f"duration={duration}"])  # refuses a bad override before any work
    steps_per_frame = max(1, round(1.0 / (fps * sim.dt)))
    frames = math.ceil(sim.n_steps / steps_per_frame)
    frame_of = _Frames(sim)
    if progress is not None:
        progress.reset(total=sim.n_steps)
    with contextlib.redirect_stdout(io.StringIO()):  # viser prints its address: no one is to open it
        server = viser.ViserServer("127.0.0.1", free_port(), verbose=False)
    loop = ViserLoop(server)  # every write to viser on its own loop, as the page's (app/ui/viser_loop.py)
    try:
        serializer = server.get_scene_serializer()
        snap = frame_of.now()
        drawing = loop.run(lambda: ReplayDrawing(server, snap))
        if isinstance(drawing.robot, MeshRobotDrawing):  # its meshes load in a thread: the replay starts with them
            drawing.robot.loaded.result(timeout=MESH_TIMEOUT)
            loop.run(lambda: None)  # after the meshes' handles, which were queued on the loop when they loaded
        loop.run(lambda: drawing.update(snap))
        for _ in range(frames):
            steps = min(steps_per_frame, sim.n_steps - sim.k)
            for _ in range(steps):
                sim.step()
            serializer.insert_sleep(steps * sim.dt)
            snap = frame_of.now()
            loop.run(functools.partial(drawing.update, snap))
            if progress is not None:
                progress.update(steps)
        replay = serializer.as_html()
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
        frame_of.close()
    size = len(replay.encode())
    if size > MAX_BYTES:
        raise RecordingError(
            f"the replay would take {size / 2**20:.0f} MiB, over {MAX_BYTES / 2**20:.0f} MiB: record fewer seconds "
            f"or fewer frames per second"
        )
    if folder.is_dir():
        shutil.rmtree(folder)
    elif folder.exists():
        folder.unlink()
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scene.html").write_text(replay, encoding="utf-8")
    sim.trace.to_csv(folder / "trace.csv")
    from tb_core.scenario.figures import plot_trace

    plot_trace(sim, sim.trace, folder / "figure.png")
    (folder / "index.html").write_text(_index_page(scenario, snap.description, duration), encoding="utf-8")
    log.info(
        "%s: %d frames (%.1f s) recorded into %s, replay %.1f MiB", scenario, frames, duration, folder, size / 2**20
    )
    return Recording(folder, frames, duration, size)


class _Frames:
    """Snapshots of a simulation as the page reads them (through a state block of this process), one per frame."""

    def __init__(self, sim: Simulation) -> None:
        self.sim = sim
        self.block = StateBlock(shared=False)
        self.writer, self.reader = StateWriter(self.block), StateReader(self.block)
        self.seq = 0

    def now(self) -> Snapshot:
        sim = self.sim
        self.seq += 1
        params, stack = sim.described()
        state = LoopState(
            seq=self.seq,
            step=sim.k,
            paused=False,
            finished=sim.k >= sim.n_steps,
            speed=1.0,
            fault=None,
            loop=LoopStats(),
            teleop_seq=None,
        )
        self.writer.write(sim.status(), state, sim.obstacle_list(), (sim, params, stack), lambda: document_of(sim))
        snap = self.reader.snapshot()
        assert snap is not None
        return snap

    def close(self) -> None:
        self.block.close()


def _index_page(scenario: str, description: str, duration: float) -> str:
    """The replay beside the run's figure; every path relative, so the folder can be put anywhere."""
    title = html.escape(f"tb-demo replay: {scenario}")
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
<p>{html.escape(description)} ({duration:g} s simulated). Play, pause and scrub with the bar under the scene;
space pauses. <a href="trace.csv">The trace (CSV)</a>.</p>
<main>
<iframe src="scene.html" title="the replay"></iframe>
<img src="figure.png" alt="the run's figure: the scenario's plots over time">
</main>
</body>
</html>
"""
