"""What the API, the stream and the page use of a session: the interface the shared session (app/session.py) and a
visitor's (app/visitors.py) both implement, and the one command-with-a-deadline they share."""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any, Protocol

from app.loop.liveness import LoopHealth
from app.loop.loop import STREAM_TARGET
from app.state_block import Snapshot
from app.transport import Applied, SessionError

REFUSAL_GRACE = 0.5  # s a caller waits past its timeout for the loop's refusal of the late command


class SessionLike(Protocol):
    """A live session as its clients see it: its latest state, its loop's health, commands that wait for the loop
    and targets that do not. `call` and `stream_target` are written once here, on an implementation's `command` and
    `post_latest`."""

    timeout: float  # s a command waits for the loop unless told otherwise

    @property
    def snapshot(self) -> Snapshot:
        """The latest whole frame of the session's state block, with its supervisor's word on the last restart."""
        ...

    @property
    def health(self) -> LoopHealth:
        """Whether its loop runs, and why not."""
        ...

    @property
    def loop_pid(self) -> int | None:
        """The pid of the process its loop runs in (None: a thread of this one)."""
        ...

    def command(self, op: str, timeout: float | None = None, **kwargs: Any) -> Applied:
        """Queue a command for the loop and wait for it to be applied (`command_with_deadline`)."""
        ...

    def post_latest(self, op: str, kwargs: dict[str, Any]) -> None:
        """Hand the loop a newest-wins message without waiting; SessionError if no loop runs."""
        ...

    def call(self, op: str, timeout: float | None = None, **kwargs: Any) -> Any:
        """`command(...).value`: the command's result."""
        return self.command(op, timeout, **kwargs).value

    def stream_target(
        self,
        position: list[float],
        heading: float | None = None,
        direction: list[float] | None = None,
        seq: int | None = None,
    ) -> None:
        """Hand the loop a target without waiting: it steps towards the newest one it has (`seq` then shows in the
        snapshot's `teleop_seq`). SessionError if no loop runs."""
        self.post_latest(STREAM_TARGET, {"position": position, "heading": heading, "direction": direction, "seq": seq})


def command_with_deadline(send: Callable[[float], Future[Applied]], op: str, timeout: float) -> Applied:
    """`send(deadline)`'s answer: a command that must be applied within `timeout` seconds from now. It is applied
    then or refused by the loop (ValueError if the loop rejected it; nothing changed), so a SessionError here means it
    was not applied: the wait lasts REFUSAL_GRACE longer than the timeout, for the refusal (or a reply that was on its
    way) to arrive."""
    fut = send(time.monotonic() + timeout)
    try:
        return fut.result(timeout=timeout + REFUSAL_GRACE)
    except FutureTimeout:
        fut.cancel()  # a late reply finds no one waiting
        raise SessionError(f"the loop did not answer {op!r} within {timeout} s; it will not be applied") from None
