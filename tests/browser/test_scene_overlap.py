"""The first view of an arm's page in a real headless Chromium reads at a glance: no text label and no handle is drawn
over another.

Boxes are the page pixels of the server's scene nodes projected with the browser's own camera
(tests/support/scene_boxes.py: viser draws its labels on the GPU, so there is no DOM box to read).
"""

from __future__ import annotations

import time

import pytest
from support.browser import browser_context, wait
from support.scene_boxes import overlapping, page_boxes

from app.server import App, free_port

pytestmark = pytest.mark.browser

SCENE_NODES = "() => { const t = window.__viserSceneTree; return t ? Object.keys(t.getState()) : []; }"


@pytest.mark.parametrize("scenario", ["lwr-teleop", "panda-teleop"])
def test_no_label_or_handle_overlaps_another_in_the_first_view(scenario: str) -> None:
    """Once the page has drawn the critical pair's distance and the target gizmo, the page box of every shown text
    label and handle (gizmo) is disjoint from every other one's, seen from the camera the page opened with; the
    target gizmo and at least one label are among them, so the check is not empty."""
    app = App("127.0.0.1", free_port(), scenario)
    app.start()
    try:
        with browser_context() as context:
            page = context.new_page()
            page.set_default_timeout(180_000)  # the Panda's page on loaded cores: minutes
            page.goto(app.url)
            client = wait(lambda: next(iter(app.viser.get_clients().values()), None), 120.0, "a viser client")
            page.get_by_role("button", name="Pause").wait_for()
            scene = app.viser.scene
            wait(lambda: "/critical/distance" in page.evaluate(SCENE_NODES), 60.0, "the distance label in the page")
            wait(lambda: scene._handle_from_node_name["/critical/distance"].text, 30.0, "a critical distance")
            time.sleep(3.0)  # the arm reaches its target; the first view is the one a person looks at
            boxes = page_boxes(page, client, scene)
    finally:
        app.stop()
    names = {b.name for b in boxes}
    assert "/target" in names and "/critical/distance" in names, names
    clashes = overlapping(boxes)
    assert not clashes, "\n".join(f"{a} overlaps {b}" for a, b in clashes)
