"""Repulsion of the TPM paper (section III-B): magnitude (eq. 23) and direction (nearest, or the mean of eqs. 25-26).

Kept apart from the geometry so that a simulation on point obstacles needs neither python-fcl nor trimesh.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

DirectionRule = Literal["nearest", "mean"]
# a mean of unit vectors shorter than this has no usable direction
_EPS = 1e-12


def repulsion_magnitude(
    d: float | np.ndarray, r_max: float, rho: float, gamma: float, cutoff: float | None = None
) -> float | np.ndarray:
    """Eq. 23: r_max / (1 + exp(gamma (2 d / rho - 1))) for d < cutoff, 0 from the cutoff on (default rho).

    r(rho / 2) = r_max / 2; with a large gamma r(0) ~ r_max and r(rho) ~ 0, so the cutoff at rho only removes
    a step of r_max / (1 + e^gamma). Scalars give a float, arrays an array.
    """
    if r_max < 0.0 or rho <= 0.0 or gamma <= 0.0:
        raise ValueError(
            f"need r_max >= 0, rho > 0 and gamma > 0, got r_max={r_max}, rho={rho}, gamma={gamma}"
        )
    cutoff = rho if cutoff is None else cutoff
    if isinstance(d, float | int):
        # the control step's case: one distance, without numpy's per-call overhead
        if not d < cutoff:
            return 0.0
        x = gamma * (2.0 * d / rho - 1.0)
        z = math.exp(-abs(x))
        return r_max * (z / (1.0 + z) if x >= 0.0 else 1.0 / (1.0 + z))
    d_arr = np.asarray(d, dtype=float)
    x = gamma * (2.0 * d_arr / rho - 1.0)
    # logistic through exp(-|x|), which cannot overflow for any gamma
    z = np.exp(-np.abs(x))
    r = r_max * np.where(x >= 0.0, z / (1.0 + z), 1.0 / (1.0 + z))
    r = np.where(d_arr < cutoff, r, 0.0)
    return float(r) if r.ndim == 0 else r


def nearest_direction(distances: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Unit vector from the nearest obstacle toward the point.

    distances (..., h), directions (..., h, 3) -> (..., 3); zero without obstacles (h = 0).
    """
    distances, directions = np.asarray(distances, dtype=float), np.asarray(directions, dtype=float)
    if distances.shape[-1] == 0:
        return np.zeros((*distances.shape[:-1], 3))
    nearest = np.argmin(distances, axis=-1)
    return np.take_along_axis(directions, nearest[..., None, None], axis=-2)[..., 0, :]


def mean_direction(distances: np.ndarray, directions: np.ndarray, surveillance: float) -> np.ndarray:
    """Eqs. 25-26: normalised mean of the unit vectors of the obstacles closer than `surveillance`.

    distances (..., h), directions (..., h, 3) -> (..., 3); zero when no obstacle is in the surveillance area,
    and the nearest direction when the unit vectors cancel out (a point midway between two obstacles).
    """
    distances, directions = np.asarray(distances, dtype=float), np.asarray(directions, dtype=float)
    inside = distances < surveillance
    count = inside.sum(axis=-1)
    total = np.einsum("...h,...hi->...i", inside.astype(float), directions)
    mean = total / np.maximum(count, 1)[..., None]
    norm = np.linalg.norm(mean, axis=-1)
    unit = mean / np.where(norm > _EPS, norm, 1.0)[..., None]
    cancelled = (count > 0) & (norm <= _EPS)
    if np.any(cancelled):
        unit = np.where(cancelled[..., None], nearest_direction(distances, directions), unit)
    return unit


def repulsion_vectors(
    distances: np.ndarray,
    directions: np.ndarray,
    r_max: float,
    rho: float,
    gamma: float,
    *,
    rule: DirectionRule = "mean",
    cutoff: float | None = None,
) -> np.ndarray:
    """Eq. 27: r(D_min) times the nearest or mean direction of every point.

    distances (..., h), directions (..., h, 3) -> (..., 3). The magnitude follows the nearest obstacle only,
    the mean direction every obstacle closer than the cutoff (default rho): the paper's hybrid rule, which
    stops the direction switching between two close obstacles.
    """
    distances = np.asarray(distances, dtype=float)
    cutoff = rho if cutoff is None else cutoff
    d_min = distances.min(axis=-1, initial=np.inf)
    magnitude = repulsion_magnitude(d_min, r_max, rho, gamma, cutoff)
    if rule == "mean":
        direction = mean_direction(distances, directions, cutoff)
    elif rule == "nearest":
        direction = nearest_direction(distances, directions)
    else:
        raise ValueError(f"direction rule must be 'nearest' or 'mean', got {rule!r}")
    return np.asarray(magnitude)[..., None] * direction
