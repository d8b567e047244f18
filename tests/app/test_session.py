"""The session loop on its own (no web): commands between steps, synchronous errors, faults, real-time pacing."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
from support.snapshots import wait_for

from app.session import Session
from app.transport import SessionError


@pytest.fixture
def usm() -> Iterator[Session]:
    session = Session("usm-teleop", mode="thread", test_hooks=True)
    try:
        yield session
    finally:
        session.close()


def test_loop_runs_in_real_time(usm: Session) -> None:
    """At speed 1 simulated time advances and never runs ahead of the wall clock (usm-teleop, 100 Hz): the loop
    sleeps to its deadlines. How close it keeps to real time on a busy machine is measured by bench/loop_jitter.py,
    not asserted here."""
    w0, t0 = time.monotonic(), usm.snapshot.t
    time.sleep(1.0)
    snap = usm.snapshot
    w1 = time.monotonic()
    assert snap.t > t0
    assert (snap.t - t0) <= (w1 - w0) * 1.05 + 2 * snap.dt
    assert snap.loop.rate_hz <= 100.0 * 1.05


def test_rejected_command_raises_in_the_caller_and_changes_nothing(usm: Session) -> None:
    """A bad value reaches the caller as ValueError naming it, and the target stays as it was."""
    before = usm.snapshot.target_position.copy()
    with pytest.raises(ValueError, match=r"target\.position"):
        usm.call("set_target", position=[np.nan, 1.0])
    with pytest.raises(ValueError, match="unknown command"):
        usm.call("fly")
    assert np.array_equal(usm.snapshot.target_position, before)


def test_command_is_visible_in_the_next_snapshot(usm: Session) -> None:
    """Once call() returns, the published snapshot already shows the change."""
    usm.call("set_target", position=[1.5, 1.0], heading=0.2)
    assert usm.snapshot.target_position[:2] == pytest.approx([1.5, 1.0])
    assert usm.snapshot.target_heading == pytest.approx(0.2)


def test_pause_step_and_speed(usm: Session) -> None:
    """Paused, time stands still and step advances one dt; at speed 2 simulated time advances, never faster than
    twice the wall clock (a busy machine may make it slower, so no lower bound on the rate is asserted)."""
    usm.call("pause")
    t0 = usm.snapshot.t
    time.sleep(0.1)
    assert usm.snapshot.t == t0
    usm.call("step", n=3)
    assert usm.snapshot.t == pytest.approx(t0 + 3 * usm.snapshot.dt)
    usm.call("speed", factor=2.0)
    usm.call("resume")
    w1, t1 = time.monotonic(), usm.snapshot.t
    time.sleep(0.5)
    t2, w2 = usm.snapshot.t, time.monotonic()
    assert usm.snapshot.speed == 2.0
    assert t2 > t1
    assert (t2 - t1) / (w2 - w1) <= 2.0 * 1.1 + 2 * usm.snapshot.dt / (w2 - w1)
    with pytest.raises(ValueError, match="speed"):
        usm.call("speed", factor=0.0)


def test_fault_never_kills_the_loop(usm: Session) -> None:
    """An exception inside the step holds the safe command (zero velocity), is reported, and reset clears it."""
    usm.call("inject_fault", steps=-1)
    snap = wait_for(usm, lambda s: s.fault is not None and s.fault.active)
    t_fault = snap.t
    held = wait_for(usm, lambda s: s.t > t_fault + 0.1)
    assert np.allclose(held.qdot, 0.0)
    assert held.q == pytest.approx(snap.q)  # the robot does not move while held
    usm.call("reset")
    assert usm.snapshot.fault is None
    wait_for(usm, lambda s: s.t > 0.1 and s.fault is None and np.linalg.norm(s.qdot) > 0)


def test_fault_hook_is_off_unless_asked() -> None:
    """Fault injection is a test hook: a normal session refuses it."""
    session = Session("usm-teleop", mode="thread")
    try:
        with pytest.raises(ValueError, match="test hook"):
            session.call("inject_fault", steps=1)
    finally:
        session.close()


def test_overruns_are_counted_without_catch_up() -> None:
    """When steps cost more than the period (lwr-ellipse at speed 10: 100 us, less than one step costs in Python)
    the loop counts overruns and never runs faster than the target."""
    session = Session("lwr-ellipse", mode="thread")
    try:
        session.call("speed", factor=10.0)  # a 100 us period: every step overruns
        time.sleep(1.0)
        snap = session.snapshot
        assert snap.loop.overruns > 0
        assert snap.loop.rate_hz < snap.loop.target_hz
        assert session.call("snapshot") is None  # still answering commands
    finally:
        session.close()


def test_headless_scenario_stops_at_its_duration() -> None:
    """A headless scenario watched live pauses itself (finished) at its duration; reset starts it again.
    Stepped by command rather than by the clock, so that a slow machine changes nothing."""
    session = Session("usm-case1", mode="thread")
    try:
        session.call("pause")
        session.call("step", timeout=120.0, n=6001 - round(session.snapshot.t / session.snapshot.dt))
        snap = wait_for(session, lambda s: s.finished, timeout=10.0)
        assert snap.paused and snap.t >= snap.duration - 1e-9
        session.call("reset")
        assert not session.snapshot.finished
    finally:
        session.close()


def test_scenario_switch_and_unknown_name(usm: Session) -> None:
    """Switching builds the new scenario fresh; an unknown name is a ValueError and keeps the old one."""
    with pytest.raises(ValueError, match="unknown scenario"):
        usm.call("scenario", name="nope")
    assert usm.snapshot.scenario == "usm-teleop"
    usm.call("scenario", name="usm-case4", timeout=30.0)
    assert usm.snapshot.scenario == "usm-case4" and usm.snapshot.t < 0.5


def test_process_mode_behaves_like_thread_mode() -> None:
    """The loop in its own process answers commands, reports rejections and stops cleanly."""
    session = Session("usm-teleop", mode="process", realtime=False)
    try:
        session.call("set_target", position=[1.0, 2.0])
        assert session.snapshot.target_position[:2] == pytest.approx([1.0, 2.0])
        with pytest.raises(ValueError, match="finite"):
            session.call("set_target", position=[1.0, np.inf])
        wait_for(session, lambda s: s.t > 0.2)
    finally:
        session.close()
    with pytest.raises(SessionError):
        session.call("pause")


def test_a_command_that_timed_out_is_never_applied(usm: Session) -> None:
    """With the loop busy on a long step, a target command that times out raises SessionError saying it was not
    applied, and once the loop is free the target is still the old one."""
    import threading

    before = usm.snapshot.target_position.copy()
    stepping = threading.Thread(target=lambda: usm.call("step", timeout=60.0, n=100_000))  # seconds of work
    stepping.start()
    time.sleep(0.2)
    with pytest.raises(SessionError, match="will not be applied"):
        usm.call("set_target", timeout=0.1, position=[1.7, 1.1])
    assert stepping.is_alive(), "the step ended before the target timed out: the test proves nothing"
    stepping.join()
    usm.call("snapshot")
    assert np.array_equal(usm.snapshot.target_position, before)
