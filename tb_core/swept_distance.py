"""Closed-form distances between sphere-swept shapes (points, spheres, capsules), compiled.

A capsule is a segment swept by a sphere, a sphere a point swept by one: the distance of two such shapes is the
distance of their nearest axis points less both radii, exact where one of the two axes is a point (TPM paper,
eq. 22, for the links' capsules against the spheres of the teleop scenes). The robot's bodies are placed from
pinocchio's frame placements (`RobotModel.placements`, rows of a column-major rotation then a translation) in
the same call, so that a step reads every body and every obstacle in two kernels.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_EPS = 1e-12  # a gap shorter than this has no usable direction


@njit(cache=True)
def body_segments(placements: np.ndarray, frame_ids: np.ndarray, local_centre: np.ndarray, local_axis: np.ndarray,
                  half_length: np.ndarray, start: np.ndarray, end: np.ndarray) -> None:  # fmt: skip
    """World end points of each body's axis: a capsule `half_length` either side of its centre along its axis,
    both given in the body's frame; a point has half_length 0. Written into start and end (nb, 3)."""
    for i in range(frame_ids.shape[0]):
        row = placements[frame_ids[i]]
        for r in range(3):
            c = row[9 + r]
            a = 0.0
            for k in range(3):
                c += row[3 * k + r] * local_centre[i, k]  # R[r, k] sits at 3 k + r (column-major)
                a += row[3 * k + r] * local_axis[i, k]
            start[i, r] = c - half_length[i] * a
            end[i, r] = c + half_length[i] * a


@njit(cache=True)
def _closest_on_segment(start: np.ndarray, end: np.ndarray, point: np.ndarray) -> np.ndarray:
    axis = end - start
    length2 = axis @ axis
    t = 0.0 if length2 <= 0.0 else min(max(((point - start) @ axis) / length2, 0.0), 1.0)
    return start + t * axis


@njit(cache=True)
def _perpendicular(axis: np.ndarray) -> np.ndarray:
    """A unit vector normal to `axis` (world z for a zero axis): the push direction of a point lying on it."""
    norm = np.sqrt(axis @ axis)
    out = np.zeros(3)
    if norm <= _EPS:
        out[2] = 1.0
        return out
    least = np.argmin(np.abs(axis))
    u = axis / norm
    e = np.zeros(3)
    e[least] = 1.0
    out[0] = u[1] * e[2] - u[2] * e[1]
    out[1] = u[2] * e[0] - u[0] * e[2]
    out[2] = u[0] * e[1] - u[1] * e[0]
    return out / np.sqrt(out @ out)


@njit(cache=True)
def swept_distances(body_start: np.ndarray, body_end: np.ndarray, body_radius: np.ndarray, obstacle_start: np.ndarray,
                    obstacle_end: np.ndarray, obstacle_radius: np.ndarray, pairs: np.ndarray, distance: np.ndarray,
                    body_point: np.ndarray, obstacle_point: np.ndarray, normal: np.ndarray) -> None:  # fmt: skip
    """Distance, witness points and unit normal (obstacle towards body) of each (body i, obstacle j) in `pairs`,
    written at [i, j] of the outputs. One of each pair's axes must be a point (its start equals its end): a body
    segment against a point or sphere obstacle, or a point body against a capsule obstacle. A negative distance is
    a penetration depth. When the axis points coincide the normal is any normal to the segment."""
    for k in range(pairs.shape[0]):
        i, j = pairs[k, 0], pairs[k, 1]
        if np.all(obstacle_start[j] == obstacle_end[j]):  # the obstacle is a point: the nearest point of the body
            on_obstacle = obstacle_start[j].copy()
            on_body = _closest_on_segment(body_start[i], body_end[i], on_obstacle)
            axis = body_end[i] - body_start[i]
        else:  # the body is a point: the nearest point of the obstacle's axis
            on_body = body_start[i].copy()
            on_obstacle = _closest_on_segment(obstacle_start[j], obstacle_end[j], on_body)
            axis = obstacle_end[j] - obstacle_start[j]
        gap = on_body - on_obstacle
        norm = np.sqrt(gap @ gap)
        n = gap / norm if norm > _EPS else _perpendicular(axis)
        distance[i, j] = norm - body_radius[i] - obstacle_radius[j]
        body_point[i, j] = on_body - body_radius[i] * n
        obstacle_point[i, j] = on_obstacle + obstacle_radius[j] * n
        normal[i, j] = n


@njit(cache=True)
def segment_distance(point: np.ndarray, start: np.ndarray, end: np.ndarray) -> float:
    """Distance of a point to the segment [start, end]."""
    gap = point - _closest_on_segment(start, end, point)
    return np.sqrt(gap @ gap)
