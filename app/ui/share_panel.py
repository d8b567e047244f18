"""Sharing a visitor's session: its owner's page gives a viewer link, may let viewers drive and may list the session
on the full-server page; a viewer's page says that it watches."""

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
    listed: bool = False  # a viewer who came from the full-server page's list: a stranger, who only ever watches

    def may_drive(self) -> bool:
        return not self.viewer or (not self.listed and self.session.viewers_may_drive)


class SharePanel:
    """The owner's share link, "viewers may drive" and "let visitors watch when the server is full" switches, or the
    viewer's notice."""

    def __init__(self, gui: viser.GuiApi, sharing: Sharing) -> None:
        self._owned: VisitorSession | None = None  # the session whose owner's switches these are
        if sharing.listed:
            gui.add_markdown(
                "**You are watching** a visitor's session while every seat is taken: only its owner drives it. "
                "Open the address you came from again in a minute for a seat of your own."
            )
            return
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

            self.let_watch = gui.add_checkbox(
                "Let visitors watch when the server is full",
                initial_value=sharing.session.watchable_when_full,
                hint="A visitor who finds every seat taken is offered a watch-only link to this session "
                "(not the link above; unticking revokes it).",
            )

            @self.let_drive.on_update
            def _(_: viser.GuiEvent) -> None:
                sharing.session.viewers_may_drive = bool(self.let_drive.value)

            self._owned = sharing.session
            self._watch_followed = sharing.session.watchable_when_full  # the flag the checkbox last followed

            @self.let_watch.on_update
            def _(event: viser.GuiEvent) -> None:
                if event.client is not None:  # None: set from code to show the flag (`follow`)
                    sharing.session.let_watch_when_full(bool(self.let_watch.value))

    def follow(self) -> None:
        """Show a "watch when full" flag set elsewhere (`PATCH /api/sessions/{id}`, the owner's other tab): a change
        of the session's flag, never a difference from it, which a tick shows until its callback has set it."""
        if self._owned is None:  # a viewer's notice: nothing to follow
            return
        flag = self._owned.watchable_when_full
        if flag != self._watch_followed:
            self._watch_followed = flag
            if bool(self.let_watch.value) != flag:
                self.let_watch.value = flag
