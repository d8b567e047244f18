"""`tb-demo serve`: the session loop, the viser page and the API on one public port.

Viser listens on a free loopback port only; uvicorn serves `/api/*`, the page and a websocket that forwards to
viser, so one port (the one the user gave) carries everything.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import Literal

import uvicorn
import viser

from app import stream
from app.access import WILDCARD_HOSTS, AccessPolicy, is_loopback
from app.api import create_app
from app.limits import MAX_FRAME
from app.ports import free_port
from app.session import Mode, Session
from app.transport import return_big_blocks
from app.ui import UI
from app.ui.visitor_pages import VisitorPages
from app.visitors import IDLE_TIMEOUT, JOIN_KEY_ENV, PAGE_GRACE, Visitors, check_join_key, join_path
from tb_core.scenario import files as scenarios

SessionsMode = Literal["shared", "per-visitor"]

log = logging.getLogger(__name__)

# The loop runs in its own process by default: see bench/loop_jitter.py and the issue note for the figures.
DEFAULT_MODE: Mode = "process"
SHUTDOWN_GRACE = 0.5  # s that open connections get to finish when the server stops
EXIT_DEADLINE = 1.6  # s after a shutdown signal at which the process ends, whatever is still running


class App:
    """Everything `serve` runs, startable and stoppable in-process (the tests use it on a free port)."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        scenario: str = "lwr-teleop",
        *,
        mode: Mode | None = None,
        test_hooks: bool = False,
        realtime: bool = True,
        policy: AccessPolicy | None = None,
        sessions: SessionsMode = "shared",
        max_sessions: int | None = None,
        idle_timeout: float = IDLE_TIMEOUT,
        page_grace: float = PAGE_GRACE,
        join_key: str | None = None,
    ) -> None:
        if sessions not in ("shared", "per-visitor"):
            raise ValueError(f"sessions must be 'shared' or 'per-visitor', got {sessions!r}")
        return_big_blocks()  # a trace download's memory goes back once it is sent
        self.host, self.port = host, port
        self.policy = policy or AccessPolicy.for_bind(host, port)
        mode = mode or os.environ.get("TB_LOOP_MODE", DEFAULT_MODE)  # type: ignore[assignment]
        # per visitor, no page shows the shared session: it starts paused, leaving the cores to the visitors' loops
        # (POST /api/run runs it)
        self.session = Session(
            scenario, mode=mode, test_hooks=test_hooks, realtime=realtime, paused=sessions == "per-visitor"
        )
        self.visitors: Visitors | None = None
        try:
            if sessions == "per-visitor":
                self.visitors = Visitors(
                    max_sessions=max_sessions,
                    idle_timeout=idle_timeout,
                    page_grace=page_grace,
                    test_hooks=test_hooks,
                    realtime=realtime,
                    join_key=join_key,
                )
            # viser prints a banner with its internal port, which is not the one to open: keep it off the terminal
            with contextlib.redirect_stdout(io.StringIO()):
                self.viser = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
            # one page for every browser on the shared session, or each browser's own on its visitor session
            self.ui: UI | VisitorPages = (
                UI(self.viser, self.session) if self.visitors is None else VisitorPages(self.viser, self.visitors)
            )
            api = create_app(
                self.session,
                self.viser.get_port(),
                lambda: len(self.viser.get_clients()),
                test_hooks=test_hooks,
                policy=self.policy,
                visitors=self.visitors,
                scenario=scenario,
            )
            api.include_router(stream.router)
            # open websockets (browsers) and slow requests get half a second, so that SIGTERM exits within 2 s
            config = uvicorn.Config(
                api,
                host=host,
                port=port,
                log_level="warning",
                ws_per_message_deflate=False,
                ws_max_size=MAX_FRAME,  # refused from the frame's header, before its payload is read
                lifespan="off",
                timeout_graceful_shutdown=SHUTDOWN_GRACE,
            )
            self.uvicorn = _Server(config, on_exit=self._stop_loop_soon)
        except BaseException:
            self.session.close()
            if self.visitors is not None:
                self.visitors.close_all()
            raise
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """The page's URL, with the token in it when one is asked (as Jupyter prints it)."""
        token = "" if self.policy.token is None else f"?token={self.policy.token}"
        return f"{self.base_url}{token}"

    @property
    def join_url(self) -> str | None:
        """Per visitor, the link to give visitors: it seats one without the operator's token."""
        return None if self.visitors is None else f"{self.base_url}{join_path(self.visitors).lstrip('/')}"

    @property
    def base_url(self) -> str:
        host = "127.0.0.1" if self.host in WILDCARD_HOSTS else self.host
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.port}/"

    def start(self) -> None:
        """Serve from a background thread (tests); returns once the port accepts connections."""
        self.ui.start()
        self._thread = threading.Thread(target=self.uvicorn.run, name="uvicorn", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 20.0
        while not self.uvicorn.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"the API server did not start on {self.host}:{self.port}")
            time.sleep(0.02)

    def _announce(self, message: str) -> None:
        while not self.uvicorn.started:
            if self.uvicorn.should_exit:
                return
            time.sleep(0.02)
        print(message, flush=True)

    def run(self, ready_message: str | None = None) -> int:
        """Serve in this (main) thread until Ctrl-C or SIGTERM; then stop everything and return the exit code.
        `ready_message` is printed once the port accepts connections (a URL printed earlier could be refused)."""
        self.ui.start()
        if ready_message is not None:
            threading.Thread(target=self._announce, args=(ready_message,), name="tb-ready", daemon=True).start()
        # uvicorn shuts down gracefully on both signals and then raises the signal again for the previous handler:
        # ours turns it into an exception here, so that the loop process and viser are stopped too
        previous = {sig: signal.signal(sig, _raise_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
        code = 1
        try:
            self.uvicorn.run()
            code = 0 if self.uvicorn.started else 1
        except _ShutdownSignalError:
            code = 0
        except SystemExit as exc:  # uvicorn exits this way when it cannot bind
            code = int(exc.code or 1)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            self.stop()
        return code

    def _stop_loop_soon(self) -> None:
        """On SIGTERM or Ctrl-C: stop the loop while uvicorn lets connections finish, not after; and if a starved
        machine makes the graceful stop late, end the process at EXIT_DEADLINE all the same (Docker's grace is
        10 s, an orchestrator's may be less): SIGKILL the loop and host processes, then exit 0."""
        threading.Thread(target=self.session.close, name="tb-close", daemon=True).start()
        watchdog = threading.Timer(EXIT_DEADLINE, self._exit_now)
        watchdog.daemon = True
        watchdog.start()

    def _exit_now(self) -> None:
        log.warning("graceful stop still running after %.1f s: ending the process", EXIT_DEADLINE)
        self.session.kill()
        if self.visitors is not None:
            self.visitors.kill_all()  # hosts still starting (importing) would outlive us by a second or more
        logging.shutdown()
        os._exit(0)

    def stop(self) -> None:
        self.uvicorn.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.ui.stop()
        self.viser.stop()
        if self.visitors is not None:
            self.visitors.close_all()
        self.session.close()


class _Server(uvicorn.Server):
    """uvicorn's server, telling `on_exit` as soon as a shutdown signal arrives."""

    def __init__(self, config: uvicorn.Config, on_exit: Callable[[], None]) -> None:
        super().__init__(config)
        self._on_exit = on_exit

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        first = not self.should_exit
        super().handle_exit(sig, frame)
        if first:
            self._on_exit()


class _ShutdownSignalError(Exception):
    """A shutdown signal arrived."""


def _raise_stop(signum: int, _frame: object) -> None:
    raise _ShutdownSignalError(signal.Signals(signum).name)


def serve(
    host: str = "127.0.0.1",
    port: int = 8080,
    scenario: str = "lwr-teleop",
    *,
    token: str | None = None,
    no_token: bool = False,
    allowed_hosts: tuple[str, ...] = (),
    allow_origins: tuple[str, ...] = (),
    sessions: SessionsMode | None = None,
    max_sessions: int | None = None,
    idle_timeout: float = IDLE_TIMEOUT,
    page_grace: float = PAGE_GRACE,
    join_key: str | None = None,
) -> int:
    """Run the live server; the exit code of `tb-demo serve`. Sessions are shared on loopback (one person drives,
    a room watches) and per visitor elsewhere, unless told."""
    if scenario not in scenarios.scenario_names():
        print(
            f"tb-demo serve: unknown scenario {scenario!r}; scenarios are {', '.join(scenarios.scenario_names())}",
            file=sys.stderr,
        )
        return 2
    try:
        policy = AccessPolicy.for_bind(
            host, port, token=token, no_token=no_token, allowed_hosts=allowed_hosts, allow_origins=allow_origins
        )
    except ValueError as exc:
        print(f"tb-demo serve: {exc}", file=sys.stderr)
        return 2
    sessions = sessions or ("shared" if is_loopback(host) else "per-visitor")
    if join_key is not None:
        try:
            check_join_key(join_key, f"--join-key (or {JOIN_KEY_ENV})")
        except ValueError as exc:
            print(f"tb-demo serve: {exc}", file=sys.stderr)
            return 2
        if sessions != "per-visitor":
            log.warning("a join key is given but sessions are shared: there is no join link to keep")
    if no_token and not is_loopback(host):
        log.warning("--no-token on %s: anyone who can reach port %d can drive the robot", host, port)
    try:
        app = App(
            host,
            port,
            scenario,
            policy=policy,
            sessions=sessions,
            max_sessions=max_sessions,
            idle_timeout=idle_timeout,
            page_grace=page_grace,
            join_key=join_key,
        )
    except (ValueError, OSError) as exc:
        print(f"tb-demo serve: {exc}", file=sys.stderr)
        return 1
    banner = f"tb-demo: serving {scenario} at {app.url} (API docs at {app.base_url}docs)"
    if app.join_url is not None:  # the link that seats visitors without the operator's token
        banner += f"; visitors join at {app.join_url}"
    return app.run(banner + "; Ctrl-C to stop")
