"""The page's URLs in per-visitor mode: `/` (with the operator's token) and `/join/{join key}` (the link to give
visitors) seat a new visitor and send the browser to its own `/visit/{id}`; `/watch/{viewer key}` is a share
link's. With every seat taken, `/` and the join link answer 503 with a page that offers the sessions whose owners
let visitors watch them. Each URL's websocket goes to viser under the same path, which tells viser's side
(app/ui/visitor_pages.py) whose page it is. A reload returns to the same session; a new tab opened on `/` gets a
new one. Each path's own key opens it (app/access.py): a visitor never needs the operator's token.
"""

from __future__ import annotations

import hmac
import html
import urllib.parse

from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from app.transport import SessionError
from app.viser_proxy import forward_to_viser
from app.visitors import JOIN, VISIT, WATCH, SeatsTakenError, Visitors, visit_path
from tb_core.scenario import files as scenarios

router = APIRouter()

RETRY_AFTER_S = 60  # a seat frees when a visitor leaves or idles out; a minute is a fair first guess


def _html_page(title: str, body: str, status: int, headers: dict[str, str] | None = None) -> HTMLResponse:
    """A plain page around `body` (HTML, escaped by the caller)."""
    page = (
        f"<!doctype html><html><head><meta charset=utf-8><title>tb-demo: {html.escape(title)}</title></head>"
        f"<body style='font-family:sans-serif;max-width:40em;margin:4em auto'><h1>{html.escape(title)}</h1>"
        f"{body}</body></html>"
    )
    return HTMLResponse(page, status_code=status, headers=headers)


def _notice(title: str, text: str, status: int, headers: dict[str, str] | None = None) -> HTMLResponse:
    """A plain page that says what happened and what to do: never a hung page."""
    body = f"<p>{html.escape(text)}</p><p><a href='/'>Start a session of your own</a></p>"
    return _html_page(title, body, status, headers)


def _duration(seconds: float) -> str:
    minutes = int(seconds // 60)
    if minutes < 1:
        return f"{seconds:.0f} s"
    return f"{minutes} min" if minutes < 60 else f"{minutes // 60} h {minutes % 60} min"


def _full_server(request: Request) -> HTMLResponse:
    """Every seat is taken: 503 with Retry-After (API clients wait on it), and a page that says how many seats there
    are, when to try again, and which sessions may be watched meanwhile (only those whose owners opted in)."""
    visitors = _visitors(request)
    seats = visitors.max_sessions
    again = request.url.path + (f"?{request.url.query}" if request.url.query else "")  # the token or key it came with
    listed = visitors.watchable()
    if listed:
        items = "".join(
            f"<li><a href='{html.escape(w.path)}'>{html.escape(w.scenario)}</a>: running for "
            f"{_duration(w.running_s)}, {w.watchers} watching</li>"
            for w in listed
        )
        offer = f"<p>Meanwhile, watch a session whose owner lets visitors watch it:</p><ul id=watchable>{items}</ul>"
    else:
        offer = "<p id=watchable>No session can be watched meanwhile: none of their owners has allowed it.</p>"
    body = (
        f"<p>This server runs {seats} sessions at a time, one per visitor, and all {seats} seats are taken. A seat "
        f"frees when a visitor leaves or stays idle: try again in a minute.</p>{offer}"
        f"<p><a href='{html.escape(again)}'>Try again</a></p>"
    )
    return _html_page("Every seat is taken", body, 503, {"Retry-After": str(RETRY_AFTER_S)})


def _visitors(request: Request) -> Visitors:
    return request.app.state.visitors


@router.get("/", include_in_schema=False)
def new_visitor(request: Request, scenario: str | None = None) -> Response:
    """Seat a new visitor on `scenario` (the server's default without one) and send it to its page, the operator's
    token kept in the URL as the server printed it."""
    token = request.query_params.get("token")
    return _seat(request, scenario, "" if token is None else f"?token={urllib.parse.quote(token, safe='')}")


@router.get(JOIN + "{join_key}", include_in_schema=False)
def join(join_key: str, request: Request, scenario: str | None = None) -> Response:
    """As `/`, for a visitor who holds the join key and not the operator's token: its page is reached by its own
    id alone."""
    if not hmac.compare_digest(join_key.encode(), _visitors(request).join_key.encode()):
        return _notice("This link is not valid", "Ask whoever runs this server for its visitor link.", 404)
    return _seat(request, scenario, "")


def _seat(request: Request, scenario: str | None, query: str) -> Response:
    name = scenario or request.app.state.scenario
    if name not in scenarios.scenario_names():
        return _notice(
            "Unknown scenario", f"scenario {name!r} is not one of {', '.join(scenarios.scenario_names())}", 404
        )
    try:
        session = _visitors(request).create(name, claim=True)
    except SeatsTakenError:
        return _full_server(request)
    except SessionError as exc:
        return _notice(
            "The session did not start", f"{exc}; try again in a minute", 503, {"Retry-After": str(RETRY_AFTER_S)}
        )
    return RedirectResponse(visit_path(session) + query, status_code=303)


def _page(request: Request, found: bool) -> HTMLResponse:
    if not found:
        return _notice("This session has ended", "It was closed, or left idle too long, or the link is wrong.", 404)
    return HTMLResponse(request.app.state.index_html)


@router.get(VISIT + "{session_id}", include_in_schema=False)
def visit(session_id: str, request: Request) -> HTMLResponse:
    return _page(request, _visitors(request).get(session_id) is not None)


@router.get(WATCH + "{viewer_key}", include_in_schema=False)
def watch(viewer_key: str, request: Request) -> HTMLResponse:
    return _page(request, _visitors(request).watched(viewer_key) is not None)


@router.websocket(VISIT + "{session_id}")
async def visit_socket(ws: WebSocket, session_id: str) -> None:
    await forward_to_viser(ws, VISIT + session_id)


@router.websocket(WATCH + "{viewer_key}")
async def watch_socket(ws: WebSocket, viewer_key: str) -> None:
    await forward_to_viser(ws, WATCH + viewer_key)
