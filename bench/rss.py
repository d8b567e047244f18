"""Whether memory grows under abuse and stays: the resident memory (RSS) of `tb-demo serve` and of its loop
processes before, after a stream flood, after a burst of costly and refused requests (a fuzzer's kind), and after a
minute idle.

Starts its own `tb-demo serve` on loopback (shared session, lwr-teleop) from the checkout at --root. The
flood is bench/flood.py's (one client streaming --rate targets a second for --seconds); the burst, --rounds times:
a params body of 2 000 unknown keys (422), a 2 MiB body (413), the whole stack put back, an obstacle added and
removed, 1 000 steps, the hierarchy, the trace CSV, a scenario switch there and back. RSS is read from
/proc/PID/status (VmRSS) of the server and, summed, of its descendants (the loop and its spare).

    .venv/bin/python -m bench.rss [--seconds 8] [--rate 10000] [--rounds 20] [--idle 60] [--root DIR] [--json F]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path
from typing import Any

from bench.flood import flood
from bench.load import Client, process_tree, served


def rss_mb(pid: int) -> float:
    """VmRSS of process `pid` in MB (0 once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def memory(pid: int) -> dict[str, float]:
    """The server's RSS and its loop processes' (summed), in MB."""
    return {"server_mb": rss_mb(pid), "loops_mb": sum(rss_mb(p) for p in process_tree(pid)[1:])}


def burst(port: int, rounds: int) -> dict[str, int]:
    """The costly and the refused requests, `rounds` times: the count of each status."""
    client = Client(port)
    statuses: dict[str, int] = {}

    def ask(method: str, path: str, body: Any = None) -> bytes:
        status, data = client.request(method, path, body)
        statuses[str(status)] = statuses.get(str(status), 0) + 1
        return data

    for i in range(rounds):
        ask("PUT", "/api/params", {f"unknown_{k}": k for k in range(2000)})
        ask("PUT", "/api/params", {"x": "y" * (2 << 20)})
        stack = json.loads(ask("GET", "/api/tasks"))
        ask("PUT", "/api/tasks", stack)
        created = json.loads(ask("POST", "/api/obstacles", {"position": [0.5, 0.2, 0.4 + 0.001 * i], "radius": 0.05}))
        if "id" in created:
            ask("DELETE", f"/api/obstacles/{created['id']}")
        ask("POST", "/api/step", {"n": 1000})
        ask("POST", "/api/resume")
        ask("GET", "/api/hierarchy")
        ask("GET", "/api/trace.csv")
        ask("POST", "/api/scenario", {"name": "usm-teleop"})
        ask("POST", "/api/scenario", {"name": "lwr-teleop"})
    return statuses


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=8.0, help="length of the flood")
    parser.add_argument("--rate", type=float, default=10000.0, help="targets per second from the flooder")
    parser.add_argument("--rounds", type=int, default=20, help="rounds of the burst")
    parser.add_argument("--idle", type=float, default=60.0, help="seconds idle before the last reading")
    parser.add_argument("--root", default=".", help="the checkout whose server to measure (default: this one)")
    parser.add_argument("--json", help="write the figures here too")
    args = parser.parse_args(argv)
    results: dict[str, Any] = {"root": args.root, "rate": args.rate, "seconds": args.seconds, "rounds": args.rounds}
    with served("lwr-teleop", args.root) as (proc, port):
        results["start"] = memory(proc.pid)
        ctx = mp.get_context("spawn")
        out = ctx.Queue()
        flooder = ctx.Process(target=flood, args=(port, args.seconds, args.rate, out))
        flooder.start()
        assert out.get(timeout=60) == "connected"
        results["flooder"] = out.get(timeout=120)
        flooder.join()
        results["after_flood"] = memory(proc.pid)
        t0 = time.perf_counter()
        results["statuses"] = burst(port, args.rounds)
        results["burst_s"] = time.perf_counter() - t0
        results["after_burst"] = memory(proc.pid)
        time.sleep(args.idle)
        results["after_idle"] = memory(proc.pid)
    for name in ("start", "after_flood", "after_burst", "after_idle"):
        m = results[name]
        print(f"{name:12s} server {m['server_mb']:7.1f} MB  loops {m['loops_mb']:7.1f} MB")
    print(f"burst: {results['statuses']} in {results['burst_s']:.1f} s; flooder sent {results['flooder']['sent']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
