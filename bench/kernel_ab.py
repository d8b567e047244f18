"""The control step's cost in several checkouts, side by side: `python -m bench.kernel_ab --scenario NAME --rounds N
TREE [TREE ...]`.

Each round runs `bench.steps._scenario_pair` (6000 steps after 300 of warm-up) once per tree, in a process of its own
with that tree first on `PYTHONPATH`, the trees in turn, so that a machine's drift reaches them alike. A round is
kept when every run had the CPU to itself (share >= --cpu) and none ran in a slow mode (more than 1.15x its tree's
fastest run: this VM has one, 1.45x slower). Printed: each round, then per tree the median step and compiled call
(us) over the kept rounds and their ratios to the first tree's, round by round. Numba compiles cold in a tree whose
caches are stale: run a round first and discard it (`--rounds` counts it).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

SLOW_MODE = 1.15  # a run this much slower than its tree's fastest is in the VM's slow mode

_RUN = """
import json
from bench.steps import _scenario_pair
x = _scenario_pair({name!r}, 6000, 300)
print(json.dumps({{'step': x['step_us_median'], 'call': x['phases_us_median']['call'], 'cpu': x['cpu_share']}}))
"""


def run_once(tree: Path, scenario: str) -> dict[str, float]:
    """One run of `scenario`'s step in `tree`: its median step and call (us) and its CPU share."""
    env = os.environ | {"PYTHONPATH": str(tree)}
    done = subprocess.run(
        [sys.executable, "-c", _RUN.format(name=scenario)],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def kept_rounds(rounds: list[dict[str, dict[str, float]]], cpu: float) -> list[dict[str, dict[str, float]]]:
    """The rounds where every run had the CPU (share >= cpu) and none was in the slow mode."""
    trees = list(rounds[0])
    fastest = {t: min(r[t]["step"] for r in rounds) for t in trees}
    return [r for r in rounds if all(r[t]["cpu"] >= cpu and r[t]["step"] <= SLOW_MODE * fastest[t] for t in trees)]


def summary(rounds: list[dict[str, dict[str, float]]], cpu: float) -> dict[str, Any]:
    """Per tree the medians over the kept rounds, and each tree's per-round ratios to the first tree."""
    kept = kept_rounds(rounds, cpu)
    trees = list(rounds[0])
    out: dict[str, Any] = {"rounds": len(rounds), "kept": len(kept), "trees": {}}
    for t in trees:
        row: dict[str, Any] = {
            "step_us": statistics.median(r[t]["step"] for r in kept) if kept else None,
            "call_us": statistics.median(r[t]["call"] for r in kept) if kept else None,
        }
        if t != trees[0] and kept:
            ratios = [r[t]["step"] / r[trees[0]]["step"] for r in kept]
            row |= {
                "step_ratios": [round(x, 3) for x in ratios],
                "step_ratio_median": statistics.median(ratios),
                "call_ratio_median": statistics.median(r[t]["call"] / r[trees[0]]["call"] for r in kept),
            }
        out["trees"][t] = row
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("trees", nargs="+", type=Path, help="checkouts, the first the reference")
    parser.add_argument("--scenario", default="lwr-ellipse")
    parser.add_argument("--rounds", type=int, default=12)
    parser.add_argument("--cpu", type=float, default=0.99, help="the CPU share a kept run needs")
    parser.add_argument("--json", type=Path, metavar="OUT", help="every run and the summary")
    args = parser.parse_args(argv)
    trees = [str(t.resolve()) for t in args.trees]
    rounds = []
    for k in range(args.rounds):
        rounds.append({t: run_once(Path(t), args.scenario) for t in trees})
        print(
            f"round {k + 1}: "
            + "  ".join(f"{Path(t).name}={r['step']:.2f}({r['cpu']:.3f})" for t, r in rounds[-1].items())
        )
    result = summary(rounds, args.cpu)
    for t, row in result["trees"].items():
        print(f"{t}: {json.dumps(row)}")
    print(f"{result['kept']} of {result['rounds']} rounds kept")
    if args.json:
        args.json.write_text(json.dumps({"scenario": args.scenario, "runs": rounds} | result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
