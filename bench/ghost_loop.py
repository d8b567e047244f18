"""The live loop with the teaching instruments off and on (issue 24): the ghost controller off, on with the robot's
configuration and on with the other controller, and the hierarchy inspector open (asked REFRESH_HZ times a second,
as the page's "Inspect live" box does) against closed, side by side in one run: windows of `--window` seconds taken
in turn, repeated `--rounds` times, on one session's loop (process mode, real-time priority where allowed, no
browsers). Each window starts from a reset and a 15 cm target move, so the arm moves in every window.

    python -m bench --only ghost [--quick]
    python -m bench.ghost_loop --scenario lwr-teleop --window 5 --rounds 3

Per configuration, the median over its windows of: the step time's p50 and p99 (us; a step includes the ghost's),
the period error's p99 (us; the inspector's read of the solved stack runs between two steps), the overruns per 1000
steps and the achieved rate; and the step times' ratios to the instruments off. JSON (`python -m bench --json`):
`ghost.configs.<off|ghost_same|ghost_other|inspector>.<figure>`.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.session import STATS_WINDOW, Session
from app.ui.hierarchy_panel import REFRESH_HZ
from tb_core.inspect.view import hierarchy_document

FIGURES = ("step_us_p50", "step_us_p99", "period_error_us_p99", "overruns_per_1000", "rate_hz")


@dataclass(frozen=True)
class Config:
    """One configuration of the instruments: a ghost's overrides (None: no ghost) and the inspector open or not."""

    label: str
    ghost: dict[str, Any] | None = None
    inspector: bool = False


CONFIGS = (
    Config("off"),
    Config("ghost_same", ghost={}),
    Config("ghost_other", ghost={"controller": "set-based"}),
    Config("inspector", inspector=True),
)


def window(session: Session, seconds: float) -> dict[str, float]:
    """Step times, period errors and overruns of the loop over `seconds` (its rolling windows read every 0.5 s)."""
    first, overruns0, _, _ = session.call("timings")
    seen, step_us, err_us = first, [], []
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        time.sleep(0.5)
        steps, overruns, err, us = session.call("timings")
        new = np.arange(max(seen, steps - STATS_WINDOW + 1), steps)
        step_us.append(us[new % STATS_WINDOW])
        err_us.append(err[(new - 1) % STATS_WINDOW])  # a step's period error is kept at the step before's index
        seen = steps
    wall = time.monotonic() - t0
    samples, errors = np.concatenate(step_us), np.concatenate(err_us)
    n = seen - first
    return {
        "step_us_p50": float(np.percentile(samples, 50)),
        "step_us_p99": float(np.percentile(samples, 99)),
        "period_error_us_p99": float(np.percentile(errors, 99)),
        "overruns_per_1000": 1000.0 * (overruns - overruns0) / max(n, 1),
        "rate_hz": n / wall,
    }


@contextmanager
def inspector(session: Session, on: bool) -> Iterator[None]:
    """While the block runs, the inspector's reads as the page makes them (`HierarchyPanel._run`) if `on`."""
    if not on:
        yield
        return
    stop = threading.Event()

    def ask() -> None:
        while not stop.wait(1.0 / REFRESH_HZ):
            hierarchy_document(session.call("hierarchy"))

    asker = threading.Thread(target=ask, name="bench-inspector", daemon=True)
    asker.start()
    try:
        yield
    finally:
        stop.set()
        asker.join()


def measure(scenario: str, seconds: float, rounds: int, realtime: bool = True) -> dict[str, dict[str, float]]:
    """Per configuration, the median over its `rounds` windows of each figure of `window`, and its step times'
    ratios to "off" (`step_p50_ratio`, `step_p99_ratio`)."""
    session = Session(scenario, mode="process", realtime=realtime)
    figures: dict[str, list[dict[str, float]]] = {c.label: [] for c in CONFIGS}
    try:
        time.sleep(2.0)  # the first steps after a build are not the steady state
        for _ in range(rounds):
            for config in CONFIGS:
                if config.ghost is None:
                    session.call("ghost_off")
                else:
                    session.call("ghost", timeout=60.0, overrides=config.ghost)
                session.call("reset")  # each window from the same start (a ghost restarts with the robot)
                target = session.snapshot.target_position
                if session.snapshot.controls.get("target"):  # a target move: the arms move during the window
                    session.call("set_target", position=[target[0], target[1] - 0.15, target[2] + 0.1])
                with inspector(session, config.inspector):
                    time.sleep(0.5)
                    figures[config.label].append(window(session, seconds))
    finally:
        session.close()
    out = {
        label: {key: float(np.median([w[key] for w in windows])) for key in FIGURES}
        for label, windows in figures.items()
    }
    off = out["off"]
    for r in out.values():
        r["step_p50_ratio"] = r["step_us_p50"] / off["step_us_p50"]
        r["step_p99_ratio"] = r["step_us_p99"] / off["step_us_p99"]
    return out


def run(quick: bool) -> dict[str, Any]:
    """The bench's `ghost` family on lwr-teleop: 2 rounds of 2 s windows when quick, 3 of 5 s else."""
    scenario, seconds, rounds = "lwr-teleop", (2.0 if quick else 5.0), (2 if quick else 3)
    return {
        "scenario": scenario,
        "window_s": seconds,
        "rounds": rounds,
        "configs": measure(scenario, seconds, rounds),
    }


def table(results: dict[str, Any]) -> str:
    """The family's section of the printed report: a row per configuration."""
    rows = [
        f"{label:12s} step p50 {r['step_us_p50']:6.1f} us (x{r['step_p50_ratio']:.2f})  p99 {r['step_us_p99']:6.1f} us "
        f"(x{r['step_p99_ratio']:.2f})  period error p99 {r['period_error_us_p99']:6.1f} us  "
        f"overruns {r['overruns_per_1000']:5.2f}/1000  rate {r['rate_hz']:5.0f} Hz"
        for label, r in results["configs"].items()
    ]
    head = (
        f"instruments on the live loop ({results['scenario']}, {results['rounds']} rounds of {results['window_s']:g} s "
        "windows interleaved, medians over the rounds)"
    )
    return "\n".join((head, *rows))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="lwr-teleop")
    parser.add_argument("--window", type=float, default=5.0, help="seconds per window")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--no-realtime", action="store_true", help="do not raise the loop process's priority")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON after the table")
    args = parser.parse_args()
    configs = measure(args.scenario, args.window, args.rounds, realtime=not args.no_realtime)
    results = {"scenario": args.scenario, "window_s": args.window, "rounds": args.rounds, "configs": configs}
    print(table(results))
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
