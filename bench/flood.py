"""Whether one client can stall the server: a stream flood of --rate targets a second from one client while another
polls `GET /api/health`, as issue 26 measured it.

Starts its own `tb-demo serve` on loopback. The poller (this process) reads `/api/health` every --poll seconds for
--seconds idle, then again while a flooder (a child process, so that its sending does not share this process's
interpreter with the poller) streams numbered targets at --rate a second for --seconds, asking 50 states a
second. Reports health's latency p50/p99/max idle and under the flood, the loop's step rate and overrun rate in
both phases, how fast the flooder actually sent and how many states it got (and how many the server dropped).

    .venv/bin/python -m bench.flood [--seconds 8] [--rate 10000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from typing import Any

import websockets.sync.client

from bench.load import Client, loop_counters, percentiles, served


def flood(port: int, seconds: float, rate: float, out: Any) -> None:
    """Stream targets at `rate` a second for `seconds` once connected (said on `out`); then put what was sent and
    received on `out`."""
    sent = states = dropped = 0
    closed: str | None = None
    with websockets.sync.client.connect(f"ws://127.0.0.1:{port}/api/stream", max_queue=None) as ws:
        ws.send(json.dumps({"rate": 50}))
        out.put("connected")
        start = time.monotonic()
        while (now := time.monotonic()) - start < seconds:
            a = 2 * math.pi * sent / 2000
            try:
                ws.send(json.dumps({"seq": sent, "position": [0.4 + 0.1 * math.cos(a), 0.3, 0.4 + 0.1 * math.sin(a)]}))
            except websockets.ConnectionClosed as exc:
                closed = str(exc)
                break
            sent += 1
            if sent % 100 == 0:  # read what came back, without waiting
                while True:
                    try:
                        msg = json.loads(ws.recv(timeout=0))
                    except TimeoutError:
                        break
                    states += msg.get("type") == "state"
                    dropped = msg.get("dropped", dropped)
            ahead = start + sent / rate - now
            if ahead > 1e-3:
                time.sleep(ahead)
        elapsed = time.monotonic() - start
    out.put({"sent": sent, "sent_per_s": sent / elapsed, "states": states, "dropped": dropped, "closed": closed})


def poll_health(port: int, seconds: float, period: float) -> dict[str, Any]:
    """Health latencies (and how many were not 200) over `seconds`, one request every `period`."""
    client, latencies, not_ok = Client(port), [], 0
    end = time.perf_counter() + seconds
    while (t0 := time.perf_counter()) < end:
        status, _ = client.request("GET", "/api/health")
        latencies.append(time.perf_counter() - t0)
        not_ok += status != 200
        time.sleep(max(0.0, t0 + period - time.perf_counter()))
    return percentiles(latencies) | {"requests": len(latencies), "not_200": not_ok}


def phase(port: int, seconds: float, period: float) -> dict[str, Any]:
    """Health polled for `seconds`, with the loop's step rate and overrun rate over the same time."""
    steps0, over0 = loop_counters(port)
    t0 = time.perf_counter()
    health = poll_health(port, seconds, period)
    steps1, over1 = loop_counters(port)
    elapsed = time.perf_counter() - t0
    return {
        "health": health,
        "steps_per_s": (steps1 - steps0) / elapsed,
        "overrun_pct": 100.0 * (over1 - over0) / max(1, steps1 - steps0),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=8.0, help="length of each phase")
    parser.add_argument("--rate", type=float, default=10000.0, help="targets per second from the flooder")
    parser.add_argument("--poll", type=float, default=0.02, help="seconds between two health requests")
    parser.add_argument("--scenario", default="lwr-teleop")
    parser.add_argument("--json", help="write the figures here too")
    args = parser.parse_args(argv)
    results: dict[str, Any] = {"scenario": args.scenario, "rate": args.rate, "seconds": args.seconds}
    with served(args.scenario) as (_, port):
        results["idle"] = phase(port, args.seconds, args.poll)
        ctx = mp.get_context("spawn")
        out = ctx.Queue()
        flooder = ctx.Process(target=flood, args=(port, args.seconds, args.rate, out))
        flooder.start()
        assert out.get(timeout=60) == "connected"
        results["flood"] = phase(port, args.seconds, args.poll)
        results["flood"]["flooder"] = out.get(timeout=60)
        flooder.join()
    for name in ("idle", "flood"):
        r = results[name]
        h = r["health"]
        print(
            f"{name:5s}  health p50 {h['p50_ms']:.2f} ms  p99 {h['p99_ms']:.2f} ms  max {h['max_ms']:.2f} ms  "
            f"({h['requests']} requests, {h['not_200']} not 200)  loop {r['steps_per_s']:.0f} steps/s  "
            f"overruns {r['overrun_pct']:.2f} %"
        )
    print(
        "flooder "
        + "  ".join(
            f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in results["flood"]["flooder"].items()
        )
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
