"""Two configurations of one scenario, run headless from the same start on the same schedule (issue 24, item 2):
the scenario as it is (or with overrides `a`) against the same with overrides `b` (the other controller, other
gains, another solver or order, a task removed), their traces and how far apart they are.

Both runs are the same scenario file, so their initial state, targets and obstacles are the file's; an override of
any of these is a different experiment, which `b` may also be.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: no display on servers and in CI
import matplotlib.pyplot as plt
import numpy as np
from tqdm import tqdm

from tb_core.scenario import files as scenarios
from tb_core.scenario.trace import Trace

EE_COLUMNS = (("px", "py", "pz"), ("x_e", "y_e"))  # the spatial arms', the planar USM's
ERROR_COLUMNS = ("e_norm", "e_pos")  # the EE position error's column, by robot
# drawn for both runs where both traces have them: column, axis label
SHARED_PANELS = (
    ("d_minimal", "critical distance [m]"),
    ("manipulability", "manipulability"),
)


@dataclass(frozen=True)
class Comparison:
    """Two runs of one scenario, row for row (the same dt and duration)."""

    scenario: str
    a: Trace
    b: Trace
    a_overrides: tuple[str, ...]
    b_overrides: tuple[str, ...]

    @property
    def t(self) -> np.ndarray:
        return self.a.column("t")

    def ee_apart(self) -> np.ndarray:
        """|p_ee,a - p_ee,b| per row [m]."""
        names = next(c for c in EE_COLUMNS if c[0] in self.a.columns)
        return np.linalg.norm(_stack(self.a, names) - _stack(self.b, names), axis=1)

    def joints_apart(self) -> np.ndarray:
        """|q_a - q_b| per row over the arm's joints (q1..qn) [rad]."""
        names = tuple(c for c in self.a.columns if c[0] == "q" and c[1:].isdigit())
        return np.linalg.norm(_stack(self.a, names) - _stack(self.b, names), axis=1)


def _stack(trace: Trace, names: Sequence[str]) -> np.ndarray:
    return np.column_stack([trace.column(n) for n in names])


def compare(
    scenario: str,
    b: Sequence[str],
    a: Sequence[str] = (),
    duration: float | None = None,
    progress: tqdm | None = None,
) -> Comparison:
    """Run `scenario` with overrides `a` and with `b` (each as `tb-demo run --set` takes them) for `duration` s (the
    scenario's headless run duration by default). A bad override is the ValueError naming it, before either run;
    overrides that change dt or the duration of one run only are refused, since the runs are compared row by row.
    A `progress` bar gets both runs' steps as its total."""
    config = scenarios.load_config(scenario)
    if duration is None:
        duration = scenarios.headless_duration(config)
    extra = [f"duration={duration}"]
    sim_a = scenarios.load(scenario, [*a, *extra])
    sim_b = scenarios.load(scenario, [*b, *extra])
    if sim_a.dt != sim_b.dt or sim_a.n_steps != sim_b.n_steps:
        raise ValueError(
            f"the two runs must share dt and duration to be compared row by row: a has dt={sim_a.dt} for "
            f"{sim_a.n_steps} steps, b dt={sim_b.dt} for {sim_b.n_steps}"
        )
    step = None
    if progress is not None:
        progress.reset(total=sim_a.n_steps + sim_b.n_steps)
        step = progress.update
    return Comparison(scenario, sim_a.run(progress=step), sim_b.run(progress=step), tuple(a), tuple(b))


def plot_comparison(comparison: Comparison, path: str | Path) -> None:
    """One figure: how far apart the runs are (EE and joints), then the EE error and the panels both traces have,
    `a` solid and `b` dashed."""
    a, b, t = comparison.a, comparison.b, comparison.t
    error = next(c for c in ERROR_COLUMNS if c in a.columns)
    shared = [(c, label) for c, label in SHARED_PANELS if c in a.columns and c in b.columns]
    fig, axes = plt.subplots(2 + len(shared), 1, figsize=(9, 2.4 * (2 + len(shared))), sharex=True)
    label_a = "a: " + (" ".join(comparison.a_overrides) or "the scenario")
    label_b = "b: " + " ".join(comparison.b_overrides)
    ax = axes[0]
    ax.plot(t, comparison.ee_apart(), "k", lw=1.2, label="EE apart [m]")
    ax.set_ylabel("EE apart [m]")
    joints = ax.twinx()
    joints.plot(t, comparison.joints_apart(), "tab:blue", lw=1, label="joints apart [rad]")
    joints.set_ylabel("joints apart [rad]", color="tab:blue")
    ax.set_title(f"{comparison.scenario}: {label_a}  vs  {label_b}", fontsize=9)
    for ax, (column, label) in zip(axes[1:], [(error, "EE position error [m]"), *shared], strict=True):
        ax.plot(t, a.column(column), "k-", lw=1.1, label=label_a)
        ax.plot(t, b.column(column), "tab:red", ls="--", lw=1.1, label=label_b)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
