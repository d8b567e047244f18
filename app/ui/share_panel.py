"""Sharing a visitor's session: its owner's page gives a viewer link and may let viewers drive; a viewer's page
says that it watches."""

from __future__ import annotations

from dataclasses import dataclass

import viser

from app.visitors import VisitorSession


@dataclass(frozen=True)
class Sharing:
    """How one page relates to its visitor session: its owner's, or a viewer's (opened through the share link)."""

    session: VisitorSession
    viewer: bool
    link: str  # the share link, relative to the server (the browser shows it whole)

    def may_drive(self) -> bool:
        return not self.viewer or self.session.viewers_may_drive


class SharePanel:
    """The owner's share link and "viewers may drive" switch, or the viewer's notice."""

    def __init__(self, gui: viser.GuiApi, sharing: Sharing) -> None:
        if sharing.viewer:
            gui.add_markdown(
                "**You are watching** someone's session: only its owner drives it, unless they let viewers drive."
            )
            return
        with gui.add_folder("Share this session", expand_by_default=False):
            gui.add_markdown(
                f"Others open this link to watch (it does not let them drive): [{sharing.link}]({sharing.link})"
            )
            self.let_drive = gui.add_checkbox("Viewers may drive", initial_value=sharing.session.viewers_may_drive)

            @self.let_drive.on_update
            def _(_: viser.GuiEvent) -> None:
                sharing.session.viewers_may_drive = bool(self.let_drive.value)
