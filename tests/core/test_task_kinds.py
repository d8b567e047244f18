"""The task kinds' registry (`tb_core.controller.kinds`): every schema kind has a row, every row has each of its
parts, and a kind added live through its row runs the compiled step exactly as the phase-by-phase reference does."""

from __future__ import annotations

import copy
import typing

import numpy as np
import pytest
from support.phased_step import PhasedStep

from tb_core.controller import layout
from tb_core.controller.compiled_step import CompiledStep
from tb_core.controller.kinds import KINDS, TaskKind, kind_of
from tb_core.scenario import files as scenarios
from tb_core.scenario import schema as cfg
from tb_core.scenario.simulation import Simulation

# the kernel's kind codes, K_POSITION = 0 to K_AVOIDANCE (its evaluate stage has a branch for each)
KERNEL_CODES = range(layout.K_AVOIDANCE + 1)
# where each kind is added: lwr-teleop's two controllers (acceleration, velocity level) for an arm's, usm-teleop's
# for the planar robot's; a kind that is only set-based, at the velocity level only
CASES = [
    (name, scenario, controller)
    for name, row in KINDS.items()
    for robot in row.robots
    for scenario, controller in (
        [("lwr-teleop", "tpm-paper"), ("lwr-teleop", "set-based")] if robot == "arm" else [("usm-teleop", "set-based")]
    )
    if not (row.entry.roles == ("set-based",) and controller == "tpm-paper")
]
# the kinds a stack holds once (`schema.check_stack`): the scenario's entry of that kind gives way to the new one
ONCE = ("avoidance", "joint_limits")


def _schema_entries() -> list[type[cfg.BaseModel]]:
    """The entry classes of the schema's stack union (`schema.TaskEntry`)."""
    union, _field = typing.get_args(cfg.TaskEntry)
    return list(typing.get_args(union))


def test_every_schema_kind_has_a_row_and_every_row_a_schema_entry() -> None:
    """The schema's task kinds and the registry's are the same set, each row keyed by its entry's `kind` literal."""
    entries = {entry.model_fields["kind"].default: entry for entry in _schema_entries()}
    assert set(entries) == set(KINDS)
    for name, row in KINDS.items():
        assert row.entry is entries[name], f"{name}: its row's entry is not the schema's"
        assert row.name == name


@pytest.mark.parametrize("name", KINDS)
def test_every_row_has_each_part(name: str) -> None:
    """Each row has a builder, a kernel code the evaluate stage knows, a plan row, a feed (its sources with a layout
    of the desired value, or neither), an entry for live edits that the schema accepts, and the robots it applies to."""
    row: TaskKind = KINDS[name]
    assert callable(row.build) and callable(row.plan) and callable(row.new_entry)
    assert row.code in KERNEL_CODES
    assert (row.desired is None) == (row.sources == ()), f"{name}: a feed needs both its sources and its layout"
    assert row.robots and set(row.robots) <= {"arm", "planar"}


def test_an_unknown_kind_is_a_value_error_naming_the_kinds() -> None:
    """Looking up a kind the registry does not have names it and the known ones."""
    with pytest.raises(ValueError, match=r"unknown task kind 'spiral'; kinds are \['position'"):
        kind_of("spiral")


def _with_new(sim: Simulation, controller: str, name: str) -> str:
    """`sim` on `controller`, a task of kind `name` added at the bottom of its stack as a viewer adds it."""
    if controller != sim.controller_name:
        sim.set_params({"controller": controller})
    if name in ONCE:
        sim.set_tasks([e for e in sim.tasks() if e["kind"] != name])
    return sim.add_task(name)


@pytest.mark.parametrize(("name", "scenario", "controller"), CASES)
def test_a_kind_added_live_runs_compiled_as_its_phases(name: str, scenario: str, controller: str) -> None:
    """A task of each kind added live (its row's entry, builder, plan row and feed) is planned with its row's kernel
    code, and over steps with a moving target the compiled step's rows equal the phase-by-phase reference's."""
    config = scenarios.load_config(scenario)
    compiled, phased = scenarios.build(copy.deepcopy(config)), scenarios.build(copy.deepcopy(config), PhasedStep)
    added = [_with_new(sim, controller, name) for sim in (compiled, phased)]
    assert added[0] == added[1]
    stepper = compiled.controller.stepper
    assert isinstance(stepper, CompiledStep)
    k = [t.name for t in compiled.controller.tasks].index(added[0])
    assert stepper.plan_i[k, layout.I_KIND] == KINDS[name].code
    goal = [0.1, 0.5, 0.2] if scenario == "lwr-teleop" else [2.0, 2.2]
    for step in range(300):
        if step == 20:
            for sim in (compiled, phased):
                sim.set_target(goal)
        a, b = compiled.step(), phased.step()
        assert compiled.last.order == phased.last.order, f"step {step}: the solved orders differ"
        assert compiled.last.frozen == phased.last.frozen, f"step {step}: the frozen tasks differ"
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
        np.testing.assert_allclose(a[~np.isnan(a)], b[~np.isnan(b)], rtol=0.0, atol=1e-12)
    assert added[0] in compiled.last.evaluations
