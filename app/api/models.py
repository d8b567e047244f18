"""The API's request and response models: each bound of a request is declared here (a 422 names the field past
it), and the response models of the library's and the loop's dataclasses are generated from them (`_model_of`)."""

from __future__ import annotations

import dataclasses
import sys
import typing
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AllowInfNan,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    FiniteFloat,
    StrictBool,
    StrictStr,
    create_model,
)
from pydantic import Strict as StrictType

from app.access import MAX_BODY
from app.commands import SCENE_SCALE
from app.loop.liveness import LoopHealth
from app.loop.loop import SPEED_RANGE
from app.state_block import Fault, LoopStats
from tb_core.collision.obstacles import MAX_OBSTACLES, MAX_RADIUS
from tb_core.inspect.levels import LevelReport
from tb_core.scenario import files as scenarios
from tb_core.scenario.ghost import MAX_OVERRIDES, GhostStatus
from tb_core.scenario.simulation import Status


class Strict(BaseModel):
    """Unknown fields are errors, so a misspelt field never passes silently."""

    model_config = ConfigDict(extra="forbid")


# Bounds of what a request may ask of a loop (each refused with a 422 naming it): a coordinate is a JSON number
# (not a numeric string) of at most MAX_COORDINATE metres, an obstacle lies within SCENE_SCALE times the scenario's
# reach of the base frame's origin, a params body has at most MAX_PARAMS entries, a step command at most MAX_STEPS.
MAX_COORDINATE = 1000.0
MAX_PARAMS = 128
MAX_STEPS = 1000  # a batch of steps holds the loop: 1000 take 0.1-0.3 s
MAX_NAMED = 10  # unknown parameters named in one 422 (the rest are counted): its size does not grow with the body
Coordinate = Annotated[float, StrictType(), AllowInfNan(False), Field(ge=-MAX_COORDINATE, le=MAX_COORDINATE)]


class TargetIn(Strict):
    position: list[Coordinate] = Field(
        min_length=2,
        max_length=3,
        description=(
            "x, y[, z] in metres, at most `target_range` (GET /api/state) from the base frame's origin: 422 beyond"
        ),
    )
    heading: FiniteFloat | None = Field(None, description="planar heading in radians (swimming manipulator)")
    direction: list[Coordinate] | None = Field(
        None, min_length=3, max_length=3, description="pointing direction (LWR), need not be unit"
    )
    orientation: list[Coordinate] | None = Field(
        None, min_length=4, max_length=4, description="quaternion wxyz; its z axis is the pointing direction"
    )


class ObstacleIn(Strict):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "description": (
                f"A new sphere obstacle; a scene holds at most {MAX_OBSTACLES}, each within {SCENE_SCALE:g} times "
                "`target_range` of the base frame's origin (422 beyond)."
            )
        },
    )

    position: list[Coordinate] = Field(min_length=3, max_length=3)
    radius: FiniteFloat = Field(0.05, ge=0.0, le=MAX_RADIUS)


class ObstacleMove(Strict):
    position: list[Coordinate] | None = Field(None, min_length=3, max_length=3)
    radius: FiniteFloat | None = Field(None, ge=0.0, le=MAX_RADIUS)


class ObstacleOut(BaseModel):
    id: str
    position: list[float]
    radius: float


class ObstacleCreated(BaseModel):
    id: str
    obstacles: list[ObstacleOut]


class ErrorOut(BaseModel):
    """What was wrong, naming the field or the value."""

    detail: str


class FieldErrorOut(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class ValidationErrorOut(BaseModel):
    """A malformed or out-of-bounds request: `detail` names every bad field, `errors` says the same, structured."""

    detail: str
    errors: list[FieldErrorOut] = []


_ERRORS = {
    400: "rejected by the simulation (the value is named), or a Host this server does not answer to",
    401: "no token or a wrong one (a server that asks one)",
    403: "an Origin header that is not the server's own (nor one given with --allow-origin)",
    404: "no such obstacle",
    413: f"a body over {MAX_BODY} bytes",
    415: "a body that is not application/json",
    422: "a malformed or out-of-bounds value (the field is named); nothing changed",
    503: "the loop is not running, or did not answer in time; the command was not applied",
}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The `responses` of a route: each error status it can answer, with its body's schema."""
    return {c: {"model": ValidationErrorOut if c == 422 else ErrorOut, "description": _ERRORS[c]} for c in codes}


READ = errors(400, 401)  # served from the latest snapshot
COMMAND = errors(400, 401, 403, 413, 415, 422, 503)  # goes through the loop


class TasksIn(Strict):
    order: list[str] | None = Field(None, description="task names, top priority first")
    enabled: dict[str, bool] | None = None
    placement: dict[str, Literal["high", "low"]] | None = Field(
        None, description="high: top of the stack; low: just below the first equality task"
    )


class ScenarioIn(Strict):
    name: Literal[tuple(scenarios.scenario_names())]  # type: ignore[valid-type]  # the files, listed in the schema


class StepIn(Strict):
    n: int = Field(1, ge=1, le=MAX_STEPS)


class SpeedIn(Strict):
    factor: FiniteFloat = Field(ge=SPEED_RANGE[0], le=SPEED_RANGE[1], description="times real time")


class FaultIn(Strict):
    steps: int = Field(-1, ge=-1, description="steps that raise; -1 until reset")


def _out_type(tp: Any) -> Any:
    """The JSON type of a `Status` field: arrays as lists, floats nullable (NaN and inf are null), tuples as lists."""
    args = typing.get_args(tp)
    if tp is np.ndarray or np.ndarray in args:
        return list[Any] | None
    if tp is float:
        return float | None
    if typing.get_origin(tp) is tuple:
        return list[_out_type(args[0])]  # type: ignore[misc]
    if typing.get_origin(tp) is list and dataclasses.is_dataclass(args[0]):
        return list[_model_of(args[0])]  # type: ignore[misc]
    return tp


def _model_of(cls: type, name: str | None = None) -> type[BaseModel]:
    """A response model (`name`, else the dataclass's name + "Out") generated from a dataclass of the library or
    the loop, so that the two cannot drift apart."""
    hints = typing.get_type_hints(cls, vars(sys.modules[cls.__module__]))
    return create_model(
        name or f"{cls.__name__}Out",
        __doc__=cls.__doc__,
        **{f.name: (_out_type(hints[f.name]), ...) for f in dataclasses.fields(cls)},
    )


GhostOut = _model_of(GhostStatus)
LoopHealthOut = _model_of(LoopHealth)
LoopOut = _model_of(LoopStats, "LoopOut")
FaultOut = _model_of(Fault)


class _LoopState(BaseModel):
    supervisor: LoopHealthOut  # type: ignore[valid-type]
    scenario: str
    description: str
    dt: float
    duration: float
    paused: bool
    finished: bool
    speed: float
    obstacles: list[dict[str, Any]]
    params: dict[str, Any]
    controls: dict[str, bool]
    loop: LoopOut
    fault: FaultOut | None
    ghost: GhostOut | None = Field(  # type: ignore[valid-type]
        description="the ghost controller beside the robot (PUT /api/ghost), null while off"
    )


StatusOut = _model_of(Status)
StateOut = create_model(
    "StateOut",
    __base__=(_LoopState, StatusOut),
    __doc__="The loop's state and the simulation's status after the last step.",
)


class HierarchyOut(BaseModel):
    """The hierarchy inspector (tb_core.inspect.levels): per level of the stack the last step solved, top first, the
    rank and smallest singular value of its Jacobian and of its projection (J_k N_{k-1}; the TPM's pivot R_kk), the
    joints' degrees of freedom left after it, the share of its reference it achieved (null: nothing asked), the
    situation in words (null: none) and, for the TPM, its priority relation to each level above."""

    levels: list[_model_of(LevelReport)]  # type: ignore[valid-type]


class TaskEntryOut(BaseModel):
    """A task entry of the stack (`tb_core.scenario.schema`): its name, kind, role, enabled flag, gains and
    parameters."""

    model_config = ConfigDict(extra="allow")
    name: str
    kind: str
    role: str
    enabled: bool


class VisitorLoopOut(BaseModel):
    scenario: str
    alive: bool
    reason: str | None = Field(description="why it is not alive")
    busy: str | None = Field(None, description="the long command that holds it (alive), and for how long")
    over_period: str | None = Field(None, description="its step does not fit its period, in words")
    rate_hz: float
    step_us_median: float
    overruns: int
    steps: int


class VisitorsLoadOut(BaseModel):
    sessions: int
    max_sessions: int
    hosts: int = Field(description="host processes the sessions' loops share")
    step_us_per_s: float = Field(description="CPU time the sessions' steps take per second, in microseconds")
    per_session: list[VisitorLoopOut]


class HealthOut(BaseModel):
    """`ok` (200) while every loop it answers for published within `STALE_AFTER` (1 s; a paused loop publishes
    every 0.25 s): the shared one and, per visitor, every seated session's; `busy` (200) while one runs a long
    command it announced (a scenario switch, a batch of steps) for less than `LONG_COMMAND_TIMEOUT` (30 s); `error`
    (503) with the reason while one is dead, being restarted, stopped or wedged."""

    status: Literal["ok", "busy", "error"]
    reason: str | None
    busy: str | None = Field(None, description="which loops a long command holds, and for how long")
    clients: int
    scenario: str
    paused: bool
    loop: LoopOut
    fault: FaultOut | None
    supervisor: LoopHealthOut  # type: ignore[valid-type]
    visitors: VisitorsLoadOut | None = Field(None, description="per-visitor mode: every session's loop and the total")


class ScenarioOut(BaseModel):
    name: str
    description: str
    interactive: bool


GhostValue = Annotated[
    FiniteFloat | StrictBool | StrictStr | list[Any] | dict[str, Any],
    Field(description="a number, true/false, a name, or a JSON list or table (as `tb-demo run --set` takes it)"),
]


class GhostIn(Strict):
    overrides: dict[Annotated[str, Field(min_length=1, max_length=200)], GhostValue] = Field(
        max_length=MAX_OVERRIDES,
        description=(
            "scenario key -> value, as `tb-demo run --set KEY=VALUE` and `tb-demo compare --b` take them (for example "
            '{"controller": "set-based"}); an empty table is the scenario as its file has it. The robot, dt, initial '
            "state and obstacles are the robot's and cannot be overridden"
        ),
    )


# ---------------------------------------------------------------------- per-visitor sessions
def _json_bool(value: Any) -> bool:
    """A JSON true or false only: "yes", 1 or "false" are refused (the 422 quotes what came)."""
    if not isinstance(value, bool):
        raise ValueError("must be true or false")
    return value


WatchableFlag = Annotated[
    bool,
    BeforeValidator(_json_bool),
    Field(
        description="list the session, by a watch-only link of its own, on the page a visitor gets when every seat is "
        "taken (a session is never listed unless its owner sets this)"
    ),
]


class SessionIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    scenario: str = Field("lwr-teleop", description="the scenario the new session runs (GET /api/scenarios)")
    watchable_when_full: WatchableFlag = False


class SessionSettingsIn(Strict):
    watchable_when_full: WatchableFlag


class SessionOut(BaseModel):
    id: str = Field(description="the session's id: its routes are /api/sessions/{id}/..., and it is its only key")
    scenario: str
    page: str = Field(description="its page, which drives it (/visit/{id})")
    watch: str = Field(description="its share link: a page that watches it (/watch/{viewer key})")
    watchable_when_full: bool = Field(description="listed on the full-server page (PATCH sets it)")
    listed_watch: str | None = Field(
        description="while watchable_when_full: the watch-only link the full-server page lists (/watch/{listed key}); "
        "another key than `watch`'s, revoked when the flag is cleared"
    )


class SessionListed(BaseModel):
    scenario: str
    t: float
    viewers: int
    idle_s: float
