"""A URDF arm's page in a real headless Chromium (tests/support/browser.py): panda-teleop draws the Panda's visual
meshes (loaded off viser's loop) for the browser, and a drag of the target gizmo moves the server's target with the
arm following it.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from support.browser import browser_context, drag_target_along_x, wait

from app.server import App, free_port
from tb_core.robot.urdf import geometry_model

pytestmark = pytest.mark.browser

SCENE_NODES = "() => { const t = window.__viserSceneTree; return t ? Object.keys(t.getState()) : null; }"


@pytest.fixture(scope="module")
def panda_page() -> Iterator[tuple[App, Any]]:
    """A server on panda-teleop and one Chromium page connected to it, short (software rendering is slow) but wide
    enough that the panel leaves the target gizmo in view."""
    app = App("127.0.0.1", free_port(), "panda-teleop")
    app.start()
    try:
        with browser_context(width=1100, height=600) as context:
            page = context.new_page()
            page.goto(app.url)
            wait(lambda: app.viser.get_clients(), timeout=60.0, what="a viser client")
            yield app, page
    finally:
        app.stop()


def test_the_panda_is_drawn_with_its_meshes(panda_page: tuple[App, Any]) -> None:
    """Every visual geometry of the Panda's URDF becomes a mesh node of the browser's scene tree (as the client
    holds it, not as the server sent it), next to the collision shapes' nodes."""
    app, page = panda_page
    visuals = geometry_model(app.session.snapshot.robot_source, pin.GeometryType.VISUAL).ngeoms
    assert visuals >= 9  # link0 to link7 and the hand, at least

    def meshes() -> list[str] | None:
        nodes = page.evaluate(SCENE_NODES)
        assert nodes is not None, "this viser client exposes no window.__viserSceneTree"
        drawn = [n for n in nodes if n.startswith("/robot/visual/")]
        return drawn if len(drawn) >= visuals else None

    drawn = wait(meshes, timeout=90.0, what=f"{visuals} visual mesh nodes in the browser")
    assert sorted(drawn) == sorted(f"/robot/visual/{i}" for i in range(visuals))
    assert any(n.startswith("/robot/collision/") for n in page.evaluate(SCENE_NODES))


def test_dragging_the_gizmo_moves_the_target_and_the_panda_follows(panda_page: tuple[App, Any]) -> None:
    """A mouse drag along the gizmo's x arrow moves the session's target along that arrow by more than 5 cm, and
    the Panda's EE then comes to within 1 cm of the new target."""
    app, page = panda_page
    client = next(iter(app.viser.get_clients().values()))
    drag_target_along_x(page, client, app.ui.target, lambda: app.session.snapshot.target_position.copy(), 0.15)
    wait(
        lambda: np.linalg.norm(app.session.snapshot.ee_position - app.session.snapshot.target_position) < 0.01,
        timeout=30.0,
        what="the Panda's EE at the dragged target",
    )
