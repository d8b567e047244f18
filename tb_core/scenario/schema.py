"""The typed schema of scenario files (`assets/scenarios/*.json`) and of the task stack a controller runs.

A scenario names a robot, its initial state, its obstacles, an optional schedule of targets and one or more
controllers; a controller is a solver, a level, a stack policy and a stack of task entries, top priority first.
Each entry names its task kind, its parameters, its gains and its role:
- "equality": sigma -> sigma_d with the reference of its level (set-based paper, eq. 7; TPM paper, eqs. 12, 30);
- "set-based": valid anywhere in [lower, upper], frozen at a bound by the mode selection (set-based paper, eq. 8);
- "inequality": in the stack only while violated (the pointing cone, TPM paper, eq. 21).
A load error names the JSON path and the bad value: `controllers.paper.stack.0.gains.kp: ... got 'x'`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping
from typing import Annotated, Any, ClassVar, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    FiniteFloat,
    StrictInt,
    ValidationError,
    model_validator,
)

Role = Literal["equality", "set-based", "inequality"]
SolverName = Literal["tpm", "srmtp", "recursive"]
Level = Literal["velocity", "acceleration"]
Policy = Literal["fixed", "algorithm1"]
Vector3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Gain = Annotated[float, Field(ge=0.0, le=1000.0, allow_inf_nan=False)]
MAX_DISTANCES = 16  # the nearest pairs a controller's avoidance acts on at most (one row or set-based task each)


class Strict(BaseModel):
    """Unknown keys are errors, so a misspelt key never passes silently."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class Gains(Strict):
    """kp and kd at the acceleration level (TPM paper, eq. 12), k at the velocity level (set-based paper, eq. 7) and
    for a frozen set-based task."""

    kp: Gain = 1.0
    kd: Gain = 2.0
    k: Gain = 1.0


class Repulsion(Strict):
    """The TPM paper's repulsion magnitude, eq. 23: r_max / (1 + exp(gamma (2 d / rho - 1)))."""

    r_max: NonNegative
    rho: Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
    gamma: Annotated[float, Field(gt=0.0, allow_inf_nan=False)]


class ControlPointConfig(Strict):
    frame: str
    offset: Vector3 = [0.0, 0.0, 0.0]


class _Entry(Strict):
    """Fields every task entry has. `roles` are the roles its kind supports, the first being the default."""

    roles: ClassVar[tuple[Role, ...]] = ("equality",)
    # the numbers a viewer may change live, as dotted paths inside the entry
    live: ClassVar[tuple[str, ...]] = ("gains.kp", "gains.kd", "gains.k")

    name: Annotated[str, Field(min_length=1, max_length=40, pattern=r"^[A-Za-z0-9_\-]+$")]
    role: Role = "equality"
    enabled: bool = True
    gains: Gains = Gains()
    # set-based role only: while frozen, the bound is held this far inside the set (task units), so that the task
    # unfreezes only when its free rate points inward (a Schmitt trigger on eq. 8 of the set-based paper); 0 = the
    # paper's rule, which may chatter (its Fig. 3b)
    hysteresis: NonNegative = 0.0

    @model_validator(mode="after")
    def _role_of_kind(self) -> _Entry:
        if self.role not in self.roles:
            kind = getattr(self, "kind", "?")
            raise ValueError(f"role {self.role!r} is not one of {kind}'s roles {list(self.roles)}")
        return self


class _Interval(Strict):
    lower: float = -math.inf
    upper: float = math.inf

    @model_validator(mode="after")
    def _ordered(self) -> _Interval:
        if math.isnan(self.lower) or math.isnan(self.upper) or not self.lower < self.upper:
            raise ValueError(f"the valid set needs lower < upper, got [{self.lower}, {self.upper}]")
        return self


class Reach(Strict):
    """The shell r_min <= |p - center| <= r_max (m, world frame) a frame can reach."""

    center: Vector3 = [0.0, 0.0, 0.0]
    r_min: NonNegative = 0.0
    r_max: Annotated[float, Field(gt=0.0, allow_inf_nan=False)]

    @model_validator(mode="after")
    def _ordered(self) -> Reach:
        if not self.r_min < self.r_max:
            raise ValueError(f"reach needs r_min < r_max, got [{self.r_min}, {self.r_max}]")
        return self


class PositionEntry(_Entry):
    """A frame's position on some world axes."""

    kind: Literal["position"] = "position"
    frame: str
    target: list[FiniteFloat] = Field(min_length=1, max_length=3)
    axes: list[Annotated[int, Field(ge=0, le=2)]] = [0, 1, 2]
    # a target outside the reach is followed to the nearest point of it (all three axes only)
    reach: Reach | None = None

    @model_validator(mode="after")
    def _target_matches_axes(self) -> PositionEntry:
        if len(self.target) != len(self.axes):
            raise ValueError(f"target has {len(self.target)} numbers for {len(self.axes)} axes")
        return self


class PlanarPoseEntry(_Entry):
    """A frame's planar position and heading as one level (x, y, heading)."""

    kind: Literal["planar_pose"] = "planar_pose"
    frame: str
    target: Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]


class BasePositionEntry(_Entry):
    """The floating base's planar position."""

    kind: Literal["base_position"] = "base_position"
    live: ClassVar[tuple[str, ...]] = (*_Entry.live, "target.0", "target.1")
    target: Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)]


class OrientationEntry(_Entry):
    """A frame's orientation, as a quaternion (w, x, y, z) in the world."""

    kind: Literal["orientation"] = "orientation"
    frame: str
    target: Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)] = [1.0, 0.0, 0.0, 0.0]


class PoseEntry(_Entry):
    """A frame's position and orientation (a quaternion w, x, y, z) as one level of six rows."""

    kind: Literal["pose"] = "pose"
    frame: str
    position: Vector3
    orientation: Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)] = [1.0, 0.0, 0.0, 0.0]


class PostureEntry(_Entry):
    """The joints' configuration (a floating root's excepted), toward `target` (one number per joint)."""

    kind: Literal["posture"] = "posture"
    target: list[FiniteFloat] = Field(min_length=1)


class PointingEntry(_Entry):
    """z_d . z_e of a frame's axis (TPM paper, eqs. 16-21): on the cone (equality), inside it (inequality), or
    cos(alpha) in [cos(half_angle), 1] as a set-based task."""

    kind: Literal["pointing"] = "pointing"
    roles: ClassVar[tuple[Role, ...]] = ("inequality", "equality", "set-based")
    live: ClassVar[tuple[str, ...]] = (*_Entry.live, "half_angle_deg")
    role: Role = "inequality"
    frame: str
    direction: Vector3
    half_angle_deg: Annotated[float, Field(ge=0.0, le=180.0, allow_inf_nan=False)]
    axis_local: Vector3 = [0.0, 0.0, 1.0]


class ManipulabilityEntry(_Entry, _Interval):
    """A manipulability measure of a frame relative to the base (set-based paper, eqs. 11-13), as a set-based task."""

    kind: Literal["manipulability"] = "manipulability"
    roles: ClassVar[tuple[Role, ...]] = ("set-based",)
    live: ClassVar[tuple[str, ...]] = ("gains.k", "lower")
    role: Role = "set-based"
    frame: str
    measure: Literal["w2", "w", "condition", "smin"] = "w"
    rows: list[Annotated[int, Field(ge=0, le=5)]] = [0, 1, 2]


class JointLimitsEntry(_Entry):
    """Every one-dof joint within its URDF limits (shrunk by margin), one set-based task per joint."""

    kind: Literal["joint_limits"] = "joint_limits"
    roles: ClassVar[tuple[Role, ...]] = ("set-based",)
    live: ClassVar[tuple[str, ...]] = ("gains.k", "margin")
    role: Role = "set-based"
    margin: NonNegative = 0.05


class AvoidanceEntry(_Entry):
    """Collision avoidance of the critical body point (TPM paper, section III-B).

    As an equality, the repulsion of eq. 23 along the critical point's direction: 1 row (eq. 29, "relaxed") or 3
    rows (eq. 28, "3d"), in the stack when the critical distance is below eps2, ordered by Algorithm 1 with eps1; the
    EE repulsion (eq. 30) adds to the `ee_task`'s reference below eps_ee. As a set-based task, the critical distance
    in [eps1, inf). Control points are the witness points on the links' collision capsules (python-fcl), or fixed
    points; the direction is that of the nearest obstacle, or the mean of eqs. 25-26.
    """

    kind: Literal["avoidance"] = "avoidance"
    roles: ClassVar[tuple[Role, ...]] = ("equality", "set-based")
    live: ClassVar[tuple[str, ...]] = ("gains.k", "eps1", "eps2", "eps_ee")
    form: Literal["relaxed", "3d"] = "relaxed"
    control_points: Literal["witness"] | list[ControlPointConfig] = "witness"
    direction_rule: Literal["nearest", "mean"] = "nearest"
    body_repulsion: Repulsion
    ee_repulsion: Repulsion | None = None
    ee_task: str = "position"
    eps1: NonNegative = 0.05
    eps2: NonNegative = 0.15
    eps_ee: NonNegative = 0.1
    # the EE distance Algorithm 1 compares with while no obstacle is within eps_ee (default eps_ee + 0.01)
    d_ee_absent: NonNegative | None = None

    @model_validator(mode="after")
    def _eps_ordered(self) -> AvoidanceEntry:
        if self.eps1 >= self.eps2:
            raise ValueError(f"eps1 ({self.eps1}) must be below eps2 ({self.eps2})")
        if self.role == "set-based" and self.form != "relaxed":
            # the set-based task is the distance, whose gradient is the relaxed row n^T J_c
            raise ValueError(f"a set-based avoidance is the critical distance: form 'relaxed', not {self.form!r}")
        return self


TaskEntry = Annotated[
    PositionEntry
    | PlanarPoseEntry
    | BasePositionEntry
    | OrientationEntry
    | PoseEntry
    | PostureEntry
    | PointingEntry
    | ManipulabilityEntry
    | JointLimitsEntry
    | AvoidanceEntry,
    Field(discriminator="kind"),
]
TASK_KINDS = (
    "position",
    "planar_pose",
    "base_position",
    "orientation",
    "pose",
    "posture",
    "pointing",
    "manipulability",
    "joint_limits",
    "avoidance",
)


class Saturation(Strict):
    """The last stage of a step: the command clipped joint by joint so that the robot stays within its position,
    velocity and acceleration limits and can always brake before a position limit (tb_core/controller/saturation.py).
    None in a ControllerConfig: no stage (the papers' scenarios)."""

    # per velocity coordinate (rad/s or m/s); None: the URDF's <limit velocity> of each joint (a floating base has
    # none there, so a planar robot lists all nv)
    velocity: list[Annotated[float, Field(gt=0.0, allow_inf_nan=False)]] | None = None
    # rad/s^2 (m/s^2), one for every coordinate or one per velocity coordinate
    acceleration: list[Annotated[float, Field(gt=0.0, allow_inf_nan=False)]] = Field(min_length=1)
    # the URDF's position limits shrunk by this (rad or m)
    position_margin: NonNegative = 0.02


class TPMConfig(Strict):
    """The TPM's damped pivot inverse (TPM paper, eq. 9): damping up to lambda_max below singular value eps."""

    eps: NonNegative = 0.1
    lambda_max: NonNegative = 0.05


class ControllerConfig(Strict):
    """A solver, a level, a stack policy and the stack, top priority first."""

    solver: SolverName = "tpm"
    level: Level = "acceleration"
    policy: Policy = "fixed"
    # Jdot v from pinocchio ("analytic"), or backward differences of the Jacobians between steps, as the TPM
    # paper's authors' simulation takes them
    jdot: Literal["analytic", "backward"] = "analytic"
    # qddot_0 = -null_space_damping qdot in the null space of the stack (TPM paper, eqs. 14-15)
    null_space_damping: NonNegative = 0.0
    tpm: TPMConfig = TPMConfig()
    # first-order filter of the command against mode chattering (set-based paper, section V-B), 0 = off
    smoothing: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.0
    saturation: Saturation | None = None
    # how many of the nearest pairs the avoidance acts on, each its own row (TPM) or set-based task; 1 is the TPM
    # paper's single critical distance (eq. 22), the papers' scenarios' default
    distances: Annotated[StrictInt, Field(ge=1, le=MAX_DISTANCES)] = 1
    stack: list[TaskEntry]

    @model_validator(mode="after")
    def _consistent(self) -> ControllerConfig:
        check_stack(self.stack, self.level)
        check_distances(self.stack, self.distances)
        return self


def check_distances(stack: list[Any], distances: int) -> None:
    """More than one distance needs witness points (each pair its own point) and the relaxed form (one row each)."""
    if distances == 1:
        return
    for e in stack:
        if e.kind != "avoidance":
            continue
        if e.control_points != "witness":
            raise ValueError(f"distances {distances} needs witness control points; {e.name!r} has fixed points")
        if e.form != "relaxed":
            raise ValueError(f"distances {distances} needs the relaxed avoidance (one row a pair); {e.name!r} is 3d")


def check_stack(stack: list[Any], level: str) -> None:
    """The rules a stack obeys beyond each entry's own: names unique, a task left, set-based at the velocity level."""
    if not stack:
        raise ValueError("the stack has no task")
    names = [e.name for e in stack]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ValueError(f"task name {dupes[0]!r} appears more than once in the stack")
    if level == "acceleration":
        velocity_only = [e.name for e in stack if e.role == "set-based" or e.kind == "manipulability"]
        if velocity_only:
            raise ValueError(f"task {velocity_only[0]!r} is set-based: the set-based tasks run at the velocity level")
    avoid = [e for e in stack if e.kind == "avoidance"]
    if len(avoid) > 1:
        raise ValueError(f"one avoidance task per stack, got {[e.name for e in avoid]}")
    limits = [e.name for e in stack if e.kind == "joint_limits"]
    if len(limits) > 1:  # (their joints' tasks would share names, joint1_limits, ...)
        raise ValueError(f"one joint-limits task per stack, got {limits}")


class EllipseSchedule(Strict):
    """p_d(t) = center + cos(omega t) cos + sin(omega t) sin, fed with its rate and acceleration to `task`."""

    kind: Literal["ellipse"] = "ellipse"
    task: str = "position"
    center: Vector3
    cos: Vector3
    sin: Vector3
    omega: FiniteFloat


class SetpointSchedule(Strict):
    """Targets (t, x, y, heading) of `task`, each from step round(t / dt) on."""

    kind: Literal["setpoints"] = "setpoints"
    task: str = "ee"
    setpoints: list[Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)]] = Field(min_length=1)


Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]


class ApproachMotion(Strict):
    """A sphere driven in a straight line onto a point of the robot, as a page drag drives it: it starts `distance`
    from the point along `direction` (world frame, any length but 0), and every `move_period` (s of simulated time,
    a whole number of steps) it is moved to where it is at the end of that period at `speed` (m/s), the first move
    at t = 0; it ends on the point and is held there (no further move). The point is the mean of the `onto` points
    (a frame's origin plus an offset in that frame) by forward kinematics at the initial posture."""

    kind: Literal["approach"] = "approach"
    onto: list[ControlPointConfig] = Field(min_length=1)
    direction: Vector3
    distance: Positive
    speed: Positive
    move_period: Positive = 0.01

    @model_validator(mode="after")
    def _direction(self) -> ApproachMotion:
        if not any(self.direction):
            raise ValueError(f"an approach direction must be a non-zero vector, got {self.direction}")
        return self


class WaypointsMotion(Strict):
    """A sphere driven along a polyline, as a page drag drives it: waypoints (t, x, y, z) with t increasing, at the
    first one's position until its t, linear in between; every `move_period` (from t = 0) it is moved to where the
    polyline is at the end of that period; held at the last waypoint from then on."""

    kind: Literal["waypoints"] = "waypoints"
    waypoints: list[Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)]] = Field(min_length=1)
    move_period: Positive = 0.01

    @model_validator(mode="after")
    def _increasing(self) -> WaypointsMotion:
        times = [w[0] for w in self.waypoints]
        if times[0] < 0.0 or any(b <= a for a, b in itertools.pairwise(times)):
            raise ValueError(f"waypoint times must be increasing from 0 on, got {times}")
        return self


class ObstacleConfig(Strict):
    """A sphere (radius 0: the TPM paper's point obstacle), still at `position`, or moved by `motion` (which gives
    its start: no position then)."""

    position: Vector3 | None = None
    radius: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 0.0
    motion: ApproachMotion | WaypointsMotion | None = Field(None, discriminator="kind")

    @model_validator(mode="after")
    def _placed(self) -> ObstacleConfig:
        if (self.position is None) == (self.motion is None):
            raise ValueError("an obstacle has a position or a motion (which gives its start), one of them")
        return self


class Controls(Strict):
    """What a viewer may change in this scenario (declared here, never guessed from its name)."""

    target: bool = False
    obstacles: bool = False
    tasks: bool = False
    params: bool = False


class ManipulabilityMonitor(Strict):
    """A manipulability measure recorded and shown every step, whatever the stack holds."""

    frame: str
    measure: Literal["w2", "w", "condition", "smin"] = "w"
    rows: list[Annotated[int, Field(ge=0, le=5)]] = [0, 1, 2]


PAPER_ROBOTS = ("lwr", "usm")


class UrdfRobot(Strict):
    """An arm from any URDF (`tb_core.robot.urdf`): its file, end-effector frame (default: the last link) and the
    folders `package://` mesh paths resolve in; optionally an SRDF posture to start near and joints held still."""

    urdf: str
    ee: str | None = None
    package_dir: list[str] = []
    srdf: str | None = None
    posture: str | None = None
    lock: list[str] = []


def _robot_name(name: str) -> str:
    from tb_core.robot.catalog import ARMS

    if name not in PAPER_ROBOTS and name not in ARMS:
        raise ValueError(f"unknown robot {name!r}; robots are {[*PAPER_ROBOTS, *ARMS]}, or a table {{urdf, ee, ...}}")
    return name


class ScenarioConfig(Strict):
    name: str
    description: str
    # the kind of file the config was built from: None, a full scenario; "arm-teleop", `tb_core.scenario.arm_teleop`'s
    kind: Literal["arm-teleop"] | None = None
    # a papers' robot, a catalogue arm (`tb-demo robots`), or any URDF
    robot: Annotated[str, AfterValidator(_robot_name)] | UrdfRobot
    dt: Annotated[float, Field(ge=1e-6, le=1.0)]
    duration: NonNegative
    # a live scenario runs for a day on the server; headless it runs this long unless told otherwise
    run_duration: NonNegative | None = None
    # the robot's initial configuration: joint angles, or (x_b, y_b, psi_b, q...) of a planar floating base
    initial: list[FiniteFloat]
    initial_velocity: list[FiniteFloat] | None = None
    obstacles: list[ObstacleConfig] = []
    schedule: EllipseSchedule | SetpointSchedule | None = Field(None, discriminator="kind")
    controllers: dict[str, ControllerConfig] = Field(min_length=1)
    controller: str | None = None
    controls: Controls = Controls()
    manipulability: ManipulabilityMonitor | None = None
    # |target| beyond this (m, from the base frame's origin) is a typo rather than a destination
    target_range: Annotated[float, Field(gt=0.0)] = 1.5
    # the run starts with the position target on the EE and the pointing direction along its axis (a viewer's
    # target dropped onto the EE at the initial posture): the arm has nothing to do but what the obstacles make it
    target_at_ee: bool = False
    # the trace's `d_ruler` column: every obstacle's signed distance to every collision shape, the base's included
    # (`tb_core.scenario.ruler`; arms only)
    ruler: bool = False

    @model_validator(mode="after")
    def _controller_known(self) -> ScenarioConfig:
        if self.controller is None:
            self.controller = next(iter(self.controllers))
        elif self.controller not in self.controllers:
            raise ValueError(f"controller {self.controller!r} is not one of {list(self.controllers)}")
        return self


QUOTED_CHARS = 40  # characters of a string that an error message quotes: its size does not grow with the input


def quoted(value: Any) -> str:
    """`value` as an error message quotes it: repr, a string cut to its first QUOTED_CHARS characters."""
    if isinstance(value, str) and len(value) > QUOTED_CHARS:
        value = value[:QUOTED_CHARS] + "..."
    return repr(value)


def describe_errors(errors: ValidationError | Iterable[Mapping[str, Any]], data: Any = None, at: str = "") -> str:
    """One part per error (of a ValidationError, or its `errors()` as a request's validation gives them), joined by
    "; ": the JSON path (below `at`, the path of `data` in its document), the message and the value found there."""
    lines = []
    for err in errors.errors() if isinstance(errors, ValidationError) else errors:
        loc, node, tag_skipped = [at] if at else [], data, False
        for part in err["loc"]:
            # pydantic puts a discriminated union's tag first in a union's path (stack.0.position.gains): no JSON key
            if isinstance(node, Mapping) and node.get("kind") == part and not tag_skipped:
                tag_skipped = True
                continue
            tag_skipped = False
            loc.append(str(part))
            try:
                node = node[part]  # type: ignore[index]
            except (KeyError, IndexError, TypeError):
                node = None
        msg = err["msg"].removeprefix("Value error, ")
        got = err.get("input")
        tail = "" if err["type"] == "missing" or isinstance(got, Mapping | list) else f", got {quoted(got)}"
        lines.append(f"{'.'.join(loc)}: {msg}{tail}" if loc else f"{msg}{tail}")
    return "; ".join(lines)


def parse(model: type[BaseModel], data: Any, what: str = "") -> Any:
    """`model` validated from data, or a ValueError naming each bad path and value."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ValueError(f"{what}{': ' if what else ''}{describe_errors(exc, data)}") from None
