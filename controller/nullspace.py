"""Null-space (task-priority) composition: navigation law (19) and landing law (20).

Navigation (paper Section 4.1, NOTES §5): four priority levels with task velocities

    v^(1) = J1⁺(−k_V V − A_V)                                                    (11)
    v^(2) = J2⁺[k_d1 tanh(k_d2 d̃); γ̇1* + γ̃1; ż* + k_ℓz1 tanh(k_ℓz2 z̃_ℓ) − A_ℓz]      (15)
    v^(3) = J3⁺[ẋ* + k_ℓx1 tanh(k_ℓx2 x̃_ℓ) − A_ℓx; ẏ* + ... − A_ℓy;
                γ̇2* + k_γ2,1 tanh(k_γ2,2 γ̃2)]                                    (17)
    v^(4) = J4⁺[ψ̇i* + k_ψi,1 tanh(k_ψi,2 ψ̃i)]_i                                    (18)

composed as (19) v_c = v1 + N1(v2 + N2(v3 + N3 v4)), N_i = I8 − J_i⁺J_i (``projector="paper"``,
the default), or with the augmented projectors N̄_i = I8 − J̄_i⁺J̄_i, J̄_i = [J1; ...; J_i]
(``projector="augmented"``), or by the successive (Siciliano–Slotine) recursion
v ← v + (J_k N̄_{k−1})⁺(b_k − J_k v) (``projector="successive"``).

Properties (checked in tests/test_nullspace.py): in every form task 1 is met and no lower task's
contribution changes J1 v; task 4 (yaw rates) is orthogonal to all other Jacobians. With the
paper's projectors a lower task k still changes a higher task j's velocity by J_j N1..(v_k)
unless the tasks are non-conflictive in the paper's sense (J_j J_k⁺ = 0, e.g. V = 0 with the
UAVs level and α = 0); in general, with V = 0, task 3 misses its command by exactly
J3 J2⁺ (b2 − J2 J3⁺ b3). The augmented and successive forms are strictly hierarchical; the
successive form also meets every compatible task exactly.

Landing (Section 4.2, NOTES §2.5): [v_c; v_m,c] = J_λ⁺ b_λ with the block-diagonal
J_λ = blockdiag([J2; J3; J4] (8×8), [J_m; J_dm; J_γm] (4×4)), solved block by block with a
pseudo-inverse (both blocks square and generically invertible; the pseudo-inverse with a
relative cut-off keeps the command bounded near the singular configurations h → 0,
|γ1| → π/2, d_m → 0, where the Jacobian rows blow up or lose rank).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit

from barlift.controller.tasks import nb_wrap_2pi, nb_wrap_pi

#: relative singular-value cut-off of the pseudo-inverses
RCOND = 1e-9


#: Gram-determinant threshold of the fast path: det(JJᵀ) > GRAM_DET·(tr(JJᵀ)/m)^m bounds
#: cond(JJᵀ) by ≈ m^m / GRAM_DET, so Jᵀ(JJᵀ)⁻¹ is accurate to ≈ 1e-8 relative
GRAM_DET = 1e-8


@njit(cache=True)
def _pinv(J: np.ndarray) -> np.ndarray:
    m, n = J.shape
    if m == 1:
        nn = 0.0
        for j in range(n):
            nn += J[0, j] * J[0, j]
        return np.ascontiguousarray(J.T / nn) if nn > 1e-300 else np.zeros((n, 1))
    if m <= n:
        G = J @ J.T
        scale = np.trace(G) / m
        if scale > 0.0 and np.linalg.det(G) > GRAM_DET * scale**m:
            return np.ascontiguousarray(np.linalg.solve(G, J).T)
    return np.ascontiguousarray(np.linalg.pinv(J, rcond=RCOND))


@njit(cache=True)
def _pinv_null(J: np.ndarray):
    """(J⁺, I − J⁺J) in one call."""
    Jp = _pinv(J)
    return Jp, np.eye(J.shape[1]) - Jp @ J


def _as2d(J) -> np.ndarray:
    J = np.asarray(J, dtype=np.float64)
    return np.ascontiguousarray(J.reshape(1, -1) if J.ndim == 1 else J)


def _as1d(b) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(b, dtype=np.float64).reshape(-1))


@njit(cache=True)
def _paper(J, b, rows):
    """(19) with the paper's projectors: the tasks' rows stacked in J (Σm_k, n) and b (Σm_k,),
    task k in rows[k]:rows[k + 1]. Returns contributions (K, n) P_k v_k, P_k = N_1 … N_{k−1},
    the task velocities v_k = J_k⁺ b_k (K, n) and v_c = Σ_k P_k v_k (n,)."""
    K, n = rows.size - 1, J.shape[1]
    contrib = np.empty((K, n))
    vk = np.empty((K, n))
    P = np.eye(n)
    for k in range(K):
        Jk = np.ascontiguousarray(J[rows[k]:rows[k + 1]])
        bk = np.ascontiguousarray(b[rows[k]:rows[k + 1]])
        if k < K - 1:
            Jp, N = _pinv_null(Jk)
            vk[k] = Jp @ bk
            contrib[k] = P @ vk[k]
            P = P @ N
        else:  # the last task's projector N_K is not needed
            vk[k] = _pinv(Jk) @ bk
            contrib[k] = P @ vk[k]
    v = np.zeros(n)  # numpy's order of contrib.sum(axis=0)
    for k in range(K):
        v += contrib[k]
    return contrib, vk, v


@njit(cache=True)
def _solve_block(J, b):
    """J⁺ b (guarded pseudo-inverse)."""
    return _pinv(J) @ b


def pinv(J: np.ndarray) -> np.ndarray:
    """Moore–Penrose pseudo-inverse of J (m, n), small m ≤ n; zero rows give zero columns.

    Full row rank and well conditioned: Jᵀ(JJᵀ)⁻¹ (one small solve); otherwise the SVD
    pseudo-inverse with relative cut-off :data:`RCOND` (compiled: one call of a few µs).
    """
    return _pinv(_as2d(J))


def null_projector(J: np.ndarray) -> np.ndarray:
    """N = I − J⁺J (n, n)."""
    return _pinv_null(_as2d(J))[1]


def sat(k1: float, k2: float, e):
    """k1 tanh(k2 e) (the saturated proportional law used by every task)."""
    return k1 * np.tanh(k2 * np.asarray(e, float))


@dataclass
class NavResult:
    """v_c (8,) and the contribution of each priority level (v_c = Σ contributions), (4, 8)."""

    v: np.ndarray
    contributions: np.ndarray
    task_velocities: list[np.ndarray]


def navigation_law(
    tasks: list[tuple[np.ndarray, np.ndarray]],
    projector: Literal["paper", "augmented", "successive"] = "paper",
) -> NavResult:
    """Compose prioritised tasks as in (19).

    tasks: [(J_k (m_k, 8), b_k (m_k,)), ...] highest priority first (the paper: J1 = J_V with
    b1 = −k_V V − A_V, then J2, J3, J4 with the right-hand sides of (15), (17), (18)); a task
    with an all-zero Jacobian (J1 when V = 0) contributes nothing and projects nothing.
    Returns :class:`NavResult`; v_c in the units of q̇ (m/s, rad/s).
    """
    if projector == "paper":  # one compiled call: one pseudo-inverse per task serves v_k and N_k
        Js = [_as2d(J) for J, _ in tasks]
        rows = np.cumsum([0] + [J.shape[0] for J in Js])
        return paper_law(np.vstack(Js), np.concatenate([_as1d(b) for _, b in tasks]), rows)
    n = np.atleast_2d(tasks[0][0]).shape[1]
    vk = [pinv(J) @ np.atleast_1d(b) for J, b in tasks]
    if projector == "successive":
        v = np.zeros(n)
        contrib = np.zeros((len(tasks), n))
        Nbar = np.eye(n)
        rows = []
        for k, (J, b) in enumerate(tasks):
            J = np.atleast_2d(J)
            contrib[k] = pinv(J @ Nbar) @ (np.atleast_1d(b) - J @ v)
            v = v + contrib[k]
            rows.append(J)
            Nbar = null_projector(np.vstack(rows))
        return NavResult(v, contrib, vk)
    if projector == "augmented":
        Ns, rows = [], []
        for J, _ in tasks:
            rows.append(np.atleast_2d(J))
            Ns.append(null_projector(np.vstack(rows)))
    else:
        raise ValueError(f"controller.projector: expected 'paper', 'augmented' or 'successive', got {projector!r}")
    contrib = np.zeros((len(tasks), n))
    P = np.eye(n)
    for k, v in enumerate(vk):
        contrib[k] = P @ v
        P = P @ Ns[k]
    return NavResult(contrib.sum(axis=0), contrib, vk)


def paper_law(J: np.ndarray, b: np.ndarray, rows: np.ndarray) -> NavResult:
    """(19) with the paper's projectors (:func:`navigation_law`, ``projector="paper"``) on tasks
    already stacked: J (Σm_k, 8) float64 C-contiguous, b (Σm_k,), task k in rows
    rows[k]:rows[k + 1] (int64, K + 1 entries). Returns :class:`NavResult`."""
    contrib, vk, v = _paper(J, b, rows)
    return NavResult(v, contrib, list(vk))


def solve_block(J: np.ndarray, b: np.ndarray) -> np.ndarray:
    """J⁺ b for one square block of J_λ (guarded pseudo-inverse)."""
    return _solve_block(_as2d(J), _as1d(b))


def landing_law(J_uav: np.ndarray, b_uav: np.ndarray, J_rob: np.ndarray | None, b_rob: np.ndarray | None):
    """Landing law (20): returns (v_c (8,), v_m,c (4,) or None).

    J_uav = [J2; J3; J4] (8×8) with b_uav its 8 rows (NOTES §2.5 b2, b3, b4); J_rob =
    [J_m; J_dm; J_γm] (4×4) with b_rob (b_m). J_λ is block diagonal, so the two blocks are
    solved separately.
    """
    v = solve_block(J_uav, b_uav)
    vm = None if J_rob is None else solve_block(J_rob, b_rob)
    return v, vm


# --------------------------------------------------------------------------------------------
# right-hand sides of the task laws
# --------------------------------------------------------------------------------------------
def rhs_avoidance(V: float, A_V: float, k_V: float) -> np.ndarray:
    """b1 = −k_V V − A_V (11)."""
    return np.array([-k_V * V - A_V])


def d_band_error(d: float, d_min: float, d_max: float) -> float:
    """d̃ of (13): d_min − d below the band, d_max − d above it, 0 inside (m)."""
    if d < d_min:
        return d_min - d
    if d > d_max:
        return d_max - d
    return 0.0


def weight_error(f1: float, f2: float, rho: float, k1: float, k2: float) -> float:
    """γ̃1 = γ1* − γ1 = k_γ1,1 tanh(k_γ1,2 (f̌1/ρ − f̌2/(1 − ρ))) (rad), Section 4.1."""
    return k1 * math.tanh(k2 * (f1 / rho - f2 / (1.0 - rho)))


#: :func:`rhs_avoidance` and :func:`d_band_error` compiled for the kernels (the same source)
nb_rhs_avoidance = njit(cache=True)(rhs_avoidance)
nb_d_band_error = njit(cache=True)(d_band_error)


def robot_rhs(
    v_star: np.ndarray,
    xi_m_star: np.ndarray,
    xi_m: np.ndarray,
    dm: float,
    bar_length: float,
    gamma_ref: float,
    gamma_ref_dot: float,
    gamma_m: float,
    K_m1: float,
    K_m2: float,
    k_dm: tuple[float, float],
    k_gm: tuple[float, float],
    wrap: Literal["pi", "2pi"] = "pi",
) -> np.ndarray:
    """b_m (4,) of (20): [v* + K_m1 tanh(K_m2 (ξ_m*(s) − ξ_m)); k_dm1 tanh(k_dm2 (ℓB − d_m));
    γ̇_ref + k_γm1 tanh(k_γm2 (γ_ref − γ_m))], the angle error wrapped modulo π (γ_ref = γ2 in
    landing, option 1 of the paper); ``wrap="2pi"`` wraps it modulo 2π instead (keeps robot j
    under bar end j)."""
    v = np.ascontiguousarray(v_star, dtype=np.float64)
    th = robot_tanh(K_m2, xi_m_star, xi_m)
    return _robot_rhs(v, th, float(dm), float(bar_length), float(gamma_ref), float(gamma_ref_dot),
                      float(gamma_m), float(K_m1), float(k_dm[0]), float(k_dm[1]), float(k_gm[0]), float(k_gm[1]),
                      wrap == "2pi")[0]


def robot_tanh(K_m2: float, xi_m_star: np.ndarray, xi_m: np.ndarray) -> np.ndarray:
    """tanh(K_m2 (ξ_m*(s) − ξ_m)) (2,) of :func:`robot_rhs`, with numpy's tanh (as :func:`sat`;
    its SIMD tanh differs from the C library's in the last bit)."""
    return np.tanh(K_m2 * (np.asarray(xi_m_star, dtype=np.float64) - np.asarray(xi_m, dtype=np.float64)))


@njit(cache=True)
def _robot_rhs(v_star, th, dm, bar_length, gamma_ref, gamma_ref_dot, gamma_m, K_m1, k_dm1, k_dm2, k_gm1, k_gm2,
               wrap_2):
    """:func:`robot_rhs`, compiled, from th = :func:`robot_tanh`: (b_m (4,), the wrapped angle
    error γ_ref − γ_m)."""
    e = nb_wrap_2pi(gamma_ref - gamma_m) if wrap_2 else nb_wrap_pi(gamma_ref - gamma_m)
    b = np.empty(4)
    b[0] = v_star[0] + K_m1 * th[0]
    b[1] = v_star[1] + K_m1 * th[1]
    b[2] = k_dm1 * math.tanh(k_dm2 * (bar_length - dm))
    b[3] = gamma_ref_dot + k_gm1 * math.tanh(k_gm2 * e)
    return b, e
