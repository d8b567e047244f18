"""How a route reaches its session: the `SessionDep` dependency (the shared session, or a visitor's by the id in the
path), its commands with the loop's errors as HTTP errors, and the 422 of a malformed request."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from app.session_like import SessionLike
from app.transport import Applied, SessionError
from app.visitors import Visitors, VisitorSession
from tb_core.scenario.schema import describe_errors


async def get_session(request: Request) -> SessionLike:
    """The session a request is for: a visitor's by the id in its path (`/api/sessions/{session_id}/...`), else the
    shared one (async: a plain lookup needs no worker thread)."""
    session_id = request.path_params.get("session_id")
    if session_id is None:
        return request.app.state.session
    return visitor_session(request, session_id)


def visitor_session(request: Request, session_id: str) -> VisitorSession:
    """The visitor session `session_id` names, or 404."""
    visitors: Visitors | None = request.app.state.visitors
    session = None if visitors is None else visitors.get(session_id)
    if session is None:  # unknown, closed, reaped, or another visitor's guessed: the same answer for each
        raise HTTPException(404, "session_id: no such session")
    return session


SessionDep = Annotated[SessionLike, Depends(get_session)]


def command(session: SessionLike, op: str, **kwargs: Any) -> Applied:
    """`session.command`, with its errors as HTTP errors: rejected 400, unknown 404, loop gone or late 503."""
    try:
        return session.command(op, **kwargs)
    except ValueError as exc:
        raise HTTPException(400, str(exc)) from None
    except KeyError as exc:
        raise HTTPException(404, str(exc.args[0] if exc.args else exc)) from None
    except SessionError as exc:
        raise HTTPException(503, str(exc)) from None


def call(session: SessionLike, op: str, **kwargs: Any) -> Any:
    """`command(...).value`: the command's result."""
    return command(session, op, **kwargs).value


async def validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
    """One readable message that names each bad field, plus the structured errors."""
    errors = [{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()]
    return JSONResponse({"detail": describe_errors(exc.errors()), "errors": errors}, status_code=422)
