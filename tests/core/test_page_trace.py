"""The live scenarios' traces hold what a replay needs: the target, the pointing direction, the obstacles, and the
EE distance and manipulability on every row (issue 14, item 6)."""

from __future__ import annotations

import numpy as np

from tb_core.scenario import files as scenarios


def test_lwr_teleop_trace_records_the_viewer_inputs() -> None:
    """On every row of lwr-teleop: finite manipulability and EE distance, the target and pointing direction the
    controller used, and each obstacle's centre and radius (NaN in the unused slots), also after live edits."""
    sim = scenarios.load("lwr-teleop")
    sim.run(20)
    sim.set_target([0.25, 0.55, 0.2], direction=[0.0, 1.0, 0.0])
    sim.move_obstacle(sim.obstacle_list()[0]["id"], np.array([0.1, 0.45, 0.1]), 0.04)
    sim.run(20)
    tr = sim.trace
    for column in ("manipulability", "d_ee", "target_x", "dir_x", "obs1_x", "obs3_r"):
        assert np.all(np.isfinite(tr.column(column))), column
    assert np.all(np.isnan(tr.column("obs4_x")))
    np.testing.assert_allclose([tr.column(c)[-1] for c in ("target_x", "target_y", "target_z")], [0.25, 0.55, 0.2])
    np.testing.assert_allclose([tr.column(c)[-1] for c in ("dir_x", "dir_y", "dir_z")], [0.0, 1.0, 0.0])
    np.testing.assert_allclose(
        [tr.column(c)[-1] for c in ("obs1_x", "obs1_y", "obs1_z", "obs1_r")], [0.1, 0.45, 0.1, 0.04]
    )
    np.testing.assert_allclose(tr.column("target_x")[:20], 0.2)


def test_usm_teleop_trace_records_the_target() -> None:
    """usm-teleop's trace records the planar target (x, y, heading) the controller used on each row."""
    sim = scenarios.load("usm-teleop")
    sim.run(5)
    sim.set_target([2.0, 2.5], heading=0.3)
    sim.run(5)
    last = [sim.trace.column(c)[-1] for c in ("target_x", "target_y", "target_heading")]
    np.testing.assert_allclose(last, [2.0, 2.5, 0.3])
