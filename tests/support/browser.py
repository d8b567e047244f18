"""Headless Chromium for the browser tests: Debian's chromium driven by playwright, one fresh profile per context.

Needs Debian's chromium at /usr/bin/chromium; with TB_REQUIRE_BROWSER=1 (CI) a missing browser is a failure, else
the test is skipped.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.ui.geometry import quat_to_matrix

CHROMIUM = Path("/usr/bin/chromium")
# SwiftShader gives WebGL without a GPU; the rest keeps Chromium off the network, which this machine has not
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
# The scene's canvas draws at this fraction of its CSS size on every page (viser's own `fixedDpr` setting, set in
# the URL before the page reads it). SwiftShader's cost follows the pixels drawn: with lwr-teleop running, a page
# got 0.7 frames/s at full size, 4 at 0.5 and 8 at 0.25 (60 with the canvas hidden), and every click waits for
# frames. The page's layout, its CSS pixels and so every click and drag position are unchanged.
RENDER_SCALE = 0.25
_FIXED_DPR = f"""(() => {{
  const url = new URL(window.location.href);
  if (url.protocol.startsWith("http") && !url.searchParams.has("fixedDpr")) {{
    url.searchParams.set("fixedDpr", "{RENDER_SCALE}");
    window.history.replaceState(window.history.state, "", url);
  }}
}})();"""


def require_chromium() -> Path:
    """The browser's path; skips the test (fails it under TB_REQUIRE_BROWSER=1) when it is not installed."""
    if CHROMIUM.is_file():
        return CHROMIUM
    message = f"{CHROMIUM} is missing (apt-get install -y chromium)"
    if os.environ.get("TB_REQUIRE_BROWSER") == "1":
        pytest.fail(message)
    pytest.skip(message)


@contextlib.contextmanager
def browser_context(width: int = 1100, height: int = 720, **options: Any) -> Iterator[Any]:
    """A playwright browser context of its own profile (its own cookies and storage), closed and removed after."""
    from playwright.sync_api import sync_playwright

    chromium = require_chromium()
    profile = tempfile.mkdtemp(prefix="tb-chromium-")
    try:
        with sync_playwright() as pw:
            context = pw.chromium.launch_persistent_context(
                profile,
                executable_path=str(chromium),
                args=FLAGS,
                viewport={"width": width, "height": height},
                **options,
            )
            context.add_init_script(_FIXED_DPR)
            try:
                yield context
            finally:
                context.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def wait(predicate: Callable[[], Any], timeout: float = 20.0, what: str = "condition") -> Any:
    """Poll `predicate` until it is truthy; its value, or AssertionError naming `what` after `timeout` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


# three.js counts the frames its renderer drew; viser's page exposes the renderer's info for tests
_FRAMES_DRAWN = (
    "() => { const t = window.__viserTestpoints; return t && t.rendererInfo ? t.rendererInfo.render.frame : null; }"
)


def wait_drawn(page: Any, frames: int = 2, timeout: float = 20.0) -> None:
    """Return once the page's scene has drawn `frames` more frames: what it shows (a new camera view, say) is on
    the canvas. The page draws on demand, and a change asks for frames, so this waits for the software renderer,
    at whatever rate it draws, not for a fixed time."""
    start = page.evaluate(_FRAMES_DRAWN)
    assert start is not None, "the page exposes no renderer info (window.__viserTestpoints)"
    wait(lambda: page.evaluate(_FRAMES_DRAWN) >= start + frames, timeout, f"{frames} frames drawn")


def show_view(page: Any, client: Any, position: np.ndarray, look_at: np.ndarray) -> None:
    """Move the browser's camera to `position`, looking at `look_at`, and return once the page has drawn that view:
    the browser has sent back a camera that looks there (the server's copy changes at once when set) and the scene
    has drawn frames after it."""
    camera = client.camera
    moves = not (np.allclose(camera.position, position) and np.allclose(camera.look_at, look_at))
    # position first: the browser keeps its orbit offset when only the look-at point changes
    camera.position = position
    camera.look_at = look_at
    sent = camera.update_timestamp
    if moves:  # a camera that does not move is not sent back
        wait(
            lambda: camera.update_timestamp > sent and np.allclose(camera.look_at, look_at, atol=1e-3),
            what="the browser's camera",
        )
    wait_drawn(page)


def project_to_page(page: Any, client: Any, point: np.ndarray) -> tuple[float, float]:
    """Page pixel of a world point in the browser's camera (OpenCV convention: x right, y down, z forward).

    The camera's image is the scene's canvas, which starts below the page's title bar, not at the page's corner;
    its size on the page is the canvas's, not the camera's image size (the render resolution, which viser lowers
    while the software renderer is slow)."""
    cam = client.camera
    R = quat_to_matrix(np.asarray(cam.wxyz))
    p = R.T @ (np.asarray(point) - np.asarray(cam.position))
    left, top, width, height = page.evaluate(
        "() => { const r = document.querySelector('canvas').getBoundingClientRect();"
        " return [r.left, r.top, r.width, r.height]; }"
    )
    f = 0.5 * height / math.tan(0.5 * cam.fov)
    return left + width / 2 + f * p[0] / p[2], top + height / 2 + f * p[1] / p[2]


def drag_target_along_x(
    page: Any,
    client: Any,
    gizmo: Any,
    target: Callable[[], np.ndarray],
    length: float = 0.4,
    steps: int = 10,
    period: float = 0.05,
) -> np.ndarray:
    """Drag the target gizmo `length` m along its x arrow with the mouse, in `steps` moves `period` s apart, until
    `target()` (the session's target, or any gizmo's position) moves along it by more than 5 cm; that position, or
    the test fails."""
    start = target().copy()
    show_view(page, client, start + np.array([0.0, -1.2, 2.2]), start)
    axis = quat_to_matrix(np.asarray(gizmo.wxyz))[:, 0]  # the x arrow turns with the target heading
    # a press can land on another handle of the gizmo (or miss it while the software renderer catches up): each
    # attempt starts from where the target is now and succeeds only by a move along the x arrow
    for fraction in (0.6, 0.75, 0.45, 0.9, 0.3, 0.65, 0.8, 0.5):
        start = target().copy()
        x0, y0 = project_to_page(page, client, start + fraction * gizmo.scale * axis)
        x1, y1 = project_to_page(page, client, start + (fraction * gizmo.scale + length) * axis)
        page.mouse.move(x0, y0)
        page.mouse.down()
        for i in range(1, steps + 1):
            page.mouse.move(x0 + (x1 - x0) * i / steps, y0 + (y1 - y0) * i / steps)
            time.sleep(period)
        page.mouse.up()
        time.sleep(0.5)
        moved = target()
        if float(np.dot(moved - start, axis)) > 0.05:
            return moved
    pytest.fail("no drag along the gizmo's x arrow moved the target along it")
