"""Hierarchical solvers of tb_core.solvers against independent formulas written here with numpy.

TPM paper: recursive solution eq. 5-6, TPM eqs. 7-11 and 14 and its damped pivots; set-based paper: SRMTP eq. 7,
tangent cone eq. 8 and the mode selection of section III-B.
"""

from __future__ import annotations

import numpy as np
import pytest

from tb_core.robot.papers import load_lwr
from tb_core.solvers import (
    EqualityLevel,
    SetBasedLevel,
    damped_pinv,
    frozen_set,
    pinv,
    recursive,
    select_mode,
    srmtp,
    tpm,
    tpm_factors,
)
from tb_core.tasks import JointPositionTask, SetBasedTask

SEEDS = [0, 1, 2]
N = 7
EPS, LAMBDA_MAX = 0.1, 0.05  # tpm's defaults (TPM paper, section II)
SOLVERS = {"srmtp": srmtp, "recursive": recursive, "tpm": tpm}


def random_matrix_with_singular_values(rng, m: int, n: int, s: np.ndarray) -> np.ndarray:
    U, _ = np.linalg.qr(rng.normal(size=(m, m)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    S = np.zeros((m, n))
    S[np.arange(len(s)), np.arange(len(s))] = s
    return U @ S @ V.T


def random_stack(rng, sizes, n: int = N) -> list[np.ndarray]:
    return [rng.normal(size=(k, n)) for k in sizes]


def random_rates(rng, jacobians) -> list[np.ndarray]:
    return [rng.normal(size=J.shape[0]) for J in jacobians]


def pivot_blocks(jacobians) -> list[np.ndarray]:
    """Diagonal blocks R_ii of R in J^T = Q R (TPM paper, eq. 8)."""
    _, R = np.linalg.qr(np.vstack(jacobians).T)
    out, i = [], 0
    for J in jacobians:
        j = i + J.shape[0]
        out.append(R[i:j, i:j])
        i = j
    return out


def well_conditioned_stack(rng, sizes) -> list[np.ndarray]:
    """A random stack whose TPM pivots all have smallest singular value > eps (resampled until so)."""
    while True:
        Js = random_stack(rng, sizes)
        if all(np.linalg.svd(R, compute_uv=False)[-1] > EPS for R in pivot_blocks(Js)):
            return Js


def null_projector(S: np.ndarray) -> np.ndarray:
    return np.eye(S.shape[1]) - np.linalg.pinv(S, rcond=1e-10) @ S


# ---------------------------------------------------------------------------------------------------- pinv


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize(("m", "n", "rank"), [(3, 7, 3), (7, 3, 3), (5, 5, 5), (6, 7, 4), (7, 5, 2), (4, 4, 1)])
def test_pinv_equals_numpy(seed, m, n, rank):
    """pinv equals numpy.linalg.pinv (same relative tolerance 1e-10) on full-rank and rank-deficient matrices."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(m, rank)) @ rng.normal(size=(rank, n))
    P = pinv(A)
    np.testing.assert_allclose(P, np.linalg.pinv(A, rcond=1e-10), rtol=0, atol=1e-10 * np.abs(P).max())
    # the four Penrose conditions
    np.testing.assert_allclose(A @ P @ A, A, atol=1e-10)
    np.testing.assert_allclose(P @ A @ P, P, atol=1e-10 * np.abs(P).max() ** 2)
    np.testing.assert_allclose((A @ P).T, A @ P, atol=1e-10)
    np.testing.assert_allclose((P @ A).T, P @ A, atol=1e-10)


def test_pinv_of_zero_and_empty():
    """The pseudo-inverse of a zero matrix is the zero matrix of the transposed shape."""
    np.testing.assert_array_equal(pinv(np.zeros((2, 5))), np.zeros((5, 2)))
    assert pinv(np.zeros((0, 4))).shape == (4, 0)


@pytest.mark.parametrize("seed", SEEDS)
def test_damped_pinv_is_exact_when_well_conditioned(seed):
    """With smallest singular value > eps the damped inverse is the exact inverse."""
    rng = np.random.default_rng(seed)
    for k in (1, 2, 3):
        s = np.sort(rng.uniform(EPS * 1.01, 3.0, k))[::-1]
        M = random_matrix_with_singular_values(rng, k, k, s)
        np.testing.assert_allclose(damped_pinv(M, EPS, LAMBDA_MAX) @ M, np.eye(k), atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_damped_pinv_singular_values(seed):
    """Below eps the inverse has singular values s/(s^2 + lambda^2), lambda^2 = (1 - (s_m/eps)^2) lambda_max^2 with
    the same singular vectors, singular values below 1e-10 dropped, and its norm is at most 1/(2 lambda)."""
    rng = np.random.default_rng(seed)
    for k in (1, 2, 3):
        for s_m in (0.09, 0.05, 0.01, 1e-3, 1e-9, 1e-12, 0.0):
            s = np.concatenate((np.sort(rng.uniform(0.2, 2.0, k - 1))[::-1], [s_m]))
            U, _ = np.linalg.qr(rng.normal(size=(k, k)))
            V, _ = np.linalg.qr(rng.normal(size=(k, k)))
            M = U @ np.diag(s) @ V.T
            lam2 = (1 - (s_m / EPS) ** 2) * LAMBDA_MAX**2
            inv_s = np.array([x / (x * x + lam2) if x >= 1e-10 else 0.0 for x in s])
            expected = V @ np.diag(inv_s) @ U.T
            P = damped_pinv(M, EPS, LAMBDA_MAX)
            np.testing.assert_allclose(P, expected, rtol=0, atol=1e-12)
            assert np.linalg.norm(P, 2) <= 1 / (2 * np.sqrt(lam2)) * (1 + 1e-12)


def test_damped_pinv_is_continuous_at_eps():
    """At s_m = eps the damping vanishes, so the damped inverse joins the exact one continuously."""
    rng = np.random.default_rng(3)
    s = np.array([1.5, EPS])
    U, _ = np.linalg.qr(rng.normal(size=(2, 2)))
    V, _ = np.linalg.qr(rng.normal(size=(2, 2)))
    below = damped_pinv(U @ np.diag([1.5, EPS * (1 - 1e-9)]) @ V.T, EPS, LAMBDA_MAX)
    np.testing.assert_allclose(below, np.linalg.inv(U @ np.diag(s) @ V.T), atol=1e-6)


# ---------------------------------------------------------------------------------------------------- TPM

TPM_SIZES = [[3, 1, 1], [3, 3, 1], [1, 2, 3], [2, 2, 2, 1], [6, 1], [1, 1, 1, 1, 1, 1, 1]]


@pytest.mark.parametrize("sizes", TPM_SIZES, ids=str)
@pytest.mark.parametrize("seed", SEEDS)
def test_tpm_equals_recursive(sizes, seed):
    """TPM (eq. 7) equals the recursive solution (eq. 5) to 1e-9 on random stacks with well-conditioned pivots
    (10 stacks per case, 180 in all), and with a null-space term z it adds (I - J^+ J) z (eq. 14)."""
    rng = np.random.default_rng(seed)
    for _ in range(10):
        Js = well_conditioned_stack(rng, sizes)
        b = random_rates(rng, Js)
        x_rec = recursive(Js, b)
        x_tpm = tpm(Js, b)
        scale = max(1.0, np.linalg.norm(x_rec))
        np.testing.assert_allclose(x_tpm, x_rec, rtol=0, atol=1e-9 * scale)
        z = rng.normal(size=N)
        J = np.vstack(Js)
        expected = x_rec + (np.eye(N) - np.linalg.pinv(J) @ J) @ z
        np.testing.assert_allclose(tpm(Js, b, null_space_term=z), expected, rtol=0, atol=1e-9 * (scale + 1))


@pytest.mark.parametrize("seed", SEEDS)
def test_tpm_priority_matrix_structure(seed):
    """With invertible pivots the task priority matrix F (eqs. 9-10) is block lower triangular with identity
    diagonal blocks, and a single level gives J^+ b (eq. 11: J^# is the pseudo-inverse of the stacked J)."""
    rng = np.random.default_rng(seed)
    sizes = [3, 1, 2]
    Js = well_conditioned_stack(rng, sizes)
    F = tpm_factors(Js).F
    edges = np.cumsum([0, *sizes])
    for i in range(len(sizes)):
        r = slice(edges[i], edges[i + 1])
        np.testing.assert_allclose(F[r, r], np.eye(sizes[i]), atol=1e-12)
        np.testing.assert_allclose(F[r, edges[i + 1] :], 0.0, atol=1e-12)
    J = np.vstack(Js)
    b = rng.normal(size=J.shape[0])
    np.testing.assert_allclose(tpm([J], [b]), np.linalg.pinv(J) @ b, atol=1e-12)


def unit_rows(rng, k: int) -> np.ndarray:
    J = rng.normal(size=(k, N))
    return J / np.linalg.norm(J, axis=1, keepdims=True)


def orthonormal_rows(rng, k: int) -> np.ndarray:
    Q, _ = np.linalg.qr(rng.normal(size=(N, N)))
    return Q[:k]


def rank_deficient_stacks(rng):
    """Stacks with exact dependencies; their independent rows are orthonormal so that every non-degenerate pivot
    has singular values 1 and only the dependency is damped."""
    B = orthonormal_rows(rng, 5)
    J1, J2, J3 = B[:3], B[3:4], B[4:5]
    return {
        "repeated_row": [J1, J1[1:2].copy(), J3],
        "identical_blocks": [J1, J1.copy(), J3],
        "zero_block": [J1, np.zeros((2, N)), J3],
        "dependent_low_level": [J3, J1, J3.copy()],
        "combination": [J1, (J1[0] + J1[2])[None, :] / np.sqrt(2), J2],
    }


# With orthonormal independent rows, an exact dependency leaves a pivot singular value at round-off, which the
# damped inverse maps to at most 1/(2 lambda_max) = 10 and in practice to ~0 (dropped below 1e-10); every other
# pivot is orthonormal (gain 1). The command is then the recursive solution of the independent levels, whose norm
# is at most |b|; C = 1 + 1/(2 lambda_max) leaves room for the damped directions.
TPM_BOUND = 1.0 + 1.0 / (2 * LAMBDA_MAX)


@pytest.mark.parametrize("seed", SEEDS)
def test_tpm_finite_and_bounded_on_rank_deficient_stacks(seed):
    """On stacks with a repeated row, two identical blocks, a zero block or a linear combination of higher rows,
    TPM stays finite with |x| <= C |b|, C = 1 + 1/(2 lambda_max)."""
    rng = np.random.default_rng(seed)
    for _ in range(10):
        for name, Js in rank_deficient_stacks(rng).items():
            b = random_rates(rng, Js)
            x = tpm(Js, b)
            assert np.all(np.isfinite(x)), name
            assert np.linalg.norm(x) <= TPM_BOUND * np.linalg.norm(np.concatenate(b)), name


@pytest.mark.parametrize("seed", SEEDS)
def test_tpm_on_rank_deficient_stacks_with_random_rows(seed):
    """The same dependencies on random (unnormalized-conditioning) rows: x stays finite, and the levels that keep
    full rank are still met exactly when the stack is consistent."""
    rng = np.random.default_rng(10 + seed)
    for _ in range(10):
        J1, J3 = rng.normal(size=(3, N)), rng.normal(size=(1, N))
        Js = [J1, J1[1:2].copy(), J3]
        b1, b3 = rng.normal(size=3), rng.normal(size=1)
        x = tpm(Js, [b1, b1[1:2].copy(), b3])
        assert np.all(np.isfinite(x))
        np.testing.assert_allclose(J1 @ x, b1, atol=1e-9)
        np.testing.assert_allclose(J3 @ x, b3, atol=1e-9)


def tall_stack(rng, sizes) -> list[np.ndarray]:
    """m > n rows: the first n rows of the stack are orthonormal, the rows beyond them repeat some of those."""
    B = orthonormal_rows(rng, N)
    rows = np.vstack((B, B[rng.choice(N, sum(sizes) - N, replace=False)]))
    return np.split(rows, np.cumsum(sizes)[:-1])


@pytest.mark.parametrize("sizes", [[3, 3, 3], [4, 4], [7, 1], [3, 3, 2]], ids=str)
def test_tpm_finite_and_bounded_when_m_exceeds_n(sizes):
    """A stack with more rows than joints (m > n, allowed by the TPM paper after eq. 4) whose surplus rows repeat
    higher ones gives a finite command with |x| <= C |b| (same C as above) and meets the top level exactly."""
    rng = np.random.default_rng(0)
    Js = tall_stack(rng, sizes)
    b = random_rates(rng, Js)
    x = tpm(Js, b)
    assert np.all(np.isfinite(x))
    assert np.linalg.norm(x) <= TPM_BOUND * np.linalg.norm(np.concatenate(b))
    np.testing.assert_allclose(Js[0] @ x, b[0], atol=1e-9)


# ---------------------------------------------------------------------------------------------------- SRMTP


def srmtp_reference(Js, rs) -> np.ndarray:
    """Set-based paper, eq. 7: sum_k N_(1..k-1) J_k^+ r_k, N from the stacked higher Jacobians."""
    x = np.linalg.pinv(Js[0], rcond=1e-10) @ rs[0]
    for k in range(1, len(Js)):
        x = x + null_projector(np.vstack(Js[:k])) @ np.linalg.pinv(Js[k], rcond=1e-10) @ rs[k]
    return x


SRMTP_SIZES = [[2, 3, 1], [3, 3, 3], [1, 2], [6, 4, 2], [2, 2, 2]]


@pytest.mark.parametrize("sizes", SRMTP_SIZES, ids=str)
@pytest.mark.parametrize("seed", SEEDS)
def test_srmtp_equals_eq_7(sizes, seed):
    """srmtp uses each level's own J_k^+ projected through the stacked higher null space (eq. 7), which differs
    from the recursive (J_k N)^+ form on generic stacks."""
    rng = np.random.default_rng(seed)
    for _ in range(5):
        Js = random_stack(rng, sizes)
        rs = random_rates(rng, Js)
        x = srmtp(Js, rs)
        np.testing.assert_allclose(x, srmtp_reference(Js, rs), rtol=0, atol=1e-10 * max(1, np.linalg.norm(x)))
        assert not np.allclose(x, recursive(Js, rs), atol=1e-6)


@pytest.mark.parametrize("seed", SEEDS)
def test_srmtp_single_level_is_pinv(seed):
    """With one level srmtp is J^+ r, also for wide, tall and rank-deficient J."""
    rng = np.random.default_rng(seed)
    for m, rank in ((3, 3), (9, 7), (5, 2)):
        J = rng.normal(size=(m, rank)) @ rng.normal(size=(rank, N))
        r = rng.normal(size=m)
        np.testing.assert_allclose(srmtp([J], [r]), np.linalg.pinv(J, rcond=1e-10) @ r, atol=1e-10)


@pytest.mark.parametrize("sizes", SRMTP_SIZES, ids=str)
@pytest.mark.parametrize("seed", SEEDS)
def test_srmtp_lower_levels_never_change_higher_rates(sizes, seed):
    """J_k x for every level k is independent of all lower levels: J_1 x = J_1 J_1^+ r1 (= r1 at full row rank),
    and changing the lowest level's rate at random leaves J_k x of every higher level unchanged."""
    rng = np.random.default_rng(seed)
    for _ in range(5):
        Js = random_stack(rng, sizes)
        rs = random_rates(rng, Js)
        x = srmtp(Js, rs)
        np.testing.assert_allclose(Js[0] @ x, Js[0] @ srmtp(Js[:1], rs[:1]), atol=1e-10)
        if Js[0].shape[0] <= N:
            np.testing.assert_allclose(Js[0] @ x, rs[0], atol=1e-10)
        for level in range(1, len(Js)):
            head = srmtp(Js[:level], rs[:level])
            changed = [*rs[:level], *(rng.normal(size=J.shape[0]) * 10 for J in Js[level:])]
            x2 = srmtp(Js, changed)
            for k in range(level):
                np.testing.assert_allclose(Js[k] @ x2, Js[k] @ head, atol=1e-9)
                np.testing.assert_allclose(Js[k] @ x, Js[k] @ head, atol=1e-9)


def test_srmtp_identical_set_based_jacobians():
    """Two levels with the same Jacobian (set-based paper, Case 4: J_a = J_b): the lower one adds nothing."""
    rng = np.random.default_rng(4)
    J1, J2 = rng.normal(size=(1, N)), rng.normal(size=(3, N))
    x = srmtp([J1, J1.copy(), J2], [np.array([0.3]), np.array([-5.0]), rng.normal(size=3)])
    assert np.all(np.isfinite(x))
    np.testing.assert_allclose(J1 @ x, [0.3], atol=1e-10)


# ---------------------------------------------------------------------------------------------------- recursive


@pytest.mark.parametrize("sizes", [[3, 1, 1], [3, 3, 1], [1, 2, 3], [2, 5], [1, 1, 1, 1, 1, 1, 1]], ids=str)
@pytest.mark.parametrize("seed", SEEDS)
def test_recursive_meets_compatible_stacks_exactly(sizes, seed):
    """For compatible stacks (stacked J full row rank, m <= n) every level's rate is met exactly: J_i x = r_i."""
    rng = np.random.default_rng(seed)
    for _ in range(5):
        Js = random_stack(rng, sizes)
        rs = random_rates(rng, Js)
        x = recursive(Js, rs)
        for J, r in zip(Js, rs, strict=True):
            np.testing.assert_allclose(J @ x, r, atol=1e-9 * max(1, np.linalg.norm(x)))


@pytest.mark.parametrize("seed", SEEDS)
def test_recursive_lower_levels_least_squares_in_null_space(seed):
    """For an incompatible stack, level 1 is met exactly and each lower level is the minimum-norm least-squares
    solution within the null space of the levels above (an independent lstsq solution written here)."""
    rng = np.random.default_rng(seed)
    for sizes in ([3, 6], [2, 3, 4], [1, 4, 4]):
        Js = random_stack(rng, sizes)
        rs = random_rates(rng, Js)
        x = recursive(Js, rs)
        np.testing.assert_allclose(Js[0] @ x, rs[0], atol=1e-10)
        ref = np.zeros(N)
        for k in range(len(Js)):
            N_k = null_projector(np.vstack(Js[:k])) if k else np.eye(N)
            z, *_ = np.linalg.lstsq(Js[k] @ N_k, rs[k] - Js[k] @ ref, rcond=1e-10)
            ref = ref + N_k @ z
            # optimality: the residual of level k is orthogonal to what its null space can still change
            partial = recursive(Js[: k + 1], rs[: k + 1])
            np.testing.assert_allclose((Js[k] @ N_k).T @ (Js[k] @ partial - rs[k]), 0.0, atol=1e-9)
        np.testing.assert_allclose(x, ref, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_recursive_initial_adds_the_stack_null_space_component(seed):
    """recursive(..., initial=x0) = recursive(...) + (I - J^+ J) x0 for a full-row-rank stack (P_l of eq. 6)."""
    rng = np.random.default_rng(seed)
    Js = random_stack(rng, [2, 2, 1])
    rs = random_rates(rng, Js)
    x0 = rng.normal(size=N)
    np.testing.assert_allclose(
        recursive(Js, rs, initial=x0), recursive(Js, rs) + null_projector(np.vstack(Js)) @ x0, atol=1e-10
    )


@pytest.mark.parametrize("seed", SEEDS)
def test_recursive_ignores_a_dependent_level(seed):
    """A level that repeats a row of a higher level adds nothing when consistent and keeps x bounded otherwise:
    recursive([J1, row of J1, J3]) = recursive([J1, J3]) for consistent rates, |x| <= 10 |b| for any rates."""
    rng = np.random.default_rng(seed)
    J1, J3 = orthonormal_rows(rng, 4)[:3], orthonormal_rows(rng, 4)[3:]
    b1, b3 = rng.normal(size=3), rng.normal(size=1)
    x = recursive([J1, J1[1:2].copy(), J3], [b1, b1[1:2].copy(), b3])
    np.testing.assert_allclose(x, recursive([J1, J3], [b1, b3]), atol=1e-9)
    b = [b1, rng.normal(size=1), b3]
    assert np.linalg.norm(recursive([J1, J1[1:2].copy(), J3], b)) <= 10 * np.linalg.norm(np.concatenate(b))


# ---------------------------------------------------------------------------------------------------- set-based layer


def test_mode_order_two_tasks():
    """For set-based tasks a above b the modes are, in order, {}, {b}, {a}, {a, b}."""
    assert [frozen_set(m, 2) for m in range(4)] == [[False, False], [False, True], [True, False], [True, True]]


@pytest.mark.parametrize("j", [1, 2, 3, 4])
def test_mode_order_is_binary_with_higher_priority_more_significant(j):
    """frozen_set enumerates every subset once; a mode freezing a higher-priority task comes after every mode that
    freezes only lower ones (bit j-k of m for task k)."""
    modes = [tuple(frozen_set(m, j)) for m in range(2**j)]
    assert len(set(modes)) == 2**j
    for m, frozen in enumerate(modes):
        assert m == sum(1 << (j - 1 - k) for k, f in enumerate(frozen) if f)


_LWR = load_lwr()


def set_based(name: str, lower: float, upper: float, gain: float) -> SetBasedTask:
    return SetBasedTask(JointPositionTask(name, _LWR, 0, gain=gain), lower, upper)


def random_set_based_level(rng, name: str, n: int) -> SetBasedLevel:
    lower, upper = sorted(rng.uniform(-1, 1, 2))
    upper += 0.1
    where = rng.choice(["at_lower", "below", "inside", "at_upper", "above"])
    value = {
        "at_lower": lower,
        "below": lower - rng.uniform(0.01, 0.5),
        "inside": rng.uniform(lower + 1e-3, upper - 1e-3),
        "at_upper": upper,
        "above": upper + rng.uniform(0.01, 0.5),
    }[where]
    sb = set_based(name, lower, upper, gain=rng.uniform(0.5, 3.0))
    return SetBasedLevel(sb, float(value), rng.normal(size=(1, n)))


def random_levels(rng, n: int = N, max_rows: int | None = None):
    """1-3 set-based tasks and 1-2 equality levels of 1-3 rows in random order (at most max_rows rows in all)."""
    levels = []
    n_set = rng.integers(1, 4)
    n_eq = rng.integers(1, 3)
    kinds = ["s"] * n_set + ["e"] * n_eq
    rng.shuffle(kinds)
    room = (max_rows if max_rows is not None else 10**6) - n_set
    for i, kind in enumerate(kinds):
        if kind == "s":
            levels.append(random_set_based_level(rng, f"sb{i}", n))
        else:
            k = int(rng.integers(1, 1 + max(1, min(3, room - (n_eq - 1)))))
            room -= k
            levels.append(EqualityLevel(f"eq{i}", rng.normal(size=(k, n)), rng.normal(size=k)))
    return levels


def stack_of_mode(levels, frozen):
    """Jacobians and rates of a mode: frozen set-based tasks at their own priority, held at their bound."""
    Js, rs, k = [], [], 0
    for lv in levels:
        if isinstance(lv, SetBasedLevel):
            if frozen[k]:
                bound = lv.task.lower if lv.value <= lv.task.lower else lv.task.upper
                Js.append(lv.jacobian)
                rs.append(np.array([lv.task.task.gain * (bound - lv.value)]))
            k += 1
        else:
            Js.append(lv.jacobian)
            rs.append(lv.rate)
    return Js, rs


def free_tasks_in_cone(levels, frozen, x) -> bool:
    sbs = [lv for lv in levels if isinstance(lv, SetBasedLevel)]
    return all(
        f or cone(lv.value, float(lv.jacobian[0] @ x), lv.task.lower, lv.task.upper)
        for lv, f in zip(sbs, frozen, strict=True)
    )


def cone(value, rate, lower, upper) -> bool:
    """Eq. 8 written out: [0, inf) at or below lower, (-inf, 0] at or above upper, R inside."""
    if value <= lower:
        return rate >= 0
    if value >= upper:
        return rate <= 0
    return True


def freezes_only_at_bounds(sbs, frozen) -> bool:
    return all(not f or not (lv.task.lower < lv.value < lv.task.upper) for lv, f in zip(sbs, frozen, strict=True))


def mode_succeeds(levels, frozen, solver) -> bool:
    Js, rs = stack_of_mode(levels, frozen)
    x = solver(Js, rs) if Js else np.zeros(N)
    return free_tasks_in_cone(levels, frozen, x)


@pytest.mark.parametrize("name", SOLVERS)
@pytest.mark.parametrize("seed", SEEDS)
def test_select_mode_properties(name, seed):
    """On random stacks with set-based tasks at, beyond and inside their bounds: the chosen mode is the first
    allowed one whose free set-based tasks stay in their tangent cones (or the last one tried if none does), it
    never freezes a task strictly inside its set, its command is the solver on that mode's stack, and a frozen
    top-level task's rate J x equals gain * (bound - value)."""
    solver = SOLVERS[name]
    rng = np.random.default_rng(seed)
    frozen_top_checked = 0
    freezes_seen = 0
    for _ in range(60):
        # m > n stacks break tpm (see test_tpm_finite_and_bounded_when_m_exceeds_n): keep them to the others
        levels = random_levels(rng, max_rows=N if solver is tpm else None)
        sbs = [lv for lv in levels if isinstance(lv, SetBasedLevel)]
        result = select_mode(levels, name)
        frozen = frozen_set(result.mode, len(sbs))
        assert result.frozen == tuple(lv.name for lv, f in zip(sbs, frozen, strict=True) if f)
        for lv, f in zip(sbs, frozen, strict=True):
            if f:
                assert not (lv.task.lower < lv.value < lv.task.upper), "froze a task inside its set"
        # oracle: try the allowed modes in order
        allowed = [m for m in range(2 ** len(sbs)) if freezes_only_at_bounds(sbs, frozen_set(m, len(sbs)))]
        ok = [m for m in allowed if mode_succeeds(levels, frozen_set(m, len(sbs)), solver)]
        if ok:
            assert result.mode == ok[0]
            assert free_tasks_in_cone(levels, frozen, result.command)
            assert result.modes_tried == allowed.index(ok[0]) + 1
        else:
            assert result.mode == allowed[-1] and result.modes_tried == len(allowed)
        Js, rs = stack_of_mode(levels, frozen)
        np.testing.assert_allclose(result.command, solver(Js, rs), atol=1e-12)
        freezes_seen += any(frozen)
        if isinstance(levels[0], SetBasedLevel) and frozen[0]:
            lv = levels[0]
            bound = lv.task.lower if lv.value <= lv.task.lower else lv.task.upper
            assert float(lv.jacobian[0] @ result.command) == pytest.approx(
                lv.task.task.gain * (bound - lv.value), abs=1e-9
            )
            frozen_top_checked += 1
    assert freezes_seen > 5 and frozen_top_checked > 0  # the random cases do exercise freezing


def test_select_mode_high_priority_task_is_frozen_at_its_bound():
    """Set-based paper, Case 3: a top-priority task at its lower bound that the equality task would push below is
    frozen (mode 1) with rate gain * (bound - value); once the equality task pushes it upward it is released."""
    rng = np.random.default_rng(8)
    Ja = rng.normal(size=(1, N))
    J1 = rng.normal(size=(3, N))
    sb = set_based("a", 0.4, np.inf, gain=2.0)
    r_down = J1 @ (-Ja[0] / np.linalg.norm(Ja) ** 2)  # a rate that moves sigma_a downward along Ja^T
    # J1^+ J1 projects d onto J1's row space P, so Ja . (P d) = -|P Ja^T|^2 / |Ja|^2 < 0: the free mode pushes down
    assert float(Ja[0] @ srmtp([J1], [r_down])) < 0
    res = select_mode([SetBasedLevel(sb, 0.35, Ja), EqualityLevel("ee", J1, r_down)], "srmtp")
    assert res.frozen == ("a",) and res.mode == 1
    assert float(Ja[0] @ res.command) == pytest.approx(2.0 * (0.4 - 0.35))
    res_up = select_mode([SetBasedLevel(sb, 0.4, Ja), EqualityLevel("ee", J1, -r_down)], "srmtp")
    assert res_up.mode == 0 and res_up.frozen == ()
    assert float(Ja[0] @ res_up.command) >= 0.0
    # inside the set it is never frozen, whatever the other task does
    res_in = select_mode([SetBasedLevel(sb, 1.0, Ja), EqualityLevel("ee", J1, r_down)], "srmtp")
    assert res_in.mode == 0 and res_in.frozen == ()


@pytest.mark.parametrize("name", SOLVERS)
def test_select_mode_without_set_based_tasks_is_the_plain_solver(name):
    """With only equality levels there is one mode (0), nothing frozen, and the command is the solver's."""
    solver = SOLVERS[name]
    rng = np.random.default_rng(9)
    for _ in range(10):
        Js = random_stack(rng, [2, 3, 1])
        rs = random_rates(rng, Js)
        res = select_mode([EqualityLevel(f"l{i}", J, r) for i, (J, r) in enumerate(zip(Js, rs, strict=True))], name)
        assert (res.mode, res.frozen, res.modes_tried) == (0, (), 1)
        np.testing.assert_array_equal(res.command, solver(Js, rs))


def test_select_mode_only_set_based_inside():
    """Only set-based tasks, all inside: nothing to solve, the command is zero in mode 0."""
    rng = np.random.default_rng(10)
    level = SetBasedLevel(set_based("a", -1.0, 1.0, 1.0), 0.0, rng.normal(size=(1, N)))
    res = select_mode([level], "srmtp")
    assert res.mode == 0 and res.frozen == ()
    np.testing.assert_array_equal(res.command, np.zeros(N))


# ---------------------------------------------------------------------------------------------------- validation


@pytest.mark.parametrize("solver", [srmtp, recursive, tpm], ids=["srmtp", "recursive", "tpm"])
def test_input_validation_names_the_level(solver):
    """Mismatched rate lengths, Jacobian widths or dimensions and list lengths raise ValueError naming the level."""
    rng = np.random.default_rng(11)
    J0, J1 = rng.normal(size=(2, N)), rng.normal(size=(3, N))
    with pytest.raises(ValueError, match="level 1: rate"):
        solver([J0, J1], [np.zeros(2), np.zeros(2)])
    with pytest.raises(ValueError, match="level 1: Jacobian"):
        solver([J0, rng.normal(size=(3, N + 1))], [np.zeros(2), np.zeros(3)])
    with pytest.raises(ValueError, match="level 0: rate"):
        solver([J0, J1], [np.zeros((2, 1)), np.zeros(3)])
    with pytest.raises(ValueError, match="level 1: Jacobian"):
        solver([J0, np.zeros(N)], [np.zeros(2), np.zeros(1)])
    with pytest.raises(ValueError, match="2 Jacobians but 1 rates"):
        solver([J0, J1], [np.zeros(2)])
    with pytest.raises(ValueError, match="empty"):
        solver([], [])
