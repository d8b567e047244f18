"""The papers' claims, checked on the traces of the headless scenarios."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from tb_core.scenario import files as scenarios
from tb_core.scenario.trace import Trace

SIGMA_A, SIGMA_B = 0.4, 0.8
HOLDS = (0.0, 15.0, 30.0, 45.0, 60.0)


@pytest.fixture(scope="module")
def usm() -> dict[int, Trace]:
    """The four cases of the set-based paper, 60 s each."""
    out = {}
    for case in (1, 2, 3, 4):
        sim = scenarios.load(f"usm-case{case}")
        out[case] = sim.run()
    return out


@pytest.fixture(scope="module")
def lwr_ellipse() -> Trace:
    return scenarios.load("lwr-ellipse").run()


def _runs_below(x: np.ndarray, bound: float) -> list[tuple[int, int]]:
    """(first, last) row of every maximal run of rows with x < bound."""
    below = np.concatenate(([0], (x < bound).astype(int), [0]))
    edges = np.flatnonzero(np.diff(below))
    return [(a, b - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def test_usm_rows_and_columns(usm: dict[int, Trace]) -> None:
    """Rows t_k = k dt for k = 0..6000 with the columns the issue names."""
    needed = (
        "t",
        "x_b",
        "y_b",
        "psi_b",
        "q1",
        "q2",
        "q3",
        "q4",
        "x_e",
        "y_e",
        "psi_e",
        "e_pos",
        "e_heading",
        "manipulability",
        "mode",
        "mode_switches",
    )
    for tr in usm.values():
        assert tr.n_rows == 6001
        assert set(needed) <= set(tr.columns)
        np.testing.assert_allclose(tr.column("t"), np.arange(6001) * 0.01, atol=1e-12)
        assert tr.column("manipulability")[0] == pytest.approx(1.376, abs=5e-4)


def test_usm_case1_reaches_the_singularity(usm: dict[int, Trace]) -> None:
    """Without a set-based task the arm stretches out: manipulability comes close to zero (set-based paper, Fig. 3a)."""
    sigma = usm[1].column("manipulability")
    assert sigma.min() < 0.01
    assert np.all(usm[1].column("mode") == 0)


@pytest.mark.parametrize("case", [3, 4])
def test_usm_high_priority_bound_never_crossed_by_more_than_a_step(usm: dict[int, Trace], case: int) -> None:
    """With sigma_a >= 0.4 at the top, every dip below 0.4 starts from at or above the bound, sigma_a is frozen on
    entering it, and sigma never decreases while below: so a dip is one explicit-Euler step of dt |J_sigma zeta|
    deep, never more (set-based paper, Figs. 4a and 5)."""
    tr = usm[case]
    sigma, frozen = tr.column("manipulability"), tr.column("sigma_a_frozen")
    runs = _runs_below(sigma, SIGMA_A)
    assert runs, "the scenario is meant to reach the bound"
    for first, last in runs:
        assert sigma[first - 1] >= SIGMA_A
        assert frozen[first] == 1
        assert np.all(np.diff(sigma[first : last + 1]) >= -1e-12)


def test_usm_case2_low_priority_task_raises_manipulability(usm: dict[int, Trace]) -> None:
    """The low-priority sigma_b task activates below 0.8 and keeps the arm away from the singularity that case 1
    reaches (set-based paper, Fig. 3b), with frequent mode switches."""
    s1, s2 = usm[1].column("manipulability"), usm[2].column("manipulability")
    assert s2.min() > 10 * s1.min()
    assert np.any(usm[2].column("mode") == 1)
    assert usm[2].column("mode_switches")[-1] > 10


@pytest.mark.parametrize("case", [1, 2, 3, 4])
def test_usm_ee_errors_converge_in_every_hold(usm: dict[int, Trace], case: int) -> None:
    """In each 15 s hold the EE position and heading errors shrink by two orders of magnitude."""
    tr = usm[case]
    t, e_pos, e_head = tr.column("t"), tr.column("e_pos"), np.abs(tr.column("e_heading"))
    for start, end in itertools.pairwise(HOLDS):
        i0 = round(start / 0.01)
        i1 = round(end / 0.01) - 1
        assert t[i1] < end
        assert e_pos[i1] < 1e-2 * e_pos[i0] and e_pos[i1] < 5e-3
        assert e_head[i1] < 5e-3


def test_usm_case4_equals_case2_until_sigma_reaches_the_high_bound(usm: dict[int, Trace]) -> None:
    """sigma_a cannot freeze above 0.4, so case 4 takes case 2's modes and states until sigma first reaches 0.4
    (row k holds the state reached by then; its mode may differ)."""
    tr2, tr4 = usm[2], usm[4]
    k = int(np.flatnonzero(tr4.column("manipulability") <= SIGMA_A)[0])
    assert k > 100
    np.testing.assert_array_equal(tr4.data[:k], tr2.data[:k])
    state = [tr2.columns.index(c) for c in ("x_b", "y_b", "psi_b", "q1", "q2", "q3", "q4", "manipulability")]
    np.testing.assert_array_equal(tr4.data[k, state], tr2.data[k, state])


def test_usm_case3_equals_case1_until_its_first_freeze(usm: dict[int, Trace]) -> None:
    """Until sigma_a freezes, case 3 runs case 1's stack and its trace is the same."""
    tr1, tr3 = usm[1], usm[3]
    k = int(np.flatnonzero(tr3.column("sigma_a_frozen") == 1)[0])
    assert k > 100
    cols = [tr1.columns.index(c) for c in ("t", "x_b", "y_b", "psi_b", "q1", "q2", "q3", "q4", "manipulability")]
    np.testing.assert_array_equal(tr3.data[: k + 1, cols], tr1.data[: k + 1, cols])


def test_lwr_ellipse_meets_the_published_checkpoints(lwr_ellipse: Trace) -> None:
    """The authors' simulation, number for number: qdd at t = 0, q at t = 18.849 s, the smallest D_minimal and
    when, and the three periods of EE repulsion (issue text, from the published simulation)."""
    tr = lwr_ellipse
    assert tr.n_rows == 18850
    qdd0 = [tr.column(f"qdd{i}")[0] for i in range(1, 8)]
    np.testing.assert_allclose(
        qdd0, [2.8119947, -2.5495527, -1.6124943, -5.8692209, -5.3085865, -2.7443785, 0], atol=1e-7
    )
    assert tr.column("t")[-1] == pytest.approx(18.849)
    q_end = [tr.column(f"q{i}")[-1] for i in range(1, 8)]
    np.testing.assert_allclose(q_end, [1.076304, -0.734935, 0.552393, 1.180666, 1.311245, 1.626983, 0], atol=1e-6)
    d = tr.column("d_minimal")
    i = int(np.nanargmin(d))
    assert d[i] == pytest.approx(0.0518357, abs=1e-7)
    assert tr.column("t")[i] == pytest.approx(5.470, abs=1e-9)
    on = tr.column("ee_rep_active")
    edges = np.flatnonzero(np.diff(np.concatenate(([0], on, [0]))))
    t = tr.column("t")
    spans = [(round(t[a], 3), round(t[b - 1], 3)) for a, b in zip(edges[::2], edges[1::2], strict=True)]
    assert spans == [(4.860, 5.692), (11.143, 11.975), (17.426, 18.258)]


def test_lwr_ellipse_body_task_stays_lowest_and_body_clear(lwr_ellipse: Trace) -> None:
    """D_minimal stays above eps1 for the whole run, so Algorithm 1 keeps the avoidance task last (TPM paper,
    section IV-A.1 and Fig. 5b)."""
    d = lwr_ellipse.column("d_minimal")
    assert np.nanmin(d) > 0.05
    assert set(np.unique(lwr_ellipse.column("ca_priority"))) <= {0.0, 3.0}


def _stack_changes(tr: Trace) -> np.ndarray:
    """Steps k >= 1 where the stack differs from step k - 1 (avoidance placement or pointing in/out)."""
    prio, point = tr.column("ca_priority"), tr.column("point_active")
    change = np.zeros(tr.n_rows, dtype=bool)
    change[1:] = (np.diff(prio) != 0) | (np.diff(point) != 0)
    return np.flatnonzero(change)


def _velocity_jump(tr: Trace, k: np.ndarray) -> np.ndarray:
    """|qdot after step k - qdot before step k|, max over the joints."""
    qd = np.array([tr.column(f"qd{i}") for i in range(1, 8)]).T
    return np.abs(qd[k + 1] - qd[k]).max(axis=1)


def test_joint_velocities_jump_at_stack_changes_only_at_the_velocity_level(lwr_ellipse: Trace) -> None:
    """At the velocity level (TPM paper eq. 7) qdot jumps when the stack changes (Fig. 4a); at the acceleration
    level (eq. 14) it is continuous: its change per step is qddot dt (Fig. 4b)."""
    vel = scenarios.load("lwr-ellipse-velocity", ["duration=8"]).run()
    k_vel = _stack_changes(vel)
    k_acc = _stack_changes(lwr_ellipse)
    k_acc = k_acc[k_acc < vel.n_rows - 1]
    k_vel = k_vel[k_vel < vel.n_rows - 1]
    assert len(k_vel) > 0 and len(k_acc) > 0
    assert _velocity_jump(vel, k_vel).max() > 0.1
    assert _velocity_jump(lwr_ellipse, k_acc).max() < 0.01
    # both track the ellipse
    assert np.median(vel.column("e_norm")[2000:]) < 1e-3
    assert np.median(lwr_ellipse.column("e_norm")[2000:]) < 1e-3


def test_inequality_pointing_is_in_the_stack_less_and_costs_the_position_task_nothing() -> None:
    """With alpha_d = 35 deg the inequality pointing task (TPM paper eq. 21) is stacked only part of the time, the
    equality one (eq. 16) always, and the position error is no worse (Fig. 7)."""
    eq = scenarios.load("lwr-pointing-equality").run()
    ineq = scenarios.load("lwr-pointing-inequality").run()
    assert eq.column("point_active").mean() == 1.0
    assert ineq.column("point_active").mean() < 0.8
    after = slice(2000, None)
    assert np.max(ineq.column("e_norm")[after]) <= 1.05 * np.max(eq.column("e_norm")[after])
    assert np.median(ineq.column("e_norm")[after]) <= 1.05 * np.median(eq.column("e_norm")[after])
    # inside or on the cone whenever the inequality task is out of the stack
    alpha = ineq.column("alpha_deg")
    assert np.all(alpha[ineq.column("point_active") == 0] <= 35.0 + 1e-9)


@pytest.mark.parametrize("name", scenarios.scenario_names())
def test_every_scenario_file_loads_and_steps(name: str) -> None:
    """Every scenario file builds and runs a few steps with finite numbers in its trace."""
    sim = scenarios.load(name)
    for _ in range(5):
        row = sim.step()
    assert sim.trace.n_rows == 5
    np.testing.assert_array_equal(row, sim.trace.data[-1])
    assert all(math.isfinite(sim.trace.column(c)[-1]) for c in ("t", "q1"))
    sim.reset()
    assert sim.trace.n_rows == 0 and sim.t == 0.0


KP = "controllers.tpm-paper.stack.position.gains.kp"


def test_overrides_reject_unknown_keys_and_bad_values() -> None:
    """--set names the unknown key or the bad value and changes nothing else."""
    with pytest.raises(ValueError, match=r"unknown key 'controllers\.tpm-paper\.stack\.position\.gains\.kq'"):
        scenarios.load("lwr-ellipse", [KP.replace("kp", "kq") + "=3"])
    with pytest.raises(ValueError, match=r"gains\.kp must be a number"):
        scenarios.load("lwr-ellipse", [f"{KP}=fast"])
    with pytest.raises(ValueError, match="must be finite"):
        scenarios.load("lwr-ellipse", [f"{KP}=nan"])
    with pytest.raises(ValueError, match="key=value"):
        scenarios.load("lwr-ellipse", [KP])
    with pytest.raises(ValueError, match=r"stack\.0\.gains\.kp: Input should be less than or equal to 1000"):
        scenarios.load("lwr-ellipse", [f"{KP}=5000"])
    with pytest.raises(KeyError, match="unknown scenario"):
        scenarios.load("lwr-elipse")


def test_scenario_file_errors_name_the_json_path_and_value() -> None:
    """A bad value in a scenario file is reported with its JSON path and the value found there."""
    config = scenarios.load_config("usm-case3")
    config["schedule"]["setpoints"][1][2] = "x"
    with pytest.raises(ValueError, match=r"schedule\.setpoints\.1\.2: Input should be a valid number.*got 'x'"):
        scenarios.build(config)
    config = scenarios.load_config("lwr-teleop")
    config["controllers"]["set-based"]["stack"][1]["kind"] = "magic"
    with pytest.raises(ValueError, match=r"controllers\.set-based\.stack\.1.*'magic'"):
        scenarios.build(config)
    config = scenarios.load_config("lwr-teleop")
    config["controllers"]["tpm-paper"]["stack"].append(
        {"name": "manipulability", "kind": "manipulability", "frame": "dh7", "lower": 0.01}
    )
    with pytest.raises(ValueError, match="set-based tasks run at the velocity level"):
        scenarios.build(config)


def test_overrides_change_the_run() -> None:
    """An override of a number (a bound, a setpoint) reaches the simulation; stack items go by name or index."""
    sim = scenarios.load("usm-case3", ["controllers.set-based.stack.sigma_a.lower=0.9", "schedule.setpoints.0.1=2.0"])
    assert sim.controller.by_name["sigma_a"].set_based[0].lower == 0.9
    sim.step()
    assert sim.controller.by_name["ee"].task.desired[0] == 2.0
