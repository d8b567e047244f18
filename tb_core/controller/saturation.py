"""The saturation stage: the solver's command clipped joint by joint to what the robot can do (issue 13).

Per velocity coordinate i, with position limits [q_lo, q_hi] (the URDF's, shrunk by a margin), speed limit V and
acceleration limit A, the command is clipped to the interval that keeps, after one step of the integrator
(`tb_core.simulation.integrate_joints`):
- |qddot| <= A, |qdot| <= V;
- qdot inside the braking curve |qdot| <= sqrt(2 A_b d) of the distance d left to a position limit, so that the joint
  can always stop before it. A_b = A / 2 leaves half the deceleration in hand for the discretisation (a joint on
  the curve braking at A stays on it: the curve is viable).
When the bounds conflict (a joint already past its curve), braking at A wins. The papers' scenarios run without
this stage; it changes nothing while every bound is slack.
"""

from __future__ import annotations

import numpy as np

from tb_core import config as cfg
from tb_core.robot import RobotModel

_NO_LIMIT = 1e10  # pinocchio's "unlimited" is +-max float


class Saturation:
    """The bounds of one robot and the clipping of a velocity or acceleration command to them."""

    def __init__(self, robot: RobotModel, config: cfg.Saturation) -> None:
        nv = robot.nv
        velocity = robot.model.velocityLimit if config.velocity is None else config.velocity
        self.velocity = np.array(velocity, dtype=float)
        if self.velocity.shape != (nv,) or not np.all((self.velocity > 0) & (self.velocity < _NO_LIMIT)):
            raise ValueError(f"saturation.velocity: {nv} finite positive speeds needed (the URDF gives "
                             f"{robot.model.velocityLimit.tolist()}), got {np.asarray(velocity).tolist()}")  # fmt: skip
        if len(config.acceleration) not in (1, nv):
            raise ValueError(f"saturation.acceleration: 1 or {nv} numbers, got {len(config.acceleration)}")
        self.acceleration = np.broadcast_to(np.array(config.acceleration, dtype=float), (nv,)).copy()
        # the joints with finite position limits: their q and v indices and their shrunk limits
        m = config.position_margin
        rows = [(iq, iv, robot.model.lowerPositionLimit[iq] + m, robot.model.upperPositionLimit[iq] - m)
                for iq, iv in robot.scalar_joints
                if abs(robot.model.lowerPositionLimit[iq]) < _NO_LIMIT
                and abs(robot.model.upperPositionLimit[iq]) < _NO_LIMIT]  # fmt: skip
        if any(lo >= hi for _, _, lo, hi in rows):
            raise ValueError(f"saturation.position_margin {m} leaves a joint no range")
        self.q_index = np.array([r[0] for r in rows], dtype=int)
        self.v_index = np.array([r[1] for r in rows], dtype=int)
        self.lower = np.array([r[2] for r in rows])
        self.upper = np.array([r[3] for r in rows])

    def position_of(self, q: np.ndarray) -> np.ndarray:
        """The limited joints' positions in a (pinocchio) configuration."""
        return q[self.q_index]

    def clip(self, command: np.ndarray, q: np.ndarray, v: np.ndarray, dt: float, acceleration: bool) -> np.ndarray:
        """The command (qddot when `acceleration`, else qdot) clipped to the bounds at state (q, v)."""
        V, A = self.velocity, self.acceleration
        iv = self.v_index
        qj, vj = self.position_of(q), v[iv]
        # distances to the limits after this step's coasting, the worst case over the allowed accelerations
        a_b = 0.5 * A[iv]
        if acceleration:
            slack = vj * dt + 0.5 * A[iv] * dt * dt
            up, down = self.upper - qj - slack, qj - self.lower + vj * dt - 0.5 * A[iv] * dt * dt
        else:
            up, down = self.upper - qj - V[iv] * dt, qj - self.lower - V[iv] * dt
        v_hi = np.sqrt(2.0 * a_b * np.maximum(up, 0.0))
        v_lo = -np.sqrt(2.0 * a_b * np.maximum(down, 0.0))
        # the next velocity's interval: speed limit, then braking curves
        hi, lo = V.copy(), -V
        hi[iv] = np.minimum(hi[iv], v_hi)
        lo[iv] = np.maximum(lo[iv], v_lo)
        if acceleration:  # as accelerations: qdot_next = v + qddot dt
            hi, lo = (hi - v) / dt, (lo - v) / dt
            return np.clip(np.minimum(np.maximum(command, lo), hi), -A, A)
        return np.clip(np.minimum(np.maximum(command, lo), hi), v - A * dt, v + A * dt)

    def stop(self, q: np.ndarray, v: np.ndarray, dt: float, acceleration: bool) -> np.ndarray:
        """The command that brings the robot to rest as fast as its limits allow (the safe command after a fault)."""
        return self.clip(-v / dt if acceleration else np.zeros_like(v), q, v, dt, acceleration)
