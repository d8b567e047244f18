"""The shared session: one live loop and the state block it writes, supervised.

The UI and the API never touch the simulation. They send commands (`Session.command`, `SessionLike.call`) that the
loop (app/loop/loop.py) applies at the next step boundary and acknowledges after the step that follows, and read its
state from its state block (app/state_block.py), which `Session.snapshot` gives as an immutable `Snapshot`, without
a round trip through the loop.

The loop runs either in a thread of this process (`mode="thread"`, the block in this process's memory) or in a
child process (`mode="process"`: commands over a pipe, the block in shared memory, app/loop/process.py). Both run
the same `Loop` behind a `Transport` (app/transport.py); `bench/loop_jitter.py` measures the two.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from dataclasses import replace
from typing import Any, Literal

from app.loop.liveness import (
    START_TIMEOUT,
    STUCK_AFTER,
    SUPERVISE_PERIOD,
    LoopHealth,
    busy_text,
    staleness,
)
from app.loop.loop import Loop
from app.loop.process import loop_main
from app.loop.timer import STATS_WINDOW as STATS_WINDOW  # bench/ghost_loop.py and bench/loop_jitter.py import it here
from app.session_like import SessionLike, command_with_deadline
from app.state_block import Fault, Snapshot, StateBlock, StateReader
from app.transport import Applied, ProcessTransport, SessionError, ThreadTransport, Transport

log = logging.getLogger(__name__)

Mode = Literal["thread", "process"]
MAX_DEATHS, DEATH_WINDOW = 5, 60.0  # a loop that dies this often within this many seconds is not restarted


class Session(SessionLike):
    """A running loop and the state block it writes, supervised. All methods are thread-safe.

    The supervisor (a thread) restarts a loop that dies (killed, crashed, out of memory) on the scenario it ran, from
    a spare loop process started ahead, so that a new loop runs within a second; after MAX_DEATHS deaths within
    DEATH_WINDOW seconds it stops restarting. `health` says which, and the snapshot's fault shows it to the page.
    """

    def __init__(
        self,
        scenario: str,
        *,
        mode: Mode = "process",
        test_hooks: bool = False,
        realtime: bool = True,
        timeout: float = 5.0,
        paused: bool = False,
    ) -> None:
        if mode not in ("thread", "process"):
            raise ValueError(f"mode must be 'thread' or 'process', got {mode!r}")
        self.mode = mode
        self.timeout = timeout
        self._test_hooks, self._realtime = test_hooks, realtime
        self._paused = paused  # each loop it starts (a restart too) starts paused
        # one block for the session's life: a restarted loop (or the spare taking over) writes on where the dead one
        # stopped, so that a reader never has to find a new one
        self._block = StateBlock(shared=mode == "process")
        self._reader = StateReader(self._block)
        self._shown: tuple[Snapshot | None, LoopHealth | None, Snapshot | None] = (None, None, None)
        self._down_snapshot: Snapshot | None = None  # the last state, with why no loop runs, while none does
        self._failed: str | None = None  # why the loop could not start, when it says so after starting
        self._ready = threading.Event()  # set by a loop that failed to start
        self._exited = threading.Event()  # a loop (the running one or the spare) ended
        self._lock = threading.Lock()  # restarting and closing
        self._closing = False
        self._deaths: list[float] = []
        self._health = LoopHealth(running=True)
        self._spare: ProcessTransport | None = None
        self._stuck: str | None = None  # why the supervisor killed the loop, if it did
        try:
            self._transport = self._launch(scenario)
        except BaseException:
            self._block.close()
            raise
        if not self._started(self._transport):
            cause = "" if self._transport.is_alive() else f" ({self._transport.exit_cause()})"
            self._transport.close()
            self._block.close()
            if self._failed is not None:
                raise ValueError(self._failed)
            raise SessionError(f"the session loop did not start within {START_TIMEOUT:.0f} s{cause}")
        self._supervisor = threading.Thread(target=self._supervise, name="tb-supervisor", daemon=True)
        self._supervisor.start()

    def _launch(self, scenario: str) -> Transport:
        """A started loop on `scenario`: the warm spare when there is one, else a new one."""
        self._started_from = self._block.seq  # the new loop's first frame comes after this one
        if self.mode == "thread":
            loop = Loop(scenario, self._block, self._test_hooks, self._paused)  # a bad scenario raises here
            return ThreadTransport(loop.run, on_exit=self._exited.set)
        transport, self._spare = self._spare, None
        if transport is None or not transport.is_alive():
            if transport is not None:
                transport.close()
            transport = self._new_process(scenario)
        transport.start(scenario=scenario)
        return transport

    def _started(self, transport: Transport) -> bool:
        """Whether `transport`'s loop wrote its first frame within START_TIMEOUT: False as soon as it failed to
        build its scenario or died (a loop killed while it starts is not waited for)."""
        deadline = time.monotonic() + START_TIMEOUT
        while True:
            seq = self._block.seq
            if seq > self._started_from and seq % 2 == 0 and self._reader.snapshot() is not None:
                return True
            if self._ready.wait(0.01):
                return False
            if not transport.is_alive() or time.monotonic() > deadline:
                return False

    def _new_process(self, scenario: str) -> ProcessTransport:
        assert self._block.name is not None
        return ProcessTransport(
            loop_main,
            (self._block.name, scenario, self._test_hooks, self._realtime, self._paused),
            self._fail,
            on_exit=self._exited.set,
        )

    def _fail(self, message: str) -> None:
        self._failed = message
        self._ready.set()

    # ------------------------------------------------------------------ supervision
    def _supervise(self) -> None:
        if self.mode == "process":
            self._spare = self._new_process(self.snapshot.scenario)
        while True:
            if not self._exited.wait(SUPERVISE_PERIOD):
                self._kill_if_stuck()
                continue
            self._exited.clear()
            with self._lock:
                if self._closing:
                    return
                if self._spare is not None and not self._spare.is_alive():  # a dead spare: start another
                    self._spare.close()
                    self._spare = self._new_process(self.snapshot.scenario)
                if not self._transport.is_alive() and not self._health.given_up:
                    self._restart()

    def _kill_if_stuck(self) -> None:
        """A loop process that published nothing for STUCK_AFTER seconds (stopped, wedged in a step) is killed; its
        exit then restarts it as any death would. A thread cannot be killed: its health says it is stuck."""
        transport = self._transport
        if self._closing or self._stuck is not None or not isinstance(transport, ProcessTransport):
            return  # killed already (its exit is on its way), or not killable
        if not transport.is_alive():
            return
        snap = self.snapshot
        silent = time.monotonic() - snap.wall
        if silent > STUCK_AFTER and staleness(snap) is not None:  # a busy loop is let be, within its bound
            self._stuck = f"the loop made no step for {silent:.1f} s (stopped or wedged) and was killed"
            log.error("%s", self._stuck)
            transport.kill()

    def _restart(self) -> None:
        """Replace the dead loop by a new one on its scenario, unless it died too often (then leave it dead)."""
        cause, self._stuck = self._stuck or self._transport.exit_cause(), None
        self._transport.close()
        now = time.time()
        self._deaths = [t for t in self._deaths if now - t < DEATH_WINDOW] + [now]
        last = self.snapshot
        restarts = self._health.restarts
        log.error("%s (scenario %s, %d restarts so far)", cause, last.scenario, restarts)
        if len(self._deaths) >= MAX_DEATHS:
            reason = f"{cause}; it died {len(self._deaths)} times within {DEATH_WINDOW:.0f} s and is not restarted"
            self._down(LoopHealth(False, restarts, cause, now, given_up=True, reason=reason))
            if self._spare is not None:
                self._spare.close()
                self._spare = None
            return
        self._down(LoopHealth(False, restarts, cause, now, reason=f"{cause}; restarting"))
        self._ready.clear()
        self._failed = None
        try:
            self._transport = self._launch(last.scenario)
            started = self._started(self._transport)
        except Exception as exc:  # cannot spawn (out of memory, too many processes): stay down, say why
            self._failed, started = f"{type(exc).__name__}: {exc}", False
        if started:
            self._down_snapshot = None
        if not started and self._failed is None and not self._transport.is_alive():
            return  # it died while starting: the supervisor wakes to its exit and counts it as one more death
        if not started:
            reason = f"{cause}; the new loop did not start: {self._failed or 'timed out'}"
            self._down(LoopHealth(False, restarts, cause, now, given_up=True, reason=reason))
            return
        # the new loop starts from the scenario's initial state: say so, with what died
        self._health = LoopHealth(True, restarts + 1, f"{cause}; the session was reset to its scenario", now)
        log.warning("loop restarted on %s", last.scenario)
        if self.mode == "process" and self._spare is None:
            self._spare = self._new_process(last.scenario)

    def _down(self, health: LoopHealth) -> None:
        """No loop runs: record why, and show it as an active fault on the last snapshot."""
        last = self.snapshot
        self._down_snapshot = replace(last, fault=Fault(health.reason or "", last.t, health.restarts, active=True))
        self._health = health

    @property
    def health(self) -> LoopHealth:
        """The supervisor's record; `running` is checked now, so that a loop that just died is seen at once."""
        health, spare = self._health, self._spare
        standby = spare is not None and spare.warm.is_set() and spare.is_alive()
        if health.running and not self._transport.is_alive():
            stuck = self._stuck  # killed for making no step: say so rather than only that it is gone
            reason = f"{stuck}; restarting" if stuck else "the loop is not running (being restarted)"
            return replace(health, running=False, reason=reason, standby=standby)
        snap = self.snapshot
        if health.running and (stale := staleness(snap)) is not None:
            return replace(health, running=False, reason=stale, standby=standby)
        return replace(health, standby=standby, busy=busy_text(snap) if health.running else None)

    @property
    def loop_pid(self) -> int | None:
        """The loop process's pid (process mode), for tests and operators."""
        return getattr(self._transport, "pid", None)

    def post_latest(self, op: str, kwargs: dict[str, Any]) -> None:
        self._transport.post_latest(op, kwargs)

    def command(self, op: str, timeout: float | None = None, **kwargs: Any) -> Applied:
        """Queue a command for the loop and wait for it to be applied: its result and the first step that ran with
        it; once this returns, `snapshot` shows the state after that step (or, paused, after the command). ValueError
        if the loop rejected it (nothing changed), SessionError if it did not answer within `timeout`
        (`command_with_deadline`: it is then refused by the loop, never applied late)."""
        timeout = self.timeout if timeout is None else timeout
        return command_with_deadline(lambda deadline: self._transport.send(op, kwargs, deadline), op, timeout)

    # ------------------------------------------------------------------ reading
    @property
    def snapshot(self) -> Snapshot:
        """The latest whole frame of the state block (read from the block, never asked of the loop), with the
        supervisor's word on the last restart; while no loop runs, the last one with why."""
        down = self._down_snapshot
        if down is not None:
            return down
        snap = self._reader.snapshot()
        assert snap is not None  # a first frame was written before __init__ returned
        health = self._health
        raw, seen, shown = self._shown
        if raw is snap and seen is health and shown is not None:
            return shown  # the same object for the same frame: readers cache by identity (app/api/state_document.py)
        shown = snap
        if health.last_failure is not None and snap.fault is None:  # the page shows the last restart as a fault
            shown = replace(
                snap,
                fault=Fault(
                    f"{health.last_failure}; restarted ({health.restarts} so far)",
                    snap.t,
                    health.restarts,
                    active=False,
                ),
            )
        self._shown = (snap, health, shown)
        return shown

    def kill(self) -> None:
        """SIGKILL the loop and spare processes at once, without waiting for anything (the process is ending)."""
        for transport in (self._transport, self._spare):
            if isinstance(transport, ProcessTransport):
                transport.kill()

    def close(self) -> None:
        """Stop the loop (and its process, and the spare) and wait for them, within about a second. A second call
        waits for the first."""
        with self._lock:
            if self._closing:
                return
            self._closing = True
            self._exited.set()
            if self.mode == "thread":
                with contextlib.suppress(SessionError, ValueError):
                    self.call("stop", timeout=1.0)
            if self._spare is not None:
                self._spare.close(timeout=0.0)  # it holds nothing: no need to wait for a graceful stop
                self._spare = None
            self._transport.close()
            self._reader.detach()  # readers after close see the last state; the block goes
            self._block.close()
