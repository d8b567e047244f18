"""The API's routes on a session (`SessionDep`: the shared one, or a visitor's under `/api/sessions/{id}/`): reads
served from the latest snapshot, commands that wait for the loop and answer with the state after them."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Body, HTTPException, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse
from pydantic import FiniteFloat

from app.api.calls import SessionDep, call, command
from app.api.checks import check_params, known_obstacle, refused
from app.api.models import (
    COMMAND,
    READ,
    FaultIn,
    GhostIn,
    GhostOut,
    HealthOut,
    HierarchyOut,
    ObstacleCreated,
    ObstacleIn,
    ObstacleMove,
    ObstacleOut,
    ScenarioIn,
    ScenarioOut,
    SpeedIn,
    StateOut,
    StepIn,
    TargetIn,
    TaskEntryOut,
    TasksIn,
    errors,
)
from app.api.state_document import json_safe, state
from app.commands import in_scene, placement_order, target_command
from app.loop.liveness import LONG_COMMAND_TIMEOUT
from app.loop.loop import MAX_STEP_RATE, MAX_TASKS, max_speed
from app.visitors import Visitors
from tb_core.collision.obstacles import MAX_OBSTACLES
from tb_core.inspect.view import hierarchy_document
from tb_core.scenario import files as scenarios
from tb_core.scenario.ghost import ghost_config
from tb_core.scenario.trace import rows_to_csv

# Module-level routers: a route gets its app's session through `SessionDep` and anything else from `app.state`,
# which `create_app` fills, so that creating an app only assembles.
router = APIRouter()
test_hooks_router = APIRouter()  # included only with test_hooks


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


@router.put("/api/target", response_model=StateOut, responses=COMMAND)
def put_target(body: TargetIn, session: SessionDep) -> Response:
    with refused(422):
        kwargs = target_command(session.snapshot, body.position, body.heading, body.direction, body.orientation)
    return state(session, command(session, "set_target", **kwargs))


@router.get("/api/obstacles", response_model=list[ObstacleOut], responses=READ)
def get_obstacles(session: SessionDep) -> list[dict[str, Any]]:
    return json_safe(list(session.snapshot.obstacles))


@router.post("/api/obstacles", status_code=201, response_model=ObstacleCreated, responses=COMMAND)
def post_obstacle(body: ObstacleIn, session: SessionDep) -> dict[str, Any]:
    if len(session.snapshot.obstacles) >= MAX_OBSTACLES:
        raise HTTPException(422, f"obstacles: a scene holds at most {MAX_OBSTACLES}; remove one first")
    with refused(422):
        in_scene(session.snapshot, body.position)
    obstacle_id = call(session, "add_obstacle", position=list(body.position), radius=body.radius)
    return {"id": obstacle_id, "obstacles": json_safe(list(session.snapshot.obstacles))}


@router.put("/api/obstacles/{obstacle_id}", response_model=list[ObstacleOut], responses={**COMMAND, **errors(404)})
def put_obstacle(obstacle_id: str, body: ObstacleMove, session: SessionDep) -> list[dict[str, Any]]:
    known_obstacle(session, obstacle_id)
    if body.position is not None:
        with refused(422):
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
        with refused(400):
            order = placement_order(session.snapshot, body.placement)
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
