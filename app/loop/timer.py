"""The loop's clock of itself: rolling step times and period errors, overruns, the achieved rate, and whether a step
fits its period."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from app.state_block import LoopStats

STATS_WINDOW = 2000  # steps in the rolling step-time and period statistics
# A step that does not fit its period is said so (`LoopStats.over_period`) once the median step of the window takes
# longer than the period, and no more once it takes under OVER_PERIOD_CLEAR of it: a median near the period then
# does not make the words come and go. Judged after OVER_PERIOD_MIN_STEPS steps of a window, not on its first ones.
OVER_PERIOD_CLEAR = 0.9
OVER_PERIOD_MIN_STEPS = 50


class LoopTimer:
    """Rolling step times and period errors over the last `STATS_WINDOW` steps, the overrun count, and whether the
    step fits its period (hysteresis: `OVER_PERIOD_CLEAR`).

    The windows are ring buffers indexed by step number, so that recording a step costs a few stores; the percentiles
    are computed only when a snapshot asks for them, and at most ten times a second.
    """

    def __init__(self) -> None:
        self.steps = 0
        self.overruns = 0
        self.step_us = np.zeros(STATS_WINDOW)
        self.period_err_us = np.zeros(STATS_WINDOW)
        self.step_times = np.zeros(STATS_WINDOW)  # perf_counter of each step start, for the achieved rate
        self._stats = LoopStats()
        self._stats_at = 0.0
        self.over_period = False
        self.paced_from = 0  # the first step since the loop last resumed: the achieved rate counts from it

    def reset(self) -> None:
        """Empty windows and no overruns (a reset or a new scenario)."""
        self.steps = 0
        self.overruns = 0
        self.over_period = False
        self.paced_from = 0
        self._stats = LoopStats()  # the figures of the steps before are not this window's
        self.step_us[:] = 0.0
        self.period_err_us[:] = 0.0
        self.step_times[:] = 0.0

    def record_step(self, start: float, end: float) -> None:
        i = self.steps % STATS_WINDOW
        self.step_us[i] = (end - start) * 1e6
        self.step_times[i] = start
        self.steps += 1

    def record_period(self, interval: float, period: float) -> None:
        """The time since the previous paced step started, against the period it should have been."""
        self.period_err_us[(self.steps - 1) % STATS_WINDOW] = abs(interval - period) * 1e6

    def record_overrun(self) -> None:
        self.overruns += 1

    def stats(self, speed: float, dt: float, paused: bool = False) -> LoopStats:
        """The figures at `speed` for a step of `dt`, recomputed at most ten times a second while stepping; paused,
        once for the steps made and then kept, so that a paused loop's frames (its heartbeats) all show the same
        figures."""
        now = time.perf_counter()
        target_hz = speed / dt
        if paused and self._stats.steps == self.steps and self._stats.target_hz == target_hz:
            return self._stats
        if not paused and now - self._stats_at < 0.1:  # percentiles ten times a second are plenty
            return replace(self._stats, overruns=self.overruns, steps=self.steps)
        n = min(self.steps, STATS_WINDOW)
        rate = 0.0
        paced = min(self.steps - self.paced_from, n)  # a pause (or a batch of steps in one) is not in the rate
        if paced >= 2:
            times = self.step_times[np.arange(self.steps - paced, self.steps) % STATS_WINDOW]
            span = times.max() - times.min()
            rate = (paced - 1) / span if span > 0 else 0.0
        step_us = self.step_us[:n]
        err = self.period_err_us[: min(max(self.steps - 1, 0), STATS_WINDOW)]
        median = float(np.median(step_us)) if n else 0.0
        self._stats = LoopStats(
            rate_hz=float(rate),
            target_hz=target_hz,
            step_us_median=median,
            step_us_p99=float(np.percentile(step_us, 99)) if n else 0.0,
            period_error_us_median=float(np.median(err)) if len(err) else 0.0,
            period_error_us_p99=float(np.percentile(err, 99)) if len(err) else 0.0,
            overruns=self.overruns,
            steps=self.steps,
            over_period=self._over_period(median * 1e-6, rate, speed, dt, n),
        )
        self._stats_at = now
        return self._stats

    def _over_period(self, step: float, rate: float, speed: float, dt: float, n: int) -> str | None:
        """The words for a median step of `step` seconds that does not fit the period dt / speed (None while it
        fits): what it takes, the period, and the real-time factor the robot gets, dt times the achieved `rate`
        (dt / step before a rate is known)."""
        period = dt / speed
        if n >= OVER_PERIOD_MIN_STEPS:
            if step > period:
                self.over_period = True
            elif step < OVER_PERIOD_CLEAR * period:
                self.over_period = False
        if not self.over_period:
            return None
        factor = rate * dt if rate > 0 else min(speed, dt / step)
        return (
            f"the step takes {_ms(step)} ms, over the {_ms(period)} ms period: "
            f"the robot runs at {factor:.2g}x real time"
        )

    def timings(self) -> tuple[int, int, np.ndarray, np.ndarray]:
        """The raw windows: steps, overruns, period errors and step times (us), copied."""
        return self.steps, self.overruns, self.period_err_us.copy(), self.step_us.copy()


def _ms(seconds: float) -> str:
    """A duration in ms to three significant digits: 1.42, 0.25, 12.3."""
    return f"{seconds * 1e3:.3g}"
