"""Compile every kernel once and leave it in numba's disk cache, so that no user waits for a compile.

`python -m tb_core.warmup` steps every scenario (each solver, level, set-based mode loop and distance kernel the
scenarios use) and calls the solvers' library entry points; the bootstrap and the Docker build run it. Numba writes
its cache next to the sources, or under NUMBA_CACHE_DIR when that is set (the Docker image sets it to a path its
non-root user can read).
"""

from __future__ import annotations

import logging
import time

import numpy as np

from tb_core import solvers
from tb_core.collision.swept_distance import segment_distance
from tb_core.scenario import files as scenarios

log = logging.getLogger(__name__)


def warm_up(steps: int = 3) -> float:
    """Run each scenario a few steps and each solver once; the seconds it took (a compile, or a cache load)."""
    start = time.perf_counter()
    for name in scenarios.scenario_names():
        try:
            sim = scenarios.load(name)
        except LookupError as exc:  # an arm of the optional robots extra, not installed here
            log.info("tb_core.warmup: %s skipped: %s", name, exc.args[0])
            continue
        for controller in sim.controllers:  # every controller: each has its own solver, level and task mix
            sim.controller_name = controller
            sim.status()  # what a viewer reads before the first step (the monitor measured on its own)
            for _ in range(steps):
                sim.step()
            sim.status()
    J, b = [np.eye(2, 7), np.ones((1, 7))], [np.zeros(2), np.zeros(1)]
    solvers.tpm(J, b, null_space_term=np.zeros(7))
    solvers.srmtp(J, b)
    solvers.recursive(J, b)
    solvers.pinv(J[0])
    solvers.damped_pinv(np.eye(2))
    segment_distance(np.zeros(3), np.zeros(3), np.ones(3))  # a mesh contact's check, rare in any scenario
    return time.perf_counter() - start


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    log.info("tb_core.warmup: compiled kernels ready in %.1f s", warm_up())


if __name__ == "__main__":
    main()
