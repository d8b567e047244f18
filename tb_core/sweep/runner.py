"""Running a sweep's cases: local worker processes (one per core by default) or the tasks of a Ray cluster, each
case's row journalled as it finishes, a progress bar over them, the table written at the end. An interrupted sweep
started again on the same folder runs only the cases that have no row yet."""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Generator, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import tb_core
from tb_core.scenario import files as scenarios
from tb_core.sweep.case_run import ERROR, MEASURES, Measures, run_case
from tb_core.sweep.expansion import Case, expand
from tb_core.sweep.results import Journal, ordered, write_table
from tb_core.sweep.spec import SweepSpec

log = logging.getLogger(__name__)
RAY_HINT = "Ray is an optional extra: pip install 'tb-demo[sweep]'"


class ClusterError(RuntimeError):
    """Ray is not installed, or its cluster cannot be reached."""


@dataclass(frozen=True)
class SweepOutcome:
    rows: list[dict[str, Any]]  # the table's rows, in case order
    ran: int  # cases run by this call
    reused: int  # cases whose row the folder's journal already had
    wall_time: float  # s, this call's


def default_workers() -> int:
    """One worker per core this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def run_sweep(
    spec: SweepSpec,
    folder: Path,
    workers: int | None = None,
    ray: str | None = None,
    keep_traces: bool = False,
    progress: bool = True,
) -> SweepOutcome:
    """Run the spec's cases that `folder` has no row of (on `workers` local processes, default one per core, 0 for
    this process itself; or on Ray at `ray`: "local" for a cluster of this process's own, "auto" for the one running
    here, or an address) and write the table."""
    cluster = _connect_ray(ray) if ray else None  # before anything is written: an unreachable cluster changes nothing
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "spec.json").write_text(json.dumps(spec.model_dump(mode="json"), indent=2) + "\n")
    cases = expand(spec)
    measures = Measures(
        merits=tuple(spec.merits),
        columns=tuple((c, tuple(s)) for c, s in spec.columns.items()),
        settle_tolerance=spec.settle_tolerance,
        keep_trace=keep_traces,
    )
    journal = Journal(folder)
    done = {case_id for case_id, row in journal.rows.items() if row.get(MEASURES) == measures.measures_id}
    todo = [c for c in cases if c.case_id not in done]
    n_workers = default_workers() if workers is None else workers
    log.info(
        "%s: %d cases, %d to run (%d in %s already), on %s",
        spec.name,
        len(cases),
        len(todo),
        len(cases) - len(todo),
        folder,
        f"Ray ({ray})" if ray else f"{n_workers} local worker{'s' * (n_workers > 1)}" if n_workers else "this process",
    )
    from tqdm import tqdm

    t0 = time.perf_counter()
    failed = 0
    with tqdm(
        total=len(cases), initial=len(cases) - len(todo), desc=spec.name, unit="run", disable=None if progress else True
    ) as bar:
        if cluster is not None:
            rows = _on_ray(todo, measures, cluster)
        elif n_workers:
            rows = _local(todo, measures, n_workers)
        else:
            rows = (run_case(case, measures) for case in todo)
        for row in rows:
            journal.add(row)
            failed += row["status"] != "ok"
            bar.update(1)
            if failed:
                bar.set_postfix(not_ok=failed)
    wall = time.perf_counter() - t0
    # the current spec's index of each case (a resumed row may come from a spec that ordered them otherwise)
    table = ordered(
        {**{k: v for k, v in journal.rows[c.case_id].items() if not k.startswith("_")}, "case": c.index} for c in cases
    )
    write_table(folder, table, spec.vary.varied_keys())
    return SweepOutcome(table, len(todo), len(cases) - len(todo), wall)


def _local(todo: list[Case], measures: Measures, workers: int) -> Iterator[dict[str, Any]]:
    """Rows as the workers finish them. The workers are spawned (a fresh interpreter each, nothing of the parent's
    state shared) and read the numba cache that `python -m tb_core.warmup` wrote: no worker compiles. A worker that
    dies (killed by the OS) breaks its pool: the cases it may have been running are run again one by one, each in a
    pool of its own, and one that kills its worker again is a row with the error; the others go on in a new pool."""
    remaining = list(todo)
    while remaining:
        suspects, remaining = yield from _pool_round(remaining, measures, workers)
        for case in suspects:
            lost, _ = yield from _pool_round([case], measures, 1)
            if lost:
                yield _died(case, measures)


def _pool_round(
    cases: list[Case], measures: Measures, workers: int
) -> Generator[dict[str, Any], None, tuple[list[Case], list[Case]]]:
    """Rows of `cases` on one pool; returns, if a worker died, (the cases that had started, those that had not),
    none of which has a row (every case, when no start was seen: each is then run alone)."""
    if not cases:
        return [], []
    with ProcessPoolExecutor(min(workers, len(cases)), mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(run_case, case, measures): case for case in cases}
        pending, started, broken = set(futures), set(), False
        try:
            while pending and not broken:
                started |= {f for f in pending if f.running()}
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    if isinstance(future.exception(), BrokenProcessPool):
                        broken = True
                    else:
                        yield future.result()
        except BaseException:  # interrupted (Ctrl-C): drop what has not started, the journal keeps what finished
            for future in pending:
                future.cancel()
            raise
    if not broken:
        return [], []
    lost = [f for f in futures if isinstance(f.exception(), BrokenProcessPool)]
    for future in pending - set(lost):  # finished while the pool broke
        yield future.result()
    log.warning("a worker process died: %d cases to run again", len(lost))
    suspects = [futures[f] for f in lost if f in started] or [futures[f] for f in lost]
    return suspects, [futures[f] for f in lost if futures[f] not in suspects]


def _died(case: Case, measures: Measures) -> dict[str, Any]:
    """The row of a case whose worker process died under it twice (killed by the OS: out of memory, a signal)."""
    row = {"case": case.index, "case_id": case.case_id, "scenario": case.scenario, **case.values}
    error = "the worker process running it died, twice (killed by the OS: out of memory, a signal?)"
    return row | {MEASURES: measures.measures_id, "wall_time": math.nan, "status": ERROR, "error": error}


def _connect_ray(address: str) -> Any:
    """The ray module, connected to the cluster at `address` ("local": a cluster of this process's own, which runs
    this process's code and scenario folders). Every node of a cluster needs tb-demo
    installed (the same version). A ClusterError says why not."""
    try:
        import ray
    except ImportError:
        raise ClusterError(f"--ray needs the ray package: {RAY_HINT}") from None
    env = {scenarios.EXTRA_DIRS_ENV: os.environ.get(scenarios.EXTRA_DIRS_ENV, "")}
    if address == "local":
        # this process's tb_core (a checkout's or a worktree's) rather than whichever one the workers would import
        source = str(Path(tb_core.__file__).resolve().parents[1])
        env["PYTHONPATH"] = os.pathsep.join(p for p in (source, os.environ.get("PYTHONPATH", "")) if p)
    try:
        ray.init(
            address=None if address == "local" else address,
            runtime_env={"env_vars": env},
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
    except (ConnectionError, ValueError) as exc:
        raise ClusterError(f"--ray {address}: {exc}") from None
    return ray


def _on_ray(todo: list[Case], measures: Measures, ray: Any) -> Iterator[dict[str, Any]]:
    """Rows as Ray's tasks finish them: one task per case, one CPU each; disconnects at the end."""
    try:
        task = ray.remote(num_cpus=1)(run_case)
        pending = [task.remote(case, measures) for case in todo]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        ray.shutdown()
