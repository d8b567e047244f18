"""The page's Record toggle (issue 24, items 3 and 4): a press records what the session does from now
(`app.ui.replay.LiveRecording`, a thread of its own reading the session's snapshots: the loop pays nothing); the
readout shows the time recorded and what is left of the bounds; a second press, or a bound, finishes it, and the
zip of the replay's folder is sent to the browser that pressed (viser's file download, to that client alone), with a
button to download it again.

Why a download through viser rather than an API route: it reaches exactly the person who asked, on every kind of
page (the shared one, a visitor's, a viewer's) with no route, token or stored file to expire; the zip lives in this
panel until the next recording or until the page ends.

One recording per session at a time: a second page on the same session (another tab, a viewer) is told that one
runs; on the page that records, the second press is the stop.
"""

from __future__ import annotations

import logging
import threading
import weakref
from typing import Any

import viser

from app.ui.replay import MAX_BYTES, MAX_SECONDS, LiveRecording, Progress, RecordingError, Watched
from app.ui.viser_loop import ViserLoop

log = logging.getLogger(__name__)

START_LABEL = "Record"
STOP_LABEL = "Stop recording"
IDLE_TEXT = (
    f"Records what the session does from now as a replay that plays in any browser, without a server: at most "
    f"{MAX_SECONDS / 60:.0f} minutes and {MAX_BYTES / 2**20:.0f} MiB. Press again to stop; the replay comes as a zip."
)

# the session each recording page records: one recording per session (a page is keyed by the session it drives)
_recording: weakref.WeakKeyDictionary[Any, RecordPanel] = weakref.WeakKeyDictionary()
_recording_lock = threading.Lock()


def readout(progress: Progress) -> str:
    """The panel's words for a recording's progress: time recorded, and what is left of both bounds."""
    mib = progress.held_bytes / 2**20
    left_s = max(0.0, progress.max_seconds - progress.seconds)
    left_mib = max(0.0, (progress.max_bytes - progress.held_bytes) / 2**20)
    held = (
        f"{_clock(progress.seconds)} recorded, {mib:.1f} MiB held; "
        f"left: {_clock(left_s)} and {left_mib:.0f} MiB of {progress.max_bytes / 2**20:.0f}"
    )
    why = f" ({progress.message})" if progress.message else ""
    if progress.state == "starting":
        return "**Starting**: building the replay's scene"
    if progress.state == "recording":
        return f"**Recording**: {held}"
    if progress.state == "packing":
        return f"**Packing the replay**{why}: {held}"
    if progress.state == "done":
        return f"**Recorded** {_clock(progress.seconds)}{why}: the zip went to the browser that stopped it."
    return f"**The recording failed**: {progress.message}"


def used_share(progress: Progress) -> float:
    """How much of the nearer bound is used, in percent (the progress bar)."""
    return 100.0 * min(1.0, max(progress.seconds / progress.max_seconds, progress.held_bytes / progress.max_bytes))


def _clock(seconds: float) -> str:
    return f"{int(seconds // 60)}:{seconds % 60:04.1f}"


class RecordPanel:
    """The "Record a replay" folder of one page; `stop` ends a recording that runs (the page is closing)."""

    def __init__(
        self,
        gui: viser.GuiApi,
        server: viser.ViserServer,
        session: Watched,
        recorded: Any,
        viser_loop: ViserLoop,
    ) -> None:
        """`session` is what the page reads; `recorded` the session it is (a viewer's page reads a view of its
        owner's session): the key of one recording per session."""
        self.server, self.session, self.recorded, self.viser_loop = server, session, recorded, viser_loop
        self.recording: LiveRecording | None = None
        self._send_to: int | None = None  # the client that started, then the one that stopped, the recording
        self._zip: tuple[str, bytes] | None = None  # the last recording's name and zip, for "Download again"
        with gui.add_folder("Record a replay", expand_by_default=False):
            self.button = gui.add_button(START_LABEL, icon=viser.Icon.PLAYER_RECORD, color="red")
            self.bar = gui.add_progress_bar(0.0, visible=False)
            self.text = gui.add_markdown(IDLE_TEXT)
            self.again = gui.add_button("Download the replay again", icon=viser.Icon.DOWNLOAD, visible=False)
        self.button.on_click(lambda event: self.toggle(event.client))
        self.again.on_click(lambda event: self._send(event.client))

    def toggle(self, client: viser.ClientHandle | None) -> None:
        """Start a recording, or stop the one this page runs; refused, and said, while another page records the
        same session."""
        with _recording_lock:
            running = self.recording
            if running is not None and not running.done.is_set():
                self._send_to = None if client is None else client.client_id
                running.stop()
                self.viser_loop.run(lambda: setattr(self.button, "disabled", True))  # until it is packed
                return
            other = _recording.get(self.recorded)
            if other is not None and other is not self:
                self._tell(client, "A recording of this session runs in another page: stop it there first.")
                return
            try:
                recording = LiveRecording(self.session, on_progress=self._progress)
            except RecordingError as exc:  # not the session's fault: the session runs on
                self._tell(client, str(exc))
                return
            self.recording, self._zip = recording, None
            self._send_to = None if client is None else client.client_id
            _recording[self.recorded] = self

        def shown() -> None:
            if recording.done.is_set():  # it failed at once: its last readout is on the loop already
                return
            self.button.label = STOP_LABEL
            self.again.visible = False
            self.bar.visible = True
            self.bar.value = 0.0
            self.text.content = readout(recording.progress)

        self.viser_loop.run(shown)

    def stop(self) -> None:
        """The page ends: a recording that runs is stopped and let go, with its zip."""
        with _recording_lock:
            recording, self.recording, self._zip = self.recording, None, None
            if _recording.get(self.recorded) is self:
                del _recording[self.recorded]
        if recording is not None:
            recording.close()

    # ------------------------------------------------------------------ the recording's thread
    def _progress(self, progress: Progress) -> None:
        finished = progress.state in ("done", "failed")
        if finished:
            with _recording_lock:
                recording = self.recording
                if recording is None:  # the page stopped it: nothing to show or send
                    return
                if _recording.get(self.recorded) is self:
                    del _recording[self.recorded]
                if recording.zip is not None:
                    self._zip = (recording.filename, recording.zip)
                recording.zip = None  # the panel holds the one copy

        def shown() -> None:
            self.text.content = readout(progress)
            self.bar.value = used_share(progress)
            if finished:
                self.button.label = START_LABEL
                self.button.disabled = False
                self.bar.visible = False
                self.again.visible = self._zip is not None
                client = self.server.get_clients().get(self._send_to) if self._send_to is not None else None
                if self._zip is not None:
                    self._send(client)
                if progress.message is not None:
                    self._tell(client, progress.message)

        self.viser_loop.submit(shown)

    # ------------------------------------------------------------------ to one browser
    def _send(self, client: viser.ClientHandle | None) -> None:
        zipped = self._zip
        if client is None or zipped is None:  # it left: the "again" button stays for whoever asks
            return
        self.viser_loop.run(lambda: client.send_file_download(zipped[0], zipped[1], save_immediately=True))

    def _tell(self, client: viser.ClientHandle | None, message: str) -> None:
        """A notice to the browser that pressed (none: a press from code, the page's readout says it)."""
        log.info("recording: %s", message)
        if client is not None:
            self.viser_loop.run(
                lambda: client.add_notification("Recording", message, color="yellow", auto_close_seconds=8.0)
            )
