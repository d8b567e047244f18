"""What a page is sent, counted on a real viser server's websocket by a real websocket client (no browser): a robot
pose that moved less than the deadband sends nothing, one that moved more sends it; a trail sends appended points
that make up the whole trail; a chart's kept rows draw its whole history within twice its resolution."""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Iterator
from typing import Any

import msgspec
import numpy as np
import pinocchio as pin
import pytest
import viser
import websockets.sync.client
import zstandard

from app.session import Session
from app.state_block import Snapshot
from app.ui.deadband import ANGLE_RAD, POSITION_M
from app.ui.plot_history import PlotHistory
from app.ui.scene import RobotDrawing
from app.ui.trail import CHUNK, GrowingPolyline
from app.ui.viser_loop import ViserLoop

QUIET = 0.3  # s: viser sends within 1/60 s of a write; nothing more arrives after this long


class Wire:
    """A websocket client of the viser server that decodes every message it is sent (viser 1.1.1's wire format:
    two lengths, a zstd-compressed MessagePack document, then raw binary buffers)."""

    def __init__(self, port: int) -> None:
        self.messages: list[dict[str, Any]] = []
        self._last_frame = time.monotonic()
        self._lock = threading.Lock()
        self._ws = websockets.sync.client.connect(
            f"ws://127.0.0.1:{port}/", subprotocols=[f"viser-v{viser.__version__}"], max_size=None
        )
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        unzstd = zstandard.ZstdDecompressor()
        try:
            for frame in self._ws:
                assert isinstance(frame, bytes)
                size, packed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
                document = msgspec.msgpack.decode(unzstd.decompress(frame[16 : 16 + packed], max_output_size=size))
                buffers, offset = [], 16 + packed
                for length in document["binaryBufferLengths"]:
                    offset += -offset % 8  # each buffer 8-byte aligned
                    buffers.append(frame[offset : offset + length])
                    offset += length
                with self._lock:
                    self.messages.extend(_with_arrays(m, buffers) for m in document["messages"])
                    self._last_frame = time.monotonic()
        except websockets.ConnectionClosed:
            pass

    def take(self) -> list[dict[str, Any]]:
        """The messages received once the server has been quiet for QUIET s since this call, and forget them."""
        called = time.monotonic()
        while True:
            time.sleep(QUIET / 10)
            with self._lock:
                if time.monotonic() - max(called, self._last_frame) >= QUIET:
                    taken, self.messages = self.messages, []
                    return taken

    def close(self) -> None:
        self._ws.close()
        self._thread.join(timeout=5.0)


def _with_arrays(value: Any, buffers: list[bytes]) -> Any:
    """`value` with viser's binary placeholders replaced by flat numpy arrays of their buffers."""
    if isinstance(value, dict):
        if "__binary_index" in value:
            return np.frombuffer(buffers[value["__binary_index"]], dtype=np.dtype(value["dtype"]))
        return {k: _with_arrays(v, buffers) for k, v in value.items()}
    if isinstance(value, list):
        return [_with_arrays(v, buffers) for v in value]
    return value


@pytest.fixture
def wire(viser_server: viser.ViserServer) -> Iterator[Wire]:
    wire = Wire(viser_server.get_port())
    try:
        wire.take()  # the scene as it was
        yield wire
    finally:
        wire.close()


@pytest.fixture(scope="module")
def snap() -> Iterator[Snapshot]:
    """An lwr-teleop snapshot (the loop in a thread of this process, paused)."""
    session = Session("lwr-teleop", mode="thread")
    try:
        session.call("pause")
        session.call("step", n=5)
        yield session.snapshot
    finally:
        session.close()


def _poses(messages: list[dict[str, Any]], prefix: str) -> dict[str, list[dict[str, Any]]]:
    """The position and orientation messages of the nodes under `prefix`, by node."""
    out: dict[str, list[dict[str, Any]]] = {}
    for m in messages:
        if m["type"] in ("SetPositionMessage", "SetOrientationMessage") and m["name"].startswith(prefix):
            out.setdefault(m["name"], []).append(m)
    return out


def _moved(snap: Snapshot, dq: np.ndarray) -> Snapshot:
    return dataclasses.replace(snap, status=dataclasses.replace(snap.status, q_pin=snap.q_pin + dq))


def test_a_pose_change_below_the_deadband_sends_nothing_and_one_above_sends_it(
    viser_server: viser.ViserServer, wire: Wire, snap: Snapshot
) -> None:
    """The LWR's links drawn from a snapshot, then from the same configuration moved by 1e-6 rad a joint (every
    link moves less than 0.1 mm and turns less than the angle deadband): no position or orientation message reaches
    the client. Moved by 0.05 rad a joint: every link but the base's sends its new pose, equal to pinocchio's
    placement of that link at the new configuration."""
    loop = ViserLoop(viser_server)
    robot = loop.run(lambda: RobotDrawing(viser_server.scene, snap))
    try:
        loop.run(lambda: robot.update(snap))
        wire.take()
        nv = len(snap.q_pin)
        tiny = _moved(snap, np.full(nv, 1e-6))
        # the premise: pinocchio moves every link by less than the deadband for this change
        before = [pin.SE3(p) for p in robot.geom_data.oMg]
        loop.run(lambda: robot.update(tiny))
        for a, b in zip(before, robot.geom_data.oMg, strict=True):
            assert np.linalg.norm(a.translation - b.translation) < POSITION_M
            assert np.linalg.norm(pin.log3(a.rotation.T @ b.rotation)) < ANGLE_RAD
        assert _poses(wire.take(), "/robot/") == {}

        big = _moved(snap, np.full(nv, 0.05))
        loop.run(lambda: robot.update(big))
        sent = _poses(wire.take(), "/robot/")
        moved = [
            i
            for i, (a, b) in enumerate(zip(before, robot.geom_data.oMg, strict=True))
            if np.linalg.norm(a.translation - b.translation) > POSITION_M
        ]
        assert len(moved) >= len(before) - 2  # the links past the first joint
        for i in moved:
            positions = [m["position"] for m in sent[f"/robot/g{i}"] if m["type"] == "SetPositionMessage"]
            np.testing.assert_allclose(positions[-1], robot.geom_data.oMg[i].translation, atol=1e-6)
    finally:
        loop.run(robot.remove)


def test_a_drift_below_the_deadband_each_frame_is_sent_once_it_adds_up(
    viser_server: viser.ViserServer, wire: Wire
) -> None:
    """A node moved 0.03 mm a frame for 10 frames: each move is below the deadband, but the node is compared with
    what was last sent, so the page is sent a position every 4 frames (0.12 mm) and never lags by 0.1 mm or more."""
    from app.ui.deadband import place

    loop = ViserLoop(viser_server)
    node = loop.run(lambda: viser_server.scene.add_frame("/drift", position=(0.0, 0.0, 0.0)))
    try:
        wire.take()
        sent = []
        for k in range(1, 11):
            p = np.array([3e-5 * k, 0.0, 0.0])
            loop.run(lambda p=p: place(node, p))
            assert np.linalg.norm(np.asarray(node.position) - p) < POSITION_M
            sent.extend(m for m in wire.take() if m["type"] == "SetPositionMessage" and m["name"] == "/drift")
        assert [round(m["position"][0] / 3e-5) for m in sent] == [4, 8]
    finally:
        loop.run(node.remove)


class PageLines:
    """The line-segment nodes under a prefix as the client holds them, replayed from the messages it was sent."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.nodes: dict[str, np.ndarray] = {}  # (n, 2, 3) segments by node, in the order first created

    def apply(self, messages: list[dict[str, Any]]) -> int:
        """Replay `messages`; the number of points sent (pairs of a created or updated node)."""
        sent = 0
        for m in messages:
            name = m.get("name", "")
            if not name.startswith(self.prefix):
                continue
            points = None
            if m["type"] == "LineSegmentsMessage":
                points = m["props"]["points"]
            elif m["type"] == "SceneNodeUpdateMessage" and "points" in m["updates"]:
                points = m["updates"]["points"]
            elif m["type"] == "RemoveSceneNodeMessage":
                self.nodes.pop(name, None)
            if points is not None:
                self.nodes[name] = np.asarray(points, dtype=float).reshape(-1, 2, 3)
                sent += len(self.nodes[name])
        return sent

    def segments(self) -> np.ndarray:
        return np.concatenate(list(self.nodes.values())) if self.nodes else np.zeros((0, 2, 3))


def test_a_trail_is_sent_as_appended_points_that_make_up_the_whole_trail(viser_server: viser.ViserServer) -> None:
    """A trail of 50 points on a helix, one drawn per frame: each frame sends at most CHUNK segments (one node),
    and the nodes the client holds, replayed from what it was sent, join into the whole trail's segments (its
    last points, at most max_points); a point closer than min_step to the last one adds nothing and sends
    nothing."""
    loop = ViserLoop(viser_server)
    trail = GrowingPolyline(viser_server.scene, "/helix", (0, 0, 255), 0.01, max_points=40, min_step=POSITION_M)
    s = np.linspace(0.0, 6.0, 50)  # more points than the trail keeps: its oldest nodes are dropped
    helix = np.column_stack((np.cos(s), np.sin(s), 0.05 * s))
    wire = Wire(viser_server.get_port())
    page = PageLines("/helix")
    try:
        wire.take()
        for p in helix:
            loop.run(lambda p=p: (trail.append(p), trail.draw()))
            assert page.apply(wire.take()) <= CHUNK - 1  # a chunk of CHUNK points has CHUNK - 1 segments
            points = trail.points()
            whole = np.stack((points[:-1], points[1:]), axis=1)
            np.testing.assert_allclose(page.segments(), whole, atol=1e-6)  # float32 on the wire
        np.testing.assert_allclose(trail.points(), helix[-len(trail) :])
        assert 40 - CHUNK <= len(trail) <= 40
        assert not loop.run(lambda: trail.append(helix[-1] + np.array([0.5 * POSITION_M, 0.0, 0.0])))
        loop.run(trail.draw)
        assert page.apply(wire.take()) == 0
    finally:
        wire.close()
        loop.run(trail.remove)


def _drawn_at(rows: list[tuple[float, dict[str, float | None]]], name: str, t: float) -> float | None:
    """The value uPlot's straight line between two rows shows at `t` (None in a gap)."""
    times = [r[0] for r in rows]
    i = int(np.searchsorted(times, t, side="right")) - 1
    if i >= len(rows) - 1:
        return rows[-1][1].get(name)
    a, b = rows[i], rows[i + 1]
    va, vb = a[1].get(name), b[1].get(name)
    if va is None or vb is None:
        return None if t != a[0] or va is None else va
    return va + (t - a[0]) / (b[0] - a[0]) * (vb - va)


def test_a_charts_kept_rows_draw_its_whole_history_within_twice_its_resolution() -> None:
    """600 rows of two series (a still stretch with noise under the resolution, a ramp, steps, a gap, noise above
    the resolution): the lines between the kept rows are within 2 x resolution of every recorded value, a gap
    shows as a gap, and the still stretch costs a few rows, not one a frame."""
    rng = np.random.default_rng(22)
    res = 1e-3
    history = PlotHistory(("a", "b"), res)
    recorded = []
    for k in range(600):
        t = 0.1 * k
        a = 1.0 + rng.uniform(-0.4, 0.4) * res if k < 200 else 1.0 + 0.01 * (k - 200) if k < 300 else float(k // 50)
        b = None if 350 <= k < 380 else (0.0 if k < 400 else rng.normal(0.0, 0.1))
        values = {"a": a, "b": b}
        history.add(t, values)
        recorded.append((t, values))
        if k == 199:
            assert len(history.rows(0.0)) <= 4  # the still stretch
    rows = history.rows(0.0)
    assert rows[-1][0] == recorded[-1][0]  # the lines reach the newest row
    for t, values in recorded:
        for name, v in values.items():
            drawn = _drawn_at(rows, name, t)
            if v is None:
                assert drawn is None, (name, t)
            else:
                assert drawn is not None and abs(drawn - v) <= 2 * res + 1e-12, (name, t, v, drawn)
    # a window that starts between two kept rows begins at its start, on the line between them
    start = 25.05
    windowed = history.rows(start)
    assert windowed[0][0] == start
    assert abs(windowed[0][1]["a"] - _drawn_at(rows, "a", start)) < 1e-12
