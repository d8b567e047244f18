"""The live loop with the ghost controller off and on (issue 24, item 2), side by side in one run: windows of
`--window` seconds taken in turn (off, on with the robot's configuration, on with the other controller), repeated
`--rounds` times, on one session's loop (process mode, real-time priority where allowed, no browsers).

    python -m bench.ghost_loop --scenario lwr-teleop --window 5 --rounds 3

Prints per configuration the median over its windows of the step time's p50 and p99 (us; the step includes the
ghost's), the overruns per 1000 steps and the achieved rate, and the ratios to the ghost off.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import numpy as np

from app.session import STATS_WINDOW, Session

# label -> overrides (None: the ghost off)
CONFIGS: dict[str, dict[str, Any] | None] = {
    "off": None,
    "ghost, same config": {},
    "ghost, other controller": {"controller": "set-based"},
}


def window(session: Session, seconds: float) -> dict[str, float]:
    """Step times and overruns of the loop over `seconds` (its rolling windows read every 0.5 s)."""
    first, overruns0, _, _ = session.call("timings")
    seen, step_us = first, []
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        time.sleep(0.5)
        steps, overruns, _, us = session.call("timings")
        new = np.arange(max(seen, steps - STATS_WINDOW), steps)
        step_us.append(us[new % STATS_WINDOW])
        seen = steps
    wall = time.monotonic() - t0
    samples = np.concatenate(step_us)
    n = seen - first
    return {
        "step_us_p50": float(np.percentile(samples, 50)),
        "step_us_p99": float(np.percentile(samples, 99)),
        "overruns_per_1000": 1000.0 * (overruns - overruns0) / max(n, 1),
        "rate_hz": n / wall,
    }


def measure(scenario: str, seconds: float, rounds: int, realtime: bool = True) -> dict[str, dict[str, float]]:
    """Per configuration, the median over its `rounds` windows of each figure of `window`."""
    session = Session(scenario, mode="process", realtime=realtime)
    figures: dict[str, list[dict[str, float]]] = {label: [] for label in CONFIGS}
    try:
        time.sleep(2.0)  # the first steps after a build are not the steady state
        for _ in range(rounds):
            for label, overrides in CONFIGS.items():
                if overrides is None:
                    session.call("ghost_off")
                else:
                    session.call("ghost", timeout=60.0, overrides=overrides)
                session.call("reset")  # each window from the same start (a ghost restarts with the robot)
                target = session.snapshot.target_position
                if session.snapshot.controls.get("target"):  # a target move: the arms move during the window
                    session.call("set_target", position=[target[0], target[1] - 0.15, target[2] + 0.1])
                time.sleep(0.5)
                figures[label].append(window(session, seconds))
    finally:
        session.close()
    return {
        label: {key: float(np.median([w[key] for w in windows])) for key in windows[0]}
        for label, windows in figures.items()
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="lwr-teleop")
    parser.add_argument("--window", type=float, default=5.0, help="seconds per window")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--no-realtime", action="store_true", help="do not raise the loop process's priority")
    args = parser.parse_args()
    results = measure(args.scenario, args.window, args.rounds, realtime=not args.no_realtime)
    off = results["off"]
    print(f"{args.scenario}: {args.rounds} rounds of {args.window:g} s windows, medians over the rounds")
    for label, r in results.items():
        print(
            f"{label:24s} step p50 {r['step_us_p50']:6.0f} us (x{r['step_us_p50'] / off['step_us_p50']:.2f})  "
            f"p99 {r['step_us_p99']:6.0f} us (x{r['step_us_p99'] / off['step_us_p99']:.2f})  "
            f"overruns {r['overruns_per_1000']:6.1f}/1000  rate {r['rate_hz']:6.0f} Hz"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
