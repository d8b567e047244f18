"""Per visitor, with the operator's token asked: who holds which key and what it opens, over real HTTP and websockets.

The operator's token opens everything; the join link only seats visitors; a session's id opens that session's page
and routes; a viewer key opens that session's watch page. A visitor is never sent the operator's token."""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import websockets.exceptions
import websockets.sync.client
from support.servers import per_visitor_app

from app.server import App
from app.visitors import JOIN, JOIN_KEY_ENV, VISIT, WATCH, check_join_key

pytestmark = pytest.mark.server

TOKEN = "operator-s3cret-token"
JOIN_KEY = "kept-across-restarts_0123"  # given, as --join-key gives it: the join link stays the same


@pytest.fixture(scope="module")
def served() -> Iterator[tuple[App, httpx.Client]]:
    with per_visitor_app(token=TOKEN, max_sessions=3, join_key=JOIN_KEY) as served:
        yield served


@pytest.fixture
def anon(served: tuple[App, httpx.Client]) -> Iterator[httpx.Client]:
    """A client that holds no token: a visitor's browser."""
    app, _ = served
    with httpx.Client(base_url=app.base_url.rstrip("/"), timeout=60.0, follow_redirects=False) as client:
        yield client


def _seated(operator: httpx.Client) -> int:
    return len(operator.get("/api/sessions").json())


def test_the_join_link_seats_a_visitor_and_never_hands_out_the_token(
    served: tuple[App, httpx.Client], anon: httpx.Client
) -> None:
    """The join link the server prints seats a visitor and redirects it to its own page; neither the redirect, its
    page nor any cookie carries the operator's token; a wrong join key is 404 and seats nobody; `/` without the token
    stays 401."""
    app, operator = served
    assert app.join_url is not None and TOKEN not in app.join_url
    assert app.join_url.endswith(JOIN + JOIN_KEY)  # the key it was given, not a new one
    join = app.join_url.removeprefix(app.base_url.rstrip("/"))
    before = _seated(operator)
    seat = anon.get(join)
    assert seat.status_code == 303, seat.text
    page_path = seat.headers["location"]
    assert page_path.startswith(VISIT) and "token" not in page_path and "set-cookie" not in seat.headers
    page = anon.get(page_path)
    assert page.status_code == 200 and TOKEN not in page.text and "set-cookie" not in page.headers
    assert _seated(operator) == before + 1
    assert anon.get("/join/" + secrets.token_urlsafe(16)).status_code == 404
    assert anon.get("/").status_code == 401
    assert _seated(operator) == before + 1
    operator.delete("/api/sessions/" + page_path.removeprefix(VISIT))


def test_a_sessions_id_opens_its_own_routes_and_nothing_else(
    served: tuple[App, httpx.Client], anon: httpx.Client
) -> None:
    """With only its id a visitor reads and drives its session (state, target, its stream and its page's
    websockets) and can end it; the shared session's routes, the listing, creating a session and a guessed id stay
    closed (401, 401, 401, 404) and change nothing."""
    app, operator = served
    a = operator.post("/api/sessions", json={"scenario": "lwr-teleop"}).json()["id"]
    b = operator.post("/api/sessions", json={"scenario": "lwr-teleop"}).json()["id"]
    assert anon.get(f"/api/sessions/{a}/state").status_code == 200
    assert anon.put(f"/api/sessions/{a}/target", json={"position": [0.3, 0.4, 0.3]}).status_code == 200
    assert anon.get(f"/api/sessions/{a}/state").json()["target_position"] == [0.3, 0.4, 0.3]
    assert operator.get(f"/api/sessions/{b}/state").json()["target_position"] != [0.3, 0.4, 0.3]
    shared_before = operator.get("/api/state").json()["target_position"]
    assert anon.get("/api/state").status_code == 401
    assert anon.put("/api/target", json={"position": [0.3, 0.4, 0.3]}).status_code == 401
    assert anon.get("/api/sessions").status_code == 401
    assert anon.post("/api/sessions", json={"scenario": "lwr-teleop"}).status_code == 401
    assert operator.get("/api/state").json()["target_position"] == shared_before
    guess = secrets.token_urlsafe(16)
    assert anon.put(f"/api/sessions/{guess}/target", json={"position": [0.3, 0.4, 0.3]}).status_code == 404
    ws_base = app.base_url.replace("http://", "ws://").rstrip("/")
    with websockets.sync.client.connect(f"{ws_base}/api/sessions/{a}/stream", open_timeout=20) as ws:
        ws.send(json.dumps({"rate": 20}))
        ws.send(json.dumps({"seq": 3, "position": [0.35, 0.45, 0.25]}))
        deadline = time.monotonic() + 20.0
        while json.loads(ws.recv(timeout=20.0)).get("seq") != 3:
            assert time.monotonic() < deadline
    with websockets.sync.client.connect(
        f"{ws_base}{VISIT}{a}", subprotocols=["viser-v1.1.1"], open_timeout=20, origin=app.base_url.rstrip("/")
    ) as ws:
        assert isinstance(ws.recv(timeout=20), bytes)  # viser's first message: the page's websocket is open
    with pytest.raises(websockets.exceptions.InvalidStatus) as refused:
        websockets.sync.client.connect(f"{ws_base}/api/stream", open_timeout=20)
    assert refused.value.response.status_code == 401
    assert anon.delete(f"/api/sessions/{a}").status_code == 204
    assert operator.get(f"/api/sessions/{b}/state").status_code == 200
    operator.delete(f"/api/sessions/{b}")


def test_a_share_link_carries_only_its_viewer_key(served: tuple[App, httpx.Client], anon: httpx.Client) -> None:
    """The share link of a session holds its viewer key and no token; it opens the watch page, while the viewer key
    opens no API route (404: it is not the session's id)."""
    app, operator = served
    created = operator.post("/api/sessions", json={"scenario": "lwr-teleop"}).json()
    session = app.visitors.get(created["id"]) if app.visitors is not None else None
    assert session is not None
    link = app.ui.share_link(session)  # type: ignore[union-attr]  # per visitor, the UI is the VisitorPages
    assert link == WATCH + session.viewer_key and "token" not in link
    page = anon.get(link)
    assert page.status_code == 200 and TOKEN not in page.text and "set-cookie" not in page.headers
    assert anon.get(f"/api/sessions/{session.viewer_key}/state").status_code == 404
    operator.delete(f"/api/sessions/{created['id']}")


def test_a_join_key_too_short_or_not_url_safe_is_refused_without_repeating_it() -> None:
    """`check_join_key` accepts 16 to 128 URL-safe characters; a shorter key, or one with a character outside
    A-Z a-z 0-9 - _, is a ValueError naming the length or the character's position, never the whole key."""
    assert check_join_key(JOIN_KEY) == JOIN_KEY
    short = "s3cr3t-but-short"[:12]
    with pytest.raises(ValueError, match="12 characters, it needs 16 to 128") as too_short:
        check_join_key(short)
    assert short not in str(too_short.value)
    slashed = "abc/defghijklmnopqrst"
    with pytest.raises(ValueError, match=r"character 4 of 21 \('/'\) is not URL-safe") as not_safe:
        check_join_key(slashed)
    assert slashed not in str(not_safe.value)
    with pytest.raises(ValueError, match="200 characters"):
        check_join_key("a" * 200)


def test_serve_refuses_a_bad_join_key_from_the_flag_or_the_environment(tmp_path: Path) -> None:
    """`tb-demo serve --join-key` and $TB_DEMO_JOIN_KEY: a bad key exits 2 before any loop starts, with a message
    that names where it came from and what is wrong, and does not repeat the key."""
    repo = Path(__file__).resolve().parents[2]
    env = os.environ | {"PYTHONPATH": str(repo)}
    base = [sys.executable, "-m", "app.cli", "serve", "--sessions", "per-visitor", "--port", "1"]
    flag = subprocess.run(
        [*base, "--join-key", "tooshortkey"], capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path
    )
    assert flag.returncode == 2, flag.stderr
    assert f"--join-key (or {JOIN_KEY_ENV}): 11 characters" in flag.stderr and "tooshortkey" not in flag.stderr
    bad = "a-key-with spaces-in-it"
    environ = subprocess.run(
        base, capture_output=True, text=True, timeout=120, env=env | {JOIN_KEY_ENV: bad}, cwd=tmp_path
    )
    assert environ.returncode == 2, environ.stderr
    assert "character 11 of 23 (' ') is not URL-safe" in environ.stderr and bad not in environ.stderr
