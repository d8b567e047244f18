"""One live session: a loop that owns one `Simulation` and steps it in real time.

The UI and the API never touch the simulation. They send commands (`Session.call`, `Session.command`) that the
loop applies at the next step boundary and acknowledges after the step that follows, with the number of the first
step that ran with it (`Applied.step`), so a bad value comes back to the caller as a ValueError and changes nothing.
They read the loop's state from its state block (app/state_block.py), which the loop writes about 100 times a second
and after the step that follows a command, and which `Session.snapshot` gives as an immutable `Snapshot`, without a
round trip through the loop.

The loop runs either in a thread of this process (`mode="thread"`, the block in this process's memory) or in a
child process (`mode="process"`: commands over a pipe, the block in shared memory). Both run the same `_Loop` behind
a `Transport` (app/transport.py); `bench/loop_jitter.py` measures the two.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection
from typing import Any, Literal

import numpy as np

# SessionError is defined with the transports, which raise it; callers import it from here
from app.state_block import (
    Busy,
    Fault,
    LoopState,
    LoopStats,
    Snapshot,
    StateBlock,
    StateReader,
    StateWriter,
    check_fits,
    document_of,
)
from app.transport import (
    Applied,
    ChildPipe,
    Command,
    ProcessTransport,
    Receive,
    Reply,
    SessionError,
    ThreadTransport,
    Transport,
    return_big_blocks,
)
from tb_core.inspect.view import StackView, stack_view
from tb_core.scenario import files as scenarios
from tb_core.scenario.ghost import Ghost
from tb_core.scenario.simulation import Simulation

log = logging.getLogger(__name__)

Mode = Literal["thread", "process"]
SNAPSHOT_PERIOD = 0.01  # s of simulated time between published snapshots while running
TRACE_SECONDS = 60.0  # a live run keeps between half and all of this much trace (Trace.max_rows drops half)
STATS_WINDOW = 2000  # steps in the rolling step-time and period statistics
# A step that does not fit its period is said so (`LoopStats.over_period`) once the median step of the window takes
# longer than the period, and no more once it takes under OVER_PERIOD_CLEAR of it: a median near the period then
# does not make the words come and go. Judged after OVER_PERIOD_MIN_STEPS steps of a window, not on its first ones.
OVER_PERIOD_CLEAR = 0.9
OVER_PERIOD_MIN_STEPS = 50
SPEED_RANGE = (0.05, 10.0)
# A live loop's bounds, so that its step fits its period: at most MAX_STEP_RATE steps a second (the speed factor of a
# 1 kHz scenario is at most 4), and a stack of at most MAX_TASKS tasks (the scenarios have 3 or 4; lwr-teleop with
# 8 steps in 120-270 us median on the 2-core VM, with 16 in 30-80 ms)
MAX_STEP_RATE = 4000.0
MAX_TASKS = 8
START_TIMEOUT = 60.0  # s for a new loop to publish its first snapshot
MAX_DEATHS, DEATH_WINDOW = 5, 60.0  # a loop that dies this often within this many seconds is not restarted
REFUSAL_GRACE = 0.5  # s a caller waits past its timeout for the loop's refusal of the late command
STREAM_TARGET = "stream_target"  # the op of a streamed target (`Session.stream_target`)
# Liveness. A running loop publishes every SNAPSHOT_PERIOD of simulated time (10 ms at speed 1, 200 ms at the lowest
# speed), a paused one every HEARTBEAT: a loop whose latest snapshot is older than STALE_AFTER is not alive
# (stopped, wedged in a step, or its host is), and one silent for STUCK_AFTER is killed and restarted like a dead
# one. A command that may hold the loop for long (LONG_COMMANDS) is announced in a frame first (`Busy`): the loop
# is then busy, not silent, for at most LONG_COMMAND_TIMEOUT (its callers' timeout), and stuck past it.
HEARTBEAT = 0.25
STALE_AFTER = 1.0
STUCK_AFTER = 3.0
LONG_COMMANDS = frozenset({"scenario", "step", "ghost"})  # a scenario's (or a ghost's) build, a batch of steps
LONG_COMMAND_TIMEOUT = 30.0
SUPERVISE_PERIOD = 0.25  # s between two looks of a supervisor at its loops' liveness


class RateLimitedLog:
    """Warn about a repeated event at most once per `period` seconds, with the count of those not logged."""

    def __init__(self, logger: logging.Logger, what: str, period: float = 5.0) -> None:
        self.logger, self.what, self.period = logger, what, period
        self._last = -math.inf
        self._silenced = 0

    def log(self, detail: str) -> None:
        now = time.monotonic()
        if now - self._last < self.period:
            self._silenced += 1
            return
        more = f" ({self._silenced} more since the last report)" if self._silenced else ""
        self.logger.warning("%s: %s%s", self.what, detail, more)
        self._last, self._silenced = now, 0


class LoopTimer:
    """Rolling step times and period errors over the last `STATS_WINDOW` steps, the overrun count, and whether the
    step fits its period (hysteresis: `OVER_PERIOD_CLEAR`).

    The windows are ring buffers indexed by step number, so that recording a step costs a few stores; the percentiles
    are computed only when a snapshot asks for them, and at most ten times a second.
    """

    def __init__(self) -> None:
        self.steps = 0
        self.overruns = 0
        self.step_us = np.zeros(STATS_WINDOW)
        self.period_err_us = np.zeros(STATS_WINDOW)
        self.step_times = np.zeros(STATS_WINDOW)  # perf_counter of each step start, for the achieved rate
        self._stats = LoopStats()
        self._stats_at = 0.0
        self.over_period = False
        self.paced_from = 0  # the first step since the loop last resumed: the achieved rate counts from it

    def reset(self) -> None:
        """Empty windows and no overruns (a reset or a new scenario)."""
        self.steps = 0
        self.overruns = 0
        self.over_period = False
        self.paced_from = 0
        self._stats = LoopStats()  # the figures of the steps before are not this window's
        self.step_us[:] = 0.0
        self.period_err_us[:] = 0.0
        self.step_times[:] = 0.0

    def record_step(self, start: float, end: float) -> None:
        i = self.steps % STATS_WINDOW
        self.step_us[i] = (end - start) * 1e6
        self.step_times[i] = start
        self.steps += 1

    def record_period(self, interval: float, period: float) -> None:
        """The time since the previous paced step started, against the period it should have been."""
        self.period_err_us[(self.steps - 1) % STATS_WINDOW] = abs(interval - period) * 1e6

    def record_overrun(self) -> None:
        self.overruns += 1

    def stats(self, speed: float, dt: float, paused: bool = False) -> LoopStats:
        """The figures at `speed` for a step of `dt`, recomputed at most ten times a second while stepping; paused,
        once for the steps made and then kept, so that a paused loop's frames (its heartbeats) all show the same
        figures."""
        now = time.perf_counter()
        target_hz = speed / dt
        if paused and self._stats.steps == self.steps and self._stats.target_hz == target_hz:
            return self._stats
        if not paused and now - self._stats_at < 0.1:  # percentiles ten times a second are plenty
            return replace(self._stats, overruns=self.overruns, steps=self.steps)
        n = min(self.steps, STATS_WINDOW)
        rate = 0.0
        paced = min(self.steps - self.paced_from, n)  # a pause (or a batch of steps in one) is not in the rate
        if paced >= 2:
            times = self.step_times[np.arange(self.steps - paced, self.steps) % STATS_WINDOW]
            span = times.max() - times.min()
            rate = (paced - 1) / span if span > 0 else 0.0
        step_us = self.step_us[:n]
        err = self.period_err_us[: min(max(self.steps - 1, 0), STATS_WINDOW)]
        median = float(np.median(step_us)) if n else 0.0
        self._stats = LoopStats(
            rate_hz=float(rate),
            target_hz=target_hz,
            step_us_median=median,
            step_us_p99=float(np.percentile(step_us, 99)) if n else 0.0,
            period_error_us_median=float(np.median(err)) if len(err) else 0.0,
            period_error_us_p99=float(np.percentile(err, 99)) if len(err) else 0.0,
            overruns=self.overruns,
            steps=self.steps,
            over_period=self._over_period(median * 1e-6, rate, speed, dt, n),
        )
        self._stats_at = now
        return self._stats

    def _over_period(self, step: float, rate: float, speed: float, dt: float, n: int) -> str | None:
        """The words for a median step of `step` seconds that does not fit the period dt / speed (None while it
        fits): what it takes, the period, and the real-time factor the robot gets, dt times the achieved `rate`
        (dt / step before a rate is known)."""
        period = dt / speed
        if n >= OVER_PERIOD_MIN_STEPS:
            if step > period:
                self.over_period = True
            elif step < OVER_PERIOD_CLEAR * period:
                self.over_period = False
        if not self.over_period:
            return None
        factor = rate * dt if rate > 0 else min(speed, dt / step)
        return (
            f"the step takes {_ms(step)} ms, over the {_ms(period)} ms period: "
            f"the robot runs at {factor:.2g}x real time"
        )

    def timings(self) -> tuple[int, int, np.ndarray, np.ndarray]:
        """The raw windows: steps, overruns, period errors and step times (us), copied."""
        return self.steps, self.overruns, self.period_err_us.copy(), self.step_us.copy()


class _Loop:
    """The real-time loop. Only this object touches the simulation."""

    def __init__(self, scenario: str, block: StateBlock, test_hooks: bool = False, paused: bool = False) -> None:
        self.writer = StateWriter(block)
        self.reply: Reply | None = None  # set by `run`: where the acknowledgements go
        self.acks: list[tuple[Any, Applied]] = []  # commands applied, answered after the step that follows them
        self.test_hooks = test_hooks
        self.paused = paused
        self.finished = False
        self.speed = 1.0
        self.fault: Fault | None = None
        self.fault_count = 0
        self.inject_steps = 0  # test hook: this many coming steps raise inside the step (-1: until reset)
        self.seq = 0
        self.timer = LoopTimer()
        self.stopping = False
        self.next_t = time.perf_counter()  # when the next paced step is due (perf_counter)
        self.last_start: float | None = None  # when the last paced step started (None: paused since)
        self.since_publish = 0.0  # simulated seconds since the last frame written while running
        self.pending_target: dict[str, Any] | None = None  # the newest streamed target, applied before the next step
        self.teleop_seq: int | None = None
        self.teleop_refused = RateLimitedLog(log, "streamed target refused")
        self.busy: Busy | None = None  # the long command being run, published before it starts
        # told the long command this loop starts (None once it ended): a host marks the loops it holds up as busy
        self.on_busy: Callable[[Busy | None], None] | None = None
        self.ghost: Ghost | None = None  # a second configuration stepped beside the robot (tb_core/scenario/ghost.py)
        self.sim = self._build(scenario)

    # ------------------------------------------------------------------ scenario
    @staticmethod
    def _build(name: str) -> Simulation:
        if name not in scenarios.scenario_names():
            raise ValueError(f"unknown scenario {name!r}; scenarios are {scenarios.scenario_names()}")
        sim = scenarios.load(name)
        check_fits(sim.status(), len(sim.described()[1]))  # its state must fit a state block
        if sim.trace.max_rows is None:  # bounded memory for a run that lasts hours, unless the scenario chose
            sim.trace.max_rows = max(1000, int(TRACE_SECONDS / sim.dt))
        # one step, undone: the first step compiles (numba) for a second or more, which must not stall a live loop
        with contextlib.suppress(Exception):  # a step that fails fails again live, as a fault
            sim.step()
        sim.reset()
        return sim

    def _reset_counters(self) -> None:
        self.fault = None
        self.inject_steps = 0
        self.finished = False
        self.timer.reset()

    # ------------------------------------------------------------------ commands
    # Command "<op>" is the method `_cmd_<op>`, its keyword arguments are the method's: `_COMMANDS` (below the class)
    # collects them, so adding a command is adding its method.
    def apply(self, op: str, kwargs: dict[str, Any]) -> Any:
        """Apply one command; ValueError for bad input (nothing changed), anything else is a bug reported back."""
        command = _COMMANDS.get(op)
        if command is None:
            raise ValueError(f"unknown command {op!r}")
        return command(self, **kwargs)

    def _cmd_pause(self) -> None:
        self.paused = True

    def _cmd_resume(self) -> None:
        self.paused = False
        self.finished = self.sim.k >= self.sim.n_steps

    def _cmd_step(self, n: int = 1) -> None:
        """Pause, then n steps straight away (unpaced)."""
        self.paused = True
        for _ in range(int(n)):
            self._step_once(time.perf_counter())

    def _cmd_reset(self) -> None:
        self.sim.reset()
        self._reset_counters()
        if self.ghost is not None:
            self.ghost.restart(self.sim)

    def _cmd_speed(self, factor: float) -> None:
        factor = float(factor)
        if not SPEED_RANGE[0] <= factor <= SPEED_RANGE[1]:
            raise ValueError(f"speed must be in [{SPEED_RANGE[0]}, {SPEED_RANGE[1]}], got {factor}")
        self.speed = factor  # the API refuses one past max_speed; in-process callers (tests, benches) may overrun

    def _cmd_scenario(self, name: str) -> None:
        self.sim = self._build(name)
        self.ghost = None  # a ghost of the scenario before compares nothing now
        self._reset_counters()
        self.speed = min(self.speed, max_speed(self.sim.dt))  # a faster scenario's speed may not fit this period

    def _cmd_set_target(
        self, position: Sequence[float], heading: float | None = None, direction: Sequence[float] | None = None
    ) -> None:
        self.sim.set_target(position, heading, direction)  # type: ignore[arg-type]  # it checks and converts
        if self.ghost is not None:
            self.ghost.set_target(position, heading, direction)

    def _cmd_add_obstacle(self, position: Sequence[float], radius: float) -> str:
        return self.sim.add_obstacle(np.asarray(position, dtype=float), radius)

    def _cmd_move_obstacle(self, id: str, position: Sequence[float] | None = None, radius: float | None = None) -> None:
        self.sim.move_obstacle(id, None if position is None else np.asarray(position, dtype=float), radius)

    def _cmd_remove_obstacle(self, id: str) -> None:
        self.sim.remove_obstacle(id)

    def _cmd_set_params(self, values: Mapping[str, Any]) -> None:
        self.sim.set_params(values)

    def _cmd_configure_tasks(self, order: list[str] | None = None, enabled: Mapping[str, bool] | None = None) -> None:
        self.sim.configure_tasks(order, enabled)

    def _cmd_set_tasks(self, stack: list[dict[str, Any]]) -> None:
        if len(stack) > MAX_TASKS:
            raise ValueError(f"stack: at most {MAX_TASKS} tasks in a live session, got {len(stack)}")
        self.sim.set_tasks(stack)

    def _cmd_add_task(self, kind: str) -> str:
        if len(self.sim.described()[1]) >= MAX_TASKS:
            raise ValueError(f"stack: at most {MAX_TASKS} tasks in a live session; remove one first")
        return self.sim.add_task(kind)

    def _cmd_remove_task(self, name: str) -> None:
        self.sim.remove_task(name)

    def _cmd_set_task_role(self, name: str, role: str) -> None:
        self.sim.set_task_role(name, role)

    def _cmd_trace(self) -> tuple[list[str], np.ndarray]:
        return list(self.sim.trace.columns), self.sim.trace.data.copy()

    def _cmd_hierarchy(self) -> StackView:
        """The stack the last step solved, for the hierarchy inspector (tb_core.inspect.view)."""
        return stack_view(self.sim)

    def _cmd_ghost(self, overrides: Mapping[str, Any]) -> None:
        """Turn the ghost on (or replace it) with `overrides` of the scenario, from the robot's state now; a refused
        one (ValueError naming the field) leaves the ghost as it was."""
        ghost = Ghost(self.sim, overrides)
        if len(ghost.sim.described()[1]) > MAX_TASKS:  # its step would not fit the robot's period
            raise ValueError(f"stack: at most {MAX_TASKS} tasks in a live ghost, got {len(ghost.sim.described()[1])}")
        # one step, undone by the restart: a new simulation's first step sets up its row plan (and may compile),
        # which must not stall a live step (a failing step is the ghost's fault, held: `Ghost.step`)
        ghost.step(self.sim)
        ghost.restart(self.sim)
        self.ghost = ghost

    def _cmd_ghost_off(self) -> None:
        self.ghost = None

    def _cmd_inject_fault(self, steps: int = -1) -> None:
        if not self.test_hooks:
            raise ValueError("fault injection is a test hook and is off in this session")
        self.inject_steps = int(steps)

    def _cmd_timings(self) -> tuple[int, int, np.ndarray, np.ndarray]:
        """The raw rolling windows, for bench/loop_jitter.py."""
        return self.timer.timings()

    def _cmd_stop(self) -> None:
        self.stopping = True

    def _cmd_snapshot(self) -> None:
        """Nothing: every command is followed by a fresh frame of the state block, and that is what this one asks
        for."""

    # ------------------------------------------------------------------ stepping
    def _step_once(self, start: float) -> None:
        """One control step; a fault holds the safe command instead of killing the loop."""
        sim = self.sim
        try:
            if self.inject_steps:
                self.inject_steps -= 1 if self.inject_steps > 0 else 0
                raise RuntimeError("injected test fault (session test hook)")
            sim.step()
        except Exception as exc:  # a task, a solver or the integration failed: hold the robot
            message = f"{type(exc).__name__}: {exc}"
            if self.fault is None or not self.fault.active or self.fault.message != message:
                log.warning("controller fault at t=%.3f in %s: %s", sim.t, sim.name, message)
                self.fault_count += 1
            self.fault = Fault(message, sim.t, self.fault_count, True)
            try:
                sim.safe_command()
            except Exception:
                log.exception("safe command failed in %s; pausing", sim.name)
                self.paused = True
        else:
            if self.fault is not None and self.fault.active:
                log.info("fault cleared at t=%.3f in %s", sim.t, sim.name)
                self.fault = replace(self.fault, active=False)
        if self.ghost is not None:  # after the robot's step, on what it saw (its own faults are its own); off, this
            self.ghost.step(sim)  # test is all it costs
        self.timer.record_step(start, time.perf_counter())
        if sim.k >= sim.n_steps:  # a headless scenario stops at its duration
            self.finished = self.paused = True

    def _publish(self) -> None:
        """Write a frame of the state block (and the rare document, when the stack, params or scenario changed)."""
        sim = self.sim
        self.seq += 1
        try:
            params, stack = sim.described()  # the same objects until the configuration is replaced
            state = LoopState(
                seq=self.seq,
                step=sim.k,
                paused=self.paused,
                finished=self.finished,
                speed=self.speed,
                fault=self.fault,
                loop=self.timer.stats(self.speed, sim.dt, self.paused),
                teleop_seq=self.teleop_seq,
                busy=self.busy,
            )
            status = sim.status()
            ghost = None if self.ghost is None else self.ghost.status(status.q, status.ee_position)
            self.writer.write(status, state, sim.obstacle_list(), (sim, params, stack), self._document, ghost)
        except Exception:  # a viewer problem must not stop the control loop
            log.exception("the state of %s could not be written", sim.name)

    def _document(self) -> dict[str, Any]:
        """The rare document: what changes only with the scenario or an edit of its stack or parameters."""
        return document_of(self.sim)

    def _acknowledge(self) -> None:
        """Answer the commands applied since the last step, now that the state block shows the step after them."""
        acks, self.acks = self.acks, []
        assert self.reply is not None or not acks
        for token, applied in acks:
            self.reply(token, applied, None)  # type: ignore[misc]

    def _apply_streamed_target(self) -> None:
        """The newest streamed target, once per step whatever the rate it came at; a refusal is logged (limited)."""
        kwargs, self.pending_target = self.pending_target, None
        assert kwargs is not None
        seq = kwargs.pop("seq", None)
        try:
            self.sim.set_target(**kwargs)
        except ValueError as exc:
            self.teleop_refused.log(str(exc))
            return
        if self.ghost is not None:
            self.ghost.set_target(**kwargs)
        self.teleop_seq = seq

    def handle(self, item: Command, reply: Reply) -> None:
        """Apply one command (or take a streamed target) at this step boundary."""
        op, kwargs, token, deadline = item
        if op == STREAM_TARGET:  # newest wins: no reply, no snapshot, no queue
            self.pending_target = kwargs
            if self.paused:
                self._apply_streamed_target()
            return
        try:
            if deadline is not None and time.monotonic() > deadline:  # its caller was told it failed: keep it so
                raise SessionError(f"{op!r} was not applied: the loop reached it after its caller gave up")
            result = self._apply_long(op, kwargs) if op in LONG_COMMANDS else self.apply(op, kwargs)
        except Exception as exc:
            if not isinstance(exc, ValueError | KeyError | SessionError):
                log.exception("command %s failed", op)
            reply(token, None, exc)
            return
        # the first step that runs with the command is the next one, k: the caller is answered once the state block
        # shows the state after it, or at once by a loop that makes no step (paused, stopping)
        self.acks.append((token, Applied(result, self.sim.k)))
        if self.paused or self.stopping:
            self._publish()
            self._acknowledge()

    def _apply_long(self, op: str, kwargs: dict[str, Any]) -> Any:
        """`apply`, announced: a frame saying the loop is busy with `op` is written before, one without after."""
        busy = Busy(repr(op), time.monotonic())
        self.mark_busy(busy)
        if self.on_busy is not None:
            self.on_busy(busy)
        try:
            return self.apply(op, kwargs)
        finally:
            self.mark_busy(None)
            if self.on_busy is not None:
                self.on_busy(None)

    def mark_busy(self, busy: Busy | None) -> None:
        """Say in a frame now that this loop is held by `busy` (None: no more)."""
        self.busy = busy
        self._publish()

    def _serve_until(self, deadline: float, receive: Receive, reply: Reply) -> None:
        """Apply commands as they come until the deadline, or until one pauses or stops the loop. Looks at least
        once, so that commands still get through when every step overruns."""
        now = time.perf_counter()
        while True:
            item = receive(max(0.0, deadline - now))
            if item is not None:
                self.handle(item, reply)
            now = time.perf_counter()
            if now >= deadline or self.paused or self.stopping:
                return

    def hold(self) -> None:
        """Paused: the next paced step starts a period afresh (no period error, and no rate, across the pause)."""
        self.next_t = time.perf_counter()
        self.last_start = None
        self.timer.paced_from = self.timer.steps

    def paced_step(self) -> None:
        """The step due at `next_t` (its caller waited for it): timed against its period, then the state block
        written at the display rate or for the commands waiting for this step, and those answered."""
        period = self.sim.dt / self.speed
        start = time.perf_counter()
        if self.last_start is not None:
            self.timer.record_period(start - self.last_start, period)
        self.last_start = start
        if self.pending_target is not None:
            self._apply_streamed_target()
        self._step_once(start)
        self.next_t += period
        end = time.perf_counter()
        if end > self.next_t:
            # missed the next deadline: count it and start again from now, never a catch-up burst
            self.timer.record_overrun()
            self.next_t = end
        self.since_publish += self.sim.dt
        if self.since_publish >= SNAPSHOT_PERIOD - 1e-12 or self.paused or self.acks:
            self.since_publish = 0.0
            self._publish()
            self._acknowledge()

    def start(self, reply: Reply) -> None:
        """Before the first step: answers go to `reply`; the first frame is written."""
        self.reply = reply
        self._publish()
        self.hold()

    def run(self, receive: Receive, reply: Reply) -> None:
        """Step in real time until a "stop" command; `receive(timeout)` waits for the next command."""
        self.start(reply)
        while not self.stopping:
            if self.paused:
                item = receive(HEARTBEAT)
                if item is not None:
                    self.handle(item, reply)
                else:  # a heartbeat: a paused loop is alive too, and health can tell it from a stopped one
                    self._publish()
                self.hold()
                continue
            self._serve_until(self.next_t, receive, reply)  # commands between steps, never during one
            if self.paused or self.stopping:
                continue
            self.paced_step()
        self._acknowledge()  # stopped between a command and its step


# op -> handler, built once from the `_cmd_<op>` methods of `_Loop`
_COMMANDS: dict[str, Callable[..., Any]] = {
    name.removeprefix("_cmd_"): method for name, method in vars(_Loop).items() if name.startswith("_cmd_")
}


def _ms(seconds: float) -> str:
    """A duration in ms to three significant digits: 1.42, 0.25, 12.3."""
    return f"{seconds * 1e3:.3g}"


def max_speed(dt: float) -> float:
    """The highest speed factor a live loop of step `dt` is given: at most MAX_STEP_RATE steps a second."""
    return min(SPEED_RANGE[1], MAX_STEP_RATE * dt)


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


def _child_main(
    conn: Connection, block_name: str, scenario: str, test_hooks: bool, realtime: bool, paused: bool = False
) -> None:
    """Body of the loop process (the target of `ProcessTransport`): a `_Loop` behind the child's end of the pipe,
    writing the state block `block_name` that its session created.

    It builds `scenario` at once, then waits for the parent's start (`ProcessTransport.start(scenario=...)`), so that
    a spare started ahead takes over a dead loop's scenario in milliseconds; another name is built then."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    # Ctrl-C reaches the whole process group: the parent stops this loop with a "stop" command instead
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return_big_blocks()
    pipe = ChildPipe(conn)
    block = StateBlock(block_name)
    loop: _Loop | None = None
    with contextlib.suppress(Exception):  # a scenario that fails to build fails again below, with its message
        loop = _Loop(scenario, block, test_hooks, paused)
    start = pipe.wait_start()
    if start is None:
        pipe.stopped()
        return
    try:
        if loop is None or start["scenario"] != scenario:
            loop = _Loop(start["scenario"], block, test_hooks, paused)
    except Exception as exc:
        pipe.failed(f"{type(exc).__name__}: {exc}")
        return
    if realtime:
        # only now: a spare building (compiling) at real-time priority would starve the server of a core.
        # A 1 kHz deadline cannot wait for a browser's software renderer to give up a core.
        log.info("loop process priority: %s", raise_priority())
    loop.run(pipe.receive, pipe.reply)
    pipe.stopped()
    logging.shutdown()
    os._exit(0)  # nothing left to save: skip the interpreter's teardown (numba, pinocchio), a good part of a second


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


class Session:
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
            loop = _Loop(scenario, self._block, self._test_hooks, self._paused)  # a bad scenario raises here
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
            _child_main,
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

    def stream_target(
        self,
        position: list[float],
        heading: float | None = None,
        direction: list[float] | None = None,
        seq: int | None = None,
    ) -> None:
        """Hand the loop a target without waiting: it steps towards the newest one it has (`seq` then shows in the
        snapshot's `teleop_seq`). SessionError if no loop runs."""
        self._transport.post_latest(
            STREAM_TARGET, {"position": position, "heading": heading, "direction": direction, "seq": seq}
        )

    def call(self, op: str, timeout: float | None = None, **kwargs: Any) -> Any:
        """`command(...).value`: the command's result."""
        return self.command(op, timeout, **kwargs).value

    def command(self, op: str, timeout: float | None = None, **kwargs: Any) -> Applied:
        """Queue a command for the loop and wait for it to be applied: its result and the first step that ran with
        it; once this returns, `snapshot` shows the state after that step (or, paused, after the command). ValueError
        if the loop rejected it (nothing changed).

        Past `timeout` the loop refuses the command, so a SessionError here means it was not applied: the wait
        lasts a little longer than the timeout, for the refusal (or a reply that was on its way) to arrive."""
        timeout = self.timeout if timeout is None else timeout
        fut = self._transport.send(op, kwargs, time.monotonic() + timeout)
        try:
            return fut.result(timeout=timeout + REFUSAL_GRACE)  # type: ignore[no-any-return]
        except FutureTimeout:
            fut.cancel()  # a late reply finds no one waiting
            raise SessionError(f"the loop did not answer {op!r} within {timeout} s; it will not be applied") from None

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
            return shown  # the same object for the same frame: readers cache by identity (app/api.py)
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

    def wait_for(self, predicate: Callable[[Snapshot], bool], timeout: float = 10.0) -> Snapshot:
        """The first snapshot that satisfies predicate (polls; for tests and scripts)."""
        deadline = time.monotonic() + timeout
        while True:
            snap = self.snapshot
            if predicate(snap):
                return snap
            if time.monotonic() > deadline:
                raise TimeoutError(f"no snapshot satisfied the condition within {timeout} s (t={snap.t:.3f})")
            time.sleep(0.01)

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
