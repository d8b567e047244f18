"""The HTTP API (FastAPI) and the page: one public port serves viser's client, its websocket and `/api/*`.

Every change goes through `Session.command`, which waits for the loop to apply it at its next step boundary: a value
the simulation rejects comes back as a 400 naming it, a malformed body as a 422 naming the field, and in both cases
nothing changed. An applied command's answer carries `X-Applied-Step`, the first step that ran with it, and is read
from the session's state block after that step; reads (`GET /api/state`, health) never reach the loop.
"""

from __future__ import annotations

import copy
import dataclasses
import html
import json
import logging
import math
import sys
import typing
import weakref
from collections.abc import Callable, Iterator
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Body, Depends, FastAPI, HTTPException, Request
from fastapi import Path as FastAPIPath
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.middleware.gzip import GZipMiddleware
from fastapi.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from fastapi.routing import APIRoute
from pydantic import (
    AllowInfNan,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    FiniteFloat,
    StrictBool,
    StrictStr,
    TypeAdapter,
    ValidationError,
    create_model,
)
from pydantic import Strict as StrictType

from app import viser_proxy, visitor_routes
from app.access import MAX_BODY, AccessMiddleware, AccessPolicy
from app.loop.liveness import LONG_COMMAND_TIMEOUT, LoopHealth
from app.loop.loop import MAX_STEP_RATE, MAX_TASKS, SPEED_RANGE, max_speed
from app.session import Session
from app.state_block import Snapshot
from app.transport import Applied, SessionError
from app.viser_proxy import VISER_INDEX
from app.visitors import SeatsTakenError, Visitors, VisitorSession, listed_watch_path, visit_path, watch_path
from tb_core.collision.obstacles import MAX_OBSTACLES, MAX_RADIUS
from tb_core.controller import policy as stack_policy
from tb_core.inspect.levels import LevelReport
from tb_core.inspect.view import hierarchy_document
from tb_core.scenario import files as scenarios
from tb_core.scenario import schema as cfg
from tb_core.scenario.ghost import MAX_OVERRIDES, GhostStatus, ghost_config
from tb_core.scenario.keys import set_path
from tb_core.scenario.simulation import Status
from tb_core.scenario.trace import rows_to_csv

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------- models
class Strict(BaseModel):
    """Unknown fields are errors, so a misspelt field never passes silently."""

    model_config = ConfigDict(extra="forbid")


# Bounds of what a request may ask of a loop (each refused with a 422 naming it): a coordinate is a JSON number
# (not a numeric string) of at most MAX_COORDINATE metres, an obstacle lies within SCENE_SCALE times the scenario's
# reach of the base frame's origin, a params body has at most MAX_PARAMS entries, a step command at most MAX_STEPS.
MAX_COORDINATE = 1000.0
SCENE_SCALE = 10.0  # an obstacle beyond the arm's reach does nothing, one at 1e308 breaks the geometry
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


class LoopOut(BaseModel):
    rate_hz: float
    target_hz: float
    step_us_median: float
    step_us_p99: float
    period_error_us_median: float
    period_error_us_p99: float
    overruns: int
    steps: int
    over_period: str | None = Field(None, description="the step does not fit its period, in words (None: it fits)")


class PoseOut(BaseModel):
    position: list[float | None]
    rotation: list[list[float | None]] | None = None
    heading: float | None = None


class FaultOut(BaseModel):
    message: str
    t: float
    count: int
    active: bool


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


def _model_of(cls: type) -> type[BaseModel]:
    """A response model generated from a dataclass of the library, so that the two cannot drift apart."""
    hints = typing.get_type_hints(cls, vars(sys.modules[cls.__module__]))
    return create_model(
        f"{cls.__name__}Out",
        __doc__=cls.__doc__,
        **{f.name: (_out_type(hints[f.name]), ...) for f in dataclasses.fields(cls)},
    )


GhostOut = _model_of(GhostStatus)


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


LoopHealthOut = _model_of(LoopHealth)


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


# ---------------------------------------------------------------------- helpers
def json_safe(x: Any) -> Any:
    """NaN and infinities become null (strict JSON has no such numbers)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, np.generic):
        return json_safe(x.item())
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    return x


_STATUS_FIELDS = tuple(f.name for f in dataclasses.fields(Status))


def _plain(x: Any) -> Any:
    """`json_safe` for the values of a status, the common cases first: finite arrays and floats as they are."""
    if isinstance(x, np.ndarray):
        return x.tolist() if np.isfinite(x).all() else json_safe(x.tolist())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, list):  # the task reports
        return [json_safe(vars(r)) for r in x]
    if isinstance(x, tuple):
        return json_safe(x)
    return x


# the document's fields that come from the state block's rare document (app/state_block.py): encoded once per version
_RARE_FIELDS = ("scenario", "description", "dt", "duration", "params", "controls", "path")


def rare_state_of(snap: Snapshot) -> dict[str, Any]:
    """The part of the `/api/state` document that changes only with the scenario, its stack or its parameters."""
    return {
        "scenario": snap.scenario,
        "description": snap.description,
        "dt": snap.dt,
        "duration": snap.duration,
        "params": json_safe(snap.params),
        "controls": snap.controls,
        "path": _plain(snap.status.path),
    }


def live_state_of(snap: Snapshot) -> dict[str, Any]:
    """The rest of the `/api/state` document (with the supervisor's record): the loop's state and the status of the last
    step (built field by field: a generic deep copy of the status cost a millisecond a document)."""
    status = snap.status
    return {
        "paused": snap.paused,
        "finished": snap.finished,
        "speed": _plain(snap.speed),
        "obstacles": json_safe(list(snap.obstacles)),
        "loop": json_safe(vars(snap.loop)),
        "fault": None if snap.fault is None else json_safe(vars(snap.fault)),
        "ghost": None if snap.ghost is None else json_safe(vars(snap.ghost)),
        **{name: _plain(getattr(status, name)) for name in _STATUS_FIELDS if name not in _RARE_FIELDS},
    }


_TASK_ENTRY: TypeAdapter[Any] = TypeAdapter(cfg.TaskEntry)


def check_params(snap: Snapshot, values: dict[str, Any]) -> None:
    """Each new value against its field in the scenario schema (`tb_core.scenario.schema`, where the bounds are
    declared), so that a bad one is a 422 naming it before it reaches the loop."""
    if len(values) > MAX_PARAMS:
        raise HTTPException(422, f"body: at most {MAX_PARAMS} parameters at once, got {len(values)}")
    entries = {e["name"]: e for e in snap.stack}
    bad = []
    unknown = [key for key in values if key not in snap.params]
    if unknown:  # named once, the list of parameters once: the answer does not grow with the attack
        more = f" and {len(unknown) - MAX_NAMED} more" if len(unknown) > MAX_NAMED else ""
        named = ", ".join(repr(_short(k)) for k in unknown[:MAX_NAMED])
        bad.append(f"unknown parameters {named}{more}; parameters are {sorted(snap.params)}")
    for key, value in values.items():
        if key not in snap.params:
            continue
        name, _, path = key.partition(".")
        field = cfg.ControllerConfig.model_fields.get(key)
        try:
            if field is not None:
                TypeAdapter(Annotated[field.annotation, field]).validate_python(value)
            elif name in entries:
                if isinstance(value, bool | str):
                    raise ValueError("must be a number")
                entry = copy.deepcopy(entries[name])
                set_path(entry, path, value)
                _TASK_ENTRY.validate_python(entry)
        except ValidationError as exc:
            bad.append(f"{key}: {exc.errors()[0]['msg']}, got {_short(value)!r}")
        except ValueError as exc:
            bad.append(f"{key}: {exc}, got {_short(value)!r}")
    if bad:
        raise HTTPException(422, "; ".join(bad))


def _short(value: Any, limit: int = 40) -> Any:
    """A string as an error message quotes it: at most `limit` characters of it."""
    return value[:limit] + "..." if isinstance(value, str) and len(value) > limit else value


def placement_order(snap: Snapshot, placement: dict[str, str]) -> list[str]:
    """The stack's order after moving set-based tasks high or low (`tb_core.controller.policy.placement_order`)."""
    return stack_policy.placement_order(
        [e["name"] for e in snap.stack], {e["name"]: e["role"] for e in snap.stack}, placement
    )


# ---------------------------------------------------------------------- routes
# Module-level routers: a route gets its app's session through `SessionDep` and anything else from `app.state`,
# which `create_app` fills, so that creating an app only assembles.
router = APIRouter()
test_hooks_router = APIRouter()  # included only with test_hooks


async def get_session(request: Request) -> Session:
    """The session a request is for: a visitor's by the id in its path (`/api/sessions/{session_id}/...`), else the
    shared one (async: a plain lookup needs no worker thread)."""
    session_id = request.path_params.get("session_id")
    if session_id is None:
        return request.app.state.session
    return visitor_session(request, session_id)  # type: ignore[return-value]  # it has the interface routes use


def visitor_session(request: Request, session_id: str) -> VisitorSession:
    """The visitor session `session_id` names, or 404."""
    visitors: Visitors | None = request.app.state.visitors
    session = None if visitors is None else visitors.get(session_id)
    if session is None:  # unknown, closed, reaped, or another visitor's guessed: the same answer for each
        raise HTTPException(404, "session_id: no such session")
    return session


SessionDep = Annotated[Session, Depends(get_session)]


def command(session: Session, op: str, **kwargs: Any) -> Applied:
    """`session.command`, with its errors as HTTP errors: rejected 400, unknown 404, loop gone or late 503."""
    try:
        return session.command(op, **kwargs)
    except ValueError as exc:
        raise HTTPException(400, str(exc)) from None
    except KeyError as exc:
        raise HTTPException(404, str(exc.args[0] if exc.args else exc)) from None
    except SessionError as exc:
        raise HTTPException(503, str(exc)) from None


def call(session: Session, op: str, **kwargs: Any) -> Any:
    """`command(...).value`: the command's result."""
    return command(session, op, **kwargs).value


APPLIED_STEP = "X-Applied-Step"  # the header of a command's answer: the first step that ran with the command


def _encode(document: dict[str, Any]) -> bytes:
    return json.dumps(document, allow_nan=False, separators=(",", ":")).encode()


class StateDocuments:
    """`/api/state` rendered once per snapshot: every reader of one snapshot (fifty pollers, a command's reply) gets
    the same JSON bytes instead of validating and serialising the document again. Keyed by the snapshot object
    itself and the supervisor's record, the two things the document is made of; the rare fields (an ellipse's path
    is 8 kB of JSON) are encoded once per version of the rare document, which the snapshots of a version share."""

    def __init__(self) -> None:
        self._cache: weakref.WeakKeyDictionary[Session, tuple[Snapshot, LoopHealth, bytes]] = (
            weakref.WeakKeyDictionary()
        )
        self._rare: weakref.WeakKeyDictionary[Session, tuple[tuple[Any, ...], bytes]] = weakref.WeakKeyDictionary()

    def _rare_part(self, session: Session, snap: Snapshot) -> bytes:
        key = (snap.scenario, snap.description, snap.dt, snap.duration, snap.params, snap.controls, snap.status.path)
        cached = self._rare.get(session)
        if cached is None or any(a is not b for a, b in zip(cached[0], key, strict=True)):
            cached = (key, _encode(rare_state_of(snap))[1:-1])
            self._rare[session] = cached
        return cached[1]

    def render(self, session: Session, applied: Applied | None = None) -> Response:
        snap, health = session.snapshot, session.health
        cached = self._cache.get(session)
        if cached is None or cached[0] is not snap or cached[1] != health:
            live = _encode(live_state_of(snap) | {"supervisor": dataclasses.asdict(health)})
            cached = (snap, health, b"{" + self._rare_part(session, snap) + b"," + live[1:])
            self._cache[session] = cached
        headers = None if applied is None else {APPLIED_STEP: str(applied.step)}
        return Response(cached[2], media_type="application/json", headers=headers)


_documents = StateDocuments()


def state(session: Session, applied: Applied | None = None) -> Response:
    """The state document (StateOut), as JSON bytes shared by every request that reads the same snapshot; after a
    command, with the step it took effect at (`APPLIED_STEP`)."""
    return _documents.render(session, applied)


async def validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
    """One readable message that names each bad field, plus the structured errors."""
    parts = [f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()]
    errors = [{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()]
    return JSONResponse({"detail": "; ".join(parts), "errors": errors}, status_code=422)


@router.get("/api/health", response_model=HealthOut, responses={503: {"model": HealthOut}, **errors(400)})
async def health(request: Request, session: SessionDep) -> Any:
    """200 while every loop it answers for is alive; 503 while one is dead, being restarted, given up after dying
    too often, stopped or wedged. Async: it reads what the loops published and never waits for a worker thread
    that a flood of commands may be holding."""
    snap, supervisor = session.snapshot, session.health
    fault = None if snap.fault is None else snap.fault.__dict__
    reason, busy = supervisor.reason, supervisor.busy
    visitors: Visitors | None = request.app.state.visitors
    load = None
    if visitors is not None and "session_id" not in request.path_params:
        load = visitors.load()
        sessions = list(enumerate(load["per_session"], 1))
        down = [
            f"visitor session {i} of {load['sessions']} ({p['scenario']}): {p['reason']}"
            for i, p in sessions
            if not p["alive"]
        ]
        if down:
            reason = "; ".join(([f"shared session: {reason}"] if reason else []) + down)
        held = [f"visitor session {i} of {load['sessions']}: {p['busy']}" for i, p in sessions if p["busy"]]
        if held:
            busy = "; ".join(([f"shared session: {busy}"] if busy else []) + held)
    alive = reason is None
    body = json_safe(
        {
            "status": "error" if not alive else "busy" if busy else "ok",
            "reason": reason,
            "busy": busy,
            "clients": request.app.state.clients(),
            "scenario": snap.scenario,
            "paused": snap.paused,
            "loop": snap.loop.__dict__,
            "fault": fault,
            "supervisor": dataclasses.asdict(supervisor),
        }
    )
    if load is not None:
        body["visitors"] = json_safe(load)
    return body if alive else JSONResponse(body, status_code=503)


@router.get("/api/state", response_model=StateOut, responses=READ)
def get_state(session: SessionDep) -> Response:
    return state(session)


@router.get("/api/scenarios", response_model=list[ScenarioOut], responses=READ)
def list_scenarios() -> list[dict[str, Any]]:
    return [{"name": n, "description": d, "interactive": scenarios.is_interactive(n)} for n, d in scenarios.describe()]


@router.post("/api/scenario", response_model=StateOut, responses=COMMAND)
def switch_scenario(body: ScenarioIn, session: SessionDep) -> Response:
    return state(session, command(session, "scenario", timeout=LONG_COMMAND_TIMEOUT, name=body.name))


def target_command(body: TargetIn, snap: Snapshot) -> dict[str, Any]:
    """The `set_target` arguments of a target, or a 422 naming what is out of bounds (also the stream's check)."""
    position = body.position[:2] if snap.root == "planar" else body.position
    if math.hypot(*position) > snap.target_range:
        raise HTTPException(
            422,
            f"position: {body.position} is out of reach (> {snap.target_range} m from the base "
            f"frame's origin in {snap.scenario})",
        )
    direction = body.direction
    if body.orientation is not None:
        norm = math.hypot(*body.orientation)  # hypot: no overflow of the squares
        if not 1e-9 < norm < math.inf:
            raise HTTPException(422, f"orientation: the quaternion's norm must be finite and non-zero, got {norm}")
        w, x, y, z = (c / norm for c in body.orientation)
        direction = [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]  # R e_z
    if direction is not None and math.hypot(*direction) < 1e-9:
        raise HTTPException(422, "direction: must not be the zero vector")
    return {"position": list(body.position), "heading": body.heading, "direction": direction}


@router.put("/api/target", response_model=StateOut, responses=COMMAND)
def put_target(body: TargetIn, session: SessionDep) -> Response:
    return state(session, command(session, "set_target", **target_command(body, session.snapshot)))


@router.get("/api/obstacles", response_model=list[ObstacleOut], responses=READ)
def get_obstacles(session: SessionDep) -> list[dict[str, Any]]:
    return json_safe(list(session.snapshot.obstacles))


@router.post("/api/obstacles", status_code=201, response_model=ObstacleCreated, responses=COMMAND)
def post_obstacle(body: ObstacleIn, session: SessionDep) -> dict[str, Any]:
    if len(session.snapshot.obstacles) >= MAX_OBSTACLES:
        raise HTTPException(422, f"obstacles: a scene holds at most {MAX_OBSTACLES}; remove one first")
    in_scene(session.snapshot, body.position)
    obstacle_id = call(session, "add_obstacle", position=list(body.position), radius=body.radius)
    return {"id": obstacle_id, "obstacles": json_safe(list(session.snapshot.obstacles))}


def in_scene(snap: Snapshot, position: list[float]) -> None:
    """A 422 unless an obstacle at `position` lies in the scene: within SCENE_SCALE times the reach of the origin."""
    bound = SCENE_SCALE * snap.target_range
    if math.hypot(*position) > bound:
        raise HTTPException(
            422, f"position: {position} is outside the scene (> {bound:g} m from the base frame's origin)"
        )


def known_obstacle(session: Session, obstacle_id: str) -> None:
    ids = [str(o.get("id")) for o in session.snapshot.obstacles]
    if obstacle_id not in ids:
        raise HTTPException(404, f"id: unknown obstacle {obstacle_id!r}; obstacles are {ids}")


@router.put("/api/obstacles/{obstacle_id}", response_model=list[ObstacleOut], responses={**COMMAND, **errors(404)})
def put_obstacle(obstacle_id: str, body: ObstacleMove, session: SessionDep) -> list[dict[str, Any]]:
    known_obstacle(session, obstacle_id)
    if body.position is not None:
        in_scene(session.snapshot, body.position)
    call(session, "move_obstacle", id=obstacle_id, position=body.position, radius=body.radius)
    return json_safe(list(session.snapshot.obstacles))


@router.delete("/api/obstacles/{obstacle_id}", response_model=list[ObstacleOut], responses={**COMMAND, **errors(404)})
def delete_obstacle(obstacle_id: str, session: SessionDep) -> list[dict[str, Any]]:
    known_obstacle(session, obstacle_id)
    call(session, "remove_obstacle", id=obstacle_id)
    return json_safe(list(session.snapshot.obstacles))


@router.put("/api/tasks", response_model=StateOut | list[TaskEntryOut], responses=COMMAND)
def put_tasks(body: list[dict[str, Any]] | TasksIn, session: SessionDep) -> Any:
    """A list makes the whole stack (top first, entries as `GET /api/tasks` gives them) and answers the new stack;
    an object reorders (`order`), enables (`enabled`) or moves set-based tasks (`placement`) and answers the state."""
    if isinstance(body, list):
        if len(body) > MAX_TASKS:
            raise HTTPException(422, f"stack: at most {MAX_TASKS} tasks, got {len(body)}")
        call(session, "set_tasks", stack=body)
        return list(session.snapshot.stack)
    order = body.order
    if body.placement:
        if order is not None:
            raise HTTPException(422, "placement: give either order or placement, not both")
        try:
            order = placement_order(session.snapshot, body.placement)
        except ValueError as exc:
            raise HTTPException(400, str(exc)) from None
    return state(session, command(session, "configure_tasks", order=order, enabled=body.enabled))


@router.get("/api/tasks", response_model=list[TaskEntryOut], responses=READ)
def get_tasks(session: SessionDep) -> list[dict[str, Any]]:
    """The active controller's stack, top first."""
    return json_safe(list(session.snapshot.stack))


@router.put("/api/params", response_model=StateOut, responses=COMMAND)
def put_params(
    values: Annotated[
        dict[str, FiniteFloat | bool | str],
        Body(
            description=(
                "parameter name (GET /api/state: params) -> new value; each is checked against its field's bounds "
                "in the scenario schema (tb_core.scenario.schema: gains in [0, 1000], bounds, eps...), "
                "422 naming it otherwise"
            )
        ),
    ],
    session: SessionDep,
) -> Response:
    check_params(session.snapshot, values)
    return state(session, command(session, "set_params", values=values))


def _bodiless_command(op: str, doc: str) -> None:
    """`POST /api/{op}`: a loop command without arguments, answered with the state."""

    def route(session: SessionDep) -> Response:
        return state(session, command(session, op))

    route.__name__, route.__doc__ = op, doc
    router.post(f"/api/{op}", response_model=StateOut, responses=COMMAND)(route)


for _op, _doc in (
    ("pause", "Hold the simulation between steps."),
    ("resume", "Run in real time again."),
    ("reset", "Back to the scenario's initial state; the trace is cleared."),
):
    _bodiless_command(_op, _doc)


@router.post("/api/step", response_model=StateOut, responses=COMMAND)
def step(session: SessionDep, body: StepIn | None = None) -> Response:
    return state(session, command(session, "step", timeout=LONG_COMMAND_TIMEOUT, n=1 if body is None else body.n))


@router.put("/api/speed", response_model=StateOut, responses=COMMAND)
def speed(body: SpeedIn, session: SessionDep) -> Response:
    """Times real time; at most MAX_STEP_RATE steps a second (4 for a 1 kHz scenario): a faster loop could only
    overrun every step and hold a core."""
    snap = session.snapshot
    top = max_speed(snap.dt)
    if body.factor > top:
        raise HTTPException(
            422,
            f"factor: at most {top:g} for {snap.scenario} (at most {MAX_STEP_RATE:.0f} steps/s at dt {snap.dt:g} s), "
            f"got {body.factor:g}",
        )
    return state(session, command(session, "speed", factor=body.factor))


@router.get("/api/hierarchy", response_model=HierarchyOut, responses={**READ, **errors(503)})
def get_hierarchy(session: SessionDep) -> dict[str, Any]:
    """The hierarchy inspector's levels: the loop reads its solved stack between two steps, this request's thread
    does the linear algebra (at display rate, never in the control step)."""
    return {"levels": json_safe(hierarchy_document(call(session, "hierarchy"))["levels"])}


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


@router.put("/api/ghost", response_model=StateOut, responses=COMMAND)
def put_ghost(body: GhostIn, session: SessionDep) -> Response:
    """Turn the ghost controller on (or replace it): a second simulation of this scenario with `overrides`, from the
    robot's state now, on its targets and obstacles, stepped after it at its dt. A key or value the scenario schema
    refuses is a 422 naming it, and nothing changes (a ghost already on stays as it was)."""
    try:
        ghost_config(session.snapshot.scenario, body.overrides)
    except (ValueError, KeyError) as exc:
        raise HTTPException(422, f"overrides: {exc}") from None
    return state(session, command(session, "ghost", timeout=LONG_COMMAND_TIMEOUT, overrides=body.overrides))


@router.delete("/api/ghost", response_model=StateOut, responses=COMMAND)
def delete_ghost(session: SessionDep) -> Response:
    """Turn the ghost controller off (nothing happens if it is off)."""
    return state(session, command(session, "ghost_off"))


@router.get("/api/ghost", response_model=GhostOut | None, responses=READ)  # type: ignore[valid-type]
def get_ghost(session: SessionDep) -> Any:
    """The ghost's state and how far it is from the robot (EE in m, joints in rad); null while off."""
    ghost = session.snapshot.ghost
    return None if ghost is None else json_safe(vars(ghost))


CSV_CHUNK_ROWS = 2000  # rows formatted at a time: the first bytes leave at once, memory stays small


def csv_chunks(columns: list[str], data: np.ndarray) -> Iterator[str]:
    """The header, then the rows a chunk at a time (Starlette runs a sync iterator in a worker thread)."""
    yield ",".join(columns) + "\n"
    for start in range(0, len(data), CSV_CHUNK_ROWS):
        yield rows_to_csv(columns, data[start : start + CSV_CHUNK_ROWS]).split("\n", 1)[1]


@router.get(
    "/api/trace.csv",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/csv": {}}, "description": "the trace, one row a step"}, **READ, **errors(503)},
)
def get_trace(session: SessionDep) -> StreamingResponse:
    """The recorded trace, streamed as it is written."""
    columns, data = call(session, "trace", timeout=30.0)
    name = session.snapshot.scenario
    return StreamingResponse(
        csv_chunks(columns, data),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="{name}.csv"'},
    )


@test_hooks_router.post("/api/test/fault", response_model=StateOut, responses=COMMAND)
def inject_fault(body: FaultIn, session: SessionDep) -> Response:
    """Test hook (only with test_hooks): the next `steps` control steps raise inside the step."""
    return state(session, command(session, "inject_fault", steps=body.steps))


# ---------------------------------------------------------------------- app
def docs_page(openapi: dict[str, Any]) -> str:
    """The API reference as one self-contained page (Swagger UI and ReDoc would load their scripts from a CDN)."""
    rows = []
    for path, item in openapi["paths"].items():
        for method, op in item.items():
            codes = ", ".join(op.get("responses", {}))
            doc = html.escape(op.get("description") or op.get("summary", ""))
            rows.append(
                f"<tr><td><code>{method.upper()} {html.escape(path)}</code></td><td>{doc}</td><td>{codes}</td></tr>"
            )
    return (
        f"<!doctype html><meta charset=utf-8><title>{openapi['info']['title']} API</title>"
        f"<h1>{openapi['info']['title']} API</h1><p>{html.escape(openapi['info'].get('description', ''))} "
        "The schema of every body: <a href=openapi.json>openapi.json</a>.</p>"
        f"<table border=1 cellpadding=4><tr><th>route</th><th>what</th><th>status codes</th></tr>{''.join(rows)}"
        "</table>"
    )


@router.get("/docs", include_in_schema=False)
def docs(request: Request) -> HTMLResponse:
    return HTMLResponse(docs_page(request.app.openapi()))


# ---------------------------------------------------------------------- per-visitor sessions
sessions_router = APIRouter()  # included only in per-visitor mode (`create_app(visitors=...)`)
SESSION_PREFIX = "/api/sessions/{session_id}"


def _json_bool(value: Any) -> bool:
    """A JSON true or false only: "yes", 1 or "false" are refused, naming what came."""
    if not isinstance(value, bool):
        raise ValueError(f"must be true or false, got {value!r}")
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


def _visitors(request: Request) -> Visitors:
    return request.app.state.visitors


@sessions_router.post(
    "/api/sessions",
    status_code=201,
    response_model=SessionOut,
    responses={
        **errors(400, 422),
        503: {"model": ErrorOut, "description": "every seat taken, or the session's loop did not start"},
    },
)
def create_session(request: Request, body: SessionIn | None = None) -> dict[str, Any]:
    """A session of your own: its id is the only way to reach it."""
    body = body or SessionIn()
    if body.scenario not in scenarios.scenario_names():
        raise HTTPException(422, f"scenario: unknown {body.scenario!r}; scenarios are {scenarios.scenario_names()}")
    try:
        session = _visitors(request).create(body.scenario)
    except (SeatsTakenError, SessionError) as exc:
        raise HTTPException(503, str(exc)) from None
    except ValueError as exc:
        raise HTTPException(400, str(exc)) from None
    session.let_watch_when_full(body.watchable_when_full)
    return _session_out(session)


def _session_out(session: VisitorSession) -> dict[str, Any]:
    return {
        "id": session.id,
        "scenario": session.snapshot.scenario,
        "page": visit_path(session),
        "watch": watch_path(session),
        "watchable_when_full": session.watchable_when_full,
        "listed_watch": listed_watch_path(session),
    }


@sessions_router.get("/api/sessions/{session_id}", response_model=SessionOut, responses=errors(400, 404))
def get_session_settings(session_id: str, request: Request) -> dict[str, Any]:
    """What POST /api/sessions answered, as it is now."""
    return _session_out(visitor_session(request, session_id))


@sessions_router.patch("/api/sessions/{session_id}", response_model=SessionOut, responses=errors(400, 404, 415, 422))
def set_session_settings(session_id: str, body: SessionSettingsIn, request: Request) -> dict[str, Any]:
    """Change what its owner lets others do: `watchable_when_full` lists it on the full-server page under a listed
    link of its own, kept while the flag stays set; clearing it revokes that link (never the share link), and
    setting it again makes a new one."""
    session = visitor_session(request, session_id)
    session.let_watch_when_full(body.watchable_when_full)
    return _session_out(session)


@sessions_router.get("/api/sessions", response_model=list[SessionListed], responses=errors(400))
def list_sessions(request: Request) -> list[dict[str, Any]]:
    """The open sessions, without their ids: a listing never lets one visitor reach another's session."""
    return [dataclasses.asdict(info) for info in _visitors(request).listing()]


@sessions_router.delete("/api/sessions/{session_id}", status_code=204, responses=errors(400, 404))
def delete_session(session_id: str, request: Request) -> Response:
    """End a session and free its seat."""
    if not _visitors(request).close(session_id):
        raise HTTPException(404, "session_id: no such session")
    return Response(status_code=204)


def scoped_routes(routes: APIRouter) -> APIRouter:
    """Every `/api/...` route of `routes` again as `/api/sessions/{session_id}/...`, on that visitor's session."""
    scoped = APIRouter()
    for route in routes.routes:
        if not isinstance(route, APIRoute) or not route.path.startswith("/api/"):
            continue
        scoped.add_api_route(
            SESSION_PREFIX + route.path.removeprefix("/api"),
            route.endpoint,
            methods=list(route.methods),
            response_model=route.response_model,
            status_code=route.status_code,
            summary=route.summary,
            description=route.description,
            name=f"session_{route.name}",
            response_class=route.response_class,
            responses={**route.responses, **errors(404)},
            dependencies=[Depends(_visitor_path)],
        )
    return scoped


def _visitor_path(session_id: Annotated[str, FastAPIPath(description="the id POST /api/sessions gave")]) -> None:
    """Declares the session id of a scoped route (`get_session` reads it and answers 404 for an unknown one)."""


def create_app(
    session: Session,
    viser_port: int,
    clients: Callable[[], int],
    *,
    test_hooks: bool = False,
    policy: AccessPolicy | None = None,
    visitors: Visitors | None = None,
    scenario: str = "lwr-teleop",
) -> FastAPI:
    """The FastAPI app: `/api/*`, viser's page and its websocket forwarded to viser on loopback, behind the access
    checks of `policy` (app/access.py; loopback defaults without one). The page is the shared session's at `/`;
    with `visitors`, `/` seats a new visitor on `scenario` and each visitor's page is its own
    (app/visitor_routes.py)."""
    policy = policy or AccessPolicy()
    app = FastAPI(
        title="tb-demo",
        version="0.1.0",
        docs_url=None,
        redoc_url=None,
        description="Live task-priority control: state, targets, obstacles, tasks, parameters.",
    )
    app.state.session = session
    app.state.visitors = visitors
    app.state.clients = clients
    app.state.viser_port = viser_port
    app.state.index_html = VISER_INDEX.read_text(encoding="utf-8")
    app.state.scenario = scenario
    app.add_middleware(GZipMiddleware, minimum_size=2048)
    app.add_exception_handler(RequestValidationError, validation_error)
    if visitors is not None:  # first: its `/` takes the place of the shared page's
        app.include_router(visitor_routes.router)
    app.include_router(viser_proxy.router)
    app.include_router(router)
    if test_hooks:
        app.include_router(test_hooks_router)
    if visitors is not None:
        app.include_router(sessions_router)
        app.include_router(scoped_routes(router))
    if policy.allow_origins:  # no CORS headers at all unless an origin is named
        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(policy.allow_origins),
            allow_methods=["*"],
            allow_headers=["authorization", "content-type"],
        )
    app.add_middleware(AccessMiddleware, policy=policy)  # outermost: before anything reads the request
    return app
