"""The scripts in `examples/` keep working: each runs headless and shows what it claims."""

from __future__ import annotations

import importlib.util
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_lwr_example_reaches_its_target_without_touching_the_sphere() -> None:
    """The LWR built in Python reaches its target to a millimetre and no link comes within 1 cm of the sphere."""
    out = _load("lwr_avoidance").main()
    assert out["position_error_m"] < 1e-3
    assert out["closest_link_distance_m"] > 0.01


def test_usm_example_holds_the_manipulability_bound() -> None:
    """The swimming manipulator converges while sigma stays above 0.4 up to one explicit-Euler step's dip."""
    out = _load("usm_singularity_avoidance").main()
    assert out["ee_error"] < 1e-3
    assert out["min_manipulability"] > 0.4 - 0.01
