"""The solvers as they were written in numpy before they were compiled: a slower, independent reference.

tests/core/test_compiled_solvers.py holds the compiled solvers of tb_core.solvers to these on random stacks (the same
command and the same mode). TPM paper eqs. 5-15; set-based paper eq. 7, eq. 8 and section III-B.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from tb_core.solvers.pack import check_stack
from tb_core.solvers.set_based import Level, ModeResult, SetBasedLevel, frozen_set

# singular values at or below RTOL * s_max are treated as zero (the scenarios' rank tolerance)
RTOL = 1e-10
# the damped inverse drops singular values below this absolute floor
DROP = 1e-10
# a matrix whose Cholesky factor of A A^T has diagonal entries within this ratio is well conditioned enough
# (condition number about 1e3) for the normal equations to lose nothing against the SVD
_CHOLESKY_RATIO = 1e-3


def well_conditioned_cholesky(G: np.ndarray, ratio: float = _CHOLESKY_RATIO) -> np.ndarray | None:
    """L with G = L L^T when G is positive definite and L's diagonal spans less than 1 / ratio, else None."""
    try:
        L = np.linalg.cholesky(G)
    except np.linalg.LinAlgError:
        return None
    d = L.diagonal()
    return L if d.min() > ratio * d.max() else None


def row_space(A: np.ndarray, rtol: float = RTOL, atol: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(V, M) with V (n x r) an orthonormal basis of A's row space and A^+ = V M (M is r x m).

    Singular values <= max(rtol * s_max, atol) are treated as zero. One factorisation serves both the
    pseudo-inverse and the null-space projector N = I - A^+ A = I - V V^T. `atol` sets the scale from outside A:
    a projected Jacobian J P that is ~1e-16 because the task depends on higher ones must read as zero, not be
    inverted relative to its own tiny s_max.
    """
    m, n = A.shape
    if m == 1:
        # one row: its norm is the only singular value
        norm = float(np.sqrt(A[0] @ A[0]))
        if norm == 0.0 or norm <= atol:
            return np.zeros((n, 0)), np.zeros((0, 1))
        return A.T / norm, np.array([[1.0 / norm]])
    if 0 < m <= n:
        G = A @ A.T
        if G[0, 0] == 1.0 and np.array_equal(G, np.eye(m)):
            # orthonormal rows (a joint selection such as a posture task): A^+ = A^T
            return A.T, np.eye(m)
        L = well_conditioned_cholesky(G)
        if L is not None:
            Linv = np.linalg.inv(L)
            # s_min(A) >= 1 / |L^-1|_F: when that clears atol (and the ratio test rtol), nothing is dropped;
            # then A = L Q^T with Q = (L^-1 A)^T orthonormal, and A^+ = Q L^-1
            if atol == 0.0 or float((Linv * Linv).sum()) * atol * atol < 1.0:
                return (Linv @ A).T, Linv
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    if s.size == 0 or s[0] == 0.0:
        return np.zeros((n, 0)), np.zeros((0, m))
    keep = s > max(rtol * s[0], atol)
    return Vt[keep].T, U[:, keep].T / s[keep, None]


def pinv(A: np.ndarray, rtol: float = RTOL, atol: float = 0.0) -> np.ndarray:
    """Moore-Penrose pseudo-inverse, singular values <= max(rtol * s_max, atol) treated as zero (see `row_space`)."""
    V, M = row_space(A, rtol, atol)
    return V @ M


def damped_pinv(
    M: np.ndarray, eps: float = 0.1, lambda_max: float = 0.05, *, inverse: np.ndarray | None = None
) -> np.ndarray:
    """The damped inverse of a TPM pivot block (TPM paper, section II; Flacco 2016).

    With s_m the smallest singular value: the exact inverse when s_m > eps; otherwise
    lambda^2 = (1 - (s_m / eps)^2) lambda_max^2 and inverse singular values s_i / (s_i^2 + lambda^2),
    singular values below 1e-10 dropped. `inverse` is M^-1 when the caller already has it.
    """
    if M.shape == (1, 1):
        # a scalar pivot (a 1-row task): the same rule without an SVD
        s1 = abs(M[0, 0])
        if s1 > eps:
            return 1.0 / M
        lam2 = (1.0 - (s1 / eps) ** 2) * lambda_max**2
        return M / (s1 * s1 + lam2) if s1 > DROP else np.zeros((1, 1))
    if M.shape[0] == M.shape[1]:
        # s_m = 1 / ||M^-1||_2 >= 1 / ||M^-1||_F: when the Frobenius bound already clears eps, the pivot is
        # well conditioned and its exact inverse is the answer, without an SVD
        inv = inverse
        if inv is None:
            try:
                inv = np.linalg.inv(M)
            except np.linalg.LinAlgError:
                inv = None
        if inv is not None and float((inv * inv).sum()) * eps * eps < 1.0:  # False for NaN and inf too
            return inv
    U, s, Vt = np.linalg.svd(M)
    s_m = s[-1]
    if s_m > eps:
        return (Vt.T / s) @ U.T
    lam2 = (1.0 - (s_m / eps) ** 2) * lambda_max**2
    inv = np.where(s > DROP, s / (s * s + lam2), 0.0)
    return (Vt.T * inv) @ U.T


def srmtp(
    jacobians: Sequence[np.ndarray],
    rates: Sequence[np.ndarray],
    *,
    rtol: float = RTOL,
    cache: dict[tuple, Any] | None = None,
    validate: bool = True,
) -> np.ndarray:
    """Velocity (n,) from per-level Jacobians (m_i x n) and desired rates (m_i,) in priority order.

    `cache` (a dict kept for one control step) shares each level's factors and each stack's null space between
    calls on the same Jacobian arrays, as the set-based mode selection makes. Entries are keyed by array identity
    and hold their arrays, so an identity cannot be reused by another array while the cache lives: the same
    array object must not be changed in place between calls that share a cache. `validate=False` skips the shape
    checks, for a control loop that assembles its stack itself.
    """
    if validate:
        check_stack(jacobians, rates)
    cache = {} if cache is None else cache
    zeta = np.zeros(jacobians[0].shape[1])
    stack_key: tuple = ("stack",)
    V_above = None  # orthonormal basis of the row space of all higher levels stacked
    J_prev = None
    for J, rate in zip(jacobians, rates, strict=True):
        level = cache.get(("level", id(J)))
        if level is None:
            level = cache["level", id(J)] = (J, *row_space(J, rtol))
        _, V, M = level
        term = V @ (M @ rate)  # J_k^+ rate_k
        if J_prev is not None:
            # the basis of the levels above, grown only when a level below needs it
            stack_key = (*stack_key, id(J_prev))
            entry = cache.get(stack_key)
            if entry is None:
                above = cache["level", id(J_prev)][1] if V_above is None else _grow_basis(V_above, J_prev, rtol)
                entry = cache[stack_key] = (J_prev, above)
            V_above = entry[1]
            # set-based paper, eq. 7: N = I - S^+ S with S the stacked Jacobians of all higher levels
            term = term - V_above @ (V_above.T @ term)
        zeta += term
        J_prev = J
    return zeta


def _grow_basis(V: np.ndarray, J: np.ndarray, rtol: float) -> np.ndarray:
    """Orthonormal basis of the row space of [S; J] from one of S's: V plus J's rows projected out of it.

    Rows of J that depend on S project to ~1e-16 and are dropped: the tolerance is relative to J itself.
    """
    P = J - (J @ V) @ V.T
    V_new, _ = row_space(P, rtol, atol=rtol * float(np.sqrt(np.sum(J * J))))
    return np.hstack((V, V_new))


def _projected_pinv(JP: np.ndarray, J: np.ndarray) -> np.ndarray:
    """(J P)^+ with the rank tolerance taken relative to J itself (|J|_F bounds its largest singular value)."""
    return pinv(JP, RTOL, atol=RTOL * float(np.sqrt(np.sum(J * J))))


def recursive(
    jacobians: Sequence[np.ndarray],
    rates: Sequence[np.ndarray],
    *,
    pseudo_inverse: Callable[[np.ndarray, np.ndarray], np.ndarray] = _projected_pinv,
    initial: np.ndarray | None = None,
) -> np.ndarray:
    """qdot_i = qdot_{i-1} + (J_i P_{i-1})^# (rate_i - J_i qdot_{i-1}), P_i = P_{i-1} - (J_i P_{i-1})^# J_i P_{i-1}.

    At the acceleration level (eq. 13) pass the rates pdd_i - Jdot_i qdot; `initial` is qdot_0 (zero by default).
    `pseudo_inverse(J P, J)` inverts a projected level; by default a level that depends on higher ones is dropped.
    """
    check_stack(jacobians, rates)
    n = jacobians[0].shape[1]
    x = np.zeros(n) if initial is None else np.asarray(initial, dtype=float).copy()
    P = np.eye(n)
    for J, rate in zip(jacobians, rates, strict=True):
        JP = J @ P
        JP_pinv = pseudo_inverse(JP, J)
        x = x + JP_pinv @ (rate - J @ x)
        P = P - JP_pinv @ JP
    return x


class TPMFactors(NamedTuple):
    """What the TPM keeps of a stack: Q, R of J^T = Q R and the task priority matrix F.

    Reorder the tasks and only F changes. `R_inv_T` is R^-T when R is invertible (J^# = Q R^-T, eq. 11), else
    None and the pseudo-inverse of R^T is used.
    """

    Q: np.ndarray
    R: np.ndarray
    F: np.ndarray
    A: np.ndarray
    R_inv_T: np.ndarray | None

    def apply_pinv(self, y: np.ndarray) -> np.ndarray:
        """J^# y = Q R^-T y (eq. 11); the pseudo-inverse of R^T when the stack is rank deficient."""
        if self.R_inv_T is not None:
            return self.Q @ (self.R_inv_T @ y)
        return self.Q @ (pinv(self.R.T) @ y)

    def project_out(self, z: np.ndarray) -> np.ndarray:
        """(I - J^# J) z, the part of z in the null space of the stacked Jacobian (eq. 14)."""
        if self.R_inv_T is not None:
            # J^# J = Q R^-T R^T Q^T = Q Q^T
            return z - self.Q @ (self.Q.T @ z)
        return z - self.apply_pinv(self.A @ z)


# a Cholesky factor (or an R) whose diagonal spans less than this ratio is well conditioned: R is inverted and,
# for the Cholesky route, squaring the condition number costs no accuracy that matters
_WELL_CONDITIONED = 1e-4
# below this ratio of its diagonal, R from Householder QR is treated as singular (pseudo-inverse, tolerance 1e-10)
_FULL_RANK_RTOL = 1e-8


def tpm_factors(jacobians: Sequence[np.ndarray], *, eps: float = 0.1, lambda_max: float = 0.05) -> TPMFactors:
    """QR of the stacked J^T (eq. 8) and the task priority matrix F (eqs. 9-10, steps 1-5)."""
    A = np.vstack(jacobians)
    Q, R, R_inv_T = _qr_of_transpose(A)
    B = R.copy()  # eq. 9
    i = 0
    for J in jacobians:
        j = i + J.shape[0]
        # the pivot block is still R_kk (only rows above it have changed), and the inverse of a diagonal block of
        # a triangular R is that block of R^-1: with R^-T at hand the exact inverse costs nothing
        inverse = None if R_inv_T is None else R_inv_T[i:j, i:j].T
        P = damped_pinv(B[i:j, i:j], eps, lambda_max, inverse=inverse)
        B[i:j, i:] = P @ B[i:j, i:]  # step 2: pivot block row times the pivot's inverse
        if i:
            B[:i, i:] -= B[:i, i:j] @ B[i:j, i:]  # step 3: eliminate the block above the pivot
        i = j
    return TPMFactors(Q=Q, R=R, F=B.T, A=A, R_inv_T=R_inv_T)


def _qr_of_transpose(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Economy QR of A^T (eq. 8), and R^-T when R is invertible.

    For a well-conditioned stack with m <= n the same factors come cheaper from the Cholesky factor of
    A A^T = R^T R = L L^T (R = L^T with a positive diagonal, R^-T = L^-1, Q = A^T L^-T); a stack that is rank
    deficient or badly conditioned takes Householder QR.
    """
    m, n = A.shape
    if m > n:
        # more rows than joints (necessarily dependent): pad to the m x m R of eq. 8 with zero rows, so that the
        # pivots of the rows beyond n are zero blocks, which the damped inverse drops
        Q, R = np.linalg.qr(A.T)
        return np.hstack((Q, np.zeros((n, m - n)))), np.vstack((R, np.zeros((m - n, m)))), None
    L = well_conditioned_cholesky(A @ A.T, _WELL_CONDITIONED)
    if L is not None:
        L_inv = np.linalg.inv(L)
        return (L_inv @ A).T, L.T, L_inv
    Q, R = np.linalg.qr(A.T)
    diag = np.abs(np.diag(R))
    if diag.min() > _FULL_RANK_RTOL * max(diag.max(), 1e-300):
        return Q, R, np.linalg.inv(R.T)
    return Q, R, None


def tpm(
    jacobians: Sequence[np.ndarray],
    rates: Sequence[np.ndarray],
    *,
    null_space_term: np.ndarray | None = None,
    eps: float = 0.1,
    lambda_max: float = 0.05,
    validate: bool = True,
) -> np.ndarray:
    """J^# F b (+ (I - J^# J) null_space_term): eq. 7 with rates, eq. 14 with pdd - Jdot qdot and qdd_0.

    `validate=False` skips the shape checks, for a control loop that assembles its stack itself.
    """
    if validate:
        check_stack(jacobians, rates)
    fac = tpm_factors(jacobians, eps=eps, lambda_max=lambda_max)
    x = fac.apply_pinv(fac.F @ np.concatenate(rates))
    if null_space_term is not None:
        x = x + fac.project_out(null_space_term)
    return x


Solver = Callable[[Sequence[np.ndarray], Sequence[np.ndarray]], np.ndarray]


def select_mode(levels: Sequence[Level], solver: Solver) -> ModeResult:
    """Try the modes in order and return the first whose free set-based tasks stay in their tangent cones."""
    if not levels:
        raise ValueError("empty task stack: no level to solve")
    set_based = [lv for lv in levels if isinstance(lv, SetBasedLevel)]
    j = len(set_based)
    bounds = [bound_reached(lv.task, lv.value) for lv in set_based]
    last: ModeResult | None = None
    tried = 0
    for mode in range(2**j):
        frozen = frozen_set(mode, j)
        if any(f and b is None for f, b in zip(frozen, bounds, strict=True)):
            continue  # a task inside its set cannot be frozen
        jacobians, rates = [], []
        k = 0
        for lv in levels:
            if isinstance(lv, SetBasedLevel):
                if frozen[k]:
                    jacobians.append(lv.jacobian)
                    rates.append(np.array([lv.task.gain * (bounds[k] - lv.value)]))
                k += 1
            else:
                jacobians.append(lv.jacobian)
                rates.append(lv.rate)
        tried += 1
        names = tuple(lv.name for lv, f in zip(set_based, frozen, strict=True) if f)
        command = solver(jacobians, rates) if jacobians else np.zeros(levels[0].jacobian.shape[1])
        last = ModeResult(command, mode, names, tried)
        if all(
            f or in_tangent_cone(lv.task, lv.value, float(lv.jacobian[0] @ command))
            for lv, f in zip(set_based, frozen, strict=True)
        ):
            return last
    assert last is not None  # mode 0 freezes nothing and is never skipped
    return last


def bound_reached(task: Any, value: float) -> float | None:
    """The bound sigma is at or beyond, or None in the interior (only then is freezing not allowed)."""
    if value <= task.lower:
        return task.lower
    if value >= task.upper:
        return task.upper
    return None


def in_tangent_cone(task: Any, value: float, rate: float) -> bool:
    """Set-based paper, eq. 8: [0, inf) at the lower bound, R inside, (-inf, 0] at the upper bound."""
    if value <= task.lower:
        return rate >= 0.0
    if value >= task.upper:
        return rate <= 0.0
    return True
