"""Whether a loop is alive, by what it last published: the bounds, the supervisor's record, and the words for a
stale or busy loop. Both supervisors (the shared session's, app/session.py; the visitors', app/visitors.py) judge
their loops by these.

A running loop publishes every SNAPSHOT_PERIOD of simulated time (10 ms at speed 1, 200 ms at the lowest speed), a
paused one every HEARTBEAT: a loop whose latest snapshot is older than STALE_AFTER is not alive (stopped, wedged in a
step, or its host is), and one silent for STUCK_AFTER is killed and restarted like a dead one. A command that may
hold the loop for long (LONG_COMMANDS) is announced in a frame first (`Busy`): the loop is then busy, not silent,
for at most LONG_COMMAND_TIMEOUT (its callers' timeout), and stuck past it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from app.state_block import Snapshot

HEARTBEAT = 0.25
STALE_AFTER = 1.0
STUCK_AFTER = 3.0
LONG_COMMANDS = frozenset({"scenario", "step", "ghost"})  # a scenario's (or a ghost's) build, a batch of steps
LONG_COMMAND_TIMEOUT = 30.0
START_TIMEOUT = 60.0  # s for a new loop to publish its first snapshot
SUPERVISE_PERIOD = 0.25  # s between two looks of a supervisor at its loops' liveness


@dataclass(frozen=True)
class LoopHealth:
    """What the supervisor knows of the loop: whether one runs, why it last died and when, how often it restarted."""

    running: bool
    restarts: int = 0
    last_failure: str | None = None
    last_failure_at: float | None = None  # unix time
    given_up: bool = False  # it kept dying: no more restarts
    reason: str | None = None  # why no loop runs, while none does
    standby: bool = False  # a spare loop process is built and waiting to take over
    busy: str | None = None  # a long command holds the loop (alive: it said so before it began), and since when


def staleness(snap: Snapshot) -> str | None:
    """Why a loop whose latest snapshot is `snap` is not alive (None: it is): silent for over STALE_AFTER, or busy
    with one command for over LONG_COMMAND_TIMEOUT."""
    now = time.monotonic()
    busy = snap.busy
    if busy is not None:
        held = now - busy.since
        if held <= LONG_COMMAND_TIMEOUT:
            return None
        return (
            f"the loop has run {busy.command} for {held:.1f} s, over the {LONG_COMMAND_TIMEOUT:.0f} s a command "
            "may take (wedged)"
        )
    age = now - snap.wall
    if age <= STALE_AFTER:
        return None
    return f"the loop made no step for {age:.1f} s (stopped or wedged)"


def busy_text(snap: Snapshot) -> str | None:
    """What holds a busy loop and for how long, in words (None: not busy)."""
    busy = snap.busy
    if busy is None:
        return None
    return f"running {busy.command} for {time.monotonic() - busy.since:.1f} s"
