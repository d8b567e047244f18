"""A real server tells a loop that is busy with a long command from one that is silent, and says in words when a
configuration's step does not fit its period (issue 26, items 2 and 3)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import httpx
import pytest

from app.loop.liveness import LONG_COMMAND_TIMEOUT
from app.server import App, free_port
from app.ui.status import status_text
from app.visitors import Visitors

pytestmark = [pytest.mark.server, pytest.mark.slow]

# xarm7-teleop's step takes 0.5-2 ms on the 2-core VM: at speed 4 (the API's most for 1 kHz) its period is
# 0.25 ms, which no machine this runs on fits
HEAVY = "xarm7-teleop"


@pytest.fixture(scope="module")
def served() -> Iterator[tuple[App, httpx.Client]]:
    app = App("127.0.0.1", free_port(), HEAVY, mode="process", realtime=False)
    app.start()
    try:
        with httpx.Client(base_url=app.base_url.rstrip("/"), timeout=60.0) as client:
            yield app, client
    finally:
        app.stop()


def wait_state(client: httpx.Client, predicate, timeout: float) -> dict:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while True:
        state = client.get("/api/state").json()
        if predicate(state):
            return state
        assert time.monotonic() < deadline, f"the state never satisfied the condition: {state['loop']}"
        time.sleep(0.1)


def test_a_step_over_its_period_is_said_in_the_state_health_and_page(served: tuple[App, httpx.Client]) -> None:
    """At a speed whose period the step does not fit, the state's `loop.over_period`, health's (still 200: the loop
    is alive) and the page's status line say so with the period and the real-time factor; at a speed whose period
    it fits, the words go."""
    app, client = served
    assert client.put("/api/speed", json={"factor": 4.0}).status_code == 200
    state = wait_state(client, lambda s: "0.25 ms period" in (s["loop"]["over_period"] or ""), 30.0)
    words = state["loop"]["over_period"]
    assert "over the 0.25 ms period: the robot runs at" in words and "x real time" in words, words
    health = client.get("/api/health")
    assert health.status_code == 200 and "over the 0.25 ms period" in health.json()["loop"]["over_period"]
    assert "too slow" in status_text(app.session.snapshot)
    assert client.put("/api/speed", json={"factor": 0.05}).status_code == 200  # a 20 ms period
    wait_state(client, lambda s: s["loop"]["over_period"] is None, 30.0)
    assert "too slow" not in status_text(app.session.snapshot)
    client.put("/api/speed", json={"factor": 1.0})


def poll_health(client: httpx.Client, path: str, until: threading.Event) -> list[httpx.Response]:
    answers = []
    while not until.is_set():
        answers.append(client.get(path))
        time.sleep(0.02)
    return answers


def test_a_long_batch_of_steps_is_busy_not_silent(served: tuple[App, httpx.Client]) -> None:
    """`POST /api/step` with the most steps holds the loop for seconds (a heavy arm): meanwhile health answers 200
    with status `busy` naming the command, never 503; once it is answered, `ok` again."""
    _, client = served
    done = threading.Event()
    answer: list[httpx.Response] = []

    def step() -> None:
        try:
            answer.append(client.post("/api/step", json={"n": 1000}))
        finally:
            done.set()

    stepper = threading.Thread(target=step)
    stepper.start()
    with httpx.Client(base_url=str(client.base_url), timeout=60.0) as other:
        answers = poll_health(other, "/api/health", done)
    stepper.join()
    assert answer[0].status_code == 200, answer[0].text
    assert all(r.status_code == 200 for r in answers), [r.text for r in answers if r.status_code != 200]
    busy = [r.json() for r in answers if r.json()["status"] == "busy"]
    assert busy and busy[0]["busy"].startswith("running 'step' for"), busy
    assert client.get("/api/health").json()["status"] == "ok"
    client.post("/api/resume")


def test_a_long_command_in_a_host_leaves_its_neighbour_busy_not_dead() -> None:
    """Two visitor sessions in one host process: while one runs a long batch of steps, which holds the host's
    schedule, the other's health is alive and busy, naming another session's command, never not running; both are
    plainly alive after."""
    visitors = Visitors(max_sessions=2, hosts=1, realtime=False)
    try:
        a = visitors.create(HEAVY)
        b = visitors.create("lwr-teleop")
        done = threading.Event()
        healths = []

        def step() -> None:
            try:
                a.call("step", timeout=LONG_COMMAND_TIMEOUT, n=1000)
            finally:
                done.set()

        stepper = threading.Thread(target=step)
        stepper.start()
        while not done.is_set():
            healths.append(b.health)
            time.sleep(0.02)
        stepper.join()
        assert all(h.running for h in healths), [h.reason for h in healths if not h.running]
        held = [h.busy for h in healths if h.busy]
        assert held and "'step' of another session in this host" in held[0], held
        time.sleep(0.5)
        assert a.health.running and a.health.busy is None and b.health.busy is None
    finally:
        visitors.close_all()
