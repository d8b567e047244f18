"""The kernel's compiler pipeline (`tb_core.controller.stage_pipeline`): an inlined stage reads the caller's
arguments themselves, with the same results and fewer reference counts than numba's own pipeline gives."""

from __future__ import annotations

import re

import numpy as np
from numba import njit

from tb_core.controller.stage_pipeline import StagePipeline


@njit(inline="always")
def _stage(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> tuple:
    # a temporary released inside a loop: numba's pruning does not pair the copies' counts across it
    s = 0.0
    for i in range(a.shape[0]):
        t = np.zeros(2)
        t[0] = a[i] * b[i]
        s += t[0]
        if s > 1.0:
            out[i] = np.sqrt(s)
    return s, (a, b)


def _kernel(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    x, pair = _stage(a, b, out)
    y, _ = _stage(pair[1], a, out)
    out[0] += x + y


def _reference_counts(dispatcher: object) -> int:
    llvm = dispatcher.inspect_llvm(dispatcher.signatures[0])  # type: ignore[attr-defined]
    body = re.search(r"define [^\n]*_kernel[^\n]*\{(.*?)\n\}", llvm, re.S)
    assert body is not None
    return body.group(1).count("@NRT_incref") + body.group(1).count("@NRT_decref")


def test_arguments_for_copies_same_results_fewer_counts() -> None:
    """The kernel compiled with `StagePipeline` writes the same bits as with numba's pipeline, with fewer
    NRT_incref / NRT_decref calls in its code."""
    rng = np.random.default_rng(0)
    a, b = rng.random(50), rng.random(50)
    plain, staged = njit(_kernel), njit(pipeline_class=StagePipeline)(_kernel)
    out_plain, out_staged = np.zeros(50), np.zeros(50)
    plain(a, b, out_plain)
    staged(a, b, out_staged)
    assert np.array_equal(out_plain, out_staged)
    assert _reference_counts(staged) < _reference_counts(plain)
