"""A new user's journey through the page in headless Chromium (issue 14): every control, seen from the page.

One server on lwr-teleop and one browser for the module; the tests switch scenarios through the session. Needs
Debian's chromium (see test_browser.py).
"""

from __future__ import annotations

import math
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from browser import browser_context, wait
from test_browser import _project

from app.server import App, free_port
from app.ui.geometry import quat_to_matrix
from app.ui.plots import plot_layout
from app.ui.stale import STALE_TEXT

pytestmark = pytest.mark.browser

# what the page may log: SwiftShader's notices and the deprecation note of viser's bundled three.js
ALLOWED_CONSOLE = re.compile(r"GL Driver Message|WebGL|SwiftShader|THREE\.Clock: This module has been deprecated")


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
        wait(lambda: self.page.get_by_text(f"{name} · t =").count() > 0, what=f"the page showing {name}")

    def choose(self, box: str, option: str) -> None:
        self.page.get_by_role("combobox", name=box, exact=True).click()
        self.page.get_by_role("option", name=option, exact=True).click()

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
        return [(k, t) for k, t in self.console[since:] if k in ("error", "warning") and not ALLOWED_CONSOLE.search(t)]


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
    wait(lambda: j.page.get_by_label(f"enable {j.names()[-1]}", exact=True).count() == 1, what="the checkboxes")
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
    table shows the user's order and the solver's side by side."""
    j = journey
    j.scenario("lwr-teleop")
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
        return {title, min: y.min, max: y.max, values: values.length};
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
        ok = all(c is not None and c["values"] > 10 and c["min"] is not None and c["max"] is not None
                 and math.isfinite(c["min"]) and math.isfinite(c["max"]) for c in want)  # fmt: skip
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
    """After each of four Pause clicks the status line says paused, after each Run it says running."""
    j = journey
    status = re.compile(r"t = [0-9.]+ s · (\w+) ·")
    for _ in range(4):
        for button, state in (("Pause", "paused"), ("Run", "running")):
            j.page.get_by_role("button", name=button, exact=True).click()
            wait(lambda state=state: (m := status.search(j.text())) and m.group(1) == state, timeout=3.0,
                 what=f"the status saying {state}")  # fmt: skip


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
    assert j.app.ui.drawing.target.pointing is not None
    client = next(iter(j.app.viser.get_clients().values()))
    wait(lambda: np.allclose(client.camera.look_at, j.app.viser.initial_camera.look_at, atol=1e-3),
         what="the framed camera")  # fmt: skip
    x, _ = _project(j.page, client, j.snap.ee_position)
    panel = j.page.get_by_role("button", name="Pause").bounding_box()
    assert panel is not None and x < panel["x"] - 20, f"EE at x={x:.0f} px, panel from {panel['x']:.0f} px"
    robot = j.app.ui.drawing.robot
    assert robot is not None
    assert float(j.app.ui.grid.position[2]) <= robot.floor_z + 1e-9
    assert robot.floor_z < -0.3  # the LWR's base capsule reaches below its first joint


# ---------------------------------------------------------------------- the console over a session
SESSION_SECONDS = 30.0  # at least one full round of every control, however long the round takes


def test_a_session_using_every_control_logs_nothing(journey: Journey) -> None:
    """At least SESSION_SECONDS (one round at least) using every control of both live scenarios: the page logs no
    error or warning but SwiftShader's notices (and three.js's deprecation note)."""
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
        j.slider("Speed").press("ArrowRight")
        wait(lambda speed=speed: j.snap.speed != speed, what="the speed changed")
        time.sleep(2.0)
        j.choose("Scenario", "lwr-teleop")
        wait(lambda: j.snap.scenario == "lwr-teleop", what="lwr-teleop")
    time.sleep(2.0)
    problems = j.problems(since)
    assert not problems, f"{len(problems)} console problems, first: {problems[:5]}"


def _drag_target(j: Journey) -> None:
    """One mouse drag along the target gizmo's x arrow (as test_browser's drag test, one attempt)."""
    client = next(iter(j.app.viser.get_clients().values()))
    start = j.snap.target_position.copy()
    axis = np.array([1.0, 0.0, 0.0])
    x0, y0 = _project(j.page, client, start + 0.6 * j.app.ui.target.scale * axis)
    x1, y1 = _project(j.page, client, start + (0.6 * j.app.ui.target.scale + 0.2) * axis)
    j.page.mouse.move(x0, y0)
    j.page.mouse.down()
    for i in range(1, 6):
        j.page.mouse.move(x0 + (x1 - x0) * i / 5, y0 + (y1 - y0) * i / 5)
        time.sleep(0.05)
    j.page.mouse.up()
