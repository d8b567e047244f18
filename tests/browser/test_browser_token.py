"""The page in a real headless Chromium (tests/support/browser.py) on a server that asks a token: the URL the server
prints works, a URL without the token does not connect.
"""

from __future__ import annotations

import time

import pytest
from support.browser import browser_context

from app.access import AccessPolicy
from app.server import App, free_port

pytestmark = pytest.mark.browser


def test_page_works_through_the_token_in_its_url() -> None:
    """Opened without the token the page is refused and no viser client appears; opened with the printed URL
    (?token=...) it connects and its Pause button pauses the server's loop."""
    port = free_port()
    app = App("127.0.0.1", port, "usm-teleop", policy=AccessPolicy.for_bind("127.0.0.1", port, token="page-token"))
    app.start()
    try:
        with browser_context(900, 600) as context:
            page = context.new_page()
            assert page.goto(app.base_url).status == 401
            time.sleep(1.0)
            assert not app.viser.get_clients()
            assert "token=page-token" in app.url
            assert page.goto(app.url).status == 200
            page.get_by_role("button", name="Pause").click(timeout=30_000)
            deadline = time.monotonic() + 20
            while not app.session.snapshot.paused:
                assert time.monotonic() < deadline, "the page's Pause never reached the loop"
                time.sleep(0.1)
            assert app.viser.get_clients()
    finally:
        app.stop()
