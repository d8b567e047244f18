"""A controller's step as one compiled call: every task evaluated, the references, the stack policy and the solve
(with the set-based mode selection) in one numba kernel on pinocchio's live arrays.

`CompiledStep(setup)` is its stack's plan (`plan.StackPlan`: one row per entry, each kind's part from its registry
row), stepped. `step` makes three calls: pinocchio's kinematics with the entries' feeds, the distances when they
need python-fcl (witness points; fixed control points are measured inside the kernel), and the kernel
(`kernel.stack_kernel`, its stages compiled functions inlined into it); the controller saturates the command. The kernel
calls the same compiled functions as the phase-by-phase path, so the math has one source; the tasks' own
phase-by-phase step in Python (`tests/support/phased_step.py`) is the reference `tests/core/test_compiled_stack.py`
holds it to, step by step.

The avoidance acts on the controller's `distances` nearest pairs (the critical one, TPM paper eq. 22, and with k > 1
the next ones below eps2): one relaxed row each in its level (eq. 29), or one set-based distance task each.

What the step measured comes back in one array (`out`, laid out at planning) and one array of codes; the report's
evaluations are views of `out`. A simulation runs the kernel on the plan's packed buffers inside one larger compiled
call with the saturation, its trace row and the integration (`tb_core.scenario.fused_step`), the report built from
what that call wrote only when read (`report_of_bank`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from tb_core.collision.proximity import NO_OBSTACLE, Proximity
from tb_core.controller.kernel import stack_kernel
from tb_core.controller.layout import (
    I_N_SB,
    I_SB0,
    K_AV_EVALUATED,
    K_BAD_REPULSION,
    K_CRITICAL,
    K_HAS_N_EE,
    K_HAS_NORMAL,
    K_HAS_TOP,
    K_LEVELS,
    K_MODE,
    K_N_LEVELS,
    K_NEAREST,
    K_PLACEMENT,
    K_TOP_ROWS,
    LEVEL_BASE,
    PX_F_DISTANCE,
    PX_F_PAIRS,
    PX_F_SCALE,
    PX_F_STRIDE,
    PX_I_PAIRS,
    PX_I_STRIDE,
    R_SET_BASED,
    S_MAGNITUDE,
    S_MANIPULABILITY,
)
from tb_core.controller.pair_priority import in_priority_order, priority_order
from tb_core.controller.plan import IDENTITY, StackPlan
from tb_core.controller.policy import CA_NONE, avoidance_placement
from tb_core.controller.report import StepReport
from tb_core.tasks import TaskEval
from tb_core.validation import all_finite

if TYPE_CHECKING:
    from tb_core.controller.setup import StackSetup


class CompiledStep(StackPlan):
    """A controller stepped in one compiled call (see the module)."""

    def __init__(self, setup: StackSetup) -> None:
        super().__init__(setup)
        # the pairs the set-based distance tasks held at the last step, by key, slot by slot (their frozen state
        # follows the pair, not the slot: the slots are in `pair_priority` order)
        self._pair_keys: list[int] = []
        # the last proximity sensed and the same in the set-based distance tasks' priority order
        self._stacked: tuple[Proximity, Proximity] | None = None

    def acting(self, p: Proximity) -> Proximity:
        """The proximity as the stack acts on it: `p` with its pairs in the set-based distance tasks' priority order
        (`pair_priority`) if it is the one `sense` measured last, else `p`."""
        return self._stacked[1] if self._stacked is not None and self._stacked[0] is p else p

    @property
    def pairs_reordered(self) -> bool:
        """Whether the last step's set-based distance tasks acted on the pairs in an order other than nearest first."""
        return self._stacked is not None and self._stacked[1] is not self._stacked[0]

    def _pack_proximity(self, p: Proximity) -> tuple[np.ndarray, np.ndarray]:
        i, f = np.zeros_like(self.no_prox_i), np.zeros_like(self.no_prox_f)
        _pack_proximity_into(self.acting(p), i, f)
        return i, f

    def load(self, proximity: Proximity | None) -> None:
        """What the packed call reads besides the plan: the distances python-fcl measured, the base's rotation."""
        if proximity is not None:
            _pack_proximity_into(self.acting(proximity), self.prox_i, self.prox_f)
        robot = self.setup.robot
        if robot.root != "fixed":
            self.base_rotation[:] = robot.base_rotation()

    def report_of_bank(self, bank: int, proximity: Proximity | None) -> StepReport:
        """The report of the packed step that wrote `bank` (copies: the bank is written again two steps later),
        its command saturated."""
        out, code = self.out_banks[bank].copy(), self.code_banks[bank].tolist()
        report = self._report(out, code, proximity)
        report.command = out[self.at_saturated]
        return report

    def reset(self) -> None:
        """Forget the previous step (the backward differences start again from zero, nothing was frozen)."""
        self.has_prev[:] = 0
        self.frozen_prev[:] = 0
        self._pair_keys = []
        self._stacked = None

    def step(self, q: np.ndarray, v: np.ndarray, dt: float) -> StepReport:
        proximity = self.sense(q, v)
        return self.report(*self.solve(dt, proximity), q, v, dt)

    def sense(self, q: np.ndarray, v: np.ndarray) -> Proximity | None:
        """Pinocchio's kinematics, the entries' inputs, and the distances when python-fcl measures them."""
        setup, robot = self.setup, self.setup.robot
        robot.update(q, v, with_jdot=setup.with_jdot)
        for feed in self._feeds:
            feed(self.inputs)
        if setup.distances is None or self.fixed_points is not None:
            return None
        e = setup.avoidance.entry  # type: ignore[union-attr]
        proximity = measure(setup, robot)
        if e.role == "set-based" and setup.config.distances > 1:
            stacked = in_priority_order(proximity, priority_order(proximity.pairs, self._pair_keys))
            self._stacked = (proximity, stacked)
            self._follow_pairs(stacked)
        return proximity

    def _follow_pairs(self, proximity: Proximity) -> None:
        """Each set-based distance task's frozen state moved to the slot its pair holds now (in priority order), a
        pair new among them starting free."""
        keys = [pair.key for pair in proximity.pairs]
        if keys == self._pair_keys:
            return
        av = self.setup.tasks.index(self.setup.avoidance)  # type: ignore[arg-type]
        sb0, count = int(self.plan_i[av, I_SB0]), int(self.plan_i[av, I_N_SB])
        was = dict(zip(self._pair_keys, self.frozen_prev[sb0 : sb0 + count].tolist(), strict=False))
        now = [was.get(key, 0) for key in keys[:count]]
        self.frozen_prev[sb0 : sb0 + count] = 0
        self.frozen_prev[sb0 : sb0 + len(now)] = now
        self._pair_keys = keys[:count]

    def solve(self, dt: float, proximity: Proximity | None) -> tuple[np.ndarray, list[int], Proximity | None]:
        """The kernel: every entry evaluated, the references, the policy and the solve, into (out, codes)."""
        setup, robot = self.setup, self.setup.robot
        prox_i, prox_f = (self.no_prox_i, self.no_prox_f) if proximity is None else self._pack_proximity(proximity)
        out, codes = np.empty(self.size), np.zeros(self.codes_size, dtype=np.int64)
        Rb = robot.base_rotation() if robot.root != "fixed" else IDENTITY
        obstacles = setup.obstacles
        stack_kernel(
            robot.placements,
            robot.joint_jacobians,
            robot.joint_jacobian_rates,
            robot._supports,
            robot.q,
            robot.v,
            dt,
            Rb,
            self.plan_i,
            self.plan_f,
            self.frame_rows,
            self.sb_i,
            self.sb_f,
            self.ctrl_i,
            self.ctrl_f,
            self.monitor_rows,
            self.inputs,
            self.cp_frames,
            self.cp_offsets,
            obstacles.centres,
            obstacles.radii,
            obstacles.velocities,
            prox_i,
            prox_f,
            self.prev_J,
            self.prev_placements,
            self.prev_J_world,
            self.has_prev,
            self.frozen_prev,
            out,
            codes,
        )
        code = codes.tolist()
        if code[K_BAD_REPULSION]:
            raise ValueError(self.bad_repulsion(out))
        return out, code, proximity

    def report(
        self, out: np.ndarray, code: list[int], proximity: Proximity | None, q: np.ndarray, v: np.ndarray, dt: float
    ) -> StepReport:
        """The command (the controller saturates it) and the step's record, as views of `out`."""
        command = out[self.at_command]
        if not all_finite(command):
            raise FloatingPointError(self.non_finite(command))
        return self._report(out, code, proximity)

    def non_finite(self, command: np.ndarray) -> str:
        return f"{self.setup.config.solver} returned a non-finite command {command.tolist()}"

    def bad_repulsion(self, out: np.ndarray) -> str:
        magnitude = out[self.at_scalars][S_MAGNITUDE]
        return (
            f"{self.setup.avoidance.name}: bad repulsion direction "  # type: ignore[union-attr]
            f"{out[self.at_normal].tolist()} or magnitude {magnitude}"
        )

    def _report(self, out: np.ndarray, code: list[int], proximity: Proximity | None) -> StepReport:
        setup = self.setup
        command = out[self.at_command]
        evaluations, proximity = self._evaluations(out, code, proximity)
        # the solved stack: every equality level and the frozen set-based ones, top first
        names, roles = self.level_names, self.roles
        order, frozen = [], []
        for level in code[K_LEVELS : K_LEVELS + code[K_N_LEVELS]]:
            entry, scalar = divmod(level, LEVEL_BASE)
            is_frozen = scalar >= LEVEL_BASE // 2
            name = names[entry][scalar % (LEVEL_BASE // 2)]
            if roles[entry] != R_SET_BASED or is_frozen:
                order.append(name)
            if is_frozen:
                frozen.append(name)
        placement = code[K_PLACEMENT]
        if placement < 0:
            avoid = setup.avoidance
            placement = CA_NONE if avoid is None else avoidance_placement(order, avoid.name, setup.position_name)
        manipulability = out[self.at_scalars][S_MANIPULABILITY]
        nv, m = setup.robot.nv, code[K_TOP_ROWS]
        top_rows = out[self.at_top_rows : self.at_top_rows + m * nv].reshape(m, nv) if code[K_HAS_TOP] else None
        return StepReport(
            command,
            out[self.at_top] if code[K_HAS_TOP] else None,
            top_rows,
            tuple(order),
            code[K_MODE],
            tuple(frozen),
            proximity,
            placement,
            float(manipulability),
            evaluations,
            setup.tasks,
        )

    def _evaluations(
        self, out: np.ndarray, code: list[int], proximity: Proximity | None
    ) -> tuple[dict[str, TaskEval | None], Proximity | None]:
        """The step's evaluations, as views of `out`, and the proximity (measured in the kernel for fixed points)."""
        acc = self.setup.acceleration
        evaluations: dict[str, TaskEval | None] = {}
        for name, shares, is_avoidance, value, error, J, shape, jdot in self._views:
            if shares:
                evaluations[name] = evaluations[shares]
            elif is_avoidance and not code[K_AV_EVALUATED]:
                evaluations[name] = None
            else:
                evaluations[name] = TaskEval(out[value], out[error], out[J].reshape(shape), out[jdot] if acc else None)
        avoidance = self.setup.avoidance
        if avoidance is None:
            return evaluations, None
        if self.fixed_points is not None:
            proximity = self._fixed_proximity(out, code)
        assert proximity is not None
        if code[K_AV_EVALUATED]:
            # the task's control point and repulsion (the top-priority pair's), for viewers (repulsion_vector)
            task, top = avoidance.task, self.acting(proximity)
            task.set_point(top.frame_id, top.offset_local)  # type: ignore[attr-defined]
            task.direction = out[self.at_direction]  # type: ignore[attr-defined]
            task.magnitude = float(out[self.at_scalars][S_MAGNITUDE])  # type: ignore[attr-defined]
        return evaluations, proximity

    def _fixed_proximity(self, out: np.ndarray, code: list[int]) -> Proximity:
        """The fixed control points' proximity, as the kernel measured it (`PointProximity.measure`'s result)."""
        C = out[self.at_points].reshape(-1, 3)[:-1]
        critical = code[K_CRITICAL]
        if critical < 0:
            return NO_OBSTACLE._replace(control_points=C)
        d_minimal, d_min_ee = out[self.at_scalars][:2].tolist()
        return Proximity(
            critical,
            d_minimal,
            self.cp_frame_list[critical],
            self.cp_offsets[critical],
            out[self.at_normal] if code[K_HAS_NORMAL] else None,
            C[critical],
            self.setup.obstacles.centres[code[K_NEAREST]],
            d_min_ee,
            out[self.at_n_ee] if code[K_HAS_N_EE] else None,
            C,
            code[K_NEAREST],
        )


def _pack_proximity_into(p: Proximity, i: np.ndarray, f: np.ndarray) -> None:
    f[:] = 0.0
    i[:] = 0
    acted, scale = (p.pairs[0].acted, p.pairs[0].scale) if p.pairs else (p.d_minimal, 1.0)
    f[0], f[1], f[PX_F_SCALE], f[PX_F_DISTANCE] = acted, p.d_min_ee, scale, p.d_minimal
    if p.offset_local is not None:
        f[2:5] = p.offset_local
    if p.normal is not None:
        f[5:8] = p.normal
    if p.n_ee is not None:
        f[8:11] = p.n_ee
    # as many pairs as the layout holds (the proximity measures no more than the controller's `distances`)
    count = min(max(len(p.pairs), 1), (len(i) - PX_I_PAIRS) // PX_I_STRIDE + 1)
    i[:PX_I_PAIRS] = (p.critical, max(p.frame_id, 0), p.normal is not None, p.n_ee is not None, p.obstacle, count)
    for s, pair in enumerate(p.pairs[1:count]):
        i0, f0 = PX_I_PAIRS + PX_I_STRIDE * s, PX_F_PAIRS + PX_F_STRIDE * s
        i[i0], i[i0 + 1] = pair.frame_id, pair.obstacle
        f[f0], f[f0 + 1] = pair.acted, pair.scale
        f[f0 + 2 : f0 + 5], f[f0 + 5 : f0 + 8] = pair.offset_local, pair.normal


def measure(setup: StackSetup, robot: Any) -> Proximity:
    """The avoidance's distances this step: the nearest pair and, with `distances` k > 1, up to k - 1 more below
    eps2 (k = 1 is the TPM paper's single critical distance, eq. 22), a self pair near at rest read in thresholds
    of its own (`shape_proximity.rest_thresholds`) by either controller."""
    e = setup.avoidance.entry  # type: ignore[union-attr]
    k = setup.config.distances
    return setup.distances.measure(
        robot,
        setup.obstacles,
        e.eps2,
        e.eps_ee,
        always_normal=e.role == "set-based",
        count=k,
        eps1=e.eps1,
    )
