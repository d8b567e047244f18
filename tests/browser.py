"""Headless Chromium for the browser tests: Debian's chromium driven by playwright, one fresh profile per context.

Needs Debian's chromium at /usr/bin/chromium; with TB_REQUIRE_BROWSER=1 (CI) a missing browser is a failure, else
the test is skipped.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = Path("/usr/bin/chromium")
# SwiftShader gives WebGL without a GPU; the rest keeps Chromium off the network, which this machine has not
FLAGS = ["--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]  # fmt: skip


def require_chromium() -> Path:
    """The browser's path; skips the test (fails it under TB_REQUIRE_BROWSER=1) when it is not installed."""
    if CHROMIUM.is_file():
        return CHROMIUM
    message = f"{CHROMIUM} is missing (apt-get install -y chromium)"
    if os.environ.get("TB_REQUIRE_BROWSER") == "1":
        pytest.fail(message)
    pytest.skip(message)


@contextlib.contextmanager
def browser_context(width: int = 1100, height: int = 720, **options: Any) -> Iterator[Any]:
    """A playwright browser context of its own profile (its own cookies and storage), closed and removed after."""
    from playwright.sync_api import sync_playwright

    chromium = require_chromium()
    profile = tempfile.mkdtemp(prefix="tb-chromium-")
    try:
        with sync_playwright() as pw:
            context = pw.chromium.launch_persistent_context(profile, executable_path=str(chromium), args=FLAGS,
                                                            viewport={"width": width, "height": height},
                                                            **options)  # fmt: skip
            try:
                yield context
            finally:
                context.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def wait(predicate: Callable[[], Any], timeout: float = 20.0, what: str = "condition") -> Any:
    """Poll `predicate` until it is truthy; its value, or AssertionError naming `what` after `timeout` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.1)
