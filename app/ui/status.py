"""The status lines, in words for someone who does not know the code: scenario, time and run state; how the control
loop keeps time; what the set-based mode means now; and whether a fault holds the robot."""

from __future__ import annotations

import viser

from app.session import Snapshot


def mode_text(snap: Snapshot) -> str:
    """The set-based mode in words (set-based paper, section III-B): which set-based tasks are held at a limit.

    Mode m freezes the set-based tasks whose bits are set: a frozen task is held at the bound it reached, as an
    equality task at its own priority; the others are free inside their sets. The TPM controller has no set-based
    tasks, and its mode is always 0."""
    set_based = [e["name"] for e in snap.stack if e.get("role") == "set-based" and e.get("enabled", True)]
    if not set_based:
        return "no set-based tasks: the solver follows the task order only"
    if not snap.frozen:
        return f"mode {snap.mode}: every set-based task is inside its limits ({', '.join(set_based)}), none is held"
    held = " and ".join(f"**{n}**" for n in snap.frozen)
    limits = "its limit" if len(snap.frozen) == 1 else "their limits"
    return (
        f"mode {snap.mode}: holding {held} at {limits} (kept there as an equality task); the other set-based "
        "tasks are free inside their limits"
    )


def fault_text(snap: Snapshot) -> str:
    if snap.fault is None:
        return "none"
    if snap.fault.active:
        return f"**ACTIVE**: the controller failed ({snap.fault.message}); the robot holds a safe command"
    return f"cleared by itself (last: {snap.fault.message})"


class StatusPanel:
    def __init__(self, gui: viser.GuiApi) -> None:
        self.markdown = gui.add_markdown("")

    def update(self, snap: Snapshot) -> None:
        lp = snap.loop
        state = "finished" if snap.finished else "paused" if snap.paused else "running"
        self.markdown.content = (
            f"**{snap.scenario}** · t = {snap.t:.2f} s · {state} · speed {snap.speed:g}×  \n"
            f"**control loop** {lp.rate_hz:.0f} steps/s (wants {lp.target_hz:.0f}) · a step computes in "
            f"{lp.step_us_median:.0f} µs (99 % within {lp.step_us_p99:.0f} µs) · steps start within "
            f"{lp.period_error_us_p99:.0f} µs of their time (99 %) · {lp.overruns} steps late  \n"
            f"**set-based** {mode_text(snap)}  \n"
            f"**fault** {fault_text(snap)}"
        )
        if snap.limits is not None:  # an obstacle faster than the arm can retreat: say so, do not cross eps1 silently
            self.markdown.content += f"  \n**limits** {snap.limits}"

    def remove(self) -> None:
        self.markdown.remove()
