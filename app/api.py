"""The HTTP API (FastAPI) and the page: one public port serves viser's client, its websocket and `/api/*`.

Every change goes through `Session.call`, which waits for the loop to apply it: a value the simulation rejects
comes back as a 400 naming it, a malformed body as a 422 naming the field, and in both cases nothing changed.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import sys
import typing
from collections.abc import Callable
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Body, Depends, FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.gzip import GZipMiddleware
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, create_model

from app import viser_proxy
from app.session import Session, SessionError, Snapshot
from app.viser_proxy import VISER_INDEX
from tb_core import scenarios, stack_policy
from tb_core.simulation import Status
from tb_core.trace import rows_to_csv

log = logging.getLogger(__name__)



# ---------------------------------------------------------------------- models
class Strict(BaseModel):
    """Unknown fields are errors, so a misspelt field never passes silently."""

    model_config = ConfigDict(extra="forbid")


class TargetIn(Strict):
    position: list[FiniteFloat] = Field(min_length=2, max_length=3, description="x, y[, z] in metres")
    heading: FiniteFloat | None = Field(None, description="planar heading in radians (swimming manipulator)")
    direction: list[FiniteFloat] | None = Field(None, min_length=3, max_length=3,
                                                description="pointing direction (LWR), need not be unit")  # fmt: skip
    orientation: list[FiniteFloat] | None = Field(
        None, min_length=4, max_length=4, description="quaternion wxyz; its z axis is the pointing direction"
    )


class ObstacleIn(Strict):
    position: list[FiniteFloat] = Field(min_length=3, max_length=3)
    radius: FiniteFloat = Field(0.05, ge=0.0, le=10.0)


class ObstacleMove(Strict):
    position: list[FiniteFloat] | None = Field(None, min_length=3, max_length=3)
    radius: FiniteFloat | None = Field(None, ge=0.0, le=10.0)


class TasksIn(Strict):
    order: list[str] | None = Field(None, description="task names, top priority first")
    enabled: dict[str, bool] | None = None
    placement: dict[str, Literal["high", "low"]] | None = Field(
        None, description="high: top of the stack; low: just below the first equality task"
    )


class ScenarioIn(Strict):
    name: str


class StepIn(Strict):
    n: int = Field(1, ge=1, le=10000)


class SpeedIn(Strict):
    factor: FiniteFloat = Field(gt=0.0)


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
    return create_model(f"{cls.__name__}Out", __doc__=cls.__doc__,
                        **{f.name: (_out_type(hints[f.name]), ...) for f in dataclasses.fields(cls)})  # fmt: skip


class _LoopState(BaseModel):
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


StatusOut = _model_of(Status)
StateOut = create_model("StateOut", __base__=(_LoopState, StatusOut),
                        __doc__="The loop's state and the simulation's status after the last step.")  # fmt: skip


class TaskEntryOut(BaseModel):
    """A task entry of the stack (`tb_core.config`): its name, kind, role, enabled flag, gains and parameters."""

    model_config = ConfigDict(extra="allow")
    name: str
    kind: str
    role: str
    enabled: bool


class HealthOut(BaseModel):
    status: str
    clients: int
    scenario: str
    paused: bool
    loop: LoopOut
    fault: FaultOut | None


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


def state_of(snap: Snapshot) -> dict[str, Any]:
    """The snapshot as the `/api/state` document: the loop's state and every field of the status."""
    return json_safe({
        "scenario": snap.scenario, "description": snap.description, "dt": snap.dt, "duration": snap.duration,
        "paused": snap.paused, "finished": snap.finished, "speed": snap.speed, "obstacles": list(snap.obstacles),
        "params": snap.params, "controls": snap.controls, "loop": snap.loop.__dict__,
        "fault": None if snap.fault is None else snap.fault.__dict__, **dataclasses.asdict(snap.status),
    })  # fmt: skip


def placement_order(snap: Snapshot, placement: dict[str, str]) -> list[str]:
    """The stack's order after moving set-based tasks high or low (`tb_core.stack_policy.placement_order`)."""
    return stack_policy.placement_order([e["name"] for e in snap.stack], {e["name"]: e["role"] for e in snap.stack},
                                        placement)  # fmt: skip


# ---------------------------------------------------------------------- routes
# Module-level routers: a route gets its app's session through `SessionDep` and anything else from `app.state`,
# which `create_app` fills, so that creating an app only assembles.
router = APIRouter()
test_hooks_router = APIRouter()  # included only with test_hooks


async def get_session(request: Request) -> Session:
    """The app's session (async: a plain lookup needs no worker thread)."""
    return request.app.state.session


SessionDep = Annotated[Session, Depends(get_session)]


def call(session: Session, op: str, **kwargs: Any) -> Any:
    """`session.call`, with its errors as HTTP errors: rejected 400, unknown 404, loop gone or late 503."""
    try:
        return session.call(op, **kwargs)
    except ValueError as exc:
        raise HTTPException(400, str(exc)) from None
    except KeyError as exc:
        raise HTTPException(404, str(exc.args[0] if exc.args else exc)) from None
    except SessionError as exc:
        raise HTTPException(503, str(exc)) from None


def state(session: Session) -> dict[str, Any]:
    return state_of(session.snapshot)


async def validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
    """One readable message that names each bad field, plus the structured errors."""
    parts = [f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()]
    errors = [{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()]
    return JSONResponse({"detail": "; ".join(parts), "errors": errors}, status_code=422)


@router.get("/api/health", response_model=HealthOut)
def health(request: Request, session: SessionDep) -> dict[str, Any]:
    snap = session.snapshot
    fault = None if snap.fault is None else snap.fault.__dict__
    return json_safe({"status": "ok", "clients": request.app.state.clients(), "scenario": snap.scenario,
                      "paused": snap.paused, "loop": snap.loop.__dict__, "fault": fault})  # fmt: skip


@router.get("/api/state", response_model=StateOut)
def get_state(session: SessionDep) -> dict[str, Any]:
    return state(session)


@router.get("/api/scenarios", response_model=list[ScenarioOut])
def list_scenarios() -> list[dict[str, Any]]:
    return [{"name": n, "description": d, "interactive": scenarios.is_interactive(n)} for n, d in scenarios.describe()]


@router.post("/api/scenario", response_model=StateOut)
def switch_scenario(body: ScenarioIn, session: SessionDep) -> dict[str, Any]:
    names = scenarios.scenario_names()
    if body.name not in names:
        raise HTTPException(422, f"name: unknown scenario {body.name!r}; scenarios are {names}")
    call(session, "scenario", timeout=30.0, name=body.name)
    return state(session)


@router.put("/api/target", response_model=StateOut)
def put_target(body: TargetIn, session: SessionDep) -> dict[str, Any]:
    direction = body.direction
    if body.orientation is not None:
        w, x, y, z = body.orientation
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if norm < 1e-9:
            raise HTTPException(422, "orientation: the quaternion must not be zero")
        w, x, y, z = (c / norm for c in (w, x, y, z))
        direction = [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]  # R e_z
    if direction is not None and math.hypot(*direction) < 1e-9:
        raise HTTPException(422, "direction: must not be the zero vector")
    call(session, "set_target", position=list(body.position), heading=body.heading, direction=direction)
    return state(session)


@router.get("/api/obstacles")
def get_obstacles(session: SessionDep) -> list[dict[str, Any]]:
    return json_safe(list(session.snapshot.obstacles))


@router.post("/api/obstacles", status_code=201)
def post_obstacle(body: ObstacleIn, session: SessionDep) -> dict[str, Any]:
    obstacle_id = call(session, "add_obstacle", position=list(body.position), radius=body.radius)
    return {"id": obstacle_id, "obstacles": json_safe(list(session.snapshot.obstacles))}


def known_obstacle(session: Session, obstacle_id: str) -> None:
    ids = [str(o.get("id")) for o in session.snapshot.obstacles]
    if obstacle_id not in ids:
        raise HTTPException(404, f"id: unknown obstacle {obstacle_id!r}; obstacles are {ids}")


@router.put("/api/obstacles/{obstacle_id}")
def put_obstacle(obstacle_id: str, body: ObstacleMove, session: SessionDep) -> list[dict[str, Any]]:
    known_obstacle(session, obstacle_id)
    call(session, "move_obstacle", id=obstacle_id, position=body.position, radius=body.radius)
    return json_safe(list(session.snapshot.obstacles))


@router.delete("/api/obstacles/{obstacle_id}")
def delete_obstacle(obstacle_id: str, session: SessionDep) -> list[dict[str, Any]]:
    known_obstacle(session, obstacle_id)
    call(session, "remove_obstacle", id=obstacle_id)
    return json_safe(list(session.snapshot.obstacles))


@router.put("/api/tasks", response_model=StateOut | list[TaskEntryOut])
def put_tasks(body: list[dict[str, Any]] | TasksIn, session: SessionDep) -> Any:
    """A list makes the whole stack (top first, entries as `GET /api/tasks` gives them) and answers the new stack;
    an object reorders (`order`), enables (`enabled`) or moves set-based tasks (`placement`) and answers the state."""
    if isinstance(body, list):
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
    call(session, "configure_tasks", order=order, enabled=body.enabled)
    return state(session)


@router.get("/api/tasks", response_model=list[TaskEntryOut])
def get_tasks(session: SessionDep) -> list[dict[str, Any]]:
    """The active controller's stack, top first."""
    return json_safe(list(session.snapshot.stack))


@router.put("/api/params", response_model=StateOut)
def put_params(
    values: Annotated[dict[str, FiniteFloat | bool | str], Body(description="parameter name -> new value")],
    session: SessionDep,
) -> dict[str, Any]:
    call(session, "set_params", values=values)
    return state(session)


def _bodiless_command(op: str, doc: str) -> None:
    """`POST /api/{op}`: a loop command without arguments, answered with the state."""

    def route(session: SessionDep) -> dict[str, Any]:
        call(session, op)
        return state(session)

    route.__name__, route.__doc__ = op, doc
    router.post(f"/api/{op}", response_model=StateOut)(route)


for _op, _doc in (("pause", "Hold the simulation between steps."), ("resume", "Run in real time again."),
                  ("reset", "Back to the scenario's initial state; the trace is cleared.")):  # fmt: skip
    _bodiless_command(_op, _doc)


@router.post("/api/step", response_model=StateOut)
def step(session: SessionDep, body: StepIn | None = None) -> dict[str, Any]:
    call(session, "step", timeout=30.0, n=1 if body is None else body.n)
    return state(session)


@router.put("/api/speed", response_model=StateOut)
def speed(body: SpeedIn, session: SessionDep) -> dict[str, Any]:
    call(session, "speed", factor=body.factor)
    return state(session)


@router.get("/api/trace.csv", response_class=Response)
def get_trace(session: SessionDep) -> Response:
    columns, data = call(session, "trace", timeout=30.0)
    name = session.snapshot.scenario
    return Response(rows_to_csv(columns, data), media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="{name}.csv"'})  # fmt: skip


@test_hooks_router.post("/api/test/fault", response_model=StateOut)
def inject_fault(body: FaultIn, session: SessionDep) -> dict[str, Any]:
    """Test hook (only with test_hooks): the next `steps` control steps raise inside the step."""
    call(session, "inject_fault", steps=body.steps)
    return state(session)


# ---------------------------------------------------------------------- app
def create_app(session: Session, viser_port: int, clients: Callable[[], int], *, test_hooks: bool = False) -> FastAPI:
    """The FastAPI app: `/api/*`, viser's page at `/` and its websocket forwarded to viser on loopback."""
    app = FastAPI(title="tb-demo", version="0.1.0",
                  description="Live task-priority control: state, targets, obstacles, tasks, parameters.")  # fmt: skip
    app.state.session = session
    app.state.clients = clients
    app.state.viser_port = viser_port
    app.state.index_html = VISER_INDEX.read_text(encoding="utf-8")
    app.add_middleware(GZipMiddleware, minimum_size=2048)
    app.add_exception_handler(RequestValidationError, validation_error)
    app.include_router(viser_proxy.router)
    app.include_router(router)
    if test_hooks:
        app.include_router(test_hooks_router)
    return app
