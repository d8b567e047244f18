"""The avoidance bench's sphere table from a sweep of `assets/sweeps/moving-obstacles*.json`.

`python -m bench.avoidance_sweep DIR [--markdown OUT]`: reads the sweep's table (DIR/results.parquet, written by
`tb-demo sweep moving-obstacles --out DIR`), turns each row into the record `bench.avoidance.run_case` makes of
the same run (the ruler's minimum distance, the left-out and infeasibility rules, the peaks) and prints
`bench.avoidance`'s summary table of them. The distances and the rules are the same numbers as the bench's to the
bit (`tests/core/test_moving_obstacle_sweep.py`); the peaks are the trace's (rows t = 0 to the end, both
included), where the bench takes them after each step.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from bench import avoidance
from tb_core.sweep.results import read_table

SPEED, POINT, DIRECTION = "obstacles.0.motion.speed", "tag.point", "obstacles.0.motion.direction"


def record(row: dict[str, Any]) -> dict[str, Any]:
    """A sweep row as `avoidance.run_case`'s record (the keys its summary reads)."""
    out = {
        "arm": row["scenario"],
        "controller": row["controller"],
        "point": row[POINT],
        "direction": json.loads(row[DIRECTION]),
        "speed": row[SPEED],
        "eps1": row["threshold.eps1"],
        "left_out": row["starts_within_eps1"] == 1.0,
    }
    if out["left_out"]:
        return out
    d = row["min_ruler_distance"]
    rules = (("fixed end", row["fixed_end"]), ("escape speed", row["escape_speed_exceeded"]))
    return out | {
        "min_distance": d,
        "below_eps1_margin": d < out["eps1"] - avoidance.MARGIN,
        "inside_link": d < 0.0,
        "infeasible": [name for name, flag in rules if flag == 1.0],
        "peak_qd": row["peak_joint_speed"],
        "peak_qdd": row["peak_joint_acceleration"],
        "max_ee_error": row["peak_ee_error"],
        "faults": row["faults"],
    }


def table(folder: Path) -> str:
    rows = [r for r in read_table(folder) if r["status"] in ("ok", "faulted")]
    runs = [record(r) for r in rows]
    # a direction's family is its count of non-zero components (faces 1, edges 2, corners 3)
    counts = {sum(1 for x in r["direction"] if x) for r in runs}
    families = [name for name, n in avoidance.FAMILIES.items() if n in counts]
    results = {
        "summary": avoidance.summarise(runs),
        "fold_summary": [],
        "direction_families": families,
        "fast_direction_families": families,
        "commit": f"sweep {folder}",
        "quick": False,
        "eps1": min((r["eps1"] for r in runs), default=math.nan),
    }
    return avoidance.markdown(results)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.avoidance_sweep", description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="the sweep's folder (tb-demo sweep ... --out DIR)")
    parser.add_argument("--markdown", type=Path, metavar="OUT", help="write the table as markdown")
    args = parser.parse_args(argv)
    text = table(args.folder)
    print(text)
    if args.markdown:
        args.markdown.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
