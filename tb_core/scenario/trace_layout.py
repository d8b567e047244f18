"""Trace columns and how one step fills them: the arm's (TPM paper's figures) and the planar base's (set-based
paper's figures). Filled in place from the controller's report, in column order.

Both also record what a viewer changes (the target, the pointing direction, the obstacles: the first
TRACE_OBSTACLES of them, NaN for the absent ones), so that a live run can be replayed from its trace.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from tb_core.collision.obstacles import Obstacles
from tb_core.controller import Controller, StepReport
from tb_core.robot.model import RobotModel
from tb_core.scenario.schema import ScenarioConfig


class Stepped(Protocol):
    """What a layout reads of the running simulation at each step (`tb_core.scenario.simulation.Simulation`)."""

    robot: RobotModel
    config: ScenarioConfig
    obstacles: Obstacles
    planar: bool
    dt: float
    q: np.ndarray
    v: np.ndarray
    mode_switches: int

    @property
    def t(self) -> float: ...

    @property
    def controller(self) -> Controller: ...


TRACE_OBSTACLES = 8  # obstacle slots in the arm's trace (a live run may add more; those are not recorded)
OBSTACLE_COLUMNS = tuple(f"obs{i}_{k}" for i in range(1, TRACE_OBSTACLES + 1) for k in ("x", "y", "z", "r"))


class ArmLayout:
    def __init__(self, sim: Stepped) -> None:
        n = sim.robot.nv
        self.n = n
        self.columns = (
            "t",
            *(f"q{i}" for i in range(1, n + 1)),
            *(f"qd{i}" for i in range(1, n + 1)),
            *(f"qdd{i}" for i in range(1, n + 1)),
            "px",
            "py",
            "pz",
            "e_norm",
            "alpha_deg",
            "point_active",
            "d_minimal",
            "d_min_ee",
            "active_cp",
            "ca_priority",
            "ee_rep_active",
            "manipulability",
            "mode",
            # d_min_ee is the paper's (NaN while the EE repulsion is off); d_ee is the EE's distance on every row
            "d_ee",
            "target_x",
            "target_y",
            "target_z",
            "dir_x",
            "dir_y",
            "dir_z",
            *OBSTACLE_COLUMNS,
        )
        self._viewer = len(self.columns) - 7 - len(OBSTACLE_COLUMNS)  # where the viewer's columns start
        self._obstacles = _ObstacleCells()

    def fill(self, row: np.ndarray, sim: Stepped, report: StepReport) -> None:
        n, c = self.n, sim.controller
        acc = c.acceleration
        row[0] = sim.t
        row[1 : n + 1], row[n + 1 : 2 * n + 1] = sim.q, sim.v
        row[2 * n + 1 : 3 * n + 1] = report.command if acc else (report.command - sim.v) / sim.dt
        ev = report.evaluations.get(c.position_name)
        if ev is not None and len(ev.value) == 3:
            row[3 * n + 1 : 3 * n + 4] = ev.value
            e_norm = math.hypot(*ev.error)
        else:
            row[3 * n + 1 : 3 * n + 4] = c.robot.frame(c.ee_frame_id).position
            e_norm = math.nan
        pointing = c.pointing_name
        ev_pt = report.evaluations.get(pointing)
        alpha = math.nan if ev_pt is None else math.degrees(math.acos(min(1.0, max(-1.0, float(ev_pt.value[0])))))
        prox, avoid = report.proximity, c.avoidance
        if prox is not None and avoid is not None:
            has_critical = prox.critical >= 0 and prox.d_minimal < avoid.entry.eps2
            ee_on = prox.n_ee is not None
            d_minimal = prox.d_minimal if has_critical else math.nan
            d_ee, cp = (prox.d_min_ee if ee_on else math.nan), (prox.critical + 1 if has_critical else -1)
        else:
            ee_on, d_minimal, d_ee, cp = False, math.nan, math.nan, -1
        v = self._viewer
        row[3 * n + 4 : v] = (
            e_norm,
            alpha,
            pointing in report.order,
            d_minimal,
            d_ee,
            cp,
            report.placement,
            ee_on,
            report.manipulability,
            report.mode,
        )
        row[v] = prox.d_min_ee if prox is not None else math.nan
        target = c.by_name.get(c.position_name)
        if target is not None and len(target.task.desired) == 3:  # type: ignore[attr-defined]
            row[v + 1 : v + 4] = target.task.desired  # type: ignore[attr-defined]
        else:  # none, or on some axes only: NaN on the others
            row[v + 1 : v + 4] = math.nan
            if target is not None:
                row[v + 1 + target.task.axes] = target.task.desired  # type: ignore[attr-defined]
        pointing_task = c.by_name.get(pointing)
        row[v + 4 : v + 7] = pointing_task.task.direction if pointing_task is not None else math.nan  # type: ignore[attr-defined]
        row[v + 7 :] = self._obstacles.cells(sim)


class PlanarLayout:
    def __init__(self, sim: Stepped) -> None:
        n = sim.robot.nv - 3
        self.n = n
        schedule = sim.config.schedule
        c = sim.controller
        self.pose = schedule.task if schedule is not None else next(t.name for t in c.tasks if t.kind == "planar_pose")
        self.set_based = [t.name for t in c.tasks if t.role == "set-based"]
        self.columns = (
            "t",
            "x_b",
            "y_b",
            "psi_b",
            *(f"q{i}" for i in range(1, n + 1)),
            "x_e",
            "y_e",
            "psi_e",
            "e_pos",
            "e_heading",
            "manipulability",
            "mode",
            "mode_switches",
            *(f"{name}_frozen" for name in self.set_based),
            "target_x",
            "target_y",
            "target_heading",
        )

    def fill(self, row: np.ndarray, sim: Stepped, report: StepReport) -> None:
        n = self.n
        row[0] = sim.t
        row[1 : n + 4] = sim.q
        ev = report.evaluations[self.pose]
        assert ev is not None
        value, error = ev.value, ev.error
        row[n + 4 : -3] = (
            value[0],
            value[1],
            value[2],
            math.hypot(error[0], error[1]),
            error[2],
            report.manipulability,
            report.mode,
            sim.mode_switches,
            *(name in report.frozen for name in self.set_based),
        )
        row[-3:] = sim.controller.by_name[self.pose].task.desired[:3]  # type: ignore[attr-defined]


class _ObstacleCells:
    """x, y, z, r of the first TRACE_OBSTACLES obstacles, NaN in the slots left: rebuilt only when the obstacles
    change (their version), copied into every row."""

    def __init__(self) -> None:
        self._version = -1
        self._cells = np.full(4 * TRACE_OBSTACLES, math.nan)

    def cells(self, sim: Stepped) -> np.ndarray:
        obstacles = sim.obstacles
        if obstacles.version != self._version:
            k = min(len(obstacles), TRACE_OBSTACLES)
            slots = np.full((TRACE_OBSTACLES, 4), math.nan)
            slots[:k, :3] = obstacles.centres[:k]
            slots[:k, 3] = obstacles.radii[:k]
            self._cells, self._version = slots.ravel(), obstacles.version
        return self._cells


def layout_for(sim: Stepped) -> ArmLayout | PlanarLayout:
    return PlanarLayout(sim) if sim.planar else ArmLayout(sim)
