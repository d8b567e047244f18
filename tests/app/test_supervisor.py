"""The supervised loop: the real loop process killed with SIGKILL, the server's health and its restart."""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from collections.abc import Iterator

import httpx
import pytest

from app.server import App, free_port
from app.session import MAX_DEATHS


@pytest.fixture(scope="module")
def served() -> Iterator[tuple[App, httpx.Client]]:
    """lwr-teleop served with its loop in a child process (the default), once its spare loop is warm."""
    yield from serve()


@pytest.fixture
def served_alone() -> Iterator[tuple[App, httpx.Client]]:
    """As `served`, for a test whose deaths must not count against the other tests' restarts."""
    yield from serve()


def serve() -> Iterator[tuple[App, httpx.Client]]:
    app = App("127.0.0.1", free_port(), "lwr-teleop", mode="process", realtime=False)
    app.start()
    try:
        with httpx.Client(base_url=app.base_url.rstrip("/"), timeout=20.0) as client:
            wait_health(client, lambda h: h["supervisor"]["standby"], 60.0)
            yield app, client
    finally:
        app.stop()


def wait_health(client: httpx.Client, predicate, timeout: float) -> dict:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while True:
        health = client.get("/api/health").json()
        if predicate(health):
            return health
        assert time.monotonic() < deadline, f"health never satisfied the condition: {health}"
        time.sleep(0.005)


def spare_pid(app: App) -> int:
    loop = app.session.loop_pid
    return next(p.pid for p in multiprocessing.active_children() if p.name == "tb-loop" and p.pid != loop)


def test_sigkill_is_followed_by_a_working_loop_within_1_s(served: tuple[App, httpx.Client]) -> None:
    """After SIGKILL of the loop process a new loop on the same scenario answers commands and steps within 1 s;
    /api/state and /api/health record the death (what, when, one restart) and the page's fault line shows it."""
    app, client = served
    old = app.session.loop_pid
    assert old is not None and client.get("/api/health").status_code == 200
    killed_at = time.time()
    t0 = time.monotonic()
    os.kill(old, signal.SIGKILL)
    health = wait_health(client, lambda h: h["status"] == "ok" and h["supervisor"]["restarts"] == 1, 5.0)
    r = client.put("/api/target", json={"position": [0.3, 0.3, 0.5]})
    state = client.get("/api/state").json()
    t1 = state["t"]
    while client.get("/api/state").json()["t"] <= t1:  # the new loop steps
        time.sleep(0.002)
    elapsed = time.monotonic() - t0
    assert elapsed < 1.0, f"a working loop only {elapsed:.2f} s after the kill"
    assert r.status_code == 200, r.text
    assert app.session.loop_pid not in (None, old)
    assert state["scenario"] == "lwr-teleop"
    sup = health["supervisor"]
    assert "SIGKILL" in sup["last_failure"] and killed_at - 1 <= sup["last_failure_at"] <= time.time()
    assert state["supervisor"]["restarts"] == 1 and "SIGKILL" in state["fault"]["message"]
    assert "SIGKILL" in app.session.snapshot.fault.message  # what the page's status line shows


def test_health_is_503_while_no_loop_runs(served: tuple[App, httpx.Client]) -> None:
    """With the spare frozen (SIGSTOP) the killed loop cannot be replaced yet: health is 503 "error" with the
    reason and commands are 503; once the spare runs again, health is 200 and commands work."""
    app, client = served
    wait_health(client, lambda h: h["supervisor"]["standby"], 60.0)
    spare = spare_pid(app)
    os.kill(spare, signal.SIGSTOP)
    try:
        os.kill(app.session.loop_pid, signal.SIGKILL)  # type: ignore[arg-type]
        time.sleep(0.3)
        r = client.get("/api/health")
        assert r.status_code == 503, r.text
        assert r.json()["status"] == "error" and "SIGKILL" in r.json()["reason"]
        assert client.post("/api/pause").status_code == 503
    finally:
        os.kill(spare, signal.SIGCONT)
    wait_health(client, lambda h: h["status"] == "ok", 5.0)
    assert client.post("/api/resume").status_code == 200


def test_a_loop_that_keeps_dying_is_not_restarted(served: tuple[App, httpx.Client]) -> None:
    """At the MAX_DEATHS-th death within a minute the supervisor stops restarting: health stays 503 with a reason
    saying so."""
    app, client = served
    restarts = client.get("/api/health").json()["supervisor"]["restarts"]
    for done in range(restarts + 1, MAX_DEATHS):
        os.kill(app.session.loop_pid, signal.SIGKILL)  # type: ignore[arg-type]
        # The restart count, not the loop's pid: the pid changes before the new loop runs, and a health read just
        # before the kill was noticed still says "ok". The spare may still be building (a few seconds): wait.
        wait_health(client, lambda h, done=done: h["status"] == "ok" and h["supervisor"]["restarts"] == done, 60.0)
    os.kill(app.session.loop_pid, signal.SIGKILL)  # type: ignore[arg-type]
    health = wait_health(client, lambda h: h["supervisor"]["given_up"], 5.0)
    time.sleep(1.5)
    r = client.get("/api/health")
    assert r.status_code == 503 and r.json()["supervisor"]["given_up"]
    assert "not restarted" in health["reason"] and health["supervisor"]["restarts"] == MAX_DEATHS - 1


def test_a_loop_killed_while_starting_counts_as_a_death_and_is_replaced(served_alone: tuple[App, httpx.Client]) -> None:
    """A new loop that dies before its first snapshot is not waited for: the supervisor counts a second death and
    starts another loop at once (before the fix it waited START_TIMEOUT, then gave up saying "timed out")."""
    app, client = served_alone
    wait_health(client, lambda h: h["supervisor"]["standby"], 60.0)
    spare = spare_pid(app)
    os.kill(spare, signal.SIGSTOP)  # the spare takes over, frozen: it cannot publish its first snapshot
    os.kill(app.session.loop_pid, signal.SIGKILL)  # type: ignore[arg-type]
    deadline = time.monotonic() + 5.0
    while app.session.loop_pid != spare:
        assert time.monotonic() < deadline, "the supervisor never launched the spare"
        time.sleep(0.005)
    os.kill(spare, signal.SIGKILL)
    health = wait_health(client, lambda h: h["status"] == "ok" or h["supervisor"]["given_up"], 45.0)
    assert health["status"] == "ok", health
    assert health["supervisor"]["restarts"] == 1 and app.session.loop_pid not in (None, spare)
    assert client.post("/api/pause").status_code == 200
