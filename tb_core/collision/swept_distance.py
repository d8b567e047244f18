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
def body_segments(
    placements: np.ndarray,
    frame_ids: np.ndarray,
    local_centre: np.ndarray,
    local_axis: np.ndarray,
    half_length: np.ndarray,
    start: np.ndarray,
    end: np.ndarray,
) -> None:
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
def _closest_on_segment(start: np.ndarray, end: np.ndarray, point: np.ndarray, out: np.ndarray) -> None:
    """The point of [start, end] nearest to `point`, into out (3,)."""
    length2, along = 0.0, 0.0
    for r in range(3):
        axis = end[r] - start[r]
        length2 += axis * axis
        along += (point[r] - start[r]) * axis
    t = 0.0 if length2 <= 0.0 else min(max(along / length2, 0.0), 1.0)
    for r in range(3):
        out[r] = start[r] + t * (end[r] - start[r])


@njit(cache=True)
def _perpendicular(axis: np.ndarray, out: np.ndarray) -> None:
    """A unit vector normal to `axis` (world z for a zero axis), into out: the push direction of a point on it."""
    norm = np.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
    if norm <= _EPS:
        out[0], out[1], out[2] = 0.0, 0.0, 1.0
        return
    least = np.argmin(np.abs(axis))
    u = axis / norm
    e = np.zeros(3)
    e[least] = 1.0
    out[0] = u[1] * e[2] - u[2] * e[1]
    out[1] = u[2] * e[0] - u[0] * e[2]
    out[2] = u[0] * e[1] - u[1] * e[0]
    out /= np.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])


@njit(cache=True)
def swept_distances(
    body_start: np.ndarray,
    body_end: np.ndarray,
    body_radius: np.ndarray,
    obstacle_start: np.ndarray,
    obstacle_end: np.ndarray,
    obstacle_radius: np.ndarray,
    pairs: np.ndarray,
    distance: np.ndarray,
    body_point: np.ndarray,
    obstacle_point: np.ndarray,
    normal: np.ndarray,
) -> None:
    """Distance, witness points and unit normal (obstacle towards body) of each (body i, obstacle j) in `pairs`,
    written at [i, j] of the outputs. One of each pair's axes must be a point (its start equals its end): a body
    segment against a point or sphere obstacle, or a point body against a capsule obstacle. A negative distance is
    a penetration depth. When the axis points coincide the normal is any normal to the segment."""
    on_body, on_obstacle, n = np.empty(3), np.empty(3), np.empty(3)
    for k in range(pairs.shape[0]):
        i, j = pairs[k, 0], pairs[k, 1]
        if np.all(obstacle_start[j] == obstacle_end[j]):  # the obstacle is a point: the nearest point of the body
            on_obstacle[:] = obstacle_start[j]
            _closest_on_segment(body_start[i], body_end[i], on_obstacle, on_body)
            s, e = body_start[i], body_end[i]
        else:  # the body is a point: the nearest point of the obstacle's axis
            on_body[:] = body_start[i]
            _closest_on_segment(obstacle_start[j], obstacle_end[j], on_body, on_obstacle)
            s, e = obstacle_start[j], obstacle_end[j]
        norm2 = 0.0
        for r in range(3):
            n[r] = on_body[r] - on_obstacle[r]
            norm2 += n[r] * n[r]
        norm = np.sqrt(norm2)
        if norm > _EPS:
            n /= norm
        else:
            _perpendicular(e - s, n)
        distance[i, j] = norm - body_radius[i] - obstacle_radius[j]
        for r in range(3):
            body_point[i, j, r] = on_body[r] - body_radius[i] * n[r]
            obstacle_point[i, j, r] = on_obstacle[r] + obstacle_radius[j] * n[r]
            normal[i, j, r] = n[r]


@njit(cache=True)
def segment_distance(point: np.ndarray, start: np.ndarray, end: np.ndarray) -> float:
    """Distance of a point to the segment [start, end]."""
    foot = np.empty(3)
    _closest_on_segment(start, end, point, foot)
    gap = point - foot
    return np.sqrt(gap[0] * gap[0] + gap[1] * gap[1] + gap[2] * gap[2])
