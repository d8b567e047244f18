"""The stale-view notice: shown by the browser itself when the page has received nothing for STALE_SECONDS.

The server replaces a hidden HTML element every `beat()`; its CSS animation makes it visible after STALE_SECONDS,
and a replaced element starts its animation again. So the notice needs no script, and it shows exactly when the
beats stop reaching the page (a stalled sender, a dead server, a lost connection).
"""

from __future__ import annotations

import viser

STALE_SECONDS = 2.0
STALE_TEXT = "stale view: nothing received from the server for 2 s"
_STYLE = (
    "<style>@keyframes tb-stale-show { to { visibility: visible; } }"
    f".tb-stale {{ visibility: hidden; animation: tb-stale-show 0s linear {STALE_SECONDS:.1f}s forwards;"
    " color: #fff; background: #c92a2a; padding: 4px 8px; border-radius: 4px; font-weight: 600; }</style>"
)


class StaleNotice:
    def __init__(self, gui: viser.GuiApi) -> None:
        self._beats = 0
        self.html = gui.add_html(self._content())

    def _content(self) -> str:
        # the counter makes every beat a new element, whose animation starts from zero
        return f'{_STYLE}<div class="tb-stale" role="alert" data-beat="{self._beats}">{STALE_TEXT}</div>'

    def beat(self) -> None:
        self._beats += 1
        self.html.content = self._content()
