"""The status lines, in words for someone who does not know the code: scenario, time and run state; what the robot is
doing; what the set-based mode means now; whether a fault holds the robot; and, last, how the control loop keeps
time (figures for those who want them)."""

from __future__ import annotations

import math

import numpy as np
import viser

from app.state_block import Snapshot
from app.ui.avoidance import avoidance_task

AT_TARGET = 0.01  # m: closer than this the end effector counts as at the target


def run_state(snap: Snapshot) -> str:
    """One word for the loop: running, paused or finished (a finished run is paused too)."""
    return "finished" if snap.finished else "paused" if snap.paused else "running"


def target_text(snap: Snapshot) -> str:
    """The end effector and the target, in words; a paused arm is not said to be moving."""
    d = float(np.linalg.norm(np.asarray(snap.ee_position) - np.asarray(snap.target_position)))
    if not math.isfinite(d):
        return "no target"
    if d < AT_TARGET:
        return "at the target" if snap.paused else "holding the target"
    if snap.paused:
        return f"stopped {d:.2f} m from the target"
    return f"moving to the target, {d:.2f} m to go"


def obstacle_text(snap: Snapshot) -> str | None:
    """The nearest obstacle and what the avoidance does about it (TPM paper, Algorithm 1); None without obstacles."""
    d = float(snap.d_minimal)
    if not snap.obstacles or not math.isfinite(d):
        return None
    task = avoidance_task(snap)
    if task is None or not task.get("enabled", True):
        return f"nearest obstacle {d:.3f} m away, not avoided (no avoidance task enabled)"
    if d < float(task["eps1"]):
        return f"pushing away from an obstacle {d:.3f} m away (closer than eps1: avoidance comes first)"
    if d < float(task["eps2"]):
        return f"keeping clear of an obstacle {d:.3f} m away (closer than eps2: avoidance in the stack)"
    return f"clear of obstacles (nearest {d:.3f} m away)"


def doing_text(snap: Snapshot) -> str:
    """What the robot is doing now, in words: a fault first, then the target, then the obstacles."""
    if snap.fault is not None and snap.fault.active:
        return "holding a safe command: the controller failed (see fault)"
    parts = [target_text(snap), obstacle_text(snap)]
    return "; ".join(p for p in parts if p is not None)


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


def loop_text(snap: Snapshot) -> str:
    """The loop's timing; first, when the step does not fit its period, that it does not and what the robot gets."""
    lp = snap.loop
    late = f"**too slow**: {lp.over_period} · " if lp.over_period else ""
    return late + (
        f"{lp.rate_hz:.0f} steps/s (wants {lp.target_hz:.0f}) · a step computes in {lp.step_us_median:.0f} µs "
        f"(99 % within {lp.step_us_p99:.0f} µs) · steps start within {lp.period_error_us_p99:.0f} µs of their time "
        f"(99 %) · {lp.overruns} steps late"
    )


def status_text(snap: Snapshot) -> str:
    """The status panel's markdown: what happens first, the loop's timing after it, limits (when any) last."""
    text = (
        f"**{snap.scenario}** · t = {snap.t:.2f} s · {run_state(snap)} · speed {snap.speed:g}×  \n"
        f"**now** {doing_text(snap)}  \n"
        f"**set-based** {mode_text(snap)}  \n"
        f"**fault** {fault_text(snap)}  \n"
        f"**control loop** {loop_text(snap)}"
    )
    if snap.limits is not None:  # an obstacle faster than the arm can retreat: say so, do not cross eps1 silently
        text += f"  \n**limits** {snap.limits}"
    return text


class StatusPanel:
    def __init__(self, gui: viser.GuiApi) -> None:
        self.markdown = gui.add_markdown("")

    def update(self, snap: Snapshot) -> None:
        text = status_text(snap)
        if self.markdown.content != text:  # a paused loop republishes the same lines: send nothing then
            self.markdown.content = text

    def remove(self) -> None:
        self.markdown.remove()
