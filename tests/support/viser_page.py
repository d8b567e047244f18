"""A page's websocket without a browser: viser's subprotocol, the first message a browser's page sends, and the
messages the server sends it."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import msgspec
import viser
import websockets.sync.client
import zstandard
from viser._messages import ViewerCameraMessage

# what a browser's page sends first (its camera): viser counts a page as open from it
CAMERA = msgspec.msgpack.encode(
    ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(1.0, 1.0, 1.0),
        fov=1.0,
        near=0.01,
        far=100.0,
        image_height=480,
        image_width=640,
        look_at=(0.0, 0.0, 0.0),
        up_direction=(0.0, 0.0, 1.0),
    ).as_serializable_dict()
)


@contextmanager
def page_socket(url: str) -> Iterator[websockets.sync.client.ClientConnection]:
    """A websocket on the page at `url` (ws://...) that has sent its camera, as a browser's page does."""
    protocol = [f"viser-v{viser.__version__}"]
    with websockets.sync.client.connect(url, subprotocols=protocol, max_size=None) as ws:  # type: ignore[arg-type]
        ws.send(CAMERA)
        yield ws


def page_messages(frame: bytes) -> list[dict]:
    """The messages of one frame the server sent a page: viser 1.1.1's wire format (infra/_infra.py), a 16-byte
    header of two sizes, the zstd-compressed msgpack of the window, then the binary buffers (left out here)."""
    size, compressed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + compressed], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])
