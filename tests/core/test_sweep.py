"""Parameter studies (`tb_core.sweep`): a spec's expansion, the figures of merit, rows of refused and faulting runs,
resuming from the journal, and the same table on local workers and on Ray."""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tb_core.scenario import files as scenarios
from tb_core.scenario.assets import assets_dir
from tb_core.sweep import merits
from tb_core.sweep.expansion import expand
from tb_core.sweep.merits import RunTrace
from tb_core.sweep.results import JOURNAL, Journal, read_table
from tb_core.sweep.runner import run_sweep
from tb_core.sweep.spec import SweepSpec, load_spec

GAIN = "controllers.set-based.stack.ee.gains.k"
LOWER = "controllers.set-based.stack.sigma_a.lower"


def _spec(**fields: Any) -> SweepSpec:
    return SweepSpec.model_validate({"name": "t", "scenarios": ["usm-case1"], **fields})


def _bits(rows: list[dict[str, Any]]) -> list[dict[str, str]]:
    """Rows but their wall times, each value as its repr: equal floats to the bit, NaN equal to NaN."""
    return [{k: repr(v) for k, v in r.items() if k != "wall_time"} for r in rows]


def test_blocks_expand_to_their_product_scenario_by_scenario() -> None:
    """A grid of 3 x 2, a zip of 2 and 4 random samples over two scenarios are 2 x 6 x 2 x 4 = 96 cases, each with
    every varied key; the zip lists advance together and the grid's last key varies fastest."""
    spec = _spec(
        scenarios=["usm-case1", "usm-case2"],
        set={"dt": 0.02},
        vary={
            "grid": {"a": [1, 2, 3], "b": [True, False]},
            "zip": {"c": [0.1, 0.2], "d": ["x", "y"]},
            "random": {"seed": 7, "samples": 4, "keys": {"e": {"low": 0.0, "high": 1.0}}},
        },
    )
    cases = expand(spec)
    assert len(cases) == 96
    assert [c.index for c in cases] == list(range(96))
    assert [c.scenario for c in cases] == ["usm-case1"] * 48 + ["usm-case2"] * 48
    assert all(set(c.values) == {"a", "b", "c", "d", "e"} and c.fixed == {"dt": 0.02} for c in cases)
    assert {(c.values["c"], c.values["d"]) for c in cases} == {(0.1, "x"), (0.2, "y")}
    assert [(c.values["a"], c.values["b"]) for c in cases[: 2 * 8 : 8]] == [(1, True), (1, False)]
    assert len({c.case_id for c in cases}) == 96
    assert cases[0].overrides()[0] == "dt=0.02" and "b=true" in cases[0].overrides()


def test_random_samples_are_the_seeds_and_within_their_ranges() -> None:
    """The same seed draws the same cases (to the bit), another seed others; uniform, log-uniform and integer draws
    stay in [low, high), and explicit cases multiply the samples."""

    def drawn(seed: int) -> list[dict[str, Any]]:
        keys = {
            "u": {"low": -1.0, "high": 1.0},
            "g": {"low": 1e-3, "high": 1e3, "log": True},
            "n": {"low": 1, "high": 5, "integer": True},
        }
        spec = _spec(vary={"random": {"seed": seed, "samples": 50, "keys": keys}, "cases": [{"k": 1}, {"k": 2}]})
        return [c.values for c in expand(spec)]

    first, again, other = drawn(3), drawn(3), drawn(4)
    assert len(first) == 100 and first == again and first != other
    assert all(-1.0 <= v["u"] < 1.0 and 1e-3 <= v["g"] < 1e3 and v["n"] in (1, 2, 3, 4) for v in first)
    assert all(type(v["n"]) is int for v in first)
    assert min(v["g"] for v in first) < 1e-1 and max(v["g"] for v in first) > 10  # log-uniform spans the decades


def test_a_bad_spec_is_an_error_naming_the_bad_part(tmp_path: Path) -> None:
    """Zip lists of two lengths, a key varied twice, an unknown merit, an unknown field: each a ValueError that
    names it."""
    bad = [
        ({"vary": {"zip": {"a": [1, 2], "b": [1]}}}, "one length"),
        ({"vary": {"grid": {"a": [1]}, "cases": [{"a": 2}]}}, "'a'"),
        ({"merits": ["min_distance_typo"]}, "min_distance_typo"),
        ({"varry": {}}, "varry"),
        ({"vary": {"random": {"seed": 1, "samples": 2, "keys": {"a": {"low": 1.0, "high": 1.0}}}}}, "low < high"),
    ]
    for fields, named in bad:
        path = tmp_path / "bad.json"
        path.write_text(json.dumps({"name": "t", "scenarios": ["usm-case1"], **fields}))
        with pytest.raises(ValueError, match=named):
            load_spec(path)


def test_merits_of_a_hand_made_trace() -> None:
    """Each figure of merit of a five-row trace (dt 0.1) equals its value worked out by hand; those that need the
    robot and the obstacles' motions (a scene) are NaN without one."""
    nan = math.nan
    columns = {
        "t": np.array([0.0, 0.1, 0.2, 0.3, 0.4]),
        "qd1": np.array([0.0, 0.5, -2.0, 0.1, 0.0]),
        "qd2": np.array([0.0, 0.3, 1.0, 0.0, 0.0]),
        "qdd1": np.array([0.0, 5.0, -25.0, 21.0, -1.0]),
        "qdd2": np.array([0.0, 3.0, 7.0, -10.0, 0.0]),
        "e_norm": np.array([0.3, 0.1, 0.02, 0.005, 0.004]),
        "d_minimal": np.array([nan, 0.12, 0.04, 0.03, 0.08]),
        "d_ee": np.array([0.5, 0.4, 0.3, 0.35, 0.45]),
        "mode": np.array([0.0, 1.0, 1.0, 0.0, 0.0]),
        "ca_priority": np.array([0.0, 1.0, 2.0, 2.0, 2.0]),
        "manipulability": np.array([0.9, 0.7, nan, 0.6, 0.8]),
        "sigma_frozen": np.array([0.0, 1.0, 1.0, 1.0, 0.0]),
        "d_ruler": np.array([0.2, 0.1, 0.04, 0.046, 0.03]),
    }
    run = RunTrace(columns, dt=0.1, eps1=0.05, eps2=0.15, faults=2, settle_tolerance=0.01, set_based=("sigma",))
    got = merits.evaluate(run, list(merits.MERITS), {"e_norm": ["min", "max", "mean", "final"], "absent": ["max"]})
    expected = {
        "min_critical_distance": 0.03,
        "time_below_eps1": 0.2,  # 0.04 and 0.03
        "min_ee_distance": 0.3,
        "peak_ee_error": 0.3,
        "rms_ee_error": math.sqrt((0.09 + 0.01 + 0.0004 + 0.000025 + 0.000016) / 5),
        "settle_time": 0.3,  # within 1 cm from the fourth row on
        "peak_joint_speed": 2.0,
        "peak_joint_acceleration": 25.0,
        "mode_switches_per_second": 2 / 0.5,
        "placement_switches_per_second": 2 / 0.5,
        "time_frozen.sigma": 0.3,
        "min_manipulability": 0.6,
        "faults": 2.0,
        "e_norm.min": 0.004,
        "e_norm.max": 0.3,
        "e_norm.mean": (0.3 + 0.1 + 0.02 + 0.005 + 0.004) / 5,
        "e_norm.final": 0.004,
        "min_ruler_distance": 0.03,
        "time_below_eps1_margin": 0.2,  # 0.04 and 0.03 below 0.045
    }
    scene_merits = {"starts_within_eps1", "fixed_end", "escape_speed_exceeded"}  # NaN: no scene
    assert set(got) == {*expected, *scene_merits, "absent.max"} and math.isnan(got["absent.max"])
    assert all(math.isnan(got[name]) for name in scene_merits)
    for name, value in expected.items():
        assert got[name] == pytest.approx(value, rel=1e-12, abs=1e-15), name


def test_merits_a_trace_cannot_give_are_nan() -> None:
    """A planar trace (no distances, no joint rates recorded) gives NaN distances, joint rates from its q's steps,
    and a run that never settles a NaN settle time."""
    columns = {
        "t": np.array([0.0, 0.5, 1.0]),
        "q1": np.array([0.0, 0.25, 1.0]),
        "e_pos": np.array([0.5, 0.2, 0.3]),
        "mode": np.array([0.0, 0.0, 0.0]),
    }
    run = RunTrace(columns, dt=0.5)
    assert math.isnan(merits.min_critical_distance(run)) and math.isnan(merits.time_below_eps1(run))
    assert merits.peak_joint_speed(run) == 1.5  # (1.0 - 0.25) / 0.5
    assert merits.peak_joint_acceleration(run) == 2.0  # (1.5 - 0.5) / 0.5
    assert math.isnan(merits.settle_time(run)) and merits.mode_switches_per_second(run) == 0.0


def test_a_refused_override_and_a_faulting_run_are_rows(tmp_path: Path) -> None:
    """Of four cases, an unknown key and a negative dt are `refused` rows naming them, a gain that makes the state
    overflow is a `faulted` row with its fault count and first fault, and a sound case beside them is `ok` with
    finite merits: the bad ones stop nothing."""
    spec = _spec(
        duration=4.0,
        vary={"cases": [{GAIN: 1.0}, {"no.such.key": 1.0}, {"dt": -1.0}, {GAIN: 1000.0}]},
        merits=["peak_ee_error", "faults", "min_manipulability"],
    )
    outcome = run_sweep(spec, tmp_path, workers=0, progress=False)
    ok, unknown, negative, faulted = outcome.rows
    assert ok["status"] == "ok" and ok["error"] is None and ok["faults"] == 0.0
    assert math.isfinite(ok["peak_ee_error"]) and ok["min_manipulability"] > 0.0
    assert unknown["status"] == "refused" and "no.such.key" in unknown["error"]
    assert negative["status"] == "refused" and "dt" in negative["error"] and "-1.0" in negative["error"]
    assert faulted["status"] == "faulted" and faulted["faults"] > 0 and "FloatingPointError" in faulted["error"]
    table = read_table(tmp_path)
    assert [r["status"] for r in table] == ["ok", "refused", "refused", "faulted"]
    assert math.isnan(table[1]["peak_ee_error"])


def test_an_interrupted_sweep_runs_only_its_missing_cases(tmp_path: Path) -> None:
    """A journal holding two of five cases' rows (and the half line a killed sweep was writing) is resumed: the
    three missing cases run, the two kept rows are the journal's own (their wall times unchanged), and the table is
    the same as that of a sweep run in one go, but for the wall times. A spec that measures more runs them all
    again."""
    spec = _spec(duration=1.0, vary={"grid": {LOWER: [0.3, 0.4, 0.5, 0.6, 0.7]}}, merits=["min_manipulability"])
    whole = run_sweep(spec, tmp_path / "whole", workers=0, progress=False)
    folder = tmp_path / "resumed"
    folder.mkdir()
    lines = (tmp_path / "whole" / JOURNAL).read_text().splitlines()
    kept = [json.loads(line) for line in lines[:2]]
    (folder / JOURNAL).write_text("\n".join(lines[:2]) + "\n" + lines[2][:25])
    outcome = run_sweep(spec, folder, workers=0, progress=False)
    assert (outcome.ran, outcome.reused) == (3, 2)
    by_id = {r["case_id"]: r for r in outcome.rows}
    for row in kept:
        assert by_id[row["case_id"]]["wall_time"] == row["wall_time"]
    assert _bits(outcome.rows) == _bits(whole.rows)
    assert len(Journal(folder).rows) == 5
    again = run_sweep(spec, folder, workers=0, progress=False)
    assert (again.ran, again.reused) == (0, 5)
    measured = spec.model_copy(update={"merits": ["min_manipulability", "faults"]})
    remeasured = run_sweep(measured, folder, workers=0, progress=False)
    assert (remeasured.ran, remeasured.reused) == (5, 0) and all(r["faults"] == 0.0 for r in remeasured.rows)


def test_traces_are_kept_only_when_asked(tmp_path: Path) -> None:
    """--keep-traces writes each run's trace as traces/CASE_ID.csv, the rows the simulation records; without it,
    no trace is written."""
    spec = _spec(duration=0.5, vary={"grid": {LOWER: [0.3, 0.5]}}, merits=["faults"])
    run_sweep(spec, tmp_path / "without", workers=0, progress=False)
    assert not (tmp_path / "without" / "traces").exists()
    kept = run_sweep(spec, tmp_path / "with", workers=0, progress=False, keep_traces=True)
    for row in kept.rows:
        text = (tmp_path / "with" / "traces" / f"{row['case_id']}.csv").read_text()
        assert text.startswith("t,") and len(text.splitlines()) == 1 + 51  # header + rows t = 0, 0.01, ..., 0.5


def test_the_shipped_specs_load_and_their_scenarios_take_every_varied_key() -> None:
    """Every spec in assets/sweeps parses, names known scenarios, and the first and last of its cases are
    overrides the scenario accepts (a typo in a shipped study's key would otherwise make every row refused)."""
    paths = sorted((assets_dir() / "sweeps").glob("*.json"))
    assert len(paths) >= 2
    for path in paths:
        spec = load_spec(path)
        cases = expand(spec)
        for case in (cases[0], cases[-1]):
            scenarios.apply_overrides(scenarios.load_config(case.scenario), case.overrides())


@pytest.mark.slow
def test_local_workers_and_ray_give_the_same_table_to_the_bit(tmp_path: Path) -> None:
    """The same spec (two deterministic scenarios, a refused case) run by two local workers and on a Ray cluster
    started here gives equal tables, every number to the last bit (NaN where NaN), but the wall times."""
    # no skip without ray: the test extra installs it (tb-demo[sweep]), and a missing ray fails here, naming it
    spec = SweepSpec.model_validate(
        {
            "name": "t",
            "scenarios": ["usm-case4", "lwr-ellipse"],
            "duration": 0.3,
            "vary": {"cases": [{"dt": 0.01}, {"dt": 0.002}, {"dt": -1.0}]},
            "merits": list(merits.MERITS),
            "columns": {"manipulability": ["mean", "final"]},
        }
    )
    local = run_sweep(spec, tmp_path / "local", workers=2, progress=False)
    on_ray = run_sweep(spec, tmp_path / "ray", ray="local", progress=False)
    assert [r["status"] for r in local.rows] == ["ok", "ok", "refused"] * 2
    assert _bits(read_table(tmp_path / "ray")) == _bits(read_table(tmp_path / "local"))
    assert _bits(on_ray.rows) == _bits(local.rows)


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_leaves_every_row_as_an_undisturbed_sweep(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A local worker killed by a signal (as the OS kills one out of memory) breaks its pool; the sweep goes on: it
    ends normally, and every case has its row, the same to the bit as in a sweep run in this process."""
    spec = _spec(duration=20.0, vary={"grid": {LOWER: [0.3, 0.4, 0.5, 0.6]}}, merits=["min_manipulability"])
    alone = run_sweep(spec, tmp_path / "alone", workers=0, progress=False)
    outcome: list[Any] = []
    sweep = threading.Thread(target=lambda: outcome.append(run_sweep(spec, tmp_path / "killed", 2, progress=False)))
    sweep.start()
    deadline = time.monotonic() + 300.0
    while not (tmp_path / "killed" / JOURNAL).exists() and time.monotonic() < deadline:
        time.sleep(0.05)  # a first row: the workers are running cases
    workers = multiprocessing.active_children()
    assert workers, "no worker process to kill"
    os.kill(workers[0].pid, signal.SIGKILL)  # type: ignore[arg-type]
    sweep.join(600.0)
    assert outcome, "the sweep did not end"
    assert "a worker process died" in caplog.text
    assert _bits(outcome[0].rows) == _bits(alone.rows)
