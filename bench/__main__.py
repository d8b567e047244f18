"""python -m bench [--quick] [--json PATH] [--only FAMILY ...]: step costs, srmtp against Pink, headless runs,
the live loop with browsers watching, the API's and the stream's rates, capacity, what a page shows and receives,
the teaching instruments on the live loop.

Every figure is a median over many steps after a warm-up, with its p99; the compared controllers run interleaved
in one process. The table shows each figure against its target; the benchmark never fails on a missed target.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

from bench import report, runs, steps

log = logging.getLogger("bench")

FAMILIES = ("steps", "pink", "runs", "live", "load", "stream", "capacity", "page", "ghost")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer steps, one turn for Pink, two runs")
    parser.add_argument("--json", type=Path, metavar="PATH", help="write the figures as JSON")
    parser.add_argument("--only", nargs="+", choices=FAMILIES, default=list(FAMILIES), help="families to run")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)

    t0 = time.perf_counter()
    results: dict[str, Any] = {"machine": report.machine(), "quick": args.quick}
    if "steps" in args.only:
        results |= steps.run(args.quick)
    if "pink" in args.only:
        from bench import pink_compare  # needs the optional `bench` dependencies (pin-pink, qpsolvers)

        results["pink"] = pink_compare.run(args.quick)
    if "runs" in args.only:
        results["runs"] = runs.run(args.quick)
    if "live" in args.only:
        from bench import loop_jitter  # needs Debian's chromium and playwright (the test set-up installs both)

        results["live"] = loop_jitter.run(args.quick)
        if "lwr-teleop" in results:  # the live step against the lock-step one, same run (issue 22's 1.5x)
            results["live"]["step_over_lockstep"] = (
                results["live"]["step_us_p50"] / results["lwr-teleop"]["step_us_median"]
            )
    if "load" in args.only:
        from bench import load

        results["load"] = load.run(args.quick)
    if "stream" in args.only:
        from bench import stream_latency

        results["stream"] = stream_latency.run(args.quick)
    if "capacity" in args.only:
        from bench import capacity  # with pages: Debian's chromium and playwright, as `live`

        results["capacity"] = capacity.run_bench(args.quick)
    if "page" in args.only:
        from bench import page_lag  # headless pages on `tb-demo serve`: chromium and playwright, as `live`

        results["page_lag"] = page_lag.run(args.quick)
    if "ghost" in args.only:
        from bench import ghost_loop  # the teaching instruments (ghost, inspector) on the live loop

        results["ghost"] = ghost_loop.run(args.quick)
    results["bench_wall_s"] = time.perf_counter() - t0

    print(report.render(results, steps.STEP_NAMES))
    if "ghost" in results:
        print("\n" + ghost_loop.table(results["ghost"]))
    log.info("bench done in %.0f s", results["bench_wall_s"])
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
        log.info("figures written to %s", args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
