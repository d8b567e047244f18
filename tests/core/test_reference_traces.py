"""Every scenario's trace equals the committed reference (`tests/reference/`, recorded by its `record.py`).

A refactor must not change what the papers show: joint positions and every other continuous column within 1e-9
(1e-9 rad for an angle in degrees), joint rates within 1e-8 rad/s and accelerations within 1e-7 rad/s^2 (the
solver's raw output, where a last-bit difference in a factorisation is amplified by the gains and the damped pivots
before the integration smooths it),
discrete columns (flags, modes, the active control point, the stack placement) identical on every row. The
compiled kernels reach the references, recorded with numpy's LAPACK and pinocchio's frame Jacobians, within these
bounds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from reference.record import run_columns

from tb_core.scenario import files as scenarios

REFERENCE = Path(__file__).resolve().parents[1] / "reference"
TOLERANCE = 1e-9
# by column prefix: joint rates and accelerations
DERIVATIVE_TOLERANCE = {"qdd": 1e-7, "qd": 1e-8}
# unstable as specified (its figure says so): chaotic from about t = 12 s, where rounding decides the peaks
HELD_UNTIL = {"lwr-ellipse-3d": 11.0}


# the arm-teleop scenarios are held to their properties (tests/app/test_arms.py), not to recorded numbers: those follow
# example-robot-data's meshes and the posture derived from them
RECORDED = [n for n in scenarios.scenario_names() if scenarios.file_config(n).get("kind") != "arm-teleop"]


@pytest.mark.parametrize("name", RECORDED)
def test_trace_equals_reference(name: str) -> None:
    """Continuous columns within 1e-9 of the reference (joint rates 1e-8, accelerations 1e-7), discrete columns
    equal on every row, same row count."""
    ref = np.load(REFERENCE / f"{name}.npz")
    cols = run_columns(name)
    t = cols["t"]
    assert len(t) == int(ref["rows"])
    rows = np.flatnonzero(t <= HELD_UNTIL.get(name, np.inf) + 1e-12)
    stride = int(ref["stride"])
    sampled = rows[rows % stride == 0]
    for i, column in enumerate(ref["continuous_names"]):
        expected = ref["continuous"][sampled // stride, i]
        name = str(column)
        prefix = next((p for p in DERIVATIVE_TOLERANCE if name.startswith(p) and name[len(p) :].isdigit()), None)
        atol = TOLERANCE if prefix is None else DERIVATIVE_TOLERANCE[prefix]
        if name.endswith("_deg"):  # an angle in degrees: the same 1e-9 rad
            atol = np.degrees(atol)
        np.testing.assert_allclose(cols[name][sampled], expected, rtol=0, atol=atol, err_msg=name)
    for i, column in enumerate(ref["discrete_names"]):
        np.testing.assert_array_equal(cols[str(column)][rows], ref["discrete"][rows, i], err_msg=str(column))
