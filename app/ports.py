"""A free loopback port: a leaf module, so that anything (the server, a replay's private viser server, tests) can ask
for one without importing the server."""

from __future__ import annotations

import socket


def free_port(host: str = "127.0.0.1") -> int:
    """A port that was free a moment ago (for viser's internal port and for tests)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
