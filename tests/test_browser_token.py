"""The page in a real headless Chromium on a server that asks a token: the URL the server prints works, a URL
without the token does not connect.

Needs Debian's chromium at /usr/bin/chromium; with TB_REQUIRE_BROWSER=1 (CI) a missing browser is a failure.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time

import pytest
from test_browser import CHROMIUM, FLAGS

from app.access import AccessPolicy
from app.server import App, free_port

pytestmark = pytest.mark.browser


def test_page_works_through_the_token_in_its_url() -> None:
    """Opened without the token the page is refused and no viser client appears; opened with the printed URL
    (?token=...) it connects and its Pause button pauses the server's loop."""
    if not CHROMIUM.is_file():
        if os.environ.get("TB_REQUIRE_BROWSER") == "1":
            pytest.fail(f"{CHROMIUM} is missing")
        pytest.skip(f"{CHROMIUM} is missing")
    from playwright.sync_api import sync_playwright

    port = free_port()
    app = App("127.0.0.1", port, "usm-teleop", policy=AccessPolicy.for_bind("127.0.0.1", port, token="page-token"))
    app.start()
    profile = tempfile.mkdtemp(prefix="tb-chromium-")
    try:
        with sync_playwright() as pw:
            context = pw.chromium.launch_persistent_context(profile, executable_path=str(CHROMIUM), args=FLAGS,
                                                            viewport={"width": 900, "height": 600})  # fmt: skip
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
            context.close()
    finally:
        app.stop()
        shutil.rmtree(profile, ignore_errors=True)
