"""Kinematics of the two robots (tb_core.robot.papers) and of the RobotModel cache (tb_core.robot.model).

References are independent of pinocchio: the LWR's standard DH product, the swimming manipulator's planar chain
written out by hand, the set-based paper's body-fixed velocity map J_xi (eq. 1) and finite differences.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
from support.models import random_q, robot
from support.paper_kinematics import LWR_ALPHA, LWR_D, lwr_dh_transform, pin_to_planar

from tb_core.robot.model import RobotModel
from tb_core.robot.papers import (
    ROBOTS,
    USM_BASE_FRAME,
    USM_EE_FRAME,
    USM_LINKS,
    load_robot,
    planar_to_pin,
)
from tb_core.robot.relative_frames import PREFIX as RELATIVE

SEEDS = [0, 1, 2, 3]
H = 1e-5  # central-difference step: truncation ~H^2, round-off ~1e-16/H, both far below the tolerances used


def planar_chain(xi: np.ndarray) -> tuple[list[np.ndarray], float]:
    """Joint positions 1..4 and head tip of the planar USM, and the head heading, summed link by link."""
    x, y, psi = xi[:3]
    angles = psi + np.concatenate(([0.0], np.cumsum(xi[3:])))  # heading of link i = psi + q_1 + ... + q_{i-1}
    p = np.array([x, y])
    points = []
    for length, theta in zip(USM_LINKS, angles, strict=True):
        p = p + length * np.array([np.cos(theta), np.sin(theta)])
        points.append(p)
    return points, float(angles[-1])


# ---------------------------------------------------------------------------------------------------- LWR


@pytest.mark.parametrize("seed", SEEDS)
def test_lwr_urdf_frames_equal_dh_product(seed):
    """Frames dh0..dh7 of the LWR URDF equal the standard-DH products T_0k(q) to 1e-12 (6 configurations per seed)."""
    lwr = robot("lwr")
    rng = np.random.default_rng(seed)
    for _ in range(6):
        q = random_q(lwr, rng)
        lwr.update(q)
        for k in range(8):
            placement = lwr.data.oMf[lwr.frame_id(f"dh{k}")]
            np.testing.assert_allclose(placement.homogeneous, lwr_dh_transform(q, k), rtol=0, atol=1e-12)


def test_dh_transform_is_a_product_of_rigid_motions():
    """lwr_dh_transform(q, k) = lwr_dh_transform(q, k-1) @ Rz(q_k) Tz(d_k) Rx(alpha_k), built with pinocchio's SE3."""
    rng = np.random.default_rng(7)
    q = rng.uniform(-np.pi, np.pi, 7)
    for k in range(1, 8):
        step = np.linalg.solve(lwr_dh_transform(q, k - 1), lwr_dh_transform(q, k))
        expected = (
            pin.SE3(pin.utils.rotate("z", q[k - 1]), np.zeros(3))
            * pin.SE3(np.eye(3), np.array([0.0, 0.0, LWR_D[k - 1]]))
            * pin.SE3(pin.utils.rotate("x", LWR_ALPHA[k - 1]), np.zeros(3))
        )
        np.testing.assert_allclose(step, expected.homogeneous, atol=1e-12)


# ---------------------------------------------------------------------------------------------------- USM


@pytest.mark.parametrize("seed", SEEDS)
def test_usm_head_tip_equals_planar_chain(seed):
    """USM at xi = (x, y, psi, q): joint i sits at the end of link i and the head tip at the end of link 5 (links
    0.507, 0.688, 0.831, 0.688, 0.474), heading psi + sum(q); checked to 1e-12."""
    usm = robot("usm")
    rng = np.random.default_rng(seed)
    for _ in range(6):
        xi = np.concatenate((rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi, 1), rng.uniform(-1.75, 1.75, 4)))
        usm.update(planar_to_pin(xi))
        points, heading = planar_chain(xi)
        tip = usm.frame(usm.frame_id(USM_EE_FRAME))
        np.testing.assert_allclose(tip.position, [*points[-1], 0.0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(tip.rotation, pin.utils.rotate("z", heading), rtol=0, atol=1e-12)
        for i in range(4):
            joint = usm.frame(usm.frame_id(f"joint{i + 1}"))
            np.testing.assert_allclose(joint.position, [*points[i], 0.0], rtol=0, atol=1e-12)
        base = usm.frame(usm.frame_id(USM_BASE_FRAME))
        np.testing.assert_allclose(base.position, [xi[0], xi[1], 0.0], rtol=0, atol=1e-12)


def test_usm_links_are_the_papers():
    """The link lengths are the set-based paper's (section V) and the URDF's joint offsets follow them."""
    assert USM_LINKS == (0.507, 0.688, 0.831, 0.688, 0.474)
    root = ET.parse(ROBOTS / "usm.urdf").getroot()
    offsets = [float(j.find("origin").get("xyz").split()[0]) for j in root.iter("joint")]
    assert offsets == list(USM_LINKS)


@pytest.mark.parametrize("seed", SEEDS)
def test_planar_to_pin_round_trip(seed):
    """pin_to_planar inverts planar_to_pin for psi in (-pi, pi], and planar_to_pin inverts pin_to_planar on valid q."""
    rng = np.random.default_rng(seed)
    usm = robot("usm")
    for _ in range(10):
        xi = np.concatenate((rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi, 1), rng.uniform(-2, 2, 4)))
        q = planar_to_pin(xi)
        assert q.shape == (usm.nq,)
        assert np.hypot(q[2], q[3]) == pytest.approx(1.0, abs=1e-15)
        np.testing.assert_allclose(pin_to_planar(q), xi, rtol=0, atol=1e-14)
        q2 = random_q(usm, rng)
        np.testing.assert_allclose(planar_to_pin(pin_to_planar(q2)), q2, rtol=0, atol=1e-14)
    # psi outside (-pi, pi] comes back wrapped
    xi = np.array([0.0, 0.0, 3 * np.pi / 2, 0, 0, 0, 0])
    assert pin_to_planar(planar_to_pin(xi))[2] == pytest.approx(-np.pi / 2, abs=1e-14)


@pytest.mark.parametrize("seed", SEEDS)
def test_planar_velocity_is_body_fixed(seed):
    """Pinocchio's planar velocity (u, v, r) is body-fixed: d/dt (x_b, y_b, psi_b) = (c u - s v, s u + c v, r)
    (J_xi of the set-based paper, eq. 1), both by integrating a small step and from the base frame's Jacobian."""
    usm = robot("usm")
    rng = np.random.default_rng(seed)
    for _ in range(5):
        q = random_q(usm, rng)
        nu = rng.normal(size=usm.nv)
        psi = pin_to_planar(q)[2]
        c, s = np.cos(psi), np.sin(psi)
        expected = np.array([c * nu[0] - s * nu[1], s * nu[0] + c * nu[1], nu[2]])
        xi_p = pin_to_planar(usm.integrate(q, H * nu))
        xi_m = pin_to_planar(usm.integrate(q, -H * nu))
        rate = (xi_p - xi_m) / (2 * H)
        rate[2] = np.angle(np.exp(1j * (xi_p[2] - xi_m[2]))) / (2 * H)  # unwrap the heading
        np.testing.assert_allclose(rate[:3], expected, rtol=0, atol=1e-8)
        np.testing.assert_allclose(rate[3:], nu[3:], rtol=0, atol=1e-8)
        usm.update(q)
        J = usm.frame(usm.frame_id(USM_BASE_FRAME)).jacobian
        np.testing.assert_allclose(J[[0, 1, 5]] @ nu, expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(J[[0, 1, 5], 3:], 0.0, atol=1e-15)  # the joints do not move the base


# ---------------------------------------------------------------------------------------------------- point()

ROBOT_NAMES = ["lwr", "usm", "lwr_freeflyer"]


def point_frames(rob: RobotModel) -> list[int]:
    """The model's frames that move as pinocchio moves them: all but the root and the arms' relative frames (whose
    Jacobian is one link's relative to another's, tested in test_arms.py)."""
    return [
        i
        for i, f in enumerate(rob.model.frames)
        if f.name not in ("universe", "root_joint") and not f.name.startswith(RELATIVE)
    ]


@pytest.mark.parametrize("name", [*ROBOT_NAMES, "panda", "ur5"])
@pytest.mark.parametrize("seed", SEEDS)
def test_point_jacobian_and_jdot_v_match_finite_differences(name, seed):
    """RobotModel.point(): the position's central difference along v equals J v, and (J(q+hv) - J(q-hv))/(2h) v
    equals the returned Jdot v, for random frames, offsets, configurations and velocities (floating bases included)."""
    rob = robot(name)
    rng = np.random.default_rng(seed)
    frames = point_frames(rob)
    for _ in range(4):
        q = random_q(rob, rng)
        v = rng.normal(size=rob.nv)
        fid = int(rng.choice(frames))
        offset = rng.uniform(-0.3, 0.3, 3)
        rob.update(q, v, with_jdot=True)
        p, J, jdot_v = rob.point(fid, offset)
        assert J.shape == (3, rob.nv) and jdot_v.shape == (3,)
        q_p, q_m = rob.integrate(q, H * v), rob.integrate(q, -H * v)
        rob.update(q_p)
        p_p, J_p, _ = rob.point(fid, offset)
        rob.update(q_m)
        p_m, J_m, _ = rob.point(fid, offset)
        scale = 1.0 + np.linalg.norm(v) ** 2
        np.testing.assert_allclose((p_p - p_m) / (2 * H), J @ v, rtol=0, atol=1e-7 * scale)
        np.testing.assert_allclose((J_p - J_m) / (2 * H) @ v, jdot_v, rtol=0, atol=1e-6 * scale)
        # the point is fixed in the frame: p = origin + R offset
        rob.update(q)
        fk = rob.frame(fid)
        np.testing.assert_allclose(p, fk.position + fk.rotation @ offset, atol=1e-14)


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_point_without_time_variation_has_no_jdot(name):
    """After update(q) without with_jdot the point's Jdot v is None, and its Jacobian is J_v - S(r) J_w."""
    rob = robot(name)
    rng = np.random.default_rng(11)
    q = random_q(rob, rng)
    rob.update(q)
    fid = point_frames(rob)[-1]
    offset = np.array([0.1, -0.2, 0.05])
    _, J, jdot_v = rob.point(fid, offset)
    assert jdot_v is None
    fk = rob.frame(fid)
    r = fk.rotation @ offset
    S = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    np.testing.assert_allclose(J, fk.jacobian[:3] - S @ fk.jacobian[3:], atol=1e-14)


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_random_q_is_valid(name):
    """random_q stays inside the joint limits and gives a unit complex number / quaternion for the root."""
    rob = robot(name)
    rng = np.random.default_rng(5)
    n_joints = rob.nv - rob.n_base
    lower = rob.model.lowerPositionLimit[-n_joints:]
    upper = rob.model.upperPositionLimit[-n_joints:]
    for _ in range(20):
        q = random_q(rob, rng)
        assert q.shape == (rob.nq,)
        assert np.all(q[-n_joints:] >= lower) and np.all(q[-n_joints:] <= upper)
        if rob.root == "planar":
            assert np.hypot(q[2], q[3]) == pytest.approx(1.0, abs=1e-14)
        elif rob.root == "freeflyer":
            assert np.linalg.norm(q[3:7]) == pytest.approx(1.0, abs=1e-14)


def test_root_kinds():
    """The root joint and base velocity size are detected from the model: fixed 0, planar 3, free-flyer 6."""
    assert (robot("lwr").root, robot("lwr").n_base, robot("lwr").nv) == ("fixed", 0, 7)
    assert (robot("usm").root, robot("usm").n_base, robot("usm").nq, robot("usm").nv) == ("planar", 3, 8, 7)
    ff = robot("lwr_freeflyer")
    assert (ff.root, ff.n_base, ff.nq, ff.nv) == ("freeflyer", 6, 14, 13)


# ---------------------------------------------------------------------------------------------------- errors


def test_from_urdf_missing_file(tmp_path):
    """A missing URDF raises FileNotFoundError naming the path."""
    missing = tmp_path / "nope.urdf"
    with pytest.raises(FileNotFoundError, match=r"nope\.urdf"):
        RobotModel.from_urdf(missing)


def test_from_urdf_bad_root_name():
    """An unknown root joint kind raises ValueError naming it."""
    with pytest.raises(ValueError, match="'spherical'"):
        RobotModel.from_urdf(ROBOTS / "lwr4.urdf", root="spherical")


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_update_rejects_wrong_lengths(name):
    """update() with q or v of the wrong length raises ValueError stating the expected shape."""
    rob = robot(name)
    with pytest.raises(ValueError, match=rf"q must have shape \({rob.nq},\)"):
        rob.update(np.zeros(rob.nq + 1))
    with pytest.raises(ValueError, match=rf"q must have shape \({rob.nq},\)"):
        rob.update(np.zeros(rob.nq - 1))
    with pytest.raises(ValueError, match=rf"v must have shape \({rob.nv},\)"):
        rob.update(pin.neutral(rob.model), np.zeros(rob.nv + 2))


def test_unknown_frame_is_a_key_error():
    """frame_id of a frame the model does not have raises KeyError naming it."""
    with pytest.raises(KeyError, match="no_such_frame"):
        robot("lwr").frame_id("no_such_frame")


@pytest.mark.parametrize("name", ["lwr", "usm", "panda", "ur5"])
def test_frame_kinematics_equal_pinocchios_frame_jacobians(name):
    """RobotModel.frame (the Jacobian shifted from pinocchio's joint Jacobians, compiled) equals pinocchio's own
    getFrameJacobian and getFrameJacobianTimeVariation (world-aligned axes) on every frame at random states (the
    arms' relative frames aside: test_arms.py holds their Jacobian to finite differences of the self distance)."""
    robot, _ = load_robot(name)
    rng = np.random.default_rng(11)
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    frames = [f for f in range(robot.model.nframes) if not robot.model.frames[f].name.startswith(RELATIVE)]
    for _ in range(10):
        q, v = random_q(robot, rng), rng.normal(size=robot.nv)
        robot.update(q, v, with_jdot=True)
        for f in frames:
            fk = robot.frame(f)
            np.testing.assert_allclose(fk.jacobian, pin.getFrameJacobian(robot.model, robot.data, f, lwa), atol=1e-14)
            dJ = pin.getFrameJacobianTimeVariation(robot.model, robot.data, f, lwa)
            np.testing.assert_allclose(fk.jdot_v, dJ @ v, atol=1e-12)
            np.testing.assert_array_equal(fk.position, robot.data.oMf[f].translation)
            np.testing.assert_array_equal(fk.rotation, robot.data.oMf[f].rotation)
