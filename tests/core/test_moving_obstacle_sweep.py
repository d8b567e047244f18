"""The moving-obstacle study as a sweep (issue 25, item 5): scenario obstacle motions, whole-list overrides, the
ruler's trace column and merits, and the spec against bench/avoidance.py's own runs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench import avoidance, avoidance_sweep
from tb_core.robot.papers import load_robot
from tb_core.scenario import files as scenarios
from tb_core.scenario import schema as cfg
from tb_core.scenario.obstacle_motion import approach_point, moves_of
from tb_core.sweep.case_run import Measures, run_case
from tb_core.sweep.expansion import expand
from tb_core.sweep.merits import RunTrace, min_critical_distance, min_ruler_distance, time_below_eps1_margin
from tb_core.sweep.spec import SweepSpec, load_spec

APPROACH = {"kind": "approach", "onto": [{"frame": "joint4"}], "direction": [1, 1, 0], "distance": 0.35, "speed": 0.3}


def _case(spec: SweepSpec, scenario: str, **values: object) -> object:
    """The one case of the spec with these scenario and values."""
    found = [c for c in expand(spec) if c.scenario == scenario and all(c.values[k] == v for k, v in values.items())]
    assert len(found) == 1, found
    return found[0]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("controller", "direction", "point"), [("set-based", [1, 1, 0], "elbow"), ("tpm-paper", [0, 1, 0], "ee")]
)
def test_a_case_of_the_spec_is_the_bench_run_to_the_bit(controller: str, direction: list[int], point: str) -> None:
    """One case of assets/sweeps/moving-obstacles.json run by the sweep (the sphere moved by the scenario's motion,
    the ruler a trace column, the rules merit functions) and the same case by bench/avoidance.py's run_case (the
    sphere moved by hand with move_obstacle, its own ruler calls): the same minimum distance to the bit, and the same
    left-out and infeasibility verdicts."""
    spec = load_spec("moving-obstacles")
    case = _case(
        spec,
        "lwr-teleop",
        controller=controller,
        **{"obstacles.0.motion.direction": direction, "obstacles.0.motion.speed": 0.5, "tag.point": point},
    )
    measures = Measures(tuple(spec.merits), (), spec.settle_tolerance)
    row = run_case(case, measures)  # type: ignore[arg-type]
    bench = avoidance.run_case("lwr-teleop", controller, point, tuple(map(float, direction)), 0.5)
    assert row["status"] == "ok", row["error"]
    assert not bench["left_out"] and row["starts_within_eps1"] == 0.0
    assert row["min_ruler_distance"] == bench["min_distance"]
    assert row["fixed_end"] == float("fixed end" in bench["infeasible"])
    assert row["escape_speed_exceeded"] == float("escape speed" in bench["infeasible"])
    assert row["faults"] == bench["faults"]


def test_an_approach_ends_on_its_point_in_moves_of_a_drag() -> None:
    """An approach's moves: one every move period from t = 0, each speed x period further along -direction from the
    start (distance away from the point), the last exactly on the point; the velocity is -speed u until the period
    of the last move, then 0."""
    robot, _ = load_robot("lwr")
    q0 = np.full(robot.nq, 0.3)
    motion = cfg.parse(cfg.ApproachMotion, APPROACH)
    moves = moves_of(motion, robot, q0, 0.001)
    point = approach_point(motion, robot, q0)
    u = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    assert np.allclose(moves.start, point + 0.35 * u, atol=1e-15)
    assert list(moves.steps) == [10 * j for j in range(len(moves.steps))]
    assert len(moves.steps) == math.ceil(0.35 / 0.003 - 1e-9)
    gaps = np.linalg.norm(np.diff(np.vstack((moves.start, moves.positions)), axis=0), axis=1)
    assert np.allclose(gaps[:-1], 0.003) and gaps[-1] <= 0.003 + 1e-12
    assert np.allclose(moves.positions[-1], point, atol=1e-15)
    assert np.allclose(moves.velocity(0), -0.3 * u) and np.allclose(moves.velocity(int(moves.steps[-2]) + 9), -0.3 * u)
    assert not moves.velocity(int(moves.steps[-1])).any() and not moves.velocity(10**6).any()


def test_bad_motions_are_refused_by_name() -> None:
    """An obstacle with both a position and a motion, neither, a zero direction, decreasing waypoint times and a
    move period that is no whole number of steps are each an error naming the bad part."""
    with pytest.raises(ValueError, match="position or a motion"):
        cfg.parse(cfg.ObstacleConfig, {"position": [0, 0, 1], "motion": APPROACH})
    with pytest.raises(ValueError, match="position or a motion"):
        cfg.parse(cfg.ObstacleConfig, {"radius": 0.1})
    with pytest.raises(ValueError, match="non-zero"):
        cfg.parse(cfg.ApproachMotion, {**APPROACH, "direction": [0, 0, 0]})
    with pytest.raises(ValueError, match="increasing"):
        cfg.parse(cfg.WaypointsMotion, {"kind": "waypoints", "waypoints": [[1, 0, 0, 0], [0.5, 1, 0, 0]]})
    robot, _ = load_robot("lwr")
    with pytest.raises(ValueError, match="move_period"):
        moves_of(cfg.parse(cfg.ApproachMotion, {**APPROACH, "move_period": 0.0105}), robot, np.zeros(robot.nq), 0.001)
    with pytest.raises(ValueError, match="unknown frame 'elbow'"):
        moves_of(cfg.parse(cfg.ApproachMotion, {**APPROACH, "onto": [{"frame": "elbow"}]}), robot, np.zeros(7), 0.001)


def test_waypoints_are_followed_linearly_and_held_at_the_last() -> None:
    """Waypoints: each move puts the sphere where the polyline is at the end of the coming period, the last one on
    the last waypoint; before the first waypoint's time it is at the first one."""
    motion = cfg.parse(
        cfg.WaypointsMotion,
        {"kind": "waypoints", "waypoints": [[0.02, 0, 0, 0], [0.06, 0.4, 0, 0]], "move_period": 0.01},
    )
    moves = moves_of(motion, load_robot("lwr")[0], np.zeros(7), 0.001)
    assert list(moves.steps) == [0, 10, 20, 30, 40, 50]
    assert np.allclose(moves.positions[:, 0], [0.0, 0.0, 0.1, 0.2, 0.3, 0.4]) and not moves.positions[:, 1:].any()
    assert np.allclose(moves.velocity(25), [10.0, 0, 0]) and not moves.velocity(60).any()


def test_overrides_replace_lists_and_set_keys_a_file_leaves_out() -> None:
    """`--set obstacles=[...]` replaces the scenario's list whole (and `[]` empties it), the keys the new list brings
    can be set after it, a top-level key the file leaves at its default (`ruler`) can be set, and bad JSON or an
    unknown key is an error naming the key; the config given is left as it was."""
    config = scenarios.load_config("lwr-teleop")
    before = json.dumps(config, sort_keys=True)
    out = scenarios.apply_overrides(
        config, ["obstacles=" + json.dumps([{"radius": 0.03, "motion": APPROACH}]), "obstacles.0.motion.speed=0.5"]
    )
    assert out["obstacles"] == [{"radius": 0.03, "motion": {**APPROACH, "speed": 0.5}}]
    assert scenarios.apply_overrides(config, ["obstacles=[]"])["obstacles"] == []
    assert scenarios.apply_overrides(config, ["ruler=true"])["ruler"] is True
    direction = scenarios.apply_overrides(out, ["obstacles.0.motion.direction=[0, 0, 1]"])
    assert direction["obstacles"][0]["motion"]["direction"] == [0, 0, 1]
    with pytest.raises(ValueError, match="obstacles: not JSON"):
        scenarios.apply_overrides(config, ["obstacles=[{"])
    with pytest.raises(ValueError, match="unknown key 'obstacle'"):
        scenarios.apply_overrides(config, ["obstacle=[]"])
    assert json.dumps(config, sort_keys=True) == before


def test_a_scenario_key_restricts_its_cases_and_tags_are_columns_only() -> None:
    """A case naming `scenario` runs on that scenario only; a `tag.` key is in the case's values (a table column)
    but not in its overrides; the shipped specs count what the bench runs (1404 sphere runs, 72 for --quick) and
    name only the scenarios they list."""
    spec = SweepSpec.model_validate(
        {
            "name": "t",
            "scenarios": ["a", "b"],
            "vary": {
                "grid": {"x": [1, 2]},
                "cases": [{"scenario": "a", "tag.p": "one", "y": [1]}, {"scenario": "b", "y": {"k": 2}}],
            },
        }
    )
    cases = expand(spec)
    assert [(c.scenario, c.values["x"]) for c in cases] == [("a", 1), ("a", 2), ("b", 1), ("b", 2)]
    assert cases[0].overrides() == ["x=1", "y=[1]"] and cases[0].values["tag.p"] == "one"
    assert cases[2].overrides() == ["x=1", 'y={"k": 2}']
    assert spec.vary.varied_keys() == ["x", "tag.p", "y"]
    with pytest.raises(ValueError, match="scenario 'c'"):
        SweepSpec.model_validate({"name": "t", "scenarios": ["a"], "vary": {"cases": [{"scenario": "c"}]}})
    assert len(expand(load_spec("moving-obstacles"))) == 3 * 2 * 26 * 3 * 3
    assert len(expand(load_spec("moving-obstacles-quick"))) == 72


def test_ruler_merits_of_a_hand_made_trace() -> None:
    """min_ruler_distance is the column's smallest value, time_below_eps1_margin counts the rows below eps1 - 5 mm
    times dt, both NaN without the column; min_critical_distance is +inf when d_minimal never came below eps2 and
    NaN without an avoidance task."""
    d = np.array([0.2, 0.06, 0.044, 0.046, 0.03, 0.1])
    run = RunTrace(columns={"t": np.arange(6) * 0.01, "d_ruler": d}, dt=0.01, eps1=0.05, eps2=0.15)
    assert min_ruler_distance(run) == 0.03
    assert time_below_eps1_margin(run) == pytest.approx(0.02)
    bare = RunTrace(
        columns={"t": np.arange(6) * 0.01, "d_minimal": np.full(6, math.nan)}, dt=0.01, eps1=0.05, eps2=0.15
    )
    assert math.isnan(min_ruler_distance(bare)) and math.isnan(time_below_eps1_margin(bare))
    assert min_critical_distance(bare) == math.inf
    assert math.isnan(min_critical_distance(RunTrace(columns=bare.columns, dt=0.01)))


def test_a_sweep_row_reads_as_the_bench_record_of_the_run() -> None:
    """bench/avoidance_sweep.py's record of a sweep row: a run starting within eps1 is left out, as the bench leaves
    it; another has the ruler's minimum, its verdicts against eps1 - 5 mm and 0, and the rules flagged 1 as the
    bench names them."""
    row = {
        "scenario": "ur5-teleop",
        "controller": "tpm-paper",
        "tag.point": "ee",
        "obstacles.0.motion.direction": "[1, 1, 0]",
        "obstacles.0.motion.speed": 0.3,
        "threshold.eps1": 0.05,
        "starts_within_eps1": 0.0,
        "min_ruler_distance": -0.001,
        "fixed_end": 1.0,
        "escape_speed_exceeded": 0.0,
        "peak_joint_speed": 1.5,
        "peak_joint_acceleration": 10.0,
        "peak_ee_error": 0.2,
        "faults": 0.0,
    }
    got = avoidance_sweep.record(row)
    assert got["direction"] == [1, 1, 0] and got["speed"] == 0.3 and not got["left_out"]
    assert got["below_eps1_margin"] and got["inside_link"] and got["infeasible"] == ["fixed end"]
    assert avoidance_sweep.record(row | {"starts_within_eps1": 1.0})["left_out"]
