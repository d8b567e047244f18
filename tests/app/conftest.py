"""Fixtures shared by the tests of the page's drawings."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import viser

from app.server import free_port


@pytest.fixture(scope="module")
def viser_server() -> Iterator[viser.ViserServer]:
    """A real viser server on a free loopback port, for one module's drawings (no browser: the tests read what it
    sends or holds)."""
    server = viser.ViserServer("127.0.0.1", free_port(), verbose=False)
    try:
        yield server
    finally:
        server.stop()
