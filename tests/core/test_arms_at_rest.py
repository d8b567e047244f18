"""An arm left at its own target stands still: what a person sees first of every arm-teleop scenario."""

from __future__ import annotations

import numpy as np
import pytest

from tb_core.scenario import files as scenarios

ARM_SCENARIOS = ["panda-teleop", "ur5-teleop", "xarm7-teleop", "z1-teleop"]
SETTLE_S = 6.0  # s from reset before the arm is judged
STILL = 1e-3  # rad/s: a joint slower than this is still to the eye


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["tpm-paper", "set-based"])
@pytest.mark.parametrize("name", ARM_SCENARIOS)
def test_an_arm_at_its_own_target_comes_to_rest(name: str, controller: str) -> None:
    """The scenario as shipped, nothing touched: SETTLE_S after reset every joint is slower than STILL over the
    next second, the EE stays on its target (1 mm) and the state reads one critical pair throughout (the page's
    distance label does not jump between two links)."""
    sim = scenarios.load(name)
    sim.set_params({"controller": controller})
    for _ in range(round(SETTLE_S / sim.dt)):
        sim.step()
    peak, critical = 0.0, set()
    for i in range(round(1.0 / sim.dt)):
        sim.step()
        peak = max(peak, float(np.abs(sim.v).max()))
        if i % 50 == 0:
            status = sim.status()
            critical.add(status.active_cp)
            assert np.linalg.norm(status.ee_position - status.target_position) < 1e-3
    assert peak < STILL, f"{name} {controller}: a joint still moves at {peak:.3g} rad/s"
    assert len(critical) == 1, f"{name} {controller}: the critical point changes among {sorted(critical)}"


@pytest.mark.parametrize("distances", [2, 3])
def test_the_retreat_speed_reads_the_critical_pairs_row_with_several_distances(distances: int) -> None:
    """The TPM on the Z1 with several distances, whose relaxed avoidance has a row per pair (the critical pair's
    first, not the 3-D form's three rows of J_c): reading the state raises nothing, and its retreat speed is finite
    and at most the critical row's bound sum_i |J_n,i| qdot_max,i."""
    sim = scenarios.load("z1-teleop")
    sim.set_params({"controller": "tpm-paper", "distances": distances})
    rows = 0
    for _ in range(400):
        sim.step()
        status = sim.status()
        report = sim.last
        assert report is not None
        avoidance = report.evaluations.get("avoidance")
        if avoidance is None or status.active_cp < 0:
            continue
        rows = max(rows, avoidance.jacobian.shape[0])
        J_n = avoidance.jacobian[0]
        bound = float(np.abs(J_n) @ sim.controller.saturation.velocity)  # type: ignore[union-attr]
        assert np.isfinite(status.retreat_speed) and status.retreat_speed <= bound + 1e-12
    assert rows > 1, "no step had more than one pair's row: the case is not exercised"
