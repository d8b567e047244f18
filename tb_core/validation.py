"""Checks of user-given numbers: a float array or number back, or a ValueError that names the bad value; and the
control step's compiled check that its arrays stayed finite."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit


def finite_array(x: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    """x as a float array of the given shape."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be numbers, got {x!r}") from exc
    if arr.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr.tolist()}")
    return arr


def finite_vector(x: Any, dim: int, what: str) -> np.ndarray:
    """x (a scalar counts as one element) as a float vector of length dim."""
    try:
        arr = np.atleast_1d(np.asarray(x, dtype=float))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be numbers, got {x!r}") from exc
    if arr.shape != (dim,):
        raise ValueError(f"{what} must have {dim} elements, got {arr.shape[0] if arr.ndim == 1 else arr.shape}")
    return finite_array(arr, (dim,), what)


def finite_number(x: Any, what: str, *, low: float = -math.inf, high: float = math.inf) -> float:
    """x as a float in [low, high]."""
    try:
        v = float(x)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be a number, got {x!r}") from exc
    if not math.isfinite(v) or not low <= v <= high:
        raise ValueError(f"{what} must be a finite number in [{low}, {high}], got {x!r}")
    return v


@njit(cache=True)
def all_finite(x: np.ndarray) -> bool:
    """Whether no element of x is a NaN or an inf (a fraction of np.isfinite's cost on the step's small arrays)."""
    return np.isfinite(x).all()
