"""Per-visitor mode's pages: each browser tab its own page (viser's client-scoped GUI and scene) on the visitor
session its URL names, `/visit/{id}` for its owner and `/watch/{viewer key}` for a share link's viewers.

app/visitor_routes.py serves those URLs and forwards their websockets to viser under the same path; here, each new
viser client's path picks its session. A page open on a session keeps it from being reaped as idle.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Literal

import viser

from app.ui.page import UI
from app.ui.share_panel import Sharing
from app.ui.viser_loop import ViserLoop
from app.visitors import VISIT, WATCH, Visitors, VisitorSession, WatchedSession, watch_path

log = logging.getLogger(__name__)


def connection_path(server: viser.ViserServer, client: viser.ClientHandle) -> str:
    """The path of the websocket request a client connected with (the one app/visitor_routes.py forwarded)."""
    # viser 1.1.1 gives a client's handle no view of its request; its websocket server keeps each connection
    connection = server._websock_server._live_connections.get(client.client_id)
    request = None if connection is None else connection.request
    return "" if request is None else request.path.partition("?")[0]


class VisitorPages:
    """Builds a page for every viser client on the session of its path, and ends it when the client leaves or the
    session closes."""

    def __init__(self, server: viser.ViserServer, visitors: Visitors) -> None:
        self.server = server
        self.visitors = visitors
        self.viser_loop = ViserLoop(server)
        self._lock = threading.Lock()  # the tables below
        self._pages: dict[int, tuple[UI, VisitorSession]] = {}
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        visitors.on_closed(self._session_closed)
        visitors.on_unlisted(self._session_unlisted)

    def start(self) -> None:
        """Pages are built as browsers connect: nothing to start."""

    def stop(self) -> None:
        with self._lock:
            pages, self._pages = list(self._pages.values()), {}
        for ui, _ in pages:
            ui.stop()

    def page(self, client_id: int) -> UI | None:
        """The page of one viser client, if it has one."""
        with self._lock:
            entry = self._pages.get(client_id)
        return None if entry is None else entry[0]

    def pages(self, session: VisitorSession) -> int:
        """How many pages are open on `session` (tests)."""
        with self._lock:
            return sum(1 for _, s in self._pages.values() if s is session)

    def share_link(self, session: VisitorSession) -> str:
        """The viewer key is the link's only key: it never carries the operator's token (app/access.py)."""
        return watch_path(session)

    def _sharing_of(self, path: str) -> Sharing | None:
        """The session a page's path names, and whether the page watches it (and came from the full-server list)."""
        if path.startswith(VISIT):
            session = self.visitors.get(path.removeprefix(VISIT))
            return None if session is None else Sharing(session, False, self.share_link(session))
        if path.startswith(WATCH):
            key = path.removeprefix(WATCH)
            session = self.visitors.watched(key)
            return (
                None
                if session is None
                else Sharing(session, True, self.share_link(session), session.is_listed_key(key))
            )
        return None

    # ------------------------------------------------------------------ viser's callbacks (its thread pool)
    def _connect(self, client: viser.ClientHandle) -> None:
        sharing = self._sharing_of(connection_path(self.server, client))
        if sharing is None:  # ended between the page's request and its websocket
            self.viser_loop.run(lambda: _ended(client))
            return
        session = sharing.session
        shown = WatchedSession(session, sharing.may_drive) if sharing.viewer else session
        ui = UI(self.server, shown, client, sharing)
        with self._lock:
            self._pages[client.client_id] = (ui, session)
            session.page_opened(watcher=sharing.viewer)
        ui.start()
        log.info(
            "page %d opened on visitor session %s...%s",
            client.client_id,
            session.id[:6],
            (" (listed viewer)" if sharing.listed else " (viewer)") if sharing.viewer else "",
        )
        # viser forgets a client before telling of its leaving: one that left while its page was built is gone
        # from its clients now, whether or not `_disconnect` ran before the page was registered
        if client.client_id not in self.server.get_clients():
            self._disconnect(client)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            entry = self._pages.pop(client.client_id, None)
        if entry is not None:
            ui, session = entry
            ui.stop()
            session.page_closed(watcher=ui.sharing is not None and ui.sharing.viewer)

    def _session_closed(self, session: VisitorSession) -> None:
        self._end_pages(session, lambda _: True, _ended)

    def _session_unlisted(self, session: VisitorSession) -> None:
        """Its owner stopped letting visitors watch it: the pages its listed link opened end (the link is revoked)."""
        self._end_pages(session, lambda ui: ui.sharing is not None and ui.sharing.listed, _unlisted)

    def _end_pages(
        self, session: VisitorSession, which: Callable[[UI], bool], tell: Callable[[viser.ClientHandle], None]
    ) -> None:
        with self._lock:
            ended = [(cid, ui) for cid, (ui, s) in self._pages.items() if s is session and which(ui)]
            for cid, _ in ended:
                del self._pages[cid]
        clients = self.server.get_clients()
        for cid, ui in ended:
            ui.stop()
            if not session.closed:
                session.page_closed(watcher=ui.sharing is not None and ui.sharing.viewer)
            client = clients.get(cid)
            if client is not None:
                self.viser_loop.submit(lambda client=client: tell(client))


def _unlisted(client: viser.ClientHandle) -> None:
    """Tell a listed page's watcher that the owner stopped letting visitors watch."""
    _tell(
        client,
        "No longer shared",
        "Its owner stopped letting visitors watch this session. Open the server's address again for a seat.",
        "yellow",
    )


def _ended(client: viser.ClientHandle) -> None:
    """Tell a page that its session is gone, and how to get another."""
    _tell(
        client,
        "This session has ended",
        "It was closed, or idle too long. Open the server's address again for a new one.",
        "red",
    )


def _tell(client: viser.ClientHandle, title: str, body: str, color: Literal["red", "yellow"]) -> None:
    """A notice that stays until its reader closes it: the page has nothing more to show."""
    client.add_notification(title=title, body=body, color=color, with_close_button=True, auto_close_seconds=None)
