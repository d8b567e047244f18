"""What the trace's `d_ruler` column costs a step: `python -m bench.ruler_cost`.

lwr-teleop and panda-teleop with one sphere approaching the elbow at 0.1 m/s (`moving-obstacles`' setting), built
twice, `ruler` off and on, stepped in interleaved blocks of 100 steps (the same states on both, so the machine's
drift cancels in the ratio); the medians of every step's time after the first 500.
"""

from __future__ import annotations

import json
import statistics
import sys
import time

from tb_core.scenario import files as scenarios

ARMS = (("lwr-teleop", "joint4"), ("panda-teleop", "panda_joint4"))
BLOCKS, BLOCK = 45, 100


def main() -> int:
    for name, elbow in ARMS:
        onto = [{"frame": elbow}]
        motion = {"kind": "approach", "onto": onto, "direction": [1, 1, 0], "distance": 0.35, "speed": 0.1}
        base = ["obstacles=" + json.dumps([{"radius": 0.03, "motion": motion}]), "target_at_ee=true", "duration=4.5"]
        sims = {ruler: scenarios.load(name, [*base, f"ruler={ruler}"]) for ruler in ("false", "true")}
        times: dict[str, list[float]] = {ruler: [] for ruler in sims}
        for _ in range(BLOCKS):
            for ruler, sim in sims.items():
                for _ in range(BLOCK):
                    t0 = time.perf_counter()
                    sim.step()
                    times[ruler].append(time.perf_counter() - t0)
        off, on = (statistics.median(times[r][500:]) for r in ("false", "true"))
        print(f"{name}: median step {off * 1e6:.0f} us without the ruler, {on * 1e6:.0f} us with it ({on / off:.2f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
