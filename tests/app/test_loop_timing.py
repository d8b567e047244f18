"""What the loop says of its own timing, from the figures it keeps: a step that does not fit its period (with
hysteresis), and a long command that holds it (busy for a bound, then wedged)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import replace

import pytest

from app.loop.liveness import LONG_COMMAND_TIMEOUT, STALE_AFTER, busy_text, staleness
from app.loop.timer import OVER_PERIOD_CLEAR, OVER_PERIOD_MIN_STEPS, STATS_WINDOW, LoopTimer
from app.session import Session
from app.state_block import Busy

DT = 1e-3  # s, a 1 kHz scenario's step


def feed(timer: LoopTimer, steps: int, step_s: float, interval_s: float) -> None:
    """`steps` recorded steps of `step_s` seconds each, started `interval_s` apart (after the last one recorded)."""
    start = timer.step_times[(timer.steps - 1) % STATS_WINDOW] + interval_s if timer.steps else 100.0
    for i in range(steps):
        timer.record_step(start + i * interval_s, start + i * interval_s + step_s)


def test_a_step_over_its_period_is_said_with_the_real_time_factor() -> None:
    """A median step of 1.4 ms against a 1 ms period is said in words: what the step takes, the period, and the
    real-time factor the achieved rate gives (steps 1.4 ms apart: 0.71x); a step that fits says nothing."""
    timer = LoopTimer()
    feed(timer, 500, 0.4e-3, 1e-3)
    assert timer.stats(1.0, DT, paused=True).over_period is None
    timer.reset()
    feed(timer, 500, 1.4e-3, 1.4e-3)
    words = timer.stats(1.0, DT, paused=True).over_period
    assert words == "the step takes 1.4 ms, over the 1 ms period: the robot runs at 0.71x real time"


def test_the_words_do_not_flicker_near_the_period() -> None:
    """Hysteresis: once said, the words stay while the median step is between OVER_PERIOD_CLEAR of the period and
    the period, and go only below it; before OVER_PERIOD_MIN_STEPS steps nothing is judged; a reset clears them."""
    timer = LoopTimer()
    feed(timer, OVER_PERIOD_MIN_STEPS - 1, 2e-3, 2e-3)
    assert timer.stats(1.0, DT, paused=True).over_period is None  # too few steps to judge
    feed(timer, STATS_WINDOW, 1.05e-3, 1.05e-3)
    assert timer.stats(1.0, DT, paused=True).over_period is not None
    between = (1.0 + OVER_PERIOD_CLEAR) / 2 * 1e-3
    feed(timer, STATS_WINDOW, between, 1.0e-3)
    assert "over the 1 ms period" in (timer.stats(1.0, DT, paused=True).over_period or "")
    feed(timer, STATS_WINDOW, 1.0e-3 * OVER_PERIOD_CLEAR * 0.95, 1.0e-3)
    assert timer.stats(1.0, DT, paused=True).over_period is None
    feed(timer, STATS_WINDOW, 1.05e-3, 1.05e-3)
    assert timer.stats(1.0, DT, paused=True).over_period is not None
    timer.reset()
    assert timer.stats(1.0, DT, paused=True).over_period is None


def test_the_period_is_the_speeds() -> None:
    """At speed 4 a 1 kHz scenario's period is 0.25 ms: a 0.4 ms step is over it, and the factor is the achieved
    rate's (steps 0.4 ms apart: 2.5x real time, under the 4x asked)."""
    timer = LoopTimer()
    feed(timer, 500, 0.4e-3, 0.4e-3)
    assert timer.stats(4.0, DT, paused=True).over_period == (
        "the step takes 0.4 ms, over the 0.25 ms period: the robot runs at 2.5x real time"
    )


@pytest.fixture(scope="module")
def usm() -> Iterator[Session]:
    session = Session("usm-teleop", mode="thread", realtime=False)
    try:
        yield session
    finally:
        session.close()


def test_a_busy_loop_is_alive_within_the_commands_bound_and_wedged_past_it(usm: Session) -> None:
    """A loop whose last frame says it began a long command is alive (no staleness, busy in words) however old the
    frame, up to LONG_COMMAND_TIMEOUT after the command began; past it, it is wedged and the reason names the
    command. A silent loop not busy is stale past STALE_AFTER."""
    now = time.monotonic()
    snap = usm.snapshot
    silent = replace(snap, wall=now - STALE_AFTER - 1.0)
    assert "made no step" in (staleness(silent) or "")
    busy = replace(silent, wall=now - 20.0, busy=Busy("'step'", now - 20.0))
    assert staleness(busy) is None
    assert (busy_text(busy) or "").startswith("running 'step' for 20.")
    wedged = replace(busy, busy=Busy("'step'", now - LONG_COMMAND_TIMEOUT - 1.0))
    reason = staleness(wedged) or ""
    assert "'step'" in reason and f"over the {LONG_COMMAND_TIMEOUT:.0f} s" in reason
    assert staleness(snap) is None and busy_text(snap) is None


def test_a_long_command_is_announced_in_the_state_block_and_withdrawn(usm: Session) -> None:
    """While the loop runs a batch of steps its state block says so (busy with 'step', since before the batch);
    once the command is answered, the block no longer does, and health has no busy."""
    seen: list[Busy] = []
    usm.call("pause")
    done = False

    def watch() -> None:
        while not done:
            if (b := usm.snapshot.busy) is not None:
                seen.append(b)
            time.sleep(0.001)

    watcher = threading.Thread(target=watch)
    t0 = time.monotonic()
    watcher.start()
    try:
        usm.call("step", timeout=LONG_COMMAND_TIMEOUT, n=1000)  # usm-teleop: 0.2-0.5 s of steps
    finally:
        done = True
        watcher.join()
    assert seen and seen[0].command == "'step'" and seen[0].since >= t0
    assert usm.snapshot.busy is None and usm.health.busy is None
