"""The page without a browser: the status lines, the task table and the Run/Pause state from real snapshots of an
lwr-teleop session changed one field at a time, and the Parameters folder across a controller switch."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator

import numpy as np
import pytest
import viser

from app.server import free_port
from app.session import Session
from app.state_block import Fault, Snapshot
from app.ui.commands import Commands
from app.ui.controls import run_pause_enabled
from app.ui.params_panel import ParamsPanel
from app.ui.status import status_text
from app.ui.task_panel import UNMEASURED, stack_table
from app.ui.viser_loop import ViserLoop


@pytest.fixture(scope="module")
def session() -> Iterator[Session]:
    """lwr-teleop after a few steps, paused, with the TPM controller (the loop in a thread of this process)."""
    session = Session("lwr-teleop", mode="thread")
    try:
        session.call("pause")
        session.call("set_params", values={"controller": "tpm-paper"})
        session.call("step", n=5)
        yield session
    finally:
        session.close()


@pytest.fixture
def snap(session: Session) -> Snapshot:
    return session.snapshot


def _with(snap: Snapshot, **status: object) -> Snapshot:
    """`snap` with fields of its simulation status replaced."""
    return dataclasses.replace(snap, status=dataclasses.replace(snap.status, **status))


def _lines(text: str) -> list[str]:
    return [line.strip() for line in text.split("\n")]


def test_status_says_what_the_robot_does_before_the_loop_figures(snap: Snapshot) -> None:
    """The status lines name the run state first, then what the robot does in words, and the control loop's timing
    figures after both; a limits line, when there is one, stays last."""
    running = dataclasses.replace(snap, paused=False)
    lines = _lines(status_text(running))
    assert " · running · " in lines[0]
    assert lines[1].startswith("**now** ")
    assert "µs" not in lines[1] and "steps/s" not in lines[1]
    loop = next(i for i, line in enumerate(lines) if line.startswith("**control loop**"))
    assert loop > 1 and "steps/s" in lines[loop]
    assert not any("steps/s" in line for line in lines[:loop])
    limited = _lines(status_text(_with(running, limits="the obstacle approaches faster than the arm can retreat")))
    assert limited[-1].startswith("**limits** the obstacle approaches")


def test_status_words_follow_the_target_the_obstacles_and_a_fault(snap: Snapshot) -> None:
    """The "now" line says how far the target is and whether the arm moves (running) or stands (paused), what the
    avoidance does for the nearest obstacle's distance, and that a fault holds a safe command."""
    target = np.asarray(snap.ee_position) + np.array([0.0, 0.0, 0.25])
    far = _with(snap, target_position=target)
    assert "moving to the target, 0.25 m to go" in status_text(dataclasses.replace(far, paused=False))
    assert "stopped 0.25 m from the target" in status_text(dataclasses.replace(far, paused=True))
    assert "at the target" in status_text(_with(snap, target_position=np.asarray(snap.ee_position)))
    entry = next(e for e in snap.stack if e["kind"] == "avoidance")
    eps1, eps2 = float(entry["eps1"]), float(entry["eps2"])
    words = {
        0.5 * eps1: "closer than eps1",
        0.5 * (eps1 + eps2): "closer than eps2",
        2.0 * eps2: "clear of obstacles",
    }
    for d, expected in words.items():
        assert expected in status_text(_with(snap, d_minimal=d)), d
    faulted = dataclasses.replace(snap, fault=Fault(message="singular", t=snap.t, count=1, active=True))
    assert "holding a safe command" in _lines(status_text(faulted))[1]


def test_task_table_shows_no_nan(snap: Snapshot) -> None:
    """A task without an error to show (NaN: not evaluated, or the avoidance as an equality task) reads as a dash
    in the table, explained under it; no "nan" appears."""
    tasks = [dataclasses.replace(t, error=math.nan) if t.kind == "avoidance" else t for t in snap.tasks]
    table = stack_table(_with(snap, tasks=tasks))
    assert "nan" not in table.lower()
    row = next(line for line in table.split("\n") if "| avoidance" in line)
    assert row.rstrip().endswith(f"| {UNMEASURED} |")
    assert f"{UNMEASURED} no error to show" in table
    measured = [dataclasses.replace(t, error=0.0) for t in snap.tasks]
    assert "no error to show" not in stack_table(_with(snap, tasks=measured))


def test_run_and_pause_are_enabled_only_when_they_change_something(snap: Snapshot) -> None:
    """Running: Pause only; paused: Run only; finished: neither (Reset starts again)."""
    assert run_pause_enabled(dataclasses.replace(snap, paused=False, finished=False)) == (False, True)
    assert run_pause_enabled(dataclasses.replace(snap, paused=True, finished=False)) == (True, False)
    assert run_pause_enabled(dataclasses.replace(snap, paused=True, finished=True)) == (False, False)


def test_controller_switch_keeps_the_shared_parameter_widgets(session: Session) -> None:
    """Rebuilt for the other controller and back, the Parameters folder keeps the widget of every parameter both
    controllers have (the controller dropdown too), showing the new value; only the set-based controller's own
    parameters (manipulability's) are added and removed again."""
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        panel = ParamsPanel(server.gui, Commands(session, ViserLoop(server)))
        tpm = session.snapshot
        panel.rebuild(tpm)
        before = dict(panel._widgets)
        session.call("set_params", values={"controller": "set-based"})
        set_based = session.snapshot
        panel.rebuild(set_based)
        shared = set(tpm.params) & set(set_based.params)
        assert {n for n, h in panel._widgets.items() if h is before.get(n)} == shared
        assert panel._widgets["controller"].value == "set-based"
        assert set(panel._widgets) - shared == {n for n in set_based.params if n.startswith("manipulability.")}
        session.call("set_params", values={"controller": "tpm-paper"})
        panel.rebuild(session.snapshot)
        assert set(panel._widgets) == set(tpm.params)
        assert all(panel._widgets[n] is before[n] for n in shared)
    finally:
        session.call("set_params", values={"controller": "tpm-paper"})
        server.stop()


def test_hierarchy_bars_add_up_and_speak_only_when_something_applies() -> None:
    """The inspector's HTML from the inspector's own document for lwr-teleop with a second position task added (a
    conflict): per level the DOFs taken above, used and left add up to the robot's, in the solved order; the words
    appear for exactly the levels the inspector named, and a task name is escaped."""
    import re

    from app.ui.hierarchy_panel import EXPLAINED, level_rows
    from tb_core.inspect.view import hierarchy_document, stack_view
    from tb_core.scenario import files as scenarios

    sim = scenarios.load("lwr-teleop")
    sim.add_task("position")
    sim.run(50)
    levels = hierarchy_document(stack_view(sim))["levels"]
    page = level_rows(levels, sim.robot.nv)
    rows = re.findall(r"data-task='([^']*)' data-used='(\d+)' data-left='(\d+)' data-situation='([^']*)'", page)
    assert [r[0] for r in rows] == [lv["task"] for lv in levels] == list(sim.last.order)
    free = sim.robot.nv
    for (_, used, left, situation), lv in zip(rows, levels, strict=True):
        assert int(used) + int(left) == free and int(left) == lv["dofs_left"]
        free = int(left)
        assert situation == (lv["situation"] or "")
    assert levels[-1]["task"] == "position_2" and levels[-1]["situation"] == "algorithmic singularity"
    for words, explained in EXPLAINED.items():
        assert (explained in page) == any(lv["situation"] == words for lv in levels)
    quiet = [dict(lv, situation=None, task="<b>x</b>") for lv in levels[:1]]
    assert "&lt;b&gt;x&lt;/b&gt;" in level_rows(quiet, sim.robot.nv)
    assert not any(text in level_rows(quiet, sim.robot.nv) for text in EXPLAINED.values())
