"""Small conversions between viser's poses (wxyz quaternions, segment arrays) and rotation matrices."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin


def quat_to_matrix(wxyz: np.ndarray) -> np.ndarray:
    return pin.Quaternion(float(wxyz[0]), float(wxyz[1]), float(wxyz[2]), float(wxyz[3])).normalized().matrix()


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    q = pin.Quaternion(np.asarray(R, dtype=float))
    return np.array([q.w, q.x, q.y, q.z])


def heading_to_quat(heading: float) -> np.ndarray:
    """The wxyz of a yaw of `heading` rad about +z (a planar target)."""
    return np.array([math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2)])


def rotation_from_z(axis: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is `axis` (the cone's axis)."""
    z = np.asarray(axis, dtype=float)
    z = z / (np.linalg.norm(z) or 1.0)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack((x, np.cross(z, x), z))


def polyline(points: np.ndarray) -> np.ndarray:
    """Consecutive point pairs (N-1, 2, 3) of a polyline, for add_line_segments."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(p) < 2:
        p = np.zeros((2, 3))
    return np.stack((p[:-1], p[1:]), axis=1)
