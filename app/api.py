"""The HTTP API (FastAPI) and the page: one public port serves viser's client, its websocket and `/api/*`.

Every change goes through `Session.call`, which waits for the loop to apply it: a value the simulation rejects
comes back as a 400 naming it, a malformed body as a 422 naming the field, and in both cases nothing changed.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import viser
import websockets
from fastapi import Body, FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.gzip import GZipMiddleware
from fastapi.responses import HTMLResponse, JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, FiniteFloat

from app.session import Session, SessionError, Snapshot
from tb_core import scenarios
from tb_core.trace import rows_to_csv

log = logging.getLogger(__name__)

VISER_INDEX = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
INTERACTIVE_KINDS = ("teleop",)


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


class TaskOut(BaseModel):
    name: str
    kind: str
    active: bool
    error: float | None
    enabled: bool


class FaultOut(BaseModel):
    message: str
    t: float
    count: int
    active: bool


class StateOut(BaseModel):
    scenario: str
    t: float
    dt: float
    paused: bool
    finished: bool
    speed: float
    q: list[float | None]
    qdot: list[float | None]
    ee: PoseOut
    target: PoseOut
    manipulability: float | None
    manipulability_bounds: list[float | None]
    mode: int
    frozen: list[str]
    tasks: list[TaskOut]
    distances: dict[str, float | None]
    obstacles: list[dict[str, Any]]
    params: dict[str, Any]
    capabilities: dict[str, bool]
    loop: LoopOut
    fault: FaultOut | None
    extras: dict[str, Any]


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
    """The snapshot as the `/api/state` document."""
    return json_safe({
        "scenario": snap.scenario, "t": snap.t, "dt": snap.dt, "paused": snap.paused, "finished": snap.finished,
        "speed": snap.speed, "q": snap.q, "qdot": snap.qdot,
        "ee": {"position": snap.ee_position, "rotation": snap.ee_rotation},
        "target": {"position": snap.target_position, "heading": snap.target_heading},
        "manipulability": snap.manipulability, "manipulability_bounds": list(snap.manipulability_bounds),
        "mode": snap.mode, "frozen": list(snap.frozen), "tasks": list(snap.tasks), "distances": snap.distances,
        "obstacles": list(snap.obstacles), "params": snap.params, "capabilities": snap.capabilities,
        "loop": snap.loop.__dict__, "fault": None if snap.fault is None else snap.fault.__dict__,
        "extras": snap.extras,
    })  # fmt: skip


def is_interactive(name: str) -> bool:
    return name.endswith(INTERACTIVE_KINDS)


def placement_order(stack: list[dict[str, Any]], placement: dict[str, str]) -> list[str]:
    """The stack order after moving set-based tasks to high (top) or low (below the first equality task)."""
    order = [t["name"] for t in stack]
    kinds = {t["name"]: t["kind"] for t in stack}
    for name, where in placement.items():
        if name not in order:
            raise ValueError(f"placement: unknown task {name!r}; tasks are {order}")
        order.remove(name)
        if where == "high":
            order.insert(0, name)
        else:
            first_eq = next((i for i, n in enumerate(order) if kinds[n] == "equality"), len(order) - 1)
            order.insert(first_eq + 1, name)
    return order


# ---------------------------------------------------------------------- app
def create_app(session: Session, viser_port: int, clients: Callable[[], int], *, test_hooks: bool = False) -> FastAPI:
    """The FastAPI app: `/api/*`, viser's page at `/` and its websocket forwarded to viser on loopback."""
    app = FastAPI(title="tb-demo", version="0.1.0",
                  description="Live task-priority control: state, targets, obstacles, tasks, parameters.")  # fmt: skip
    app.add_middleware(GZipMiddleware, minimum_size=2048)
    index_html = VISER_INDEX.read_text(encoding="utf-8")

    def call(op: str, **kwargs: Any) -> Any:
        try:
            return session.call(op, **kwargs)
        except ValueError as exc:
            raise HTTPException(400, str(exc)) from None
        except KeyError as exc:
            raise HTTPException(404, str(exc.args[0] if exc.args else exc)) from None
        except SessionError as exc:
            raise HTTPException(503, str(exc)) from None

    def state() -> dict[str, Any]:
        return state_of(session.snapshot)

    @app.exception_handler(RequestValidationError)
    async def validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
        # one readable message that names each bad field, plus the structured errors
        parts = [f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()]
        errors = [{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()]
        return JSONResponse({"detail": "; ".join(parts), "errors": errors}, status_code=422)

    @app.get("/", include_in_schema=False)
    def index() -> HTMLResponse:
        return HTMLResponse(index_html)

    @app.websocket("/")
    async def viser_socket(ws: WebSocket) -> None:
        """Forward the page's websocket to viser's own server on loopback, both ways, message by message."""
        offered = ws.scope.get("subprotocols", [])
        protocol = next((p for p in offered if p.startswith("viser-v")), None)
        await ws.accept(subprotocol=protocol)
        try:
            async with websockets.connect(
                f"ws://127.0.0.1:{viser_port}/", subprotocols=[protocol] if protocol else None,
                max_size=None, compression=None, open_timeout=10,
            ) as upstream:  # fmt: skip

                async def to_browser() -> None:
                    async for message in upstream:
                        if isinstance(message, bytes):
                            await ws.send_bytes(message)
                        else:
                            await ws.send_text(message)

                async def to_viser() -> None:
                    while True:
                        message = await ws.receive()
                        if message["type"] == "websocket.disconnect":
                            return
                        data = message.get("bytes")
                        await upstream.send(data if data is not None else message.get("text", ""))

                tasks = [asyncio.create_task(to_browser()), asyncio.create_task(to_viser())]
                done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
                for task in pending:
                    task.cancel()
                for task in done:  # a closed socket on either side is the normal end
                    exc = task.exception()
                    if exc is not None and not isinstance(exc, WebSocketDisconnect | websockets.ConnectionClosed):
                        log.warning("websocket forward failed: %r", exc)
        except (WebSocketDisconnect, websockets.ConnectionClosed, OSError) as exc:
            log.debug("websocket forward ended: %s", exc)
        finally:
            with contextlib.suppress(RuntimeError, WebSocketDisconnect):
                await ws.close()

    @app.get("/api/health", response_model=HealthOut)
    def health() -> dict[str, Any]:
        snap = session.snapshot
        fault = None if snap.fault is None else snap.fault.__dict__
        return json_safe({"status": "ok", "clients": clients(), "scenario": snap.scenario, "paused": snap.paused,
                          "loop": snap.loop.__dict__, "fault": fault})

    @app.get("/api/state", response_model=StateOut)
    def get_state() -> dict[str, Any]:
        return state()

    @app.get("/api/scenarios", response_model=list[ScenarioOut])
    def list_scenarios() -> list[dict[str, Any]]:
        return [{"name": n, "description": d, "interactive": is_interactive(n)} for n, d in scenarios.describe()]

    @app.post("/api/scenario", response_model=StateOut)
    def switch_scenario(body: ScenarioIn) -> dict[str, Any]:
        names = scenarios.scenario_names()
        if body.name not in names:
            raise HTTPException(422, f"name: unknown scenario {body.name!r}; scenarios are {names}")
        call("scenario", timeout=30.0, name=body.name)
        return state()

    @app.put("/api/target", response_model=StateOut)
    def put_target(body: TargetIn) -> dict[str, Any]:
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
        call("set_target", position=list(body.position), heading=body.heading, direction=direction)
        return state()

    @app.get("/api/obstacles")
    def get_obstacles() -> list[dict[str, Any]]:
        return json_safe(list(session.snapshot.obstacles))

    @app.post("/api/obstacles", status_code=201)
    def post_obstacle(body: ObstacleIn) -> dict[str, Any]:
        obstacle_id = call("add_obstacle", position=list(body.position), radius=body.radius)
        return {"id": obstacle_id, "obstacles": json_safe(list(session.snapshot.obstacles))}

    def known_obstacle(obstacle_id: str) -> None:
        ids = [str(o.get("id")) for o in session.snapshot.obstacles]
        if obstacle_id not in ids:
            raise HTTPException(404, f"id: unknown obstacle {obstacle_id!r}; obstacles are {ids}")

    @app.put("/api/obstacles/{obstacle_id}")
    def put_obstacle(obstacle_id: str, body: ObstacleMove) -> list[dict[str, Any]]:
        known_obstacle(obstacle_id)
        call("move_obstacle", id=obstacle_id, position=body.position, radius=body.radius)
        return json_safe(list(session.snapshot.obstacles))

    @app.delete("/api/obstacles/{obstacle_id}")
    def delete_obstacle(obstacle_id: str) -> list[dict[str, Any]]:
        known_obstacle(obstacle_id)
        call("remove_obstacle", id=obstacle_id)
        return json_safe(list(session.snapshot.obstacles))

    @app.put("/api/tasks", response_model=StateOut)
    def put_tasks(body: TasksIn) -> dict[str, Any]:
        order = body.order
        if body.placement:
            if order is not None:
                raise HTTPException(422, "placement: give either order or placement, not both")
            try:
                order = placement_order(list(session.snapshot.tasks), body.placement)
            except ValueError as exc:
                raise HTTPException(400, str(exc)) from None
        call("configure_tasks", order=order, enabled=body.enabled)
        return state()

    @app.put("/api/params", response_model=StateOut)
    def put_params(
        values: Annotated[dict[str, FiniteFloat | bool | str], Body(description="parameter name -> new value")],
    ) -> dict[str, Any]:
        call("set_params", values=values)
        return state()

    @app.post("/api/pause", response_model=StateOut)
    def pause() -> dict[str, Any]:
        call("pause")
        return state()

    @app.post("/api/resume", response_model=StateOut)
    def resume() -> dict[str, Any]:
        call("resume")
        return state()

    @app.post("/api/reset", response_model=StateOut)
    def reset() -> dict[str, Any]:
        call("reset")
        return state()

    @app.post("/api/step", response_model=StateOut)
    def step(body: StepIn | None = None) -> dict[str, Any]:
        call("step", timeout=30.0, n=1 if body is None else body.n)
        return state()

    @app.put("/api/speed", response_model=StateOut)
    def speed(body: SpeedIn) -> dict[str, Any]:
        call("speed", factor=body.factor)
        return state()

    @app.get("/api/trace.csv", response_class=Response)
    def get_trace() -> Response:
        columns, data = call("trace", timeout=30.0)
        name = session.snapshot.scenario
        return Response(rows_to_csv(columns, data), media_type="text/csv",
                        headers={"Content-Disposition": f'attachment; filename="{name}.csv"'})  # fmt: skip

    if test_hooks:

        @app.post("/api/test/fault", response_model=StateOut)
        def inject_fault(body: FaultIn) -> dict[str, Any]:
            """Test hook (only with test_hooks): the next `steps` control steps raise inside the step."""
            call("inject_fault", steps=body.steps)
            return state()

    return app
