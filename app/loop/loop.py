"""The real-time loop: the one object that touches a live `Simulation`, stepping it at its period and applying
commands at step boundaries.

Commands (`Loop.handle`) are applied at the next step boundary and acknowledged after the step that follows, with
the number of the first step that ran with them (`Applied.step`), so a bad value comes back to the caller as a
ValueError and changes nothing. The loop writes its state block (app/state_block.py) about 100 times a second and
after the step that follows a command. It runs behind a `Transport` (app/transport.py): in a thread, in a process of
its own (app/loop/process.py), or among other sessions' loops in a host's schedule (app/host.py).
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from app.loop.liveness import HEARTBEAT, LONG_COMMANDS
from app.loop.timer import LoopTimer
from app.rate_limited_log import RateLimitedLog
from app.state_block import Busy, Fault, LoopState, StateBlock, StateWriter, check_fits, document_of
from app.transport import Applied, Command, Receive, Reply, SessionError
from tb_core.inspect.view import StackView, stack_view
from tb_core.scenario import files as scenarios
from tb_core.scenario.ghost import Ghost
from tb_core.scenario.simulation import Simulation

log = logging.getLogger(__name__)

SNAPSHOT_PERIOD = 0.01  # s of simulated time between published snapshots while running
TRACE_SECONDS = 60.0  # a live run keeps between half and all of this much trace (Trace.max_rows drops half)
SPEED_RANGE = (0.05, 10.0)
# A live loop's bounds, so that its step fits its period: at most MAX_STEP_RATE steps a second (the speed factor of a
# 1 kHz scenario is at most 4), and a stack of at most MAX_TASKS tasks (the scenarios have 3 or 4; lwr-teleop with
# 8 steps in 120-270 us median on the 2-core VM, with 16 in 30-80 ms)
MAX_STEP_RATE = 4000.0
MAX_TASKS = 8
STREAM_TARGET = "stream_target"  # the op of a streamed target (`SessionLike.stream_target`)


class Loop:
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

    def publish(self) -> None:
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

    def acknowledge(self) -> None:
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
            self._cmd_set_target(**kwargs)
        except ValueError as exc:
            self.teleop_refused.log(str(exc))
            return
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
            self.publish()
            self.acknowledge()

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
        self.publish()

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
            self.publish()
            self.acknowledge()

    def start(self, reply: Reply) -> None:
        """Before the first step: answers go to `reply`; the first frame is written."""
        self.reply = reply
        self.publish()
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
                    self.publish()
                self.hold()
                continue
            self._serve_until(self.next_t, receive, reply)  # commands between steps, never during one
            if self.paused or self.stopping:
                continue
            self.paced_step()
        self.acknowledge()  # stopped between a command and its step


# op -> handler, built once from the `_cmd_<op>` methods of `Loop`
_COMMANDS: dict[str, Callable[..., Any]] = {
    name.removeprefix("_cmd_"): method for name, method in vars(Loop).items() if name.startswith("_cmd_")
}


def max_speed(dt: float) -> float:
    """The highest speed factor a live loop of step `dt` is given: at most MAX_STEP_RATE steps a second."""
    return min(SPEED_RANGE[1], MAX_STEP_RATE * dt)
