"""The "Compare with..." panel in a real headless Chromium: a ghost with the robot's configuration is drawn on the
robot, one with the other controller leaves it, a refused comparison is shown on the page and changes nothing."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from support.browser import browser_context, wait

from app.server import App, free_port

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def page_app() -> Iterator[tuple[App, Any]]:
    """A server on lwr-teleop and one Chromium page connected to it, its "Compare with..." folder open."""
    app = App("127.0.0.1", free_port(), "lwr-teleop")
    app.start()
    try:
        with browser_context() as context:
            page = context.new_page()
            page.goto(app.url)
            folder = page.get_by_text("Compare with...", exact=True).first
            folder.wait_for(timeout=120_000)  # a page on busy cores (software WebGL) is slow to build
            folder.click(force=True, timeout=120_000)  # the panel above it moves as it updates: never "stable"
            yield app, page
    finally:
        app.stop()


def _choose(page: Any, option: str) -> None:
    # force: on busy cores the panel around it (status, readout, plots) moves as it redraws, and never counts as
    # "stable"; the option gets the click event itself (its list moves with the panel)
    page.get_by_role("combobox", name="Ghost", exact=True).click(force=True, timeout=120_000)
    page.get_by_role("option", name=option, exact=True).dispatch_event("click", timeout=60_000)


def _links_apart(app: App) -> float:
    """The largest distance between a ghost link and the same robot link, as the page is sent them [m]; read on
    viser's loop, between two frames (each frame places both)."""
    robot, ghost = app.ui.drawing.robot, app.ui.ghost

    def apart() -> float:
        return max(
            float(np.linalg.norm(np.asarray(g.position) - np.asarray(r.position)))
            for g, r in zip(ghost.handles, robot.handles, strict=True)
        )

    return app.ui.viser_loop.run(apart)


def _ghost_curves(app: App) -> set[str]:
    """The ghost's series in the page's live plots (drawn dashed)."""
    return {s.name for plot in app.ui.plots.layout for s in plot.series if s.name.startswith("ghost ") and s.reference}


def _move_target(app: App) -> None:
    target = app.session.snapshot.target_position
    app.session.call("set_target", position=[target[0], target[1] - 0.15, target[2] + 0.1])


def test_the_same_configuration_is_drawn_on_the_robot_and_the_other_controller_leaves_it(
    page_app: tuple[App, Any],
) -> None:
    """The preset "the same as the robot" turns a ghost on whose translucent links lie on the robot's (within 1 mm)
    through a 15 cm target move, with a readout of 0.0 mm on the page; "controller set-based" makes a ghost whose
    links end more than 5 mm from the robot's on the same move, the page's readout saying so and its critical
    distance and manipulability dashed in the plots; "off" hides it and its curves."""
    app, page = page_app
    _choose(page, "the same as the robot")
    wait(lambda: app.session.snapshot.ghost is not None, what="a ghost on")
    _move_target(app)
    wait(lambda: all(h.visible for h in app.ui.ghost.handles), what="the ghost drawn")
    for _ in range(10):  # through the move: the arm travels centimetres in a second
        assert _links_apart(app) < 1e-3
        page.wait_for_timeout(100)
    page.get_by_text("EE 0.0 mm", exact=False).wait_for(timeout=20_000)
    _choose(page, "controller set-based")
    wait(lambda: (g := app.session.snapshot.ghost) is not None and g.controller == "set-based", what="set-based")
    _move_target(app)
    wait(lambda: _links_apart(app) > 5e-3, timeout=30.0, what="the ghost away from the robot")
    gap = app.session.snapshot.ghost.ee_gap
    assert gap > 1e-3
    page.get_by_text("Ghost (set-based", exact=False).wait_for(timeout=20_000)
    wait(lambda: _ghost_curves(app) == {"ghost d_minimal", "ghost manipulability"}, what="the ghost's dashed curves")
    _choose(page, "off")
    wait(lambda: app.session.snapshot.ghost is None, what="the ghost off")
    wait(lambda: not any(h.visible for h in app.ui.ghost.handles), what="the ghost hidden")
    wait(lambda: not _ghost_curves(app), what="the ghost's curves gone")


def test_a_refused_comparison_is_shown_on_the_page_and_changes_nothing(page_app: tuple[App, Any]) -> None:
    """Typed overrides with an unknown key, compared, show "Refused" naming the key on the page; the ghost that was
    on (set-based) is still the one on, and the loop steps on."""
    app, page = page_app
    _choose(page, "controller set-based")
    wait(lambda: (g := app.session.snapshot.ghost) is not None and g.controller == "set-based", what="set-based")
    field = page.locator("xpath=//*[normalize-space(text())='Overrides']/following::input[1]")  # its label's input
    field.fill("controllers.tpm-paper.no_such_key=1", timeout=120_000)
    field.press("Enter")
    page.get_by_role("button", name="Compare with these overrides", exact=True).click(timeout=60_000)
    page.get_by_text("no_such_key", exact=False).first.wait_for(timeout=20_000)
    page.get_by_text("Refused:", exact=False).first.wait_for(timeout=20_000)
    t = app.session.snapshot.t
    wait(lambda: app.session.snapshot.t > t + 0.1, what="the loop stepping on")
    ghost = app.session.snapshot.ghost
    assert ghost is not None and ghost.overrides == {"controller": "set-based"}
    assert app.session.snapshot.fault is None
