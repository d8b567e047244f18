"""Per-visitor mode's API: `/api/sessions` seats, lists and ends visitors' sessions, and every `/api/...` route
of a session is served again under `/api/sessions/{session_id}/...` on that visitor's session."""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi import Path as FastAPIPath
from fastapi.responses import Response
from fastapi.routing import APIRoute

from app.api.calls import visitor_session
from app.api.models import ErrorOut, SessionIn, SessionListed, SessionOut, SessionSettingsIn, errors
from app.transport import SessionError
from app.visitors import SeatsTakenError, Visitors, VisitorSession, listed_watch_path, visit_path, watch_path
from tb_core.scenario import files as scenarios

sessions_router = APIRouter()  # included only in per-visitor mode (`create_app(visitors=...)`)
SESSION_PREFIX = "/api/sessions/{session_id}"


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
