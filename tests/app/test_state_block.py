"""The state block (app/state_block.py): whole frames under a writer that never waits, and commands acknowledged with
the step they took effect at."""

from __future__ import annotations

import multiprocessing as mp
import threading
import time

import numpy as np
import pytest
from support.snapshots import wait_for

from app.session import Session
from app.state_block import LoopState, LoopStats, StateBlock, StateReader, StateWriter
from tb_core.controller.report import TaskReport
from tb_core.scenario.simulation import Status

HAMMER_SECONDS = 2.0
FRAMES_PER_DOC = 50  # the writer replaces its rare document every this many frames


def _frame(i: int) -> tuple[Status, LoopState, list[dict]]:
    """Frame i of the hammer: every number derived from i, and `manipulability` the checksum of the others."""
    x = float(i)
    q = np.full(7, x)
    ee = np.array([x, -x, 2 * x])
    tasks = [TaskReport(f"task{i % 3}", "position", "equality", True, i % 2 == 0, False, x, -x)]
    checksum = float(q.sum() + ee.sum() + sum(r.value + r.error for r in tasks))
    status = Status(
        t=x,
        q=q,
        qdot=-q,
        q_pin=q,
        ee_position=ee,
        ee_rotation=np.eye(3) * x,
        target_position=ee + 1.0,
        target_heading=None,
        manipulability=checksum,
        manipulability_bounds=(),
        mode=i % 5,
        frozen=(f"f{i % 7}",),
        order=(f"task{i % 3}",),
        tasks=tasks,
        controller="main",
    )
    loop = LoopState(
        seq=i, step=i, paused=False, finished=False, speed=1.0, fault=None, loop=LoopStats(steps=i), teleop_seq=i
    )
    return status, loop, [{"id": f"o{i % 4}", "position": [x, x, x], "radius": 0.1}]


def _doc(version: int) -> dict:
    keys = ("description", "urdf_path", "root", "stack", "task_kinds", "params", "param_choices", "controls")
    return {
        **dict.fromkeys(keys),
        "scenario": f"doc{version}",
        "dt": 0.001,
        "duration": 1.0,
        "target_range": 1.0,
        "robot_source": None,
        "path": None,
    }


def hammer(name: str, seconds: float, written: mp.Value) -> None:  # type: ignore[valid-type]
    """Body of the writer process: frames as fast as it can for `seconds`, a new document every FRAMES_PER_DOC."""
    block = StateBlock(name)
    writer = StateWriter(block)
    docs: dict[int, tuple[object]] = {}  # identity keys, one per document version
    deadline = time.monotonic() + seconds
    i = 0
    while time.monotonic() < deadline:
        i += 1
        version = i // FRAMES_PER_DOC
        status, loop, obstacles = _frame(i)
        writer.write(status, loop, obstacles, docs.setdefault(version, (object(),)), lambda v=version: _doc(v))
    written.value = i
    block.close()


@pytest.mark.slow  # a spawned writer imports the app: 5-30 s on the shared 2-core machine
def test_readers_never_see_a_torn_frame() -> None:
    """With another process writing frames as fast as it can, every snapshot three reader threads take is one whole
    frame with its own document: its numbers agree with each other and with their checksum, its strings and
    obstacle ids belong to the same frame, its document is the one that frame was written with, and the sequence
    never goes back."""
    block = StateBlock()
    written = mp.get_context("spawn").Value("q", 0)
    writer = mp.get_context("spawn").Process(target=hammer, args=(block.name, HAMMER_SECONDS, written))
    writer.start()
    failures: list[str] = []
    checked: list[int] = []
    mid_write = [0]  # reads that found the writer in the middle of a frame: the race the seqlock is for happened

    def read() -> None:
        reader = StateReader(block)
        last, n = -1, 0
        while writer.is_alive() or n == 0:
            mid_write[0] += block.seq & 1
            snap = reader.snapshot()
            if snap is None:
                continue
            i = int(snap.t)
            status = snap.status
            checksum = status.q.sum() + status.ee_position.sum() + sum(r.value + r.error for r in status.tasks)
            problems = [
                (not np.all(status.q == i), "q"),
                (not np.all(status.qdot == -i), "qdot"),
                (not np.array_equal(status.ee_position, [i, -i, 2 * i]), "ee_position"),
                (not np.array_equal(status.ee_rotation, np.eye(3) * i), "ee_rotation"),
                (status.manipulability != checksum, "checksum"),
                (status.order != (f"task{i % 3}",) or status.frozen != (f"f{i % 7}",), "strings"),
                (status.tasks[0].active != (i % 2 == 0), "task flags"),
                (snap.obstacles[0]["id"] != f"o{i % 4}" or snap.obstacles[0]["position"] != [i, i, i], "obstacles"),
                (snap.seq != i or snap.step != i or snap.teleop_seq != i or snap.loop.steps != i, "loop state"),
                (snap.scenario != f"doc{i // FRAMES_PER_DOC}", "document"),
                (i < last, "sequence went back"),
            ]
            failures.extend(f"frame {i}: {what}" for bad, what in problems if bad)
            last, n = i, n + 1
        checked.append(n)

    readers = [threading.Thread(target=read) for _ in range(3)]
    for r in readers:
        r.start()
    for r in readers:
        r.join(timeout=HAMMER_SECONDS + 30)
    writer.join(timeout=30)
    block.close()
    assert not failures, failures[:10]
    assert written.value > 4 * FRAMES_PER_DOC and min(checked) > 100, (written.value, checked)  # many of each
    assert mid_write[0] > 0, "no read ever met the writer mid-frame: the test did not race"


def test_a_writer_killed_mid_frame_leaves_the_last_whole_frame() -> None:
    """A frame left half written (its sequence odd, as a killed writer leaves it) is never read: readers keep the
    last whole frame, and the next writer's first frame is read whole."""
    block = StateBlock(shared=False)
    StateWriter(block).write(*_frame(1), (object(),), lambda: _doc(0))
    reader = StateReader(block)
    assert reader.snapshot().t == 1.0  # type: ignore[union-attr]
    block.header[0] += 1  # a writer killed between its two stores of the sequence...
    block.numbers[:] = -7.0  # ... after scribbling over the frame
    assert reader.snapshot().t == 1.0  # type: ignore[union-attr]
    assert StateReader(block).snapshot() is None  # a new reader has no whole frame to give
    StateWriter(block).write(*_frame(2), (object(),), lambda: _doc(0))  # the loop that replaces it
    snap = reader.snapshot()
    assert snap is not None and snap.t == 2.0 and np.all(snap.q == 2.0) and snap.scenario == "doc0"


@pytest.fixture(params=["thread", "process"])
def teleop(request: pytest.FixtureRequest) -> Session:
    session = Session("lwr-teleop", mode=request.param, realtime=False)
    yield session
    session.close()


def _target_rows(session: Session) -> np.ndarray:
    columns, data = session.call("trace")
    at = list(columns).index("target_x")
    return data[:, at : at + 3]


def test_a_command_is_acknowledged_with_the_step_it_took_effect_at(teleop: Session) -> None:
    """A running loop acknowledges a target with step s: the trace's target is the old one in every row before s
    and the new one from row s on, and the snapshot read once the command returns is of a step after s."""
    wait_for(teleop, lambda s: s.t > 0.05)
    old = teleop.snapshot.target_position.copy()
    new = old + np.array([0.0, 0.05, -0.03])
    applied = teleop.command("set_target", position=new.tolist())
    snap = teleop.snapshot
    assert snap.step > applied.step  # the answer is read after the step that first used the command
    assert np.allclose(snap.target_position, new)
    teleop.call("pause")
    rows = _target_rows(teleop)
    assert np.allclose(rows[: applied.step], old) and np.allclose(rows[applied.step :], new), applied.step


def test_a_paused_loop_acknowledges_the_step_the_command_will_take_effect_at(teleop: Session) -> None:
    """Paused after k steps, a command is answered at once with step k, its change already in the snapshot; the
    next step made is step k and uses it."""
    teleop.call("pause")
    teleop.call("reset")
    teleop.call("step", n=7)
    new = (teleop.snapshot.target_position + 0.02).tolist()
    applied = teleop.command("set_target", position=new)
    assert applied.step == 7 == teleop.snapshot.step
    assert np.allclose(teleop.snapshot.target_position, new)
    teleop.call("step", n=3)
    rows = _target_rows(teleop)
    assert len(rows) == 10 and np.allclose(rows[7:], new) and not np.allclose(rows[6], new)


def test_a_refused_command_changes_nothing_in_the_block(teleop: Session) -> None:
    """A target the simulation refuses raises ValueError naming it, and the state block's next frames show the
    target as it was."""
    teleop.call("pause")
    before = teleop.snapshot
    with pytest.raises(ValueError, match=r"target\.position"):
        teleop.call("set_target", position=[0.1, float("nan"), 0.2])
    teleop.call("snapshot")
    after = teleop.snapshot
    assert after.seq > before.seq and np.array_equal(after.target_position, before.target_position)
