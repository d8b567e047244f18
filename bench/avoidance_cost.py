"""What acting on k distances costs a control step: one scenario at `distances` 1 and at K, stepped in lockstep.

`python -m bench.avoidance_cost [--distances K] [--steps N] [--arms ...] [--controllers ...] [--json OUT]`
(issue 21, item 2): for each arm scenario and controller, two simulations of it, one acting on 1 distance (the
TPM paper's eq. 22) and one on K, their EE targets circling the EE's start (CIRCLE_RADIUS, CIRCLE_PERIOD) among the
scenario's own obstacles, step alternately, which goes first swapped at every step, each `sim.step()` timed
alone, by the thread's CPU clock (what the step computes: on a shared machine the wall clock also counts the time
other jobs held the core, which swamped the step) and by the wall clock. Per pair: the median and p99 of each,
their medians' ratio, and how many pairs the K run acted on on average (what it had to do beyond the one).
`cpu_share` below 1 means other jobs took the CPU meanwhile.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench import report
from bench.avoidance import ARMS, CONTROLLERS
from tb_core.scenario import files as scenarios
from tb_core.scenario.simulation import Simulation

log = logging.getLogger("bench.avoidance_cost")

CIRCLE_RADIUS = 0.05  # m around the EE's start, in the world's x-z plane
CIRCLE_PERIOD = 2.0  # s of simulated time a turn
WARMUP = 500  # steps before the timing (the kernels compiled, the pairs' bounds settled)


def _prepared(name: str, controller: str, distances: int) -> tuple[Simulation, np.ndarray]:
    sim = scenarios.load(name)
    sim.reset()
    sim.set_params({"controller": controller, "distances": distances})
    sim.target_to_ee()
    return sim, sim.status().ee_position.copy()


def lockstep(name: str, controller: str, distances: int, steps: int) -> dict[str, Any]:
    """One arm and controller at 1 and at `distances`, `steps` timed steps each after WARMUP."""
    runs = [_prepared(name, controller, k) for k in (1, distances)]
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    ns = np.empty((2, steps), dtype=np.int64)
    cpu_ns = np.empty((2, steps), dtype=np.int64)
    acted = np.zeros(2)
    gc.collect()
    cpu0, wall0 = time.process_time_ns(), clock()
    for k in range(WARMUP + steps):
        phase = 2.0 * math.pi * k * runs[0][0].dt / CIRCLE_PERIOD
        offset = CIRCLE_RADIUS * np.array([math.cos(phase) - 1.0, 0.0, math.sin(phase)])
        for i in (0, 1) if k % 2 else (1, 0):
            sim, centre = runs[i]
            sim.set_target(centre + offset)
            t0, c0 = clock(), cpu_clock()
            sim.step()
            c, t = cpu_clock() - c0, clock() - t0
            if k >= WARMUP:
                ns[i, k - WARMUP], cpu_ns[i, k - WARMUP] = t, c
                prox = None if sim.last is None else sim.last.proximity
                acted[i] += 0 if prox is None else len(prox.pairs)
    cpu_share = (time.process_time_ns() - cpu0) / (clock() - wall0)
    (med1, p99_1), (medk, p99_k) = report.us_stats(ns[0]), report.us_stats(ns[1])
    (cpu1, cpu_p99_1), (cpuk, cpu_p99_k) = report.us_stats(cpu_ns[0]), report.us_stats(cpu_ns[1])
    return {
        "arm": name,
        "controller": controller,
        "distances": distances,
        "steps": steps,
        "k1_cpu_us_median": cpu1,
        "k1_cpu_us_p99": cpu_p99_1,
        "k_cpu_us_median": cpuk,
        "k_cpu_us_p99": cpu_p99_k,
        "cpu_ratio_median": cpuk / cpu1,
        "k1_us_median": med1,
        "k1_us_p99": p99_1,
        "k_us_median": medk,
        "k_us_p99": p99_k,
        "ratio_median": medk / med1,
        "k1_pairs_mean": acted[0] / steps,
        "k_pairs_mean": acted[1] / steps,
        "cpu_share": cpu_share,
    }


def markdown(rows: Sequence[dict[str, Any]]) -> str:
    k = rows[0]["distances"] if rows else "K"
    lines = [
        f"| arm | controller | CPU k=1 median (p99) us | CPU k={k} | ratio | wall k=1 | wall k={k} | ratio "
        f"| pairs (k={k}) | cpu share |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['arm']} | {r['controller']} | {r['k1_cpu_us_median']:.0f} ({r['k1_cpu_us_p99']:.0f}) "
            f"| {r['k_cpu_us_median']:.0f} ({r['k_cpu_us_p99']:.0f}) | {r['cpu_ratio_median']:.2f} "
            f"| {r['k1_us_median']:.0f} ({r['k1_us_p99']:.0f}) | {r['k_us_median']:.0f} ({r['k_us_p99']:.0f}) "
            f"| {r['ratio_median']:.2f} | {r['k_pairs_mean']:.2f} "
            f"| {r['cpu_share']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.avoidance_cost", description=__doc__.split("\n\n")[0])
    parser.add_argument("--distances", type=int, default=3, metavar="K", help="the k compared with 1 (default 3)")
    parser.add_argument("--steps", type=int, default=3000, help="timed steps per simulation")
    parser.add_argument("--arms", nargs="+", choices=ARMS, default=list(ARMS))
    parser.add_argument("--controllers", nargs="+", choices=CONTROLLERS, default=list(CONTROLLERS))
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the figures as JSON")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)
    rows = [lockstep(a, c, args.distances, args.steps) for a in args.arms for c in args.controllers]
    print(markdown(rows))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"machine": report.machine(), "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
