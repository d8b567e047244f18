"""A full per-visitor server over real HTTP: the 503 page offers, by watch-only links of their own, the sessions whose
owners let visitors watch them, and no other; watching takes no seat and is not the owner's activity."""

from __future__ import annotations

import http.client
import re
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from support.servers import per_visitor_app
from support.viser_page import page_messages, page_socket

from app.server import App
from app.ui.page import UI
from app.ui.visitor_pages import VisitorPages, connection_path
from app.visitor_routes import RETRY_AFTER_S
from app.visitors import REAP_PERIOD, VISIT, WATCH

pytestmark = pytest.mark.server

SEATS = 2
TOKEN = "operator-full-server-token"
WATCH_LINK = re.compile(r"href='(/watch/[^']*)'")


@pytest.fixture(scope="module")
def served() -> Iterator[tuple[App, httpx.Client]]:
    """A per-visitor server with SEATS seats that asks the operator's token, and the operator's client."""
    with per_visitor_app(token=TOKEN, max_sessions=SEATS) as served_app:
        yield served_app


@pytest.fixture
def operator(served: tuple[App, httpx.Client]) -> Iterator[httpx.Client]:
    """The operator's client, with every visitor session closed after the test."""
    app, client = served
    yield client
    assert app.visitors is not None
    for session_id in app.visitors.ids():
        app.visitors.close(session_id)


@pytest.fixture
def anon(served: tuple[App, httpx.Client]) -> Iterator[httpx.Client]:
    """A visitor's client: no token, only the join link the server prints."""
    app, _ = served
    with httpx.Client(base_url=app.base_url.rstrip("/"), timeout=60.0, follow_redirects=False) as client:
        yield client


def _join(app: App) -> str:
    assert app.join_url is not None
    return app.join_url.removeprefix(app.base_url.rstrip("/"))


def _fill(operator: httpx.Client, listed: int) -> list[dict[str, Any]]:
    """Take every seat through the API, the first `listed` sessions watchable when the server is full."""
    created = []
    for i in range(SEATS):
        r = operator.post("/api/sessions", json={"scenario": "lwr-teleop", "watchable_when_full": i < listed})
        assert r.status_code == 201, r.text
        created.append(r.json())
    return created


def _full_page(client: httpx.Client, path: str) -> tuple[str, list[str]]:
    """The page a visitor gets on `path` with every seat taken (503 with Retry-After), and the watch links on it."""
    r = client.get(path)
    assert r.status_code == 503, r.text
    assert r.headers["retry-after"] == str(RETRY_AFTER_S)
    return r.text, WATCH_LINK.findall(r.text)


def test_the_full_page_lists_only_the_opted_in_session_whose_link_opens_it_while_full(
    served: tuple[App, httpx.Client], operator: httpx.Client, anon: httpx.Client
) -> None:
    """With every seat taken, a visitor on the join link gets 503 + Retry-After and a page naming the seats and
    listing exactly the opted-in session's listed link (never its share link, nor anything of the other session);
    that link opens its page (200) without the token, and the server is still full afterwards: no seat taken."""
    app, _ = served
    assert app.visitors is not None
    listed, unlisted = _fill(operator, listed=1)
    assert listed["watchable_when_full"] and listed["listed_watch"].startswith(WATCH)
    assert not unlisted["watchable_when_full"] and unlisted["listed_watch"] is None
    text, links = _full_page(anon, _join(app))
    assert f"all {SEATS} seats are taken" in text and "try again in a minute" in text
    assert links == [listed["listed_watch"]]
    for secret in (listed["id"], listed["watch"], unlisted["id"], unlisted["watch"], TOKEN):
        assert secret not in text
    assert "lwr-teleop" in text and "0 watching" in text
    page = anon.get(links[0])
    assert page.status_code == 200 and "<html" in page.text.lower()
    assert sorted(app.visitors.ids()) == sorted([listed["id"], unlisted["id"]])
    assert _full_page(anon, _join(app))[1] == links  # still full, still listed
    assert _full_page(operator, "/")[1] == links  # the operator's `/` gets the same offer


def test_with_no_session_opted_in_the_page_says_so(operator: httpx.Client, anon: httpx.Client, served: Any) -> None:
    """No owner opted in: the full page lists no link and says that nothing can be watched."""
    _fill(operator, listed=0)
    text, links = _full_page(anon, _join(served[0]))
    assert links == [] and "No session can be watched" in text


def test_opting_out_removes_the_session_and_revokes_its_listed_link(
    served: tuple[App, httpx.Client], operator: httpx.Client, anon: httpx.Client
) -> None:
    """PATCH watchable_when_full false: the session leaves the full page and its listed link answers 404, while its
    share link still opens it; opting in again lists a new link."""
    app, _ = served
    a, _ = _fill(operator, listed=0)
    r = operator.patch(f"/api/sessions/{a['id']}", json={"watchable_when_full": True})
    assert r.status_code == 200 and r.json()["watchable_when_full"], r.text
    first = r.json()["listed_watch"]
    assert _full_page(anon, _join(app))[1] == [first]
    r = operator.patch(f"/api/sessions/{a['id']}", json={"watchable_when_full": False})
    assert r.status_code == 200 and r.json() == {**a, "watchable_when_full": False, "listed_watch": None}
    text, links = _full_page(anon, _join(app))
    assert links == [] and "No session can be watched" in text
    assert anon.get(first).status_code == 404
    assert anon.get(a["watch"]).status_code == 200
    again = operator.patch(f"/api/sessions/{a['id']}", json={"watchable_when_full": True}).json()["listed_watch"]
    assert again != first and _full_page(anon, _join(app))[1] == [again]
    assert operator.get(f"/api/sessions/{a['id']}").json()["listed_watch"] == again


@pytest.mark.parametrize(
    "body, named",
    [
        ({"watchable_when_full": "yes"}, ("watchable_when_full", "got 'yes'")),
        ({"watchable_when_full": 1}, ("watchable_when_full", "got 1")),
        ({"watchable_when_full": None}, ("watchable_when_full", "got None")),
        ({}, ("watchable_when_full", "required")),
        ({"watchable_when_full": True, "watchable": True}, ("body.watchable:", "not permitted")),
    ],
)
def test_a_bad_flag_is_refused_naming_it_and_changes_nothing(
    operator: httpx.Client, served: tuple[App, httpx.Client], body: dict[str, Any], named: tuple[str, str]
) -> None:
    """A flag that is not a JSON boolean, a missing one or an unknown field: 422 naming the field and what came;
    the session stays unlisted, and POST /api/sessions with such a flag seats nobody."""
    app, _ = served
    assert app.visitors is not None
    sid = operator.post("/api/sessions", json={"scenario": "lwr-teleop"}).json()["id"]
    r = operator.patch(f"/api/sessions/{sid}", json=body)
    assert r.status_code == 422 and all(n in r.json()["detail"] for n in named), r.text
    assert operator.get(f"/api/sessions/{sid}").json()["watchable_when_full"] is False
    if body:  # an empty body is a valid POST (the flag defaults to false)
        r = operator.post("/api/sessions", json={"scenario": "lwr-teleop", **body})
        assert r.status_code == 422 and all(n in r.json()["detail"] for n in named), r.text
        assert app.visitors.ids() == [sid]


def test_an_unknown_session_cannot_be_listed(operator: httpx.Client, anon: httpx.Client) -> None:
    """PATCH and GET of a session id nobody was given: 404, with the token or without."""
    for client in (operator, anon):
        assert client.patch("/api/sessions/nosuchid", json={"watchable_when_full": True}).status_code == 404
        assert client.get("/api/sessions/nosuchid").status_code == 404


def test_the_flag_is_documented(operator: httpx.Client) -> None:
    """The OpenAPI schema has GET and PATCH /api/sessions/{session_id}, the flag as a boolean in both bodies and the
    session's answer, and the listed link."""
    doc = operator.get("/openapi.json").json()
    assert {"get", "patch", "delete"} <= set(doc["paths"]["/api/sessions/{session_id}"])
    schemas = doc["components"]["schemas"]
    for model in ("SessionIn", "SessionSettingsIn", "SessionOut"):
        assert schemas[model]["properties"]["watchable_when_full"]["type"] == "boolean", model
    assert "watchable_when_full" in schemas["SessionSettingsIn"]["required"]
    assert "listed_watch" in schemas["SessionOut"]["properties"]


def test_the_full_page_escapes_what_it_echoes(served: tuple[App, httpx.Client], operator: httpx.Client) -> None:
    """A query holding quotes and markup comes back in the page's "try again" link escaped, never as markup."""
    app, _ = served
    _fill(operator, listed=1)
    conn = http.client.HTTPConnection("127.0.0.1", app.port, timeout=60)
    try:
        conn.request("GET", f"/?token={TOKEN}&x='><b>injected</b>")
        r = conn.getresponse()
        text = r.read().decode()
    finally:
        conn.close()
    assert r.status == 503, text
    assert "<b>injected" not in text and "&#x27;&gt;&lt;b&gt;injected&lt;/b&gt;" in text


def _page_on(app: App, path: str) -> UI:
    """The page viser built for the connection on `path`."""
    pages: VisitorPages = app.ui  # type: ignore[assignment]
    deadline = time.monotonic() + 60.0
    while True:
        for client in list(app.viser.get_clients().values()):
            ui = pages.page(client.client_id) if connection_path(app.viser, client) == path else None
            if ui is not None:
                return ui
        assert time.monotonic() < deadline, f"no page on {path}"
        time.sleep(0.1)


@pytest.mark.slow
def test_a_listed_watcher_takes_no_seat_and_does_not_keep_the_session(
    served: tuple[App, httpx.Client], operator: httpx.Client, anon: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A page open on the listed link counts as 1 watching on the full page and takes no seat; neither it nor its
    calls into the loop (its hierarchy inspector, live) reset the session's idle time, and it does not keep the
    session past the idle timeout (2 s here): the reaper closes it with the watcher's page still open, freeing the
    seat."""
    app, _ = served
    visitors = app.visitors
    assert visitors is not None
    a, b = _fill(operator, listed=1)
    session = visitors.get(a["id"])
    assert session is not None
    page = app.base_url.replace("http://", "ws://").rstrip("/") + a["listed_watch"]
    with page_socket(page):
        deadline = time.monotonic() + 60.0
        while session.watchers == 0:
            assert time.monotonic() < deadline, "the watcher's page never opened"
            time.sleep(0.1)
        assert session.owner_pages == 0 and len(visitors.ids()) == SEATS
        assert "1 watching" in _full_page(anon, _join(app))[0]
        seen = session.last_seen  # when its owner last did something
        ui = _page_on(app, a["listed_watch"])
        ui.hierarchy.live.value = True  # the watcher inspects the stack: calls into the owner's loop
        deadline = time.monotonic() + 30.0
        while not ui.hierarchy.view["levels"]:
            assert time.monotonic() < deadline, "the watcher's page never read the hierarchy"
            time.sleep(0.1)
        assert session.last_seen == seen, "the watcher's page or calls counted as the owner's activity"
        assert session.idle_s(time.monotonic()) > 0.0
        operator.get(f"/api/sessions/{b['id']}/state")  # b, used, stays
        monkeypatch.setattr(visitors, "idle_timeout", 2.0)
        deadline = time.monotonic() + 2.0 + REAP_PERIOD + 5.0
        while a["id"] in visitors.ids():
            assert time.monotonic() < deadline, "a watcher kept the session past the idle timeout"
            operator.get(f"/api/sessions/{b['id']}/state")
            time.sleep(0.2)
        assert b["id"] in visitors.ids()
        assert anon.get(_join(app)).status_code == 303  # the seat is free again, the watcher's page still open


def test_a_watch_key_with_any_character_is_a_plain_404(anon: httpx.Client) -> None:
    """A `/watch/` key holding non-ASCII characters is a wrong key like any other (404 page), not a server error."""
    for key in ("%C3%A9t%C3%A9", "%E2%9C%93" * 8):
        r = anon.get(WATCH + key)
        assert r.status_code == 404 and "has ended" in r.text, (key, r.status_code)


def test_the_owner_page_shows_the_flag_set_through_the_api(
    served: tuple[App, httpx.Client], operator: httpx.Client
) -> None:
    """PATCH watchable_when_full on a session whose owner's page is open: the page's "Let visitors watch when the
    server is full" checkbox takes the new value, and the page's websocket receives that value for it, both ways
    (set, then cleared), each within 10 s."""
    app, _ = served
    a = operator.post("/api/sessions", json={"scenario": "lwr-teleop"}).json()
    page = app.base_url.replace("http://", "ws://").rstrip("/") + VISIT + a["id"]
    with page_socket(page) as ws:
        ui = _page_on(app, VISIT + a["id"])
        assert ui.share is not None
        checkbox = ui.share.let_watch
        assert checkbox.value is False
        for flag in (True, False):
            r = operator.patch(f"/api/sessions/{a['id']}", json={"watchable_when_full": flag})
            assert r.status_code == 200 and r.json()["watchable_when_full"] is flag, r.text
            deadline, sent = time.monotonic() + 10.0, False
            while not sent:
                remaining = deadline - time.monotonic()
                assert remaining > 0, f"the page was not sent the checkbox at {flag}"
                try:
                    frame = ws.recv(timeout=remaining)
                except TimeoutError:
                    continue
                sent = any(
                    m.get("type") == "GuiUpdateMessage"
                    and m.get("uuid") == checkbox._impl.uuid
                    and m.get("updates", {}).get("value") is flag
                    for m in page_messages(frame)  # type: ignore[arg-type]
                )
            assert checkbox.value is flag
        assert app.visitors is not None and app.visitors.get(a["id"]).watchable_when_full is False  # type: ignore[union-attr]
