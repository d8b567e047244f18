"""Hierarchical solvers of both papers and the set-based mode selection layered over them."""

from tb_core.solvers.pinv import damped_pinv, pinv
from tb_core.solvers.recursive import recursive
from tb_core.solvers.set_based import EqualityLevel, ModeResult, SetBasedLevel, frozen_set, select_mode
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
    "srmtp",
    "tpm",
    "tpm_factors",
]
