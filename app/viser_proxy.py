"""Viser's page and websocket on the API's port: `/` serves viser's client, its websocket goes to viser on loopback.

Viser listens on a loopback port only, so that one public port (uvicorn's) carries the page, its websocket and
`/api/*`. `create_app` puts the page's HTML in `app.state.index_html` and viser's port in `app.state.viser_port`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from pathlib import Path

import msgspec
import viser
import websockets
from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse
from websockets.asyncio.client import ClientConnection

from app.limits import PAGE_BURST, PAGE_RATE, POLICY, TokenBucket
from app.rate_limited_log import RateLimitedLog

log = logging.getLogger(__name__)

VISER_INDEX = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"

router = APIRouter()


@router.get("/", include_in_schema=False)
def index(request: Request) -> HTMLResponse:
    return HTMLResponse(request.app.state.index_html)


@router.websocket("/")
async def viser_socket(ws: WebSocket) -> None:
    await forward_to_viser(ws, "/")


async def forward_to_viser(ws: WebSocket, path: str) -> None:
    """Forward a page's websocket to viser's own server on loopback under `path` (which tells viser's side whose
    page it is: app/ui/visitor_pages.py), both ways, message by message."""
    offered = ws.scope.get("subprotocols", [])
    protocol = next((p for p in offered if p.startswith("viser-v")), None)
    await ws.accept(subprotocol=protocol)
    try:
        async with websockets.connect(
            f"ws://127.0.0.1:{ws.app.state.viser_port}{path}",
            subprotocols=[protocol] if protocol else None,
            max_size=None,
            compression=None,
            open_timeout=10,
        ) as upstream:
            await _forward(ws, upstream)
    except (WebSocketDisconnect, websockets.ConnectionClosed, OSError) as exc:
        log.debug("websocket forward ended: %s", exc)
    finally:
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):
            await ws.close()


async def _forward(ws: WebSocket, upstream: ClientConnection) -> None:
    """Both directions at once, until either side closes."""
    tasks = [asyncio.create_task(_to_browser(upstream, ws)), asyncio.create_task(_to_viser(ws, upstream))]
    done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    for task in pending:
        task.cancel()
    for task in done:  # a closed socket on either side is the normal end
        exc = task.exception()
        if exc is not None and not isinstance(exc, WebSocketDisconnect | websockets.ConnectionClosed):
            log.warning("websocket forward failed: %r", exc)


async def _to_browser(upstream: ClientConnection, ws: WebSocket) -> None:
    async for message in upstream:
        if isinstance(message, bytes):
            await ws.send_bytes(message)
        else:
            await ws.send_text(message)


async def _to_viser(ws: WebSocket, upstream: ClientConnection) -> None:
    """Browser to viser, dropping what is not a MessagePack frame: viser would log a traceback for each and close
    the page's connection; here each socket's garbage is logged at most every few seconds. A page sending over
    PAGE_RATE messages a second, sustained, is closed (frames over MAX_FRAME never get here: uvicorn closes them)."""
    garbage = RateLimitedLog(log, f"dropped a malformed viser message from {ws.client.host if ws.client else '?'}")
    bucket = TokenBucket(PAGE_RATE, PAGE_BURST)
    while True:
        message = await ws.receive()
        if message["type"] == "websocket.disconnect":
            return
        if not bucket.take():
            reason = f"over {PAGE_RATE:.0f} messages/s from this page"
            log.warning("closed a page's websocket from %s: %s", ws.client.host if ws.client else "?", reason)
            await ws.close(POLICY, reason)
            return
        data = message.get("bytes")
        if data is None:
            garbage.log("a text frame (viser speaks binary MessagePack)")
            continue
        try:
            msgspec.msgpack.decode(data)
        except msgspec.DecodeError as exc:
            garbage.log(str(exc))
            continue
        await upstream.send(data)
