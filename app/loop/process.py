"""The server's child processes (the target of `ProcessTransport`): the setup and the exit that a loop's process and
a host's (app/host.py) share, and the body of a loop's process.

A loop process builds its scenario at once, then waits for the parent's start (`ProcessTransport.start(scenario=...)`),
so that a spare started ahead takes over a dead loop's scenario in milliseconds.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import NoReturn

from app.loop.loop import Loop
from app.state_block import StateBlock
from app.transport import ChildPipe, return_big_blocks

log = logging.getLogger(__name__)


def raise_priority() -> str:
    """Ask the OS to run the calling process first: real-time FIFO if allowed, else a lower nice value."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        return "SCHED_FIFO 10"
    except (PermissionError, OSError, AttributeError):
        pass
    try:
        os.nice(-10)
        return "nice -10"
    except (PermissionError, OSError):
        return "normal (no permission to raise it)"


def child_pipe(conn: Connection) -> ChildPipe:
    """Set up a child process of the server and give its end of the pipe: logging to stderr, Ctrl-C ignored (it
    reaches the whole process group; the parent stops its children with a "stop" command instead), big blocks given
    back to the OS."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return_big_blocks()
    return ChildPipe(conn)


def serve_then_exit(
    conn: Connection, pipe: ChildPipe, serve: Callable[[], None], what: str, realtime: bool
) -> NoReturn:
    """Run `serve` until the parent says stop or goes (at raised priority with `realtime`), tell the parent, and end
    the process at once: nothing is left to save, and the interpreter's teardown (numba, pinocchio) would take a good
    part of a second."""
    if realtime:
        # only once built: a child building (compiling) at real-time priority would starve the server of a core.
        # A 1 kHz deadline cannot wait for a browser's software renderer to give up a core.
        log.info("%s priority: %s", what, raise_priority())
    serve()
    pipe.stopped()
    logging.shutdown()
    with contextlib.suppress(Exception):
        conn.close()
    os._exit(0)


def loop_main(
    conn: Connection, block_name: str, scenario: str, test_hooks: bool, realtime: bool, paused: bool = False
) -> None:
    """Body of the loop process: a `Loop` behind the child's end of the pipe, writing the state block `block_name`
    that its session created. It builds `scenario` before the parent's start; another name is built then."""
    pipe = child_pipe(conn)
    block = StateBlock(block_name)
    loop: Loop | None = None
    with contextlib.suppress(Exception):  # a scenario that fails to build fails again below, with its message
        loop = Loop(scenario, block, test_hooks, paused)
    start = pipe.wait_start()
    if start is None:
        pipe.stopped()
        return
    try:
        if loop is None or start["scenario"] != scenario:
            loop = Loop(start["scenario"], block, test_hooks, paused)
    except Exception as exc:
        pipe.failed(f"{type(exc).__name__}: {exc}")
        return
    started = loop
    serve_then_exit(conn, pipe, lambda: started.run(pipe.receive, pipe.reply), "loop process", realtime)
