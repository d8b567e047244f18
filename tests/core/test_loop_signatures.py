"""The page's edits never make numba compile in the live loop: a compile there stalls the loop for seconds, and the
supervisor kills a loop silent for 3 s (app/session.py)."""

from __future__ import annotations

import sys

import numpy as np
from numba.core.registry import CPUDispatcher

from tb_core.scenario import files as scenarios


def _signatures() -> dict[str, int]:
    """Every tb_core kernel's count of compiled (or cache-loaded) signatures."""
    counts = {}
    for module_name, module in list(sys.modules.items()):
        if module_name.startswith("tb_core"):
            for name, value in vars(module).items():
                if isinstance(value, CPUDispatcher):
                    counts[f"{module_name}.{name}"] = len(value.signatures)
    return counts


def test_removing_obstacles_down_to_one_and_none_needs_no_new_kernel_signature() -> None:
    """In lwr-teleop, after its first steps with each controller, removing its obstacles one by one down to none and
    adding one back steps with the kernels' existing signatures only (the warm-up's): one obstacle once made numpy
    call a strided slice contiguous, a second signature compiled in the loop."""
    sim = scenarios.load("lwr-teleop", ["duration=100"])
    for controller in sim.controllers:
        sim.controller_name = controller
        sim.step()
    before = _signatures()
    ids = [obstacle_id for obstacle_id, _, _ in sim.obstacles.items()]
    assert len(ids) >= 2
    for obstacle_id in ids:
        sim.remove_obstacle(obstacle_id)
        for controller in sim.controllers:
            sim.controller_name = controller
            sim.step()
    sim.add_obstacle([0.5, 0.0, 0.5], 0.05)
    sim.step()
    grown = {name: (before.get(name, 0), n) for name, n in _signatures().items() if n > before.get(name, 0)}
    assert not grown, f"kernels compiled for a new signature: {grown}"


def test_the_number_of_pairs_acted_on_needs_no_new_kernel_signature() -> None:
    """panda-teleop with each controller, after a first step with 1 and with 3 distances: a sphere brought
    onto the arm (the TPM from none to several pairs below eps2, obstacle and self pairs), the distances edited live
    to 1 and back to 3, and the sphere removed all step with the kernels' existing signatures only."""
    sim = scenarios.load("panda-teleop", ["duration=100"])
    for controller in sim.controllers:
        sim.set_params({"controller": controller, "distances": 1})
        sim.step()
        sim.set_params({"distances": 3})
        sim.step()
    before = _signatures()
    sim.robot.update(sim.q_pin())
    elbow = sim.robot.data.oMi[sim.robot.model.getJointId("panda_joint4")].translation.copy()
    seen: dict[str, set[int]] = {}
    for controller in sim.controllers:
        sim.set_params({"controller": controller, "distances": 3})
        oid = sim.add_obstacle(elbow + np.array([0.0, 0.0, 0.3]), 0.03)
        counts = set()
        for k in range(60):
            sim.move_obstacle(oid, elbow + np.array([0.0, 0.0, 0.3 - 0.005 * k]), None)
            sim.step()
            counts.add(len(sim.last.proximity.pairs))  # type: ignore[union-attr]
        seen[controller] = counts
        sim.set_params({"distances": 1})
        sim.step()
        sim.set_params({"distances": 3})
        sim.remove_obstacle(oid)
        sim.step()
    # (the set-based controller's three nearest self pairs sit below eps2 at rest: it acts on three throughout)
    assert len(seen["tpm-paper"]) >= 2, f"the sphere should change how many pairs act, got {seen}"
    grown = {name: (before.get(name, 0), n) for name, n in _signatures().items() if n > before.get(name, 0)}
    assert not grown, f"kernels compiled for a new signature: {grown}"
