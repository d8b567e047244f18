"""Two configurations of one scenario side by side (tb_core/scenario/compare.py): each run is the plain headless run
of its overrides, the distances between them are the norms of the differences of their columns, and what cannot be
compared row by row is refused."""

from __future__ import annotations

import numpy as np
import pytest

from tb_core.scenario import files as scenarios
from tb_core.scenario.compare import compare, plot_comparison

GAIN = "controllers.set-based.stack.ee.gains.k=3.0"


def test_each_run_is_the_plain_run_of_its_overrides_and_the_distances_are_their_differences() -> None:
    """a (the scenario) and b (another EE gain) equal `scenarios.load(...).run()` of the same overrides to the bit;
    ee_apart and joints_apart are |p_a - p_b| and |q_a - q_b| of their columns, zero at the common start and
    non-zero once the gains act."""
    comparison = compare("usm-case2", [GAIN], duration=0.5)
    for trace, overrides in ((comparison.a, []), (comparison.b, [GAIN])):
        plain = scenarios.load("usm-case2", [*overrides, "duration=0.5"]).run()
        for name in plain.columns:
            np.testing.assert_array_equal(trace.column(name), plain.column(name))
    a, b = comparison.a, comparison.b
    ee = np.hypot(a.column("x_e") - b.column("x_e"), a.column("y_e") - b.column("y_e"))
    np.testing.assert_allclose(comparison.ee_apart(), ee, rtol=0, atol=1e-15)
    q = np.column_stack([a.column(f"q{i}") - b.column(f"q{i}") for i in range(1, 5)])
    np.testing.assert_allclose(comparison.joints_apart(), np.linalg.norm(q, axis=1), rtol=0, atol=1e-15)
    assert comparison.ee_apart()[0] == 0.0 and comparison.joints_apart()[0] == 0.0
    assert comparison.ee_apart()[-1] > 1e-4


def test_the_same_configuration_twice_is_zero_apart_throughout(tmp_path) -> None:
    """A run compared with itself (b's override sets the value the file has) is zero apart at every row, and its
    figure is written."""
    config = scenarios.load_config("usm-case2")
    k = config["controllers"]["set-based"]["stack"][1]["gains"]["k"]
    assert config["controllers"]["set-based"]["stack"][1]["name"] == "ee"
    comparison = compare("usm-case2", [f"controllers.set-based.stack.ee.gains.k={k}"], duration=0.3)
    assert not comparison.ee_apart().any() and not comparison.joints_apart().any()
    plot_comparison(comparison, tmp_path / "c.png")
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"


def test_what_cannot_be_compared_row_by_row_is_refused() -> None:
    """An unknown key is refused with its name; a b that changes dt (rows at other times) is refused naming dt."""
    with pytest.raises(ValueError, match="no_such_key"):
        compare("usm-case2", ["no_such_key=1"], duration=0.1)
    with pytest.raises(ValueError, match="dt"):
        compare("usm-case2", ["dt=0.002"], duration=0.1)
