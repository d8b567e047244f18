"""Record the reference traces of every scenario: `python -m tests.reference.record [NAME ...]`.

A change that means to alter what the papers show re-records them and says so; any other change is held to them by
`tests/core/test_reference_traces.py`. Continuous columns are kept every `STRIDE` rows (the file stays small), the
discrete ones (flags, modes, the active control point, the stack placement) on every row.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from tb_core.scenario import files as scenarios

HERE = Path(__file__).resolve().parent
STRIDE = 20
DISCRETE = frozenset(
    {
        "point_active",
        "active_cp",
        "ca_priority",
        "ee_rep_active",
        "mode",
        "mode_switches",
        "sigma_a_frozen",
        "sigma_b_frozen",
    }
)


def run_columns(name: str) -> dict[str, np.ndarray]:
    """Every column of a headless run: the scenario's duration, or its `run_duration` for a live scenario."""
    config = scenarios.load_config(name)
    overrides = [f"duration={config['run_duration']}"] if "run_duration" in config else []
    trace = scenarios.load(name, overrides).run()
    return {c: trace.column(c).copy() for c in trace.columns}


def record(name: str) -> Path:
    cols = run_columns(name)
    discrete = [c for c in cols if c in DISCRETE]
    continuous = [c for c in cols if c not in DISCRETE]
    path = HERE / f"{name}.npz"
    np.savez_compressed(
        path,
        continuous_names=np.array(continuous),
        continuous=np.column_stack([cols[c] for c in continuous])[::STRIDE],
        discrete_names=np.array(discrete),
        discrete=np.column_stack([cols[c] for c in discrete]).astype(np.int16) if discrete else np.zeros((0, 0)),
        stride=STRIDE,
        rows=len(cols["t"]),
    )
    return path


if __name__ == "__main__":
    recorded = [n for n in scenarios.scenario_names() if scenarios.file_config(n).get("kind") != "arm-teleop"]
    for scenario in sys.argv[1:] or recorded:
        print(record(scenario))
