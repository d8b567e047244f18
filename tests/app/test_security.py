"""Access control over real HTTP: Host, Origin (CSRF), token, body type and size, headers, the websocket."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest
import websockets.sync.client
from websockets.exceptions import InvalidStatus

from app.access import MAX_BODY, AccessPolicy
from app.server import App, free_port

TOKEN = "s3cret-token"
ALLOWED = "http://console.example"


@pytest.fixture(scope="module")
def guarded() -> Iterator[App]:
    """A server on loopback that asks a token (given explicitly), answers to robot.local and lets one origin in."""
    port = free_port()
    policy = AccessPolicy.for_bind(
        "127.0.0.1", port, token=TOKEN, allowed_hosts=["robot.local"], allow_origins=[ALLOWED]
    )
    app = App("127.0.0.1", port, "usm-teleop", policy=policy)
    app.start()
    try:
        yield app
    finally:
        app.stop()


@pytest.fixture
def anon(guarded: App) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=guarded.base_url.rstrip("/"), timeout=20.0) as client:
        yield client


@pytest.fixture
def authed(guarded: App) -> Iterator[httpx.Client]:
    with httpx.Client(
        base_url=guarded.base_url.rstrip("/"), timeout=20.0, headers={"authorization": f"Bearer {TOKEN}"}
    ) as client:
        yield client


def test_policy_asks_a_token_off_loopback_only() -> None:
    """Binding to every interface generates a token; loopback asks none unless given; --no-token opts out; a
    token with --no-token, or an empty token, is refused."""
    assert AccessPolicy.for_bind("127.0.0.1", 1).token is None
    wild = AccessPolicy.for_bind("0.0.0.0", 1)
    assert wild.token is not None and len(wild.token) >= 20
    assert wild.token != AccessPolicy.for_bind("0.0.0.0", 1).token
    assert AccessPolicy.for_bind("0.0.0.0", 1, no_token=True).token is None
    assert AccessPolicy.for_bind("::1", 1, token="x").token == "x"
    for kwargs in ({"token": "x", "no_token": True}, {"token": ""}):
        with pytest.raises(ValueError, match="token"):
            AccessPolicy.for_bind("0.0.0.0", 1, **kwargs)  # type: ignore[arg-type]


def test_missing_or_wrong_token_gets_401_and_changes_nothing(anon: httpx.Client, authed: httpx.Client) -> None:
    """Without a token or with a wrong one every API route but health is 401 and the target does not move; health
    answers without one."""
    before = authed.get("/api/state").json()["target_position"]
    for headers in ({}, {"authorization": "Bearer wrong"}, {"authorization": f"Basic {TOKEN}"}):
        r = anon.put("/api/target", json={"position": [1.1, 1.2]}, headers=headers)
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer", r.text
        assert anon.get("/api/state", headers=headers).status_code == 401
        assert anon.post("/api/reset", headers=headers).status_code == 401
    assert anon.get("/api/health").status_code == 200
    assert authed.get("/api/state").json()["target_position"] == before


def test_right_token_works(authed: httpx.Client, anon: httpx.Client) -> None:
    """The bearer token, or the same token as ?token=, lets a command through and it is applied."""
    r = authed.put("/api/target", json={"position": [1.3, 1.4]})
    assert r.status_code == 200, r.text
    assert r.json()["target_position"][:2] == pytest.approx([1.3, 1.4])
    r = anon.put(f"/api/target?token={TOKEN}", json={"position": [1.5, 1.4]})
    assert r.status_code == 200 and r.json()["target_position"][:2] == pytest.approx([1.5, 1.4])


def test_cross_origin_simple_post_changes_nothing(authed: httpx.Client) -> None:
    """A "simple" cross-site POST (another page's form: text/plain or no body) is 403 and pauses or resets
    nothing, even if it carried the token; the server's own origin and the allowed one pass."""
    authed.post("/api/resume")
    t0 = authed.get("/api/state").json()["t"]
    for headers in (
        {"origin": "http://evil.example"},
        {"origin": "null"},
        {"origin": "http://evil.example", "content-type": "text/plain"},
    ):
        assert authed.post("/api/pause", headers=headers).status_code == 403
        assert authed.post("/api/reset", headers=headers, content=b"x").status_code == 403
    state = authed.get("/api/state").json()
    assert not state["paused"] and state["t"] >= t0
    own = authed.base_url.scheme + "://" + authed.base_url.netloc.decode()
    assert authed.post("/api/pause", headers={"origin": own}).json()["paused"]
    assert not authed.post("/api/resume", headers={"origin": ALLOWED}).json()["paused"]


def test_only_json_bodies_of_at_most_1_mib(authed: httpx.Client) -> None:
    """A form or text body is 415; a body over 1 MiB is 413, declared or chunked, and nothing changes."""
    before = authed.get("/api/state").json()["target_position"]
    r = authed.put("/api/target", content=b'{"position": [1, 1]}', headers={"content-type": "text/plain"})
    assert r.status_code == 415 and "application/json" in r.json()["detail"]
    r = authed.put("/api/target", content=b"position=1", headers={"content-type": "application/x-www-form-urlencoded"})
    assert r.status_code == 415
    big = b'{"position": [1, 1], "pad": "' + b"x" * MAX_BODY + b'"}'
    r = authed.put("/api/target", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413, r.text

    def chunks() -> Iterator[bytes]:
        for _ in range(20):
            yield b" " * 100_000

    r = authed.put("/api/target", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413
    assert authed.get("/api/state").json()["target_position"] == before


def test_foreign_host_gets_400(anon: httpx.Client, guarded: App) -> None:
    """A Host the server does not answer to (DNS rebinding) is 400; its address, localhost and --allowed-host
    names are served."""
    assert anon.get("/api/health", headers={"host": "evil.example"}).status_code == 400
    assert anon.get("/", headers={"host": f"attacker.example:{guarded.port}"}).status_code == 400
    for host in (f"localhost:{guarded.port}", f"127.0.0.1:{guarded.port}", "robot.local"):
        assert anon.get("/api/health", headers={"host": host}).status_code == 200, host


def test_headers_cors_and_docs(anon: httpx.Client, authed: httpx.Client) -> None:
    """Every answer says nosniff and forbids framing; CORS headers go to the allowed origin only; /docs loads
    nothing from another site."""
    for r in (anon.get("/api/health"), anon.get("/api/state"), anon.get("/docs")):
        assert r.headers["x-content-type-options"] == "nosniff"
        assert "frame-ancestors 'none'" in r.headers["content-security-policy"]
    assert (
        "access-control-allow-origin" not in authed.get("/api/state", headers={"origin": "http://evil.example"}).headers
    )
    assert authed.get("/api/state", headers={"origin": ALLOWED}).headers["access-control-allow-origin"] == ALLOWED
    docs = anon.get("/docs").text
    assert "/api/target" in docs and "<script" not in docs and "cdn" not in docs.lower()


def test_page_needs_the_token_and_sets_the_websocket_cookie(anon: httpx.Client, guarded: App) -> None:
    """The page without a token is 401; with ?token= it is served with an HttpOnly SameSite=Strict cookie that the
    websocket accepts; a websocket with no token or a foreign Origin is refused."""
    assert anon.get("/").status_code == 401
    page = anon.get(f"/?token={TOKEN}")
    assert page.status_code == 200 and "<html" in page.text[:200].lower()
    cookie = page.headers["set-cookie"]
    assert cookie.startswith(f"{guarded.policy.cookie}={TOKEN}") and "HttpOnly" in cookie and "Strict" in cookie
    ws_url = guarded.base_url.replace("http://", "ws://")
    for kwargs, status in (
        ({}, 401),
        ({"additional_headers": {"cookie": f"{guarded.policy.cookie}=nope"}}, 401),
        ({"additional_headers": {"cookie": f"{guarded.policy.cookie}={TOKEN}"}, "origin": "http://evil.example"}, 403),
    ):
        with pytest.raises(InvalidStatus) as refused:
            websockets.sync.client.connect(ws_url, subprotocols=["viser-v1.1.1"], open_timeout=10, **kwargs)
        assert refused.value.response.status_code == status
    with websockets.sync.client.connect(
        ws_url,
        subprotocols=["viser-v1.1.1"],
        open_timeout=10,
        additional_headers={"cookie": f"{guarded.policy.cookie}={TOKEN}"},
        origin=guarded.base_url.rstrip("/"),
    ) as ws:
        assert isinstance(ws.recv(timeout=10), bytes)
