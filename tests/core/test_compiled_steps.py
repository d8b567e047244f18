"""The compiled pieces of the control step against independent formulas: the integrators, the backward-difference
Jdot v, the cached base rotation and the fused task kernels, on the real robots (pinocchio)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from tb_core.controller.stack_tasks import backward_jdot_v_kernel
from tb_core.robot.papers import load_lwr, load_usm, planar_to_pin
from tb_core.scenario.simulation import integrate_joints, integrate_planar
from tb_core.tasks import PointingTask, RelaxedAvoidanceTask


def test_integrate_joints_matches_the_double_integrator_and_the_velocity_step() -> None:
    """Acceleration: q + qdot dt + qddot dt^2 / 2 and qdot + qddot dt; velocity: q + qdot dt, its qddot the change of
    qdot over dt (written out here element by element)."""
    rng = np.random.default_rng(3)
    q, qdot, command, dt = rng.normal(size=7), rng.normal(size=7), rng.normal(size=7), 1e-3
    q1, v1, a1 = integrate_joints(q, qdot, command, dt, True)
    for i in range(7):
        assert q1[i] == pytest.approx(q[i] + qdot[i] * dt + 0.5 * command[i] * dt**2, abs=1e-15)
        assert v1[i] == pytest.approx(qdot[i] + command[i] * dt, abs=1e-15)
    np.testing.assert_array_equal(a1, command)
    q2, v2, a2 = integrate_joints(q, qdot, command, dt, False)
    np.testing.assert_allclose(q2, [q[i] + command[i] * dt for i in range(7)], atol=1e-15)
    np.testing.assert_array_equal(v2, command)
    np.testing.assert_allclose(a2, [(command[i] - qdot[i]) / dt for i in range(7)], atol=1e-9)


def test_integrate_planar_moves_the_base_along_its_rotated_velocity() -> None:
    """Set-based paper, eq. 1: over a small step the base moves by pinocchio's planar-joint exponential of the body
    velocity (u, v, r) to first order in dt, and the joints by qd dt exactly."""
    usm = load_usm()
    rng = np.random.default_rng(4)
    xi = np.concatenate(([0.3, -0.2, 2.5], rng.normal(size=usm.nv - 3)))
    zeta = rng.normal(size=usm.nv)
    dt = 1e-6
    moved = integrate_planar(xi, zeta, dt)
    exact = pin.integrate(usm.model, planar_to_pin(xi), zeta * dt)
    np.testing.assert_allclose(moved[:2], exact[:2], atol=1e-11)
    assert moved[2] == pytest.approx(xi[2] + zeta[2] * dt, abs=1e-15)
    assert math.atan2(exact[3], exact[2]) == pytest.approx(moved[2], abs=1e-11)
    np.testing.assert_allclose(moved[3:], xi[3:] + dt * zeta[3:], atol=1e-15)


def test_backward_difference_converges_to_pinocchio_jdot_v() -> None:
    """(J(q) - J(q - v dt)) / dt v tends to the analytic Jdot v of pinocchio's frame Jacobian time variation as
    dt -> 0 (first order: the error shrinks with dt)."""
    lwr = load_lwr()
    rng = np.random.default_rng(5)
    q, v = pin.randomConfiguration(lwr.model), rng.normal(size=7)
    fid = lwr.frame_id("dh7")
    lwr.update(q, v, with_jdot=True)
    analytic = lwr.frame(fid).jdot_v
    J_now = lwr.frame(fid).jacobian
    errors = []
    for dt in (1e-3, 1e-4):
        lwr.update(pin.integrate(lwr.model, q, -v * dt))
        J_before = lwr.frame(fid).jacobian
        errors.append(float(np.abs(backward_jdot_v_kernel(J_now, J_before, dt, v) - analytic).max()))
    assert errors[1] < 0.2 * errors[0]
    assert errors[1] < 1e-2 * max(1.0, float(np.abs(analytic).max()))


def test_base_rotation_follows_every_update() -> None:
    """The base rotation cached per update is pinocchio's oMi[1] rotation at the latest q, never a stale one;
    a fixed base has the identity."""
    usm = load_usm()
    rng = np.random.default_rng(6)
    for _ in range(3):
        q = pin.randomConfiguration(usm.model, -np.ones(usm.nq), np.ones(usm.nq))
        q[2:4] = (math.cos(a := rng.uniform(-3, 3)), math.sin(a))
        usm.update(q)
        np.testing.assert_array_equal(usm.base_rotation(), usm.data.oMi[1].rotation)
    lwr = load_lwr()
    lwr.update(pin.neutral(lwr.model))
    np.testing.assert_array_equal(lwr.base_rotation(), np.eye(3))


def test_pointing_and_relaxed_kernels_match_their_definitions() -> None:
    """Pointing (TPM paper, eqs. 16, 19): value z_d . z_e and row (z_e x z_d)^T J_O with numpy's cross product;
    relaxed avoidance (eq. 29): value n . p_c, row n^T J_c and n . Jdot_c v from the point's kinematics."""
    lwr = load_lwr()
    rng = np.random.default_rng(7)
    q, v = pin.randomConfiguration(lwr.model), rng.normal(size=7)
    lwr.update(q, v, with_jdot=True)
    z_d = np.array([0.2, -0.5, 0.8]) / np.linalg.norm([0.2, -0.5, 0.8])
    pointing = PointingTask("pt", lwr, "dh7", z_d, 0.3)
    ev = pointing.evaluate(lwr)
    fk = lwr.frame(pointing.frame_id)
    z_e = fk.rotation @ np.array([0.0, 0.0, 1.0])
    assert ev.value[0] == pytest.approx(z_d @ z_e, abs=1e-15)
    np.testing.assert_allclose(ev.jacobian, [np.cross(z_e, z_d) @ fk.jacobian[3:]], atol=1e-14)
    relaxed = RelaxedAvoidanceTask("ca", lwr, "dh5", (0.01, 0.02, 0.03))
    n = np.array([0.0, 0.6, 0.8])
    relaxed.set_repulsion(n, 0.5)
    ev = relaxed.evaluate(lwr)
    p, J, jdot_v = lwr.point(relaxed.frame_id, relaxed.offset_local)
    assert ev.value[0] == pytest.approx(n @ p, abs=1e-15)
    np.testing.assert_allclose(ev.jacobian, [n @ J], atol=1e-15)
    assert ev.jdot_v[0] == pytest.approx(n @ jdot_v, abs=1e-14)
    lwr.update(q)
    assert relaxed.evaluate(lwr).jdot_v is None


def test_log3_equals_pinocchio_and_inverts_exp3_near_zero_and_pi() -> None:
    """The compiled log3 (the orientation task's value and error) gives pinocchio's rotation vector to 1e-10, and
    exp3 of it is the rotation again to 1e-11, for random axes at any angle, at tiny angles and within 2e-3 rad of
    pi (at pi exactly, either sign of the axis is the same rotation)."""
    from tb_core.tasks.frame_orientation import log3

    rng = np.random.default_rng(5)
    for k in range(6000):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        theta = (rng.uniform(0, np.pi), rng.uniform(0, 1e-3), np.pi - rng.uniform(0, 2e-3), 0.0, np.pi)[k % 5]
        R = pin.exp3(axis * theta)
        w, w_pin = log3(np.ascontiguousarray(R)), pin.log3(R)
        gap = np.abs(w - w_pin).max()
        if theta == np.pi:
            gap = min(gap, np.abs(w + w_pin).max())
        assert gap < 1e-10, (theta, w, w_pin)
        np.testing.assert_allclose(pin.exp3(w), R, atol=1e-11)
