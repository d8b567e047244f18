"""Shared fixtures: a live server (session loop + viser + API) on a free loopback port."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest

from app.server import App, free_port


@pytest.fixture(scope="module")
def live_app() -> Iterator[App]:
    """The whole server in-process, serving usm-teleop with the fault-injection test hook on."""
    app = App("127.0.0.1", free_port(), "usm-teleop", test_hooks=True)
    app.start()
    try:
        yield app
    finally:
        app.stop()


@pytest.fixture(scope="module")
def api(live_app: App) -> Iterator[httpx.Client]:
    """An HTTP client on the live server (real sockets, not a test transport)."""
    with httpx.Client(base_url=live_app.url.rstrip("/"), timeout=30.0) as client:
        yield client


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark by folder: tests/browser/ drives Chromium, tests/app/ starts servers (`-m "not browser and not server"`
    is the library alone). `slow` is a decorator on each long test instead: with it, `-m "not slow and not browser
    and not server"` is the README's fast loop."""
    for item in items:
        parts = item.path.parts
        if "browser" in parts[-2:-1]:
            item.add_marker(pytest.mark.browser)
        if "app" in parts[-2:-1]:
            item.add_marker(pytest.mark.server)
