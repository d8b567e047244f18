"""One case of a sweep, run where a worker runs it: the scenario built with the case's overrides, stepped headless
as `tb-demo run` steps it, and reduced to a row of figures of merit. Whatever goes wrong is the row's status and
error, never an exception out of here: the sweep goes on with the other cases."""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from dataclasses import dataclass
from typing import Any

from tb_core.scenario import files as scenarios
from tb_core.scenario.trace import rows_to_csv
from tb_core.sweep.expansion import Case
from tb_core.sweep.merits import RunTrace, Scene, evaluate

log = logging.getLogger(__name__)

# a row's status: ran without a fault; ran, some steps faulted (held by the safe command); the scenario refused an
# override; the run stopped on an error
OK, FAULTED, REFUSED, ERROR = "ok", "faulted", "refused", "error"
MEASURES = "_measures"  # the journal's record of what a row measured (not a column of the table)


@dataclass(frozen=True)
class Measures:
    """What every case of a sweep keeps (the spec's merits and column statistics), and its traces if asked."""

    merits: tuple[str, ...]
    columns: tuple[tuple[str, tuple[str, ...]], ...]
    settle_tolerance: float
    keep_trace: bool = False

    @property
    def measures_id(self) -> str:
        """What a journalled row was measured with: a resumed sweep reuses a row only if its merits, statistics and
        tolerance are the spec's now (a merit added since would otherwise be missing from the old rows)."""
        text = json.dumps([self.merits, self.columns, self.settle_tolerance])
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_case(case: Case, measures: Measures) -> dict[str, Any]:
    """The row of one case: its identity and values, its merits (NaN when it did not run), thresholds, wall time,
    status, error; `_trace` holds the trace's CSV text when asked (the caller writes and removes it)."""
    t0 = time.perf_counter()
    row: dict[str, Any] = {"case": case.index, "case_id": case.case_id, "scenario": case.scenario, **case.values}
    row[MEASURES] = measures.measures_id
    try:
        overrides = case.overrides()
        config = scenarios.load_config(case.scenario)
        if case.duration is not None:
            overrides.append(f"duration={case.duration!r}")
        elif "run_duration" in config and not any(o.startswith("duration=") for o in overrides):
            overrides.append(f"duration={config['run_duration']!r}")  # as `tb-demo run` runs a live scenario
        sim = scenarios.build(scenarios.apply_overrides(config, overrides))
    except (KeyError, ValueError, LookupError) as exc:
        return row | {"wall_time": time.perf_counter() - t0, "status": REFUSED, "error": _message(exc)}
    try:
        n_faults, first_fault = 0, None
        for _ in range(sim.n_steps):
            try:
                sim.step()
            except Exception as exc:  # a fault is a figure of the run: held as the live loop holds it
                n_faults += 1
                if first_fault is None:
                    first_fault = f"t={sim.t:.6g}: {type(exc).__name__}: {_message(exc)}"
                sim.safe_command()
        avoid = sim.controller.avoidance
        trace = sim.trace
        run = RunTrace(
            columns={c: trace.column(c) for c in trace.columns},
            dt=sim.dt,
            eps1=math.nan if avoid is None else float(avoid.entry.eps1),
            eps2=math.nan if avoid is None else float(avoid.entry.eps2),
            faults=n_faults,
            settle_tolerance=measures.settle_tolerance,
            set_based=tuple(getattr(sim.layout, "set_based", ())),
            scene=_scene(sim),
        )
        row |= evaluate(run, list(measures.merits), dict(measures.columns))
        row |= _thresholds(sim, run)
        if measures.keep_trace:
            row["_trace"] = rows_to_csv(trace.columns, trace.data)
    except Exception as exc:  # a run that cannot go on (or be measured) is its row's error
        log.debug("case %d (%s) failed", case.index, case.scenario, exc_info=True)
        return row | {"wall_time": time.perf_counter() - t0, "status": ERROR, "error": f"{type(exc).__name__}: {exc}"}
    status = OK if n_faults == 0 else FAULTED
    return row | {"wall_time": time.perf_counter() - t0, "status": status, "error": first_fault}


def _scene(sim: Any) -> Scene | None:
    """The ruler's merits' scene of a run with the ruler on (`ruler=true`), else None."""
    if sim.ruler is None:
        return None
    radii = tuple(ob.radius for ob in sim.config.obstacles)
    return Scene(sim.ruler, sim.q0_pin(), tuple(sim.obstacle_motions), radii)


def _thresholds(sim: Any, run: RunTrace) -> dict[str, float]:
    """The papers' thresholds of the run, for the plots: eps1, eps2 (TPM paper, Algorithm 1), eps_ee (the EE
    repulsion's, eq. 30) and each set-based manipulability task's lower bound (set-based paper, eq. 8), as
    `threshold.*`."""
    avoid = sim.controller.avoidance
    out: dict[str, float] = {}
    if avoid is not None:  # (a scenario without one has no such columns: NaN in a table shared with one that has)
        out = {"threshold.eps1": run.eps1, "threshold.eps2": run.eps2, "threshold.eps_ee": float(avoid.entry.eps_ee)}
    for task in sim.controller.tasks:
        if task.kind == "manipulability" and task.entry.enabled:
            out[f"threshold.{task.name}"] = float(task.entry.lower)
    return out


def _message(exc: BaseException) -> str:
    return str(exc.args[0]) if len(exc.args) == 1 else str(exc)
