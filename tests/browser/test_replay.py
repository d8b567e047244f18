"""A replay written by `tb-demo record` plays in a real headless Chromium from a plain static file server (Python's
`http.server`, no tb-demo running): its time advances, space pauses it, and the robot's nodes move."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

import pytest
from support.browser import browser_context, wait

from app.recording import record
from app.server import free_port

pytestmark = pytest.mark.browser

# a link of the recorded LWR (its four capsules are /robot/g0../robot/g3), and the playback bar's time
NODE = "/robot/g3"
NODE_POSITION = (
    "(name) => { const n = window.__viserMutable && window.__viserMutable.nodeRefFromName[name];"
    " return n ? n.position.toArray() : null; }"
)
PLAYBACK_TIME = (
    "() => { const s = document.querySelector('[role=slider]');"
    " return s ? Number(s.getAttribute('aria-valuenow')) : null; }"
)


@pytest.fixture(scope="module")
def static_replay(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The URL of a recorded lwr-ellipse run (4 s: the EE goes round a good part of its ellipse), served as files."""
    folder = tmp_path_factory.mktemp("replay") / "lwr-ellipse"
    record("lwr-ellipse", folder, duration=4.0, fps=20)
    port = free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1", "--directory", str(folder)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.terminate()
        server.wait(timeout=10)


def _open(context: Any, url: str) -> Any:
    page = context.new_page()
    for _ in range(50):  # the file server takes a moment to listen
        try:
            page.goto(url)
            return page
        except Exception:
            time.sleep(0.1)
    return page.goto(url)


def test_a_recorded_replay_plays_pauses_and_moves_the_robot_from_static_files(static_replay: str) -> None:
    """Opened from the static server, the replay's time advances on its own; space pauses it (its time holds
    still for a second); space again plays it on, and the robot's link is somewhere else than where it was paused;
    the folder's page shows the replay and the run's figure beside it."""
    with browser_context() as context:
        page = _open(context, f"{static_replay}/scene.html")
        wait(lambda: page.evaluate(NODE_POSITION, NODE), timeout=60, what="the recorded robot's node")
        start = wait(lambda: page.evaluate(PLAYBACK_TIME), timeout=30, what="the playback bar")
        wait(lambda: page.evaluate(PLAYBACK_TIME) != start, timeout=30, what="the replay's time to advance")
        page.keyboard.press("Space")
        time.sleep(0.5)
        paused_at, paused_pose = page.evaluate(PLAYBACK_TIME), page.evaluate(NODE_POSITION, NODE)
        time.sleep(1.5)
        assert page.evaluate(PLAYBACK_TIME) == paused_at, "space should pause the replay"
        page.keyboard.press("Space")
        wait(lambda: page.evaluate(PLAYBACK_TIME) != paused_at, timeout=30, what="the replay to play on")

        def moved() -> bool:
            now = page.evaluate(NODE_POSITION, NODE)
            return max(abs(a - b) for a, b in zip(now, paused_pose, strict=True)) > 1e-3

        wait(moved, timeout=30, what="the robot's link to move")

        index = _open(context, f"{static_replay}/index.html")
        wait(lambda: index.evaluate("() => document.querySelector('img').naturalWidth > 0"), what="the figure")
        assert index.frame_locator("iframe").locator("canvas").count() >= 1
