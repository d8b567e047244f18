"""Statistics of timing samples, the machine description, the targets and the printed table."""

from __future__ import annotations

import os
import platform
from collections.abc import Iterable
from dataclasses import dataclass
from importlib import metadata
from typing import Any

import numpy as np


def us_stats(ns: np.ndarray) -> tuple[float, float]:
    """Median and 99th percentile, in microseconds, of durations in nanoseconds."""
    us = np.asarray(ns, dtype=float) / 1e3
    return float(np.median(us)), float(np.percentile(us, 99))


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (the platform's processor string elsewhere)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def machine() -> str:
    """CPU model, logical cores, Python, numpy and pinocchio versions, on one line."""
    return (
        f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {_version('numpy')}, pinocchio {_version('pin')}"
    )


@dataclass(frozen=True)
class Target:
    """A figure of the results, read by `path`, compared with `limit` (`upper`: the figure must not exceed it)."""

    label: str
    path: tuple[str, ...]
    limit: float
    unit: str
    upper: bool = True

    def value(self, results: dict[str, Any]) -> float | None:
        node: Any = results
        for key in self.path:
            if not isinstance(node, dict) or key not in node:
                return None
            node = node[key]
        return None if node is None else float(node)

    def met(self, value: float) -> bool:
        return value <= self.limit if self.upper else value >= self.limit


# the live-path issue's targets (issue 22), for this 2-core machine when it is quiet
TARGETS = (
    Target("lwr-ellipse step median", ("lwr-ellipse", "step_us_median"), 20.0, "us"),
    Target("lwr-ellipse step p99", ("lwr-ellipse", "step_us_p99"), 60.0, "us"),
    Target("usm-case4 step median", ("usm-case4", "step_us_median"), 25.0, "us"),
    Target("lwr-teleop step median", ("lwr-teleop", "step_us_median"), 45.0, "us"),
    Target("pink / srmtp step time", ("pink", "ratio"), 3.5, "x", upper=False),
    Target("srmtp / pink EE error max", ("pink", "err_max_ratio"), 1.0, "x"),
    Target("tb-demo run lwr-ellipse wall", ("runs", "lwr-ellipse", "wall_s"), 2.0, "s"),
    Target("live lwr-teleop overruns (3 browsers)", ("live", "overrun_fraction"), 0.005, ""),
    Target("live lwr-teleop period error p99", ("live", "period_error_us_p99"), 300.0, "us"),
    Target("live step p50 / lock-step median", ("live", "step_over_lockstep"), 1.5, "x"),
    Target("capacity at 1 kHz, no pages", ("capacity", "without_pages", "capacity"), 10.0, "sessions", upper=False),
    Target("capacity at 1 kHz, 3 pages", ("capacity", "with_3_pages", "capacity"), 6.0, "sessions", upper=False),
    Target("PUT /api/target, one client", ("load", "put_target_max", "requests_per_s"), 1000.0, "req/s", upper=False),
    Target("PUT /api/target p99", ("load", "put_target_max", "p99_ms"), 10.0, "ms"),
    Target("/api/stream target age p99", ("stream", "lag_ms_p99"), 5.0, "ms"),
    # issue 22, item 5: what a page shows and receives (bench/page_lag.py)
    Target("page robot pose age median (1 page)", ("page_lag", "pose_age_ms_p50_1"), 60.0, "ms"),
    Target("page robot pose age median (3 pages)", ("page_lag", "pose_age_ms_p50_3"), 150.0, "ms"),
    Target("page first state with 3 open", ("page_lag", "connect_with_3_open_s"), 5.0, "s"),
    Target("page received at rest (3 pages)", ("page_lag", "rest_kB_s_3"), 20.0, "kB/s"),
    Target("page received, target moving (3 pages)", ("page_lag", "moving_kB_s_3"), 200.0, "kB/s"),
    # issue 24: the live loop holds its rate with the teaching instruments on (bench/ghost_loop.py)
    Target(
        "live overruns, ghost of the other controller",
        ("ghost", "configs", "ghost_other", "overruns_per_1000"),
        5.0,
        "/1000",
    ),
    Target("live overruns, inspector open", ("ghost", "configs", "inspector", "overruns_per_1000"), 5.0, "/1000"),
)


def _table(header: tuple[str, ...], rows: Iterable[tuple[str, ...]]) -> str:
    rows = [header, *rows]
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = [
        "  ".join(cell.ljust(w) if i == 0 else cell.rjust(w) for i, (cell, w) in enumerate(zip(r, widths, strict=True)))
        for r in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _fmt(x: float | None, spec: str = ".1f") -> str:
    return "-" if x is None else format(x, spec)


def step_table(results: dict[str, Any], names: Iterable[str]) -> str:
    """One row per control step: whole-step median and p99, then each phase's median (every phase of any row, in
    order), and the sum of the phased run."""
    names = list(names)
    phases = list(dict.fromkeys(p for name in names for p in results[name]["phases_us_median"]))
    rows = []
    for name in names:
        r = results[name]
        ph = r["phases_us_median"]
        rows.append(
            (
                name,
                _fmt(r["step_us_median"]),
                _fmt(r["step_us_p99"]),
                *(_fmt(ph.get(p)) for p in phases),
                _fmt(r["phased_us_median"]),
                _fmt(r["phased_over_step"], ".2f"),
                _fmt(r["phased_max_state_diff"], ".0e"),
                _fmt(r["cpu_share"], ".2f"),
            )
        )
    header = ("control step (us)", "median", "p99", *phases, "phased", "phased/step", "state diff", "cpu/wall")
    return _table(header, rows)


def pink_table(p: dict[str, Any]) -> str:
    """srmtp against Pink: step times and EE position tracking errors after the transient."""
    rows = [
        (
            "srmtp (tb_core)",
            _fmt(p["ours_us_median"]),
            _fmt(p["ours_us_p99"]),
            _fmt(p["ours_err_max"] * 1e3, ".3f"),
            _fmt(p["ours_err_rms"] * 1e3, ".3f"),
        ),
        (
            f"pink solve_ik ({p['solver']})",
            _fmt(p["pink_us_median"]),
            _fmt(p["pink_us_p99"]),
            _fmt(p["pink_err_max"] * 1e3, ".3f"),
            _fmt(p["pink_err_rms"] * 1e3, ".3f"),
        ),
        (
            f"pink solve_ik ({p['solver']}, default limits)",
            _fmt(p["pink_limits_us_median"]),
            _fmt(p["pink_limits_us_p99"]),
            _fmt(p["pink_limits_err_max"] * 1e3, ".3f"),
            _fmt(p["pink_limits_err_rms"] * 1e3, ".3f"),
        ),
    ]
    solvers = ", ".join(f"{k} {v:.0f}" for k, v in sorted(p["solvers_us_median"].items(), key=lambda kv: kv[1]))
    return (
        _table(("pose + posture step", "median us", "p99 us", "err max mm", "err rms mm"), rows)
        + f"\nratio pink/srmtp = {p['ratio']:.2f}x (cpu/wall {p['cpu_share']:.2f}); dt = {p['dt'] * 1e3:g} ms, "
        f"{p['steps']} steps, errors after {p['transient_s']:g} s; gains: {p['gains_note']}"
        f"\nQP solvers tried (median us per solve_ik step): {solvers}"
    )


def runs_table(runs: dict[str, Any]) -> str:
    rows = [
        (name, _fmt(r["wall_s"], ".2f"), _fmt(r["loop_s"], ".2f"), str(r["steps"]), _fmt(r["steps_per_s"], ".0f"))
        for name, r in runs.items()
    ]
    return _table(("tb-demo run (subprocess)", "wall s", "loop s", "steps", "steps/s"), rows)


def targets_table(results: dict[str, Any]) -> str:
    rows = []
    for t in TARGETS:
        v = t.value(results)
        status = "-" if v is None else ("met" if t.met(v) else "MISSED")
        rows.append((t.label, _fmt(v, ".4g"), f"{'<=' if t.upper else '>='} {t.limit:g} {t.unit}", status))
    return _table(("target", "value", "limit", "status"), rows)


def render(results: dict[str, Any], step_names: Iterable[str]) -> str:
    """The whole printed report: the sections of the families that ran, then the targets."""
    step_names = [n for n in step_names if n in results]
    parts = [f"machine: {results['machine']}"]
    if step_names:
        parts.append(step_table(results, step_names))
    if "pink" in results:
        parts.append(pink_table(results["pink"]))
    if "runs" in results:
        parts.append(runs_table(results["runs"]))
    parts.append(targets_table(results))
    return "\n\n".join(parts)
