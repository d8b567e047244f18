"""The teleoperation stream (/api/stream) over a real websocket: targets reach the loop newest first, state comes
back at the asked rate, bad messages are refused without closing, and the example client works."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import websockets.sync.client

from app.server import App, free_port

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "stream_client.py"


@pytest.fixture(scope="module")
def lwr() -> Iterator[App]:
    app = App("127.0.0.1", free_port(), "lwr-teleop", realtime=False)
    app.start()
    try:
        yield app
    finally:
        app.stop()


def ws_url(app: App) -> str:
    return app.base_url.replace("http://", "ws://") + "api/stream"


def states(ws: websockets.sync.client.ClientConnection, until: float) -> Iterator[dict]:
    while time.monotonic() < until:
        try:
            yield json.loads(ws.recv(timeout=max(0.0, until - time.monotonic())))
        except TimeoutError:
            return


def test_a_burst_of_targets_ends_on_the_newest(lwr: App) -> None:
    """500 targets sent back to back: the states' seq never goes back, and the loop ends on the last target sent,
    which the state then shows; state messages then come at about the asked 50 per second (10 to 65 in a second)."""
    with websockets.sync.client.connect(ws_url(lwr)) as ws:
        ws.send(json.dumps({"rate": 50}))
        for seq in range(500):
            ws.send(json.dumps({"seq": seq, "position": [0.3 + 0.0002 * seq, 0.4, 0.3], "direction": [1, 0, 0]}))
        seen = []
        for msg in states(ws, time.monotonic() + 10.0):
            assert msg["type"] == "state", msg
            seen.append(msg)
            if msg["seq"] == 499 and len(seen) >= 25:
                break
        # the rate, over a second of fresh states: those sent while the burst went out wait in the socket's buffer
        # and are read all at once, whatever the rate they were sent at
        with contextlib.suppress(TimeoutError):
            while True:
                ws.recv(timeout=0)  # what is buffered now, without waiting
        fresh = sum(1 for _ in states(ws, time.monotonic() + 1.0))
    seqs = [m["seq"] for m in seen if m["seq"] is not None]
    assert seqs == sorted(seqs) and seqs[-1] == 499, seqs
    assert seen[-1]["target_position"] == pytest.approx([0.3 + 0.0002 * 499, 0.4, 0.3])
    assert 10 <= fresh < 50 * 1.3, f"{fresh} states in a second, 50 asked"


def test_bad_messages_are_refused_and_the_stream_goes_on(lwr: App) -> None:
    """Garbage, a non-finite or out-of-reach position and an unknown field each get an error naming it and change
    nothing; the same socket then streams a good target."""
    before = lwr.session.snapshot.target_position.copy()
    with websockets.sync.client.connect(ws_url(lwr)) as ws:
        for raw, named in (
            ("not json", "json"),
            ('{"position": [NaN, 0, 0.3]}', "position"),
            ('{"position": [0, 0, 1.1]}', "out of reach"),
            ('{"position": [0.3, 0.3], "x": 1}', "x"),
            ('{"rate": 1e9}', "rate"),
            ("{}", "position"),
        ):
            ws.send(raw)
            msg = json.loads(ws.recv(timeout=10))
            assert msg["type"] == "error" and named in msg["detail"].lower(), (raw, msg)
        time.sleep(0.1)
        assert (lwr.session.snapshot.target_position == before).all()
        ws.send(json.dumps({"seq": 7, "position": [0.35, 0.35, 0.35], "rate": 20}))
        assert any(m.get("seq") == 7 for m in states(ws, time.monotonic() + 10.0))


def test_state_reads_and_the_example_client(lwr: App) -> None:
    """The example client streams for two seconds and prints states naming its targets; the API stays answering."""
    out = subprocess.run(
        [sys.executable, str(EXAMPLE), ws_url(lwr)], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0, out.stderr
    lines = [line for line in out.stdout.splitlines() if line.startswith("t=")]
    assert len(lines) >= 5 and "refused" not in out.stdout, out.stdout
    assert httpx.get(lwr.base_url + "api/health", timeout=10).status_code == 200
