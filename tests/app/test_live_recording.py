"""The page's Record toggle (app/ui/record_panel.py, app/ui/replay.py) on a real server: a live
session's recording is a replay whose frames move, bounded in time and size, one per session, let go when its page
ends; read back from the zip it makes, as viser's client reads it."""

from __future__ import annotations

import io
import math
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser
from support.browser import wait
from support.replays import embedded_recording, moving_server

from app.server import App, free_port
from app.ui.record_panel import START_LABEL, STOP_LABEL, RecordPanel, _recording
from app.ui.replay import MAX_BYTES, MAX_SECONDS, LiveRecording, RecordingError
from app.ui.viser_loop import ViserLoop
from tb_core.scenario.trace import read_csv


@pytest.fixture(scope="module")
def moving_app() -> Iterator[App]:
    with moving_server() as app:
        yield app


@pytest.fixture
def moving(moving_app: App) -> App:
    """The server with its run started again (lwr-ellipse ends, and pauses, after 18.8 s of simulated time)."""
    moving_app.session.call("reset")
    moving_app.session.call("resume")
    return moving_app


def unzipped(data: bytes) -> dict[str, bytes]:
    """A zip's files by their name inside its one folder."""
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        names = archive.namelist()
        folders = {name.split("/", 1)[0] for name in names}
        assert len(folders) == 1, f"the zip should hold one folder, it holds {names}"
        return {name.split("/", 1)[1]: archive.read(name) for name in names}


def ee_positions(replay: dict[str, Any]) -> list[tuple[float, np.ndarray]]:
    return [
        (t, np.asarray(m["position"]))
        for t, m in replay["messages"]
        if m["type"] == "SetPositionMessage" and m["name"] == "/ee"
    ]


def test_a_press_records_the_moving_session_and_a_second_press_gives_the_zip(moving: App, tmp_path: Path) -> None:
    """Record then, 3 s after its scene is built, Stop on the page's panel: the zip holds scene.html, index.html
    and trace.csv; the replay lasts the wall-clock time recorded (within a frame and the time to press), its EE
    axes move over at least 20 frames spread across it, in time order; the trace covers only the simulated time
    recorded; the session ran on all along."""
    panel = moving.ui.record
    before = moving.session.snapshot.t
    panel.toggle(None)
    assert panel.button.label == STOP_LABEL
    recording = panel.recording
    assert recording is not None
    wait(lambda: recording.progress.state == "recording", what="the replay's scene built")  # its time starts here
    started = time.monotonic()
    time.sleep(3.0)
    panel.toggle(None)
    pressed = time.monotonic() - started
    wait(lambda: panel.button.label == START_LABEL and panel._zip is not None, timeout=60.0, what="the zip")
    assert panel.again.visible and not panel.button.disabled
    name, data = panel._zip
    assert name.startswith("tb-demo-lwr-ellipse-") and name.endswith(".zip")
    files = unzipped(data)
    assert sorted(files) == ["index.html", "scene.html", "trace.csv"]
    assert b'src="scene.html"' in files["index.html"] and b"figure.png" not in files["index.html"]

    replay = embedded_recording(files["scene.html"].decode())
    assert 2.5 <= replay["durationSeconds"] <= pressed + 0.5
    times = [t for t, _ in replay["messages"]]
    assert times == sorted(times)
    ee = ee_positions(replay)
    assert len({t for t, _ in ee}) >= 20, "the EE axes should move in many frames"
    assert ee[-1][0] - ee[0][0] >= 2.0, "the frames should spread over the recording"
    assert max(np.linalg.norm(p - ee[0][1]) for _, p in ee) > 0.02, "the EE should move visibly"

    assert moving.session.snapshot.t > before + 2.5  # the session ran on all along
    (tmp_path / "trace.csv").write_bytes(files["trace.csv"])
    trace = read_csv(tmp_path / "trace.csv")
    assert trace["t"][0] >= before and trace["t"][-1] - trace["t"][0] >= 2.0


def test_the_bounds_stop_a_recording_and_say_which(moving: App) -> None:
    """A recording given a 1 s bound stops by itself at 1 s with "time bound" in its message and its replay lasting
    1 s; one given a 64 KiB bound stops at the size bound ("size bound") with at least that much held; the
    session runs on."""
    timed = LiveRecording(moving.session, max_seconds=1.0)
    assert timed.done.wait(60.0)
    assert timed.progress.state == "done" and "time bound" in (timed.progress.message or "")
    assert timed.zip is not None
    replay = embedded_recording(unzipped(timed.zip)["scene.html"].decode())
    assert replay["durationSeconds"] == pytest.approx(1.0, abs=1e-9)

    sized = LiveRecording(moving.session, max_bytes=64 * 2**10)
    assert sized.done.wait(60.0)
    assert sized.progress.state == "done" and "size bound" in (sized.progress.message or "")
    assert sized.progress.held_bytes >= 64 * 2**10 and sized.progress.seconds < MAX_SECONDS
    t = moving.session.snapshot.t
    wait(lambda: moving.session.snapshot.t > t, what="the session running on")


@pytest.mark.parametrize(
    ("kwargs", "named"),
    [
        ({"fps": 0}, "fps"),
        ({"fps": 61}, "fps"),
        ({"max_seconds": 0.0}, "max_seconds"),
        ({"max_seconds": math.nan}, "max_seconds"),
        ({"max_seconds": MAX_SECONDS + 1}, "max_seconds"),
        ({"max_bytes": 0}, "max_bytes"),
        ({"max_bytes": MAX_BYTES + 1}, "max_bytes"),
    ],
)
def test_a_live_recording_out_of_its_bounds_is_refused(moving: App, kwargs: dict[str, Any], named: str) -> None:
    """Bounds outside their ranges are refused with the bound named, before any thread starts."""
    with pytest.raises(RecordingError, match=named):
        LiveRecording(moving.session, **kwargs)


def test_one_recording_per_session_and_none_left_when_the_page_ends(moving: App) -> None:
    """While the page records, a second panel on the same session (another page) is refused and records nothing;
    when the recording page ends (its session's page stopped), its recording is stopped, its thread gone, its zip
    and its place in the table of recording sessions let go."""
    panel = moving.ui.record
    other_server = viser.ViserServer("127.0.0.1", free_port(), verbose=False)
    try:
        loop = ViserLoop(other_server)
        other = loop.run(lambda: RecordPanel(other_server.gui, other_server, moving.session, moving.session, loop))
        panel.toggle(None)
        recording = panel.recording
        assert recording is not None and _recording.get(moving.session) is panel
        other.toggle(None)
        assert other.recording is None and other.button.label == START_LABEL
        time.sleep(0.5)
        panel.stop()
        assert recording.done.is_set() and not recording._thread.is_alive()
        assert recording.zip is None and panel._zip is None and moving.session not in _recording
        other.toggle(None)  # the session is free again
        assert other.recording is not None
        other.stop()
    finally:
        other_server.stop()
