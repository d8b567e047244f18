"""How far the page falls behind, what it receives and what it costs the server: `tb-demo serve` with 0, 1 and 3
headless pages.

    python -m bench.page_lag [--seconds 10] [--scenario lwr-teleop] [--json PATH]

Prints, for 1 and 3 open pages:
  - the age of the robot pose each page shows while the target moves on a circle (PUT /api/target at 20 Hz): the
    EE frame's position in the page's three.js scene, matched to the server's EE position history (GET
    /api/state at 50 Hz, interpolated between samples): the wall time since the server's EE was there, in ms;
  - the age of the state in the page's status line: the server's simulated time (GET /api/state, read just before
    and just after) minus the time the status line shows, in ms (at speed 1 a simulated second is a wall second);
    the status line redraws at 10 Hz (app/ui/page.py), so about 50 ms of it is the redraw period;
  - the bytes a page receives per second on its websocket (Chromium's frames, as playwright reports them), with
    the arm at rest and while it follows the moving target;
  - the time for a new page to connect (from `goto` to its status line showing a time), the last one with 3 open;
  - the server's CPU: CPU seconds per wall second of the server process (viser, the UI thread, the API) and of its
    children (the control loop), with 0, 1 and 3 pages, and the cost per page.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import IO, Any

import httpx
import numpy as np

from app.server import free_port

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
STATUS_T = re.compile(r"· t = ([0-9.]+) s ·")
# the EE frame as the page's three.js scene holds it (viser's client exposes its scene's nodes by name)
EE_SHOWN = (
    "() => { const n = window.__viserMutable?.nodeRefFromName?.['/ee']; return n ? n.position.toArray() : null; }"
)
CIRCLE_CENTER = np.array([0.4, 0.3, 0.4])  # the moving target (bench/load.py's circle), m
CIRCLE_RADIUS = 0.1  # m
CIRCLE_PERIOD = 4.0  # s: the EE moves at about 0.15 m/s
TARGET_HZ = 20.0
REST_SPEED = 1e-3  # rad/s: below it on every joint the arm is at rest
HISTORY_HZ = 50.0
MATCH_WINDOW = 2.0  # s of the server's EE history searched for a shown pose (less than a turn of the circle)
MATCH_TOLERANCE = 0.003  # m: a shown pose further than this from the history's path is not matched
log = logging.getLogger("bench.page_lag")

CONNECT_TIMEOUT = 180.0  # s
TICKS = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> tuple[float, float]:
    """(the process's own, its children's) user + system CPU seconds so far, from /proc."""
    own = _stat_cpu(pid)
    children = 0.0
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:  # the process ended while we looked
                continue
            if int(fields[1]) == pid:
                children += _stat_cpu(int(entry.name))
    return own, children


def _stat_cpu(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / TICKS  # utime, stime (fields 14 and 15 of stat)


def cpu_rate(pid: int, seconds: float) -> tuple[float, float]:
    """CPU seconds per wall second of the server process and of its children over `seconds`."""
    own0, kids0 = cpu_seconds(pid)
    t0 = time.monotonic()
    time.sleep(seconds)
    own1, kids1 = cpu_seconds(pid)
    wall = time.monotonic() - t0
    return (own1 - own0) / wall, (kids1 - kids0) / wall


def server_t(client: httpx.Client, url: str) -> float:
    return float(client.get(url + "api/state").json()["t"])


def page_t(page: Any) -> float | None:
    """The simulated time the page's status line shows, None before it shows one."""
    match = STATUS_T.search(str(page.evaluate("() => document.body.innerText")))
    return float(match.group(1)) if match else None


class Received:
    """The bytes a page has received on its websockets so far (playwright's frame events, on its own thread)."""

    def __init__(self, page: Any) -> None:
        self.bytes = 0
        page.on("websocket", lambda ws: ws.on("framereceived", self._frame))

    def _frame(self, payload: bytes | str) -> None:
        self.bytes += len(payload)


def open_page(browser: Any, url: str) -> tuple[Any, float]:
    """A new page on `url` (its `Received` counter as `page.received`) and the seconds until its status line shows
    a time."""
    page = browser.new_context(viewport={"width": 960, "height": 640}).new_page()
    page.received = Received(page)
    t0 = time.monotonic()
    page.goto(url)
    # in the page, polled by the browser: a starved renderer can hold one evaluate() from here for minutes
    page.wait_for_function(
        f"() => new RegExp({STATUS_T.pattern!r}).test(document.body.innerText)",
        polling=100,  # ms; the default polls on animation frames, which a starved page may not draw for minutes
        timeout=1000 * CONNECT_TIMEOUT,
    )
    return page, time.monotonic() - t0


def ages(client: httpx.Client, url: str, pages: list[Any], seconds: float) -> list[float]:
    """Ages (ms) of the state the pages show, sampled in turn for `seconds`."""
    samples: list[float] = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for page in pages:
            before = server_t(client, url)
            shown = page_t(page)
            after = server_t(client, url)
            if shown is not None:
                samples.append(1000.0 * (0.5 * (before + after) - shown))
        time.sleep(0.2)
    return samples


class EEHistory:
    """The server's EE position over wall time, polled from GET /api/state in a thread of its own."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.samples: list[tuple[float, np.ndarray]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)

    def __enter__(self) -> EEHistory:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)

    def _poll(self) -> None:
        with httpx.Client(timeout=10.0) as client:
            while not self._stop.is_set():
                t0 = time.monotonic()
                ee = np.asarray(client.get(self.url + "api/state").json()["ee_position"], dtype=float)
                t1 = time.monotonic()
                self.samples.append((0.5 * (t0 + t1), ee))
                self._stop.wait(max(0.0, 1.0 / HISTORY_HZ - (time.monotonic() - t0)))

    def when(self, shown: np.ndarray, now: float) -> float | None:
        """The wall time at which the server's EE was at `shown`: the nearest point of the polled path of the last
        MATCH_WINDOW s (less than a turn of the circle), interpolated between samples; None when that path does not
        pass within MATCH_TOLERANCE of it."""
        recent = [(t, p) for t, p in self.samples[-int(4 * MATCH_WINDOW * HISTORY_HZ) :] if t > now - MATCH_WINDOW]
        best: tuple[float, float] | None = None  # (distance, time)
        for (ta, pa), (tb, pb) in itertools.pairwise(recent):
            seg = pb - pa
            w = float(np.clip(np.dot(shown - pa, seg) / max(float(np.dot(seg, seg)), 1e-18), 0.0, 1.0))
            d = float(np.linalg.norm(pa + w * seg - shown))
            if d <= MATCH_TOLERANCE and (best is None or d < best[0]):
                best = (d, ta + w * (tb - ta))
        return None if best is None else best[1]


def drive_target(url: str, stop: threading.Event) -> None:
    """PUT /api/target along the circle at TARGET_HZ until `stop`."""
    with httpx.Client(timeout=10.0) as client:
        t0 = time.monotonic()
        while not stop.is_set():
            phase = 2 * math.pi * (time.monotonic() - t0) / CIRCLE_PERIOD
            offset = CIRCLE_RADIUS * np.array([math.cos(phase), 0.0, math.sin(phase)])
            client.put(url + "api/target", json={"position": (CIRCLE_CENTER + offset).tolist()})
            stop.wait(1.0 / TARGET_HZ)


def pose_ages(history: EEHistory, pages: list[Any], seconds: float) -> list[float]:
    """Ages (ms) of the robot pose the pages show, sampled in turn for `seconds`."""
    samples: list[float] = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for page in pages:
            t0 = time.monotonic()
            shown = page.evaluate(EE_SHOWN)
            now = 0.5 * (t0 + time.monotonic())
            when = None if shown is None else history.when(np.asarray(shown, dtype=float), now)
            if when is not None:
                samples.append(1000.0 * (now - when))
        time.sleep(0.05)
    return samples


def received_rates(pages: list[Any], seconds: float) -> list[float]:
    """Bytes per second each page received over the next `seconds` (kB/s)."""
    # playwright's sync API hands events over only inside its calls: wait in one, and flush before counting
    pages[0].wait_for_timeout(1)
    before = [p.received.bytes for p in pages]
    t0 = time.monotonic()
    pages[0].wait_for_timeout(1000.0 * seconds)
    wall = time.monotonic() - t0
    return [(p.received.bytes - b) / wall / 1000.0 for p, b in zip(pages, before, strict=True)]


class WireClient:
    """A page's websocket without a browser: reads everything the server sends as fast as it comes (a page that
    keeps up), counting the bytes and noting when each position of the EE frame (`/ee`) arrived. It takes viser's
    frames apart (two lengths, a zstd-compressed MessagePack document, then raw buffers) only to find those."""

    def __init__(self, url: str) -> None:
        import websockets.sync.client
        import zstandard

        self.bytes = 0
        self.ee: list[tuple[float, np.ndarray]] = []  # (arrival, position)
        self._unzstd = zstandard.ZstdDecompressor()
        self._ws = websockets.sync.client.connect(
            url.replace("http://", "ws://"), subprotocols=[f"viser-v{viser_version()}"], max_size=None
        )
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        import msgspec
        import websockets

        try:
            for frame in self._ws:
                now = time.monotonic()
                assert isinstance(frame, bytes)
                self.bytes += len(frame)
                size, packed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
                document = msgspec.msgpack.decode(
                    self._unzstd.decompress(frame[16 : 16 + packed], max_output_size=size)
                )
                for m in document["messages"]:
                    if m.get("type") == "SetPositionMessage" and m.get("name") == "/ee":
                        self.ee.append((now, np.asarray(m["position"], dtype=float)))
        except websockets.ConnectionClosed:
            pass

    def close(self) -> None:
        self._ws.close()
        self._thread.join(timeout=5.0)


def viser_version() -> str:
    import viser

    return viser.__version__


def wire_pose_ages(history: EEHistory, client: WireClient, since: float) -> list[float]:
    """Ages (ms) of the EE positions the wire client received after `since`: arrival minus the time the server's
    EE was there."""
    samples = []
    for arrival, position in [(t, p) for t, p in client.ee if t > since]:
        when = history.when(position, arrival)
        if when is not None:
            samples.append(1000.0 * (arrival - when))
    return samples


def measure_wire(
    scenario: str = "lwr-teleop", seconds: float = 10.0, app_dir: Path | None = None, counts: tuple[int, ...] = (1, 3)
) -> dict[str, Any]:
    """What the server sends a page that keeps up (websocket clients without a browser), with 1 and 3 open: bytes
    per second at rest and while the target moves, and the age of the EE pose on arrival."""
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    app_dir = Path.cwd() if app_dir is None else app_dir
    result: dict[str, Any] = {"scenario": scenario, "seconds": seconds, "app_dir": str(app_dir), "counts": counts}
    for key in ("rest_kB_s", "moving_kB_s", "arrival_age_ms"):
        result[key] = {}
    with tempfile.TemporaryFile() as output:
        process = serve(scenario, port, app_dir, output)
        clients: list[WireClient] = []
        try:
            wait_healthy(url, process, output)
            time.sleep(3.0)
            for count in counts:
                while len(clients) < count:
                    clients.append(WireClient(url))
                time.sleep(3.0)  # the scene's backlog
                wait_at_rest(url)
                before = [c.bytes for c in clients]
                time.sleep(seconds)
                result["rest_kB_s"][count] = [
                    (c.bytes - b) / seconds / 1000.0 for c, b in zip(clients, before, strict=True)
                ]
                stop = threading.Event()
                driver = threading.Thread(target=drive_target, args=(url, stop), daemon=True)
                with EEHistory(url) as history:
                    driver.start()
                    time.sleep(2.0)
                    since = time.monotonic()
                    before = [c.bytes for c in clients]
                    time.sleep(seconds)
                    result["moving_kB_s"][count] = [
                        (c.bytes - b) / seconds / 1000.0 for c, b in zip(clients, before, strict=True)
                    ]
                    stop.set()
                    driver.join(timeout=10.0)
                    result["arrival_age_ms"][count] = [a for c in clients for a in wire_pose_ages(history, c, since)]
                log.info(
                    "%d wire client(s): at rest %s kB/s, target moving %s kB/s, EE pose on arrival %s",
                    count,
                    _rounded(result["rest_kB_s"][count]),
                    _rounded(result["moving_kB_s"][count]),
                    summary(result["arrival_age_ms"][count]),
                )
                httpx.put(url + "api/target", json={"position": CIRCLE_CENTER.tolist()}, timeout=10.0)
                time.sleep(3.0)
        finally:
            for c in clients:
                c.close()
            process.terminate()
            process.wait(timeout=30)
    return result


def serve(scenario: str, port: int, app_dir: Path, output: IO[bytes]) -> subprocess.Popen[bytes]:
    """`tb-demo serve` of the worktree `app_dir` (`python -m app.cli` there: its own app and tb_core), its output
    to `output`."""
    return subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--scenario", scenario],
        cwd=app_dir,
        env={**os.environ, "PYTHONPATH": str(app_dir)},
        stdout=output,
        stderr=output,
    )


def wait_at_rest(url: str, timeout: float = 60.0) -> None:
    """Until the arm is still (every joint below REST_SPEED): after a start or a target move it settles first, and
    what a page is sent meanwhile is not what it is sent at rest."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        qdot = httpx.get(url + "api/state", timeout=5.0).json()["qdot"]
        if max(abs(v) for v in qdot) < REST_SPEED:
            return
        time.sleep(0.5)
    log.warning("the arm did not come to rest within %.0f s: the rest figures include its motion", timeout)


def wait_healthy(url: str, process: subprocess.Popen[bytes], output: IO[bytes]) -> None:
    deadline = time.monotonic() + CONNECT_TIMEOUT
    while time.monotonic() < deadline:
        if process.poll() is not None:
            output.seek(0)
            tail = output.read()[-2000:]
            raise RuntimeError(
                f"tb-demo serve exited with status {process.returncode}: {tail.decode(errors='replace')}"
            )
        try:
            if httpx.get(url + "api/health", timeout=2.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    raise TimeoutError(f"tb-demo serve was not healthy within {CONNECT_TIMEOUT:.0f} s")


def measure(
    scenario: str = "lwr-teleop", seconds: float = 10.0, app_dir: Path | None = None, counts: tuple[int, ...] = (1, 3)
) -> dict[str, Any]:
    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    from playwright.sync_api import sync_playwright

    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    app_dir = Path.cwd() if app_dir is None else app_dir
    output = tempfile.TemporaryFile()  # noqa: SIM115 -- the server's output, shown when it exits early; closed below
    process = serve(scenario, port, app_dir, output)
    result: dict[str, Any] = {"scenario": scenario, "seconds": seconds, "app_dir": str(app_dir), "counts": counts}
    try:
        wait_healthy(url, process, output)
        time.sleep(3.0)  # the loop settles
        result["cpu"] = {0: cpu_rate(process.pid, seconds)}
        for key in ("connect_s", "age_ms", "pose_age_ms", "rest_kB_s", "moving_kB_s"):
            result[key] = {}
        with sync_playwright() as pw, httpx.Client(timeout=10.0) as client:
            browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=FLAGS)
            pages: list[Any] = []
            for count in counts:
                while len(pages) < count:
                    page, took = open_page(browser, url)
                    pages.append(page)
                    result["connect_s"][len(pages)] = took
                    log.info("page %d showed its first state after %.1f s", len(pages), took)
                time.sleep(3.0)  # the pages build their scenes
                result["cpu"][count] = cpu_rate(process.pid, seconds)
                result["rest_kB_s"][count] = received_rates(pages, seconds)
                log.info("%d page(s): received at rest %s kB/s", count, _rounded(result["rest_kB_s"][count]))
                result["age_ms"][count] = ages(client, url, pages, seconds)
                log.info("%d page(s): status line age %s", count, summary(result["age_ms"][count]))
                stop = threading.Event()
                driver = threading.Thread(target=drive_target, args=(url, stop), daemon=True)
                with EEHistory(url) as history:
                    driver.start()
                    time.sleep(2.0)  # the arm picks the circle up
                    result["moving_kB_s"][count] = received_rates(pages, seconds)
                    log.info(
                        "%d page(s): received, target moving %s kB/s", count, _rounded(result["moving_kB_s"][count])
                    )
                    result["pose_age_ms"][count] = pose_ages(history, pages, seconds)
                    log.info("%d page(s): robot pose age %s", count, summary(result["pose_age_ms"][count]))
                    stop.set()
                    driver.join(timeout=10.0)
                client.put(url + "api/target", json={"position": CIRCLE_CENTER.tolist()})
                time.sleep(3.0)  # back at rest
            try:
                _, result[f"connect_with_{len(pages)}_open_s"] = open_page(browser, url)
            except PlaywrightTimeout:
                log.warning("a further page showed no state within %.0f s", CONNECT_TIMEOUT)
                result[f"connect_with_{len(pages)}_open_s"] = math.inf
            browser.close()
    finally:
        process.terminate()
        process.wait(timeout=30)
        output.close()
    return result


def figures(r: dict[str, Any]) -> dict[str, Any]:
    """The bench JSON's `page_lag` keys (medians; per page for the bytes): what `python -m bench` records."""

    def median(xs: list[float]) -> float | None:
        return statistics.median(xs) if xs else None

    out: dict[str, Any] = {"scenario": r["scenario"], "seconds": r["seconds"]}
    for count in r["counts"]:
        out[f"pose_age_ms_p50_{count}"] = median(r["pose_age_ms"][count])
        out[f"status_age_ms_p50_{count}"] = median(r["age_ms"][count])
        out[f"rest_kB_s_{count}"] = median(r["rest_kB_s"][count])
        out[f"moving_kB_s_{count}"] = median(r["moving_kB_s"][count])
    opened = max(r["counts"])
    out[f"connect_with_{opened}_open_s"] = r[f"connect_with_{opened}_open_s"]
    return out


def run(quick: bool = False) -> dict[str, Any]:
    """`python -m bench`'s entry: the figures of one measurement (5 s windows when quick)."""
    return figures(measure(seconds=5.0 if quick else 10.0))


def _rounded(xs: list[float]) -> list[float]:
    return [round(x, 1) for x in xs]


def summary(samples: list[float]) -> str:
    if not samples:
        return "no samples"
    ordered = sorted(samples)
    p95 = ordered[min(len(ordered) - 1, int(0.95 * len(ordered)))]
    return (
        f"median {statistics.median(samples):.0f} ms, p95 {p95:.0f} ms, max {max(samples):.0f} ms "
        f"({len(samples)} samples)"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="lwr-teleop")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each CPU and age window")
    parser.add_argument("--json", type=Path, metavar="PATH", help="write the raw samples and the figures as JSON")
    parser.add_argument("--pages", type=int, nargs="+", default=[1, 3], help="numbers of open pages measured")
    parser.add_argument(
        "--app-dir", type=Path, default=None, help="the worktree whose server is measured (default: the cwd)"
    )
    parser.add_argument(
        "--wire", action="store_true", help="websocket clients without a browser instead of pages: what is sent"
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)
    logging.getLogger("httpx").setLevel(logging.WARNING)  # a line per request otherwise
    if args.wire:
        w = measure_wire(args.scenario, args.seconds, args.app_dir, tuple(args.pages))
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(w, indent=2) + "\n")
        return 0
    r = measure(args.scenario, args.seconds, args.app_dir, tuple(args.pages))
    print(f"tb-demo serve --scenario {r['scenario']} from {r['app_dir']}, windows of {r['seconds']:g} s")
    for count in r["counts"]:
        print(f"age of the robot pose shown, {count} page(s), target moving: {summary(r['pose_age_ms'][count])}")
        print(f"age of the status line, {count} page(s): {summary(r['age_ms'][count])}")
        rest = ", ".join(f"{x:.1f}" for x in r["rest_kB_s"][count])
        moving = ", ".join(f"{x:.1f}" for x in r["moving_kB_s"][count])
        print(f"received per page, {count} page(s): at rest {rest} kB/s; target moving {moving} kB/s")
    connects = ", ".join(f"page {n}: {s:.1f} s" for n, s in r["connect_s"].items())
    opened = max(r["counts"])
    print(f"connect: {connects}; a new page with {opened} open: {r[f'connect_with_{opened}_open_s']:.1f} s")
    own0 = r["cpu"][0][0]
    for count in (0, *r["counts"]):
        own, kids = r["cpu"][count]
        per_page = "" if count == 0 else f" -> {(own - own0) / count:.3f} CPU s/s per page (server process)"
        print(f"server CPU with {count} page(s): server process {own:.3f} s/s, control loop {kids:.3f} s/s{per_page}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"raw": r, "figures": figures(r)}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
