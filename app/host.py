"""Many sessions' loops in one process, stepped by one schedule: no thread per loop, no interpreter shared by loops.

A visitor's session is a `Loop` (app/loop/loop.py) like the shared one, but a process per visitor would spend a core's
worth of memory and scheduling on each; here a host process (one per core) runs several sessions in one schedule:
every turn applies each session's commands at its step boundary and steps each session that is due, at its own
period, then sleeps until the next one is due or a command arrives. A step holds the interpreter for its 0.1-0.3 ms
whichever thread runs it, so threads would only add switches and contention; one schedule adds neither, and the
step's cost alone sets how many sessions fit.

A session whose step faults is held by its loop as any loop's (`Loop._step_once`); one whose loop raises outside a
step (a bug) is dropped from the schedule, its commands refused, and its neighbours go on. A scenario is built (the
slow part of opening a session: files, models, compiled kernels) in a thread of its own, at normal priority, so that
the schedule keeps stepping the others meanwhile.

The host speaks `ProcessTransport`'s protocol: the server opens a session ("open" with the name of the session's
state block, answered once its loop has written a first frame there), sends it commands ("session", routed to its
loop by id) and closes it ("close"); the sessions' states never cross the pipe, readers copy them from the blocks
(app/state_block.py).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import os
import queue
import threading
import time
from multiprocessing.connection import Connection
from typing import Any

from app.loop.liveness import HEARTBEAT
from app.loop.loop import Loop
from app.loop.process import child_pipe, serve_then_exit
from app.state_block import Busy, StateBlock
from app.transport import ChildPipe, Command, SessionError

log = logging.getLogger(__name__)

OPEN, CLOSE, SESSION = "open", "close", "session"  # the host's own commands
IDLE_WAIT = 0.05  # s the schedule waits for a command when no session is due sooner (none open, all paused)


class _Hosted:
    """One session in the schedule: its loop, the commands waiting for its next step boundary, its heartbeat."""

    def __init__(self, session_id: str, loop: Loop, block: StateBlock) -> None:
        self.session_id = session_id
        self.loop = loop
        self.block = block
        self.inbox: collections.deque[Command] = collections.deque()
        self.beat_at = time.perf_counter() + HEARTBEAT

    def turn(self, now: float, reply: Any) -> float:
        """Apply the waiting commands, then step if due (or beat, paused); when this session is next due."""
        loop = self.loop
        while self.inbox and not loop.stopping:
            loop.handle(self.inbox.popleft(), reply)
        if loop.paused:
            if now >= self.beat_at:  # a paused loop is alive too, and health can tell it from a stopped one
                loop.publish()
                self.beat_at = now + HEARTBEAT
            loop.hold()
            return self.beat_at
        if now >= loop.next_t:
            loop.paced_step()
        return loop.next_t

    def close(self) -> None:
        self.loop.acknowledge()
        self.block.close()  # unmapped here; the server, which created it, unlinks it


def _build(session_id: str, scenario: str, block: StateBlock, test_hooks: bool, built: queue.SimpleQueue) -> None:
    """Build a session's loop off the schedule (`built` gets the loop or the error), at normal priority: a thread
    inherits the real-time priority of the schedule's, and a build at it would starve the server."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # this thread only, on Linux
    try:
        built.put((session_id, Loop(scenario, block, test_hooks)))
    except Exception as exc:  # a bad scenario: the opener gets the error, the host goes on
        built.put((session_id, exc if isinstance(exc, ValueError) else ValueError(f"{type(exc).__name__}: {exc}")))


class _Schedule:
    """The host's sessions and the one loop that steps them."""

    def __init__(self, pipe: ChildPipe, test_hooks: bool) -> None:
        self.pipe = pipe
        self.test_hooks = test_hooks
        self.hosted: dict[str, _Hosted] = {}
        self.opening: dict[str, tuple[Any, StateBlock]] = {}  # session id -> (the opener's token, its block)
        self.built: queue.SimpleQueue[tuple[str, Loop | Exception]] = queue.SimpleQueue()

    def route(self, item: Command) -> bool:
        """Take one message from the server; False once it says stop."""
        op, kwargs, token, deadline = item
        if op == "stop":
            return False
        if op == OPEN:
            sid = kwargs["session_id"]
            try:
                block = StateBlock(kwargs["block"])
            except OSError as exc:  # gone already (its session closed meanwhile): only this opener hears of it
                self.pipe.reply(token, None, SessionError(f"the session's state block is gone: {exc}"))
                return True
            self.opening[sid] = (token, block)
            threading.Thread(
                target=_build,
                args=(sid, kwargs["scenario"], block, self.test_hooks, self.built),
                name=f"tb-build-{sid[:6]}",
                daemon=True,
            ).start()
        elif op == CLOSE:
            hosted = self.hosted.pop(kwargs["session_id"], None)
            if hosted is not None:
                hosted.close()
            self.pipe.reply(token, None, None)
        elif op == SESSION:
            hosted = self.hosted.get(kwargs["session_id"])
            if hosted is None:
                self.pipe.reply(token, None, SessionError("this session's loop is not running"))
            else:
                hosted.inbox.append((kwargs["op"], kwargs["kwargs"], token, deadline))
        return True

    def admit_built(self) -> None:
        """Sessions whose loops are built join the schedule (their opener answered once the first frame is
        written); a failed build answers its opener with the error."""
        while not self.built.empty():
            sid, loop = self.built.get()
            token, block = self.opening.pop(sid)
            if isinstance(loop, Exception):
                block.close()
                self.pipe.reply(token, None, loop)
                continue
            loop.start(self.pipe.reply)  # the opener reads the session's first frame as soon as it is answered
            loop.on_busy = lambda busy, sid=sid: self.hold_up(sid, busy)
            self.hosted[sid] = _Hosted(sid, loop, block)
            self.pipe.reply(token, None, None)

    def hold_up(self, busy_id: str, busy: Busy | None) -> None:
        """Session `busy_id`'s long command holds this schedule, so every other session waits for it: say so in their
        frames (None: it ended), so that they read as busy, not stopped."""
        held = None if busy is None else Busy(f"{busy.command} of another session in this host", busy.since)
        for sid, hosted in self.hosted.items():
            if sid != busy_id:
                hosted.loop.mark_busy(held)

    def turn(self) -> float:
        """Every session's turn: when the next one is due (perf_counter)."""
        wake = time.perf_counter() + IDLE_WAIT
        for sid, hosted in list(self.hosted.items()):
            try:
                wake = min(wake, hosted.turn(time.perf_counter(), self.pipe.reply))
                if hosted.loop.stopping:  # told to stop (the server closes a session with "close")
                    del self.hosted[sid]
                    hosted.close()
            except Exception:  # a bug in this session's loop: only this session ends
                log.exception("session %s: the loop failed and leaves the schedule", sid[:6])
                del self.hosted[sid]
                with contextlib.suppress(Exception):
                    hosted.close()
        return wake

    def run(self) -> None:
        """Turns until the server says stop (or goes)."""
        while True:
            self.admit_built()
            wake = self.turn()
            timeout = max(0.0, wake - time.perf_counter())
            if self.opening:
                timeout = min(timeout, 0.005)  # look for built loops often while some build
            item = self.pipe.receive(timeout)
            while item is not None:  # every message waiting: they are all for this boundary
                if not self.route(item):
                    return
                item = self.pipe.receive(0.0) if self.pipe.pending() else None

    def stop(self) -> None:
        for hosted in self.hosted.values():
            hosted.close()
        self.hosted.clear()


def host_main(conn: Connection, test_hooks: bool, realtime: bool) -> None:
    """Body of a host process (the target of `ProcessTransport`): open, step and close sessions in one schedule
    until the server says stop or goes."""
    pipe = child_pipe(conn)
    if pipe.wait_start() is None:
        pipe.stopped()
        return
    schedule = _Schedule(pipe, test_hooks)

    def serve() -> None:
        schedule.run()
        schedule.stop()

    serve_then_exit(conn, pipe, serve, "session host", realtime)  # its priority: every session's steps
