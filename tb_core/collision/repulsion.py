"""Repulsion of the TPM paper (section III-B), compiled: magnitude (eq. 23) and direction (nearest, or the mean of
eqs. 25-26) of one point against h obstacles.

Kept apart from the geometry so that a simulation on point obstacles needs neither python-fcl nor trimesh.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numba import njit

DirectionRule = Literal["nearest", "mean"]
# a mean of unit vectors shorter than this has no usable direction
_EPS = 1e-12


@njit(cache=True)
def magnitude_kernel(d: float, r_max: float, rho: float, gamma: float, cutoff: float) -> float:
    """Eq. 23 for parameters already checked (see `repulsion_magnitude`)."""
    if not d < cutoff:
        return 0.0
    x = gamma * (2.0 * d / rho - 1.0)
    # logistic through exp(-|x|), which cannot overflow for any gamma
    z = math.exp(-abs(x))
    return r_max * (z / (1.0 + z) if x >= 0.0 else 1.0 / (1.0 + z))


def check_repulsion(r_max: float, rho: float, gamma: float) -> None:
    """A ValueError naming the parameters unless r_max >= 0, rho > 0 and gamma > 0."""
    if not (r_max >= 0.0 and rho > 0.0 and gamma > 0.0):
        raise ValueError(f"need r_max >= 0, rho > 0 and gamma > 0, got r_max={r_max}, rho={rho}, gamma={gamma}")


def repulsion_magnitude(d: float, r_max: float, rho: float, gamma: float, cutoff: float | None = None) -> float:
    """Eq. 23: r_max / (1 + exp(gamma (2 d / rho - 1))) for d < cutoff, 0 from the cutoff on (default rho).

    r(rho / 2) = r_max / 2; with a large gamma r(0) ~ r_max and r(rho) ~ 0, so the cutoff at rho only removes
    a step of r_max / (1 + e^gamma).
    """
    check_repulsion(r_max, rho, gamma)
    return magnitude_kernel(float(d), r_max, rho, gamma, rho if cutoff is None else cutoff)


@njit(cache=True)
def nearest_direction(distances: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Unit vector from the nearest obstacle toward the point: distances (h,), directions (h, 3) -> (3,); zero
    without obstacles (h = 0)."""
    if distances.shape[0] == 0:
        return np.zeros(3)
    return directions[np.argmin(distances)].copy()


@njit(cache=True)
def mean_direction(distances: np.ndarray, directions: np.ndarray, surveillance: float) -> np.ndarray:
    """Eqs. 25-26: normalised mean of the unit vectors of the obstacles closer than `surveillance`.

    distances (h,), directions (h, 3) -> (3,); zero when no obstacle is in the surveillance area, and the
    nearest direction when the unit vectors cancel out (a point midway between two obstacles).
    """
    total = np.zeros(3)
    count = 0
    for i in range(distances.shape[0]):
        if distances[i] < surveillance:
            total += directions[i]
            count += 1
    if count == 0:
        return total
    mean = total / count
    norm = math.sqrt(mean[0] * mean[0] + mean[1] * mean[1] + mean[2] * mean[2])
    if norm <= _EPS:
        return nearest_direction(distances, directions)
    return mean / norm


def repulsion_vector(
    distances: np.ndarray,
    directions: np.ndarray,
    r_max: float,
    rho: float,
    gamma: float,
    *,
    rule: DirectionRule = "mean",
    cutoff: float | None = None,
) -> np.ndarray:
    """Eq. 27: r(D_min) times the nearest or mean direction of one point against h obstacles.

    The magnitude follows the nearest obstacle only, the mean direction every obstacle closer than the cutoff
    (default rho): the paper's hybrid rule, which stops the direction switching between two close obstacles.
    """
    distances = np.ascontiguousarray(distances, dtype=float)
    directions = np.ascontiguousarray(directions, dtype=float)
    cutoff = rho if cutoff is None else cutoff
    if rule == "mean":
        direction = mean_direction(distances, directions, cutoff)
    elif rule == "nearest":
        direction = nearest_direction(distances, directions)
    else:
        raise ValueError(f"direction rule must be 'nearest' or 'mean', got {rule!r}")
    d_min = float(distances.min(initial=np.inf))
    return repulsion_magnitude(d_min, r_max, rho, gamma, cutoff) * direction
