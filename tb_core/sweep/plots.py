"""A sweep's figures: every figure of merit against the varied parameters, from its table. One numeric parameter:
lines (one per scenario and value of any non-numeric parameter); two: heat maps; more: each parameter's scatter.
The papers' thresholds are drawn where they apply: eps1 and eps2 (TPM paper, Algorithm 1) on the critical distance,
eps_ee (eq. 30) on the EE's, the set-based tasks' lower bounds (set-based paper, eq. 8) on the manipulability, as
lines over the runs' own values (a varied eps2 draws its diagonal) and, on heat maps, as the contour where the merit
crosses them."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: no display on servers and in CI
import matplotlib.pyplot as plt
import numpy as np

from tb_core.sweep.results import LEADING, TRAILING

THRESHOLD = "threshold."
DISTANCE = re.compile(r"^(min_critical_distance|d_minimal\.\w+)$")
EE_DISTANCE = re.compile(r"^(min_ee_distance|(d_min_ee|d_ee)\.\w+)$")
MANIPULABILITY = re.compile(r"^(min_manipulability|manipulability\.\w+)$")


def thresholds_of(merit: str, columns: Sequence[str]) -> list[str]:
    """The threshold columns drawn with a merit: eps1, eps2 with the critical distance, eps_ee with the EE's, the
    manipulability bounds with the manipulability."""
    if DISTANCE.match(merit):
        return [c for c in (f"{THRESHOLD}eps1", f"{THRESHOLD}eps2") if c in columns]
    if EE_DISTANCE.match(merit):
        return [c for c in (f"{THRESHOLD}eps_ee",) if c in columns]
    if MANIPULABILITY.match(merit):
        return [c for c in columns if c.startswith(THRESHOLD) and not c.startswith(f"{THRESHOLD}eps")]
    return []


def plot_sweep(rows: list[dict[str, Any]], varied: Sequence[str], folder: Path, title: str) -> list[Path]:
    """The figures of a table into folder/figures; the paths written (none when nothing numeric varies)."""
    # a list or table value (a motion's direction) as its JSON text, as the table holds it: a label
    rows = [
        {k: json.dumps(v) if isinstance(v, list | dict) else v for k, v in r.items()}
        for r in rows
        if r.get("status") in ("ok", "faulted")
    ]
    if not rows:
        return []
    columns = list(dict.fromkeys(c for r in rows for c in r))
    numeric = [k for k in varied if _numeric(rows, k) and len({r.get(k) for r in rows}) > 1]
    # one line (or heat map) per scenario and value of a non-numeric parameter, where they differ
    labels = ("scenario", *(k for k in varied if k not in numeric))
    groups = [k for k in labels if len({str(r.get(k)) for r in rows}) > 1]
    merits = [
        c
        for c in columns
        if c not in (*LEADING, *TRAILING, *varied)
        and not c.startswith(THRESHOLD)
        and _numeric(rows, c)
        and any(_finite(r.get(c)) for r in rows)
    ]
    if not numeric or not merits:
        return []
    out = folder / "figures"
    out.mkdir(parents=True, exist_ok=True)
    if len(numeric) == 2:
        return [_heat_maps(rows, numeric, groups, merits, columns, out, title)]
    return [_lines(rows, key, groups, merits, columns, out, title, scatter=len(numeric) > 2) for key in numeric]


def _grid(n: int) -> tuple[plt.Figure, list[plt.Axes]]:
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    return fig, list(axes.ravel()[:n])


def _lines(
    rows: list[dict[str, Any]],
    key: str,
    groups: list[str],
    merits: list[str],
    columns: list[str],
    out: Path,
    title: str,
    scatter: bool,
) -> Path:
    fig, axes = _grid(len(merits))
    for ax, merit in zip(axes, merits, strict=True):
        for label, members in _grouped(rows, groups).items():
            members = sorted(members, key=lambda r: r[key])
            x = [r[key] for r in members]
            ax.plot(x, [_float(r.get(merit)) for r in members], "o" if scatter else "o-", ms=3, label=label)
            for threshold in thresholds_of(merit, columns):
                ax.plot(x, [_float(r.get(threshold)) for r in members], "--", lw=1, label=threshold[len(THRESHOLD) :])
        ax.set_xlabel(_short(key))
        ax.set_title(merit, fontsize=9)
        ax.grid(alpha=0.3)
        handles, labels = ax.get_legend_handles_labels()
        if len(set(labels)) > 1 or thresholds_of(merit, columns):
            unique = dict(zip(labels, handles, strict=True))
            ax.legend(unique.values(), unique.keys(), fontsize=7)
    fig.suptitle(f"{title}: against {_short(key)}", fontsize=10)
    fig.tight_layout()
    path = out / f"vs-{_slug(key)}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _heat_maps(
    rows: list[dict[str, Any]],
    keys: list[str],
    groups: list[str],
    merits: list[str],
    columns: list[str],
    out: Path,
    title: str,
) -> Path:
    grouped = _grouped(rows, groups)
    panels = [(merit, label, members) for merit in merits for label, members in grouped.items()]
    fig, axes = _grid(len(panels))
    kx, ky = keys
    for ax, (merit, label, members) in zip(axes, panels, strict=True):
        xs, ys = sorted({r[kx] for r in members}), sorted({r[ky] for r in members})
        z = np.full((len(ys), len(xs)), math.nan)
        for r in members:  # a repeated cell (a random sweep) shows its last run
            z[ys.index(r[ky]), xs.index(r[kx])] = _float(r.get(merit))
        mesh = ax.pcolormesh(_edges(xs), _edges(ys), z, shading="flat", cmap="viridis")
        fig.colorbar(mesh, ax=ax)
        for threshold, style in zip(thresholds_of(merit, columns), ("--", ":", "-."), strict=False):
            level = np.full_like(z, math.nan)
            for r in members:
                level[ys.index(r[ky]), xs.index(r[kx])] = _float(r.get(threshold))
            gap = z - level
            if len(xs) > 1 and len(ys) > 1 and np.nanmin(gap) < 0.0 < np.nanmax(gap):
                ax.contour(xs, ys, gap, levels=[0.0], colors="w", linewidths=1.4, linestyles=style)
                ax.plot([], [], color="k", ls=style, label=f"{merit} = {threshold[len(THRESHOLD) :]}")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="upper left", framealpha=0.6)
        ax.set_xlabel(_short(kx))
        ax.set_ylabel(_short(ky))
        ax.set_title(merit if len(grouped) == 1 else f"{merit} ({label})", fontsize=9)
    fig.suptitle(f"{title}: against {_short(kx)} and {_short(ky)}", fontsize=10)
    fig.tight_layout()
    path = out / f"vs-{_slug(kx)}-and-{_slug(ky)}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _grouped(rows: list[dict[str, Any]], groups: list[str]) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        out.setdefault(", ".join(str(r.get(g)) for g in groups), []).append(r)
    return out


def _edges(values: list[float]) -> np.ndarray:
    """Cell edges around sorted centres (midpoints, the ends mirrored)."""
    v = np.asarray(values, dtype=float)
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate(([2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]))


def _numeric(rows: list[dict[str, Any]], key: str) -> bool:
    values = [r.get(key) for r in rows if r.get(key) is not None]
    return bool(values) and all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)


def _float(value: Any) -> float:
    return float(value) if isinstance(value, int | float) else math.nan


def _short(key: str) -> str:
    """The last two parts of a dotted key (avoidance.eps2): the axis label."""
    return ".".join(key.split(".")[-2:])


def _slug(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9_\-]+", "-", _short(key))
