"""The status lines: scenario, time, run state, loop timing, mode and fault."""

from __future__ import annotations

import viser

from app.session import Snapshot


class StatusPanel:
    def __init__(self, gui: viser.GuiApi) -> None:
        self.markdown = gui.add_markdown("")

    def update(self, snap: Snapshot) -> None:
        lp = snap.loop
        state = "finished" if snap.finished else "paused" if snap.paused else "running"
        fault = "none"
        if snap.fault is not None:
            fault = (f"**ACTIVE** (holding safe command): {snap.fault.message}" if snap.fault.active
                     else f"cleared (last: {snap.fault.message})")  # fmt: skip
        frozen = ", ".join(snap.frozen) or "none"
        self.markdown.content = (
            f"**{snap.scenario}** · t = {snap.t:.2f} s · {state} · speed {snap.speed:g}×  \n"
            f"**loop** {lp.rate_hz:.0f} Hz (target {lp.target_hz:.0f}) · step {lp.step_us_median:.0f} µs median, "
            f"{lp.step_us_p99:.0f} µs p99 · period error p99 {lp.period_error_us_p99:.0f} µs · "
            f"overruns {lp.overruns}  \n"
            f"**mode** {snap.mode} · frozen set-based tasks: {frozen}  \n"
            f"**fault** {fault}"
        )  # fmt: skip

    def remove(self) -> None:
        self.markdown.remove()
