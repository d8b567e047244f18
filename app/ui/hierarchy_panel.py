"""The hierarchy inspector's folder: per level of the solved stack, top first, a bar of the joints' degrees of freedom
(taken by the levels above, used by this one, left after it), coloured by how much of its reference the level
achieved, with the situation in words; a button per level highlights its task in the scene.

The loop reads the solved stack between two steps (`hierarchy` command, tb_core.inspect.view), asked for at
REFRESH_HZ by a thread of this panel while its "Inspect live" box is ticked (viser does not tell the server whether a
folder is open, and a page nobody reads must cost the loop nothing); that thread also does the inspector's linear
algebra, and viser's event loop only draws the answer.
"""

from __future__ import annotations

import html
import logging
import threading
from typing import Any

import viser

from app.rate_limited_log import RateLimitedLog
from app.session_like import SessionLike
from app.transport import SessionError
from app.ui.viser_loop import ViserLoop
from tb_core.inspect.view import hierarchy_document

log = logging.getLogger(__name__)

REFRESH_HZ = 5.0  # the inspector costs the loop about a millisecond: a few times a second is display rate
NO_HIGHLIGHT = "none"
HIGHLIGHT_RADIUS = 0.08  # m
HIGHLIGHT_COLOR = (255, 200, 0)
EXPLAINED = {
    "kinematic singularity": "its Jacobian lost rank: the robot cannot move the task in some direction",
    "algorithmic singularity": "the levels above took directions it needs: its projection lost rank",
    "sacrificed": "it misses most of its reference: the levels above come first",
}


def achievement_color(achieved: float | None) -> str:
    """Red (0) through amber to green (1) for the share of the reference achieved; grey when nothing was asked."""
    if achieved is None:
        return "hsl(210, 15%, 60%)"
    return f"hsl({120.0 * min(max(achieved, 0.0), 1.0):.0f}, 70%, 42%)"


def _number(x: float | None, fmt: str = ".3g") -> str:
    return "–" if x is None else format(x, fmt)


def level_rows(levels: list[dict[str, Any]], n: int) -> str:
    """The levels as HTML: a bar of n degrees of freedom per level and a line of its numbers and situation."""
    if not levels:
        return "<p style='margin:0;opacity:0.7'>no solved stack yet</p>"
    rows = []
    free = n
    for place, lv in enumerate(levels, start=1):
        above, used, left = n - free, free - lv["dofs_left"], lv["dofs_left"]
        free = left
        color = achievement_color(lv["achieved"])
        achieved = "nothing asked" if lv["achieved"] is None else f"achieved {100 * lv['achieved']:.0f}%"
        situation = lv["situation"]
        words = (
            f"<div style='color:#c0392b;font-weight:600'>{html.escape(situation)}: {EXPLAINED[situation]}</div>"
            if situation
            else ""
        )
        relations = lv.get("relations") or {}
        yields = ", ".join(f"{html.escape(k)} ({v})" for k, v in relations.items() if v != "none")
        segments = "".join(
            f"<div title='{title}' style='flex:{width};background:{background}'></div>"
            for width, background, title in (
                (above, "#9aa5b1", f"{above} taken above"),
                (used, color, f"{used} used"),
                (left, "#e3e8ee", f"{left} left"),
            )
            if width > 0
        )
        rows.append(
            f"<div class='tb-level' data-task='{html.escape(lv['task'])}' data-used='{used}' data-left='{left}' "
            f"data-situation='{html.escape(situation or '')}' style='margin:0 0 6px 0'>"
            f"<div><b>{place}. {html.escape(lv['task'])}</b> (dim {lv['dim']}) · {achieved} · {left} left</div>"
            f"<div style='display:flex;height:10px;border:1px solid #667;border-radius:2px'>{segments}</div>"
            f"<div style='font-size:0.85em;opacity:0.8'>rank {lv['rank']}, projected {lv['rank_projected']} · "
            f"σ<sub>min</sub> {_number(lv['sigma_min'])}, projected {_number(lv['sigma_min_projected'])}"
            f"{' · yields to ' + yields if yields else ''}</div>{words}</div>"
        )
    legend = (
        "<div style='font-size:0.8em;opacity:0.75'>bar: the joints' degrees of freedom, grey taken by the levels "
        "above, coloured used by this level (green: reference achieved, red: missed), light left after it</div>"
    )
    return "".join(rows) + legend


class HierarchyPanel:
    """The inspector's folder and its highlight in the scene; `start` and `stop` its refresh thread."""

    def __init__(self, gui: viser.GuiApi, scene: viser.SceneApi, session: SessionLike, viser_loop: ViserLoop) -> None:
        self.session = session
        self.viser_loop = viser_loop
        with gui.add_folder("Hierarchy inspector", expand_by_default=False):
            self.live = gui.add_checkbox(
                "Inspect live", False, hint=f"read the solved stack {REFRESH_HZ:g} times a second"
            )
            self.html = gui.add_html(level_rows([], 0))
            self.buttons = gui.add_button_group("Highlight in the scene", (NO_HIGHLIGHT,))
        self.buttons.on_click(lambda event: self._select(event.target.value))
        self.live.on_update(lambda _event: self._wanted.set() if self.live.value else self._wanted.clear())
        self.marker = scene.add_icosphere(
            "/hierarchy/highlight", HIGHLIGHT_RADIUS, HIGHLIGHT_COLOR, wireframe=True, visible=False
        )
        self.selected = NO_HIGHLIGHT
        self.view: dict[str, Any] = {"levels": [], "anchors": {}, "dofs": 0}
        self._stop = threading.Event()
        self._wanted = threading.Event()  # set while "Inspect live" is ticked
        self._thread: threading.Thread | None = None
        self._failures = RateLimitedLog(log, "hierarchy inspector failed")

    def start(self) -> None:
        self._stop.clear()
        if not self.live.value:
            self._wanted.clear()
        self._thread = threading.Thread(target=self._run, name="tb-hierarchy", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wanted.set()  # wakes a thread waiting for the box
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.wait(1.0 / REFRESH_HZ):
            self._wanted.wait()
            if self._stop.is_set():
                return
            try:
                view = hierarchy_document(self.session.call("hierarchy"))
            except (SessionError, ValueError) as exc:  # a loop restarting, a scenario loading: try again
                log.debug("hierarchy not available: %s", exc)
                continue
            except Exception as exc:  # a bug must not stop the refresh (nor the page): say it, keep trying
                self._failures.log(repr(exc))
                continue
            drawn = self.viser_loop.submit(lambda view=view: self.show(view))
            drawn.add_done_callback(lambda f: f.exception() is not None and self._failures.log(repr(f.exception())))

    def show(self, view: dict[str, Any]) -> None:
        """Draw one inspector document (`hierarchy_document`) on viser's event loop."""
        self.view = view
        names = tuple(lv["task"] for lv in view["levels"])
        content = level_rows(view["levels"], view["dofs"])
        if self.html.content != content:  # an unchanged write would still be sent to every browser
            self.html.content = content
        options = (NO_HIGHLIGHT, *names)
        if tuple(self.buttons.options) != options:
            self.buttons.options = options
        self._place_marker()

    def deselect(self) -> None:
        """No level highlighted (on viser's event loop)."""
        self.selected = NO_HIGHLIGHT
        self._place_marker()

    def _select(self, name: str) -> None:
        self.selected = name
        self.viser_loop.run(self._place_marker)

    def _place_marker(self) -> None:
        anchor = self.view["anchors"].get(self.selected)
        if anchor is not None and tuple(self.marker.position) != tuple(anchor):
            self.marker.position = tuple(anchor)
        if self.marker.visible != (anchor is not None):
            self.marker.visible = anchor is not None
