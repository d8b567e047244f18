"""Every task kind of tb_core.tasks against finite differences, the papers' formulas and its own contract.

Robots: the LWR (fixed base), the swimming manipulator (planar floating base) and the LWR on a free-flyer root.
Finite differences move along pinocchio's tangent space (robot.integrate), so they check Jacobians with respect to
the body-fixed base velocity followed by the joint rates (the set-based paper's zeta, eq. 1).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
from support.models import random_q, robot

from tb_core.robot.model import RobotModel
from tb_core.robot.papers import ROBOTS, USM_LINKS, planar_to_pin
from tb_core.solvers.set_based import frozen_rate, in_tangent_cone
from tb_core.tasks import (
    AvoidanceTask3D,
    BasePositionTask,
    FrameOrientationTask,
    FramePoseTask,
    FramePositionTask,
    JointPositionTask,
    ManipulabilityTask,
    PlanarHeadingTask,
    PointingTask,
    PostureTask,
    RelaxedAvoidanceTask,
    SetBasedTask,
    joint_limit_tasks,
    wrap_angle,
)

SEEDS = [0, 1, 2]
H = 1e-5  # central-difference step
ROBOT_NAMES = ["lwr", "usm", "lwr_freeflyer"]
# the arms of example-robot-data (tb_core.robot.urdf) in the finite-difference tests too
FD_ROBOTS = [*ROBOT_NAMES, "panda", "ur5"]
EE = {"lwr": "dh7", "usm": "head_tip", "lwr_freeflyer": "dh7", "panda": "panda_hand_tcp", "ur5": "tool0"}
MID = {"lwr": "dh4", "usm": "link3", "lwr_freeflyer": "dh4", "panda": "panda_link4", "ur5": "forearm_link"}
LINK = {"lwr": "dh5", "usm": "link4", "lwr_freeflyer": "dh5", "panda": "panda_link5", "ur5": "wrist_1_link"}


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    return pin.Quaternion(*rng.normal(size=4)).normalized().matrix()


def skew_matrix(a: np.ndarray) -> np.ndarray:
    """S(a) with S(a) b = a x b, written out."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def make_task(name: str, kind: str):
    """One task of the given kind on the given robot (None where the kind does not apply)."""
    rob = robot(name)
    planar = rob.root == "planar"
    n_joints = rob.nv - rob.n_base
    if kind == "position":
        axes = (0, 1) if planar else (0, 1, 2)
        return FramePositionTask("pos", rob, EE[name], np.full(len(axes), 0.2), axes=axes)
    if kind == "position_axes":
        axes = (1,) if planar else (0, 2)
        return FramePositionTask("pos_sub", rob, MID[name], np.full(len(axes), 0.1), axes=axes)
    if kind == "orientation":
        return FrameOrientationTask("ori", rob, EE[name], random_rotation(np.random.default_rng(3)))
    if kind == "pose":
        return (
            None
            if planar
            else FramePoseTask("pose", rob, EE[name], (0.2, 0.1, 0.3), random_rotation(np.random.default_rng(4)))
        )
    if kind == "heading":
        return PlanarHeadingTask("psi", rob, EE[name], 0.3) if planar else None
    if kind == "posture":
        return PostureTask("posture", rob, np.linspace(-0.5, 0.5, n_joints))
    if kind in ("pointing", "pointing_eq"):
        axis = (1.0, 0.0, 0.0) if planar else (0.0, 0.0, 1.0)
        direction = (1.0, 1.0, 0.0) if planar else (1.0, 0.0, 0.2)
        mode = "equality" if kind == "pointing_eq" else "inequality"
        return PointingTask("point", rob, EE[name], direction, 0.3, axis_local=axis, mode=mode)
    if kind == "relaxed_avoidance":
        task = RelaxedAvoidanceTask("avoid1", rob, LINK[name], (0.1, -0.05, 0.2))
        task.set_repulsion(np.array([0.3, -1.0, 0.4]), 0.7)
        return task
    if kind == "avoidance_3d":
        task = AvoidanceTask3D("avoid3", rob, MID[name], (-0.05, 0.1, 0.15))
        task.set_repulsion(np.array([-1.0, 0.2, 0.5]), 0.4)
        return task
    if kind == "base_position":
        if rob.root == "fixed":
            return None
        axes = (0, 1) if planar else (0, 1, 2)
        return BasePositionTask("base", rob, np.zeros(len(axes)), axes=axes)
    if kind == "joint":
        return JointPositionTask("joint", rob, 2)
    if kind.startswith("manipulability_"):
        rows = (0, 1, 5) if planar else (0, 1, 2, 3, 4, 5)
        return ManipulabilityTask("manip", rob, EE[name], rows=rows, measure=kind.split("_", 1)[1])
    raise AssertionError(kind)


VALUE_KINDS = [
    "position",
    "position_axes",
    "orientation",
    "pose",
    "heading",
    "posture",
    "pointing",
    "relaxed_avoidance",
    "avoidance_3d",
    "base_position",
    "joint",
    "manipulability_w2",
    "manipulability_w",
    "manipulability_condition",
    "manipulability_smin",
]
# manipulability tasks are velocity-level only: no Jdot v
JDOT_KINDS = [kind for kind in VALUE_KINDS if not kind.startswith("manipulability")]


def cases(kinds, names=ROBOT_NAMES):
    return [pytest.param(n, k, id=f"{n}-{k}") for n in names for k in kinds if make_task(n, k) is not None]


def value_difference(task, rob: RobotModel, q_p: np.ndarray, q_m: np.ndarray) -> np.ndarray:
    """value(q+) - value(q-), as a rotation vector for orientations and unwrapped for the planar heading."""
    rob.update(q_p)
    ev_p = task.evaluate(rob)
    R_p = rob.frame(task.frame_id).rotation if isinstance(task, FrameOrientationTask) else None
    rob.update(q_m)
    ev_m = task.evaluate(rob)
    if isinstance(task, FrameOrientationTask):
        return pin.log3(R_p @ rob.frame(task.frame_id).rotation.T)
    if isinstance(task, FramePoseTask):  # the position's difference, then the rotation's
        rob.update(q_p)
        R_p = rob.frame(task.frame_id).rotation
        rob.update(q_m)
        return np.concatenate((ev_p.value[:3] - ev_m.value[:3], pin.log3(R_p @ rob.frame(task.frame_id).rotation.T)))
    if isinstance(task, PlanarHeadingTask):
        return np.angle(np.exp(1j * (ev_p.value - ev_m.value)))
    return ev_p.value - ev_m.value


# ---------------------------------------------------------------------------------------------------- Jacobians


@pytest.mark.parametrize(("name", "kind"), cases(VALUE_KINDS, FD_ROBOTS))
@pytest.mark.parametrize("seed", SEEDS)
def test_jacobian_matches_finite_differences(name, kind, seed):
    """J v equals the central difference of the task value along random tangent directions v (rotation vector of
    R(q+) R(q-)^T for orientations, unwrapped for the heading), to ~1e-6 relative."""
    rob = robot(name)
    task = make_task(name, kind)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        q = random_q(rob, rng)
        v = rng.normal(size=rob.nv)
        rob.update(q)
        ev = task.evaluate(rob)
        assert ev.jacobian.shape == (task.dim, rob.nv)
        assert ev.value.shape == (task.dim,) and ev.error.shape == (task.dim,)
        Jv = ev.jacobian @ v
        fd = value_difference(task, rob, rob.integrate(q, H * v), rob.integrate(q, -H * v)) / (2 * H)
        tol = 1e-6 * max(1.0, np.linalg.norm(Jv), np.linalg.norm(v))
        np.testing.assert_allclose(fd, Jv, rtol=0, atol=tol)


@pytest.mark.parametrize(("name", "kind"), cases(JDOT_KINDS, FD_ROBOTS))
@pytest.mark.parametrize("seed", SEEDS)
def test_jdot_v_matches_finite_differences(name, kind, seed):
    """Jdot v from update(q, v, with_jdot=True) equals (J(q + h v) - J(q - h v)) / (2h) @ v."""
    rob = robot(name)
    task = make_task(name, kind)
    rng = np.random.default_rng(100 + seed)
    for _ in range(3):
        q = random_q(rob, rng)
        v = rng.normal(size=rob.nv)
        rob.update(q, v, with_jdot=True)
        jdot_v = task.evaluate(rob).jdot_v
        assert jdot_v is not None and jdot_v.shape == (task.dim,)
        rob.update(rob.integrate(q, H * v))
        J_p = task.evaluate(rob).jacobian.copy()
        rob.update(rob.integrate(q, -H * v))
        J_m = task.evaluate(rob).jacobian.copy()
        fd = (J_p - J_m) / (2 * H) @ v
        np.testing.assert_allclose(jdot_v, fd, rtol=0, atol=1e-6 * max(1.0, np.linalg.norm(v) ** 2))


@pytest.mark.parametrize(("name", "kind"), cases(["position", "orientation", "heading", "pointing"]))
def test_no_jdot_without_time_variation(name, kind):
    """After update(q) without with_jdot, Jdot v is None and the acceleration reference refuses to run."""
    rob = robot(name)
    task = make_task(name, kind)
    rob.update(random_q(rob, np.random.default_rng(0)))
    ev = task.evaluate(rob)
    assert ev.jdot_v is None
    with pytest.raises(RuntimeError, match="with_jdot"):
        task.acceleration_reference(ev, np.zeros(rob.nv))


# ---------------------------------------------------------------------------------------------------- values


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_frame_values_and_errors(name):
    """Position: value = frame origin on the chosen axes, error = desired - value; orientation: value = log3(R),
    error = log3(R_d R^T); base position: the root body's origin."""
    rob = robot(name)
    rng = np.random.default_rng(8)
    pos = make_task(name, "position_axes")
    ori = make_task(name, "orientation")
    base = make_task(name, "base_position")
    for _ in range(3):
        q = random_q(rob, rng)
        rob.update(q)
        placement = rob.data.oMf[rob.frame_id(MID[name])]
        ev = pos.evaluate(rob)
        np.testing.assert_allclose(ev.value, placement.translation[pos.axes], atol=1e-15)
        np.testing.assert_allclose(ev.error, pos.desired - ev.value, atol=1e-15)
        R = rob.data.oMf[rob.frame_id(EE[name])].rotation
        ev = ori.evaluate(rob)
        np.testing.assert_allclose(pin.exp3(ev.value), R, atol=1e-12)
        np.testing.assert_allclose(pin.exp3(ev.error), ori.desired @ R.T, atol=1e-12)
        if base is not None:
            np.testing.assert_allclose(base.evaluate(rob).value, q[: len(base.axes)], atol=1e-15)


def test_base_position_jacobian_is_eq_21():
    """USM base position: J = [[cos psi, -sin psi, 0...], [sin psi, cos psi, 0...]] (set-based paper, eq. 21)."""
    rob = robot("usm")
    task = make_task("usm", "base_position")
    rng = np.random.default_rng(4)
    for _ in range(5):
        psi = rng.uniform(-np.pi, np.pi)
        rob.update(planar_to_pin(np.concatenate((rng.normal(size=2), [psi], rng.uniform(-1, 1, 4)))))
        c, s = np.cos(psi), np.sin(psi)
        expected = np.zeros((2, 7))
        expected[:, :2] = [[c, -s], [s, c]]
        np.testing.assert_allclose(task.evaluate(rob).jacobian, expected, atol=1e-14)


def test_planar_heading_value_jacobian_and_wrapped_error():
    """USM head heading: psi_e = psi_b + q1 + .. + q4 wrapped, J = [0, 0, 1, 1, 1, 1, 1] (set-based paper, eq. 20),
    and the error is wrapped to (-pi, pi] even for a desired value several turns away."""
    rob = robot("usm")
    rng = np.random.default_rng(9)
    for _ in range(5):
        xi = np.concatenate((rng.normal(size=2), rng.uniform(-np.pi, np.pi, 1), rng.uniform(-1.75, 1.75, 4)))
        rob.update(planar_to_pin(xi))
        total = xi[2] + xi[3:].sum()
        offset = rng.uniform(-3, 3)
        task = PlanarHeadingTask("psi", rob, "head_tip", total + offset + 4 * np.pi)
        ev = task.evaluate(rob)
        assert np.angle(np.exp(1j * (ev.value[0] - total))) == pytest.approx(0.0, abs=1e-12)
        assert -np.pi < ev.value[0] <= np.pi
        np.testing.assert_allclose(ev.jacobian, [[0, 0, 1, 1, 1, 1, 1]], atol=1e-14)
        assert ev.error[0] == pytest.approx(offset, abs=1e-9)


def test_wrap_angle():
    """wrap_angle maps to (-pi, pi] and keeps the angle modulo 2 pi (pi stays pi, -pi becomes pi)."""
    a = np.random.default_rng(0).uniform(-20, 20, 200)
    w = wrap_angle(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.exp(1j * w), np.exp(1j * a), atol=1e-12)
    assert wrap_angle(np.pi) == np.pi and wrap_angle(-np.pi) == np.pi


def test_orientation_error_decreases_under_its_velocity_reference():
    """Moving with J v = K e (the velocity reference, set-based paper eq. 7) for a short step shrinks log3(R_d R^T):
    the error has the sign convention of the reference."""
    rob = robot("lwr")
    rng = np.random.default_rng(12)
    for _ in range(5):
        q = random_q(rob, rng)
        rob.update(q)
        R = rob.frame(rob.frame_id("dh7")).rotation
        task = FrameOrientationTask("ori", rob, "dh7", pin.exp3(rng.normal(size=3) * 0.3) @ R, gain=2.0)
        ev = task.evaluate(rob)
        v = np.linalg.pinv(ev.jacobian) @ task.velocity_reference(ev)
        rob.update(rob.integrate(q, 1e-3 * v))
        e_new = task.evaluate(rob).error
        expected = ev.error * (1 - 2.0 * 1e-3)
        np.testing.assert_allclose(e_new, expected, atol=1e-5 * np.linalg.norm(ev.error))


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_posture_and_joint_tasks(name):
    """Posture: value = the actuated joints, J = [0 | I], Jdot v = 0; JointPositionTask(k): q_k, J = e_(n_base+k)."""
    rob = robot(name)
    n_joints = rob.nv - rob.n_base
    q = random_q(rob, np.random.default_rng(1))
    rob.update(q, np.ones(rob.nv), with_jdot=True)
    posture = make_task(name, "posture")
    ev = posture.evaluate(rob)
    np.testing.assert_array_equal(ev.value, q[-n_joints:])
    np.testing.assert_array_equal(ev.jacobian, np.hstack((np.zeros((n_joints, rob.n_base)), np.eye(n_joints))))
    np.testing.assert_array_equal(ev.jdot_v, np.zeros(n_joints))
    np.testing.assert_allclose(ev.error, posture.desired - q[-n_joints:])
    for k in range(n_joints):
        ev = JointPositionTask("j", rob, k).evaluate(rob)
        assert ev.value[0] == q[rob.nq - n_joints + k]
        expected = np.zeros((1, rob.nv))
        expected[0, rob.n_base + k] = 1.0
        np.testing.assert_array_equal(ev.jacobian, expected)


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_avoidance_values(name):
    """Relaxed avoidance: value n . p_c, J = n^T J_c (TPM paper, eq. 29); 3-D avoidance: value p_c, J = J_c (eq. 28)."""
    rob = robot(name)
    rob.update(random_q(rob, np.random.default_rng(2)))
    relaxed = make_task(name, "relaxed_avoidance")
    full = make_task(name, "avoidance_3d")
    p, J, _ = rob.point(relaxed.frame_id, relaxed.offset_local)
    ev = relaxed.evaluate(rob)
    assert np.linalg.norm(relaxed.direction) == pytest.approx(1.0)
    assert ev.value[0] == pytest.approx(relaxed.direction @ p)
    np.testing.assert_allclose(ev.jacobian, relaxed.direction[None, :] @ J, atol=1e-15)
    p, J, _ = rob.point(full.frame_id, full.offset_local)
    ev = full.evaluate(rob)
    np.testing.assert_allclose(ev.value, p)
    np.testing.assert_allclose(ev.jacobian, J)


# ---------------------------------------------------------------------------------------------------- pointing


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_pointing_value_and_jacobian_eq_19(name):
    """Pointing: value z_d . z_e (TPM paper, eq. 16) and J_rp = z_d^T S(z_e)^T J_O (eq. 19) with explicit matrices."""
    rob = robot(name)
    rng = np.random.default_rng(21)
    task = make_task(name, "pointing")
    for _ in range(4):
        rob.update(random_q(rob, rng))
        fk = rob.frame(rob.frame_id(EE[name]))
        z_e = fk.rotation @ task.axis_local
        z_d = task.direction
        ev = task.evaluate(rob)
        assert ev.value[0] == pytest.approx(z_d @ z_e, abs=1e-14)
        J_O = fk.jacobian[3:]
        np.testing.assert_allclose(ev.jacobian, z_d[None, :] @ skew_matrix(z_e).T @ J_O, atol=1e-14)
        assert ev.error[0] == pytest.approx(np.cos(task.half_angle) - ev.value[0], abs=1e-14)
        np.testing.assert_allclose(task.axis(rob), z_e, atol=1e-15)


@pytest.mark.parametrize("name", ["lwr", "lwr_freeflyer"])
def test_pointing_activation(name):
    """Inequality pointing (TPM paper, eq. 21) is active iff the angle between z_e and z_d exceeds the half-angle;
    as an equality (eq. 16) it is always active."""
    rob = robot(name)
    rng = np.random.default_rng(30)
    ineq = make_task(name, "pointing")
    eq = make_task(name, "pointing_eq")
    checked = {True: 0, False: 0}
    for _ in range(40):
        rob.update(random_q(rob, rng))
        z_e = ineq.axis(rob)
        perp = np.cross(z_e, rng.normal(size=3))
        perp /= np.linalg.norm(perp)
        alpha = rng.uniform(0.05, 3.0)
        beta = alpha + rng.choice([-1.0, 1.0]) * rng.uniform(1e-3, 0.1)  # angle from z_e to z_d, off the cone
        beta = min(max(beta, 0.0), np.pi)
        for task in (ineq, eq):
            task.set_direction(np.cos(beta) * z_e + np.sin(beta) * perp)
            task.set_half_angle(alpha)
        outside = beta > alpha
        assert ineq.is_active(ineq.evaluate(rob)) == outside
        assert eq.is_active(eq.evaluate(rob))
        checked[outside] += 1
    assert checked[True] > 5 and checked[False] > 5


def test_pointing_normalizes_its_vectors():
    """Pointing direction and axis are stored as unit vectors and the desired value is cos(half-angle)."""
    rob = robot("lwr")
    task = PointingTask("p", rob, "dh7", (0.0, 3.0, 4.0), 0.5, axis_local=(0.0, 0.0, 2.0))
    np.testing.assert_allclose(task.direction, [0.0, 0.6, 0.8])
    np.testing.assert_allclose(task.axis_local, [0.0, 0.0, 1.0])
    assert task.desired[0] == pytest.approx(np.cos(0.5))


# ---------------------------------------------------------------------------------------------------- manipulability


def usm_eq_23(q2: float, q3: float) -> float:
    """sigma_a = det(J_M J_M^T) of the USM, set-based paper eq. 23, as printed."""
    _, l2, l3, l4, _ = USM_LINKS
    return (
        l2**2 * l3**2
        + l2**2 * l4**2
        + l3**2 * l4**2
        - l2**2 * l3**2 * np.cos(2 * q2)
        - l3**2 * l4**2 * np.cos(2 * q3)
        - l2**2 * l4**2 * np.cos(2 * q2 + 2 * q3)
        - l2 * l3 * l4**2 * np.cos(q2 + 2 * q3)
        - l2**2 * l3 * l4 * np.cos(2 * q2 + q3)
        + l2 * l3 * l4**2 * np.cos(q2)
        + l2**2 * l3 * l4 * np.cos(q3)
    )


def usm_manipulability(xi) -> float:
    rob = robot("usm")
    rob.update(planar_to_pin(xi))
    task = ManipulabilityTask("a", rob, "head_tip", rows=(0, 1, 5), measure="w2")
    return float(task.evaluate(rob).value[0])


@pytest.mark.parametrize("seed", SEEDS)
def test_usm_manipulability_equals_eq_23(seed):
    """On the USM with rows (x, y, psi) and measure w2 the value equals the closed form eq. 23 to 1e-10
    (20 random joint angles and base poses per seed)."""
    rng = np.random.default_rng(seed)
    for _ in range(20):
        xi = np.concatenate((rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi, 1), rng.uniform(-1.75, 1.75, 4)))
        assert usm_manipulability(xi) == pytest.approx(usm_eq_23(xi[4], xi[5]), abs=1e-10)


def test_usm_manipulability_papers_numbers():
    """At q = (0.4, 0.6, 0.6, 0.4) sigma_a is 1.376 to 3 decimals, and at q2 = q3 = 0 it is 0 (singular, eq. 23)."""
    assert round(usm_manipulability([0, 0, 0, 0.4, 0.6, 0.6, 0.4]), 3) == 1.376
    rng = np.random.default_rng(5)
    for _ in range(5):
        q1, q4 = rng.uniform(-1.75, 1.75, 2)
        xi = np.concatenate((rng.normal(size=2), [rng.uniform(-3, 3)], [q1, 0.0, 0.0, q4]))
        assert usm_manipulability(xi) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(
    ("name", "kind"),
    cases(["manipulability_w2", "manipulability_w", "manipulability_condition", "manipulability_smin"]),
)
def test_manipulability_gradient_matches_finite_differences_on_joints(name, kind):
    """The analytic gradient of every measure equals the central difference along each joint, one joint at a time."""
    rob = robot(name)
    task = make_task(name, kind)
    rng = np.random.default_rng(40)
    for _ in range(3):
        q = random_q(rob, rng)
        rob.update(q)
        ev = task.evaluate(rob)
        grad = ev.jacobian[0, rob.n_base :]
        fd = np.empty_like(grad)
        for k in range(len(grad)):
            e = np.zeros(rob.nv)
            e[rob.n_base + k] = H
            rob.update(rob.integrate(q, e))
            hi = task.evaluate(rob).value[0]
            rob.update(rob.integrate(q, -e))
            lo = task.evaluate(rob).value[0]
            fd[k] = (hi - lo) / (2 * H)
        np.testing.assert_allclose(grad, fd, rtol=0, atol=1e-6 * max(1.0, np.abs(fd).max()))


@pytest.mark.parametrize("measure", ["w2", "w", "condition", "smin"])
def test_manipulability_base_columns_are_zero_on_the_usm(measure):
    """The manipulability Jacobian's base columns are exactly zero (set-based paper, eq. 9: a function of q only)."""
    rob = robot("usm")
    rng = np.random.default_rng(6)
    task = ManipulabilityTask("m", rob, "head_tip", rows=(0, 1, 5), measure=measure)
    for _ in range(5):
        rob.update(random_q(rob, rng))
        ev = task.evaluate(rob)
        assert np.all(ev.jacobian[0, :3] == 0.0)
        assert np.any(ev.jacobian[0, 3:] != 0.0)


@pytest.mark.parametrize(
    ("name", "rows"),
    [
        ("usm", (0, 1, 5)),
        ("lwr_freeflyer", (0, 1, 2, 3, 4, 5)),
        ("lwr_freeflyer", (0, 1, 5)),
        ("lwr_freeflyer", (2, 3)),
    ],
)
@pytest.mark.parametrize("measure", ["w2", "w", "condition", "smin"])
def test_manipulability_is_invariant_to_the_base_pose(name, rows, measure):
    """Same joint angles, random base poses: same measure and gradient (J_M is taken in base axes, so it depends on
    the joints only, also on a subset of rows that a tilted base would mix in world axes)."""
    rob = robot(name)
    rng = np.random.default_rng(7)
    task = ManipulabilityTask("m", rob, EE[name], rows=rows, measure=measure)
    q = random_q(rob, rng)
    rob.update(q)
    ref = task.evaluate(rob)
    for _ in range(5):
        q2 = random_q(rob, rng)
        q2[rob.nq - (rob.nv - rob.n_base) :] = q[rob.nq - (rob.nv - rob.n_base) :]
        rob.update(q2)
        ev = task.evaluate(rob)
        assert ev.value[0] == pytest.approx(ref.value[0], rel=1e-10, abs=1e-12)
        np.testing.assert_allclose(ev.jacobian, ref.jacobian, rtol=0, atol=1e-9 * np.abs(ref.jacobian).max())


def test_manipulability_measures_on_the_fixed_lwr():
    """With a fixed base J_M is the end-effector Jacobian: w2 = det(J J^T), w = sqrt(w2) = prod(s_i),
    condition = s_max / s_min and smin = s_min of its singular values; error = desired - value."""
    rob = robot("lwr")
    rng = np.random.default_rng(13)
    tasks = {m: ManipulabilityTask(m, rob, "dh7", measure=m, desired=0.01) for m in ("w2", "w", "condition", "smin")}
    for _ in range(5):
        q = random_q(rob, rng)
        rob.update(q)
        data = rob.model.createData()
        J = pin.computeFrameJacobian(rob.model, data, q, rob.frame_id("dh7"), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        s = np.linalg.svd(J, compute_uv=False)
        expected = {"w2": np.linalg.det(J @ J.T), "w": np.prod(s), "condition": s[0] / s[-1], "smin": s[-1]}
        for m, task in tasks.items():
            ev = task.evaluate(rob)
            assert ev.value[0] == pytest.approx(expected[m], rel=1e-9), m
            assert ev.error[0] == pytest.approx(0.01 - ev.value[0], rel=1e-12, abs=1e-15)


def test_manipulability_gradient_is_finite_at_the_usm_singularity():
    """At q2 = q3 = 0 (w2 = 0) the w2 gradient stays finite and matches finite differences; w's gradient is zero."""
    rob = robot("usm")
    xi = np.array([0.3, -0.2, 0.7, 0.5, 0.0, 0.0, -0.4])
    q = planar_to_pin(xi)
    rob.update(q)
    w2 = ManipulabilityTask("a", rob, "head_tip", rows=(0, 1, 5), measure="w2")
    w = ManipulabilityTask("b", rob, "head_tip", rows=(0, 1, 5), measure="w")
    ev = w2.evaluate(rob)
    assert np.all(np.isfinite(ev.jacobian))
    for k in range(4):
        dxi = np.zeros(7)
        dxi[3 + k] = H
        fd = (usm_manipulability(xi + dxi) - usm_manipulability(xi - dxi)) / (2 * H)
        assert ev.jacobian[0, 3 + k] == pytest.approx(fd, abs=1e-8)
    rob.update(q)
    assert np.all(w.evaluate(rob).jacobian == 0.0)


def test_manipulability_has_no_acceleration_level():
    """ManipulabilityTask is velocity level only: Jdot v is None and acceleration_reference raises."""
    rob = robot("usm")
    rob.update(random_q(rob, np.random.default_rng(0)), np.ones(rob.nv), with_jdot=True)
    task = make_task("usm", "manipulability_w2")
    ev = task.evaluate(rob)
    assert ev.jdot_v is None
    with pytest.raises(NotImplementedError):
        task.acceleration_reference(ev, np.ones(rob.nv))


# ---------------------------------------------------------------------------------------------------- references


REFERENCE_KINDS = ["position", "orientation", "pose", "heading", "posture", "pointing", "base_position", "joint"]


@pytest.mark.parametrize(("name", "kind"), cases(REFERENCE_KINDS))
def test_velocity_and_acceleration_references(name, kind):
    """velocity_reference = rate + K e (set-based paper, eq. 7) and acceleration_reference =
    acc + Kd (rate - J v) + Kp e - Jdot v (TPM paper, eqs. 12 and 30), with the feed-forward in desired_rate and
    desired_acceleration and K (velocity_gain) apart from Kp (gain)."""
    rob = robot(name)
    rng = np.random.default_rng(50)
    task = make_task(name, kind)
    task.gain, task.damping, task.velocity_gain = 3.0, 1.7, 2.2
    rate, acc = rng.normal(size=task.dim), rng.normal(size=task.dim)
    task.desired_rate, task.desired_acceleration = rate, acc
    v = rng.normal(size=rob.nv)
    rob.update(random_q(rob, rng), v, with_jdot=True)
    ev = task.evaluate(rob)
    np.testing.assert_allclose(task.velocity_reference(ev), rate + 2.2 * ev.error, atol=1e-14)
    expected = acc + 1.7 * (rate - ev.jacobian @ v) + 3.0 * ev.error - ev.jdot_v
    np.testing.assert_allclose(task.acceleration_reference(ev, v), expected, atol=1e-13)


def test_default_damping_is_critical():
    """Without an explicit damping the acceleration-level gains are critically damped: Kd = 2 sqrt(Kp)."""
    rob = robot("lwr")
    task = FramePositionTask("p", rob, "dh7", [0, 0, 0], gain=9.0)
    assert task.damping == pytest.approx(6.0)
    assert FramePositionTask("p", rob, "dh7", [0, 0, 0], gain=9.0, damping=1.0).damping == 1.0


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_avoidance_references(name):
    """Avoidance tasks ask for the repulsion itself: r (1-D, eq. 29) or r n (3-D, eq. 28) as velocity reference,
    and the same minus Jdot v at the acceleration level."""
    rob = robot(name)
    rng = np.random.default_rng(51)
    v = rng.normal(size=rob.nv)
    rob.update(random_q(rob, rng), v, with_jdot=True)
    relaxed = make_task(name, "relaxed_avoidance")
    full = make_task(name, "avoidance_3d")
    n = rng.normal(size=3)
    relaxed.set_repulsion(n, 0.8)
    full.set_repulsion(n, 0.8)
    n_hat = n / np.linalg.norm(n)
    ev = relaxed.evaluate(rob)
    np.testing.assert_allclose(relaxed.velocity_reference(ev), [0.8])
    np.testing.assert_allclose(relaxed.acceleration_reference(ev, v), 0.8 - ev.jdot_v)
    ev = full.evaluate(rob)
    np.testing.assert_allclose(full.velocity_reference(ev), 0.8 * n_hat)
    np.testing.assert_allclose(full.acceleration_reference(ev, v), 0.8 * n_hat - ev.jdot_v)


# ---------------------------------------------------------------------------------------------------- set-based


def scalar_task(gain: float = 1.0):
    return JointPositionTask("j", robot("lwr"), 0, gain=gain)


@pytest.mark.parametrize(("lower", "upper"), [(-1.0, 2.0), (-math.inf, 0.5), (0.3, math.inf)])
def test_tangent_cone_eq_8(lower, upper):
    """in_tangent_cone (set-based paper, eq. 8): at or below lower only rate >= 0; strictly inside any rate;
    at or above upper only rate <= 0."""
    rng = np.random.default_rng(60)
    for rate in [*rng.normal(size=5), 0.0, -0.0, 1e-300, -1e-300]:
        for value in (lower, lower - 0.1):
            if math.isfinite(value):
                assert in_tangent_cone(value, rate, lower, upper) == (rate >= 0.0)
        for value in (upper, upper + 0.1):
            if math.isfinite(value):
                assert in_tangent_cone(value, rate, lower, upper) == (rate <= 0.0)
        for value in np.linspace(max(lower, -5), min(upper, 5), 7)[1:-1]:
            assert in_tangent_cone(value, rate, lower, upper)


def test_frozen_rate():
    """A frozen task's velocity reference is gain * (bound - sigma), at the bound it reached."""
    assert frozen_rate(-1.2, -1.0, 1.0, 2.5, -1.0, 1.0) == pytest.approx(2.5 * 0.2)
    assert frozen_rate(1.3, -1.0, 1.0, 2.5, -1.0, 1.0) == pytest.approx(2.5 * -0.3)
    assert frozen_rate(1.0, -1.0, 1.0, 2.5, -1.0, 1.0) == 0.0


def test_frozen_rate_holds_inside_a_hysteresis_band():
    """A task held by its hysteresis band (bounds in use -0.8, 0.8 inside its set's -1, 1) is held where it froze
    between the two (rate zero: no pull out to the band's edge), and brought back to its own bound beyond it."""
    assert frozen_rate(-0.9, -0.8, 0.8, 2.5, -1.0, 1.0) == 0.0
    assert frozen_rate(0.85, -0.8, 0.8, 2.5, -1.0, 1.0) == 0.0
    assert frozen_rate(-1.2, -0.8, 0.8, 2.5, -1.0, 1.0) == pytest.approx(2.5 * 0.2)
    assert frozen_rate(1.3, -0.8, 0.8, 2.5, -1.0, 1.0) == pytest.approx(2.5 * -0.3)


@pytest.mark.parametrize(
    ("lower", "upper"), [(1.0, 1.0), (2.0, 1.0), (math.nan, 1.0), (0.0, math.nan), (math.inf, math.inf)]
)
def test_bad_bounds(lower, upper):
    """A valid set needs lower < upper and no NaN: otherwise ValueError naming the task."""
    with pytest.raises(ValueError, match=r"^j: "):
        SetBasedTask(scalar_task(), lower, upper)
    sb = SetBasedTask(scalar_task(), 0.0, 1.0)
    with pytest.raises(ValueError, match="lower < upper"):
        sb.set_bounds(lower, upper)


def test_set_based_task_must_be_scalar():
    """Only scalar tasks can be set-based."""
    with pytest.raises(ValueError, match="scalar"):
        SetBasedTask(make_task("lwr", "position"), 0.0, 1.0)


# ---------------------------------------------------------------------------------------------------- joint limits


def urdf_limits(path) -> list[tuple[float, float]]:
    root = ET.parse(path).getroot()
    return [
        (float(j.find("limit").get("lower")), float(j.find("limit").get("upper")))
        for j in root.iter("joint")
        if j.get("type") == "revolute"
    ]


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_joint_limit_tasks(name):
    """joint_limit_tasks: one set-based task per actuated joint with the URDF's limits (shrunk by the margin),
    value q_k and Jacobian e_(n_base+k)."""
    rob = robot(name)
    limits = urdf_limits(ROBOTS / ("usm.urdf" if name == "usm" else "lwr4.urdf"))
    tasks = joint_limit_tasks(rob)
    assert len(tasks) == len(limits) == rob.nv - rob.n_base
    q = random_q(rob, np.random.default_rng(70))
    rob.update(q)
    for k, (sb, (lo, hi)) in enumerate(zip(tasks, limits, strict=True)):
        assert (sb.lower, sb.upper) == pytest.approx((lo, hi), abs=1e-12)
        ev = sb.task.evaluate(rob)
        assert ev.value[0] == q[rob.nq - len(limits) + k]
        expected = np.zeros((1, rob.nv))
        expected[0, rob.n_base + k] = 1.0
        np.testing.assert_array_equal(ev.jacobian, expected)
        assert sb.lower < ev.value[0] < sb.upper  # random_q stays inside the limits
    shrunk = joint_limit_tasks(rob, margin=0.1, gain=4.0)
    for sb, (lo, hi) in zip(shrunk, limits, strict=True):
        assert (sb.lower, sb.upper) == pytest.approx((lo + 0.1, hi - 0.1), abs=1e-12)
        assert sb.task.gain == 4.0
    assert len({sb.name for sb in tasks}) == len(tasks)


# ---------------------------------------------------------------------------------------------------- bad inputs


def test_bad_inputs_raise_value_errors_naming_the_value():
    """NaN or wrong-length desired values, zero directions, out-of-range half-angles, bad axes, rows, measures,
    gains and joint indices raise ValueError whose message names the offending value."""
    lwr, usm = robot("lwr"), robot("usm")
    with pytest.raises(ValueError, match=r"ee\.desired must be finite"):
        FramePositionTask("ee", lwr, "dh7", [0.0, math.nan, 0.0])
    with pytest.raises(ValueError, match=r"ee\.desired must have 3 elements"):
        FramePositionTask("ee", lwr, "dh7", [0.0, 0.0])
    with pytest.raises(ValueError, match=r"ee\.desired must have 2 elements"):
        FramePositionTask("ee", usm, "head_tip", [0.0, 0.0, 0.0], axes=(0, 1))
    with pytest.raises(ValueError, match="axes"):
        FramePositionTask("ee", lwr, "dh7", [0.0], axes=(3,))
    with pytest.raises(ValueError, match=r"psi\.desired must be finite"):
        PlanarHeadingTask("psi", usm, "head_tip", math.inf)
    with pytest.raises(ValueError, match=r"ori\.desired"):
        FrameOrientationTask("ori", lwr, "dh7", np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match=r"ori\.desired"):
        FrameOrientationTask("ori", lwr, "dh7", np.eye(2))
    with pytest.raises(ValueError, match=r"posture\.desired must have 7 elements"):
        PostureTask("posture", lwr, np.zeros(4))
    with pytest.raises(ValueError, match=r"pt\.direction must be a non-zero vector"):
        PointingTask("pt", lwr, "dh7", (0.0, 0.0, 0.0), 0.3)
    with pytest.raises(ValueError, match=r"pt\.axis_local must be a non-zero vector"):
        PointingTask("pt", lwr, "dh7", (1.0, 0.0, 0.0), 0.3, axis_local=(0.0, 0.0, 0.0))
    for bad in (-0.1, np.pi + 0.01, math.nan):
        with pytest.raises(ValueError, match=r"pt\.half_angle"):
            PointingTask("pt", lwr, "dh7", (1.0, 0.0, 0.0), bad)
    with pytest.raises(ValueError, match=r"pt\.mode"):
        PointingTask("pt", lwr, "dh7", (1.0, 0.0, 0.0), 0.3, mode="cone")
    with pytest.raises(ValueError, match=r"m\.measure"):
        ManipulabilityTask("m", lwr, "dh7", measure="volume")
    with pytest.raises(ValueError, match=r"m\.rows"):
        ManipulabilityTask("m", lwr, "dh7", rows=(0, 6))
    with pytest.raises(ValueError, match=r"g\.gain"):
        FramePositionTask("g", lwr, "dh7", [0, 0, 0], gain=-1.0)
    with pytest.raises(ValueError, match=r"g\.damping"):
        FramePositionTask("g", lwr, "dh7", [0, 0, 0], damping=math.nan)
    with pytest.raises(ValueError, match="joint index"):
        JointPositionTask("j", usm, 4)
    with pytest.raises(ValueError, match="fixed base"):
        BasePositionTask("b", lwr, [0, 0, 0])
    avoid = RelaxedAvoidanceTask("av", lwr, "dh5")
    with pytest.raises(ValueError, match="av"):
        avoid.set_repulsion(np.zeros(3), 1.0)
    with pytest.raises(ValueError, match="av"):
        avoid.set_repulsion(np.ones(3), math.nan)


@pytest.mark.parametrize(
    "factory",
    [
        lambda r: FramePositionTask("t", r, "nowhere", [0, 0, 0]),
        lambda r: FrameOrientationTask("t", r, "nowhere", np.eye(3)),
        lambda r: PointingTask("t", r, "nowhere", (1, 0, 0), 0.3),
        lambda r: ManipulabilityTask("t", r, "nowhere"),
        lambda r: PlanarHeadingTask("t", r, "nowhere", 0.0),
        lambda r: AvoidanceTask3D("t", r, "nowhere"),
    ],
)
def test_unknown_frame_is_a_key_error(factory):
    """A task on a frame the robot does not have raises KeyError naming the frame."""
    with pytest.raises(KeyError, match="nowhere"):
        factory(robot("lwr"))


CONTINUOUS_URDF = """<?xml version="1.0"?>
<robot name="two">
  <link name="base"/>
  <joint name="spin" type="continuous"><parent link="base"/><child link="a"/><axis xyz="0 0 1"/></joint>
  <link name="a"/>
  <joint name="lift" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0.3 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <link name="b"/>
</robot>
"""


def test_posture_and_joint_limits_with_a_continuous_joint(tmp_path):
    """A continuous joint (nq = 2, nv = 1) before a revolute one: the posture error is pinocchio's difference
    (the angle, not cos/sin), and joint limits go only to the one-dof joint with finite limits."""
    path = tmp_path / "two.urdf"
    path.write_text(CONTINUOUS_URDF)
    rob = RobotModel.from_urdf(path)
    assert (rob.nq, rob.nv) == (3, 2)
    q = np.array([np.cos(0.5), np.sin(0.5), 0.2])
    rob.update(q)
    task = PostureTask("posture", rob, [1.0, 0.0, -0.1])
    ev = task.evaluate(rob)
    np.testing.assert_allclose(ev.error, [-0.5, -0.3], atol=1e-12)
    limits = joint_limit_tasks(rob)
    assert len(limits) == 1 and (limits[0].lower, limits[0].upper) == (-1.0, 1.0)
    assert limits[0].task.evaluate(rob).value[0] == pytest.approx(0.2)
    np.testing.assert_array_equal(limits[0].task.evaluate(rob).jacobian, [[0.0, 1.0]])


def test_pose_task_is_the_position_and_orientation_tasks_stacked():
    """A pose task's value, error, Jacobian and Jdot v are the position task's above the orientation task's, on
    the same frame and targets."""
    rob = robot("lwr")
    R_d = random_rotation(np.random.default_rng(7))
    pose = FramePoseTask("pose", rob, EE["lwr"], (0.2, 0.1, 0.3), R_d)
    position = FramePositionTask("p", rob, EE["lwr"], (0.2, 0.1, 0.3))
    orientation = FrameOrientationTask("o", rob, EE["lwr"], R_d)
    rng = np.random.default_rng(8)
    rob.update(random_q(rob, rng), rng.normal(size=rob.nv), with_jdot=True)
    ev, ev_p, ev_o = pose.evaluate(rob), position.evaluate(rob), orientation.evaluate(rob)
    for field in ("value", "error", "jacobian", "jdot_v"):
        np.testing.assert_array_equal(getattr(ev, field), np.concatenate((getattr(ev_p, field), getattr(ev_o, field))))
