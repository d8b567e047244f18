"""The one way the page changes anything: a command to the session, whose rejection the asking browser sees."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import viser

from app.commands import target_command
from app.session_like import SessionLike
from app.state_block import Snapshot
from app.transport import SessionError
from app.ui.viser_loop import ViserLoop

log = logging.getLogger(__name__)

SLOW_TIMEOUT = 30.0  # s: loading a scenario or copying the trace can take this long on a busy machine


def always() -> bool:
    return True


class Commands:
    """Sends commands to the session from the widgets' callbacks (viser runs them in a thread pool); a page that
    may not drive (a viewer's, `may_drive` False) sends none and tells its browser why."""

    def __init__(self, session: SessionLike, viser_loop: ViserLoop, may_drive: Callable[[], bool] = always) -> None:
        self.session = session
        self.viser_loop = viser_loop
        self.may_drive = may_drive
        self._lock = threading.Lock()

    @property
    def snapshot(self) -> Snapshot:
        """The latest snapshot: what the callbacks compare a widget's new value with."""
        return self.session.snapshot

    def show(self, fn: Callable[[], Any]) -> None:
        """A write to viser from a callback: on viser's event loop, like every other (`viser_loop`)."""
        self.viser_loop.run(fn)

    def send(self, client: viser.ClientHandle | None, op: str, **kwargs: Any) -> bool:
        """Send a command; show a rejection to the browser that asked. True when the session accepted it."""
        if not self.may_drive():
            log.info("UI command %s from a viewer's page: not sent", op)
            if client is not None:
                self.show(
                    lambda: client.add_notification(
                        title="You are watching",
                        body="Only this session's owner drives it (they can let viewers drive).",
                        color="yellow",
                        auto_close_seconds=6.0,
                    )
                )
            return False
        try:
            with self._lock:
                self.session.call(op, timeout=SLOW_TIMEOUT if op == "scenario" else None, **kwargs)
            return True
        except (ValueError, SessionError) as exc:
            self._rejected(client, op, exc)
            return False

    def send_target(
        self,
        client: viser.ClientHandle | None,
        position: list[float],
        heading: float | None = None,
        direction: list[float] | None = None,
    ) -> bool:
        """`send` a target once the command layer's checks pass (app/commands.py: the API's and the stream's, on the
        snapshot's reach); a refused one is shown as the loop's rejections are."""
        if not self.may_drive():
            return self.send(client, "set_target")  # sends nothing, and tells a viewer why
        try:
            kwargs = target_command(self.snapshot, position, heading, direction)
        except ValueError as exc:
            self._rejected(client, "set_target", exc)
            return False
        return self.send(client, "set_target", **kwargs)

    def _rejected(self, client: viser.ClientHandle | None, op: str, exc: Exception) -> None:
        """Log a refused command and show why to the browser that asked."""
        log.info("UI command %s rejected: %s", op, exc)
        if client is not None:
            title, body = f"{op} rejected", str(exc)
            self.show(lambda: client.add_notification(title=title, body=body, color="red", auto_close_seconds=6.0))
