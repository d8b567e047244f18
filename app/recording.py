"""`tb-demo record`: a run recorded as a replay that plays in any browser, with no server (issue 24, item 3).

`record(...)` runs a scenario headless (as `tb-demo run` does: a recording of any duration takes the time its steps
take, not the simulated time), reads a snapshot per frame as the page does and draws it as a replay
(app/ui/replay.py's `SceneRecorder`, shared with the page's Record toggle). The folder it writes is the replay's
(`scene.html`, `index.html`, `trace.csv`) and `figure.png`, the run's figure as `tb-demo run` writes it.

Bounds: at most MAX_SECONDS of simulated time, FPS_RANGE frames per second, and MAX_BYTES for the replay; a folder
that exists and is not empty is refused unless `overwrite`.
"""

from __future__ import annotations

import logging
import math
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from app.state_block import LoopState, LoopStats, Snapshot, StateBlock, StateReader, StateWriter, document_of
from app.ui.replay import (
    DEFAULT_FPS,
    FPS_RANGE,
    MAX_BYTES,
    MAX_SECONDS,
    RecordingError,
    SceneRecorder,
    check_fps,
    check_size,
    replay_files,
)
from tb_core.scenario import files as scenarios
from tb_core.scenario.simulation import Simulation

__all__ = ["DEFAULT_FPS", "FPS_RANGE", "MAX_BYTES", "MAX_SECONDS", "Recording", "RecordingError", "record"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Recording:
    """What `record` wrote."""

    folder: Path
    frames: int
    seconds: float  # of simulated time
    replay_bytes: int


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
    check_fps(fps)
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
    try:
        snap = frame_of.now()
        recorder = SceneRecorder(snap)
        try:
            for _ in range(frames):
                steps = min(steps_per_frame, sim.n_steps - sim.k)
                for _ in range(steps):
                    sim.step()
                snap = frame_of.now()
                recorder.add(snap, steps * sim.dt)
                if progress is not None:
                    progress.update(steps)
            replay = recorder.finish()
        finally:
            recorder.close()
    finally:
        frame_of.close()
    size = check_size(replay)
    if folder.is_dir():
        shutil.rmtree(folder)
    elif folder.exists():
        folder.unlink()
    folder.mkdir(parents=True, exist_ok=True)
    files = replay_files(scenario, snap.description, duration, replay, sim.trace.to_csv(), figure=True)
    for name, content in files.items():
        (folder / name).write_bytes(content)
    from tb_core.scenario.figures import plot_trace

    plot_trace(sim, sim.trace, folder / "figure.png")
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
