"""The task kinds, one registry row each: what the rest of the library knows of a kind is declared in its row.

A row (`TaskKind`) names the kind's schema entry (`schema.*Entry`, what a scenario file writes), its live task
builder (a task of `tb_core.tasks` wrapped as a `StackTask`), its code for the kernel, its row of the compiled
step's plan, its feed (what the kernel reads of it every step), the entry a viewer's "add task" starts from (live
edits), and the robots it applies to. The kernel's evaluate stage (`controller.kernel.evaluate`) has a branch per
kernel code. `tests/core/test_task_kinds.py` checks that every row has each part and every schema kind a row.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import pinocchio as pin

from tb_core.controller.layout import (
    F_AXIS,
    F_REACH,
    F_REACH_MAX,
    F_REACH_MIN,
    I_FIRST_JOINT,
    I_FRAME,
    I_MEASURE,
    I_REACH,
    I_ROWS,
    IN_DESIRED,
    K_AVOIDANCE,
    K_JOINT_LIMITS,
    K_MANIPULABILITY,
    K_ORIENTATION,
    K_PLANAR_POSE,
    K_POINTING,
    K_POSE,
    K_POSITION,
    K_POSTURE,
)
from tb_core.controller.stack_tasks import (
    AvoidanceStackTask,
    PointingStackTask,
    SetBasedStackTask,
    StackTask,
    manipulability_key,
)
from tb_core.robot.model import RobotModel
from tb_core.scenario import schema as cfg
from tb_core.tasks import (
    BasePositionTask,
    FrameOrientationTask,
    FramePoseTask,
    FramePositionTask,
    ManipulabilityTask,
    PlanarPoseTask,
    PointingTask,
    PostureTask,
    SetBasedTask,
    Task,
    joint_limit_tasks,
)
from tb_core.tasks.manipulability import MEASURES

Plan = Callable[[StackTask, np.ndarray, np.ndarray], list[int]]
Desired = Callable[[np.ndarray, Any, int], None]


@dataclass(frozen=True)
class Here:
    """Where the robot is when a viewer adds a task: the model (kinematics updated), its EE frame's placement and
    name, and the controller's level."""

    robot: RobotModel
    ee: Any  # the EE frame's placement (position, rotation)
    frame: str
    level: str


@dataclass(frozen=True)
class TaskKind:
    """One task kind, everything about it the library needs (see the module)."""

    entry: type[cfg.BaseModel]  # its schema entry; its `kind` literal is the row's key
    build: Callable[[Any, RobotModel, str], StackTask]  # (entry, robot, EE frame) -> its live task
    code: int  # the kernel's number for it (`layout.K_*`): its branch in the evaluate stage
    # fills its plan row (the Jacobian rows it takes, its frame, ...) and gives the rows it takes of its frame's
    # 6 x nv Jacobian (none for a kind that reads no frame rows); `I_ROWS` is the number of rows it evaluates
    plan: Plan
    # what the kernel reads of it every step: the task attributes its desired value comes from, and how that value is
    # laid out in its row of the inputs (None: nothing to read)
    sources: tuple[str, ...]
    desired: Desired | None
    new_entry: Callable[[Here], dict[str, Any]]  # an entry holding the robot where it is (a viewer's "add task")
    robots: tuple[str, ...]  # "arm" (a fixed or floating 3-D base), "planar" (the planar mobile base)

    @property
    def name(self) -> str:
        return self.entry.model_fields["kind"].default  # type: ignore[no-any-return]


_T = TypeVar("_T", bound=Task)


def _task(t: StackTask, kind: type[_T]) -> _T:
    """The live task's library task, as its kind builds it."""
    task = t.task
    assert isinstance(task, kind), f"{t.name}: a {type(task).__name__}, not a {kind.__name__}"
    return task


def _rotation(wxyz: list[float]) -> np.ndarray:
    w, x, y, z = wxyz
    return pin.Quaternion(w, x, y, z).normalized().matrix()


def _quaternion(rotation: np.ndarray) -> list[float]:
    q = pin.Quaternion(rotation)
    return [q.w, q.x, q.y, q.z]


def _vector(row: np.ndarray, task: Any, direction: int) -> None:
    row[IN_DESIRED : IN_DESIRED + len(task.desired)] = task.desired


_GAINS = {"kp": 40.0, "kd": 20.0, "k": 5.0}
ARM, PLANAR, BOTH = ("arm",), ("planar",), ("arm", "planar")


# ---------------------------------------------------------------------------------------------- position
def _build_position(entry: cfg.PositionEntry, robot: RobotModel, ee_frame: str) -> StackTask:
    r = entry.reach
    reach = None if r is None else (r.center, r.r_min, r.r_max)
    return StackTask(
        entry, FramePositionTask(entry.name, robot, entry.frame, entry.target, axes=entry.axes, reach=reach)
    )


def _plan_position(t: StackTask, ints: np.ndarray, floats: np.ndarray) -> list[int]:
    task = _task(t, FramePositionTask)
    ints[I_FRAME], ints[I_ROWS] = task.frame_id, len(task.axes)
    if task.reach is not None:
        ints[I_REACH] = 1
        floats[F_REACH : F_REACH + 3], floats[F_REACH_MIN], floats[F_REACH_MAX] = task.reach
    return task.axes.tolist()


def _new_position(here: Here) -> dict[str, Any]:
    return {"kind": "position", "frame": here.frame, "target": here.ee.position.tolist(), "gains": _GAINS}


POSITION = TaskKind(
    entry=cfg.PositionEntry,
    build=_build_position,
    code=K_POSITION,
    plan=_plan_position,
    sources=("desired",),
    desired=_vector,
    new_entry=_new_position,
    robots=ARM,
)


# ---------------------------------------------------------------------------------------------- planar pose
def _build_planar_pose(entry: cfg.PlanarPoseEntry, robot: RobotModel, ee_frame: str) -> StackTask:
    return StackTask(entry, PlanarPoseTask(entry.name, robot, entry.frame, entry.target))


def _plan_planar_pose(t: StackTask, ints: np.ndarray, floats: np.ndarray) -> list[int]:
    ints[I_FRAME], ints[I_ROWS] = _task(t, PlanarPoseTask).frame_id, 3  # (x, y, heading)
    return []


def _desired_planar_pose(row: np.ndarray, task: Any, direction: int) -> None:
    row[IN_DESIRED : IN_DESIRED + 2] = task.position.desired
    row[IN_DESIRED + 2] = task.heading.desired[0]


def _new_planar_pose(here: Here) -> dict[str, Any]:
    heading = math.atan2(here.ee.rotation[1, 0], here.ee.rotation[0, 0])
    target = [*here.ee.position[:2].tolist(), heading]
    return {"kind": "planar_pose", "frame": here.frame, "target": target, "gains": _GAINS}


PLANAR_POSE = TaskKind(
    entry=cfg.PlanarPoseEntry,
    build=_build_planar_pose,
    code=K_PLANAR_POSE,
    plan=_plan_planar_pose,
    sources=("position.desired", "heading.desired"),
    desired=_desired_planar_pose,
    new_entry=_new_planar_pose,
    robots=PLANAR,
)


# ---------------------------------------------------------------------------------------------- base position
def _build_base_position(entry: cfg.BasePositionEntry, robot: RobotModel, ee_frame: str) -> StackTask:
    return StackTask(entry, BasePositionTask(entry.name, robot, entry.target, axes=(0, 1)))


def _new_base_position(here: Here) -> dict[str, Any]:
    return {"kind": "base_position", "target": here.robot.data.oMi[1].translation[:2].tolist(), "gains": {"k": 1.0}}


BASE_POSITION = TaskKind(
    entry=cfg.BasePositionEntry,
    build=_build_base_position,
    code=K_POSITION,
    plan=_plan_position,
    sources=("desired",),
    desired=_vector,
    new_entry=_new_base_position,
    robots=PLANAR,
)


# ---------------------------------------------------------------------------------------------- orientation
def _build_orientation(entry: cfg.OrientationEntry, robot: RobotModel, ee_frame: str) -> StackTask:
    return StackTask(entry, FrameOrientationTask(entry.name, robot, entry.frame, _rotation(entry.target)))


def _plan_orientation(t: StackTask, ints: np.ndarray, floats: np.ndarray) -> list[int]:
    ints[I_FRAME], ints[I_ROWS] = _task(t, FrameOrientationTask).frame_id, 3
    return []


def _desired_orientation(row: np.ndarray, task: Any, direction: int) -> None:
    row[IN_DESIRED : IN_DESIRED + 9] = task.desired.reshape(9)


def _new_orientation(here: Here) -> dict[str, Any]:
    return {"kind": "orientation", "frame": here.frame, "target": _quaternion(here.ee.rotation), "gains": _GAINS}


ORIENTATION = TaskKind(
    entry=cfg.OrientationEntry,
    build=_build_orientation,
    code=K_ORIENTATION,
    plan=_plan_orientation,
    sources=("desired",),
    desired=_desired_orientation,
    new_entry=_new_orientation,
    robots=ARM,
)


# ---------------------------------------------------------------------------------------------- pose
def _build_pose(entry: cfg.PoseEntry, robot: RobotModel, ee_frame: str) -> StackTask:
    return StackTask(entry, FramePoseTask(entry.name, robot, entry.frame, entry.position, _rotation(entry.orientation)))


def _plan_pose(t: StackTask, ints: np.ndarray, floats: np.ndarray) -> list[int]:
    ints[I_FRAME], ints[I_ROWS] = _task(t, FramePoseTask).frame_id, 6
    return []


def _desired_pose(row: np.ndarray, task: Any, direction: int) -> None:
    row[IN_DESIRED : IN_DESIRED + 3] = task.position
    row[IN_DESIRED + 3 : IN_DESIRED + 12] = task.rotation.reshape(9)


def _new_pose(here: Here) -> dict[str, Any]:
    position, orientation = here.ee.position.tolist(), _quaternion(here.ee.rotation)
    return {"kind": "pose", "frame": here.frame, "position": position, "orientation": orientation, "gains": _GAINS}


POSE = TaskKind(
    entry=cfg.PoseEntry,
    build=_build_pose,
    code=K_POSE,
    plan=_plan_pose,
    sources=("position", "rotation"),
    desired=_desired_pose,
    new_entry=_new_pose,
    robots=ARM,
)


# ---------------------------------------------------------------------------------------------- posture
def _build_posture(entry: cfg.PostureEntry, robot: RobotModel, ee_frame: str) -> StackTask:
    task = PostureTask(entry.name, robot, entry.target)
    if not task.one_dof:
        raise ValueError(
            f"{entry.name}: a posture needs one-dof joints; {robot.name} has a continuous or spherical joint"
        )
    return StackTask(entry, task)


def _plan_posture(t: StackTask, ints: np.ndarray, floats: np.ndarray) -> list[int]:
    # the joints after a floating root: I_FRAME is where they start in q, I_FIRST_JOINT in v
    task = _task(t, PostureTask)
    ints[I_FRAME], ints[I_FIRST_JOINT], ints[I_ROWS] = task.q_offset, task.n_base, task.dim
    return []


def _new_posture(here: Here) -> dict[str, Any]:
    # the joints where they are, gently (below the other tasks, it takes what they leave)
    robot = here.robot
    return {"kind": "posture", "target": robot.q[robot.n_base_q :].tolist(), "gains": {"kp": 1.0, "kd": 2.0, "k": 1.0}}


POSTURE = TaskKind(
    entry=cfg.PostureEntry,
    build=_build_posture,
    code=K_POSTURE,
    plan=_plan_posture,
    sources=("desired",),
    desired=_vector,
    new_entry=_new_posture,
    robots=ARM,
)


# ---------------------------------------------------------------------------------------------- pointing
def _build_pointing(entry: cfg.PointingEntry, robot: RobotModel, ee_frame: str) -> StackTask:
    mode = "equality" if entry.role == "equality" else "inequality"
    task = PointingTask(
        entry.name,
        robot,
        entry.frame,
        entry.direction,
        math.radians(entry.half_angle_deg),
        axis_local=entry.axis_local,
        mode=mode,
    )
    return PointingStackTask(entry, task)


def _plan_pointing(t: StackTask, ints: np.ndarray, floats: np.ndarray) -> list[int]:
    task = _task(t, PointingTask)
    ints[I_FRAME], ints[I_ROWS] = task.frame_id, 1
    floats[F_AXIS : F_AXIS + 3] = task.axis_local
    return []


def _desired_pointing(row: np.ndarray, task: Any, direction: int) -> None:
    row[IN_DESIRED] = task.desired[0]
    row[direction : direction + 3] = task.direction


def _new_pointing(here: Here) -> dict[str, Any]:
    return {
        "kind": "pointing",
        "frame": here.frame,
        "direction": here.ee.rotation[:, 2].tolist(),
        "half_angle_deg": 20.0,
        "gains": {"kp": 5.0, "kd": 2.0, "k": 5.0},
    }


POINTING = TaskKind(
    entry=cfg.PointingEntry,
    build=_build_pointing,
    code=K_POINTING,
    plan=_plan_pointing,
    sources=("desired", "direction"),
    desired=_desired_pointing,
    new_entry=_new_pointing,
    robots=ARM,
)


# ---------------------------------------------------------------------------------------------- manipulability
def _build_manipulability(entry: cfg.ManipulabilityEntry, robot: RobotModel, ee_frame: str) -> StackTask:
    task = ManipulabilityTask(entry.name, robot, entry.frame, rows=entry.rows, measure=entry.measure)
    live = SetBasedStackTask(entry, task, [SetBasedTask(task, entry.lower, entry.upper, gain=entry.gains.k)])
    live.key = manipulability_key(entry.frame, entry.rows, entry.measure)
    return live


def _plan_manipulability(t: StackTask, ints: np.ndarray, floats: np.ndarray) -> list[int]:
    task = _task(t, ManipulabilityTask)
    ints[I_FRAME], ints[I_ROWS], ints[I_MEASURE] = task.frame_id, 1, MEASURES[task.measure]
    ints[I_FIRST_JOINT] = task.joints.start
    return task.rows.tolist()


def _new_manipulability(here: Here) -> dict[str, Any]:
    # the planar robot's measure is the set-based paper's (eq. 13, rows vx, vy, wz)
    planar = here.robot.root == "planar"
    return {
        "kind": "manipulability",
        "frame": here.frame,
        "measure": "w2" if planar else "w",
        "rows": [0, 1, 5] if planar else [0, 1, 2],
        "lower": 0.4 if planar else 0.01,
    }


MANIPULABILITY = TaskKind(
    entry=cfg.ManipulabilityEntry,
    build=_build_manipulability,
    code=K_MANIPULABILITY,
    plan=_plan_manipulability,
    sources=(),
    desired=None,
    new_entry=_new_manipulability,
    robots=BOTH,
)


# ---------------------------------------------------------------------------------------------- joint limits
def _build_joint_limits(entry: cfg.JointLimitsEntry, robot: RobotModel, ee_frame: str) -> StackTask:
    limits = joint_limit_tasks(robot, margin=entry.margin, gain=entry.gains.k)
    if not limits:
        raise ValueError(f"{entry.name}: the robot has no joint with finite limits")
    return SetBasedStackTask(entry, None, limits)


def _plan_joint_limits(t: StackTask, ints: np.ndarray, floats: np.ndarray) -> list[int]:
    ints[I_ROWS] = len(t.set_based_tasks())  # a row per joint with limits
    return []


def _new_joint_limits(here: Here) -> dict[str, Any]:
    return {"kind": "joint_limits"}


JOINT_LIMITS = TaskKind(
    entry=cfg.JointLimitsEntry,
    build=_build_joint_limits,
    code=K_JOINT_LIMITS,
    plan=_plan_joint_limits,
    sources=(),
    desired=None,
    new_entry=_new_joint_limits,
    robots=BOTH,
)


# ---------------------------------------------------------------------------------------------- avoidance
def _build_avoidance(entry: cfg.AvoidanceEntry, robot: RobotModel, ee_frame: str) -> StackTask:
    return AvoidanceStackTask(entry, robot, ee_frame)


def _plan_avoidance(t: StackTask, ints: np.ndarray, floats: np.ndarray) -> list[int]:
    assert isinstance(t, AvoidanceStackTask)
    # a relaxed row per pair acted on (TPM paper, eq. 29), or the full repulsion's three (eq. 28)
    ints[I_ROWS] = t.count if t.entry.form == "relaxed" else 3
    return []


def _new_avoidance(here: Here) -> dict[str, Any]:
    return {
        "kind": "avoidance",
        "role": "set-based" if here.level == "velocity" else "equality",
        "body_repulsion": {"r_max": 1.0, "rho": 0.1, "gamma": 2.0},
    }


AVOIDANCE = TaskKind(
    entry=cfg.AvoidanceEntry,
    build=_build_avoidance,
    code=K_AVOIDANCE,
    plan=_plan_avoidance,
    sources=(),
    desired=None,
    new_entry=_new_avoidance,
    robots=ARM,
)


# the registry: a kind is known by its row here
KINDS: dict[str, TaskKind] = {
    row.name: row
    for row in (
        POSITION,
        PLANAR_POSE,
        BASE_POSITION,
        ORIENTATION,
        POSE,
        POSTURE,
        POINTING,
        MANIPULABILITY,
        JOINT_LIMITS,
        AVOIDANCE,
    )
}


def kind_of(name: str) -> TaskKind:
    """The row of kind `name`; an unknown kind is a ValueError naming the known ones."""
    row = KINDS.get(name)
    if row is None:
        raise ValueError(f"unknown task kind {name!r}; kinds are {list(KINDS)}")
    return row


def build(entry: Any, robot: RobotModel, ee_frame: str) -> StackTask:
    """The live task of an entry; a frame the robot does not have is a ValueError naming it."""
    try:
        return kind_of(entry.kind).build(entry, robot, ee_frame)
    except KeyError as exc:
        raise ValueError(f"task {entry.name!r}: {exc.args[0]}") from None
