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
import socket
import sys
import threading
import time

import uvicorn
import viser

from app.api import create_app
from app.session import Mode, Session
from app.ui import UI
from tb_core import scenarios

log = logging.getLogger(__name__)

# The loop runs in its own process by default: see bench/loop_jitter.py and the issue note for the figures.
DEFAULT_MODE: Mode = "process"


def free_port(host: str = "127.0.0.1") -> int:
    """A port that was free a moment ago (for viser's internal port and for tests)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class App:
    """Everything `serve` runs, startable and stoppable in-process (the tests use it on a free port)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, scenario: str = "lwr-teleop", *,
                 mode: Mode | None = None, test_hooks: bool = False, realtime: bool = True) -> None:  # fmt: skip
        self.host, self.port = host, port
        mode = mode or os.environ.get("TB_LOOP_MODE", DEFAULT_MODE)  # type: ignore[assignment]
        self.session = Session(scenario, mode=mode, test_hooks=test_hooks, realtime=realtime)
        try:
            # viser prints a banner with its internal port, which is not the one to open: keep it off the terminal
            with contextlib.redirect_stdout(io.StringIO()):
                self.viser = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
            self.ui = UI(self.viser, self.session)
            api = create_app(self.session, self.viser.get_port(), lambda: len(self.viser.get_clients()),
                             test_hooks=test_hooks)  # fmt: skip
            config = uvicorn.Config(api, host=host, port=port, log_level="warning", ws_per_message_deflate=False,
                                    lifespan="off")  # fmt: skip
            self.uvicorn = uvicorn.Server(config)
        except BaseException:
            self.session.close()
            raise
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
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

    def run(self) -> int:
        """Serve in this (main) thread until Ctrl-C or SIGTERM; then stop everything and return the exit code."""
        self.ui.start()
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

    def stop(self) -> None:
        self.uvicorn.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.ui.stop()
        self.viser.stop()
        self.session.close()


class _ShutdownSignalError(Exception):
    """A shutdown signal arrived."""


def _raise_stop(signum: int, _frame: object) -> None:
    raise _ShutdownSignalError(signal.Signals(signum).name)


def serve(host: str = "127.0.0.1", port: int = 8080, scenario: str = "lwr-teleop") -> int:
    """Run the live server; the exit code of `tb-demo serve`."""
    if scenario not in scenarios.scenario_names():
        print(f"tb-demo serve: unknown scenario {scenario!r}; scenarios are {', '.join(scenarios.scenario_names())}",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        app = App(host, port, scenario)
    except (ValueError, OSError) as exc:
        print(f"tb-demo serve: {exc}", file=sys.stderr)
        return 1
    print(f"tb-demo: serving {scenario} at {app.url} (API docs at {app.url}docs); Ctrl-C to stop", flush=True)
    return app.run()
