"""The state a loop publishes, in one preallocated block that readers copy without asking the loop.

A loop writes what viewers read (the simulation's status, its own state, the loop's figures) into a block of
`multiprocessing.shared_memory` (process mode, a host's sessions) or of this process's memory (thread mode): numbers
into float64 slots of numpy views, the few strings that change with the step (the solver's order, frozen tasks, the
fault's message, obstacle ids) as JSON re-encoded only when they changed. What changes rarely (the scenario, the
stack, the parameters, the robot's source) is a versioned document, written into its own area only when its version
changes. No pickle and no pipe on the way from the loop to a reader.

Consistency is a seqlock (Lamport's): the writer makes the frame's sequence odd, writes, then makes it even; a
reader copies the frame between two reads of the sequence and keeps the copy only if both are the same even number
(else it copies again). The document area has a sequence of its own, and each frame names the document version it
goes with. One writer per block (the loop). x86-64 keeps stores in order and aligned 8-byte loads whole, and every
read and write here is a numpy call well apart from the next, which is what the protocol needs; a weaker memory
model would need fences around the sequence.
"""

from __future__ import annotations

import contextlib
import json
import math
import pickle
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from tb_core.collision.obstacles import MAX_OBSTACLES
from tb_core.controller.report import TaskReport
from tb_core.scenario.ghost import GhostStatus
from tb_core.scenario.schema import MAX_DISTANCES
from tb_core.scenario.simulation import Simulation, Status

# Capacities of a block: every scenario fits (the largest robot has 9 joints; a live stack has at most 8 tasks, a
# scenario file may hold more). A scenario over one is refused when its loop is built (`check_fits`).
MAX_DOF = 32
MAX_BLOCK_TASKS = 32
MAX_CONTROL_POINTS = 64
PAIR_COLUMNS = 8  # a row of Status.pairs
TEXT_BYTES = 16 << 10  # the step's strings as JSON: order, frozen, tasks' names, obstacle ids, fault, limits
DOC_BYTES = 256 << 10  # the rare document, pickled (written only when it changes, read once per version)
READ_TRIES = 1000  # copies a reader tries before it gives up on a writer that never leaves a frame whole

# the frame's header, int64: sequence (odd while written), the document version it goes with, text length
_SEQ, _DOC_VERSION, _TEXT_LEN = range(3)
_HEADER = 8  # int64 slots, the rest spare
# the document area's header, int64: sequence, version, length
_DOC_SEQ, _DOC_VER, _DOC_LEN = range(3)

_SCALARS = (
    "t",
    "k",
    "wall",
    "snapshot_seq",
    "manipulability",
    "mode",
    "d_minimal",
    "d_min_ee",
    "active_cp",
    "target_heading",
    "half_angle",
    "approach_speed",
    "retreat_speed",
    "speed",
    "paused",
    "finished",
    "teleop_seq",
    "fault_t",
    "fault_count",
    "fault_active",
    "busy_since",
    *(f"ghost_{name}" for name in ("d_minimal", "manipulability", "ee_gap", "joint_gap")),
    *(f"loop_{name}" for name in ("rate_hz", "target_hz", "step_us_median", "step_us_p99")),
    *(f"loop_{name}" for name in ("period_error_us_median", "period_error_us_p99", "overruns", "steps")),
)
_OPTIONAL_SCALARS = ("target_heading", "half_angle", "teleop_seq", "busy_since")  # NaN stands for None
# arrays: name -> (capacity, shape, -1 for the length that varies); each slot holds its size first (-1: None)
_ARRAYS: dict[str, tuple[int, tuple[int, ...]]] = {
    "q": (MAX_DOF, (-1,)),
    "qdot": (MAX_DOF, (-1,)),
    "q_pin": (MAX_DOF, (-1,)),
    "ee_position": (3, (3,)),
    "ee_rotation": (9, (3, 3)),
    "target_position": (3, (-1,)),
    "pointing_direction": (3, (3,)),
    "witness": (3, (3,)),
    "witness_obstacle": (3, (3,)),
    "pairs": (PAIR_COLUMNS * MAX_DISTANCES, (-1, PAIR_COLUMNS)),  # Status.pairs: distance, acted distance, two points
    "repulsion": (3, (3,)),
    "base_home": (MAX_DOF, (-1,)),
    "control_points": (3 * MAX_CONTROL_POINTS, (-1, 3)),
    "task_value": (MAX_BLOCK_TASKS, (-1,)),
    "task_error": (MAX_BLOCK_TASKS, (-1,)),
    "obstacle_position": (3 * MAX_OBSTACLES, (-1, 3)),
    "obstacle_radius": (MAX_OBSTACLES, (-1,)),
    "ghost_q": (MAX_DOF, (-1,)),  # -1 (None): no ghost
    "ghost_q_pin": (MAX_DOF, (-1,)),
    "ghost_ee_position": (3, (3,)),
    "ghost_witness": (3, (3,)),  # -1 (None): a ghost without a critical pair
    "ghost_witness_obstacle": (3, (3,)),
}
_STATUS_ARRAYS = tuple(n for n in _ARRAYS if n in {f.name for f in fields(Status)})


def _offsets() -> tuple[dict[str, int], dict[str, int], int]:
    scalars = {name: i for i, name in enumerate(_SCALARS)}
    arrays, at = {}, len(_SCALARS)
    for name, (capacity, _) in _ARRAYS.items():
        arrays[name] = at
        at += 1 + capacity
    return scalars, arrays, at


_SCALAR_AT, _ARRAY_AT, _NUMBERS = _offsets()
_FRAME_BYTES = 8 * (_HEADER + _NUMBERS) + TEXT_BYTES
_DOC_AT = _FRAME_BYTES + (-_FRAME_BYTES % 64)  # its own cache line: a frame write does not touch it
BLOCK_BYTES = _DOC_AT + 8 * _HEADER + DOC_BYTES


@dataclass(frozen=True)
class LoopStats:
    """Timing of the loop over its last steps (app/loop/timer.py, `LoopTimer`)."""

    rate_hz: float = 0.0
    target_hz: float = 0.0
    step_us_median: float = 0.0
    step_us_p99: float = 0.0
    period_error_us_median: float = 0.0
    period_error_us_p99: float = 0.0
    overruns: int = 0
    steps: int = 0
    # the step does not fit its period, in words (with hysteresis: `LoopTimer`); None while it fits
    over_period: str | None = None


@dataclass(frozen=True)
class Fault:
    """A controller fault: the command is held at `Simulation.safe_command()` while it lasts."""

    message: str
    t: float
    count: int
    active: bool


@dataclass(frozen=True)
class Busy:
    """A long command the loop is running (a scenario switch, a batch of steps): it publishes nothing until it ends,
    and says so first, so that health can tell a busy loop from a stopped one."""

    command: str  # its name, quoted ("'scenario'"), or what holds the host ("'step' of another session in this host")
    since: float  # time.monotonic() when it began


@dataclass(frozen=True)
class Snapshot:
    """What a reader gets of a loop: the simulation's typed `Status` (copies, never the loop's objects), the loop's
    state and the rare document's fields, as of one frame of the block.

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
    target_range: float  # m: a target farther from the base frame's origin is refused (the scenario's reach)
    paused: bool
    finished: bool
    speed: float
    fault: Fault | None
    loop: LoopStats = field(default_factory=LoopStats)
    teleop_seq: int | None = None  # the `seq` of the streamed target the loop steps towards (app/stream.py)
    wall: float = 0.0  # time.monotonic() when the loop wrote this frame (one clock for every process here)
    robot_source: Any = None  # how the page rebuilds a URDF arm (tb_core.robot.urdf.RobotSource); None: LWR, USM
    step: int = 0  # the simulation's step number k when the frame was written (a command's ack names one)
    busy: Busy | None = None  # a long command holds the loop (or its host) since this frame: not silent, busy
    ghost: GhostStatus | None = None  # the ghost controller beside the robot (None: off)

    def __getattr__(self, name: str) -> Any:
        if name == "status":  # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.status, name)


# the rare document's keys: Snapshot fields that change only with the scenario or an edit of the stack or params
DOC_KEYS = (
    "scenario",
    "description",
    "dt",
    "duration",
    "urdf_path",
    "root",
    "stack",
    "task_kinds",
    "params",
    "param_choices",
    "controls",
    "target_range",
    "robot_source",
    "path",
)


def document_of(sim: Simulation) -> dict[str, Any]:
    """The rare document of a simulation as it is now: the DOC_KEYS fields."""
    params, stack = sim.described()
    return {
        "scenario": sim.name,
        "description": sim.description,
        "dt": sim.dt,
        "duration": sim.duration,
        "urdf_path": str(sim.robot.urdf_path or ""),
        "root": sim.robot.root,
        "stack": tuple(stack),
        "task_kinds": sim.task_kinds(),
        "params": params,
        "param_choices": sim.param_choices(),
        "controls": sim.controls.model_dump(),
        "target_range": sim.config.target_range,
        "robot_source": sim.robot.source,
        "path": sim.path,
    }


@dataclass(frozen=True)
class LoopState:
    """What the loop adds to the simulation's status in a frame."""

    seq: int
    step: int
    paused: bool
    finished: bool
    speed: float
    fault: Fault | None
    loop: LoopStats
    teleop_seq: int | None
    busy: Busy | None = None


def check_fits(status: Status, n_tasks: int) -> None:
    """ValueError naming the capacity a scenario's state would exceed in a block (it is then not run live)."""
    for name in _STATUS_ARRAYS:
        value = getattr(status, name)
        capacity = _ARRAYS[name][0]
        if value is not None and np.size(value) > capacity:
            raise ValueError(f"{name}: {np.size(value)} numbers do not fit a live state block (at most {capacity})")
    if n_tasks > MAX_BLOCK_TASKS:
        raise ValueError(f"stack: {n_tasks} tasks do not fit a live state block (at most {MAX_BLOCK_TASKS})")


class StateBlock:
    """The block's memory: shared (`name` to attach to the one another process created) or private (`shared=False`,
    thread mode). The process that creates a shared block unlinks it (`close`)."""

    def __init__(self, name: str | None = None, *, shared: bool = True) -> None:
        self._shm: shared_memory.SharedMemory | None = None
        self._owner = False
        if not shared:
            buffer: Any = bytearray(BLOCK_BYTES)
        elif name is None:
            self._shm = shared_memory.SharedMemory(create=True, size=BLOCK_BYTES)
            self._owner = True
            buffer = self._shm.buf
        else:
            # attached: registered again with the resource tracker that spawned processes share with their parent
            # (a set of names), and unlinked by the creator
            self._shm = shared_memory.SharedMemory(name=name)
            buffer = self._shm.buf
        self.name = None if self._shm is None else self._shm.name
        self.frame = np.ndarray((_FRAME_BYTES,), np.uint8, buffer)
        self.header = np.ndarray((_HEADER,), np.int64, buffer)
        self.numbers = np.ndarray((_NUMBERS,), np.float64, buffer, offset=8 * _HEADER)
        self.text = np.ndarray((TEXT_BYTES,), np.uint8, buffer, offset=8 * (_HEADER + _NUMBERS))
        self.doc_header = np.ndarray((_HEADER,), np.int64, buffer, offset=_DOC_AT)
        self.doc = np.ndarray((DOC_BYTES,), np.uint8, buffer, offset=_DOC_AT + 8 * _HEADER)

    @property
    def seq(self) -> int:
        """The frame's sequence: 0 before the first frame, odd while one is written."""
        return int(self.header[_SEQ])

    def close(self) -> None:
        """Let go of the memory (and unlink it, in the process that created it)."""
        if self._shm is None:
            return
        # the numpy views hold the buffer: drop them before closing it
        self.frame = self.header = self.numbers = self.text = self.doc_header = self.doc = None  # type: ignore[assignment]
        with contextlib.suppress(BufferError):  # a reader's view still exists: the mapping goes with the process
            self._shm.close()
        if self._owner:
            self._shm.unlink()
        self._shm = None


class StateWriter:
    """The loop's side: `write` one frame from the status and the loop's state, the document when its key changed."""

    def __init__(self, block: StateBlock) -> None:
        self.block = block
        self._doc_key: tuple[Any, ...] = ()
        self._text_source: Any = None

    def write(
        self,
        status: Status,
        loop: LoopState,
        obstacles: list[dict[str, Any]],
        doc_key: tuple[Any, ...],
        make_doc: Callable[[], dict[str, Any]],
        ghost: GhostStatus | None = None,
    ) -> None:
        """One frame, with the ghost's state if one runs; `obstacles` as `Obstacles.as_dicts()` gives them.
        `doc_key` names the rare document (objects compared by identity): a new key writes `make_doc()` first, so
        that a frame never names a document the block does not hold yet."""
        if len(doc_key) != len(self._doc_key) or any(a is not b for a, b in zip(doc_key, self._doc_key, strict=True)):
            self._write_doc(make_doc())
            self._doc_key = doc_key
        block = self.block
        n = block.numbers
        header = block.header
        # a block outlives its writers (a loop restarted, a spare built ahead, a host replaced): each frame goes on
        # from the block's own sequence, past a frame a killed writer left half written (odd: readers keep the last
        # whole one until this frame is written)
        seq = _even_above(int(header[_SEQ]))
        header[_SEQ] = seq + 1  # odd: a frame is being written
        header[_DOC_VERSION] = block.doc_header[_DOC_VER]
        scalar = _SCALAR_AT
        n[scalar["t"]] = status.t
        n[scalar["k"]] = loop.step
        n[scalar["snapshot_seq"]] = loop.seq
        n[scalar["manipulability"]] = status.manipulability
        n[scalar["mode"]] = status.mode
        n[scalar["d_minimal"]] = status.d_minimal
        n[scalar["d_min_ee"]] = status.d_min_ee
        n[scalar["active_cp"]] = status.active_cp
        n[scalar["target_heading"]] = _or_nan(status.target_heading)
        n[scalar["half_angle"]] = _or_nan(status.half_angle)
        n[scalar["approach_speed"]] = status.approach_speed
        n[scalar["retreat_speed"]] = status.retreat_speed
        n[scalar["speed"]] = loop.speed
        n[scalar["paused"]] = loop.paused
        n[scalar["finished"]] = loop.finished
        n[scalar["teleop_seq"]] = _or_nan(loop.teleop_seq)
        fault = loop.fault
        n[scalar["fault_t"]] = math.nan if fault is None else fault.t
        n[scalar["fault_count"]] = 0 if fault is None else fault.count
        n[scalar["fault_active"]] = fault is not None and fault.active
        n[scalar["busy_since"]] = math.nan if loop.busy is None else loop.busy.since
        stats = loop.loop
        for name in ("rate_hz", "target_hz", "step_us_median", "step_us_p99"):
            n[scalar[f"loop_{name}"]] = getattr(stats, name)
        for name in ("period_error_us_median", "period_error_us_p99", "overruns", "steps"):
            n[scalar[f"loop_{name}"]] = getattr(stats, name)
        for name in _STATUS_ARRAYS:
            self._array(name, getattr(status, name))
        self._ghost(ghost)
        tasks = status.tasks
        self._array("task_value", [r.value for r in tasks])
        self._array("task_error", [r.error for r in tasks])
        # obstacles: positions and radii as numbers, their ids with the text
        self._array("obstacle_position", [o["position"] for o in obstacles])
        self._array("obstacle_radius", [o["radius"] for o in obstacles])
        text_source = (
            status.frozen,
            status.order,
            status.controller,
            status.limits,
            status.manipulability_bounds,
            tuple((r.name, r.kind, r.role, r.enabled, r.active, r.frozen) for r in tasks),
            tuple(o["id"] for o in obstacles),
            None if fault is None else fault.message,
            None if loop.busy is None else loop.busy.command,
            stats.over_period,
            None if ghost is None else (ghost.overrides, ghost.controller, ghost.fault),
        )
        if text_source != self._text_source:  # strings change with an edit or a mode switch, not every step
            text = json.dumps(text_source).encode()
            if len(text) > TEXT_BYTES:
                raise ValueError(f"the state's strings take {len(text)} bytes, over the block's {TEXT_BYTES}")
            self._text_source = text_source
            block.text[: len(text)] = np.frombuffer(text, np.uint8)
            header[_TEXT_LEN] = len(text)
        n[scalar["wall"]] = time.monotonic()
        header[_SEQ] = seq + 2  # even: whole

    def _ghost(self, ghost: GhostStatus | None) -> None:
        """The ghost's numbers (its overrides go with the text); no ghost is a ghost_q of None."""
        n, scalar = self.block.numbers, _SCALAR_AT
        for name in ("d_minimal", "manipulability", "ee_gap", "joint_gap"):
            n[scalar[f"ghost_{name}"]] = math.nan if ghost is None else getattr(ghost, name)
        for name in ("q", "q_pin", "ee_position", "witness", "witness_obstacle"):
            self._array(f"ghost_{name}", None if ghost is None else getattr(ghost, name))

    def _array(self, name: str, value: Any) -> None:
        at = _ARRAY_AT[name]
        n = self.block.numbers
        if value is None:
            n[at] = -1
            return
        flat = np.ravel(np.asarray(value, dtype=float))
        n[at] = flat.size
        n[at + 1 : at + 1 + flat.size] = flat

    def _write_doc(self, doc: dict[str, Any]) -> None:
        data = pickle.dumps(doc, protocol=pickle.HIGHEST_PROTOCOL)
        if len(data) > DOC_BYTES:
            raise ValueError(f"the scenario's document takes {len(data)} bytes, over the block's {DOC_BYTES}")
        h = self.block.doc_header
        seq = _even_above(int(h[_DOC_SEQ]))
        h[_DOC_SEQ] = seq + 1
        self.block.doc[: len(data)] = np.frombuffer(data, np.uint8)
        h[_DOC_LEN] = len(data)
        h[_DOC_VER] += 1
        h[_DOC_SEQ] = seq + 2


def _even_above(seq: int) -> int:
    """The even sequence a new writer starts from: `seq` if whole, past it if a frame was left half written."""
    return seq + 1 if seq & 1 else seq


def _or_nan(x: float | None) -> float:
    return math.nan if x is None else float(x)


def _or_none(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


class StateReader:
    """A reader's side: `snapshot()` is the latest whole frame as a `Snapshot` (None before the first), built again
    only when the frame's sequence moved."""

    def __init__(self, block: StateBlock) -> None:
        self.block = block
        self._doc_version = -1
        self._doc: dict[str, Any] = {}
        self._seq = -1
        self._snapshot: Snapshot | None = None
        self._lock = threading.Lock()
        self._detached = False

    def copy(self) -> tuple[int, np.ndarray] | None:
        """(sequence, a whole copy of the frame), or None: before the first frame, or while none is whole after
        READ_TRIES copies (a writer killed in the middle of one: the caller keeps the last whole frame it has)."""
        header = self.block.header
        for _ in range(READ_TRIES):
            before = int(header[_SEQ])
            if before == 0:
                return None
            if before & 1:
                continue
            frame = self.block.frame.copy()
            if int(header[_SEQ]) == before:
                return before, frame
        return None

    def detach(self) -> None:
        """Read the block a last time and then no more (it is about to be closed): `snapshot` keeps that frame."""
        self.snapshot()
        with self._lock:  # a reader in the middle of a copy finishes it first
            self._detached = True

    def document(self, version: int) -> dict[str, Any] | None:
        """The rare document of `version` (None if the block holds another: the frame was overtaken)."""
        if version == self._doc_version:
            return self._doc
        h = self.block.doc_header
        for _ in range(READ_TRIES):
            before = int(h[_DOC_SEQ])
            if before & 1:
                continue
            held, length = int(h[_DOC_VER]), int(h[_DOC_LEN])
            data = self.block.doc[:length].tobytes()
            if int(h[_DOC_SEQ]) != before:
                continue
            if held != version:
                return None
            self._doc, self._doc_version = pickle.loads(data), version
            return self._doc
        return None

    def snapshot(self) -> Snapshot | None:
        """The latest whole frame's `Snapshot`; thread-safe (one decode per frame, whichever thread reads first).
        A block closed under a reader (its session ended meanwhile) leaves it the last frame it read."""
        try:
            if self._detached or self.block.seq == self._seq:
                return self._snapshot
            with self._lock:
                self._read()
        except TypeError:  # the block's views were dropped by `StateBlock.close` after the check above
            pass
        return self._snapshot

    def _read(self) -> None:
        for _ in range(READ_TRIES):
            if self.block.seq == self._seq:
                return
            copied = self.copy()
            if copied is None:
                return
            seq, frame = copied
            header = frame[: 8 * _HEADER].view(np.int64)
            doc = self.document(int(header[_DOC_VERSION]))
            if doc is None:  # a newer document came with a newer frame: read that one
                continue
            self._snapshot = decode(frame, doc)
            self._seq = seq  # after the snapshot: a reader that sees this sequence sees its snapshot
            return


def decode(frame: np.ndarray, doc: dict[str, Any]) -> Snapshot:
    """A `Snapshot` of one whole frame (a copy) and its document."""
    header = frame[: 8 * _HEADER].view(np.int64)
    n = frame[8 * _HEADER : 8 * (_HEADER + _NUMBERS)].view(np.float64)
    text_at = 8 * (_HEADER + _NUMBERS)
    text = json.loads(frame[text_at : text_at + int(header[_TEXT_LEN])].tobytes())
    frozen, order, controller, limits, bounds, task_text, obstacle_ids, fault_message, busy, over_period, ghost = text

    def scalar(name: str) -> float:
        return float(n[_SCALAR_AT[name]])

    def array(name: str) -> np.ndarray | None:
        at = _ARRAY_AT[name]
        size = int(n[at])
        if size < 0:
            return None
        return n[at + 1 : at + 1 + size].reshape(_ARRAYS[name][1])  # a view of the reader's own copy

    values, errors = array("task_value"), array("task_error")
    assert values is not None and errors is not None
    tasks = [
        TaskReport(name, kind, role, enabled, active, is_frozen, float(values[i]), float(errors[i]))
        for i, (name, kind, role, enabled, active, is_frozen) in enumerate(task_text)
    ]
    status = Status(
        t=scalar("t"),
        q=array("q"),  # type: ignore[arg-type]
        qdot=array("qdot"),  # type: ignore[arg-type]
        q_pin=array("q_pin"),  # type: ignore[arg-type]
        ee_position=array("ee_position"),  # type: ignore[arg-type]
        ee_rotation=array("ee_rotation"),  # type: ignore[arg-type]
        target_position=array("target_position"),  # type: ignore[arg-type]
        target_heading=_or_none(scalar("target_heading")),
        manipulability=scalar("manipulability"),
        manipulability_bounds=tuple(bounds),
        mode=int(scalar("mode")),
        frozen=tuple(frozen),
        order=tuple(order),
        tasks=tasks,
        controller=controller,
        d_minimal=scalar("d_minimal"),
        d_min_ee=scalar("d_min_ee"),
        active_cp=int(scalar("active_cp")),
        pointing_direction=array("pointing_direction"),
        half_angle=_or_none(scalar("half_angle")),
        witness=array("witness"),
        witness_obstacle=array("witness_obstacle"),
        pairs=array("pairs"),
        repulsion=array("repulsion"),
        control_points=array("control_points"),
        approach_speed=scalar("approach_speed"),
        retreat_speed=scalar("retreat_speed"),
        limits=limits,
        path=doc["path"],  # the document's own (this reader's copy), shared by the snapshots of its version
        base_home=array("base_home"),
    )
    positions, radii = array("obstacle_position"), array("obstacle_radius")
    assert positions is not None and radii is not None
    obstacles = tuple(
        {"id": oid, "position": positions[i].tolist(), "radius": float(radii[i])} for i, oid in enumerate(obstacle_ids)
    )
    teleop_seq = _or_none(scalar("teleop_seq"))
    return Snapshot(
        seq=int(scalar("snapshot_seq")),
        scenario=doc["scenario"],
        description=doc["description"],
        dt=doc["dt"],
        duration=doc["duration"],
        urdf_path=doc["urdf_path"],
        root=doc["root"],
        status=status,
        stack=doc["stack"],
        task_kinds=doc["task_kinds"],
        obstacles=obstacles,
        params=doc["params"],
        param_choices=doc["param_choices"],
        controls=doc["controls"],
        target_range=doc["target_range"],
        paused=bool(scalar("paused")),
        finished=bool(scalar("finished")),
        speed=scalar("speed"),
        fault=None
        if fault_message is None
        else Fault(fault_message, scalar("fault_t"), int(scalar("fault_count")), bool(scalar("fault_active"))),
        loop=LoopStats(
            rate_hz=scalar("loop_rate_hz"),
            target_hz=scalar("loop_target_hz"),
            step_us_median=scalar("loop_step_us_median"),
            step_us_p99=scalar("loop_step_us_p99"),
            period_error_us_median=scalar("loop_period_error_us_median"),
            period_error_us_p99=scalar("loop_period_error_us_p99"),
            overruns=int(scalar("loop_overruns")),
            steps=int(scalar("loop_steps")),
            over_period=over_period,
        ),
        teleop_seq=None if teleop_seq is None else int(teleop_seq),
        wall=scalar("wall"),
        robot_source=doc["robot_source"],
        step=int(scalar("k")),
        busy=None if busy is None else Busy(busy, scalar("busy_since")),
        ghost=None if ghost is None else _ghost_of(ghost, scalar, array),
    )


def _ghost_of(text: list[Any], scalar: Callable[[str], float], array: Callable[[str], Any]) -> GhostStatus:
    overrides, controller, fault = text
    return GhostStatus(
        overrides=overrides,
        controller=controller,
        q=array("ghost_q"),
        q_pin=array("ghost_q_pin"),
        ee_position=array("ghost_ee_position"),
        d_minimal=scalar("ghost_d_minimal"),
        manipulability=scalar("ghost_manipulability"),
        ee_gap=scalar("ghost_ee_gap"),
        joint_gap=scalar("ghost_joint_gap"),
        witness=array("ghost_witness"),
        witness_obstacle=array("ghost_witness_obstacle"),
        fault=fault,
    )
