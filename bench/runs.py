"""Whole headless runs: `tb-demo run NAME --no-plot --out PATH` as a subprocess, process start to exit.

The wall time covers interpreter start, imports, the scenario's steps and the trace written; the runner's own
log line gives the stepping loop alone ("loop s"), so the difference is start-up and the CSV.
"""

from __future__ import annotations

import logging
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from tb_core.scenario import files as scenarios

log = logging.getLogger(__name__)

# the runner logs "NAME: N steps in X s (...)"
_LOOP = re.compile(r": (\d+) steps in ([0-9.]+) s")


def tb_demo() -> list[str]:
    """The `tb-demo` entry point next to this interpreter, or the CLI module run by it."""
    exe = Path(sys.executable).with_name("tb-demo")
    return [str(exe)] if exe.is_file() else [sys.executable, "-m", "app.cli"]


def run_scenario(name: str, out_dir: Path) -> dict[str, Any]:
    """Wall time, loop time, steps and steps per second of one headless run."""
    out = out_dir / f"{name}.csv"
    t0 = time.perf_counter_ns()
    proc = subprocess.run([*tb_demo(), "run", name, "--no-plot", "--out", str(out)], capture_output=True, text=True)
    wall = (time.perf_counter_ns() - t0) / 1e9
    if proc.returncode != 0 or not out.is_file():
        raise RuntimeError(f"tb-demo run {name} failed ({proc.returncode}): {proc.stderr.strip()[-500:]}")
    with out.open() as f:
        steps = sum(1 for _ in f) - 1  # the header
    match = _LOOP.search(proc.stderr)
    loop = float(match[2]) if match else None
    return {"wall_s": wall, "loop_s": loop, "steps": steps, "steps_per_s": steps / wall}


def run(quick: bool) -> dict[str, dict[str, Any]]:
    """lwr-ellipse and every usm-case* (quick: lwr-ellipse and usm-case4)."""
    names = ["lwr-ellipse"] + (
        ["usm-case4"] if quick else [n for n in scenarios.scenario_names() if n.startswith("usm-case")]
    )
    results = {}
    with tempfile.TemporaryDirectory(prefix="tb-bench-") as tmp:
        for name in names:
            log.info("runs: tb-demo run %s", name)
            results[name] = run_scenario(name, Path(tmp))
    return results
