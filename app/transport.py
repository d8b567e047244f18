"""How a `Session` reaches its loop: a thread of this process, or a child process over a pipe.

Both transports carry the same traffic. Commands `(op, kwargs, token)` go to the loop, which answers each with
`reply(token, result, error)` (a session command's result is an `Applied`); the state itself never crosses a transport:
the loop writes it into its state block (app/state_block.py), which readers copy. The caller side is the small
`Transport` protocol (`send` gives a `Future` for the command's result); the loop side is `receive(timeout)` and
`reply`, so `Loop.run` never knows which transport it runs behind. Only the pipe's message format needs both ends, so
both live here.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import ctypes.util
import functools
import itertools
import multiprocessing as mp
import queue
import signal
import threading
import time
from collections.abc import Callable, Hashable
from concurrent.futures import Future
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Protocol

# op, its keyword arguments, the token its reply goes to, and the time.monotonic() after which the caller has given
# up (None: never): the loop refuses a command past it, so that a command reported as timed out is never applied
Command = tuple[str, dict[str, Any], Any, float | None]
Receive = Callable[[float | None], Command | None]  # the next command within timeout (None: wait for one), or None
Reply = Callable[[Any, Any, BaseException | None], None]  # token, result, error
STOP: Command = ("stop", {}, None, None)  # what the child's loop receives once its parent is gone
# commands waiting for the pipe: a loop that lets this many pile up is not reading (stopped, wedged), and a caller is
# better told so at once than left waiting for a write that cannot finish
MAX_PENDING = 256


# glibc's mallopt: blocks of at least this many bytes are mapped on their own, and unmapped when freed; the heap's
# free top is given back past TRIM_THRESHOLD only (fixing the mmap threshold would leave glibc's 128 KiB, and a
# trim and a regrowth of the heap for every burst of small blocks)
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD, TRIM_THRESHOLD = 1 << 20, 32 << 20


def return_big_blocks() -> None:
    """Make this process (the server, a loop, a host) give the memory of big blocks (a trace's copy, its CSV) back to
    the OS when they are freed.

    glibc raises its mmap threshold to the size of each big block freed, up to 32 MiB, so that later big blocks come
    from the heap and stay resident once freed. Measured (8 downloads of a 20-s trace, then 20 s idle): the loop
    processes +28 MB without, +16 MB with; the server +170 MB without, +39 MB with the threshold fixed (as
    MALLOC_MMAP_THRESHOLD_=1048576 fixes it). Nothing on other C libraries."""
    name = ctypes.util.find_library("c")
    with contextlib.suppress(OSError, AttributeError, TypeError):
        libc = ctypes.CDLL(name)
        libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)
        libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD)


class SessionError(RuntimeError):
    """The loop did not answer in time or is gone."""


@dataclass(frozen=True)
class Applied:
    """A command's acknowledgement: its result, and `step`, the number k of the first step the loop made (or will
    make, paused) with the command applied; the state block shows the state after that step when this arrives."""

    value: Any
    step: int


class Transport(Protocol):
    """The caller's side of a running loop."""

    def send(self, op: str, kwargs: dict[str, Any], deadline: float | None = None) -> Future[Any]:
        """Queue a command; the Future gets its result or its error. SessionError if the loop is not running."""
        ...

    def post_latest(self, op: str, kwargs: dict[str, Any]) -> None:
        """Hand the loop a command that replaces one of the same op not yet delivered (newest wins, a slot, no
        queue), without waiting. SessionError if the loop is not running."""
        ...

    def exit_cause(self) -> str:
        """Why the loop ended (after it has)."""
        ...

    def is_alive(self) -> bool: ...

    def close(self) -> None:
        """Wait for the loop to end (after its "stop" command) and release what the transport holds."""
        ...


def _settle(fut: Future[Any], result: Any, error: BaseException | None) -> None:
    """Complete fut, unless its caller stopped waiting and cancelled it: a late reply finds no one waiting."""
    if not fut.set_running_or_notify_cancel():
        return
    if error is None:
        fut.set_result(result)
    else:
        fut.set_exception(error)


class ThreadTransport:
    """The loop in a daemon thread of this process: commands through a queue, each reply straight into its Future."""

    def __init__(self, run: Callable[[Receive, Reply], None], on_exit: Callable[[], None] = lambda: None) -> None:
        self._inbox: queue.SimpleQueue[Command | None] = queue.SimpleQueue()  # None: look at the slot
        self._latest: Command | None = None  # the newest-wins slot of `post_latest`
        self._slot_lock = threading.Lock()
        self._run, self._on_exit = run, on_exit
        self._error: str | None = None
        self._thread = threading.Thread(target=self._main, name="tb-loop", daemon=True)
        self._thread.start()

    def _main(self) -> None:
        try:
            self._run(self._receive, self._reply)
        except BaseException as exc:  # a bug in the loop itself: the supervisor restarts it
            self._error = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            self._on_exit()

    def send(self, op: str, kwargs: dict[str, Any], deadline: float | None = None) -> Future[Any]:
        if not self.is_alive():
            raise SessionError("the session loop is not running")
        fut: Future[Any] = Future()
        self._inbox.put((op, kwargs, fut, deadline))  # the token is the Future itself
        return fut

    def post_latest(self, op: str, kwargs: dict[str, Any]) -> None:
        if not self.is_alive():
            raise SessionError("the session loop is not running")
        with self._slot_lock:
            wake = self._latest is None  # one wake-up per filled slot: a flood adds nothing to the inbox
            self._latest = (op, kwargs, None, None)
        if wake:
            self._inbox.put(None)

    def exit_cause(self) -> str:
        return f"the loop thread raised {self._error}" if self._error else "the loop thread ended"

    def is_alive(self) -> bool:
        return self._thread.is_alive()

    def close(self) -> None:
        self._thread.join(timeout=1.0)

    def _receive(self, timeout: float | None) -> Command | None:
        try:
            item = self._inbox.get(timeout=timeout)
        except queue.Empty:
            return None
        if item is None:
            with self._slot_lock:
                item, self._latest = self._latest, None
        return item

    @staticmethod
    def _reply(token: Any, result: Any, error: BaseException | None) -> None:
        if token is not None:
            _settle(token, result, error)


class ProcessTransport:
    """The loop in a child process, `target(conn, *args)`, with commands and their replies over one duplex pipe.

    The child is spawned, not forked: this process already runs viser's and uvicorn's threads. A reader thread hands
    each reply to the Future waiting for its token; `on_failed` gets the message of a loop that could not start.
    The child's end of the pipe is `ChildPipe`.

    A writer thread does every write to the pipe, so that no caller ever waits for one: a write blocks while the
    child does not read (stopped, wedged, busy in a long command) and the caller may be the server's event loop.
    Commands queue (at most MAX_PENDING); `post_latest` fills a slot per key that a newer message replaces.
    """

    def __init__(
        self,
        target: Callable[..., None],
        args: tuple[Any, ...],
        on_failed: Callable[[str], None],
        on_exit: Callable[[], None] = lambda: None,
    ) -> None:
        self._on_failed = on_failed
        self._on_exit = on_exit
        self._lock = threading.Lock()  # _futures and _reader_done
        self._futures: dict[int, Future[Any]] = {}
        self._tokens = itertools.count()
        self._reader_done = False
        self._out = threading.Condition()  # _outbox, _latest and _writer_done
        self._outbox: collections.deque[Command] = collections.deque()
        self._latest: dict[Hashable, Command] = {}
        self._writer_done = False
        self.warm = threading.Event()  # the child has built its scenario and waits for start
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=target, args=(child, *args), name="tb-loop", daemon=True)
        self._proc.start()
        child.close()
        self._reader = threading.Thread(target=self._read, name="tb-loop-reader", daemon=True)
        self._reader.start()
        self._writer = threading.Thread(target=self._write, name="tb-loop-writer", daemon=True)
        self._writer.start()

    def start(self, **kwargs: Any) -> None:
        """Let the child's loop run (`ChildPipe.wait_start` gets kwargs): a child can be started ahead, kept warm
        with its imports done and its scenario built, and put to work in milliseconds when a loop dies."""
        self._enqueue(("start", kwargs, None, None))

    def send(self, op: str, kwargs: dict[str, Any], deadline: float | None = None) -> Future[Any]:
        fut: Future[Any] = Future()
        with self._lock:
            if not self.is_alive():
                raise SessionError("the session loop process is not running")
            token = next(self._tokens)
            self._futures[token] = fut
        try:
            self._enqueue((op, kwargs, token, deadline))
        except SessionError:
            with self._lock:
                self._futures.pop(token, None)
            raise
        fut.add_done_callback(functools.partial(self._forget, token))
        return fut

    def post(self, op: str, kwargs: dict[str, Any]) -> None:
        """Queue a command that gets no reply. SessionError if the loop is not running."""
        if not self.is_alive():
            raise SessionError("the session loop process is not running")
        self._enqueue((op, kwargs, None, None))

    def post_latest(self, op: str, kwargs: dict[str, Any], key: Hashable = None) -> None:
        """As `Transport.post_latest`, one slot per `key` (default: the op), e.g. one per hosted session."""
        if not self.is_alive():
            raise SessionError("the session loop process is not running")
        with self._out:
            self._latest[op if key is None else key] = (op, kwargs, None, None)
            self._out.notify()

    def _enqueue(self, item: Command) -> None:
        with self._out:
            if len(self._outbox) >= MAX_PENDING:
                raise SessionError(f"{MAX_PENDING} commands are waiting for the loop, which is not reading them")
            self._outbox.append(item)
            self._out.notify()

    def _write(self) -> None:
        """Send the queued commands in order, and the slots' messages between them, until closed or broken."""
        while True:
            with self._out:
                while not (self._outbox or self._latest or self._writer_done):
                    self._out.wait()
                if self._outbox:
                    item = self._outbox.popleft()
                elif self._latest:
                    item = self._latest.pop(next(iter(self._latest)))
                else:
                    return
            try:
                self._conn.send(item)
            except (OSError, ValueError):  # the child is gone (or the pipe closed): the reader notices it too
                return

    def is_alive(self) -> bool:
        return not self._reader_done and self._proc.is_alive()

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def exit_cause(self) -> str:
        self._proc.join(timeout=1.0)
        code = self._proc.exitcode
        if code is None:
            return "the loop process stopped answering"
        if code < 0:
            return f"the loop process was killed by {signal.Signals(-code).name}"
        return f"the loop process exited with status {code}"

    def kill(self) -> None:
        """SIGKILL the child, now."""
        with contextlib.suppress(OSError, ValueError):
            self._proc.kill()

    def close(self, timeout: float = 0.8) -> None:
        """Stop the child (a "stop" command, then SIGTERM, then SIGKILL) within about `timeout` + 0.5 s."""
        with self._out:
            self._outbox.append(STOP)  # past MAX_PENDING too: the stop must be the last thing the child reads
            self._writer_done = True
            self._out.notify()
        self._proc.join(timeout=timeout)
        if self._proc.is_alive():  # busy in a long command: it has nothing left to save
            self._proc.terminate()
            self._proc.join(timeout=0.3)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=0.2)
        self._reader.join(timeout=0.5)
        self._writer.join(timeout=0.5)  # its write fails at once now that the child is gone
        self._conn.close()

    def _forget(self, token: int, fut: Future[Any]) -> None:
        """Drop a cancelled (timed-out) command's Future; it runs outside `_lock`, as every Future callback here."""
        if fut.cancelled():
            with self._lock:
                self._futures.pop(token, None)

    def _read(self) -> None:
        """Dispatch the child's messages until it stops or the pipe breaks; then fail every command still waiting."""
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                break
            kind = msg[0]
            if kind == "reply":
                self._answer(*msg[1:])
            elif kind == "warm":
                self.warm.set()
            elif kind == "failed":
                self._on_failed(msg[1])
                break
            elif kind == "stopped":
                break
        with self._lock:
            self._reader_done = True
            pending = list(self._futures.values())
            self._futures.clear()
        for fut in pending:
            _settle(fut, None, SessionError("the session loop stopped"))
        self._on_exit()

    def _answer(self, token: int, result: Any, error: tuple[str, str] | None) -> None:
        with self._lock:
            fut = self._futures.pop(token, None)
        if fut is None:
            return
        if error is None:
            _settle(fut, result, None)
        else:
            name, text = error
            _settle(fut, None, ValueError(text) if name in ("ValueError", "KeyError") else SessionError(text))


class ChildPipe:
    """The loop's end of `ProcessTransport`'s pipe, in the child: `receive` and `reply` for `Loop`."""

    def __init__(self, conn: Connection) -> None:
        self._conn = conn
        self._parent_gone = False

    def wait_start(self) -> dict[str, Any] | None:
        """Say the child is warm, then block until the parent says start (its keyword arguments) or goes (None)."""
        with contextlib.suppress(OSError):
            self._conn.send(("warm",))
        while True:
            op, kwargs, *_ = self.receive(None) or STOP
            if op == "start":
                return kwargs
            if op == "stop":
                return None

    def receive(self, timeout: float | None) -> Command | None:
        try:
            if self._parent_gone:
                return STOP
            # poll() rounds its timeout up to whole milliseconds: wait whole ones, sleep the sub-millisecond rest; a
            # command that arrives meanwhile is served at the next period's start (waking for it at once with
            # select() left a PUT's latency where it was, p50 3.7 ms, bench/load.py)
            if timeout is not None and timeout < 0.002:
                if not self._conn.poll(0):
                    time.sleep(timeout)
                    return None
            elif not self._conn.poll(None if timeout is None else timeout - 0.001):
                return None
            return self._conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return STOP

    def pending(self) -> bool:
        """Whether a message waits to be received (or the parent is gone, which `receive` then says), at once."""
        try:
            return self._parent_gone or self._conn.poll(0)
        except (EOFError, OSError):
            return True

    def reply(self, token: Any, result: Any, error: BaseException | None) -> None:
        if token is not None and not self._parent_gone:
            try:
                self._conn.send(("reply", token, result, None if error is None else (type(error).__name__, str(error))))
            except OSError:
                self._parent_gone = True

    def failed(self, message: str) -> None:
        """The loop could not start (the parent raises ValueError(message))."""
        self._conn.send(("failed", message))

    def stopped(self) -> None:
        with contextlib.suppress(OSError):
            self._conn.send(("stopped",))
