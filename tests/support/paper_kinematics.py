"""Independent references for the papers' robots: the LWR's standard DH product (TPM paper, section IV-A) and the
inverse of the swimming manipulator's planar configuration map."""

from __future__ import annotations

import numpy as np

LWR_D = (0.0, 0.0, 0.4, 0.0, 0.39, 0.0, 0.078)
LWR_ALPHA = (np.pi / 2, -np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, 0.0)


def lwr_dh_transform(q: np.ndarray, upto: int = 7) -> np.ndarray:
    """T_0,upto as the product of T_{i-1,i} = Rz(q_i) Tz(d_i) Rx(alpha_i) (a_i = 0)."""
    T = np.eye(4)
    for i in range(upto):
        c, s = np.cos(q[i]), np.sin(q[i])
        ca, sa = np.cos(LWR_ALPHA[i]), np.sin(LWR_ALPHA[i])
        Ti = np.array(
            [[c, -s * ca, s * sa, 0.0], [s, c * ca, -c * sa, 0.0], [0.0, sa, ca, LWR_D[i]], [0.0, 0.0, 0.0, 1.0]]
        )
        T = T @ Ti
    return T


def pin_to_planar(q: np.ndarray) -> np.ndarray:
    """Inverse of `tb_core.robot.papers.planar_to_pin` (psi in (-pi, pi])."""
    return np.concatenate(([q[0], q[1], np.arctan2(q[3], q[2])], q[4:]))
