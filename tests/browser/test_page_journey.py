"""A new user's journey through the page in headless Chromium (issue 14): every control, seen from the page.

One server on lwr-teleop and one browser for the module; the tests switch scenarios through the session. Needs
Debian's chromium (see test_browser.py).
"""

from __future__ import annotations

import contextlib
import math
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from playwright.sync_api import TimeoutError as PlaywrightTimeoutError
from support.browser import browser_context, drag_target_along_x, project_to_page, show_view, wait

from app.server import App, free_port
from app.ui.geometry import quat_to_matrix
from app.ui.plots import plot_layout
from app.ui.stale import STALE_TEXT

pytestmark = pytest.mark.browser

# what the page may log: SwiftShader's notices and the deprecation note of viser's bundled three.js
ALLOWED_CONSOLE = re.compile(r"GL Driver Message|WebGL|SwiftShader|THREE\.Clock: This module has been deprecated")
# viser's client logs (console.log, "(OK) ...") an update that reaches a removed scene node or component: a problem
# of the page's own making, whatever the level it is logged at
STALE_UPDATE = re.compile(r"non-existent")
# lwr-teleop's sphere 0 before issue 21 moved it out of eps2: 0.022 m from link5, the avoidance in the TPM's stack
SPHERE_0_BEFORE = [0.1, 0.5, 0.1]


class Journey:
    def __init__(self, app: App, page: Any) -> None:
        self.app, self.page = app, page
        self.console: list[tuple[str, str]] = []
        page.on("console", lambda m: self.console.append((m.type, m.text)))

    @property
    def snap(self) -> Any:
        return self.app.session.snapshot

    def names(self) -> list[str]:
        return [e["name"] for e in self.snap.stack]

    def scenario(self, name: str) -> None:
        """Switch to `name`, or reset it when it runs already (its initial stack and obstacles)."""
        if self.snap.scenario == name:
            self.app.session.call("reset")
        else:
            self.app.session.call("scenario", timeout=30.0, name=name)
        wait(lambda: self.snap.scenario == name, what=name)
        self.shown(name)

    def choose(self, box: str, option: str) -> None:
        """Pick `option` in the dropdown `box`. A list that closes before the click (the panel rebuilt as the choice
        before took effect, seen in a full run) is opened again, as a person would, up to twice."""
        for attempt in range(3):
            self.page.get_by_role("combobox", name=box, exact=True).click()
            try:
                self.page.get_by_role("option", name=option, exact=True).click(timeout=20_000)
                return
            except PlaywrightTimeoutError:
                if attempt == 2:
                    raise
                self.page.keyboard.press("Escape")  # a list still open, if it is, closes

    def slider(self, label: str) -> Any:
        """The thumb of the slider `label` names: viser gives the thumb no accessible name, its label names the
        slider's root element."""
        root = self.page.locator("label", has_text=re.compile(f"^{re.escape(label)}$")).get_attribute("for")
        return self.page.locator(f"[id='{root}'] [role=slider]")

    def open_folder(self, title: str) -> None:
        """Expand a collapsed folder (no-op when open): its first control must become visible."""
        self.page.get_by_text(title, exact=True).first.click()

    def text(self) -> str:
        return str(self.page.evaluate("() => document.body.innerText"))

    def problems(self, since: int = 0) -> list[tuple[str, str]]:
        """The console's errors and warnings since index `since`, and its logs of updates to removed things."""
        return [
            (k, t)
            for k, t in self.console[since:]
            if (k in ("error", "warning") and not ALLOWED_CONSOLE.search(t)) or STALE_UPDATE.search(t)
        ]

    def shown(self, name: str) -> None:
        """Wait until the page's status line shows scenario `name`."""
        wait(lambda: self.page.get_by_text(f"{name} · t =").count() > 0, timeout=60.0, what=f"the page showing {name}")


@pytest.fixture(scope="module")
def journey() -> Iterator[Journey]:
    app = App("127.0.0.1", free_port(), "lwr-teleop")
    app.start()
    try:
        with browser_context(accept_downloads=True) as context:
            page = context.new_page()
            page.set_default_timeout(60_000)  # software rendering of the arm on 2 busy cores is slow to answer
            j = Journey(app, page)
            page.goto(app.url)
            page.get_by_role("button", name="Pause").wait_for()  # the default: the page loads slowly on busy cores
            wait(lambda: app.viser.get_clients(), what="a viser client")
            yield j
    finally:
        app.stop()


def _no_rejection(j: Journey) -> None:
    assert j.page.get_by_text("rejected").count() == 0, "a command was rejected"


# ---------------------------------------------------------------------- item 1
@pytest.mark.parametrize("controller", ["tpm-paper", "set-based"])
def test_move_buttons_reorder_the_lwr_stack(journey: Journey, controller: str) -> None:
    """In lwr-teleop, with either controller, the panel offers every task of the stack, and up, down, high and low
    each give the server the expected order; none ends in a "rejected" toast."""
    j = journey
    j.scenario("lwr-teleop")
    if controller != j.snap.params["controller"]:
        j.app.session.call("set_params", values={"controller": controller})
    # the new controller's stack in the state first: until then names() is the old stack, whose checkboxes are there
    wait(lambda: j.snap.params["controller"] == controller, what=f"the {controller} stack")
    wait(
        lambda: all(j.page.get_by_label(f"enable {n}", exact=True).count() == 1 for n in j.names()),
        what="every task's checkbox",
    )
    names = j.names()
    for name in names:  # every task of the server's stack has its checkbox (manipulability too)
        assert j.page.get_by_label(f"enable {name}", exact=True).count() == 1, name
    task = names[1]
    expected = {"up": [task, names[0], *names[2:]], "down": names}
    for how in ("up", "down"):
        j.choose("Selected task", task)
        j.page.get_by_role("button", name=how, exact=True).click()
        wait(lambda how=how: j.names() == expected[how], what=f"{task} moved {how}")
    for how, index in (("high", 0), ("low", None)):
        j.choose("Selected task", task)
        j.page.get_by_role("button", name=how, exact=True).click()
        if index is not None:
            wait(lambda: j.names()[0] == task, what=f"{task} moved high")
        else:
            wait(lambda: j.names() != [task, *[n for n in names if n != task]], what=f"{task} moved low")
    _no_rejection(j)


# ---------------------------------------------------------------------- item 2
def test_panel_widgets_survive_order_changes(journey: Journey) -> None:
    """A change of the user's and of the solver's order recreates no widget: the Selected task dropdown and every
    chart stay the same page elements, the selection stays, and the page logs no "non-existent component"; the
    table shows the user's order and the solver's side by side. Sphere 0 sits where it stood before issue 21 moved it
    out of eps2, 0.022 m from link5, so that the avoidance is in the TPM's stack (Algorithm 1) and a move changes
    the solver's order."""
    j = journey
    j.scenario("lwr-teleop")
    j.app.session.call("move_obstacle", id=j.snap.obstacles[0]["id"], position=SPHERE_0_BEFORE)
    j.app.session.call("set_params", values={"controller": "tpm-paper"})
    # this controller's charts drawn: a change of controller changes series, which uPlot draws in a new element
    wait(lambda: j.app.ui.plots.layout == plot_layout(j.snap), what="the controller's plot layout")
    wait(lambda: j.page.locator(".uplot").count() == len(j.app.ui.plots.layout), what="the charts")
    time.sleep(1.0)
    since = len(j.console)
    j.page.evaluate("() => { window.__kept = [...document.querySelectorAll('.uplot')]; }")
    j.page.get_by_role("combobox", name="Selected task", exact=True).evaluate("e => window.__kept.push(e)")
    orders = set()
    for _ in range(3):
        task = j.names()[-1]
        j.choose("Selected task", task)
        j.page.get_by_role("button", name="up", exact=True).click()
        wait(lambda task=task: j.names()[-1] != task, what="a move")
        orders.add(j.snap.order)
        time.sleep(0.5)
        selected = j.page.get_by_role("combobox", name="Selected task", exact=True).input_value()
        assert selected == task, "the selection was lost"
    assert len(orders) > 1, "the solver's order did not change"
    connected = j.page.evaluate("() => window.__kept.map(e => e.isConnected)")
    assert connected and all(connected), f"recreated page elements: {connected}"
    time.sleep(1.0)
    text = j.text()
    assert "your order:" in text and "solver's order now:" in text
    assert not [t for _, t in j.console[since:] if "non-existent component" in t]


# ---------------------------------------------------------------------- item 3
def test_every_viser_write_comes_from_its_event_loop(journey: Journey, monkeypatch: pytest.MonkeyPatch) -> None:
    """While the page runs and its controls are used (clicks, a rejected command, a download), every message queued
    to viser is queued from viser's event loop thread: no thread races viser's wake-up event (the frozen page)."""
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    j = journey
    threads: set[str] = set()
    push = AsyncMessageBuffer.push
    test_thread = threading.current_thread().name

    def spy(self: AsyncMessageBuffer, message: Any) -> None:
        threads.add(threading.current_thread().name)
        push(self, message)

    monkeypatch.setattr(AsyncMessageBuffer, "push", spy)
    j.page.get_by_role("button", name="Pause").click()
    j.page.get_by_role("button", name="Run").click()
    j.choose("Selected task", j.names()[0])
    j.page.get_by_role("button", name="inequality", exact=True).click()  # position has no inequality role
    wait(lambda: j.page.get_by_text("rejected").count() > 0, what="the rejection toast")
    time.sleep(1.0)
    loop_thread = j.app.ui.viser_loop.run(lambda: threading.current_thread().name)
    assert threads - {test_thread} == {loop_thread}, f"viser written from {threads - {test_thread}}"


def test_stale_view_notice_shows_when_updates_stop(journey: Journey) -> None:
    """The stale-view notice is hidden while the page receives updates, shows within 2-4 s once they stop, and
    hides again when they resume."""
    j = journey
    notice = j.page.get_by_text(STALE_TEXT)
    wait(lambda: notice.count() == 1 and not notice.is_visible(), what="a hidden notice")
    j.app.ui.stop()
    try:
        time.sleep(1.0)
        assert not notice.is_visible(), "the notice showed before 2 s"
        wait(lambda: notice.is_visible(), timeout=4.0, what="the stale-view notice")
    finally:
        j.app.ui.start()
    wait(lambda: not notice.is_visible(), timeout=5.0, what="the notice hidden again")


# ---------------------------------------------------------------------- item 4
CHARTS = """() => {
    const u = (window.__viserTestpoints || {}).uplots;
    const charts = u ? (u instanceof Map ? [...u.values()] : Object.values(u)) : [];
    return charts.filter(c => c && c.chart && c.chart.root.isConnected).map(c => {
        const ch = c.chart, y = ch.scales.y || {};
        const title = (ch.root.querySelector('.u-title') || {}).textContent || '';
        const values = ch.data.slice(1).flat().filter(v => v !== null && v !== undefined);
        return {title, min: y.min, max: y.max, rows: ch.data[0].length, values: values.length};
    });
}"""


def test_usm_task_errors_and_mode_timeline_are_drawn(journey: Journey) -> None:
    """In usm-teleop, with a task disabled (its error is a gap), "task errors" and "mode timeline" have data and a
    finite y range: gaps reach uPlot as null, not NaN."""
    j = journey
    j.scenario("usm-teleop")
    j.app.session.call("configure_tasks", order=None, enabled={"sigma_a": False, "sigma_b": False})

    def drawn() -> dict[str, Any] | None:
        charts = {c["title"]: c for c in j.page.evaluate(CHARTS)}
        want = [charts.get(t) for t in ("task errors", "mode timeline")]
        ok = all(
            c is not None
            and c["rows"] >= 2  # a flat line keeps its first and newest rows only (app/ui/plot_history.py)
            and c["values"] >= 2
            and c["min"] is not None
            and c["max"] is not None
            and math.isfinite(c["min"])
            and math.isfinite(c["max"])
            for c in want
        )
        return charts if ok else None

    wait(drawn, what="task errors and mode timeline drawn with a finite y range")


# ---------------------------------------------------------------------- item 5
def test_paper_case_buttons_set_the_checkboxes(journey: Journey) -> None:
    """The paper-case buttons of usm-teleop leave the enable checkboxes showing what the server now has."""
    j = journey
    j.scenario("usm-teleop")
    for case, (a, b) in (("case 4", (True, True)), ("case 1", (False, False)), ("case 3", (True, False))):
        j.page.get_by_role("button", name=case, exact=True).click()
        for name, on in (("sigma_a", a), ("sigma_b", b)):
            box = j.page.get_by_label(f"enable {name}", exact=True)
            wait(lambda box=box, on=on: box.is_checked() == on, timeout=5.0, what=f"{case}: {name} {on}")


def test_status_follows_pause_and_run(journey: Journey) -> None:
    """After each of four Pause clicks the status line says paused and only Run can be clicked, after each Run it
    says running and only Pause can be clicked: the run state reads from the buttons alone."""
    j = journey
    status = re.compile(r"t = [0-9.]+ s · (\w+) ·")
    buttons = {name: j.page.get_by_role("button", name=name, exact=True) for name in ("Run", "Pause")}
    for _ in range(4):
        for button, state, other in (("Pause", "paused", "Run"), ("Run", "running", "Pause")):
            buttons[button].click()
            wait(
                lambda state=state: (m := status.search(j.text())) and m.group(1) == state,
                timeout=3.0,
                what=f"the status saying {state}",
            )
            wait(
                lambda button=button, other=other: buttons[button].is_disabled() and buttons[other].is_enabled(),
                timeout=3.0,
                what=f"{state}: {button} disabled, {other} enabled",
            )


def test_space_r_and_esc_run_reset_and_deselect(journey: Journey) -> None:
    """The intro names the keys; with no field focused, Space pauses the running loop and runs it again, R starts
    the scenario again (its time goes back) and Esc deselects the obstacle selected (its arrows hidden)."""
    from app.ui.obstacles import NONE

    j = journey
    j.scenario("lwr-teleop")
    assert "Space" in j.text() and "Esc" in j.text(), "the intro does not name the keys"
    j.app.session.call("resume")
    wait(lambda: not j.snap.paused and j.snap.t > 0.5, what="the loop running")
    j.page.evaluate("() => document.activeElement && document.activeElement.blur()")
    j.page.keyboard.press("Space")
    wait(lambda: j.snap.paused, what="paused by Space")
    j.page.keyboard.press("Space")
    wait(lambda: not j.snap.paused, what="running again after Space")
    t = j.snap.t
    j.page.keyboard.press("r")
    wait(lambda: j.snap.t < t, what="the scenario reset by R")
    panel, oid = j.app.ui.obstacles, str(j.snap.obstacles[0]["id"])
    j.app.ui.viser_loop.run(lambda: setattr(panel.select, "value", oid))
    wait(lambda: not panel._gizmos[oid].disable_axes, what="the obstacle's arrows once selected")
    j.page.keyboard.press("Escape")
    wait(lambda: panel.select.value == NONE and panel._gizmos[oid].disable_axes, what="deselected by Esc")


def test_status_and_table_speak_in_words(journey: Journey) -> None:
    """In lwr-teleop with the TPM controller (whose avoidance, an equality task, has no error of its own) the status
    line says what the robot does ("now ...") before the control loop's figures, and the task table shows no "nan"
    but a dash, explained under the table."""
    j = journey
    j.scenario("lwr-teleop")
    j.app.session.call("set_params", values={"controller": "tpm-paper"})
    wait(lambda: "no error to show" in j.text(), what="the table's note on the dash")
    text = j.text()
    assert not re.search(r"\bnan\b", text, re.IGNORECASE), "a nan on the page"
    row = next(line for line in text.split("\n") if re.match(r"\s*\d+\s+\S+\s+avoidance", line))
    assert "—" in row, row
    now, loop = text.index("now "), text.index("control loop ")
    state = re.search(r"t = [0-9.]+ s · \w+ ·", text)
    assert state is not None and state.start() < now < loop, "the status's order: state, now, control loop"
    assert "target" in text[now:loop]


def test_legend_is_a_tab_with_its_table(journey: Journey) -> None:
    """The legend is a tab beside the intro, not a collapsed folder: choosing it shows its table, choosing About
    shows the intro again."""
    j = journey
    j.page.get_by_role("tab", name="Legend").click()
    wait(lambda: j.page.get_by_text("critical pair: clear").is_visible(), what="the legend's table")
    j.page.get_by_role("tab", name="About").click()
    wait(lambda: j.page.get_by_text("Drag the arrows", exact=False).is_visible(), what="the intro again")


def test_controller_switch_away_and_back_keeps_both_configurations(journey: Journey) -> None:
    """Choosing the other controller in the panel and back leaves each controller's solver, level and policy as
    they were, and the joint speeds stay moderate."""
    j = journey
    j.scenario("lwr-teleop")
    keys = ("solver", "level", "policy")
    before = {j.snap.params["controller"]: {k: j.snap.params[k] for k in keys}}
    j.app.session.call("set_params", values={"controller": "set-based"})
    before["set-based"] = {k: j.snap.params[k] for k in keys}
    j.app.session.call("set_params", values={"controller": "tpm-paper"})
    j.open_folder("Parameters")
    peak = 0.0
    for name in ("set-based", "tpm-paper", "set-based", "tpm-paper"):
        j.choose("controller", name)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            peak = max(peak, float(np.max(np.abs(j.snap.qdot))))
            time.sleep(0.05)
        assert j.snap.params["controller"] == name
        assert {k: j.snap.params[k] for k in keys} == before[name], name
    assert peak < 20.0, f"joint speed peaked at {peak:.1f} rad/s"
    j.open_folder("Parameters")


def test_new_and_selected_obstacle_have_their_own_radius(journey: Journey) -> None:
    """The selected obstacle's radius field resizes that obstacle only; Add obstacle uses the new-obstacle field."""
    j = journey
    j.scenario("lwr-teleop")
    j.open_folder("Obstacles")
    first = str(j.snap.obstacles[0]["id"])
    j.choose("Selected obstacle", first)
    field = j.page.get_by_label("Selected obstacle radius (m)", exact=True)
    field.fill("0.08")
    field.press("Enter")
    wait(lambda: abs(j.snap.obstacles[0]["radius"] - 0.08) < 1e-9, timeout=5.0, what="the selected obstacle resized")
    count = len(j.snap.obstacles)
    j.page.get_by_role("button", name="Add obstacle", exact=True).click()
    wait(lambda: len(j.snap.obstacles) == count + 1, timeout=5.0, what="a new obstacle")
    assert abs(j.snap.obstacles[-1]["radius"] - 0.05) < 1e-9
    assert abs(j.snap.obstacles[0]["radius"] - 0.08) < 1e-9
    j.open_folder("Obstacles")


# ---------------------------------------------------------------------- item 6
def test_one_click_downloads_a_replayable_trace(journey: Journey) -> None:
    """One click on the download button gives the browser a CSV with the target, pointing and obstacle columns,
    and the EE distance and manipulability on every row."""
    j = journey
    j.scenario("lwr-teleop")
    time.sleep(1.0)
    with j.page.expect_download(timeout=60_000) as info:
        j.page.get_by_role("button", name="Download trace (CSV)").click()
    lines = Path(info.value.path()).read_text().splitlines()
    header = lines[0].split(",")
    for column in ("target_x", "target_y", "target_z", "dir_x", "obs1_x", "obs1_r", "d_ee", "manipulability"):
        assert column in header, column
    rows = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
    assert len(rows) > 10
    for column in ("d_ee", "manipulability", "target_x", "obs1_r"):
        assert np.all(np.isfinite(rows[:, header.index(column)])), column


# ---------------------------------------------------------------------- item 7
def test_first_view_explains_and_shows_the_robot(journey: Journey) -> None:
    """The first view has a title, says what to drag and has a legend; the LWR target's arrows are the world axes,
    the end effector is not under the panel, and the floor grid is below the robot."""
    j = journey
    j.scenario("lwr-teleop")
    text = j.text()
    assert "tb-demo: task-priority control, live" in text and "Drag the arrows" in text and "Legend" in text
    gizmo = j.app.ui.target
    np.testing.assert_allclose(quat_to_matrix(np.asarray(gizmo.wxyz)), np.eye(3), atol=1e-9)
    # the pointing direction's rings exist, shown only with "Drag handles" (issue 23: they covered the target's)
    assert j.app.ui.cone.turn is not None
    assert j.app.ui.cone.turn.visible == j.app.ui.handles.checkbox.value
    client = next(iter(j.app.viser.get_clients().values()))
    wait(
        lambda: np.allclose(client.camera.look_at, j.app.viser.initial_camera.look_at, atol=1e-3),
        what="the framed camera",
    )
    x, _ = _pixel(j, j.snap.ee_position)
    panel = j.page.get_by_role("button", name="Pause").bounding_box()
    assert panel is not None and x < panel["x"] - 20, f"EE at x={x:.0f} px, panel from {panel['x']:.0f} px"
    robot = j.app.ui.drawing.robot
    assert robot is not None
    assert float(j.app.ui.grid.position[2]) <= robot.floor_z + 1e-9
    assert robot.floor_z < -0.3  # the LWR's base capsule reaches below its first joint


# ---------------------------------------------------------------------- issue 13: handles in the scene
def _client(j: Journey) -> Any:
    return next(iter(j.app.viser.get_clients().values()))


def _look_at(j: Journey, point: np.ndarray, from_direction: np.ndarray, distance: float = 0.6) -> None:
    """Point the browser's camera at `point` from `distance` along `from_direction`."""
    d = np.asarray(from_direction, dtype=float)
    show_view(j.page, _client(j), point + distance * d / np.linalg.norm(d), point)


def _pixel(j: Journey, point: np.ndarray) -> tuple[float, float]:
    """Page pixel of a world point in the page's camera."""
    return project_to_page(j.page, _client(j), point)


def _mouse_drag(j: Journey, start: np.ndarray, end: np.ndarray) -> None:
    """Press at world point `start`, move to world point `end` in steps, release."""
    x0, y0 = _pixel(j, start)
    x1, y1 = _pixel(j, end)
    j.page.mouse.move(x0, y0)
    j.page.mouse.down()
    for i in range(1, 11):
        j.page.mouse.move(x0 + (x1 - x0) * i / 10, y0 + (y1 - y0) * i / 10)
        time.sleep(0.05)
    j.page.mouse.up()
    time.sleep(0.5)


def _pose(handle: Any) -> tuple[np.ndarray, np.ndarray]:
    """(position, rotation) of a scene node in its parent's frame."""
    return np.asarray(handle.position, dtype=float), quat_to_matrix(np.asarray(handle.wxyz))


def _drag_arrow(
    j: Journey, origin: np.ndarray, axis: np.ndarray, scale: float, by: float, changed: Any, view: np.ndarray
) -> bool:
    """Drag a gizmo's arrow (from `origin` along `axis`, `scale` long) by `by` m, seen from `view`, until `changed()`;
    True when a drag did it."""
    _look_at(j, origin + 0.5 * scale * axis, view)
    for fraction in (0.6, 0.75, 0.45, 0.9):
        grab = origin + fraction * scale * axis
        _mouse_drag(j, grab, grab + by * axis)
        if changed():
            return True
    return False


def _within(predicate: Any, seconds: float) -> bool:
    """Whether `predicate()` becomes true within `seconds`."""
    deadline = time.monotonic() + seconds
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


def _param(j: Journey, name: str) -> float:
    return float(j.snap.params[name])


def _paused(j: Journey) -> None:
    """lwr-teleop from its start, paused: the arm and the critical pair stay where they are while a test drags."""
    j.scenario("lwr-teleop")
    j.app.session.call("set_params", values={"controller": "tpm-paper"})
    j.app.session.call("pause")
    wait(lambda: j.app.ui.cone.rim is not None and j.app.ui.avoidance.handles, what="the scene handles")
    j.page.get_by_label("Drag handles", exact=True).check()  # they show on demand (issue 23)
    wait(lambda: j.app.ui.cone.turn is not None and j.app.ui.cone.turn.visible, what="the handles shown")
    time.sleep(0.5)


def _rim_pose(j: Journey) -> tuple[np.ndarray, np.ndarray]:
    """The rim handle's world position and its arrow's world direction (`/cone` is not rotated)."""
    cone = j.app.ui.cone
    apex, _ = _pose(cone.frame)
    _, R = _pose(cone.axis)
    return apex + R @ np.asarray(cone.rim.handle.position, dtype=float), R[:, 0]


def test_dragging_the_cone_rim_sets_the_half_angle_and_its_field(journey: Journey) -> None:
    """A mouse drag of the cone's rim handle outwards widens the session's pointing half-angle, and the panel's
    number field shows the new value; a half-angle set through the API moves the rim handle to that angle."""
    from app.ui.cone import rim_position

    j = journey
    _paused(j)
    try:
        before = _param(j, "pointing.half_angle_deg")
        origin, arrow = _rim_pose(j)
        _, R = _pose(j.app.ui.cone.axis)
        assert _drag_arrow(
            j,
            origin,
            arrow,
            j.app.ui.cone.rim.handle.scale,
            0.06,
            lambda: _param(j, "pointing.half_angle_deg") > before + 2.0,
            view=R[:, 1],
        ), "no drag of the rim handle widened the cone"
        after = _param(j, "pointing.half_angle_deg")
        j.open_folder("Parameters")
        field = j.page.get_by_label("pointing.half_angle_deg", exact=True)
        wait(lambda: abs(float(field.input_value()) - after) < 1e-6, what=f"the number field at {after}")
        j.open_folder("Parameters")
        j.app.session.call("set_params", values={"pointing.half_angle_deg": 30.0})
        wait(
            lambda: np.allclose(j.app.ui.cone.rim.handle.position, rim_position(30.0), atol=1e-6),
            what="the rim handle at 30 deg",
        )
    finally:
        j.app.session.call("resume")


def test_turning_the_cone_rings_sets_the_pointing_direction(journey: Journey) -> None:
    """A mouse drag along a rotation ring of the gizmo at the cone's apex turns the session's pointing direction and
    keeps the target's position; a direction set through the API turns the gizmo's z axis to it."""
    j = journey
    _paused(j)
    try:
        cone = j.app.ui.cone
        before, target = j.snap.pointing_direction.copy(), j.snap.target_position.copy()
        apex, _ = _pose(cone.frame)
        R = quat_to_matrix(np.asarray(cone.turn.wxyz))
        # the ring of the rotation about the gizmo's y axis: a quarter circle from its z to its x, 0.65 scale wide
        # (drei's PivotControls); seen along y, dragged along its tangent at 45 degrees
        r = 0.65 * cone.turn.scale
        on_ring = apex + r * (R[:, 2] + R[:, 0]) / math.sqrt(2)
        tangent = (R[:, 0] - R[:, 2]) / math.sqrt(2)
        _look_at(j, apex, R[:, 1], distance=0.5)
        turned = False
        for shift in (0.0, 0.004, -0.004, 0.008):
            grab = on_ring + shift * (R[:, 2] + R[:, 0]) / math.sqrt(2)
            _mouse_drag(j, grab, grab + 0.05 * tangent)
            if float(np.dot(j.snap.pointing_direction, before)) < math.cos(math.radians(5.0)):
                turned = True
                break
        assert turned, f"no drag along the ring turned the pointing direction: {j.snap.pointing_direction}, {before}"
        np.testing.assert_allclose(j.snap.target_position, target, atol=1e-9)
        j.app.session.call("set_target", position=target.tolist(), direction=[0.0, 0.0, 1.0])
        wait(lambda: quat_to_matrix(np.asarray(cone.turn.wxyz))[2, 2] > 1 - 1e-6, what="the rings turned to +z")
    finally:
        j.app.session.call("resume")


def test_dragging_the_avoidance_rings_sets_eps1_and_eps2(journey: Journey) -> None:
    """A mouse drag of the eps2 ring's handle outwards raises the session's avoidance.eps2, and the panel's field
    shows it; eps1 dragged past eps2 is refused by the session (a toast; eps1 stays below eps2 and its handle goes
    back to the value that holds); values set through the API move the handles to them."""
    j = journey
    _paused(j)
    try:
        zone = j.app.ui.avoidance
        centre, R = _pose(zone.zone)
        handle = zone.handles["eps2"].handle
        eps2 = _param(j, "avoidance.eps2")
        assert _drag_arrow(
            j,
            centre + R[:, 0] * eps2,
            R[:, 0],
            handle.scale,
            0.05,
            lambda: _param(j, "avoidance.eps2") > eps2 + 0.01,
            view=R[:, 2],
        ), "no drag of the eps2 handle widened its ring"
        j.open_folder("Parameters")
        field = j.page.get_by_label("avoidance.eps2", exact=True)
        wait(lambda: abs(float(field.input_value()) - _param(j, "avoidance.eps2")) < 1e-6, what="the eps2 field")
        j.open_folder("Parameters")
        eps1, eps2 = _param(j, "avoidance.eps1"), _param(j, "avoidance.eps2")
        toasts = j.page.get_by_text("set_params rejected")
        before = toasts.count()
        centre, R = _pose(zone.zone)
        assert _drag_arrow(
            j,
            centre + R[:, 0] * eps1,
            R[:, 0],
            zone.handles["eps1"].handle.scale,
            eps2 - eps1 + 0.05,
            lambda: toasts.count() > before,
            view=R[:, 2],
        ), "no drag of the eps1 handle past eps2 was refused"
        assert _param(j, "avoidance.eps1") < _param(j, "avoidance.eps2")
        wait(
            lambda: np.allclose(
                zone.handles["eps1"].handle.position, (_param(j, "avoidance.eps1"), 0.0, 0.0), atol=1e-6
            ),
            what="the eps1 handle back at the value that holds",
        )
        j.app.session.call("set_params", values={"avoidance.eps1": 0.04, "avoidance.eps2": 0.12})
        wait(
            lambda: (
                np.allclose(zone.handles["eps1"].handle.position, (0.04, 0.0, 0.0), atol=1e-6)
                and np.allclose(zone.handles["eps2"].handle.position, (0.12, 0.0, 0.0), atol=1e-6)
            ),
            what="the handles at 0.04 and 0.12 m",
        )
    finally:
        j.app.session.call("resume")


def test_clicking_an_obstacle_selects_it_and_shows_only_its_arrows(journey: Journey) -> None:
    """With "none" chosen in the panel no obstacle shows arrows; a click on a sphere selects that obstacle in the
    panel and shows its arrows only."""
    j = journey
    _paused(j)
    try:
        panel = j.app.ui.obstacles
        j.open_folder("Obstacles")
        j.choose("Selected obstacle", "none")
        wait(lambda: panel.select.value == "none", what="no obstacle selected")
        j.open_folder("Obstacles")
        wait(lambda: all(g.disable_axes for g in panel._gizmos.values()), what="no arrows without a selection")
        oid = str(j.snap.obstacles[1]["id"])
        centre = np.asarray(j.snap.obstacles[1]["position"], dtype=float)
        _look_at(j, centre, np.array([0.3, -1.0, 0.4]), distance=0.5)
        x, y = _pixel(j, centre)
        for _ in range(3):  # a click can land while the software renderer still draws the last view
            j.page.mouse.click(x, y)
            if _within(lambda: panel.select.value == oid, seconds=5.0):
                break
        assert panel.select.value == oid, f"no click selected obstacle {oid}"
        wait(lambda: [o for o, g in panel._gizmos.items() if not g.disable_axes] == [oid], what="its arrows only")
    finally:
        j.app.session.call("resume")


def test_status_says_what_the_mode_means(journey: Journey) -> None:
    """With the set-based controller the status line says which set-based tasks are held at their limits, in words,
    not only a mode number."""
    j = journey
    j.scenario("lwr-teleop")
    j.app.session.call("set_params", values={"controller": "set-based"})
    wait(
        lambda: re.search(r"set-based mode \d+: (every set-based task is inside its limits|holding \w+)", j.text()),
        what="the mode in words",
    )
    j.app.session.call("set_params", values={"controller": "tpm-paper"})
    wait(lambda: "no set-based tasks" in j.text(), what="the TPM's mode in words")


# ---------------------------------------------------------------------- obstacles that move (issue 21)
@pytest.mark.parametrize("controller", ["tpm-paper", "set-based"])
def test_an_obstacle_dragged_onto_the_arm_at_rest_keeps_its_distance(journey: Journey, controller: str) -> None:
    """In lwr-teleop with either controller, one sphere dragged with the mouse (its x arrow, about 0.1 m/s in 2 mm
    moves) from 0.3 m onto the elbow of the arm at rest: the state's critical distance stays at or above eps1 - 5 mm
    the whole time, and the page draws the critical pair orange within eps2 and red within eps1, as the distance
    says."""
    from app.ui.avoidance import ACTIVE, CLEAR, CLOSE
    from tb_core.scenario import files as scenarios

    j = journey
    j.scenario("lwr-teleop")
    j.app.session.call("set_params", values={"controller": controller})
    for ob in j.snap.obstacles[1:]:
        j.app.session.call("remove_obstacle", id=ob["id"])
    oid = str(j.snap.obstacles[0]["id"])
    j.app.session.call("move_obstacle", id=oid, position=[1.5, 1.5, 1.5])  # out of the way while the arm settles
    time.sleep(3.0)
    j.app.session.call("set_target", position=j.snap.ee_position.tolist())
    time.sleep(1.0)
    model = scenarios.build(scenarios.load_config("lwr-teleop")).robot
    model.update(np.asarray(j.snap.q_pin, dtype=float))
    elbow = model.placements[model.frame_id("dh3"), 9:12].copy()
    j.app.session.call("move_obstacle", id=oid, position=(elbow - np.array([0.3, 0.0, 0.0])).tolist())
    entry = next(e for e in j.snap.stack if e["kind"] == "avoidance")
    eps1, eps2 = float(entry["eps1"]), float(entry["eps2"])
    wait(lambda: j.snap.d_minimal > eps1, what="the sphere's start clear of the arm")
    opened = not j.page.get_by_role("combobox", name="Selected obstacle", exact=True).is_visible()
    if opened:  # closed again at the end: the other tests open the folder themselves
        j.open_folder("Obstacles")
    j.choose("Selected obstacle", oid)
    panel = j.app.ui.obstacles
    wait(lambda: not panel._gizmos[oid].disable_axes, what="the sphere's arrows")

    seen: list[tuple[float, Any]] = []
    done = threading.Event()

    def watch() -> None:
        while not done.is_set():
            seen.append((float(j.snap.d_minimal), j.app.ui.avoidance._color))
            time.sleep(0.01)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()

    def position() -> np.ndarray:
        return np.asarray(next(o for o in j.snap.obstacles if o["id"] == oid)["position"], dtype=float)

    try:
        # 2 mm moves 20 ms apart, as a mouse at 50 Hz sends them at 0.1 m/s (5 mm moves would each close the
        # distance by the whole margin before the controller has seen the sphere move)
        moved = drag_target_along_x(
            j.page, _client(j), panel._gizmos[oid], position, length=0.3, steps=150, period=0.02
        )
        time.sleep(1.0)
    finally:
        done.set()
        watcher.join()
    assert float(np.linalg.norm(moved - elbow)) < 0.15, f"the drag should bring the sphere onto the elbow: {moved}"
    lowest = min(d for d, _ in seen)
    assert lowest >= eps1 - 5e-3, f"{controller}: the critical distance went down to {lowest:.4f} m"
    colours = {colour for _, colour in seen}
    assert ACTIVE in colours or CLOSE in colours, f"the pair never turned orange or red: {colours}"
    final = j.snap.d_minimal
    expected = CLOSE if final < eps1 else ACTIVE if final < eps2 else CLEAR
    wait(lambda: j.app.ui.avoidance._color == expected, what=f"the pair's colour for {final:.3f} m")
    if opened:
        j.open_folder("Obstacles")


def test_every_pair_the_avoidance_acts_on_is_drawn(journey: Journey) -> None:
    """lwr-teleop with the TPM acting on 3 distances, paused at its start with its sphere 0 where it stood before
    issue 21 moved it out of eps2, so that two pairs lie within eps2 (the sphere against two links): the page draws
    the critical pair as before and the other pair as its own segment between the state's witness points, each
    coloured by its distance (red within eps1, orange within eps2), and the browser logs no error; back at 1
    distance the extra segment goes."""
    from app.ui.avoidance import ACTIVE, CLOSE, pair_color

    j = journey
    j.scenario("lwr-teleop")
    since = len(j.console)
    j.app.session.call("pause")
    j.app.session.call("move_obstacle", id=j.snap.obstacles[0]["id"], position=SPHERE_0_BEFORE)
    j.app.session.call("set_params", values={"controller": "tpm-paper", "distances": 3})
    j.app.session.call("step", n=5)
    entry = next(e for e in j.snap.stack if e["kind"] == "avoidance")
    eps = {k: float(entry[k]) for k in ("eps1", "eps2")}
    wait(lambda: j.snap.pairs is not None and len(j.snap.pairs) >= 2, what="two pairs in the state")
    pairs = np.array(j.snap.pairs)
    inside = [row for row in pairs if row[1] < eps["eps2"]]
    assert len(inside) >= 2, f"the sphere at link5 should give two pairs within eps2: {pairs[:, 0]}"
    drawing = j.app.ui.avoidance
    others = inside[1:]
    expected_points = np.array([(row[2:5], row[5:8]) for row in others])
    expected_colours = {pair_color(row[1], eps) for row in others}

    def drawn() -> bool:
        points = np.asarray(drawing.others.points)
        return (
            drawing.others.visible
            and points.shape == expected_points.shape
            and np.allclose(points, expected_points, atol=1e-3)
        )

    wait(drawn, what="the second pair's segment at the state's witness points")
    colours = {tuple(int(x) for x in c[0]) for c in np.asarray(drawing.others.colors)}
    assert colours == expected_colours and colours <= {ACTIVE, CLOSE}, colours
    critical = np.asarray(drawing.pair.points)[0]
    assert np.allclose(critical, [pairs[0, 2:5], pairs[0, 5:8]], atol=1e-3), "the critical pair as the state says"
    assert drawing._color == pair_color(float(pairs[0, 0]), eps)
    ends = np.asarray(drawing.other_ends.points)
    assert np.allclose(ends, expected_points.reshape(-1, 3), atol=1e-3), "the witness points of the other pairs"
    time.sleep(1.0)  # the page has had the frames
    assert not j.problems(since), j.problems(since)
    j.app.session.call("set_params", values={"distances": 1})
    j.app.session.call("step", n=1)
    wait(lambda: not drawing.others.visible, what="the extra segment gone at one distance")
    j.app.session.call("resume")


# ---------------------------------------------------------------------- the console over a session
def test_controller_and_scenario_switches_log_nothing(journey: Journey) -> None:
    """Controller switches both ways in lwr-teleop's panel (twice, the second pair in quick succession) and scenario
    switches both ways between lwr-teleop and usm-teleop in the Scenario dropdown: the page logs no error or warning
    but SwiftShader's notices, and no update of a removed component or scene node ("non-existent")."""
    j = journey
    j.scenario("lwr-teleop")
    j.app.session.call("set_params", values={"controller": "tpm-paper"})
    time.sleep(2.0)
    since = len(j.console)
    j.open_folder("Parameters")
    for name in ("set-based", "tpm-paper"):
        j.choose("controller", name)
        wait(lambda name=name: j.snap.params["controller"] == name, what=name)
        time.sleep(2.0)  # the panel rebuilt and drawn before the next switch
    j.choose("controller", "set-based")
    j.choose("controller", "tpm-paper")
    wait(lambda: j.snap.params["controller"] == "tpm-paper", what="tpm-paper again")
    j.open_folder("Parameters")
    for name in ("usm-teleop", "lwr-teleop"):
        j.choose("Scenario", name)
        wait(lambda name=name: j.snap.scenario == name, timeout=60.0, what=name)
        j.shown(name)
        time.sleep(2.0)
    time.sleep(2.0)
    problems = j.problems(since)
    assert not problems, f"{len(problems)} console problems, first: {problems[:5]}"


SESSION_SECONDS = 30.0  # at least one full round of every control, however long the round takes


def test_a_session_using_every_control_logs_nothing(journey: Journey) -> None:
    """At least SESSION_SECONDS (one round at least) using every control of both live scenarios, controller and
    scenario switches both ways among them: the page logs no error or warning but SwiftShader's notices (and
    three.js's deprecation note), and no update of a removed component or scene node."""
    j = journey
    since = len(j.console)
    start = time.monotonic()
    page = j.page
    rounds = 0
    while time.monotonic() - start < SESSION_SECONDS or rounds < 1:
        rounds += 1
        j.scenario("lwr-teleop")
        for button in ("Pause", "Step", "Run", "Reset"):
            page.get_by_role("button", name=button, exact=True).click()
        for how in ("up", "down", "high", "low"):
            j.choose("Selected task", j.names()[1])
            page.get_by_role("button", name=how, exact=True).click()
        j.choose("New task", "orientation")
        page.get_by_role("button", name="Add task", exact=True).click()
        wait(lambda: "orientation" in j.names(), what="orientation added")
        page.get_by_label("enable orientation", exact=True).click()
        j.choose("Selected task", "orientation")
        page.get_by_role("button", name="Remove task", exact=True).click()
        wait(lambda: "orientation" not in j.names(), what="orientation removed")
        j.open_folder("Obstacles")
        page.get_by_role("button", name="Add obstacle", exact=True).click()
        wait(lambda: len(j.snap.obstacles) == 4, what="an obstacle added")
        j.choose("Selected obstacle", str(j.snap.obstacles[-1]["id"]))
        page.get_by_role("button", name="Remove obstacle", exact=True).click()
        wait(lambda: len(j.snap.obstacles) == 3, what="the obstacle removed")
        j.open_folder("Obstacles")
        j.open_folder("Parameters")
        j.choose("controller", "set-based")
        j.choose("controller", "tpm-paper")
        j.open_folder("Parameters")
        _drag_target(j)
        _use_scene_handles(j)
        with page.expect_download(timeout=60_000):
            page.get_by_role("button", name="Download trace (CSV)").click()
        j.choose("Scenario", "usm-teleop")
        wait(lambda: j.snap.scenario == "usm-teleop", what="usm-teleop")
        for case in ("case 1", "case 2", "case 3", "case 4"):
            page.get_by_role("button", name=case, exact=True).click()
        page.get_by_label("enable base", exact=True).click()
        page.get_by_label("enable base", exact=True).click()
        j.choose("Selected task", "sigma_b")
        page.get_by_role("button", name="high", exact=True).click()
        speed = j.snap.speed
        # a key press can land before the thumb has focus while the software renderer is busy (seen once in a full
        # run): a person presses again, and so does this
        for _ in range(3):
            j.slider("Speed").press("ArrowRight")
            with contextlib.suppress(AssertionError):
                wait(lambda speed=speed: j.snap.speed != speed, timeout=10.0, what="the speed changed")
                break
        assert j.snap.speed != speed, "three presses of ArrowRight on the Speed slider left the speed as it was"
        time.sleep(2.0)
        j.choose("Scenario", "lwr-teleop")
        wait(lambda: j.snap.scenario == "lwr-teleop", what="lwr-teleop")
    time.sleep(2.0)
    problems = j.problems(since)
    assert not problems, f"{len(problems)} console problems, first: {problems[:5]}"


def _drag_target(j: Journey) -> None:
    """One mouse drag along the target gizmo's x arrow (as test_browser's drag test, one attempt)."""
    start = j.snap.target_position.copy()
    axis = np.array([1.0, 0.0, 0.0])
    _mouse_drag(j, start + 0.6 * j.app.ui.target.scale * axis, start + (0.6 * j.app.ui.target.scale + 0.2) * axis)


def _use_scene_handles(j: Journey) -> None:
    """One drag of each scene handle of issue 13 (cone rim, cone rings, eps1 and eps2) and a click on an obstacle,
    one attempt each, as a user would try them."""
    cone, zone = j.app.ui.cone, j.app.ui.avoidance
    origin, arrow = _rim_pose(j)
    _, R = _pose(cone.axis)
    _look_at(j, origin, R[:, 1])
    _mouse_drag(j, origin + 0.6 * cone.rim.handle.scale * arrow, origin + (0.6 * cone.rim.handle.scale + 0.04) * arrow)
    apex, _ = _pose(cone.frame)
    R = quat_to_matrix(np.asarray(cone.turn.wxyz))
    on_ring = apex + 0.65 * cone.turn.scale * (R[:, 2] + R[:, 0]) / math.sqrt(2)
    _look_at(j, apex, R[:, 1], distance=0.5)
    _mouse_drag(j, on_ring, on_ring + 0.03 * (R[:, 0] - R[:, 2]) / math.sqrt(2))
    if zone.zone is not None and zone.zone.visible:
        centre, R = _pose(zone.zone)
        for eps in ("eps2", "eps1"):
            grab = centre + R[:, 0] * (_param(j, f"avoidance.{eps}") + 0.6 * zone.handles[eps].handle.scale)
            _look_at(j, grab, R[:, 2])
            _mouse_drag(j, grab, grab + 0.02 * R[:, 0])
    centre = np.asarray(j.snap.obstacles[0]["position"], dtype=float)
    _look_at(j, centre, np.array([0.3, -1.0, 0.4]), distance=0.5)
    j.page.mouse.click(*_pixel(j, centre))
