"""Waiting on a live session's state in tests."""

from __future__ import annotations

import time
from collections.abc import Callable

from app.session_like import SessionLike
from app.state_block import Snapshot


def wait_for(session: SessionLike, predicate: Callable[[Snapshot], bool], timeout: float = 10.0) -> Snapshot:
    """The first snapshot of `session` that satisfies `predicate` (polled every 10 ms); TimeoutError after
    `timeout` seconds, with the simulated time reached."""
    deadline = time.monotonic() + timeout
    while True:
        snap = session.snapshot
        if predicate(snap):
            return snap
        if time.monotonic() > deadline:
            raise TimeoutError(f"no snapshot satisfied the condition within {timeout} s (t={snap.t:.3f})")
        time.sleep(0.01)
