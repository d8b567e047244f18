"""The targets a viewer moves, held once for a simulation (issue 20, item 4).

A simulation keeps several controllers (one active), each built from its own stack of entries. What a viewer moves,
the EE target (a position task's x, y, z, a planar pose's x, y and heading) and the pointing direction, belongs to
the simulation, not to one controller: switching controllers keeps it. `Targets` holds it, one value per task name
(`MOVED` says which field of which kind), and is all that `set_target` writes.

The controllers read it through `Targets._apply`, the one place their copies are made: for every task of a stored
name, in every controller, the entry takes the stored value (so that `controller.config.stack`, the state document
and the routes read it, and a rebuild from the configuration, a parameter edit or a controller switch, builds the
task with it) and so does the live task, which the compiled step's feeds read (`controller.plan._feed`). The store
applies a value to the controllers when it is set, not when they are read: a feed copies a task's arrays only when
they are new objects, so a new target has to reach each task as a new array anyway (an array shared and written in
place would go unseen), and a configuration replaced once per change keeps the described-stack cache, which is keyed
by the configuration object (`LiveEdits.described`), exact.

A reset starts the store from the active controller's file: its target task's target and its pointing tasks'
directions become every controller's (`target_at_ee` then moves them to the EE). A stack given whole
(`LiveEdits.set_tasks`) states its targets too: the values it gives to stored names are taken into the store, so they
reach the other controllers as a set target does. A schedule is not a target a viewer sets: it moves the active
controller's task itself, step by step (`Simulation.apply_schedule`, and the ellipse inside the compiled step), and
is not stored here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tb_core.controller import Controller

# the field a viewer moves, per task kind
MOVED = {"position": "target", "planar_pose": "target", "pointing": "direction"}


class Targets:
    """The moved targets of a simulation's controllers, by task name (see the module)."""

    def __init__(self, controllers: Mapping[str, Controller]) -> None:
        self._controllers = controllers
        self._values: dict[str, list[float]] = {}

    def get(self, name: str) -> list[float] | None:
        """The stored value of task `name` (a copy), None for a task whose target is not stored."""
        value = self._values.get(name)
        return None if value is None else list(value)

    def set(self, values: Mapping[str, Sequence[float]]) -> None:
        """Store `values` (task name -> the value of its moved field, checked by the caller) and apply them to every
        controller's tasks of those names."""
        new = {name: [float(x) for x in value] for name, value in values.items()}
        self._values |= new
        for controller in self._controllers.values():
            self._apply(controller, new)

    def take(self, controller: Controller) -> None:
        """Store the values `controller`'s entries give to the stored names, where they differ (a stack given whole),
        so that the other controllers take them too."""
        given = {
            entry.name: getattr(entry, MOVED[entry.kind])
            for entry in controller.config.stack
            if entry.kind in MOVED and entry.name in self._values
        }
        changed = {name: value for name, value in given.items() if value != self._values[name]}
        if changed:
            self.set(changed)

    def reset(self, controller: Controller, target: str | None) -> None:
        """Hold what `controller`'s entries give its task `target` and its pointing tasks, and nothing else: the
        simulation's targets at its start (every controller's from then on)."""
        self._values.clear()
        self.set(
            {
                t.name: getattr(t.entry, MOVED[t.kind])
                for t in controller.tasks
                if t.kind in MOVED and (t.name == target or t.kind == "pointing")
            }
        )

    def _apply(self, controller: Controller, values: Mapping[str, list[float]]) -> None:
        """`controller`'s entries, configuration and live tasks of the names in `values` take them."""
        moved = [live for live in controller.tasks if live.kind in MOVED and live.name in values]
        for live in moved:
            field, value = MOVED[live.kind], values[live.name]
            live.entry = live.entry.model_copy(update={field: list(value)})
            if field == "direction":
                live.task.set_direction(value)  # type: ignore[attr-defined]
            else:
                live.task.set_desired(value)  # type: ignore[attr-defined]
        if moved:
            controller.config = controller.config.model_copy(update={"stack": [t.entry for t in controller.tasks]})
