"""Reading a replay file back: viser's embedded recording decoded here as its client decodes it."""

from __future__ import annotations

import base64
import re
from typing import Any

import msgspec
import zstandard


def embedded_recording(scene_html: str) -> dict[str, Any]:
    """The recording inside a replay file's text: viser 1.1.1's format (an 8-byte size, then zstd of an 8-byte
    msgpack length, the msgpack document and its binary buffers)."""
    found = re.search(r'window\.__VISER_EMBED_DATA__="([A-Za-z0-9+/=]+)"', scene_html)
    assert found, "no embedded recording in the replay"
    data = base64.b64decode(found.group(1))
    inner = zstandard.ZstdDecompressor().decompress(data[8:], max_output_size=int.from_bytes(data[:8], "little"))
    length = int.from_bytes(inner[:8], "little")
    return msgspec.msgpack.decode(inner[8 : 8 + length])
