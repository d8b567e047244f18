"""The page's Record toggle in a real headless Chromium: pressed, it records; pressed again, the browser gets the
replay's zip as a download."""

from __future__ import annotations

import io
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from support.browser import browser_context, wait
from support.replays import embedded_recording, moving_server

from app.server import App
from app.ui.record_panel import STOP_LABEL

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def moving_app() -> Iterator[App]:
    with moving_server() as app:
        yield app


def test_record_then_stop_downloads_a_replay_of_what_the_session_did(moving_app: App) -> None:
    """Record, from the page's own button, shows the readout with the time recorded and what is left; Stop
    recording then gives this browser a zip whose scene.html replays at least 2.5 s in which the EE axes
    move (the run is reset once the recording runs, so that it moves whenever the page came up)."""
    app = moving_app
    with browser_context(width=900, height=640) as context:  # fewer pixels to render in software
        page = context.new_page()
        page.goto(app.url)
        wait(lambda: app.viser.get_clients(), timeout=60.0, what="a viser client")
        folder = page.get_by_text("Record a replay", exact=True).first
        folder.wait_for(timeout=120_000)  # a page on busy cores (software WebGL) is slow to build
        folder.click(timeout=120_000)
        page.get_by_role("button", name="Record", exact=True).click(timeout=120_000)
        recording = wait(lambda: app.ui.record.recording, what="a recording on the server")
        # the run (18.8 s) may have ended, and paused, while the page was built: it moves from here
        app.session.call("reset")
        app.session.call("resume")
        wait(lambda: recording.progress.seconds >= 2.5, timeout=60.0, what="2.5 s recorded")
        wait(lambda: page.get_by_text("recorded,", exact=False).count() > 0, timeout=60.0, what="the readout")
        assert "left:" in page.get_by_text("recorded,", exact=False).first.inner_text()
        with page.expect_download(timeout=120_000) as info:
            page.get_by_role("button", name=STOP_LABEL, exact=True).click(timeout=120_000)
        download = info.value
        assert download.suggested_filename.startswith("tb-demo-lwr-ellipse-")
        with zipfile.ZipFile(io.BytesIO(Path(download.path()).read_bytes())) as archive:
            scene = next(name for name in archive.namelist() if name.endswith("/scene.html"))
            replay = embedded_recording(archive.read(scene).decode())
    assert replay["durationSeconds"] >= 2.5
    ee = [np.asarray(m["position"]) for _, m in replay["messages"] if m.get("name") == "/ee" and "position" in m]
    moved = max(np.linalg.norm(p - ee[0]) for p in ee)
    assert len(ee) >= 10 and moved > 0.02, f"the EE should move in the replay ({len(ee)} poses, {moved:.3f} m)"
