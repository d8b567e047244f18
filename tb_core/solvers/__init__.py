"""Hierarchical solvers of both papers and the set-based mode selection layered over them, compiled with numba."""

from tb_core.solvers.pinv import damped_pinv, pinv
from tb_core.solvers.recursive import recursive
from tb_core.solvers.set_based import (
    EqualityLevel,
    ModeResult,
    SetBasedLevel,
    frozen_set,
    select_mode,
    solve_equalities,
)
from tb_core.solvers.srmtp import srmtp
from tb_core.solvers.tpm import TPMFactors, tpm, tpm_factors

__all__ = [
    "EqualityLevel",
    "ModeResult",
    "SetBasedLevel",
    "TPMFactors",
    "damped_pinv",
    "frozen_set",
    "pinv",
    "recursive",
    "select_mode",
    "solve_equalities",
    "srmtp",
    "tpm",
    "tpm_factors",
]
