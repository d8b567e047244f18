"""What a viewer may change while a simulation runs: the target, the obstacles, the controller's parameters and
its whole task stack. Each edit is validated whole before anything changes, and a bad one raises a ValueError that
names the bad value; which edits a scenario allows is declared in its file (`controls`)."""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from tb_core.controller.kinds import KINDS, Here
from tb_core.scenario import schema as cfg
from tb_core.scenario.keys import flat_keys, set_path
from tb_core.validation import finite_array, finite_number

CONTROLLER_KEYS = ("solver", "level", "policy", "null_space_damping", "distances")

if TYPE_CHECKING:
    from tb_core.controller import Controller
    from tb_core.scenario.targets import Targets


class LiveEdits:
    """Mixed into `Simulation`: every method runs on the loop's thread, between two steps."""

    config: cfg.ScenarioConfig
    controllers: dict[str, Controller]
    controller_name: str
    obstacles: Any
    name: str
    targets: Targets

    @property
    def controls(self) -> cfg.Controls:
        return self.config.controls

    def _allowed(self, control: str, what: str) -> None:
        if not getattr(self.config.controls, control):
            raise ValueError(f"scenario {self.name!r} has no {what}")

    # ------------------------------------------------------------------ target
    def set_target(self, position: Any, heading: float | None = None, direction: Any | None = None) -> None:
        """Move the EE target (x, y, z, or x, y with a heading for a planar pose) and the pointing direction."""
        self._allowed("target", "draggable target")
        task = self._target_task()  # type: ignore[attr-defined]
        if task is None:
            raise ValueError("the stack has no position task to take the target")
        if task.kind == "planar_pose":
            if direction is not None:
                raise ValueError("target.direction does not apply to the planar robot: give a heading")
            pos = finite_array(position, (np.size(position),), "target.position")
            if pos.shape[0] not in (2, 3):
                raise ValueError(f"target.position must have 2 or 3 numbers (x, y[, z]), got {pos.shape[0]}")
            head = task.task.desired[2] if heading is None else finite_number(heading, "target.heading")
            target = [float(pos[0]), float(pos[1]), float(head)]
        else:
            if heading is not None:
                raise ValueError("target.heading does not apply to a 3-D arm: give a pointing direction instead")
            target = finite_array(position, (len(task.entry.target),), "target.position").tolist()
        reach = self.config.target_range
        if np.linalg.norm(target[:3] if task.kind == "position" else target[:2]) > reach:
            raise ValueError(f"target.position {np.asarray(position).tolist()} is out of reach (> {reach} m)")
        unit = None
        if direction is not None:
            d = finite_array(direction, (3,), "target.direction")
            if np.linalg.norm(d) < 1e-12:
                raise ValueError(f"target.direction must be a non-zero vector, got {d.tolist()}")
            unit = (d / np.linalg.norm(d)).tolist()
        values = {task.name: target}
        if unit is not None:  # every pointing task's, in every controller
            values |= {t.name: unit for c in self.controllers.values() for t in c.tasks if t.kind == "pointing"}
        self.targets.set(values)

    # ------------------------------------------------------------------ obstacles
    def obstacle_list(self) -> list[dict[str, Any]]:
        return self.obstacles.as_dicts()

    def add_obstacle(self, position: Any, radius: float) -> str:
        self._allowed("obstacles", "movable obstacles")
        return self.obstacles.add(position, radius)

    def move_obstacle(self, obstacle_id: str, position: Any | None, radius: float | None = None) -> None:
        self._allowed("obstacles", "movable obstacles")
        self.obstacles.move(obstacle_id, position, radius)

    def remove_obstacle(self, obstacle_id: str) -> None:
        self._allowed("obstacles", "movable obstacles")
        self.obstacles.remove(obstacle_id)

    # ------------------------------------------------------------------ parameters
    def params(self) -> dict[str, Any]:
        """Live parameters: the controller choice, its solver, level, policy and damping, and each entry's live
        numbers as `task.field` (for example `position.gains.kp`, `manipulability.lower`)."""
        return self._params_of(self.controller_name)

    def _params_of(self, name: str) -> dict[str, Any]:
        return copy.deepcopy(self.described(name)[0])

    def described(self, name: str | None = None) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        """(params, stack entries) of a controller (the active one by default) as plain data, dumped once per
        configuration: the loop publishes them a hundred times a second, and a configuration changes only by being
        replaced. Shared between calls: read them, never change them (`params()` and `tasks()` give copies)."""
        name = self.controller_name if name is None else name
        c = self.controllers[name].config
        cache = self.__dict__.setdefault("_description_cache", {})
        cached = cache.get(name)
        if cached is not None and cached[0] is c:
            return cached[1]
        params: dict[str, Any] = {"controller": name} if len(self.controllers) > 1 else {}
        params |= {k: getattr(c, k) for k in CONTROLLER_KEYS}
        entries = []
        for entry in c.stack:
            data = entry.model_dump()
            leaves = flat_keys(data)
            params |= {f"{entry.name}.{path}": leaves[path] for path in entry.live if path in leaves}
            # infinite bounds (no bound) are left out: JSON has no infinity
            entries.append({k: v for k, v in data.items() if not (k in ("lower", "upper") and not math.isfinite(v))})
        cache[name] = (c, (params, entries))
        return params, entries

    def param_choices(self) -> dict[str, tuple[str, ...]]:
        choices = {
            "solver": ("tpm", "srmtp", "recursive"),
            "level": ("acceleration", "velocity"),
            "policy": ("fixed", "algorithm1"),
        }
        if len(self.controllers) > 1:
            choices["controller"] = tuple(self.controllers)
        return choices

    def set_params(self, values: Mapping[str, Any]) -> None:
        self._allowed("params", "live parameters")
        name = values.get("controller", self.controller_name)
        if name not in self.controllers:
            raise ValueError(f"controller must be one of {list(self.controllers)}, got {name!r}")
        known = self._params_of(name)
        for key in values:
            if key not in known:
                raise ValueError(f"unknown parameter {key!r}; parameters are {sorted(known)}")
        data = self.controllers[name].config.model_dump()
        stack = {e["name"]: e for e in data["stack"]}
        for key, value in values.items():
            if key == "controller":
                continue
            if key in CONTROLLER_KEYS:
                data[key] = value
                continue
            task, _, path = key.partition(".")
            if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f"{key} must be a finite number, got {value!r}")
            set_path(stack[task], path, value)
        new = cfg.parse(cfg.ControllerConfig, data)
        self.controllers[name].configure(new)
        self.controller_name = name

    # ------------------------------------------------------------------ the task stack
    def tasks(self) -> list[dict[str, Any]]:
        """The active controller's stack, top first: every entry with its kind, role and parameters."""
        return copy.deepcopy(self.described()[1])

    def set_tasks(self, entries: list[Any]) -> None:
        """Make `entries` (dicts as `tasks()` gives them) the whole stack, from the next step on."""
        self._allowed("tasks", "editable task stack")
        controller = self.controllers[self.controller_name]
        data = controller.config.model_dump()
        data["stack"] = [e.model_dump() if isinstance(e, cfg.BaseModel) else e for e in entries]
        controller.configure(cfg.parse(cfg.ControllerConfig, data))
        self.targets.take(controller)  # a target it gives is every controller's, as a set one is

    def configure_tasks(self, order: list[str] | None = None, enabled: Mapping[str, bool] | None = None) -> None:
        """Reorder the stack (names, top first) and enable or disable tasks."""
        self._allowed("tasks", "editable task stack")
        controller = self.controllers[self.controller_name]
        stack = {e.name: e.model_dump() for e in controller.config.stack}
        names = list(stack)
        if order is not None and sorted(order) != sorted(names):
            raise ValueError(f"order must be a permutation of {names}, got {order}")
        for name, on in (enabled or {}).items():
            if name not in stack:
                raise ValueError(f"unknown task {name!r}; tasks are {names}")
            stack[name]["enabled"] = bool(on)
        data = controller.config.model_dump()
        data["stack"] = [stack[n] for n in (order or names)]
        if order is not None and data["policy"] == "algorithm1":
            data["policy"] = "fixed"  # the user's order replaces Algorithm 1's
        controller.configure(cfg.parse(cfg.ControllerConfig, data))

    # ------------------------------------------------------------------ one task at a time (the page's buttons)
    def task_kinds(self) -> tuple[str, ...]:
        """The task kinds this robot supports (their registry rows' `robots`)."""
        robot = "planar" if self.robot.root == "planar" else "arm"  # type: ignore[attr-defined]
        return tuple(name for name, kind in KINDS.items() if robot in kind.robots)

    def add_task(self, kind: str) -> str:
        """Append a task of `kind` at the bottom of the stack, with defaults taken from the robot's current pose."""
        if kind not in self.task_kinds():
            raise ValueError(f"kind must be one of {list(self.task_kinds())}, got {kind!r}")
        stack = self.tasks()
        names = {e["name"] for e in stack}
        name = next(n for n in (kind, *(f"{kind}_{i}" for i in range(2, 100))) if n not in names)
        self.set_tasks([*stack, {"name": name, **self._new_entry(kind)}])
        return name

    def remove_task(self, name: str) -> None:
        stack = self.tasks()
        if name not in [e["name"] for e in stack]:
            raise ValueError(f"unknown task {name!r}; tasks are {[e['name'] for e in stack]}")
        self.set_tasks([e for e in stack if e["name"] != name])

    def set_task_role(self, name: str, role: str) -> None:
        """Switch a task between equality, set-based and inequality, where its kind has that role."""
        stack = self.tasks()
        if name not in [e["name"] for e in stack]:
            raise ValueError(f"unknown task {name!r}; tasks are {[e['name'] for e in stack]}")
        self.set_tasks([e | {"role": role} if e["name"] == name else e for e in stack])

    def _new_entry(self, kind: str) -> dict[str, Any]:
        """A task of `kind` that holds the robot where it is now (targets from the current pose; its registry row's
        `new_entry`)."""
        robot = self.robot  # type: ignore[attr-defined]
        controller = self.controllers[self.controller_name]
        robot.update(self.q_pin())  # type: ignore[attr-defined]
        here = Here(robot, robot.frame(controller.ee_frame_id), controller.ee_frame, controller.config.level)
        return KINDS[kind].new_entry(here)
