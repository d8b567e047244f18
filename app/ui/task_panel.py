"""The task stack folder: a table of the stack, and (where the scenario allows) widgets to enable and reorder it."""

from __future__ import annotations

from typing import Any

import viser

from app.api import placement_order
from app.session import Snapshot
from app.ui.commands import Commands

# the swimming manipulator's four cases of the set-based paper: (sigma_a enabled, sigma_b enabled)
PAPER_CASES = {"case 1": (False, False), "case 2": (False, True), "case 3": (True, False), "case 4": (True, True)}
ROLES = ("equality", "set-based", "inequality")


class TaskPanel:
    """The stack's markdown table, always; when the stack is editable, checkboxes, a task selector, move and role
    buttons, and adding or removing a task."""

    def __init__(self, gui: viser.GuiApi, commands: Commands) -> None:
        self.gui = gui
        self.commands = commands
        self.folder = gui.add_folder("Task stack (top priority first)")
        with self.folder:
            self.markdown = gui.add_markdown("")
        self._widgets: list[Any] = []

    @staticmethod
    def key(snap: Snapshot) -> tuple[tuple[str, str], ...]:
        """The widgets depend on the task names, their order and their roles only."""
        return tuple((t.name, t.role) for t in snap.tasks)

    def rebuild(self, snap: Snapshot) -> None:
        self._clear()
        if not snap.controls.get("tasks"):
            return
        gui, names = self.gui, [t.name for t in snap.tasks]
        with self.folder:
            if {"sigma_a", "sigma_b"} <= set(names):
                cases = gui.add_button_group("Paper case", tuple(PAPER_CASES))
                cases.on_click(lambda event: self._paper_case(event, event.target.value))
                self._widgets.append(cases)
            for task in snap.tasks:
                box = gui.add_checkbox(f"enable {task.name}", initial_value=task.enabled)
                box.on_update(lambda event, name=task.name, box=box: self._toggle(event, name, box.value))
                self._widgets.append(box)
            select = gui.add_dropdown("Selected task", tuple(names))
            moves = gui.add_button_group("Move", ("up", "down", "high", "low"))
            moves.on_click(lambda event: self._move(event, select.value, event.target.value))
            roles = gui.add_button_group("Role", ROLES)
            roles.on_click(lambda event: self.commands.send(event.client, "set_task_role", name=select.value,
                                                            role=event.target.value))  # fmt: skip
            remove = gui.add_button("Remove task")
            remove.on_click(lambda event: self.commands.send(event.client, "remove_task", name=select.value))
            kind = gui.add_dropdown("New task", snap.task_kinds)
            add = gui.add_button("Add task")
            add.on_click(lambda event: self.commands.send(event.client, "add_task", kind=kind.value))
            self._widgets += [select, moves, roles, remove, kind, add]

    def update(self, snap: Snapshot) -> None:
        rows = ["| # | task | kind | role | active | error |", "|---|---|---|---|---|---|"]
        for i, t in enumerate(snap.tasks):
            enabled = "" if t.enabled else " (disabled)"
            rows.append(f"| {i + 1} | {t.name}{enabled} | {t.kind} | {t.role} | {'yes' if t.active else 'no'} | "
                        f"{t.error:.4g} |")  # fmt: skip
        rows.append(f"\nsolved this step, top first: {' > '.join(snap.order) or 'nothing'}")
        self.markdown.content = "\n".join(rows)

    def remove(self) -> None:
        self._clear()
        self.folder.remove()

    def _clear(self) -> None:
        for handle in self._widgets:
            handle.remove()
        self._widgets = []

    def _paper_case(self, event: viser.GuiEvent, case: str) -> None:
        sigma_a, sigma_b = PAPER_CASES[case]
        enabled = {"sigma_a": sigma_a, "sigma_b": sigma_b}
        self.commands.send(event.client, "configure_tasks", order=None, enabled=enabled)

    def _toggle(self, event: viser.GuiEvent, name: str, value: bool) -> None:
        current = {t.name: t.enabled for t in self.commands.snapshot.tasks}
        if current.get(name) != value:
            self.commands.send(event.client, "configure_tasks", order=None, enabled={name: value})

    def _move(self, event: viser.GuiEvent, name: str, how: str) -> None:
        """One place up or down, or as high or as low as the stack policy allows (`placement_order`)."""
        stack = list(self.commands.snapshot.tasks)
        order = [t.name for t in stack]
        if name not in order:
            return
        if how in ("high", "low"):
            order = placement_order(self.commands.snapshot, {name: how})
        else:
            i = order.index(name)
            j = max(0, i - 1) if how == "up" else min(len(order) - 1, i + 1)
            order[i], order[j] = order[j], order[i]
        self.commands.send(event.client, "configure_tasks", order=order, enabled=None)
