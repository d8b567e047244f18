"""The "Compare with..." panel in a real headless Chromium: a ghost with the robot's configuration is drawn on the
robot, one that differs (the other controller, or on the one-controller usm-teleop another solver) leaves it, on the
LWR, the swimming manipulator and a URDF arm; the ghost's critical pair is drawn between its witness points; a
refused comparison is shown on the page and changes nothing."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from support.browser import browser_context, wait

from app.server import App, free_port
from app.ui.deadband import POSITION_M
from app.ui.ghost_panel import presets
from app.ui.robot_meshes import MeshRobotDrawing

pytestmark = pytest.mark.browser

# scenario -> (the preset whose ghost differs from the robot there, the target move [m] its arm follows in a second)
ROBOTS = {
    # usm-teleop has one controller (srmtp): the TPM solver on its stack, 34 mm from it after a 0.3 m move in 1 s
    # (without its base task the ghost's base drifts, but its EE stays within 0.5 mm of the robot's)
    "usm-teleop": ("solver tpm", np.array([0.0, -0.3, 0.0])),
    "panda-teleop": ("controller set-based", np.array([0.0, -0.15, 0.1])),
}
LWR_MOVE = np.array([0.0, -0.15, 0.1])
DRAWN = POSITION_M + 1e-6  # m: a drawn point lags the state by up to the deadband, and the page's floats are 32-bit


@contextlib.contextmanager
def _page(scenario: str) -> Iterator[tuple[App, Any]]:
    """A server on `scenario` and one Chromium page connected to it, its "Compare with..." folder open."""
    app = App("127.0.0.1", free_port(), scenario)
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


@pytest.fixture(scope="module")
def page_app() -> Iterator[tuple[App, Any]]:
    """A server on lwr-teleop and one Chromium page connected to it, its "Compare with..." folder open."""
    with _page("lwr-teleop") as opened:
        yield opened


def _choose(page: Any, option: str) -> None:
    # force: on busy cores the panel around it (status, readout, plots) moves as it redraws, and never counts as
    # "stable"; the option gets the click event itself (its list moves with the panel)
    page.get_by_role("combobox", name="Ghost", exact=True).click(force=True, timeout=120_000)
    page.get_by_role("option", name=option, exact=True).dispatch_event("click", timeout=60_000)


def _robot_links(app: App) -> list[np.ndarray]:
    """Where the ghost's links are at the robot's configuration as last drawn: the robot's own capsules (the
    papers' robots, drawn from the same URDF capsules as the ghost), or a URDF arm's collision shapes (the ghost's)
    placed where the robot was drawn (its visual meshes are other nodes). Read on viser's loop."""
    drawing = app.ui.drawing.robot
    if isinstance(drawing, MeshRobotDrawing):
        return [shape.place(drawing.robot.placements[shape.frame_id])[1] for shape in drawing.shapes]
    assert drawing is not None
    return [np.asarray(h.position) for h in drawing.handles]


def _links_apart(app: App) -> float:
    """The largest distance between a ghost link and the same robot link, as the page is sent them [m]; read on
    viser's loop, between two frames (each frame places both)."""
    ghost = app.ui.ghost

    def apart() -> float:
        return max(
            float(np.linalg.norm(np.asarray(g.position) - r))
            for g, r in zip(ghost.handles, _robot_links(app), strict=True)
        )

    return app.ui.viser_loop.run(apart)


def _ghost_curves(app: App) -> set[str]:
    """The ghost's series in the page's live plots (drawn dashed)."""
    return {s.name for plot in app.ui.plots.layout for s in plot.series if s.name.startswith("ghost ") and s.reference}


def _move_target(app: App, by: np.ndarray = LWR_MOVE) -> None:
    target = np.asarray(app.session.snapshot.target_position, dtype=float)
    app.session.call("set_target", position=(target + by[: len(target)]).tolist())


def _drawn_pair(app: App) -> tuple[bool, np.ndarray, np.ndarray]:
    """The ghost's critical pair as the page is sent it: shown, its dashes' points, its end dots."""
    ghost = app.ui.ghost
    return app.ui.viser_loop.run(
        lambda: (ghost.pair.visible, np.asarray(ghost.pair.points), np.asarray(ghost.pair_ends.points))
    )


def _on_the_robot_then_away(app: App, page: Any, other: str, move: np.ndarray) -> None:
    """The preset "the same as the robot": links within 1 mm of the robot's through a target move, a readout of
    0.0 mm; then `other`: links more than 5 mm away after another move, the readout naming the ghost."""
    _choose(page, "the same as the robot")
    wait(lambda: app.session.snapshot.ghost is not None, timeout=60.0, what="a ghost on")
    _move_target(app, move)
    wait(lambda: all(h.visible for h in app.ui.ghost.handles), what="the ghost drawn")
    for _ in range(10):  # through the move: the arm travels centimetres in a second
        assert _links_apart(app) < 1e-3
        page.wait_for_timeout(100)
    page.get_by_text("EE 0.0 mm", exact=False).wait_for(timeout=20_000)
    overrides = presets(app.session.snapshot)[other]
    _choose(page, other)
    wait(lambda: (g := app.session.snapshot.ghost) is not None and g.overrides == overrides, timeout=60.0, what=other)
    _move_target(app, -move)
    wait(lambda: _links_apart(app) > 5e-3, timeout=30.0, what="the ghost away from the robot")
    assert app.session.snapshot.ghost.ee_gap > 1e-3
    page.get_by_text("Ghost (", exact=False).wait_for(timeout=20_000)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", list(ROBOTS))
def test_the_ghost_is_on_the_robot_with_its_configuration_and_leaves_it_with_another(scenario: str) -> None:
    """On usm-teleop and on panda-teleop (a URDF arm, its ghost drawn with its collision shapes): the preset "the
    same as the robot" draws the ghost's links within 1 mm of the robot's through a target move, the page reading
    0.0 mm; the preset that differs there (usm-teleop, of one controller: the TPM solver instead of srmtp; the Panda:
    the set-based controller) draws them more than 5 mm away after one more move, the EE gap above 1 mm."""
    other, move = ROBOTS[scenario]
    with _page(scenario) as (app, page):
        _on_the_robot_then_away(app, page, other, move)


def test_the_same_configuration_is_drawn_on_the_robot_and_the_other_controller_leaves_it(
    page_app: tuple[App, Any],
) -> None:
    """The preset "the same as the robot" turns a ghost on whose translucent links lie on the robot's (within 1 mm)
    through a 15 cm target move, with a readout of 0.0 mm on the page; "controller set-based" makes a ghost whose
    links end more than 5 mm from the robot's on the same move, the page's readout saying so and its critical
    distance and manipulability dashed in the plots; its critical pair is drawn as dashes from the state's ghost
    witness point to its obstacle point (the loop paused: within the 0.1 mm deadband, every dash on that segment);
    "off" hides the ghost, its pair and its curves."""
    app, page = page_app
    _on_the_robot_then_away(app, page, "controller set-based", LWR_MOVE)
    assert app.session.snapshot.ghost.controller == "set-based"
    page.get_by_text("Ghost (set-based", exact=False).wait_for(timeout=20_000)
    wait(lambda: _ghost_curves(app) == {"ghost d_minimal", "ghost manipulability"}, what="the ghost's dashed curves")
    app.session.call("pause")
    try:
        ghost = app.session.snapshot.ghost
        assert ghost.witness is not None and ghost.witness_obstacle is not None

        def drawn_on_the_state() -> bool:
            shown, dashes, ends = _drawn_pair(app)
            return (
                shown
                and float(np.abs(dashes[0, 0] - ghost.witness).max()) <= DRAWN
                and float(np.abs(dashes[-1, 1] - ghost.witness_obstacle).max()) <= DRAWN
                and float(np.abs(ends - np.array([ghost.witness, ghost.witness_obstacle])).max()) <= DRAWN
            )

        wait(drawn_on_the_state, what="the ghost's pair drawn between the state's witness points")
        _, dashes, _ = _drawn_pair(app)
        along = ghost.witness_obstacle - ghost.witness
        off_line = np.cross(dashes.reshape(-1, 3) - ghost.witness, along / np.linalg.norm(along))
        assert float(np.linalg.norm(off_line, axis=1).max()) < DRAWN
    finally:
        app.session.call("resume")
    _choose(page, "off")
    wait(lambda: app.session.snapshot.ghost is None, what="the ghost off")
    wait(lambda: not any(h.visible for h in app.ui.ghost.handles), what="the ghost hidden")
    wait(lambda: not _drawn_pair(app)[0], what="the ghost's pair hidden")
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
