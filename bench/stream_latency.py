"""How stale the target the loop uses is, with a device streaming 1000 targets a second over /api/stream.

Starts its own `tb-demo serve` on loopback, measures the loop's overrun rate idle, then streams numbered targets
for --seconds while asking 200 states a second. For each state (a snapshot the loop took at monotonic time `at`,
stepping towards target `seq`), the lag is how much older that target is than the newest one sent before `at`
(sender and loop share this machine's monotonic clock). Reports the lag's median and p99 and both overrun rates.

    .venv/bin/python -m bench.stream_latency [--seconds 30] [--rate 1000] [--json out.json]
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import sys
import threading
import time
from typing import Any

import numpy as np
import websockets.sync.client

from bench.load import loop_counters, served


def stream(port: int, seconds: float, rate: float) -> dict[str, Any]:
    sent: list[float] = []  # send time of target seq = index
    states: list[dict[str, Any]] = []
    with websockets.sync.client.connect(f"ws://127.0.0.1:{port}/api/stream") as ws:
        ws.send(json.dumps({"rate": 200}))
        done = threading.Event()

        def receive() -> None:
            while not done.is_set():
                try:
                    states.append(json.loads(ws.recv(timeout=0.2)))
                except TimeoutError:
                    continue
                except websockets.ConnectionClosed:
                    return

        reader = threading.Thread(target=receive)
        reader.start()
        start = time.monotonic()
        seq = 0
        while (now := time.monotonic()) - start < seconds:
            a = 2 * math.pi * seq / 2000
            sent.append(time.monotonic())
            ws.send(
                json.dumps(
                    {
                        "seq": seq,
                        "position": [0.4 + 0.1 * math.cos(a), 0.3, 0.4 + 0.1 * math.sin(a)],
                        "direction": [1.0, 0.0, 0.0],
                    }
                )
            )
            seq += 1
            time.sleep(max(0.0, start + seq / rate - now - 1e-4))
        time.sleep(0.2)
        done.set()
        reader.join()
    lags = []
    for msg in states:
        if msg.get("type") != "state" or msg.get("seq") is None:
            continue
        newest = bisect.bisect_right(sent, msg["at"]) - 1  # the newest target sent before the snapshot
        if newest >= 0 and msg["seq"] <= newest:
            lags.append((sent[newest] - sent[msg["seq"]]) * 1e3)
    lag = np.asarray(lags)
    return {
        "targets_sent": len(sent),
        "sent_per_s": len(sent) / seconds,
        "states": len(lags),
        "lag_ms_median": float(np.median(lag)),
        "lag_ms_p99": float(np.percentile(lag, 99)),
        "lag_ms_max": float(lag.max()),
    }


def overruns_during(port: int, run: Any) -> tuple[float, Any]:
    steps0, over0 = loop_counters(port)
    result = run()
    steps1, over1 = loop_counters(port)
    return 100.0 * (over1 - over0) / max(1, steps1 - steps0), result


def measure(scenario: str, seconds: float, rate: float, root: str = ".") -> dict[str, Any]:
    """The target's lag while streaming at `rate`, and the loop's overrun rate idle and while streaming."""
    with served(scenario, root) as (_, port):
        idle, _ = overruns_during(port, lambda: time.sleep(min(seconds, 10.0)))
        streaming, figures = overruns_during(port, lambda: stream(port, seconds, rate))
    return figures | {"overrun_pct_idle": idle, "overrun_pct_streaming": streaming, "scenario": scenario}


def run(quick: bool) -> dict[str, Any]:
    """The bench's `stream` figures: 1000 targets a second over /api/stream for 5 s when quick, 20 else."""
    return measure("lwr-teleop", 5.0 if quick else 20.0, 1000.0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--rate", type=float, default=1000.0, help="targets per second")
    parser.add_argument("--scenario", default="lwr-teleop")
    parser.add_argument("--root", default=".", help="the checkout whose server to run (default: this one)")
    parser.add_argument("--json", help="write the figures here too")
    args = parser.parse_args(argv)
    figures = measure(args.scenario, args.seconds, args.rate, args.root)
    print("  ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in figures.items()))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
