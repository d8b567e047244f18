"""The compiled solvers of tb_core.solvers against the numpy implementation they replaced
(tests/support/reference_solvers.py).

Both are written from the same equations (TPM paper, eqs. 5-15; set-based paper, eq. 7, eq. 8 and section III-B)
but factorise differently (a hand-written Cholesky and triangular inverse against LAPACK's), so they agree to
rounding, and on every discrete decision (the set-based mode) where no tie makes rounding decide it.
"""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
from support import reference_solvers as ref

from tb_core import solvers
from tb_core.solvers import EqualityLevel, SetBasedLevel
from tb_core.tasks import SetBasedTask

N = 7


def random_stacks(seed: int, count: int = 150):
    """Random stacks of 1-4 levels of 1-3 rows: plain, with a row repeated from a higher level (rank deficient),
    badly scaled (a top level 1e-3 of the others), and taller than n (m > n)."""
    rng = np.random.default_rng(seed)
    for trial in range(count):
        sizes = rng.integers(1, 4, size=rng.integers(1, 5))
        if trial % 7 == 0:
            sizes = np.array([3, 3, 2])  # m = 8 > n
        Js = [rng.normal(size=(k, N)) for k in sizes]
        if trial % 3 == 0 and len(Js) > 1:
            Js[-1][0] = Js[0][0]
        if trial % 5 == 0:
            Js[0] = Js[0] * 1e-3
        yield Js, [rng.normal(size=k) for k in sizes], rng.normal(size=N)


@pytest.mark.parametrize("seed", [0, 1])
def test_compiled_solvers_equal_the_numpy_reference(seed):
    """tpm (with and without the null-space term of eq. 14), srmtp and recursive give the reference's command to
    1e-9 relative on well-posed, rank-deficient, badly scaled and m > n stacks."""
    for Js, bs, z in random_stacks(seed):
        pairs = [
            (solvers.tpm(Js, bs), ref.tpm(Js, bs)),
            (solvers.tpm(Js, bs, null_space_term=z), ref.tpm(Js, bs, null_space_term=z)),
            (solvers.srmtp(Js, bs), ref.srmtp(Js, bs)),
            (solvers.recursive(Js, bs), ref.recursive(Js, bs)),
        ]
        for compiled, reference in pairs:
            np.testing.assert_allclose(compiled, reference, rtol=0, atol=1e-9 * (1 + np.abs(reference).max()))


@pytest.mark.parametrize("name", ["srmtp", "tpm", "recursive"])
def test_compiled_mode_selection_equals_the_numpy_reference(name):
    """On random stacks mixing equality levels and set-based tasks inside, at and beyond their bounds, the
    compiled mode selection picks the reference's mode after as many tries, freezes the same tasks and gives
    the same command to 1e-9."""
    reference_solver = {"srmtp": ref.srmtp, "tpm": partial(ref.tpm, validate=False), "recursive": ref.recursive}
    rng = np.random.default_rng(4)
    frozen_seen = 0
    for trial in range(200):
        levels = []
        for k in rng.integers(1, 4, size=rng.integers(1, 5)):
            J = rng.normal(size=(k, N))
            if rng.random() < 0.5:
                sb = SetBasedTask(None, -0.5, 0.5, name=f"s{len(levels)}", gain=2.0)
                levels.append(SetBasedLevel(sb, float(rng.choice([-0.6, -0.5, 0.0, 0.5, 0.6])), J[:1]))
            else:
                levels.append(EqualityLevel(f"e{len(levels)}", J, rng.normal(size=k)))
        if name == "tpm" and sum(len(lv.jacobian) for lv in levels) > N:
            continue  # the TPM's m > n stacks are compared above, without modes
        compiled = solvers.select_mode(levels, name)
        reference = ref.select_mode(levels, reference_solver[name])
        assert (compiled.mode, compiled.frozen, compiled.modes_tried) == (
            reference.mode,
            reference.frozen,
            reference.modes_tried,
        ), trial
        np.testing.assert_allclose(compiled.command, reference.command, rtol=0, atol=1e-9)
        frozen_seen += bool(compiled.frozen)
    assert frozen_seen > 10  # the cases do exercise freezing


def test_damped_pivots_equal_the_reference():
    """The damped inverse of a pivot block (TPM paper, section II) equals the reference's, with the exact
    inverse given or not, for blocks with the smallest singular value above, at and below eps."""
    rng = np.random.default_rng(5)
    for k in (1, 2, 3):
        for s_min in (1.0, 0.1, 0.05, 1e-12):
            U, _ = np.linalg.qr(rng.normal(size=(k, k)))
            V, _ = np.linalg.qr(rng.normal(size=(k, k)))
            M = U @ np.diag(np.linspace(1.5, s_min, k)) @ V.T
            expected = ref.damped_pinv(M, 0.1, 0.05)
            np.testing.assert_allclose(solvers.damped_pinv(M, 0.1, 0.05), expected, atol=1e-9)
            if s_min > 1e-9:
                given = solvers.damped_pinv(M, 0.1, 0.05, inverse=np.linalg.inv(M))
                np.testing.assert_allclose(given, expected, atol=1e-9)
