"""Period jitter of the session loop under load: two headless browsers on the page, the API polled at 50 Hz.

    PYTHONPATH=. python bench/loop_jitter.py --mode process --seconds 20
    PYTHONPATH=. python bench/loop_jitter.py --mode thread --switch-interval 0.0005

Prints p50/p99/max of |period - dt| over every step of the window, the achieved rate, step times and overruns.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import numpy as np

from app.server import App, free_port
from app.session import STATS_WINDOW

POLLER = """
import sys, time, httpx
url, hz, seconds = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
n, t_end, nxt = 0, time.monotonic() + seconds, time.monotonic()
with httpx.Client() as c:
    while time.monotonic() < t_end:
        c.get(url).raise_for_status()
        n += 1
        nxt += 1.0 / hz
        time.sleep(max(0.0, nxt - time.monotonic()))
print(n)
"""
FLAGS = ["--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]  # fmt: skip


def collect(app: App, seconds: float) -> tuple[np.ndarray, np.ndarray, int, int, float]:
    """Every step's period error and step time over `seconds` (read the loop's rolling windows each 0.5 s)."""
    errors, steps_us = [], []
    first, overruns0, _, _ = app.session.call("timings")
    seen = first
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        time.sleep(0.5)
        steps, overruns, err, step_us = app.session.call("timings")
        new = range(max(seen, steps - STATS_WINDOW + 1), steps)
        if steps - seen > STATS_WINDOW:
            print(f"warning: lost {steps - seen - STATS_WINDOW} samples", file=sys.stderr)
        idx = np.array([(i - 1) % STATS_WINDOW for i in new], dtype=int)
        errors.append(err[idx])
        steps_us.append(step_us[np.array([i % STATS_WINDOW for i in new], dtype=int)])
        seen = steps
    wall = time.monotonic() - t0
    return np.concatenate(errors), np.concatenate(steps_us), seen - first, overruns - overruns0, wall


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="lwr-teleop")
    parser.add_argument("--mode", choices=("thread", "process"), default="process")
    parser.add_argument("--switch-interval", type=float, help="sys.setswitchinterval in s (thread mode)")
    parser.add_argument("--no-realtime", action="store_true", help="do not raise the loop process's priority")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--browsers", type=int, default=2)
    parser.add_argument("--poll-hz", type=float, default=50.0)
    args = parser.parse_args()
    if args.switch_interval:
        sys.setswitchinterval(args.switch_interval)
    port = free_port()
    app = App("127.0.0.1", port, args.scenario, mode=args.mode, realtime=not args.no_realtime)
    app.start()
    url = app.url
    from playwright.sync_api import sync_playwright

    poller = None
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=FLAGS)
        pages = []
        for _ in range(args.browsers):
            page = browser.new_context(viewport={"width": 960, "height": 640}).new_page()
            page.goto(url)
            pages.append(page)
        deadline = time.monotonic() + 60
        while len(app.viser.get_clients()) < args.browsers and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(3.0)  # let the pages build the scene before measuring
        poller = subprocess.Popen([sys.executable, "-c", POLLER, url + "api/state", str(args.poll_hz),
                                   str(args.seconds + 2)], stdout=subprocess.PIPE, text=True)  # fmt: skip
        time.sleep(1.0)
        err, step_us, n, overruns, wall = collect(app, args.seconds)
        polls = poller.communicate(timeout=60)[0].strip()
        clients = len(app.viser.get_clients())
        browser.close()
    app.stop()
    print(f"scenario={args.scenario} mode={args.mode} switchinterval={sys.getswitchinterval()} "
          f"realtime={not args.no_realtime and args.mode == 'process'} browsers={clients} api_polls={polls}")
    print(f"steps={n} in {wall:.1f} s -> {n / wall:.0f} Hz (target {1.0 / app.session.snapshot.dt:.0f} Hz); "
          f"overruns={overruns} ({100 * overruns / max(n, 1):.1f} %)")
    print(f"period error us: p50={np.percentile(err, 50):.0f} p99={np.percentile(err, 99):.0f} "
          f"max={err.max():.0f} (samples {len(err)})")
    print(f"step time us:    p50={np.percentile(step_us, 50):.0f} p99={np.percentile(step_us, 99):.0f} "
          f"max={step_us.max():.0f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
