"""Per-visitor sessions: each visitor's own loop, in host processes shared by many (app/host.py).

`Visitors` hands out sessions under unguessable ids (`secrets.token_urlsafe`), at most `max_sessions` of them,
closes those idle for `idle_timeout` seconds, and spreads them over `hosts` host processes (one per core by default:
a loop's step holds its process's interpreter, so one process cannot use two cores). A host that dies takes its
sessions' loops with it: the supervisor starts another and reopens each session on its scenario, as the shared
session's supervisor restarts its loop.
"""

from __future__ import annotations

import itertools
import logging
import os
import secrets
import string
import threading
import time
from collections.abc import Callable
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, replace
from typing import Any

from app.host import CLOSE, OPEN, SESSION, host_main
from app.loop.liveness import START_TIMEOUT, STUCK_AFTER, SUPERVISE_PERIOD, LoopHealth, busy_text, staleness
from app.session_like import SessionLike, command_with_deadline
from app.state_block import Fault, Snapshot, StateBlock, StateReader
from app.transport import Applied, ProcessTransport, SessionError

log = logging.getLogger(__name__)

IDLE_TIMEOUT = 600.0  # s without a request, an open page or an open stream before a visitor's session is closed
# s a session whose pages have all closed, with no stream open and no request since, keeps its seat: a tab closed
# (or a crawler that ran the page) must not hold one of the few seats for the whole idle timeout
PAGE_GRACE = 60.0
REAP_PERIOD = 5.0  # s between two looks for idle sessions
# s a session seated for a page (`/`) waits for that page: a client that never opens it (a crawler, a script
# fetching `/`) must not hold a seat for the whole idle timeout
CLAIM_TIMEOUT = 60.0


def default_max_sessions() -> int:
    """Seats for visitors driving lwr-teleop at 1 kHz: one per core. On the 2-core machine `bench/capacity.py`
    measured two such sessions at 0.8-0.9 % overrun steps each and three at 10 %."""
    return os.cpu_count() or 1


VISIT, WATCH = "/visit/", "/watch/"  # a visitor's page: its owner's by id, its viewers' by viewer key
JOIN = "/join/"  # + the join key: seats a new visitor (the link to give visitors instead of the operator's token)


def visit_path(session: VisitorSession) -> str:
    return VISIT + session.id


def watch_path(session: VisitorSession) -> str:
    return WATCH + session.viewer_key


def listed_watch_path(session: VisitorSession) -> str | None:
    """The watch-only link the full-server page lists, while the session's owner allows it."""
    return None if session.listed_key is None else WATCH + session.listed_key


def join_path(visitors: Visitors) -> str:
    return JOIN + visitors.join_key


JOIN_KEY_ENV = "TB_DEMO_JOIN_KEY"  # the environment's join key, for `tb-demo serve` without --join-key
JOIN_KEY_MIN = 16  # characters: `secrets.token_urlsafe(16)` (the generated one) gives 22, about 128 bits
JOIN_KEY_MAX = 128
URL_SAFE = frozenset(string.ascii_letters + string.digits + "-_")


def check_join_key(key: str, name: str = "join key") -> str:
    """`key` if it can be a join link's key (a URL path segment, long enough not to be guessed); else a ValueError
    that names `name` and what is wrong with the key without repeating it (it is a secret)."""
    if not JOIN_KEY_MIN <= len(key) <= JOIN_KEY_MAX:
        raise ValueError(
            f"{name}: {len(key)} characters, it needs {JOIN_KEY_MIN} to {JOIN_KEY_MAX} "
            "(one is made by: python -c 'import secrets; print(secrets.token_urlsafe(16))')"
        )
    bad = next((i for i, c in enumerate(key) if c not in URL_SAFE), None)
    if bad is not None:
        raise ValueError(
            f"{name}: character {bad + 1} of {len(key)} ({key[bad]!r}) is not URL-safe; "
            "use only A-Z, a-z, 0-9, '-' and '_'"
        )
    return key


class SeatsTakenError(RuntimeError):
    """Every seat is taken (the API answers 503 with this message)."""


@dataclass(frozen=True)
class VisitorInfo:
    """What `GET /api/sessions` shows of a session: nothing that would let another client reach it."""

    scenario: str
    t: float
    viewers: int
    idle_s: float


@dataclass(frozen=True)
class Watchable:
    """What the full-server page shows of a session whose owner lets visitors watch it: its listed link only."""

    scenario: str
    running_s: float  # since it was opened
    watchers: int
    path: str


class VisitorSession(SessionLike):
    """One visitor's session: the `SessionLike` interface (commands, targets, snapshot, health) over its host.

    Two keys reach it: `id` drives it (its owner's page and API routes), `viewer_key` only watches it (the page a
    "share" link opens), unless the owner lets viewers drive. A third, `listed_key`, exists only while its owner
    lets visitors watch it when the server is full: the full-server page lists that link, so it is a key of its
    own, watch-only whatever viewers may do, and revoked when the owner opts out (the share link is not)."""

    def __init__(
        self,
        session_id: str,
        host: _Host,
        timeout: float = 5.0,
        on_unlisted: Callable[[VisitorSession], None] | None = None,
    ) -> None:
        self.id = session_id
        self.viewer_key = secrets.token_urlsafe(16)
        self.timeout = timeout
        self._host = host
        # its state block, for its whole life: a host that replaces a dead one writes on in the same block
        self.block = StateBlock()
        self._reader = StateReader(self.block)
        self._shown: tuple[Snapshot | None, str | None, Snapshot | None] = (None, None, None)
        self.opened_at = self.last_seen = time.monotonic()
        self.owner_pages = 0  # its owner's pages open on it (`/visit/{id}`): a session with one is never idle
        # pages open through a watch link: watching is not its owner's activity, so a watcher neither keeps the
        # session from being reaped nor holds its seat
        self.watchers = 0
        self.viewers_may_drive = False
        self.listed_key: str | None = None
        self._on_unlisted = on_unlisted  # told when its owner stops listing it: the listed pages end
        self.claim_by: float | None = None  # seated for a page that has not opened yet: closed after this time
        self.had_page = False  # a page opened on it once: once they have all closed, PAGE_GRACE applies
        self.streams: dict[int, Callable[[str], None]] = {}  # open `/stream` sockets, each closed with a reason
        self._stream_ids = itertools.count()
        self.restarts = 0
        self.last_failure: str | None = None  # what its last restart was: what died, and that it was reset
        self.last_failure_at: float | None = None  # unix time
        self.running = False  # its loop runs in its host (False while it is opened or reopened)
        self.closed = False

    # ------------------------------------------------------------------ the SessionLike interface
    def command(self, op: str, timeout: float | None = None, **kwargs: Any) -> Applied:
        """As `Session.command`: the loop's result and the step it took effect at, ValueError if it rejected the
        command, SessionError if it did not answer in time (the command is then refused by the loop, never applied
        late)."""
        self.touch()
        return self.send_command(op, timeout, kwargs)

    def send_command(self, op: str, timeout: float | None, kwargs: dict[str, Any]) -> Applied:
        """As `command`, without counting as activity (a watcher's page: app/ui/visitor_pages.py)."""
        timeout = self.timeout if timeout is None else timeout
        return command_with_deadline(lambda deadline: self._host.send(self.id, op, kwargs, deadline), op, timeout)

    def post_latest(self, op: str, kwargs: dict[str, Any]) -> None:
        self.touch()
        self._host.post_latest(self.id, op, kwargs)

    @property
    def snapshot(self) -> Snapshot:
        """The latest whole frame of its state block, with the last restart as a past fault (as the shared
        session's)."""
        snap = self._reader.snapshot()
        assert snap is not None  # a first frame was written before `Visitors.create` returns the session
        failure = self.last_failure
        raw, seen, shown = self._shown
        if raw is snap and seen is failure and shown is not None:
            return shown  # the same object for the same frame: readers cache by identity (app/api/state_document.py)
        shown = snap
        if failure is not None and snap.fault is None:
            shown = replace(snap, fault=Fault(f"{failure} ({self.restarts} restarts)", snap.t, self.restarts, False))
        self._shown = (snap, failure, shown)
        return shown

    @property
    def health(self) -> LoopHealth:
        """Running only while its host lives and its loop published within STALE_AFTER (a stopped or wedged host
        publishes nothing), or said it is busy with a long command (its own or a neighbour's in its host) for less
        than LONG_COMMAND_TIMEOUT."""
        reason = busy = None
        if not (self.running and self._host.alive() and not self.closed):
            reason = "this session's loop is not running (being reopened)"
        elif self.ready:
            reason = staleness(self.snapshot)
            busy = None if reason else busy_text(self.snapshot)
        return LoopHealth(
            running=reason is None,
            restarts=self.restarts,
            last_failure=self.last_failure,
            last_failure_at=self.last_failure_at,
            reason=reason,
            busy=busy,
        )

    @property
    def loop_pid(self) -> int | None:
        return self._host.pid

    @property
    def ready(self) -> bool:
        return self._reader.snapshot() is not None

    def touch(self) -> None:
        self.last_seen = time.monotonic()

    @property
    def viewers(self) -> int:
        """Pages open on it, its owner's and its watchers'."""
        return self.owner_pages + self.watchers

    @property
    def watchable_when_full(self) -> bool:
        return self.listed_key is not None

    def let_watch_when_full(self, allow: bool) -> None:
        """List it on the full-server page (a new listed key) or stop (its listed key no longer opens it)."""
        if not allow:
            was_listed, self.listed_key = self.listed_key is not None, None
            if was_listed and self._on_unlisted is not None:
                self._on_unlisted(self)
        elif self.listed_key is None:
            self.listed_key = secrets.token_urlsafe(16)

    def is_listed_key(self, key: str) -> bool:
        listed = self.listed_key
        return listed is not None and secrets.compare_digest(listed.encode(), key.encode())

    def page_opened(self, watcher: bool = False) -> None:
        if watcher:
            self.watchers += 1
            return
        self.owner_pages += 1
        self.claim_by = None
        self.had_page = True

    def stream_opened(self, close: Callable[[str], None]) -> Callable[[], None]:
        """A `/stream` socket opened on it (activity while open); `close(reason)` ends it if the session ends.
        Returns what to call when the socket closes."""
        key = next(self._stream_ids)
        self.streams[key] = close
        self.touch()

        def closed() -> None:
            self.streams.pop(key, None)
            self.touch()

        return closed

    def page_closed(self, watcher: bool = False) -> None:
        """A page went away: an owner's page's idle time counts from now."""
        if watcher:
            self.watchers = max(0, self.watchers - 1)
            return
        self.owner_pages = max(0, self.owner_pages - 1)
        self.touch()

    def idle_s(self, now: float) -> float:
        return 0.0 if self.owner_pages or self.streams else now - self.last_seen

    def unclaimed(self, now: float) -> bool:
        """Seated for a page that never opened in time."""
        return self.claim_by is not None and now > self.claim_by

    def close_block(self) -> None:
        """Let its state block go (its loop has stopped); its last state stays readable."""
        self._reader.detach()
        self.block.close()

    def rehost(self, host: _Host, cause: str) -> None:
        """Its host died of `cause`: the session goes on in `host` (which reopens its loop on its scenario, from
        the start), one restart more."""
        self._host = host
        self.restarts += 1
        self.running = False
        self.last_failure = f"{cause}; the session was reopened on its scenario from the start"
        self.last_failure_at = time.time()


class WatchedSession:
    """A watch page's view of a visitor session: its state, and its calls (the hierarchy a watcher inspects, a
    trace it downloads, commands once allowed), none of which counts as its owner's activity unless `drives()`
    (a viewer its owner lets drive): a watcher must not keep a seat taken."""

    def __init__(self, session: VisitorSession, drives: Callable[[], bool]) -> None:
        self.session = session
        self._drives = drives

    @property
    def snapshot(self) -> Snapshot:
        return self.session.snapshot

    def call(self, op: str, timeout: float | None = None, **kwargs: Any) -> Any:
        if self._drives():
            return self.session.call(op, timeout, **kwargs)
        return self.session.send_command(op, timeout, kwargs).value


class _Host:
    """One host process and the ids of the sessions in it."""

    def __init__(self, on_exit: Callable[[], None], test_hooks: bool, realtime: bool) -> None:
        self.sessions: set[str] = set()
        self.stuck: str | None = None  # why the supervisor killed it, if it did
        self.transport = ProcessTransport(host_main, (test_hooks, realtime), self._failed, on_exit=on_exit)
        self.transport.start()

    def _failed(self, message: str) -> None:
        log.error("a session host failed: %s", message)

    @property
    def pid(self) -> int | None:
        return self.transport.pid

    def alive(self) -> bool:
        return self.transport.is_alive()

    def kill(self) -> None:
        """SIGKILL the host (stopped or wedged: it cannot be asked); its exit brings the supervisor."""
        self.transport.kill()

    def open(self, session_id: str, scenario: str, block: StateBlock) -> None:
        """Start a session's loop on `scenario`, writing `block`, and wait for it: ValueError for a bad scenario,
        SessionError if it did not start within START_TIMEOUT (it is then closed, should it start later)."""
        self.sessions.add(session_id)
        opened = self.transport.send(OPEN, {"session_id": session_id, "scenario": scenario, "block": block.name})
        try:
            opened.result(timeout=START_TIMEOUT)
        except BaseException as exc:
            self.sessions.discard(session_id)
            if self.alive():
                self.transport.post(CLOSE, {"session_id": session_id})
            if isinstance(exc, FutureTimeout):
                raise SessionError(f"the session's loop did not start within {START_TIMEOUT:.0f} s") from None
            raise

    def close_session(self, session_id: str) -> None:
        self.sessions.discard(session_id)
        if self.alive():
            self.transport.send(CLOSE, {"session_id": session_id}).result(timeout=5.0)

    def send(self, session_id: str, op: str, kwargs: dict[str, Any], deadline: float) -> Any:
        return self.transport.send(SESSION, {"session_id": session_id, "op": op, "kwargs": kwargs}, deadline)

    def post_latest(self, session_id: str, op: str, kwargs: dict[str, Any]) -> None:
        """A newest-wins message to one session's loop (a slot per session: one visitor's flood replaces only its
        own undelivered target)."""
        self.transport.post_latest(SESSION, {"session_id": session_id, "op": op, "kwargs": kwargs}, key=session_id)


class Visitors:
    """The per-visitor sessions of a server: create, find by id, list, close, and reap the idle ones."""

    def __init__(
        self,
        *,
        max_sessions: int | None = None,
        idle_timeout: float = IDLE_TIMEOUT,
        page_grace: float = PAGE_GRACE,
        hosts: int | None = None,
        test_hooks: bool = False,
        realtime: bool = True,
        join_key: str | None = None,
    ) -> None:
        self.max_sessions = default_max_sessions() if max_sessions is None else int(max_sessions)
        if self.max_sessions < 1:
            raise ValueError(f"max_sessions must be at least 1, got {max_sessions}")
        if not idle_timeout > 0:
            raise ValueError(f"idle_timeout must be positive, got {idle_timeout}")
        self.idle_timeout = float(idle_timeout)
        if not page_grace > 0:
            raise ValueError(f"page_grace must be positive, got {page_grace}")
        self.page_grace = float(page_grace)
        self._test_hooks, self._realtime = test_hooks, realtime
        # what the join link (JOIN + key) carries: it only seats visitors, so it can be handed out where the
        # operator's token may not be. A given one keeps the link across restarts; else a new one each start
        self.join_key = secrets.token_urlsafe(16) if join_key is None else check_join_key(join_key)
        # one host per core: a host's loops share its interpreter, so one host cannot use two cores (measured: two
        # driven sessions in one host overran 20 % of their steps, in two hosts 0.9 %)
        n_hosts = max(1, min(self.max_sessions, hosts or os.cpu_count() or 1))
        self._lock = threading.Lock()  # the tables below, and opening and closing
        self._sessions: dict[str, VisitorSession] = {}
        self._closed_listeners: list[Callable[[VisitorSession], None]] = []
        self._unlisted_listeners: list[Callable[[VisitorSession], None]] = []
        self._exited = threading.Event()
        self._hosts = [self._new_host() for _ in range(n_hosts)]
        self._closing = threading.Event()
        self._supervisor = threading.Thread(target=self._supervise, name="tb-visitors", daemon=True)
        self._supervisor.start()

    def _new_host(self) -> _Host:
        return _Host(self._exited.set, self._test_hooks, self._realtime)

    # ------------------------------------------------------------------ seats
    def create(self, scenario: str, claim: bool = False) -> VisitorSession:
        """A new session on `scenario`; SeatsTakenError when every seat is taken, ValueError for an unknown scenario.
        With `claim` it is for a page, and closed unless that page opens within CLAIM_TIMEOUT."""
        with self._lock:
            if len(self._sessions) >= self.max_sessions:
                raise SeatsTakenError(f"all {self.max_sessions} seats are taken, try again in a minute")
            host = min(self._hosts, key=lambda h: len(h.sessions))
            session = VisitorSession(secrets.token_urlsafe(16), host, on_unlisted=self._unlisted)
            self._sessions[session.id] = session
        try:
            host.open(session.id, scenario, session.block)
        except BaseException:
            with self._lock:
                self._sessions.pop(session.id, None)
            session.block.close()
            raise
        session.running = True
        session.touch()  # idle from now, not from before its loop was built
        if claim:
            session.claim_by = session.last_seen + CLAIM_TIMEOUT
        log.info(
            "visitor session %s... opened on %s (%d of %d seats)",
            session.id[:6],
            scenario,
            len(self._sessions),
            self.max_sessions,
        )
        return session

    def ids(self) -> list[str]:
        """Every session's id (for the server's operator and tests, never for a visitor)."""
        return list(self._sessions)

    def get(self, session_id: str) -> VisitorSession | None:
        """The session of this id, or None (unknown, closed or reaped); a lookup counts as activity."""
        session = self._sessions.get(session_id)
        if session is not None:
            session.touch()
        return session

    def watched(self, key: str) -> VisitorSession | None:
        """The session a watch link's key names (its share link's viewer key, or its listed key while it is
        listed), or None; watching is not activity (only its owner's pages and requests are)."""
        return next(
            (
                s
                for s in list(self._sessions.values())
                # bytes: a str holding a non-ASCII character (from a URL) would make compare_digest raise
                if secrets.compare_digest(s.viewer_key.encode(), key.encode()) or s.is_listed_key(key)
            ),
            None,
        )

    def watchable(self) -> list[Watchable]:
        """The running sessions whose owners let visitors watch them when the server is full, oldest first; a
        session whose owner did not opt in is never among them (its share link is a capability)."""
        now = time.monotonic()
        listed = []
        for s in sorted(self._open(), key=lambda s: s.opened_at):
            path = listed_watch_path(s)
            if path is not None:
                listed.append(Watchable(s.snapshot.scenario, round(now - s.opened_at, 1), s.watchers, path))
        return listed

    def on_closed(self, listener: Callable[[VisitorSession], None]) -> None:
        """Call `listener(session)` after a session is closed (by its owner, or reaped): its pages say so."""
        self._closed_listeners.append(listener)

    def on_unlisted(self, listener: Callable[[VisitorSession], None]) -> None:
        """Call `listener(session)` when a session's owner stops letting visitors watch it: the pages its listed
        link opened end."""
        self._unlisted_listeners.append(listener)

    def _unlisted(self, session: VisitorSession) -> None:
        _tell_listeners(self._unlisted_listeners, session, "unlisted")  # the owner's switch takes effect regardless

    def _open(self) -> list[VisitorSession]:
        """The sessions whose loop runs (a session being opened has no snapshot yet)."""
        return [s for s in list(self._sessions.values()) if s.ready]

    def listing(self) -> list[VisitorInfo]:
        now = time.monotonic()
        return [
            VisitorInfo(s.snapshot.scenario, s.snapshot.t, s.viewers, round(s.idle_s(now), 1)) for s in self._open()
        ]

    def close(self, session_id: str, reason: str = "closed by its owner") -> bool:
        """End a session and free its loop, closing its streams with `reason`; False if there was none of that
        id."""
        with self._lock:
            session = self._sessions.pop(session_id, None)
        if session is None:
            return False
        session.closed = True
        for close_stream in list(session.streams.values()):
            close_stream(f"the session ended: {reason}")
        host = next((h for h in self._hosts if session_id in h.sessions), None)
        if host is not None:
            try:
                host.close_session(session_id)
            except (SessionError, FutureTimeout):
                log.warning("visitor session %s...: its host did not confirm the close", session_id[:6])
        session.close_block()
        log.info("visitor session %s... closed: %s", session_id[:6], reason)
        _tell_listeners(self._closed_listeners, session, "closed")  # a page that cannot be told keeps no seat
        return True

    def reap(self) -> list[str]:
        """Close the sessions idle for longer than idle_timeout, those whose pages all closed more than page_grace
        ago, and those whose page never came; their ids."""
        now = time.monotonic()
        reaped = []
        for s in self._open():
            idle = s.idle_s(now)
            if idle > self.idle_timeout:
                why = f"idle for {idle:.0f} s"
            elif s.had_page and idle > self.page_grace:
                why = f"its pages closed {idle:.0f} s ago"
            elif s.unclaimed(now):
                why = "its page never opened"
            else:
                continue
            self.close(s.id, why)
            reaped.append(s.id)
        return reaped

    def load(self) -> dict[str, Any]:
        """Per-session and total loop load, for /api/health."""
        sessions = self._open()
        healths = [s.health for s in sessions]
        per = [
            {
                "scenario": s.snapshot.scenario,
                "alive": h.running,
                "reason": h.reason,
                "busy": h.busy,
                "over_period": s.snapshot.loop.over_period,
                "rate_hz": s.snapshot.loop.rate_hz,
                "step_us_median": s.snapshot.loop.step_us_median,
                "overruns": s.snapshot.loop.overruns,
                "steps": s.snapshot.loop.steps,
            }
            for s, h in zip(sessions, healths, strict=True)
        ]
        return {
            "sessions": len(sessions),
            "max_sessions": self.max_sessions,
            "hosts": len(self._hosts),
            "step_us_per_s": sum(p["rate_hz"] * p["step_us_median"] for p in per),
            "per_session": per,
        }

    # ------------------------------------------------------------------ supervision
    def _supervise(self) -> None:
        reaped_at = time.monotonic()
        while not self._closing.is_set():
            if self._exited.wait(SUPERVISE_PERIOD):
                self._exited.clear()
                self._replace_dead_hosts()
            self._kill_stuck_hosts()
            if time.monotonic() - reaped_at >= REAP_PERIOD:
                reaped_at = time.monotonic()
                self.reap()

    def _kill_stuck_hosts(self) -> None:
        """A host none of whose sessions published for STUCK_AFTER seconds is stopped or wedged: kill it, to be
        replaced like a dead one. (One wedged session among live ones is only reported: its thread cannot be
        stopped, and killing the host would take its neighbours.)"""
        now = time.monotonic()
        for host in self._hosts:
            hosted = [s for s in list(self._sessions.values()) if s.id in host.sessions and s.running and s.ready]
            if host.stuck or not hosted or not host.alive():
                continue
            silent = min(now - s.snapshot.wall for s in hosted)
            # busy within its bound (a long command, every session of the host marked): let be
            if silent > STUCK_AFTER and all(staleness(s.snapshot) is not None for s in hosted):
                host.stuck = f"the session host made no step for {silent:.1f} s (stopped or wedged) and was killed"
                log.error("%s", host.stuck)
                host.kill()

    def _replace_dead_hosts(self) -> None:
        for i, host in enumerate(self._hosts):
            if host.alive() or self._closing.is_set():
                continue
            cause = host.stuck or host.transport.exit_cause()
            log.error("a session host died (%s); reopening its %d sessions", cause, len(host.sessions))
            host.transport.close()
            new = self._hosts[i] = self._new_host()
            for sid in list(host.sessions):
                session = self._sessions.get(sid)
                if session is None:
                    continue
                session.rehost(new, cause)
                try:
                    new.open(sid, session.snapshot.scenario, session.block)
                    session.running = True
                except Exception as exc:
                    log.error("visitor session %s... could not be reopened: %s", sid[:6], exc)

    def kill_all(self) -> None:
        """SIGKILL every host at once, without waiting for anything (the process is ending)."""
        self._closing.set()
        for host in self._hosts:
            host.kill()

    def close_all(self) -> None:
        self._closing.set()
        self._exited.set()
        for host in self._hosts:
            host.transport.close()
        for session in list(self._sessions.values()):
            session.close_block()


def _tell_listeners(listeners: list[Callable[[VisitorSession], None]], session: VisitorSession, what: str) -> None:
    """Call each listener with `session`; one that fails is logged and the others are still called."""
    for listener in listeners:
        try:
            listener(session)
        except Exception:
            log.exception("a listener of %s sessions failed", what)
