"""The panel's "Drag handles" switch: the handles that sit on the end effector show only when asked for.

The pointing cone's rings and rim arrow and the eps rings with their arrows all sit where the target gizmo is; shown
together they hide one another and the critical distance (issue 23). The target gizmo is always shown; the others
show while this switch is on, one per page (a visitor's page has its own).
"""

from __future__ import annotations

from collections.abc import Callable

import viser

LABEL = "Drag handles"
HINT = (
    "show the rings that turn the pointing cone, the arrow on its rim (its half-angle) and the eps1/eps2 rings "
    "around the critical point with their arrows (their distances)"
)


class HandleSwitch:
    """A checkbox, off at first; each change calls every `show(on)` given, on viser's event loop."""

    def __init__(self, gui: viser.GuiApi, *show: Callable[[bool], None]) -> None:
        self._show = show
        self.checkbox = gui.add_checkbox(LABEL, initial_value=False, hint=HINT)

        @self.checkbox.on_update
        async def _(_: viser.GuiEvent) -> None:  # async: on viser's loop, as every write to viser is
            for show_handles in self._show:
                show_handles(bool(self.checkbox.value))
