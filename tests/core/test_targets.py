"""The target a viewer moves is held once for a simulation (`tb_core.scenario.targets`, issue 20, item 4): every
controller's live task, entry and configuration read the one value, through a controller switch, a rebuild and a
reset."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from tb_core.scenario import files as scenarios
from tb_core.scenario.simulation import Simulation


@pytest.fixture
def sim() -> Simulation:
    return scenarios.load("lwr-teleop")


def _seen(sim: Simulation) -> dict[str, dict[str, Any]]:
    """Per controller, the target and pointing direction as its live tasks, its live entries and its configuration's
    stack hold them (plain lists, to compare exactly)."""
    seen = {}
    for name, c in sim.controllers.items():
        position, pointing = c.by_name["position"], c.by_name["pointing"]
        config = {e.name: e for e in c.config.stack}
        seen[name] = {
            "task": position.task.desired.tolist(),  # type: ignore[attr-defined]
            "entry": list(position.entry.target),
            "config": list(config["position"].target),
            "task direction": pointing.task.direction.tolist(),  # type: ignore[attr-defined]
            "entry direction": list(pointing.entry.direction),
            "config direction": list(config["pointing"].direction),
        }
    return seen


def _assert_everywhere(sim: Simulation, target: list[float], direction: list[float]) -> None:
    assert len(sim.controllers) == 2, "the property needs more than one controller"
    for name, seen in _seen(sim).items():
        for what in ("task", "entry", "config"):
            np.testing.assert_allclose(seen[what], target, rtol=0, atol=1e-15, err_msg=f"{name}: {what}")
        for what in ("task direction", "entry direction", "config direction"):
            np.testing.assert_allclose(seen[what], direction, rtol=0, atol=1e-15, err_msg=f"{name}: {what}")


def test_one_set_target_is_every_controllers_and_survives_a_switch_and_a_rebuild(sim: Simulation) -> None:
    """After one `set_target`, every controller's position task, its entry and its configuration's stack hold the
    target, and its pointing task, entry and stack the unit direction; the stack read (`tasks()`), a switch to the
    other controller (which rebuilds it from its configuration) and a parameter edit of the active one (another
    rebuild) keep both, and the steps after the switch follow them."""
    target, direction = [0.25, 0.45, 0.3], [0.0, 3.0, 4.0]
    unit = [0.0, 0.6, 0.8]
    sim.set_target(target, direction=direction)
    _assert_everywhere(sim, target, unit)
    assert sim.targets.get("position") == target
    stack = {e["name"]: e for e in sim.tasks()}
    assert stack["position"]["target"] == target
    np.testing.assert_allclose(stack["pointing"]["direction"], unit, rtol=0, atol=1e-15)

    other = next(name for name in sim.controllers if name != sim.controller_name)
    sim.set_params({"controller": other})
    assert sim.controller_name == other
    _assert_everywhere(sim, target, unit)
    sim.set_params({"position.gains.kp": 30.0})
    _assert_everywhere(sim, target, unit)
    sim.run(5)
    status = sim.status()
    np.testing.assert_allclose(status.target_position, target, rtol=0, atol=1e-15)
    np.testing.assert_allclose(status.pointing_direction, unit, rtol=0, atol=1e-15)
    np.testing.assert_allclose(sim.trace.column("target_y")[-1], target[1], rtol=0, atol=1e-15)


def test_a_bad_target_changes_no_controller(sim: Simulation) -> None:
    """A target or direction `set_target` refuses (not finite, the wrong length, out of reach, a zero direction, a
    heading for the arm) raises and leaves every controller's tasks, entries and configuration as they were, and the
    store with them."""
    sim.set_target([0.25, 0.45, 0.3], direction=[0.0, 1.0, 0.0])
    before, configs = _seen(sim), {name: c.config for name, c in sim.controllers.items()}
    stored = sim.targets.get("position")
    bad = [
        lambda: sim.set_target([math.nan, 0.0, 0.3], direction=[1.0, 0.0, 0.0]),
        lambda: sim.set_target([0.1, 0.2], direction=[1.0, 0.0, 0.0]),
        lambda: sim.set_target([3.0, 0.0, 0.0], direction=[1.0, 0.0, 0.0]),
        lambda: sim.set_target([0.1, 0.2, 0.3], direction=[0.0, 0.0, 0.0]),
        lambda: sim.set_target([0.1, 0.2, 0.3], direction=[0.0, math.inf, 1.0]),
        lambda: sim.set_target([0.1, 0.2, 0.3], heading=0.5),
    ]
    for call in bad:
        with pytest.raises(ValueError):
            call()
    assert _seen(sim) == before
    assert all(c.config is configs[name] for name, c in sim.controllers.items())
    assert sim.targets.get("position") == stored


def test_a_target_a_given_stack_states_is_every_controllers(sim: Simulation) -> None:
    """A stack given whole (`set_tasks`) with another target for the moved task makes it the simulation's: the
    other controller's task, entry and configuration take it too, as they take a set target."""
    sim.set_target([0.25, 0.45, 0.3], direction=[0.0, 1.0, 0.0])
    target = [0.2, 0.5, 0.25]
    sim.set_tasks([e | {"target": target} if e["name"] == "position" else e for e in sim.tasks()])
    _assert_everywhere(sim, target, [0.0, 1.0, 0.0])
    assert sim.targets.get("position") == target


def test_a_reset_gives_every_controller_its_initial_target(sim: Simulation) -> None:
    """After a moved target and a controller switch, a reset gives every controller the target and direction of a
    simulation just loaded (its file's), and the store holds that target, as it does from the start."""
    loaded = scenarios.load("lwr-teleop")
    fresh = _seen(loaded)
    assert loaded.targets.get("position") == next(iter(fresh.values()))["task"]
    sim.set_target([0.25, 0.45, 0.3], direction=[0.0, 1.0, 0.0])
    sim.set_params({"controller": next(name for name in sim.controllers if name != sim.controller_name)})
    sim.reset()
    assert _seen(sim) == fresh
    assert sim.targets.get("position") == next(iter(fresh.values()))["task"]


def test_the_planar_target_is_held_once() -> None:
    """usm-teleop's planar pose: a set target (x, y and heading) is its task's, its entry's, its configuration's and
    the store's, and a target without a heading keeps the stored heading."""
    sim = scenarios.load("usm-teleop")
    c = sim.controller
    name = next(t.name for t in c.tasks if t.kind == "planar_pose")
    sim.set_target([2.0, 2.5], heading=0.3)
    sim.set_target([1.8, 2.2])
    target = [1.8, 2.2, 0.3]
    config = {e.name: e for e in c.config.stack}
    assert c.by_name[name].task.desired.tolist() == target  # type: ignore[attr-defined]
    assert c.by_name[name].entry.target == target and config[name].target == target
    assert sim.targets.get(name) == target
