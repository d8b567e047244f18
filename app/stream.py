"""The teleoperation stream, `/api/stream`: a websocket on which a device sends target poses as fast as it makes
them and gets the state back at the rate it asks for.

Client to server, JSON text messages, each either or both of:

- a target, checked as `PUT /api/target` checks one: `{"position": [x, y, z], "direction": [dx, dy, dz]}` (or
  `"orientation": [w, x, y, z]`; `"heading": h` for the planar robot), with an optional `"seq": n` that the state
  messages echo once the loop steps towards that target;
- `{"rate": hz}`: state messages per second, at most `MAX_RATE` (0, the default, sends none).

Server to client: `{"type": "state", "dropped", "t", "seq", "at", "target_position", "ee_position", "q", "qdot",
"paused", "fault", "overruns", "steps"}` (`seq` of the target in use, `at` the loop's `time.monotonic()` of the
snapshot), and `{"type": "error", "detail": ...}` for a bad message, which changes nothing and leaves the socket
open.

The newest target wins: each goes to the loop at once without a reply, and the loop applies the newest it has
before each step, so a fast device never builds a queue. The token and Origin checks are the access middleware's.

Bounds (app/limits.py): a message over `STREAM_MAX_MESSAGE` bytes closes the socket with 1009 and a reason; past
`STREAM_RATE` messages a second (a burst of `STREAM_BURST`) a message waits for its turn and a newer one replaces
it, so a flood costs the server a read per message and the loop nothing; a state message the client is not reading
fast enough is dropped, never queued (`dropped` in the next one counts them). A visitor's stream closes with
`SESSION_ENDED` (4410) and the reason when its session ends.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import Callable

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import Field, ValidationError

from app.api.models import Coordinate, TargetIn
from app.api.state_document import json_safe
from app.commands import target_command
from app.limits import SESSION_ENDED, STREAM_BURST, STREAM_MAX_MESSAGE, STREAM_RATE, TOO_BIG, TokenBucket
from app.rate_limited_log import RateLimitedLog
from app.session_like import SessionLike
from app.state_block import Snapshot
from app.transport import SessionError
from app.visitors import VisitorSession
from tb_core.scenario.schema import describe_errors

log = logging.getLogger(__name__)

MAX_RATE = 1000.0  # state messages per second
router = APIRouter()
_closing: set[asyncio.Task[None]] = set()  # streams being closed because their session ended


class StreamIn(TargetIn):
    """A stream message: a target (the fields of `TargetIn`), a rate, or both."""

    position: list[Coordinate] | None = None  # type: ignore[assignment]  # checked as TargetIn's when present
    seq: int | None = Field(None, ge=0, description="echoed in the state messages once the loop uses this target")
    rate: float | None = Field(None, ge=0.0, le=MAX_RATE, description="state messages per second")


def state_message(snap: Snapshot, dropped: int = 0) -> str:
    """The compact state a teleoperation client needs, as JSON (`dropped`: states not sent to a slow reader)."""
    return json.dumps(
        json_safe(
            {
                "type": "state",
                "dropped": dropped,
                "t": snap.t,
                "seq": snap.teleop_seq,
                "at": snap.wall,
                "target_position": snap.target_position,
                "ee_position": snap.ee_position,
                "q": snap.q,
                "qdot": snap.qdot,
                "paused": snap.paused,
                "fault": None if snap.fault is None else snap.fault.__dict__,
                "overruns": snap.loop.overruns,
                "steps": snap.loop.steps,
            }
        )
    )


def _apply(session: SessionLike, raw: str) -> float | None:
    """Act on one message; the new rate if it asks one. ValueError naming the bad field otherwise."""
    try:
        msg = StreamIn.model_validate_json(raw)
    except ValidationError as exc:
        raise ValueError(describe_errors(exc)) from None
    if msg.position is not None:
        target = TargetIn.model_validate(msg.model_dump(include={"position", "heading", "direction", "orientation"}))
        kwargs = target_command(session.snapshot, target.position, target.heading, target.direction, target.orientation)
        session.stream_target(**kwargs, seq=msg.seq)
    elif msg.rate is None:
        raise ValueError("a message needs a position (a target) or a rate")
    return msg.rate


@router.websocket("/api/stream")
async def stream(ws: WebSocket) -> None:
    await _serve(ws, ws.app.state.session)


@router.websocket("/api/sessions/{session_id}/stream")
async def visitor_stream(ws: WebSocket, session_id: str) -> None:
    """The same stream on a visitor's session (per-visitor mode); an unknown id is refused before the handshake."""
    visitors = ws.app.state.visitors
    session = None if visitors is None else visitors.get(session_id)
    if session is None:
        await ws.close(code=4404, reason="no such session")
        return
    await _serve(ws, session)


async def _serve(ws: WebSocket, session: SessionLike) -> None:
    await ws.accept()
    rate = asyncio.Event()  # set when the client changes its rate
    period: list[float] = [0.0]  # seconds between state messages (0: none)
    garbage = RateLimitedLog(log, f"bad stream message from {ws.client.host if ws.client else '?'}")
    sender = asyncio.create_task(_send_states(ws, session, period, rate))
    bucket = TokenBucket(STREAM_RATE, STREAM_BURST)
    waiting: list[str] = []  # the newest message past the rate, at most one
    turn: asyncio.Task[None] | None = None  # applies `waiting` once the bucket allows

    async def handle(raw: str) -> None:
        try:
            new_rate = _apply(session, raw)
        except ValueError as exc:
            garbage.log(str(exc))
            await ws.send_text(json.dumps({"type": "error", "detail": str(exc)}))
            return
        except SessionError as exc:
            await ws.send_text(json.dumps({"type": "error", "detail": str(exc)}))
            return
        if new_rate is not None:
            period[0] = 1.0 / new_rate if new_rate > 0 else 0.0
            rate.set()

    async def next_turn() -> None:
        while waiting:
            await asyncio.sleep(bucket.delay())
            if bucket.take():
                await handle(waiting.pop())

    unregister = session.stream_opened(_closer(ws)) if isinstance(session, VisitorSession) else None
    try:
        while True:
            raw = await ws.receive_text()
            # a message has at least as many bytes as characters: encode only one that may fit
            size = len(raw) if len(raw) > STREAM_MAX_MESSAGE else len(raw.encode())
            if size > STREAM_MAX_MESSAGE:
                await ws.close(TOO_BIG, f"a stream message is at most {STREAM_MAX_MESSAGE} bytes, got {size}")
                return
            if turn is None or turn.done():
                if bucket.take():
                    await handle(raw)
                    continue
                turn = asyncio.create_task(next_turn())
            waiting[:] = [raw]  # a newer message replaces the one waiting: the loop would only use the newest
    except (WebSocketDisconnect, RuntimeError, KeyError):  # closed, or a binary frame (receive_text: KeyError)
        pass
    finally:
        if unregister is not None:
            unregister()
        for task in (sender, turn):
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task


def _closer(ws: WebSocket) -> Callable[[str], None]:
    """What a visitor's session calls, from any thread, to close this stream with a reason when it ends."""
    loop = asyncio.get_running_loop()

    async def close(reason: str) -> None:
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):
            await ws.close(SESSION_ENDED, reason[:120])  # a close frame's reason is at most 123 bytes

    def start(reason: str) -> None:
        task = loop.create_task(close(reason))
        _closing.add(task)  # held until done: the event loop keeps only a weak reference to a task
        task.add_done_callback(_closing.discard)

    def close_soon(reason: str) -> None:
        with contextlib.suppress(RuntimeError):  # the server's event loop has ended: so has the socket
            loop.call_soon_threadsafe(start, reason)

    return close_soon


async def _send_states(ws: WebSocket, session: SessionLike, period: list[float], rate: asyncio.Event) -> None:
    """State messages every period[0] seconds (none while it is 0), each from the latest snapshot. A state due while
    the previous one is still being written (a reader slower than the rate) is dropped, not queued."""
    last_seq = -1
    dropped = 0
    writing: asyncio.Task[None] | None = None
    loop = asyncio.get_running_loop()
    next_t = loop.time()
    try:
        while True:
            if period[0] <= 0:
                await rate.wait()
                rate.clear()
                next_t = loop.time()
                continue
            snap = session.snapshot
            if snap.seq != last_seq:
                if writing is not None and not writing.done():
                    dropped += 1
                else:
                    if writing is not None:
                        writing.result()  # a failed write (the socket closed) ends the stream's sender
                    last_seq = snap.seq
                    writing = asyncio.create_task(ws.send_text(state_message(snap, dropped)))
            next_t = max(next_t + period[0], loop.time())
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(rate.wait(), next_t - loop.time())  # a new rate applies at once
            rate.clear()
    finally:
        if writing is not None:
            writing.cancel()
