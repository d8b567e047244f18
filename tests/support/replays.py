"""Replays in tests: a server whose robot moves on its own (to record), and a replay file read back (viser's embedded
recording decoded as its client decodes it)."""

from __future__ import annotations

import base64
import contextlib
import re
from collections.abc import Iterator
from typing import Any

import msgspec
import zstandard

from app.server import App, free_port


def embedded_recording(scene_html: str) -> dict[str, Any]:
    """The recording inside a replay file's text: viser 1.1.1's format (an 8-byte size, then zstd of an 8-byte
    msgpack length, the msgpack document and its binary buffers)."""
    found = re.search(r'window\.__VISER_EMBED_DATA__="([A-Za-z0-9+/=]+)"', scene_html)
    assert found, "no embedded recording in the replay"
    data = base64.b64decode(found.group(1))
    inner = zstandard.ZstdDecompressor().decompress(data[8:], max_output_size=int.from_bytes(data[:8], "little"))
    length = int.from_bytes(inner[:8], "little")
    return msgspec.msgpack.decode(inner[8 : 8 + length])


@contextlib.contextmanager
def moving_server() -> Iterator[App]:
    """The whole server on lwr-ellipse, whose target goes round an ellipse on its own (for 18.8 s of simulated time,
    then the run pauses: `reset` and `resume` start it again)."""
    app = App("127.0.0.1", free_port(), "lwr-ellipse")
    app.start()
    try:
        yield app
    finally:
        app.stop()
