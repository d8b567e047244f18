"""The compiled step (`tb_core.controller.compiled_step`) against the controller's phases run one by one: two
simulations of one configuration, one on each path, must write the same trace rows and take every discrete decision
(the solved order, Algorithm 1's placement of the avoidance task, the set-based mode and the frozen tasks) on the
same step."""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from support.phased_step import PhasedStep

from tb_core.collision.obstacles import Obstacles
from tb_core.controller import Controller
from tb_core.controller.compiled_step import CompiledStep
from tb_core.controller.setup import StackSetup, Stepper
from tb_core.robot.papers import load_lwr
from tb_core.scenario import files as scenarios
from tb_core.scenario.schema import ControllerConfig
from tb_core.scenario.simulation import Simulation

PAPER_SCENARIOS = (
    "lwr-ellipse",
    "lwr-ellipse-3d",
    "lwr-ellipse-velocity",
    "lwr-pointing-equality",
    "lwr-pointing-inequality",
    "usm-case1",
    "usm-case2",
    "usm-case3",
    "usm-case4",
)
# both paths call the same compiled functions in the same order: their rows agree to the last bits
ROW_TOLERANCE = 1e-12


def twins(config: dict[str, Any]) -> tuple[Simulation, Simulation]:
    """(compiled, phase by phase) simulations of one scenario configuration."""
    compiled, phased = scenarios.build(copy.deepcopy(config)), scenarios.build(copy.deepcopy(config), PhasedStep)
    assert isinstance(compiled.controller.stepper, CompiledStep)
    assert isinstance(phased.controller.stepper, PhasedStep)
    return compiled, phased


def run_both(
    compiled: Simulation, phased: Simulation, n_steps: int, edit: Callable[[Simulation, int], None] | None = None
) -> float:
    """Step both n_steps times (applying `edit` to each before step k); the largest row difference."""
    worst = 0.0
    for k in range(n_steps):
        if edit is not None:
            edit(compiled, k)
            edit(phased, k)
        a, b = compiled.step(), phased.step()
        assert compiled.last.order == phased.last.order, f"step {k}: order {compiled.last.order} != {phased.last.order}"
        assert compiled.last.placement == phased.last.placement, f"step {k}: Algorithm 1's placement differs"
        assert compiled.last.mode == phased.last.mode, f"step {k}: mode {compiled.last.mode} != {phased.last.mode}"
        assert compiled.last.frozen == phased.last.frozen, f"step {k}: frozen tasks differ"
        assert compiled.last.manipulability == phased.last.manipulability or np.isnan(phased.last.manipulability)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=f"step {k}: NaN cells differ")
        equal = (a == b) | np.isnan(a)  # (equal infinities too)
        worst = max(worst, float(np.abs(a[~equal] - b[~equal]).max(initial=0.0)))
        assert worst <= ROW_TOLERANCE, f"step {k}: rows differ by {worst}"
    return worst


def lwr_ellipse_with(change: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    """lwr-ellipse's configuration with one change to its controller ("tpm-paper")."""
    config = scenarios.load_config("lwr-ellipse")
    change(config["controllers"]["tpm-paper"])
    return config


def _entry(controller: dict[str, Any], name: str) -> dict[str, Any]:
    return next(e for e in controller["stack"] if e["name"] == name)


@pytest.mark.slow
@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_each_paper_scenario_runs_compiled_and_equals_its_phases_over_the_whole_run(name: str) -> None:
    """The papers' scenarios take the compiled step, and over the whole run its rows equal the phase-by-phase path's
    to 1e-12 with every order, placement and set-based mode on the same step."""
    compiled, phased = twins(scenarios.load_config(name))
    run_both(compiled, phased, compiled.n_steps)
    np.testing.assert_allclose(compiled.q, phased.q, rtol=0, atol=ROW_TOLERANCE)
    if name == "usm-case4":
        assert compiled.mode_switches > 0, "the run should switch set-based modes"


def _set(**fields: Any) -> Callable[[dict[str, Any]], None]:
    """A change of the controller's fields; `task__field` changes an entry's field (task: the entry's name)."""

    def change(controller: dict[str, Any]) -> None:
        for key, value in fields.items():
            name, _, field = key.partition("__")
            if field:
                _entry(controller, name)[field] = value
            else:
                controller[key] = value

    return change


def _without(kind: str) -> Callable[[dict[str, Any]], None]:
    def change(controller: dict[str, Any]) -> None:
        controller["stack"] = [e for e in controller["stack"] if e["kind"] != kind]

    return change


def _avoidance_on_top(controller: dict[str, Any]) -> None:
    """The user's order with avoidance on top: the placement is read off the solved order."""
    position, pointing, avoidance = controller["stack"]
    controller.update(policy="fixed", stack=[avoidance, position, pointing])


REACH = {"center": [0.0, 0.6, 0.0], "r_min": 0.05, "r_max": 0.15}  # the ellipse runs out of it and back
VARIANTS: dict[str, Callable[[dict[str, Any]], None]] = {
    "fixed order": _avoidance_on_top,
    "analytic jdot": _set(jdot="analytic"),
    "srmtp, velocity, smoothing": _set(solver="srmtp", level="velocity", smoothing=0.2),
    "recursive, acceleration": _set(solver="recursive"),
    "mean direction, no EE repulsion": _set(avoidance__direction_rule="mean", avoidance__ee_repulsion=None),
    "3-D avoidance at the velocity level": _set(level="velocity", avoidance__form="3d"),
    "a reach the ellipse leaves": _set(position__reach=REACH),
    "pointing as an equality, disabled avoidance": _set(pointing__role="equality", avoidance__enabled=False),
    "disabled pointing": _set(pointing__enabled=False),
    "no pointing task": _without("pointing"),
    "no avoidance task": _without("avoidance"),
}


@pytest.mark.parametrize("variant", VARIANTS)
def test_the_compiled_step_equals_the_phases_for_every_option_it_covers(variant: str) -> None:
    """Each option of the stack (policy, Jdot, solver, level, smoothing, direction rule, EE repulsion, form, reach,
    roles, enabled flags, absent tasks) gives the same rows and decisions on both paths."""
    compiled, phased = twins(lwr_ellipse_with(VARIANTS[variant]))
    run_both(compiled, phased, 4000)


@pytest.mark.slow
def test_the_ee_repulsion_beside_an_entry_of_more_than_three_rows() -> None:
    """lwr-ellipse with a posture (7 rows) below its tasks, through the stretch where the EE repulsion (eq. 30)
    acts on the 3-row position task: the same rows on both paths."""

    def add_posture(controller: dict[str, Any]) -> None:
        q0 = scenarios.load_config("lwr-ellipse")["initial"]
        controller["stack"].append({"name": "posture", "kind": "posture", "target": q0, "gains": {"kp": 1.0}})

    compiled, phased = twins(lwr_ellipse_with(add_posture))
    run_both(compiled, phased, 6000)
    assert np.nansum(compiled.trace.column("ee_rep_active")) > 100, "the EE repulsion should have acted"


def test_a_position_task_on_two_axes_equals_its_phases() -> None:
    """A position task on the x and z axes only (a target without y): the kernel picks the same rows."""
    config = lwr_ellipse_with(_set(position__axes=[0, 2], position__target=[0.15, 0.1]))
    config["schedule"] = None
    compiled, phased = twins(config)
    run_both(compiled, phased, 2000)


def test_live_edits_reach_the_compiled_step() -> None:
    """A target, a pointing direction and obstacles changed during the run (as a viewer does) change both paths
    alike: the compiled step reads them every step, not once per configuration."""
    config = scenarios.load_config("lwr-ellipse")
    config["schedule"] = None  # a target the viewer holds
    config["controls"] = {"target": True, "obstacles": True}
    compiled, phased = twins(config)
    added: dict[int, str] = {}

    def edit(sim: Simulation, k: int) -> None:
        if k == 200:
            sim.set_target([0.1, 0.55, 0.1], direction=[0.0, 0.7, 0.7])
        if k == 900:
            added[id(sim)] = sim.add_obstacle([0.05, 0.45, 0.25], 0.05)
        if k == 1500:
            sim.move_obstacle(added[id(sim)], [0.0, 0.5, 0.3], 0.08)
        if k == 2200:
            sim.obstacles.clear()

    run_both(compiled, phased, 3000, edit)
    assert np.linalg.norm(compiled.q - compiled.q0) > 0.1, "the edits should have moved the arm"


def test_a_control_point_on_an_obstacle_centre_is_a_value_error_on_both_paths() -> None:
    """An obstacle centred on a control point leaves the repulsion without a direction: both paths raise a
    ValueError naming the avoidance task, and neither the state nor the step count changes."""
    for sim in twins(scenarios.load_config("lwr-ellipse")):
        model, data = sim.robot.model, sim.robot.model.createData()
        pin.framesForwardKinematics(model, data, sim.q)
        sim.obstacles.add(data.oMf[model.getFrameId("dh3")].translation.copy(), 0.0)
        q, k = sim.q.copy(), sim.k
        with pytest.raises(ValueError, match="avoidance: bad repulsion direction"):
            sim.step()
        np.testing.assert_array_equal(sim.q, q)
        assert sim.k == k


def _drive_arm(controller: str) -> Callable[[Simulation, int], None]:
    """A viewer's session on an arm: the controller chosen, a sphere dragged (a move every 10 ms, 0.14 m/s, so that
    its velocity acts) then pushed in jumps to the middle of the arm, then a target at the edge of the reach, then
    back."""
    state: dict[str, Any] = {}

    def edit(sim: Simulation, k: int) -> None:
        if k == 0:
            sim.set_params({"controller": controller})
            for ob in sim.obstacle_list():
                sim.remove_obstacle(ob["id"])
            ee = sim.status().ee_position
            base = sim.robot.placements[1, 9:12].copy()
            state["mid"], state["ee"] = 0.5 * (ee + base), ee
            state["far"] = ee / np.linalg.norm(ee) * 0.97 * sim.config.target_range
            state["id"] = sim.add_obstacle(state["mid"] + np.array([0.0, 0.0, 0.25]), 0.03)
        if 300 <= k < 800 and k % 10 == 0:
            sim.move_obstacle(state["id"], state["mid"] + np.array([0.0, 0.0, 0.25 - 0.14e-3 * (k - 300)]), None)
        for step, height in ((1000, 0.13), (1300, 0.11)):
            if k == step:
                sim.move_obstacle(state["id"], state["mid"] + np.array([0.0, 0.0, height]), None)
        if k == 1800:
            sim.set_target(state["far"])
        if k == 3000:
            sim.set_target(state["ee"])

    return edit


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["tpm-paper", "set-based"])
@pytest.mark.parametrize("name", ["lwr-teleop", "panda-teleop", "ur5-teleop"])
def test_teleoperated_arms_equal_their_phases_with_witness_points(name: str, controller: str) -> None:
    """The teleoperated arms (witness points by python-fcl and closed form, self-collision pairs, the saturation
    stage, the manipulability monitor, the set-based controller's hysteresis) give the same rows and decisions on
    both paths while an obstacle closes in and the target moves to the edge of the reach."""
    compiled, phased = twins(scenarios.load_config(name))
    run_both(compiled, phased, 4000, _drive_arm(controller))
    if controller == "set-based":
        assert compiled.mode_switches > 0, "the drive should switch set-based modes"


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["tpm-paper", "set-based"])
def test_three_distances_equal_their_phases(controller: str) -> None:
    """lwr-teleop acting on its 3 nearest pairs (its spheres start within eps2 of two links): each pair's relaxed
    row or set-based distance task, its feed-forward and the frozen states following the pairs give the same rows
    and decisions on both paths while an obstacle closes in and the target moves."""
    config = scenarios.load_config("lwr-teleop")
    for c in config["controllers"].values():
        c["distances"] = 3
    compiled, phased = twins(config)
    run_both(compiled, phased, 4000, _drive_arm(controller))


@pytest.mark.slow
def test_the_set_based_priority_order_equals_its_phases() -> None:
    """The Panda's set-based controller (2 distances) with a sphere lowered onto its elbow at rest at 0.1 m/s, in
    1 mm moves every 10 ms: the sphere settles between the upper arm and the forearm, whose pairs trade places as the
    nearest, and the distance tasks keep their ranks by `pair_priority`'s hysteresis on both paths, with the same
    rows and decisions. The drive must reorder the pairs on some steps, or it tests nothing."""
    compiled, phased = twins(scenarios.load_config("panda-teleop"))
    model = compiled.robot.model
    data = model.createData()
    pin.forwardKinematics(model, data, compiled.q_pin())
    elbow = data.oMi[model.getJointId("panda_joint4")].translation.copy()
    reordered = 0

    def edit(sim: Simulation, k: int) -> None:
        nonlocal reordered
        if k == 0:
            sim.set_params({"controller": "set-based"})
            for ob in sim.obstacle_list():
                sim.remove_obstacle(ob["id"])
            sim.target_to_ee()
            sim.add_obstacle(elbow + np.array([0.0, 0.0, 0.35]), 0.03)
        elif sim is compiled:
            stepper = sim.controller.stepper
            assert isinstance(stepper, CompiledStep)
            reordered += stepper.pairs_reordered
        if k % 10 == 0 and k < 3500:
            sim.move_obstacle(sim.obstacle_list()[0]["id"], elbow + np.array([0.0, 0.0, 0.34 - 1e-4 * k]))

    run_both(compiled, phased, 3000, edit)
    assert reordered > 0, "the drive should reorder the pairs"


@pytest.mark.slow
def test_the_swimming_manipulator_teleoperated_equals_its_phases() -> None:
    """usm-teleop (saturation, hysteresis) driven to a far target: the same rows and modes on both paths."""
    compiled, phased = twins(scenarios.load_config("usm-teleop"))

    def edit(sim: Simulation, k: int) -> None:
        if k == 0:
            sim.set_target([3.0, 2.5, 0.0], heading=1.5)
        if k == 1500:
            sim.set_target([-1.0, 1.0, 0.0], heading=-2.0)

    run_both(compiled, phased, 3000, edit)
    assert compiled.mode_switches > 0, "the drive should switch set-based modes"


@pytest.mark.slow
def test_tasks_added_live_equal_their_phases() -> None:
    """lwr-teleop with the avoidance made the 3-D task, and tasks added by a viewer: an orientation and a posture to
    the TPM paper's controller, joint limits, a pose and a posture to the set-based one: the same rows and decisions
    on both paths."""
    config = scenarios.load_config("lwr-teleop")
    for c in config["controllers"].values():
        for e in c["stack"]:
            if e["kind"] == "avoidance" and e.get("role", "equality") == "equality":
                e["form"] = "3d"
                c["distances"] = 1  # (the 3-D task is one distance's)
    compiled, phased = twins(config)
    for sim in (compiled, phased):
        sim.add_task("orientation")
        sim.add_task("posture")
        sim.set_params({"controller": "set-based"})
        sim.add_task("joint_limits")
        sim.add_task("pose")
        sim.add_task("posture")
    assert isinstance(compiled.controller.stepper, CompiledStep) and isinstance(phased.controller.stepper, PhasedStep)
    run_both(compiled, phased, 3000, _drive_arm("set-based"))
    for sim in (compiled, phased):
        sim.set_params({"controller": "tpm-paper"})
    run_both(compiled, phased, 2000)


def _pose_over_posture(make_stepper: Callable[[StackSetup], Stepper] = CompiledStep) -> Controller:
    """An LWR pose task above a posture task, srmtp at the velocity level (the benchmark against Pink's problem)."""
    q0 = scenarios.load_config("lwr-ellipse")["initial"]
    config = ControllerConfig(
        solver="srmtp",
        level="velocity",
        stack=[
            {
                "name": "pose",
                "kind": "pose",
                "frame": "dh7",
                "position": [0.2, 0.5, 0.1],
                "orientation": [0.0, 0.7071067811865476, 0.0, 0.7071067811865476],
                "gains": {"k": 50.0},
            },
            {"name": "posture", "kind": "posture", "target": q0, "gains": {"k": 1.0}},
        ],
    )
    return Controller(load_lwr(), config, Obstacles(), ee_frame="dh7", make_stepper=make_stepper)


def test_a_pose_over_a_posture_equals_its_phases() -> None:
    """A pose task above a posture task with the pose target moving every step: the same command on both paths,
    and the pose error shrinks."""
    compiled, phased = _pose_over_posture(), _pose_over_posture(PhasedStep)
    pose = compiled.by_name["pose"].task, phased.by_name["pose"].task
    q, dt = np.array(scenarios.load_config("lwr-ellipse")["initial"]), 0.005
    error0 = None
    for k in range(400):
        for task in pose:
            task.set_desired(task.position + np.array([0.0, 2e-4, 0.0]))
        a, b = compiled.step(q, np.zeros(7), dt), phased.step(q, np.zeros(7), dt)
        np.testing.assert_allclose(a.command, b.command, rtol=0, atol=ROW_TOLERANCE, err_msg=f"step {k}")
        error0 = np.linalg.norm(a.evaluations["pose"].error) if error0 is None else error0
        q = q + a.command * dt
    assert np.linalg.norm(a.evaluations["pose"].error) < 0.1 * error0


def test_a_configuration_that_fails_changes_nothing() -> None:
    """A stack that passes the schema but not the controller (a hysteresis leaving no set inside the joint limits)
    raises, and the controller keeps stepping its old stack with its old plan; a second joint-limits task is
    refused by the schema, naming both."""
    sim = scenarios.load("lwr-teleop")
    sim.set_params({"controller": "set-based"})
    sim.run(20)
    before = (sim.controller.tasks, sim.controller.stepper, sim.controller.config)
    stack = sim.tasks()
    with pytest.raises(ValueError, match="hysteresis"):
        sim.set_tasks([*stack, {"name": "limits", "kind": "joint_limits", "hysteresis": 5.0}])
    assert (sim.controller.tasks, sim.controller.stepper, sim.controller.config) == before
    sim.run(20)
    assert [e["name"] for e in sim.tasks()] == [e["name"] for e in stack]
    with pytest.raises(ValueError, match="one joint-limits task per stack"):
        sim.set_tasks([*stack, {"name": "a", "kind": "joint_limits"}, {"name": "b", "kind": "joint_limits"}])
