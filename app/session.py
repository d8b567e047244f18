"""One live session: a loop that owns one `Simulation` and steps it in real time.

The UI and the API never touch the simulation. They send commands (`Session.call`) that the loop applies between
two steps and wait for the result, so a bad value comes back to the caller as a ValueError and changes nothing;
they read the immutable `Snapshot` the loop publishes (about 100 times a second, and after every command).

The loop runs either in a thread of this process (`mode="thread"`) or in a child process (`mode="process"`,
commands and snapshots over a pipe). Both run the same `_Loop` behind a `Transport` (app/transport.py);
`bench/loop_jitter.py` measures the two.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field, replace
from multiprocessing.connection import Connection
from typing import Any, Literal

import numpy as np

# SessionError is defined with the transports, which raise it; callers import it from here
from app.transport import ChildPipe, ProcessTransport, Receive, Reply, SessionError, ThreadTransport, Transport
from tb_core import scenarios
from tb_core.simulation import Simulation, Status

log = logging.getLogger(__name__)

Mode = Literal["thread", "process"]
SNAPSHOT_PERIOD = 0.01  # s of simulated time between published snapshots while running
TRACE_SECONDS = 60.0  # a live run keeps between half and all of this much trace (Trace.max_rows drops half)
STATS_WINDOW = 2000  # steps in the rolling step-time and period statistics
SPEED_RANGE = (0.05, 10.0)
START_TIMEOUT = 60.0  # s for a new loop to publish its first snapshot


@dataclass(frozen=True)
class LoopStats:
    """Timing of the loop over the last `STATS_WINDOW` steps."""

    rate_hz: float = 0.0
    target_hz: float = 0.0
    step_us_median: float = 0.0
    step_us_p99: float = 0.0
    period_error_us_median: float = 0.0
    period_error_us_p99: float = 0.0
    overruns: int = 0
    steps: int = 0


@dataclass(frozen=True)
class Fault:
    """A controller fault: the command is held at `Simulation.safe_command()` while it lasts."""

    message: str
    t: float
    count: int
    active: bool


@dataclass(frozen=True)
class Snapshot:
    """What the loop publishes: the simulation's typed `Status` (copies, never its own objects) and the loop's state.

    The status fields read through: `snap.t` is `snap.status.t`, so that the state has one shape from the
    controller's report to the page.
    """

    seq: int
    scenario: str
    description: str
    dt: float
    duration: float
    urdf_path: str
    root: str
    status: Status
    stack: tuple[dict[str, Any], ...]  # the task entries, top first, as `GET /api/tasks` gives them
    task_kinds: tuple[str, ...]  # the kinds of task this robot supports
    obstacles: tuple[dict[str, Any], ...]
    params: dict[str, Any]
    param_choices: dict[str, Any]  # allowed values of the string parameters
    controls: dict[str, bool]  # what this scenario lets a viewer change (declared in its file)
    paused: bool
    finished: bool
    speed: float
    fault: Fault | None
    loop: LoopStats = field(default_factory=LoopStats)

    def __getattr__(self, name: str) -> Any:
        if name == "status":  # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.status, name)


class LoopTimer:
    """Rolling step times and period errors over the last `STATS_WINDOW` steps, and the overrun count.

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

    def reset(self) -> None:
        """Empty windows and no overruns (a reset or a new scenario)."""
        self.steps = 0
        self.overruns = 0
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

    def stats(self, target_hz: float) -> LoopStats:
        now = time.perf_counter()
        if now - self._stats_at < 0.1:  # percentiles ten times a second are plenty
            return replace(self._stats, overruns=self.overruns, steps=self.steps)
        n = min(self.steps, STATS_WINDOW)
        rate = 0.0
        if n >= 2:
            times = self.step_times[:n] if self.steps <= STATS_WINDOW else self.step_times
            span = times.max() - times.min()
            rate = (n - 1) / span if span > 0 else 0.0
        step_us = self.step_us[:n]
        err = self.period_err_us[: min(max(self.steps - 1, 0), STATS_WINDOW)]
        self._stats = LoopStats(
            rate_hz=float(rate),
            target_hz=target_hz,
            step_us_median=float(np.median(step_us)) if n else 0.0,
            step_us_p99=float(np.percentile(step_us, 99)) if n else 0.0,
            period_error_us_median=float(np.median(err)) if len(err) else 0.0,
            period_error_us_p99=float(np.percentile(err, 99)) if len(err) else 0.0,
            overruns=self.overruns,
            steps=self.steps,
        )
        self._stats_at = now
        return self._stats

    def timings(self) -> tuple[int, int, np.ndarray, np.ndarray]:
        """The raw windows: steps, overruns, period errors and step times (us), copied."""
        return self.steps, self.overruns, self.period_err_us.copy(), self.step_us.copy()


class _Loop:
    """The real-time loop. Only this object touches the simulation."""

    def __init__(self, scenario: str, publish: Callable[[Snapshot], None], test_hooks: bool = False) -> None:
        self.publish = publish
        self.test_hooks = test_hooks
        self.paused = False
        self.finished = False
        self.speed = 1.0
        self.fault: Fault | None = None
        self.fault_count = 0
        self.inject_steps = 0  # test hook: this many coming steps raise inside the step (-1: until reset)
        self.seq = 0
        self.timer = LoopTimer()
        self.stopping = False
        self.sim = self._build(scenario)

    # ------------------------------------------------------------------ scenario
    @staticmethod
    def _build(name: str) -> Simulation:
        if name not in scenarios.scenario_names():
            raise ValueError(f"unknown scenario {name!r}; scenarios are {scenarios.scenario_names()}")
        sim = scenarios.load(name)
        if sim.trace.max_rows is None:  # bounded memory for a run that lasts hours, unless the scenario chose
            sim.trace.max_rows = max(1000, int(TRACE_SECONDS / sim.dt))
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

    def _cmd_speed(self, factor: float) -> None:
        factor = float(factor)
        if not SPEED_RANGE[0] <= factor <= SPEED_RANGE[1]:
            raise ValueError(f"speed must be in [{SPEED_RANGE[0]}, {SPEED_RANGE[1]}], got {factor}")
        self.speed = factor

    def _cmd_scenario(self, name: str) -> None:
        self.sim = self._build(name)
        self._reset_counters()

    def _cmd_set_target(self, position: Sequence[float], heading: float | None = None,
                        direction: Sequence[float] | None = None) -> None:  # fmt: skip
        self.sim.set_target(position, heading, direction)  # type: ignore[arg-type]  # it checks and converts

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
        self.sim.set_tasks(stack)

    def _cmd_add_task(self, kind: str) -> str:
        return self.sim.add_task(kind)

    def _cmd_remove_task(self, name: str) -> None:
        self.sim.remove_task(name)

    def _cmd_set_task_role(self, name: str, role: str) -> None:
        self.sim.set_task_role(name, role)

    def _cmd_trace(self) -> tuple[list[str], np.ndarray]:
        return list(self.sim.trace.columns), self.sim.trace.data.copy()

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
        """Nothing: every command is followed by a fresh snapshot, and that is what this one asks for."""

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
        self.timer.record_step(start, time.perf_counter())
        if sim.k >= sim.n_steps:  # a headless scenario stops at its duration
            self.finished = self.paused = True

    def snapshot(self) -> Snapshot:
        sim = self.sim
        self.seq += 1
        params, stack = sim.described()  # shared, read-only: the snapshot is immutable too
        return Snapshot(
            seq=self.seq, scenario=sim.name, description=sim.description, dt=sim.dt, duration=sim.duration,
            urdf_path=str(sim.robot.urdf_path or ""), root=sim.robot.root, status=sim.status(),
            stack=tuple(stack), task_kinds=sim.task_kinds(), obstacles=tuple(sim.obstacle_list()),
            params=params, param_choices=sim.param_choices(),
            controls=sim.controls.model_dump(), paused=self.paused, finished=self.finished, speed=self.speed,
            fault=self.fault, loop=self.timer.stats(self.speed / sim.dt),
        )  # fmt: skip

    def _publish(self) -> None:
        try:
            self.publish(self.snapshot())
        except Exception:  # a viewer problem must not stop the control loop
            log.exception("snapshot of %s failed", self.sim.name)

    def _handle(self, item: tuple[str, dict[str, Any], Any], reply: Reply) -> None:
        op, kwargs, token = item
        try:
            result = self.apply(op, kwargs)
        except Exception as exc:
            if not isinstance(exc, ValueError | KeyError):
                log.exception("command %s failed", op)
            reply(token, None, exc)
        else:
            self._publish()  # the caller sees its change in the next read of the snapshot
            reply(token, result, None)

    def _serve_until(self, deadline: float, receive: Receive, reply: Reply) -> None:
        """Apply commands as they come until the deadline, or until one pauses or stops the loop. Looks at least
        once, so that commands still get through when every step overruns."""
        now = time.perf_counter()
        while True:
            item = receive(max(0.0, deadline - now))
            if item is not None:
                self._handle(item, reply)
            now = time.perf_counter()
            if now >= deadline or self.paused or self.stopping:
                return

    def run(self, receive: Receive, reply: Reply) -> None:
        """Step in real time until a "stop" command; `receive(timeout)` waits for the next command."""
        self._publish()
        next_t = time.perf_counter()
        last_start: float | None = None
        since_publish = 0.0
        while not self.stopping:
            if self.paused:
                item = receive(None)
                if item is not None:
                    self._handle(item, reply)
                next_t = time.perf_counter()
                last_start = None
                continue
            self._serve_until(next_t, receive, reply)  # commands between steps, never during one
            if self.paused or self.stopping:
                continue
            period = self.sim.dt / self.speed
            start = time.perf_counter()
            if last_start is not None:
                self.timer.record_period(start - last_start, period)
            last_start = start
            self._step_once(start)
            next_t += period
            end = time.perf_counter()
            if end > next_t:
                # missed the next deadline: count it and start again from now, never a catch-up burst
                self.timer.record_overrun()
                next_t = end
            since_publish += self.sim.dt
            if since_publish >= SNAPSHOT_PERIOD - 1e-12 or self.paused:
                since_publish = 0.0
                self._publish()


# op -> handler, built once from the `_cmd_<op>` methods of `_Loop`
_COMMANDS: dict[str, Callable[..., Any]] = {
    name.removeprefix("_cmd_"): method for name, method in vars(_Loop).items() if name.startswith("_cmd_")
}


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


def _child_main(conn: Connection, scenario: str, test_hooks: bool, realtime: bool) -> None:
    """Body of the loop process (the target of `ProcessTransport`): a `_Loop` behind the child's end of the pipe."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if realtime:
        # a 1 kHz deadline cannot wait for a browser's software renderer to give up a core
        log.info("loop process priority: %s", raise_priority())
    # Ctrl-C reaches the whole process group: the parent stops this loop with a "stop" command instead
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    pipe = ChildPipe(conn)
    try:
        loop = _Loop(scenario, pipe.publish, test_hooks)
    except Exception as exc:
        pipe.failed(f"{type(exc).__name__}: {exc}")
        return
    loop.run(pipe.receive, pipe.reply)
    pipe.stopped()


class Session:
    """A running loop and the latest snapshot it published. All methods are thread-safe."""

    def __init__(self, scenario: str, *, mode: Mode = "process", test_hooks: bool = False,
                 realtime: bool = True, timeout: float = 5.0) -> None:  # fmt: skip
        self.mode = mode
        self.timeout = timeout
        self._snapshot: Snapshot | None = None
        self._failed: str | None = None  # why the loop could not start, when it says so after starting
        self._ready = threading.Event()
        self._transport = self._open(scenario, mode, test_hooks, realtime)
        if not self._ready.wait(START_TIMEOUT):
            raise SessionError(f"the session loop did not start within {START_TIMEOUT:.0f} s")
        if self._failed is not None:
            raise ValueError(self._failed)

    def _open(self, scenario: str, mode: Mode, test_hooks: bool, realtime: bool) -> Transport:
        """A started loop behind the transport of `mode`."""
        if mode == "thread":
            loop = _Loop(scenario, self._store, test_hooks)  # a bad scenario raises here, in the caller
            return ThreadTransport(loop.run)
        if mode == "process":
            return ProcessTransport(_child_main, (scenario, test_hooks, realtime), self._store, self._fail)
        raise ValueError(f"mode must be 'thread' or 'process', got {mode!r}")

    def _store(self, snap: Snapshot) -> None:
        self._snapshot = snap  # one reference assignment: readers see the old or the new snapshot, whole
        self._ready.set()

    def _fail(self, message: str) -> None:
        self._failed = message
        self._ready.set()

    def call(self, op: str, timeout: float | None = None, **kwargs: Any) -> Any:
        """Queue a command for the loop and wait for its result; ValueError if the loop rejected it."""
        fut = self._transport.send(op, kwargs)
        try:
            return fut.result(timeout=self.timeout if timeout is None else timeout)
        except FutureTimeout:
            fut.cancel()  # a late reply finds no one waiting
            raise SessionError(f"the loop did not answer {op!r} within {timeout or self.timeout} s") from None

    # ------------------------------------------------------------------ reading
    @property
    def snapshot(self) -> Snapshot:
        snap = self._snapshot
        assert snap is not None  # set before __init__ returns
        return snap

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

    def close(self) -> None:
        """Stop the loop (and its process) and wait for it."""
        with contextlib.suppress(SessionError, ValueError):
            self.call("stop", timeout=2.0)
        self._transport.close()
