"""The saturation stage: the solver's command brought within what the robot can do.

Per velocity coordinate i, with position limits [q_lo, q_hi] (the URDF's, shrunk by a margin), speed limit V and
acceleration limit A, the command must lie in the interval that keeps, after one step of the integrator
(`tb_core.scenario.simulation.integrate_joints`):
- |qddot| <= A, |qdot| <= V;
- qdot inside the braking curve |qdot| <= sqrt(2 A_b d) of the distance d left to a position limit, so that the joint
  can always stop before it. A_b = A / 2 leaves half the deceleration in hand for the discretisation (a joint on
  the curve braking at A stays on it: the curve is viable).
When the bounds conflict (a joint already past its curve), braking at A wins. A command outside is clipped joint by
joint, or, given the top level's own command, moved toward it just enough to fit, so that the top level of the
stack is kept whole (see `Saturation.clip`). Given also the top level's rows, a top command that does not fit by
itself is first brought inside by saturating its joints one at a time and handing what they can no longer give to
the others (Flacco, De Luca, Khatib's SNS, TRO 2015): a joint at its limit no longer takes the top level's task
with it. The papers' scenarios run without this stage; it changes nothing while every bound is slack.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from tb_core.robot.model import RobotModel
from tb_core.scenario import schema as cfg

_NO_LIMIT = 1e10  # pinocchio's "unlimited" is +-max float
_NO_TOP = np.zeros(0)
_DAMPING = 1e-6  # of the redistribution's least squares, against a free set that lost the top level's rank


class Saturation:
    """The bounds of one robot and the clipping of a velocity or acceleration command to them."""

    def __init__(self, robot: RobotModel, config: cfg.Saturation) -> None:
        nv = robot.nv
        velocity = robot.model.velocityLimit if config.velocity is None else config.velocity
        self.velocity = np.array(velocity, dtype=float)
        if self.velocity.shape != (nv,) or not np.all((self.velocity > 0) & (self.velocity < _NO_LIMIT)):
            raise ValueError(
                f"saturation.velocity: {nv} finite positive speeds needed (the URDF gives "
                f"{robot.model.velocityLimit.tolist()}), got {np.asarray(velocity).tolist()}"
            )
        if len(config.acceleration) not in (1, nv):
            raise ValueError(f"saturation.acceleration: 1 or {nv} numbers, got {len(config.acceleration)}")
        self.acceleration = np.broadcast_to(np.array(config.acceleration, dtype=float), (nv,)).copy()
        # the joints with finite position limits: their q and v indices and their shrunk limits
        m = config.position_margin
        rows = [
            (iq, iv, robot.model.lowerPositionLimit[iq] + m, robot.model.upperPositionLimit[iq] - m)
            for iq, iv in robot.scalar_joints
            if abs(robot.model.lowerPositionLimit[iq]) < _NO_LIMIT
            and abs(robot.model.upperPositionLimit[iq]) < _NO_LIMIT
        ]
        if any(lo >= hi for _, _, lo, hi in rows):
            raise ValueError(f"saturation.position_margin {m} leaves a joint no range")
        self.q_index = np.array([r[0] for r in rows], dtype=np.int64)
        self.v_index = np.array([r[1] for r in rows], dtype=np.int64)
        self.lower = np.array([r[2] for r in rows], dtype=float)
        self.upper = np.array([r[3] for r in rows], dtype=float)

    def clip(
        self,
        command: np.ndarray,
        q: np.ndarray,
        v: np.ndarray,
        dt: float,
        acceleration: bool,
        top: np.ndarray | None = None,
        top_rows: np.ndarray | None = None,
    ) -> np.ndarray:
        """The command (qddot when `acceleration`, else qdot) within the bounds at state (q, v): as it is when it
        fits; else clipped joint by joint, or, given the top level's own command `top`, moved from the command
        toward `top` just enough to fit (the top level kept whole, the levels below scaled: a task-scaling in the
        spirit of Flacco, De Luca, Khatib's SNS, TRO 2015), then clipped where even `top` does not fit. Given the
        top level's rows J_1 too, a `top` that does not fit is first saturated joint by joint with J_1 top kept
        (`top_within`), and the levels below keep to the joints it left free."""
        n = len(command)
        return clip_kernel(
            np.asarray(command, dtype=float),
            _NO_TOP if top is None else top,
            np.zeros((0, n)) if top is None or top_rows is None else np.ascontiguousarray(top_rows, dtype=float),
            q,
            v,
            dt,
            acceleration,
            self.velocity,
            self.acceleration,
            self.q_index,
            self.v_index,
            self.lower,
            self.upper,
        )

    def stop(self, q: np.ndarray, v: np.ndarray, dt: float, acceleration: bool) -> np.ndarray:
        """The command that brings the robot to rest as fast as its limits allow (the safe command after a fault)."""
        return self.clip(-v / dt if acceleration else np.zeros_like(v), q, v, dt, acceleration)


@njit(cache=True)
def command_bounds(
    q: np.ndarray,
    v: np.ndarray,
    dt: float,
    acceleration: bool,
    V: np.ndarray,
    A: np.ndarray,
    q_index: np.ndarray,
    v_index: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Per joint, the interval of the command: the next velocity's (speed limit, then the braking curves of the
    limited joints) as an interval of the command, then the acceleration limit, which wins where they conflict."""
    hi, lo = V.copy(), -V
    for k in range(v_index.shape[0]):
        i = v_index[k]
        qj, vj, a_b = q[q_index[k]], v[i], 0.5 * A[i]
        # distances to the limits after this step's coasting, the worst case over the allowed accelerations
        if acceleration:
            up = upper[k] - qj - (vj * dt + 0.5 * A[i] * dt * dt)
            down = qj - lower[k] + vj * dt - 0.5 * A[i] * dt * dt
        else:
            up, down = upper[k] - qj - V[i] * dt, qj - lower[k] - V[i] * dt
        hi[i] = min(hi[i], np.sqrt(2.0 * a_b * max(up, 0.0)))
        lo[i] = max(lo[i], -np.sqrt(2.0 * a_b * max(down, 0.0)))
    low, high = np.empty_like(v), np.empty_like(v)
    for i in range(v.shape[0]):
        if acceleration:  # as accelerations: qdot_next = v + qddot dt
            a, b, m, n = (lo[i] - v[i]) / dt, (hi[i] - v[i]) / dt, -A[i], A[i]
        else:
            a, b, m, n = lo[i], hi[i], v[i] - A[i] * dt, v[i] + A[i] * dt
        # clamping into [a, b] then into [m, n] is clamping into these
        low[i], high[i] = min(max(a, m), n), min(max(b, m), n)
    return low, high


@njit(cache=True)
def _redistribute(x: np.ndarray, rows: np.ndarray, residual: np.ndarray, fixed: np.ndarray) -> None:
    """x's free joints moved by the least change that takes `residual` off rows @ x (damped least squares)."""
    m, n = rows.shape
    J = rows.copy()
    for i in range(n):
        if fixed[i]:
            J[:, i] = 0.0
    y = np.linalg.solve(J @ J.T + _DAMPING * np.eye(m), residual)
    x -= J.T @ y


@njit(cache=True)
def top_within(top: np.ndarray, rows: np.ndarray, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The top level's command brought inside [low, high] with its task J_1 x = J_1 top kept while it can be (SNS,
    Flacco, De Luca, Khatib, TRO 2015, Algorithm 1 without its task scaling): the joint furthest outside is held at
    its bound and what it no longer gives is handed to the free joints, until every joint fits or none is left;
    (x, the joints held). What still does not fit is for the caller to clip."""
    n = top.shape[0]
    x, fixed = top.copy(), np.zeros(n, dtype=np.bool_)
    target = rows @ top
    for _ in range(n):
        worst, excess = -1, 0.0
        for i in range(n):
            e = max(x[i] - high[i], low[i] - x[i])
            if not fixed[i] and e > excess:
                worst, excess = i, e
        if worst < 0:
            break
        fixed[worst] = True
        x[worst] = min(max(x[worst], low[worst]), high[worst])
        _redistribute(x, rows, rows @ x - target, fixed)
    return x, fixed


@njit(cache=True)
def clip_kernel(
    command: np.ndarray,
    top: np.ndarray,
    top_rows: np.ndarray,
    q: np.ndarray,
    v: np.ndarray,
    dt: float,
    acceleration: bool,
    V: np.ndarray,
    A: np.ndarray,
    q_index: np.ndarray,
    v_index: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
) -> np.ndarray:
    """`Saturation.clip` on arrays (`top` empty: none; `top_rows` with no row: not given)."""
    low, high = command_bounds(q, v, dt, acceleration, V, A, q_index, v_index, lower, upper)
    n = command.shape[0]
    inside = True
    for i in range(n):
        inside = inside and low[i] <= command[i] <= high[i]
    if inside:
        return command.copy()
    if top.shape[0] != n:
        out = np.empty_like(command)
        for i in range(n):
            out[i] = min(max(command[i], low[i]), high[i])
        return out
    base, below = top, command - top  # the top level's command and what the levels below add to it
    top_fits = True
    for i in range(n):
        top_fits = top_fits and low[i] <= top[i] <= high[i]
    if not top_fits and top_rows.shape[0] > 0:
        base, fixed = top_within(top, top_rows, low, high)
        # the levels below keep off the held joints and, through the free ones, off the top level's task
        for i in range(n):
            if fixed[i]:
                below[i] = 0.0
        _redistribute(below, top_rows, top_rows @ below, fixed)
    # the largest s in [0, 1] with base + s below inside on every joint where base is inside
    scale = 1.0
    for i in range(n):
        if low[i] <= base[i] <= high[i]:
            if base[i] + below[i] > high[i]:
                scale = min(scale, (high[i] - base[i]) / below[i])
            elif base[i] + below[i] < low[i]:
                scale = min(scale, (low[i] - base[i]) / below[i])
    out = np.empty_like(command)
    for i in range(n):
        out[i] = min(max(base[i] + scale * below[i], low[i]), high[i])
    return out
