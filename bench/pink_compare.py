"""srmtp (tb_core) against Pink's `solve_ik` on the same LWR model, tracking the same moving pose target.

Pink gets a FrameTask on the EE frame (position and orientation cost 1, gain K dt, so that its per-step
correction is the same v = K e as ours) and a PostureTask (cost 1e-3, gain K_posture dt) toward q0; ours puts the
pose task above the posture task (`pose_posture`). Pink's QP solver is the fastest of the installed ones, measured
here in a round-robin trial. The main comparison gives Pink no limits (`limits=[]`, the same unconstrained problem
as ours); Pink with its default configuration and velocity limits is reported beside it. One step of each
controller runs in turn, the order rotating every step; the EE position error of each is measured from its own
configuration by a shared probe, after a 1 s transient.
"""

from __future__ import annotations

import gc
import logging
import math
import time
import warnings
from collections.abc import Sequence
from importlib import metadata
from typing import Any

import numpy as np
import pinocchio as pin
import qpsolvers
from pink import Configuration, solve_ik
from pink.exceptions import PinkError
from pink.tasks import FrameTask, PostureTask
from qpsolvers.exceptions import QPError

from bench.pose_posture import DT, POSE_GAIN, POSTURE_GAIN, Q0, CompiledPosePosture, EEProbe, ellipse, target_rotation
from bench.report import us_stats
from tb_core.robot.papers import LWR_EE_FRAME, load_lwr

log = logging.getLogger(__name__)

POSTURE_COST = 1e-3
TRANSIENT_S = 1.0


class PinkPosePosture:
    """Pink's differential IK on the same tasks; `limits=None` means Pink's default limits."""

    def __init__(self, model: pin.Model, rotation_d: np.ndarray, solver: str, limits: list | None) -> None:
        self.configuration = Configuration(model, model.createData(), Q0)
        self.frame_task = FrameTask(LWR_EE_FRAME, position_cost=1.0, orientation_cost=1.0, gain=POSE_GAIN * DT)
        posture = PostureTask(cost=POSTURE_COST, gain=POSTURE_GAIN * DT)
        posture.set_target(Q0)
        self.tasks = (self.frame_task, posture)
        self.rotation_d = rotation_d
        self.solver, self.limits = solver, limits
        self.k = 0

    @property
    def q(self) -> np.ndarray:
        return self.configuration.q

    def step(self) -> None:
        self.frame_task.set_target(pin.SE3(self.rotation_d, ellipse(self.k * DT)))
        v = solve_ik(self.configuration, self.tasks, DT, solver=self.solver, limits=self.limits)
        self.configuration.integrate_inplace(v, DT)
        self.k += 1


def fastest_solver(model: pin.Model, rotation_d: np.ndarray, n_steps: int) -> tuple[str, dict[str, float]]:
    """Median step time of every installed QP solver (round robin, one step each in turn); the fastest one.

    A solver that fails on this problem is dropped (clarabel hands an unconstrained QP to LSQR, which rejects the
    nearly singular Hessian); the backends' warnings about matrix formats are silenced for the trial.
    """
    candidates = {s: PinkPosePosture(model, rotation_d, s, []) for s in qpsolvers.available_solvers}
    times = {s: np.empty(n_steps, dtype=np.int64) for s in candidates}
    clock = time.perf_counter_ns
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for k in range(n_steps):
            for name in list(candidates):
                t0 = clock()
                try:
                    candidates[name].step()
                except (PinkError, QPError) as exc:
                    log.info("QP solver %s dropped: %s", name, exc)
                    del candidates[name]
                    continue
                times[name][k] = clock() - t0
    medians = {name: us_stats(times[name])[0] for name in candidates}
    if not medians:
        raise RuntimeError(f"no installed QP solver completed the trial: {qpsolvers.available_solvers}")
    return min(medians, key=medians.__getitem__), medians


def _error_stats(errors: Sequence[float]) -> tuple[float, float]:
    e = np.asarray(errors)
    return float(e.max()), float(np.sqrt(np.mean(e * e)))


def run(quick: bool) -> dict[str, Any]:
    """Interleaved run over one turn (quick) or two turns of the ellipse; step times, ratio and errors."""
    robot = load_lwr()
    model = robot.model
    rotation_d = target_rotation(model)
    solver, solver_medians = fastest_solver(model, rotation_d, 150 if quick else 400)
    log.info("pink: fastest QP solver %s (%s)", solver, ", ".join(f"{k} {v:.0f} us" for k, v in solver_medians.items()))
    controllers = {
        "ours": CompiledPosePosture(robot, rotation_d),
        "pink": PinkPosePosture(model, rotation_d, solver, []),
        "pink_limits": PinkPosePosture(model, rotation_d, solver, None),
    }
    n_steps = round((2 if quick else 4) * math.pi / DT)
    log.info("pink: %d steps of %s, interleaved", n_steps, ", ".join(controllers))
    probe = EEProbe(model)
    times = {name: np.empty(n_steps, dtype=np.int64) for name in controllers}
    errors: dict[str, list[float]] = {name: [] for name in controllers}
    names = list(controllers)
    clock = time.perf_counter_ns
    gc.collect()
    cpu0, wall0 = time.process_time_ns(), clock()
    for k in range(n_steps):
        t = k * DT
        if t >= TRANSIENT_S:
            for name, c in controllers.items():
                errors[name].append(probe.error(c.q, t))
        for name in names[k % 3 :] + names[: k % 3]:
            t0 = clock()
            controllers[name].step()
            times[name][k] = clock() - t0
    cpu_share = (time.process_time_ns() - cpu0) / (clock() - wall0)
    out: dict[str, Any] = {"solver": solver, "solvers_us_median": solver_medians, "cpu_share": cpu_share}
    for name in controllers:
        out[f"{name}_us_median"], out[f"{name}_us_p99"] = us_stats(times[name])
        out[f"{name}_err_max"], out[f"{name}_err_rms"] = _error_stats(errors[name])
    out |= {
        "ratio": out["pink_us_median"] / out["ours_us_median"],
        "err_max_ratio": out["ours_err_max"] / out["pink_err_max"],
        "err_rms_ratio": out["ours_err_rms"] / out["pink_err_rms"],
        "dt": DT,
        "steps": n_steps,
        "transient_s": TRANSIENT_S,
        "gains": {
            "pose_K": POSE_GAIN,
            "posture_K": POSTURE_GAIN,
            "pink_frame_gain": POSE_GAIN * DT,
            "pink_posture_gain": POSTURE_GAIN * DT,
            "pink_posture_cost": POSTURE_COST,
        },
        "gains_note": f"K = {POSE_GAIN:g}/s on the pose (Pink gain {POSE_GAIN * DT:g} per step), posture "
        f"K = {POSTURE_GAIN:g}/s (Pink gain {POSTURE_GAIN * DT:g}, cost {POSTURE_COST:g}), no feed-forward",
        "pink_version": metadata.version("pin-pink"),
        "qpsolvers_version": metadata.version("qpsolvers"),
    }
    return out
