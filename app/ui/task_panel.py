"""The task stack folder: a table of the stack, and (where the scenario allows) widgets to enable and reorder it.

The widgets are built once per scenario and updated in place: the solver reorders the stack many times a second
near a threshold, and a rebuilt widget loses its open dropdown, its selection and the data in flight to it.
"""

from __future__ import annotations

import math
from typing import Any

import viser

from app.commands import placement_order
from app.state_block import Snapshot
from app.ui.commands import Commands

# the swimming manipulator's four cases of the set-based paper: (sigma_a enabled, sigma_b enabled)
PAPER_CASES = {"case 1": (False, False), "case 2": (False, True), "case 3": (True, False), "case 4": (True, True)}
ROLES = ("equality", "set-based", "inequality")
UNMEASURED = "—"
# below it an error is nothing a person sees: a tenth of a millimetre, or of a milliradian (the page's deadband);
# the trace keeps every digit
ERROR_FLOOR = 1e-4
UNMEASURED_NOTE = (
    f"{UNMEASURED} no error to show: the task was not evaluated in the last step, or it has no error of its own "
    "(avoidance as an equality task is a push away from the obstacle, with no value to reach)"
)


def error_cell(error: float) -> str:
    """A task's error as the table shows it: two significant digits, and below ERROR_FLOOR as below it. Digits past
    those change every step with the arm at rest, and each change resends the table to every page (at 10 Hz, 5
    kB/s of a page's 20 kB/s at rest). The controller reports NaN for a task it did not evaluate, and for the
    avoidance as an equality task (a repulsion, with no error of its own): "nan" there reads as a fault."""
    if not math.isfinite(error):
        return UNMEASURED
    return f"< {ERROR_FLOOR:.0e}" if abs(error) < ERROR_FLOOR else f"{error:.2g}"


def stack_table(snap: Snapshot) -> str:
    """The stack in the user's order (top first) beside the solver's order of the last step."""
    solved = {name: i + 1 for i, name in enumerate(snap.order)}
    rows = ["| yours | solver | task | kind | role | active | error |", "|---|---|---|---|---|---|---|"]
    for i, t in enumerate(snap.tasks):
        enabled = "" if t.enabled else " (disabled)"
        rows.append(
            f"| {i + 1} | {solved.get(t.name, '–')} | {t.name}{enabled} | {t.kind} | {t.role} | "
            f"{'yes' if t.active else 'no'} | {error_cell(t.error)} |"
        )
    if any(not math.isfinite(t.error) for t in snap.tasks):
        rows.append(f"\n{UNMEASURED_NOTE}")
    rows.append(
        f"\nyour order: {' > '.join(t.name for t in snap.tasks) or 'nothing'}  \n"
        f"solver's order now: {' > '.join(snap.order) or 'nothing'}"
    )
    return "\n".join(rows)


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
        self._boxes: dict[str, viser.GuiCheckboxHandle] = {}
        self._enable: viser.GuiFolderHandle | None = None
        self.select: viser.GuiDropdownHandle[str] | None = None

    @staticmethod
    def key(snap: Snapshot) -> tuple[str, bool]:
        """Built once per scenario; `update` follows the stack's changes."""
        return snap.scenario, bool(snap.controls.get("tasks"))

    def rebuild(self, snap: Snapshot) -> None:
        self._clear()
        if not snap.controls.get("tasks"):
            return
        gui, names = self.gui, tuple(t.name for t in snap.tasks)
        with self.folder:
            if {"sigma_a", "sigma_b"} <= set(names):
                cases = gui.add_button_group("Paper case", tuple(PAPER_CASES))
                cases.on_click(lambda event: self._paper_case(event, event.target.value))
                self._widgets.append(cases)
            self._enable = gui.add_folder("Enabled tasks")
            select = self.select = gui.add_dropdown("Selected task", names or ("none",))
            moves = gui.add_button_group("Move", ("up", "down", "high", "low"))
            moves.on_click(lambda event: self._move(event, select.value, event.target.value))
            roles = gui.add_button_group("Role", ROLES)
            roles.on_click(
                lambda event: self.commands.send(
                    event.client, "set_task_role", name=select.value, role=event.target.value
                )
            )
            remove = gui.add_button("Remove task")
            remove.on_click(lambda event: self.commands.send(event.client, "remove_task", name=select.value))
            kind = gui.add_dropdown("New task", snap.task_kinds)
            add = gui.add_button("Add task")
            add.on_click(lambda event: self.commands.send(event.client, "add_task", kind=kind.value))
            self._widgets += [self._enable, select, moves, roles, remove, kind, add]
        self._follow(snap)

    def update(self, snap: Snapshot) -> None:
        self.markdown.content = stack_table(snap)
        self._follow(snap)

    def _follow(self, snap: Snapshot) -> None:
        """Checkboxes and the selector follow the stack: one checkbox per task, added or removed with it."""
        if self._enable is None or self.select is None:
            return
        names = tuple(t.name for t in snap.tasks)
        for name in [n for n in self._boxes if n not in names]:
            self._boxes.pop(name).remove()
        for t in snap.tasks:
            box = self._boxes.get(t.name)
            if box is None:
                with self._enable:
                    box = self._boxes[t.name] = self.gui.add_checkbox(f"enable {t.name}", initial_value=t.enabled)
                box.on_update(lambda event, name=t.name, box=box: self._toggle(event, name, box.value))
            elif box.value != t.enabled:
                box.value = t.enabled  # its callback sees client None: no command
        options = names or ("none",)
        if tuple(self.select.options) != options:
            self.select.options = options  # keeps the selection while it is still a task

    def remove(self) -> None:
        self._clear()
        self.folder.remove()

    def _clear(self) -> None:
        for box in self._boxes.values():
            box.remove()
        for handle in self._widgets:
            handle.remove()
        self._widgets, self._boxes, self._enable, self.select = [], {}, None, None

    def _paper_case(self, event: viser.GuiEvent, case: str) -> None:
        sigma_a, sigma_b = PAPER_CASES[case]
        enabled = {"sigma_a": sigma_a, "sigma_b": sigma_b}
        self.commands.send(event.client, "configure_tasks", order=None, enabled=enabled)

    def _toggle(self, event: viser.GuiEvent, name: str, value: bool) -> None:
        if event.client is None:  # set from code to show the snapshot
            return
        current = {t.name: t.enabled for t in self.commands.snapshot.tasks}
        if current.get(name) != value:
            self.commands.send(event.client, "configure_tasks", order=None, enabled={name: value})

    def _move(self, event: viser.GuiEvent, name: str, how: str) -> None:
        """One place up or down, or as high or as low as the stack policy allows (`placement_order`)."""
        order = [t.name for t in self.commands.snapshot.tasks]
        if name not in order:
            return
        if how in ("high", "low"):
            order = placement_order(self.commands.snapshot, {name: how})
        else:
            i = order.index(name)
            j = max(0, i - 1) if how == "up" else min(len(order) - 1, i + 1)
            order[i], order[j] = order[j], order[i]
        self.commands.send(event.client, "configure_tasks", order=order, enabled=None)
