"""What waking up costs a 1 kHz loop: one `lwr-teleop` `Loop` paced in real time in this process, at the loop
process's priority, sleeping between steps or spinning the last part of each wait.

    python -m bench.loop_wakeup [--seconds 12] [--spin 0 0.0003 0.001] [--publish 0.01]

For each spin length (s before each deadline that the wait spins instead of sleeping; 0.001 spins all of a 1 ms
period) it prints the overruns, the step's p50 and p99 and the period error's p99, as the loop's own timer counts
them. The live loop sleeps (spin 0): a spinning loop takes a core, which the server and the pages need.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from typing import Any

import app.loop.loop
from app.loop.loop import Loop
from app.loop.process import raise_priority
from app.state_block import StateBlock

WARMUP_STEPS = 500


def measure(seconds: float, spin: float, publish: float, scenario: str = "lwr-teleop") -> dict[str, Any]:
    """One paced run: the loop's timer figures after `seconds` of real time."""
    app.loop.loop.SNAPSHOT_PERIOD = publish  # read by `paced_step` at each step
    loop = Loop(scenario, StateBlock(shared=False))
    for _ in range(WARMUP_STEPS):
        loop.sim.step()
    end = time.perf_counter() + seconds

    def receive(timeout: float) -> None:
        now = time.perf_counter()
        if now >= end:
            loop.stopping = True
            return None
        until = now + timeout
        if timeout > spin:
            time.sleep(timeout - spin)
        while time.perf_counter() < until:
            pass
        return None

    loop.next_t = time.perf_counter()
    loop.run(receive, lambda *_: None)
    stats = loop.timer.stats(loop.speed, loop.sim.dt, False)
    return {
        "spin_s": spin,
        "publish_s": publish,
        "steps": stats.steps,
        "overruns": stats.overruns,
        "overrun_fraction": stats.overruns / max(stats.steps, 1),
        "step_us_p50": stats.step_us_median,
        "step_us_p99": stats.step_us_p99,
        "period_error_us_p99": stats.period_error_us_p99,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=12.0, help="real time per run")
    parser.add_argument("--spin", type=float, nargs="+", default=[0.0, 0.0003, 0.001], help="spin lengths, s")
    parser.add_argument("--publish", type=float, default=app.loop.loop.SNAPSHOT_PERIOD, help="state block period, s")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    print(f"priority: {raise_priority()}")
    for spin in args.spin:
        r = measure(args.seconds, spin, args.publish)
        print(
            f"spin {1e6 * spin:5.0f} us: {r['steps']} steps, overruns {100 * r['overrun_fraction']:.2f} %, "
            f"step p50 {r['step_us_p50']:.0f} us p99 {r['step_us_p99']:.0f} us, "
            f"period error p99 {r['period_error_us_p99']:.0f} us"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
