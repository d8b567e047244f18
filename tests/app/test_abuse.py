"""What an attacker or a careless client can do to a real server (issue 26): floods and oversized frames on the
websockets, a reader that does not read, inputs at and past every bound, a stopped loop and a stopped host, pages
that close, streams that outlive their session."""

from __future__ import annotations

import base64
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator

import httpx
import numpy as np
import pytest
import viser
import websockets.sync.client
from support.servers import per_visitor_app
from support.viser_page import page_socket
from websockets.exceptions import ConnectionClosed

from app.api.models import MAX_NAMED, MAX_PARAMS, MAX_STEPS
from app.limits import MAX_FRAME, SESSION_ENDED, STREAM_MAX_MESSAGE, TOO_BIG
from app.loop.liveness import STALE_AFTER, STUCK_AFTER
from app.loop.loop import MAX_TASKS
from app.server import App, free_port
from app.visitors import REAP_PERIOD, VISIT

pytestmark = pytest.mark.server

PAGE_GRACE = 2.0  # s, the per-visitor server's: a closed page's seat is freed after it (60 by default)
IDLE = 4.0  # s, the per-visitor server's idle timeout

# a flooder in its own interpreter, so that its sending does not share this process's (the server's) interpreter
FLOOD = """
import json, sys, time
import websockets.sync.client
url, rate, seconds = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
with websockets.sync.client.connect(url) as ws:
    print("connected", flush=True)
    start, sent = time.monotonic(), 0
    while (now := time.monotonic()) - start < seconds:
        ws.send(json.dumps({"seq": sent, "position": [0.3 + 1e-5 * (sent % 1000), 0.3, 0.4]}))
        sent += 1
        if start + sent / rate - now > 1e-3:
            time.sleep(start + sent / rate - now)
print(sent, flush=True)
"""


# 64 clients sending one command each at once, once told to go
COMMANDS = """
import sys, threading, httpx
url = sys.argv[1]
def put():
    try:
        httpx.put(url, json={"position": [0.3, 0.3, 0.4]}, timeout=30.0)
    except httpx.HTTPError:
        pass
clients = [threading.Thread(target=put) for _ in range(64)]
print("ready", flush=True)
sys.stdin.readline()
for c in clients:
    c.start()
print("sent", flush=True)
for c in clients:
    c.join()
"""


@pytest.fixture(scope="module")
def shared() -> Iterator[tuple[App, httpx.Client]]:
    """lwr-teleop served shared, its loop in a child process, once its spare loop is warm."""
    app = App("127.0.0.1", free_port(), "lwr-teleop", mode="process", realtime=False)
    app.start()
    try:
        with httpx.Client(base_url=app.base_url.rstrip("/"), timeout=30.0) as client:
            wait_health(client, "/api/health", lambda r: r.json()["supervisor"]["standby"], 120.0)
            yield app, client
    finally:
        app.stop()


@pytest.fixture(scope="module")
def visited() -> Iterator[tuple[App, httpx.Client]]:
    """A per-visitor server with two seats, a short idle timeout and a short page grace."""
    with per_visitor_app(max_sessions=2, idle_timeout=IDLE, page_grace=PAGE_GRACE) as served_app:
        yield served_app


@pytest.fixture
def api(visited: tuple[App, httpx.Client]) -> Iterator[httpx.Client]:
    """The per-visitor server's client, with every visitor session closed after the test."""
    app, client = visited
    yield client
    assert app.visitors is not None
    for session_id in app.visitors.ids():
        app.visitors.close(session_id)


def wait_health(client: httpx.Client, path: str, predicate, timeout: float) -> httpx.Response:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while True:
        r = client.get(path)
        if predicate(r):
            return r
        assert time.monotonic() < deadline, f"{path} never satisfied the condition: {r.status_code} {r.text}"
        time.sleep(0.05)


def ws_base(app: App) -> str:
    return app.base_url.replace("http://", "ws://")


def health_latencies(client: httpx.Client, seconds: float) -> list[float]:
    latencies = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t0 = time.perf_counter()
        assert client.get("/api/health").status_code == 200
        latencies.append(time.perf_counter() - t0)
        time.sleep(0.02)
    return latencies


# ---------------------------------------------------------------------- websockets
@pytest.mark.slow
def test_a_stream_flood_leaves_health_fast_and_the_loop_at_its_rate(shared: tuple[App, httpx.Client]) -> None:
    """10 000 targets/s for 4 s from one client: another client's /api/health keeps a median under 0.1 s and never
    takes 2.5 s (before: p50 9 s, max 15 s; a p99 is bench/flood.py's, on a machine quiet enough to judge it), the
    loop is not starved: it keeps stepping at a quarter of the rate it had idle just before at least (the flooder,
    the server and this test share two cores, and CI saw 0.58 of it; how much of the rate it keeps is
    bench/flood.py's to measure), and the stream ends on a target of the flood."""
    app, client = shared
    idle_rate = step_rate(client, lambda: health_latencies(client, 4.0))
    flooder = subprocess.Popen(
        [sys.executable, "-c", FLOOD, ws_base(app) + "api/stream", "10000", "4"], stdout=subprocess.PIPE, text=True
    )
    try:
        assert flooder.stdout is not None and flooder.stdout.readline().strip() == "connected"
        latencies: list[float] = []
        rate = step_rate(client, lambda: latencies.extend(health_latencies(client, 4.0)))
        sent = int(flooder.stdout.readline())
    finally:
        flooder.wait(timeout=30)
    assert sent > 20_000, f"the flooder sent only {sent}"
    assert np.median(latencies) < 0.1 and max(latencies) < 2.5, sorted(latencies)[-5:]
    assert rate > 0.25 * idle_rate, f"the loop stepped {rate:.0f} times a second under the flood, {idle_rate:.0f} idle"
    assert app.session.snapshot.teleop_seq is not None


def step_rate(client: httpx.Client, during) -> float:  # type: ignore[no-untyped-def]
    """The loop's steps per second while `during()` runs."""
    steps0, t0 = client.get("/api/health").json()["loop"]["steps"], time.monotonic()
    during()
    return (client.get("/api/health").json()["loop"]["steps"] - steps0) / (time.monotonic() - t0)


def send_frame_start(ws: websockets.sync.client.ClientConnection, size: int, opcode: int) -> None:
    """The header of a masked frame of `size` bytes and its first kilobyte, straight to the socket: the rest never
    comes (a server that waited for the payload would wait for good), and the server reads all that was sent, so
    that its close is not lost to a reset."""
    header = bytes([0x80 | opcode, 0x80 | 127]) + size.to_bytes(8, "big") + os.urandom(4)
    ws.socket.sendall(header + b"x" * 1024)


def test_an_oversized_frame_closes_the_socket_with_1009_at_once(shared: tuple[App, httpx.Client]) -> None:
    """A frame announced as 16 MiB on the stream, or 2 MiB on the page's websocket, is refused from its header: the
    socket closes with 1009 and a reason naming MAX_FRAME at once, and health answers meanwhile; a stream message
    over STREAM_MAX_MESSAGE closes with 1009 and a reason naming that bound."""
    app, client = shared
    for path, size, opcode in (("api/stream", 16 << 20, 0x1), ("", 2 << 20, 0x2)):
        protocol = [f"viser-v{viser.__version__}"] if path == "" else None
        with websockets.sync.client.connect(ws_base(app) + path, subprotocols=protocol) as ws:  # type: ignore[arg-type]
            t0 = time.perf_counter()
            send_frame_start(ws, size, opcode)
            with pytest.raises(ConnectionClosed) as closed:
                while True:  # viser's first messages to the page may come before the close
                    ws.recv(timeout=10)
            assert time.perf_counter() - t0 < 5.0
            assert closed.value.rcvd is not None and closed.value.rcvd.code == TOO_BIG, closed.value
            assert str(MAX_FRAME) in closed.value.rcvd.reason
        assert client.get("/api/health", timeout=2.0).status_code == 200
    with websockets.sync.client.connect(ws_base(app) + "api/stream") as ws:
        ws.send(json.dumps({"position": [0.3, 0.3, 0.4], "pad": "x" * STREAM_MAX_MESSAGE}))
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv(timeout=10)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == TOO_BIG
    assert str(STREAM_MAX_MESSAGE) in closed.value.rcvd.reason


class RawStream:
    """A `/api/stream` client over a bare socket with a small receive buffer, which reads only when told: a slow
    reader as the kernel sees it (a websocket library would read into its own buffer in the background)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # before connecting: the window it offers
        self.sock.connect(("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            f"GET /api/stream HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n".encode()
        )
        self.buffer = b""
        while b"\r\n\r\n" not in self.buffer:
            self.buffer += self.sock.recv(4096)
        head, self.buffer = self.buffer.split(b"\r\n\r\n", 1)
        assert head.startswith(b"HTTP/1.1 101"), head

    def send(self, text: str) -> None:
        data, mask = text.encode(), os.urandom(4)
        assert len(data) < 126
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
        self.sock.sendall(bytes([0x81, 0x80 | len(data)]) + mask + masked)

    def _take(self, n: int) -> bytes:
        while len(self.buffer) < n:
            chunk = self.sock.recv(65536)
            assert chunk, "the server closed the stream"
            self.buffer += chunk
        data, self.buffer = self.buffer[:n], self.buffer[n:]
        return data

    def recv(self) -> dict:
        """The next text message, as JSON (the server's frames are unmasked; its pings are skipped)."""
        while True:
            first, n = self._take(2)
            n &= 0x7F
            if n >= 126:
                n = int.from_bytes(self._take(2 if n == 126 else 8), "big")
            payload = self._take(n)
            if first & 0x0F == 0x1:
                return json.loads(payload)


def test_a_reader_that_stops_reading_gets_fresh_states_once_it_reads(shared: tuple[App, httpx.Client]) -> None:
    """A client asking 1000 states/s through a 4 kB receive buffer and reading none for 4 s: the server keeps no
    queue of states for it (one is written at a time; those due meanwhile are dropped and counted in `dropped`), so
    once it has read what the socket buffers held, within a second, every state it reads is fresh."""
    app, _ = shared
    reader = RawStream(app.port)
    try:
        reader.send(json.dumps({"rate": 1000}))
        time.sleep(4.0)
        t0 = time.monotonic()
        while time.monotonic() - reader.recv()["at"] > 0.1:  # what the socket buffers held
            assert time.monotonic() - t0 < 1.0, "the backlog took over a second to read"
        ages = [time.monotonic() - reader.recv()["at"] for _ in range(20)]
    finally:
        reader.sock.close()
    assert max(ages) < 0.1, ages


# ---------------------------------------------------------------------- bounds
def test_every_bound_is_a_4xx_naming_it(shared: tuple[App, httpx.Client]) -> None:
    """A stack past MAX_TASKS, a params body past MAX_PARAMS, more than MAX_STEPS steps, a speed whose step rate
    the loop cannot keep, numeric strings as coordinates, an obstacle at 1e308 or outside the scene: each a 4xx
    whose message names the bound, and nothing changed."""
    _, client = shared
    before = client.get("/api/state").json()
    stack = client.get("/api/tasks").json()
    extra = [{"name": f"p{i}", "kind": "posture", "role": "equality"} for i in range(MAX_TASKS)]
    r = client.put("/api/tasks", json=stack + extra)
    assert r.status_code == 422 and f"at most {MAX_TASKS} tasks" in r.json()["detail"], r.text
    r = client.put("/api/params", json={f"k{i}": 1.0 for i in range(MAX_PARAMS + 1)})
    assert r.status_code == 422 and f"at most {MAX_PARAMS}" in r.json()["detail"], r.text
    r = client.post("/api/step", json={"n": MAX_STEPS + 1})
    assert r.status_code == 422 and str(MAX_STEPS) in r.json()["detail"], r.text
    r = client.put("/api/speed", json={"factor": 10.0})
    assert r.status_code == 422 and "at most 4" in r.json()["detail"], r.text
    for body in ({"position": ["0.3", 0.3, 0.4]}, {"position": [0.3, 0.3, 0.4], "direction": ["1", 0, 0]}):
        r = client.put("/api/target", json=body)
        assert r.status_code == 422 and "valid number" in r.json()["detail"], r.text
    for position, named in (([1e308, 0, 0], "less than or equal to 1000"), ([0, 0, 9.0], "outside the scene")):
        r = client.post("/api/obstacles", json={"position": position, "radius": 0.05})
        assert r.status_code == 422 and named in r.json()["detail"], r.text
    after = client.get("/api/state").json()
    assert client.get("/api/tasks").json() == stack and after["speed"] == before["speed"]
    assert after["obstacles"] == before["obstacles"] and after["target_position"] == before["target_position"]


def test_adding_tasks_stops_at_the_bound(shared: tuple[App, httpx.Client]) -> None:
    """The loop's own add_task (the page's "add" button) refuses the task past MAX_TASKS, naming the bound, and
    the loop goes on stepping."""
    app, client = shared
    stack = client.get("/api/tasks").json()
    try:
        for _ in range(MAX_TASKS - len(stack)):
            app.session.call("add_task", kind="posture")
        with pytest.raises(ValueError, match=f"at most {MAX_TASKS} tasks"):
            app.session.call("add_task", kind="posture")
        t = client.get("/api/state").json()["t"]
        wait_health(client, "/api/state", lambda r: r.json()["t"] > t, 10.0)
    finally:
        assert client.put("/api/tasks", json=stack).status_code == 200


def test_the_unknown_parameter_answer_does_not_grow_with_the_body(shared: tuple[App, httpx.Client]) -> None:
    """100 unknown keys (the most one body holds is MAX_PARAMS) get one 422 naming MAX_NAMED of them, counting the
    rest and listing the parameters once: a few kB, not the parameter list per key."""
    _, client = shared
    r = client.put("/api/params", json={f"unknown_{i}": 1.0 for i in range(100)})
    detail = r.json()["detail"]
    assert r.status_code == 422 and f"and {100 - MAX_NAMED} more" in detail, detail
    assert detail.count("parameters are") == 1 and len(r.content) < 4000, len(r.content)


# ---------------------------------------------------------------------- liveness
@pytest.mark.slow
def test_a_stopped_loop_is_503_then_restarted(shared: tuple[App, httpx.Client]) -> None:
    """SIGSTOP of the loop process: health turns 503 within about STALE_AFTER, saying the loop made no step; the
    supervisor kills it after STUCK_AFTER and restarts it like a dead one, and health, the state and the page's
    fault line tell what died and that the session was reset."""
    app, client = shared
    wait_health(client, "/api/health", lambda r: r.json()["supervisor"]["standby"], 120.0)
    restarts = client.get("/api/health").json()["supervisor"]["restarts"]
    pid = app.session.loop_pid
    assert pid is not None
    os.kill(pid, signal.SIGSTOP)
    t0 = time.monotonic()
    try:
        r = wait_health(client, "/api/health", lambda r: r.status_code == 503, STALE_AFTER + 2.0)
        assert "made no step" in r.json()["reason"], r.text
        assert time.monotonic() - t0 < STALE_AFTER + 2.0
        r = wait_health(
            client,
            "/api/health",
            lambda r: r.status_code == 200 and r.json()["supervisor"]["restarts"] == restarts + 1,
            STUCK_AFTER + 60.0,  # a spare still being built takes a while on a busy machine
        )
    finally:
        with_suppressed_kill(pid, signal.SIGCONT)
    failure = r.json()["supervisor"]["last_failure"]
    assert "stopped or wedged" in failure and "reset" in failure, failure
    assert app.session.loop_pid != pid
    # the new loop's first snapshots may predate the supervisor's record of the restart: the next ones carry it
    state = wait_health(client, "/api/state", lambda r: "reset" in r.json()["fault"]["message"], 10.0).json()
    assert (
        "stopped or wedged" in state["supervisor"]["last_failure"] and "stopped or wedged" in state["fault"]["message"]
    )


def with_suppressed_kill(pid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):  # killed by the supervisor already
        os.kill(pid, sig)


def test_a_flood_of_commands_to_a_stopped_loop_leaves_health_answering(shared: tuple[App, httpx.Client]) -> None:
    """With the loop stopped, 64 clients (another process) sending commands at once hold every worker thread for the
    commands' timeout (5 s, and 0.5 s grace); /api/health still answers well before a worker thread frees (3.5 s on
    this busy machine), 503 saying why (or, on a machine so busy that
    the supervisor's kill came first, 200 with one more restart), and a stream still opens."""
    app, client = shared
    r = wait_health(client, "/api/health", lambda r: r.status_code == 200 and r.json()["supervisor"]["standby"], 120)
    restarts = r.json()["supervisor"]["restarts"]
    pid = app.session.loop_pid
    assert pid is not None
    commands = subprocess.Popen(
        [sys.executable, "-c", COMMANDS, app.base_url + "api/target"], stdin=subprocess.PIPE, stdout=subprocess.PIPE
    )
    assert commands.stdout is not None and commands.stdin is not None
    assert commands.stdout.readline() == b"ready\n"
    os.kill(pid, signal.SIGSTOP)
    stopped_at = time.monotonic()
    try:
        commands.stdin.write(b"go\n")
        commands.stdin.flush()
        assert commands.stdout.readline() == b"sent\n"
        time.sleep(max(0.0, stopped_at + STALE_AFTER + 0.2 - time.monotonic()))
        t0 = time.perf_counter()
        r = client.get("/api/health", timeout=5.0)
        took = time.perf_counter() - t0
        with websockets.sync.client.connect(ws_base(app) + "api/stream", open_timeout=5) as ws:
            ws.send(json.dumps({"position": [0.3, 0.3, 0.4]}))
    finally:
        with_suppressed_kill(pid, signal.SIGCONT)
        commands.wait(timeout=60)
    told = r.status_code == 503 and "made no step" in r.json()["reason"]
    assert took < 3.5 and (told or r.json()["supervisor"]["restarts"] == restarts + 1), (took, r.text)
    wait_health(client, "/api/health", lambda r: r.status_code == 200, STUCK_AFTER + 60.0)


# ---------------------------------------------------------------------- seats and streams
def open_session(api: httpx.Client) -> str:
    r = api.post("/api/sessions", json={"scenario": "lwr-teleop"})
    assert r.status_code == 201, r.text
    return r.json()["id"]


@pytest.mark.slow
def test_a_closed_pages_seat_is_freed_after_the_grace(visited: tuple[App, httpx.Client], api: httpx.Client) -> None:
    """A seat whose page opened and closed, with no request since, is freed after the page grace (2 s here, 60 by
    default), well before the idle timeout would; a session with an open page is kept."""
    app, _ = visited
    assert app.visitors is not None
    sid = api.get("/").headers["location"].removeprefix(VISIT)
    with page_socket(ws_base(app) + VISIT.lstrip("/") + sid):
        deadline = time.monotonic() + 60.0
        while app.visitors.get(sid).viewers == 0:  # type: ignore[union-attr]  # viser builds the page
            assert time.monotonic() < deadline, "the page never opened"
            time.sleep(0.1)
    closed_at = time.monotonic()
    while sid in app.visitors.ids():
        assert time.monotonic() - closed_at < PAGE_GRACE + REAP_PERIOD + 2.0, "the closed page's seat was kept"
        time.sleep(0.2)
    assert api.get(f"/api/sessions/{sid}/state").status_code == 404


@pytest.mark.slow
def test_an_open_stream_keeps_its_session_and_ends_with_it(
    visited: tuple[App, httpx.Client], api: httpx.Client
) -> None:
    """A state-only stream keeps its session past the idle timeout (it is activity while open); DELETE of the
    session then closes the stream with SESSION_ENDED and a reason."""
    app, _ = visited
    sid = open_session(api)
    with websockets.sync.client.connect(f"{ws_base(app)}api/sessions/{sid}/stream") as ws:
        ws.send(json.dumps({"rate": 5}))
        end = time.monotonic() + IDLE + REAP_PERIOD + 1.0
        while time.monotonic() < end:
            assert json.loads(ws.recv(timeout=10))["type"] == "state"
        assert app.visitors is not None and sid in app.visitors.ids()
        assert api.delete(f"/api/sessions/{sid}").status_code == 204
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                ws.recv(timeout=10)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == SESSION_ENDED
    assert "closed by its owner" in closed.value.rcvd.reason


@pytest.mark.slow
def test_a_stopped_host_is_503_then_replaced_and_says_so(visited: tuple[App, httpx.Client], api: httpx.Client) -> None:
    """SIGSTOP of a visitor's host process: /api/health (every seated session counted) and the session's own health
    turn 503 saying it made no step; the supervisor kills and replaces the host, the session is reopened under its
    id, and its health, state and page's fault line say what died and that it was reopened from the start."""
    app, _ = visited
    sid = open_session(api)
    assert app.visitors is not None
    pid = app.visitors.get(sid).loop_pid  # type: ignore[union-attr]
    assert pid is not None
    os.kill(pid, signal.SIGSTOP)
    try:
        r = wait_health(api, "/api/health", lambda r: r.status_code == 503, STALE_AFTER + 2.0)
        assert "visitor session 1 of 1" in r.json()["reason"] and "made no step" in r.json()["reason"], r.text
        assert sid not in r.text
        assert api.get(f"/api/sessions/{sid}/health").status_code == 503
        r = wait_health(
            api,
            f"/api/sessions/{sid}/health",
            lambda r: r.status_code == 200 and r.json()["supervisor"]["restarts"] == 1,
            STUCK_AFTER + 90.0,
        )
    finally:
        with_suppressed_kill(pid, signal.SIGCONT)
    failure = r.json()["supervisor"]["last_failure"]
    assert "stopped or wedged" in failure and "from the start" in failure, failure
    state = api.get(f"/api/sessions/{sid}/state").json()
    assert "from the start" in state["fault"]["message"]
    assert api.get("/api/health").status_code == 200
