"""Live uPlot charts of the last PLOT_SECONDS of the run.

`plot_layout` declares the plots of a snapshot's scenario, each a title and named series; every series says how to
read its value from a snapshot. `LivePlots` records a row every ROW_SECONDS of simulated time, keyed by series name,
into each chart's history (app/ui/plot_history.py: only rows where something changed visibly are kept), and sends a
chart's data when it changed, at most PLOT_HZ times a second and within PLOT_BYTES_PER_S. A row is never decoded by
position, so a change of layout (a reordered stack, a new task) keeps the history of every series that is still
there, and the new ones start with gaps.

Viser 1.1.1 cannot append to a uPlot chart (its `data` is one property, sent whole): the history's dropped rows
are what keeps a still chart's message small.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import viser
import viser.uplot

from app.state_block import Snapshot
from app.ui.plot_history import PlotHistory

PLOT_SECONDS = 15.0
ROW_SECONDS = 0.1  # of simulated time between recorded rows: 150 a chart over PLOT_SECONDS
PLOT_HZ = 5.0  # at most; charts are sent only when they changed
FLAT_HZ = 0.5  # a chart whose lines only grew flat (a still arm): its time axis moves on every 2 s
# a moving arm changes every row of every chart: the charts' data is sent at most at this rate (bytes/s, before
# compression, at msgpack's 9 bytes a number), so that a page's traffic stays within the 200 kB/s
PLOT_BYTES_PER_S = 80_000.0
CELL_BYTES = 9
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#7f7f7f")
DISTANCES = ("d_minimal", "d_min_ee")
THRESHOLDS = ("eps1", "eps2", "eps_ee")  # the avoidance task's live parameters (`avoidance.eps1`, ...)

Read = Callable[[Snapshot], float | None]


@dataclass(frozen=True)
class Series:
    """One line of a plot. `name` keys its history column and is unique over all plots; `label` is the legend."""

    name: str
    label: str
    read: Read = field(compare=False, repr=False)
    reference: bool = False  # a bound or a threshold: drawn dashed


@dataclass(frozen=True)
class Plot:
    """A chart. A row is kept only where one of its series changed by more than `resolution` (in the series'
    unit) since the last kept row; the lines drawn then stay within twice that of every recorded value."""

    title: str
    series: tuple[Series, ...]
    resolution: float


# ---------------------------------------------------------------------- readers
# How each series gets its value from the snapshot's typed fields.


def _distance(name: str) -> Read:
    return lambda s: float(getattr(s, name))


def _threshold(name: str) -> Read:
    return lambda s: next((_number(v) for k, v in s.params.items() if k.endswith(f".{name}")), None)


def _number(value: object) -> float | None:
    return float(value) if isinstance(value, int | float) else None


def _bound(i: int) -> Read:
    return lambda s: s.manipulability_bounds[i] if i < len(s.manipulability_bounds) else None


def _task_error(name: str) -> Read:
    return lambda s: next((float(t.error) for t in s.tasks if t.name == name), None)


def _joint_velocity(i: int) -> Read:
    return lambda s: float(s.qdot[i]) if i < len(s.qdot) else None


def _ghost(name: str) -> Read:
    """The ghost controller's value (tb_core/scenario/ghost.py), drawn dashed beside the robot's."""
    return lambda s: None if s.ghost is None else float(getattr(s.ghost, name))


def _ghost_series(snap: Snapshot, name: str) -> tuple[Series, ...]:
    return () if snap.ghost is None else (Series(f"ghost {name}", f"ghost {name}", _ghost(name), reference=True),)


def _published(snap: Snapshot, series: list[Series]) -> list[Series]:
    """The series that this snapshot has a value for (a NaN counts: it is a gap, not an absence)."""
    return [s for s in series if s.read(snap) is not None]


def plot_layout(snap: Snapshot) -> tuple[Plot, ...]:
    """The plots of this snapshot's scenario; the layout changes when its stack, thresholds or robot change."""
    plots = []
    bounds = tuple(
        Series(f"bound {i + 1}", f"bound {i + 1}", _bound(i), reference=True)
        for i in range(len(snap.manipulability_bounds))
    )
    if math.isfinite(snap.manipulability) or bounds:
        plots.append(
            Plot(
                "manipulability",
                (
                    Series("manipulability", "manipulability", lambda s: s.manipulability),
                    *_ghost_series(snap, "manipulability"),
                    *bounds,
                ),
                resolution=1e-4,
            )
        )
    distances = [Series(k, k, _distance(k)) for k in DISTANCES] if snap.controls.get("obstacles") else []
    if distances:  # with the thresholds they are held above
        thresholds = _published(snap, [Series(k, k, _threshold(k), reference=True) for k in THRESHOLDS])
        ghost = _ghost_series(snap, "d_minimal")
        plots.append(Plot("distances (m)", (*distances, *ghost, *thresholds), resolution=1e-4))  # 0.1 mm
    if snap.tasks:
        # by name, not in the stack's order: a reorder keeps the chart (and each task its colour)
        plots.append(
            Plot(
                "task errors",
                tuple(Series(f"error {name}", name, _task_error(name)) for name in sorted(t.name for t in snap.tasks)),
                resolution=1e-4,  # 0.1 mm, or 1e-4 rad
            )
        )
    plots.append(
        Plot(
            "joint velocities",
            tuple(Series(f"v{i + 1}", f"v{i + 1}", _joint_velocity(i)) for i in range(len(snap.qdot))),
            resolution=1e-3,  # rad/s
        )
    )
    plots.append(
        Plot(
            "mode timeline",
            (
                Series("mode", "mode", lambda s: float(s.mode)),
                Series("frozen tasks", "frozen tasks", lambda s: float(len(s.frozen))),
                Series("fault", "fault", lambda s: 1.0 if s.fault is not None and s.fault.active else 0.0),
                Series("active control point", "active control point", lambda s: float(s.active_cp)),
            ),
            resolution=0.5,  # whole numbers: any change
        )
    )
    return tuple(plots)


def _finite(value: float | None) -> float | None:
    """uPlot draws None as a gap; a NaN or an infinity would break the y scale of the whole chart."""
    return None if value is None or not math.isfinite(value) else float(value)


class LivePlots:
    """The Live plots folder: the charts of the current layout and the history they are drawn from.

    A chart is never removed, only hidden when a layout (a scenario, a stack) has no plot of its title, and shown
    again, with its new series, when one has. Viser's client applies a batch's GUI updates after its removals: data
    sent to a chart just before its removal would reach a chart that no longer exists (a console error per chart).
    """

    def __init__(self, gui: viser.GuiApi) -> None:
        self.gui = gui
        self.folder = gui.add_folder("Live plots")
        self.layout: tuple[Plot, ...] = ()
        self._handles: dict[str, viser.GuiUplotHandle] = {}  # by plot title, shown or hidden
        self._history: dict[str, PlotHistory] = {}  # by plot title, of the shown plots
        self._sent: dict[str, tuple[int, int]] = {}  # the history versions (all rows, kept rows) each chart shows
        self._sent_at: dict[str, float] = {}  # monotonic s
        self._last_t: float | None = None
        self._next_send = 0.0  # monotonic s

    @staticmethod
    def key(snap: Snapshot) -> str:
        return snap.scenario

    def rebuild(self, snap: Snapshot) -> None:
        """The charts of a new scenario; the history is kept (it is cleared by `clear`)."""
        self._follow(snap)

    def _follow(self, snap: Snapshot) -> None:
        """Show, change (series only) or hide charts where the snapshot's layout differs from the drawn one."""
        layout = plot_layout(snap)
        if layout == self.layout:
            return
        titles = {plot.title for plot in layout}
        for title, handle in self._handles.items():
            if title not in titles and handle.visible:
                handle.visible = False
                self._history.pop(title, None)  # shown again, it starts empty: no line across the hidden time
        drawn = {plot.title: plot for plot in self.layout}
        for order, plot in enumerate(layout):
            names = tuple(s.name for s in plot.series)
            history = self._history.setdefault(plot.title, PlotHistory(names, plot.resolution))
            history.names, history.resolution = names, plot.resolution
            self._sent.pop(plot.title, None)
            handle = self._handles.get(plot.title)
            if handle is None:
                with self.folder:
                    self._handles[plot.title] = self.gui.add_uplot(
                        _empty(plot),
                        _uplot_series(plot),
                        title=plot.title,
                        aspect=2.0,
                        order=float(order),
                        scales={"x": viser.uplot.Scale(time=False)},
                    )
                continue
            if drawn.get(plot.title) != plot:
                # data first, of the new width: the chart never holds more series than data columns
                handle.data = _empty(plot)
                handle.series = _uplot_series(plot)
            if handle.order != order:
                handle.order = float(order)  # the layout's order, whichever scenario made the chart first
            if not handle.visible:
                handle.visible = True
        self.layout = layout

    def record(self, snap: Snapshot) -> None:
        """A row every ROW_SECONDS of simulated time into each shown chart's history; older than PLOT_SECONDS is
        forgotten."""
        if self._last_t is not None and snap.t - self._last_t < ROW_SECONDS:
            return
        self._last_t = snap.t
        for plot in self.layout:
            history = self._history[plot.title]
            history.add(snap.t, {s.name: _finite(s.read(snap)) for s in plot.series})
            history.trim(snap.t - PLOT_SECONDS)

    def clear(self) -> None:
        """Forget the history (a new scenario, or a reset)."""
        for history in self._history.values():
            history.clear()
        self._last_t = None

    def update(self, snap: Snapshot) -> None:
        """Send the charts whose history changed, when the rate and the byte budget allow."""
        self._follow(snap)
        now = time.monotonic()
        if now < self._next_send or self._last_t is None:
            return
        cells = 0
        for plot in self.layout:
            history = self._history[plot.title]
            sent = self._sent.get(plot.title)
            if sent == (history.version, history.kept_version):
                continue
            flat = sent is not None and sent[1] == history.kept_version  # only the newest row moved on
            if flat and now < self._sent_at.get(plot.title, 0.0) + 1.0 / FLAT_HZ:
                continue
            rows = history.rows(self._last_t - PLOT_SECONDS)
            if len(rows) < 2:
                continue
            self._sent[plot.title] = (history.version, history.kept_version)
            self._sent_at[plot.title] = now
            # a list, not a tuple: viser 1.1.1 casts a tuple's items to float64 arrays, which turns None back into
            # NaN, and one NaN or infinity leaves the whole chart empty (uPlot's y range becomes NaN)
            columns = [[t for t, _ in rows], *([values.get(s.name) for _, values in rows] for s in plot.series)]
            self._handles[plot.title].data = columns  # type: ignore[assignment]
            cells += len(rows) * len(columns)
        self._next_send = now + max(1.0 / PLOT_HZ, cells * CELL_BYTES / PLOT_BYTES_PER_S)

    def remove(self) -> None:
        for handle in self._handles.values():
            handle.remove()
        self._handles = {}
        self.layout = ()
        self.folder.remove()


def _uplot_series(plot: Plot) -> tuple[viser.uplot.Series, ...]:
    series = [viser.uplot.Series(label="t (s)")]
    for i, s in enumerate(plot.series):
        series.append(
            viser.uplot.Series(
                label=s.label,
                stroke=COLORS[i % len(COLORS)],
                width=1.5,
                **({"dash": (6.0, 4.0)} if s.reference else {}),
            )
        )
    return tuple(series)


def _empty(plot: Plot) -> tuple[np.ndarray, ...]:
    return (np.zeros(2),) * (len(plot.series) + 1)
