"""One live session: a loop that owns one `Simulation` and steps it in real time.

The UI and the API never touch the simulation. They send commands (`Session.call`) that the loop applies between
two steps and wait for the result, so a bad value comes back to the caller as a ValueError and changes nothing;
they read the immutable `Snapshot` the loop publishes (about 100 times a second, and after every command).

The loop runs either in a thread of this process (`mode="thread"`) or in a child process (`mode="process"`,
commands and snapshots over a pipe). Both run the same `_Loop`; `bench/loop_jitter.py` measures the two.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import queue
import signal
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field, replace
from multiprocessing.connection import Connection
from typing import Any, Literal

import numpy as np

from tb_core import scenarios
from tb_core.simulation import Simulation, Status

log = logging.getLogger(__name__)

Mode = Literal["thread", "process"]
SNAPSHOT_PERIOD = 0.01  # s of simulated time between published snapshots while running
TRACE_SECONDS = 60.0  # a live run keeps between half and all of this much trace (Trace.max_rows drops half)
STATS_WINDOW = 2000  # steps in the rolling step-time and period statistics
SPEED_RANGE = (0.05, 10.0)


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
    """What the loop publishes: plain values and copied arrays, never the simulation's own objects."""

    seq: int
    scenario: str
    description: str
    dt: float
    t: float
    duration: float
    q: np.ndarray
    qdot: np.ndarray
    q_pin: np.ndarray  # pinocchio configuration of `q`, for drawing the robot
    urdf_path: str
    root: str
    ee_position: np.ndarray
    ee_rotation: np.ndarray
    target_position: np.ndarray
    target_heading: float | None
    manipulability: float
    manipulability_bounds: tuple[float, ...]
    mode: int
    frozen: tuple[str, ...]
    tasks: tuple[dict[str, Any], ...]
    distances: dict[str, float]
    extras: dict[str, Any]
    obstacles: tuple[dict[str, Any], ...]
    params: dict[str, Any]
    param_choices: dict[str, Any]  # allowed values of the string parameters
    capabilities: dict[str, bool]
    paused: bool
    finished: bool
    speed: float
    fault: Fault | None
    loop: LoopStats = field(default_factory=LoopStats)


class SessionError(RuntimeError):
    """The loop did not answer in time or is gone."""


def plain(x: Any) -> Any:
    """x with numpy arrays and scalars turned into lists and floats (JSON- and pickle-friendly)."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Mapping):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [plain(v) for v in x]
    return x


def _overrides(sim: Simulation, method: str) -> bool:
    """Whether the scenario implements an interactive control (the base class only raises ValueError)."""
    return getattr(type(sim), method) is not getattr(Simulation, method)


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
        self.overruns = 0
        self.steps = 0
        self.step_us = np.zeros(STATS_WINDOW)
        self.period_err_us = np.zeros(STATS_WINDOW)
        self.step_times = np.zeros(STATS_WINDOW)  # perf_counter of each step start, for the achieved rate
        self.stopping = False
        self.sim = self._build(scenario)
        self._stats = LoopStats()
        self._stats_at = 0.0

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
        self.overruns = 0
        self.steps = 0
        self.step_us[:] = 0.0
        self.period_err_us[:] = 0.0
        self.step_times[:] = 0.0

    # ------------------------------------------------------------------ commands
    def apply(self, op: str, kwargs: dict[str, Any]) -> Any:
        """Apply one command; ValueError for bad input (nothing changed), anything else is a bug reported back."""
        sim = self.sim
        if op == "pause":
            self.paused = True
        elif op == "resume":
            self.paused = False
            self.finished = sim.k >= sim.n_steps
        elif op == "step":
            self.paused = True
            for _ in range(int(kwargs.get("n", 1))):
                self._step_once(time.perf_counter())
        elif op == "reset":
            sim.reset()
            self._reset_counters()
        elif op == "speed":
            factor = float(kwargs["factor"])
            if not SPEED_RANGE[0] <= factor <= SPEED_RANGE[1]:
                raise ValueError(f"speed must be in [{SPEED_RANGE[0]}, {SPEED_RANGE[1]}], got {factor}")
            self.speed = factor
        elif op == "scenario":
            self.sim = self._build(kwargs["name"])
            self._reset_counters()
        elif op == "set_target":
            sim.set_target(kwargs["position"], kwargs.get("heading"), kwargs.get("direction"))
        elif op == "add_obstacle":
            return sim.add_obstacle(np.asarray(kwargs["position"], dtype=float), kwargs["radius"])
        elif op == "move_obstacle":
            position = kwargs.get("position")
            sim.move_obstacle(kwargs["id"], None if position is None else np.asarray(position, dtype=float),
                              kwargs.get("radius"))  # fmt: skip
        elif op == "remove_obstacle":
            sim.remove_obstacle(kwargs["id"])
        elif op == "set_params":
            sim.set_params(kwargs["values"])
        elif op == "configure_tasks":
            sim.configure_tasks(kwargs.get("order"), kwargs.get("enabled"))
        elif op == "trace":
            return list(sim.trace.columns), sim.trace.data.copy()
        elif op == "inject_fault":
            if not self.test_hooks:
                raise ValueError("fault injection is a test hook and is off in this session")
            self.inject_steps = int(kwargs.get("steps", -1))
        elif op == "timings":
            # raw rolling windows, for bench/loop_jitter.py
            return self.steps, self.overruns, self.period_err_us.copy(), self.step_us.copy()
        elif op == "stop":
            self.stopping = True
        elif op != "snapshot":
            raise ValueError(f"unknown command {op!r}")
        return None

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
        end = time.perf_counter()
        i = self.steps % STATS_WINDOW
        self.step_us[i] = (end - start) * 1e6
        self.step_times[i] = start
        self.steps += 1
        if sim.k >= sim.n_steps:  # a headless scenario stops at its duration
            self.finished = self.paused = True

    def _loop_stats(self) -> LoopStats:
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
            target_hz=self.speed / self.sim.dt,
            step_us_median=float(np.median(step_us)) if n else 0.0,
            step_us_p99=float(np.percentile(step_us, 99)) if n else 0.0,
            period_error_us_median=float(np.median(err)) if len(err) else 0.0,
            period_error_us_p99=float(np.percentile(err, 99)) if len(err) else 0.0,
            overruns=self.overruns,
            steps=self.steps,
        )
        self._stats_at = now
        return self._stats

    def snapshot(self) -> Snapshot:
        sim = self.sim
        self.seq += 1
        st = sim.status()
        # status() has just updated the robot model at the current state: its configuration is pinocchio's
        q_pin = np.array(sim.robot.q, dtype=float)
        return Snapshot(
            seq=self.seq, scenario=sim.name, description=sim.description, dt=sim.dt, t=st.t,
            duration=sim.duration, q=st.q, qdot=st.qdot, q_pin=q_pin,
            urdf_path=str(sim.robot.urdf_path or ""), root=sim.robot.root,
            ee_position=st.ee_position, ee_rotation=st.ee_rotation, target_position=st.target_position,
            target_heading=st.target_heading, manipulability=float(st.manipulability),
            manipulability_bounds=tuple(float(b) for b in st.manipulability_bounds), mode=int(st.mode),
            frozen=tuple(st.frozen),
            tasks=self._task_list(st),
            distances={k: float(v) for k, v in st.distances.items()},
            extras=plain(st.extras), obstacles=tuple(plain(o) for o in sim.obstacles()),
            params=plain(sim.params()), param_choices=plain(sim.param_choices()),
            capabilities={
                "target": _overrides(sim, "set_target"),
                "obstacles": _overrides(sim, "add_obstacle"),
                "tasks": _overrides(sim, "configure_tasks"),
                "params": _overrides(sim, "set_params"),
            },
            paused=self.paused, finished=self.finished, speed=self.speed, fault=self.fault,
            loop=self._loop_stats(),
        )  # fmt: skip

    @staticmethod
    def _task_list(st: Status) -> tuple[dict[str, Any], ...]:
        """The stack top first, disabled tasks included (every scenario's status lists them)."""
        return tuple({"name": ts.name, "kind": ts.kind, "active": bool(ts.active), "error": float(ts.error),
                      "enabled": bool(ts.enabled)} for ts in st.tasks)  # fmt: skip

    def _publish(self) -> None:
        try:
            self.publish(self.snapshot())
        except Exception:  # a viewer problem must not stop the control loop
            log.exception("snapshot of %s failed", self.sim.name)

    def run(self, receive: Callable[[float | None], tuple[str, dict[str, Any], Any] | None],
            reply: Callable[[Any, Any, BaseException | None], None]) -> None:  # fmt: skip
        """Step in real time until a "stop" command; `receive(timeout)` waits for the next command."""

        def handle(item: tuple[str, dict[str, Any], Any]) -> None:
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

        self._publish()
        next_t = time.perf_counter()
        last_start: float | None = None
        since_publish = 0.0
        while not self.stopping:
            if self.paused:
                item = receive(None)
                if item is not None:
                    handle(item)
                next_t = time.perf_counter()
                last_start = None
                continue
            # wait for the deadline, applying commands as they come (between steps, never during one); look at
            # least once, so that commands still get through when every step overruns
            now = time.perf_counter()
            while True:
                item = receive(max(0.0, next_t - now))
                if item is not None:
                    handle(item)
                now = time.perf_counter()
                if now >= next_t or self.paused or self.stopping:
                    break
            if self.paused or self.stopping:
                continue
            period = self.sim.dt / self.speed
            start = time.perf_counter()
            if last_start is not None:
                self.period_err_us[(self.steps - 1) % STATS_WINDOW] = abs(start - last_start - period) * 1e6
            last_start = start
            self._step_once(start)
            next_t += period
            end = time.perf_counter()
            if end > next_t:
                # missed the next deadline: count it and start again from now, never a catch-up burst
                self.overruns += 1
                next_t = end
            since_publish += self.sim.dt
            if since_publish >= SNAPSHOT_PERIOD - 1e-12 or self.paused:
                since_publish = 0.0
                self._publish()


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
    """Body of the loop process: commands and snapshots over one duplex pipe."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if realtime:
        # a 1 kHz deadline cannot wait for a browser's software renderer to give up a core
        log.info("loop process priority: %s", raise_priority())

    # Ctrl-C reaches the whole process group: the parent stops this loop with a "stop" command instead
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent_gone = False

    def publish(snap: Snapshot) -> None:
        nonlocal parent_gone
        try:
            conn.send(("snap", snap))
        except OSError:
            parent_gone = True

    def receive(timeout: float | None) -> tuple[str, dict[str, Any], Any] | None:
        try:
            if parent_gone:
                return ("stop", {}, None)
            # poll() rounds its timeout up to whole milliseconds: wait whole ones, sleep the sub-millisecond rest
            if timeout is not None and timeout < 0.002:
                if not conn.poll(0):
                    time.sleep(timeout)
                    return None
            elif not conn.poll(None if timeout is None else timeout - 0.001):
                return None
            return conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return ("stop", {}, None)

    def reply(token: Any, result: Any, error: BaseException | None) -> None:
        if token is not None and not parent_gone:
            with contextlib.suppress(OSError):
                conn.send(("reply", token, result, None if error is None else (type(error).__name__, str(error))))

    try:
        loop = _Loop(scenario, publish, test_hooks)
    except Exception as exc:
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        return
    loop.run(receive, reply)
    with contextlib.suppress(OSError):
        conn.send(("stopped",))


class Session:
    """A running loop and the latest snapshot it published. All methods are thread-safe."""

    def __init__(self, scenario: str, *, mode: Mode = "process", test_hooks: bool = False,
                 realtime: bool = True, timeout: float = 5.0) -> None:  # fmt: skip
        self.mode = mode
        self.timeout = timeout
        self._snapshot: Snapshot | None = None
        self._ready = threading.Event()
        if mode == "thread":
            self._inbox: queue.SimpleQueue[tuple[str, dict[str, Any], Any]] = queue.SimpleQueue()
            loop = _Loop(scenario, self._store, test_hooks)  # a bad scenario raises here, in the caller
            self._thread = threading.Thread(target=self._run_thread, args=(loop,), name="tb-loop", daemon=True)
            self._thread.start()
        elif mode == "process":
            self._futures: dict[int, Future[Any]] = {}
            self._next_token = 0
            self._send_lock = threading.Lock()
            self._reader_done = False
            # spawn, not fork: this process already runs viser's and uvicorn's threads
            ctx = mp.get_context("spawn")
            self._conn, child = ctx.Pipe(duplex=True)
            self._proc = ctx.Process(target=_child_main, args=(child, scenario, test_hooks, realtime), name="tb-loop",
                                     daemon=True)  # fmt: skip
            self._proc.start()
            child.close()
            self._failed: str | None = None
            self._thread = threading.Thread(target=self._read_pipe, name="tb-loop-reader", daemon=True)
            self._thread.start()
        else:
            raise ValueError(f"mode must be 'thread' or 'process', got {mode!r}")
        if not self._ready.wait(60.0):
            raise SessionError("the session loop did not start within 60 s")
        if mode == "process" and self._failed is not None:
            raise ValueError(self._failed)

    # ------------------------------------------------------------------ transport
    def _store(self, snap: Snapshot) -> None:
        self._snapshot = snap  # one reference assignment: readers see the old or the new snapshot, whole
        self._ready.set()

    def _run_thread(self, loop: _Loop) -> None:
        def receive(timeout: float | None) -> tuple[str, dict[str, Any], Any] | None:
            try:
                return self._inbox.get(timeout=timeout)
            except queue.Empty:
                return None

        def reply(token: Any, result: Any, error: BaseException | None) -> None:
            if token is not None:
                if error is None:
                    token.set_result(result)
                else:
                    token.set_exception(error)

        loop.run(receive, reply)

    def _read_pipe(self) -> None:
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                break
            kind = msg[0]
            if kind == "snap":
                self._store(msg[1])
            elif kind == "reply":
                _, token, result, error = msg
                with self._send_lock:
                    fut = self._futures.pop(token, None)
                if fut is None:
                    continue
                if error is None:
                    fut.set_result(result)
                else:
                    name, text = error
                    fut.set_exception(ValueError(text) if name in ("ValueError", "KeyError") else SessionError(text))
            elif kind == "failed":
                self._failed = msg[1]
                self._ready.set()
                break
            elif kind == "stopped":
                break
        with self._send_lock:
            self._reader_done = True
            pending = list(self._futures.values())
            self._futures.clear()
        for fut in pending:
            fut.set_exception(SessionError("the session loop stopped"))

    def call(self, op: str, timeout: float | None = None, **kwargs: Any) -> Any:
        """Queue a command for the loop and wait for its result; ValueError if the loop rejected it."""
        fut: Future[Any] = Future()
        if self.mode == "thread":
            if not self._thread.is_alive():
                raise SessionError("the session loop is not running")
            self._inbox.put((op, kwargs, fut))
        else:
            with self._send_lock:
                if self._reader_done or not self._proc.is_alive():
                    raise SessionError("the session loop process is not running")
                token = self._next_token
                self._next_token += 1
                self._futures[token] = fut
                self._conn.send((op, kwargs, token))
        try:
            return fut.result(timeout=self.timeout if timeout is None else timeout)
        except FutureTimeout:
            if self.mode != "thread":
                with self._send_lock:  # a late reply finds no one waiting
                    self._futures.pop(token, None)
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
        self._thread.join(timeout=2.0)
        if self.mode == "process":
            self._proc.join(timeout=2.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=2.0)
            self._conn.close()

