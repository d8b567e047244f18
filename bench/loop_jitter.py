"""Period jitter of the session loop under load: headless browsers on the page, the API polled at 50 Hz.

    PYTHONPATH=. python bench/loop_jitter.py --mode process --seconds 20
    PYTHONPATH=. python bench/loop_jitter.py --mode thread --switch-interval 0.0005

Prints p50/p99/max of |period - dt| over every step of the window, the achieved rate, step times and overruns.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from typing import Any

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


def measure(
    scenario: str = "lwr-teleop",
    *,
    mode: str = "process",
    seconds: float = 20.0,
    browsers: int = 2,
    poll_hz: float = 50.0,
    realtime: bool = True,
) -> dict[str, Any]:
    """The loop's period error, step time and overruns over `seconds` with `browsers` pages on it and the API
    polled at `poll_hz`."""
    port = free_port()
    app = App("127.0.0.1", port, scenario, mode=mode, realtime=realtime)
    app.start()
    from playwright.sync_api import sync_playwright

    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=FLAGS)
            for _ in range(browsers):
                browser.new_context(viewport={"width": 960, "height": 640}).new_page().goto(app.url)
            deadline = time.monotonic() + 60
            while len(app.viser.get_clients()) < browsers and time.monotonic() < deadline:
                time.sleep(0.2)
            time.sleep(3.0)  # let the pages build the scene before measuring
            poller = subprocess.Popen(
                [sys.executable, "-c", POLLER, app.url + "api/state", str(poll_hz), str(seconds + 2)],
                stdout=subprocess.PIPE,
                text=True,
            )
            time.sleep(1.0)
            err, step_us, n, overruns, wall = collect(app, seconds)
            polls = int(poller.communicate(timeout=60)[0].strip() or 0)
            viewers = len(app.viser.get_clients())
            browser.close()
        rate = 1.0 / app.session.snapshot.dt
    finally:
        app.stop()
    return {
        "scenario": scenario,
        "mode": mode,
        "seconds": wall,
        "viewers": viewers,
        "api_polls": polls,
        "steps": n,
        "rate_hz": n / wall,
        "target_hz": rate,
        "overruns": overruns,
        "overrun_fraction": overruns / max(n, 1),
        "period_error_us_p50": float(np.percentile(err, 50)),
        "period_error_us_p99": float(np.percentile(err, 99)),
        "period_error_us_max": float(err.max()),
        "step_us_p50": float(np.percentile(step_us, 50)),
        "step_us_p99": float(np.percentile(step_us, 99)),
    }


def run(quick: bool) -> dict[str, Any]:
    """The bench's live figure: lwr-teleop at 1 kHz with 3 headless browsers for 60 s (15 s when quick)."""
    return measure("lwr-teleop", seconds=15.0 if quick else 60.0, browsers=3)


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
    r = measure(
        args.scenario,
        mode=args.mode,
        seconds=args.seconds,
        browsers=args.browsers,
        poll_hz=args.poll_hz,
        realtime=not args.no_realtime,
    )
    print(
        f"scenario={r['scenario']} mode={r['mode']} switchinterval={sys.getswitchinterval()} "
        f"browsers={r['viewers']} api_polls={r['api_polls']}"
    )
    print(
        f"steps={r['steps']} in {r['seconds']:.1f} s -> {r['rate_hz']:.0f} Hz (target {r['target_hz']:.0f} Hz); "
        f"overruns={r['overruns']} ({100 * r['overrun_fraction']:.2f} %)"
    )
    print(
        f"period error us: p50={r['period_error_us_p50']:.0f} p99={r['period_error_us_p99']:.0f} "
        f"max={r['period_error_us_max']:.0f}"
    )
    print(f"step time us:    p50={r['step_us_p50']:.0f} p99={r['step_us_p99']:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
