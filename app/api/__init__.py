"""The HTTP API (FastAPI) and the page: one public port serves viser's client, its websocket and `/api/*`.

Every change goes through `SessionLike.command`, which waits for the loop to apply it at its next step boundary: a
value the simulation rejects comes back as a 400 naming it, a malformed body as a 422 naming the field, and in both
cases nothing changed. An applied command's answer carries `X-Applied-Step`, the first step that ran with it, and is
read from the session's state block after that step; reads (`GET /api/state`, health) never reach the loop.

The package: `models` (bodies and answers), `routes` (the routes on a session), `calls` (how a route reaches its
session), `checks` (a request against the session's state), `state_document` (`/api/state`, rendered once per
snapshot), `sessions` (per-visitor mode's routes) and `docs` (the reference page); `create_app` assembles them.
"""

from __future__ import annotations

from collections.abc import Callable

from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.middleware.gzip import GZipMiddleware

from app import viser_proxy, visitor_routes
from app.access import AccessMiddleware, AccessPolicy
from app.api import docs, routes, sessions
from app.api.calls import validation_error
from app.session_like import SessionLike
from app.viser_proxy import VISER_INDEX
from app.visitors import Visitors


def create_app(
    session: SessionLike,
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
    app.include_router(routes.router)
    app.include_router(docs.router)
    if test_hooks:
        app.include_router(routes.test_hooks_router)
    if visitors is not None:
        app.include_router(sessions.sessions_router)
        app.include_router(sessions.scoped_routes(routes.router))
    if policy.allow_origins:  # no CORS headers at all unless an origin is named
        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(policy.allow_origins),
            allow_methods=["*"],
            allow_headers=["authorization", "content-type"],
        )
    app.add_middleware(AccessMiddleware, policy=policy)  # outermost: before anything reads the request
    return app
