"""Task variables and their Jacobians (paper Section 3, repaired as in NOTES §2).

Pure functions of the configuration q = [x1, y1, z1, ψ1, x2, y2, z2, ψ2] (8, UAV g.c. positions
and yaws, world ENU), the robots' configuration q_m = [x_m1, y_m1, x_m2, y_m2] (4), the lateral
pendular angle α of the bar and the obstacle states. Every Jacobian printed in the paper as a
2×4 block is a row of 8 here (first printed row = UAV 1's entries, second = UAV 2's; NOTES §1).

- UAV formation (Section 3.1): d = ‖ξ1 − ξ2‖, γ1 = asin((z2 − z1)/d),
  γ2 = atan2(y2 − y1, x2 − x1) (a line angle: its errors are wrapped modulo π), with J_d, J_γ1
  (NOTES §2.1 repair), J_γ2.
- Payload (Section 3.2, eqs. (4)–(7)): joint points ξ_ℓ1, ξ_ℓ2 and bar g.c.
  ξ_ℓ = (1 − λ)ξ_ℓ1 + λξ_ℓ2 computed "as if γ1 = 0" from the attachment points p_i = ξ_i − a ẑ
  (a = 0.25 m below each g.c., NOTES §3), h = √(ℓC² − (d − ℓB)²/4), the direction
  n = [sα sγ2, −sα cγ2, −cα]; ξ̇_ℓi = J_ℓi q̇ + A_ℓ. ``jacobian="exact"`` (default) is the exact
  derivative of (4)–(5):
  J_ℓ1 = ½[I 0 I 0] + (ℓB/2d)[I 0 −I 0] − (ℓB/2d²)(p1 − p2)J_d + ((d − ℓB)/4h)(−n)J_d
  + h sα [cγ2, sγ2, 0]ᵀ J_γ2, and J_ℓ2 with the signs of the two ℓB terms flipped;
  ``jacobian="printed"`` is the paper's printed form (ℓB/2d block with flipped sign, no
  (ℓB/2d²) term, coefficient d/4h instead of (d − ℓB)/4h; NOTES §2.3). With λ = ½ the two
  forms of J_ℓ differ only by (ℓB/4h)(−n)J_d. A_ℓ = h [cα sγ2, −cα cγ2, sα]ᵀ α̇.
- Collision avoidance (Section 3.3, eqs. (8)–(9)): formation centre ξ_c = (ξ1 + ξ2 + ξ_ℓ)/3,
  V = Σ V_i, V_i = exp(−Σ_k (ξ_c,k − ξ_o,k)^n / a_k), set to 0 (with its Jacobian) when
  V_i < ς; J_Vi = −⅓ a_iᵀ(J_ℓ + [I 0 I 0]), A_Vi = a_iᵀ(ξ̇_o,i − ⅓A_ℓ),
  a_i = n V_i [(ξ_c,k − ξ_o,k)^(n−1)/a_k]_k.
- UAV yaws (Section 3.4): J_ψ1 = e4, J_ψ2 = e8 (NOTES §2.2).
- Ground robots (Section 3.5): ξ_m = (ξ_m1 + ξ_m2)/2, d_m = ‖ξ_m1 − ξ_m2‖,
  γ_m = atan2(y_m2 − y_m1, x_m2 − x_m1), with J_m, J_dm, J_γm (rows of 4).
- Measured quantities (NOTES §3): :func:`measured_alpha`, :func:`bar_yaw_pitch`.
- Suspension offset (anti-sway, :func:`sway_offset`): the measured bar's offset from its static
  hang under the suspension (:func:`static_hang`: the equilibrium of the cables and bar in the
  vertical plane of the attachment points) in the formation frame (lateral e⊥, longitudinal
  e∥, vertical ẑ), in yaw (bar yaw − γ2) and in pitch, with its rate.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit

_I3 = np.eye(3)
#: [I3 0 I3 0] (3×8): picks ξ1 + ξ2 from q̇
SUM_POS = np.zeros((3, 8))
SUM_POS[:, 0:3] = _I3
SUM_POS[:, 4:7] = _I3
#: [I3 0 −I3 0] (3×8): picks ξ1 − ξ2 from q̇
DIFF_POS = np.zeros((3, 8))
DIFF_POS[:, 0:3] = _I3
DIFF_POS[:, 4:7] = -_I3
J_PSI1 = np.eye(8)[3]
J_PSI2 = np.eye(8)[7]
J4 = np.vstack([J_PSI1, J_PSI2])
#: minimum horizontal UAV distance, hang depth and robot distance used in denominators (m)
EPS_DIST = 1e-6


def wrap_2pi(a: float) -> float:
    """Angle wrapped to (−π, π] (yaw errors, NOTES §1)."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def wrap_pi(a: float) -> float:
    """Line-angle error wrapped modulo π to (−π/2, π/2] (γ2, γ_m errors, NOTES §1)."""
    return 0.5 * math.pi - (0.5 * math.pi - a) % math.pi


#: :func:`wrap_2pi`, :func:`wrap_pi` compiled for the kernels (the same source; numba's float
#: modulo is Python's, so both give the same bits)
nb_wrap_2pi = njit(cache=True)(wrap_2pi)
nb_wrap_pi = njit(cache=True)(wrap_pi)


@dataclass(frozen=True)
class Geometry:
    """Model geometry of the controller: ℓB (m), ℓC (m), attachment offset a below each UAV
    g.c. (m), bar mass split λ (UAV 2's share of ξ_ℓ)."""

    bar_length: float = 2.0
    cable_length: float = 4.0
    attach_offset: float = 0.25
    lam: float = 0.5


@dataclass
class Formation:
    """UAV formation variables (Section 3.1). Rows J_* are (8,)."""

    d: float
    gamma1: float
    gamma2: float
    J_d: np.ndarray
    J_gamma1: np.ndarray
    J_gamma2: np.ndarray


def formation(q: np.ndarray) -> Formation:
    """d (m), γ1, γ2 (rad) and J_d, J_γ1, J_γ2 ((8,) each) at q (8,)."""
    d, gamma1, gamma2, J = _formation(np.ascontiguousarray(q, dtype=np.float64))
    return Formation(d, gamma1, gamma2, J[0], J[1], J[2])


@njit(cache=True)
def _formation(q):
    """:func:`formation`, compiled: (d, γ1, γ2, J (3, 8) = [J_d; J_γ1; J_γ2])."""
    dx, dy, dz = q[0] - q[4], q[1] - q[5], q[2] - q[6]  # ξ1 − ξ2
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    d = max(d, EPS_DIST)
    rho2 = max(dx * dx + dy * dy, EPS_DIST**2)
    rho = math.sqrt(rho2)
    J = np.zeros((3, 8))
    # J_d = [ξ1 − ξ2, 0, ξ2 − ξ1, 0]/d
    J[0, 0], J[0, 1], J[0, 2] = dx / d, dy / d, dz / d
    J[0, 4], J[0, 5], J[0, 6] = -dx / d, -dy / d, -dz / d
    # γ1 = asin((z2 − z1)/d); J_γ1 = (1/ρ)[0 0 −1 0 | 0 0 1 0] + ((z1 − z2)/(dρ)) J_d (NOTES §2.1)
    gamma1 = math.asin(max(-1.0, min(1.0, -dz / d)))
    c = dz / (d * rho)
    for j in range(8):
        J[1, j] = c * J[0, j]
    J[1, 2] -= 1.0 / rho
    J[1, 6] += 1.0 / rho
    # γ2 = atan2(y2 − y1, x2 − x1); J_γ2 = (1/ρ²)[y2−y1, x1−x2, 0, 0 | y1−y2, x2−x1, 0, 0]
    gamma2 = math.atan2(-dy, -dx)
    J[2, 0], J[2, 1], J[2, 4], J[2, 5] = -dy / rho2, dx / rho2, dy / rho2, -dx / rho2
    return d, gamma1, gamma2, J


@dataclass
class BarModel:
    """Model of the bar (eqs. (4)–(7)): joint points, g.c., Jacobians (3×8), A_ℓ (3,), h."""

    xi_l1: np.ndarray
    xi_l2: np.ndarray
    xi_l: np.ndarray
    J_l1: np.ndarray
    J_l2: np.ndarray
    J_l: np.ndarray
    A_l: np.ndarray
    h: float


def bar_model(
    q: np.ndarray,
    alpha: float,
    alpha_dot: float,
    geom: Geometry,
    jacobian: Literal["exact", "printed"] = "exact",
    form: Formation | None = None,
) -> BarModel:
    """Joint points and bar g.c. of eqs. (4)–(5) and their Jacobians (NOTES §2.3, §3).

    Inputs: q (8,) [m, rad]; α, α̇ (rad, rad/s) lateral pendular angle and rate; geom; jacobian
    "exact" | "printed"; form (optional, :func:`formation` at q, to avoid recomputing it).
    Returns :class:`BarModel` (positions m, world ENU; J (3, 8); A_ℓ (3,) m/s).
    """
    f = form if form is not None else formation(q)
    if jacobian not in ("exact", "printed"):
        raise ValueError(f"controller.jacobian: expected 'exact' or 'printed', got {jacobian!r}")
    q = np.ascontiguousarray(q, dtype=np.float64)
    return BarModel(*_bar_model(q, float(alpha), float(alpha_dot), float(geom.bar_length), float(geom.cable_length),
                                float(geom.attach_offset), float(geom.lam), jacobian == "exact", float(f.d),
                                float(f.gamma2), f.J_d, f.J_gamma2))


@njit(cache=True)
def _bar_model(q, alpha, alpha_dot, lB, lC, attach_offset, lam, exact, d, gamma2, J_d, J_gamma2):
    """:func:`bar_model`, compiled: (ξ_ℓ1, ξ_ℓ2, ξ_ℓ, J_ℓ1, J_ℓ2, J_ℓ, A_ℓ, h)."""
    p1 = q[0:3].copy()
    p2 = q[4:7].copy()
    p1[2] -= attach_offset
    p2[2] -= attach_offset
    h2 = lC * lC - 0.25 * (d - lB) ** 2
    h = math.sqrt(max(h2, EPS_DIST**2))
    sa, ca = math.sin(alpha), math.cos(alpha)
    s2, c2 = math.sin(gamma2), math.cos(gamma2)
    n = np.array([sa * s2, -sa * c2, -ca])
    mid = 0.5 * (p1 + p2)
    diff = p1 - p2
    k = lB / (2.0 * d)
    xi_l1 = mid + k * diff + h * n
    xi_l2 = mid - k * diff + h * n
    xi_l = (1.0 - lam) * xi_l1 + lam * xi_l2
    common = 0.5 * SUM_POS + h * sa * np.outer(np.array([c2, s2, 0.0]), J_gamma2)
    if exact:
        common = common + ((d - lB) / (4.0 * h)) * np.outer(-n, J_d)
        end = k * DIFF_POS - (lB / (2.0 * d * d)) * np.outer(diff, J_d)
    else:  # printed
        common = common + (d / (4.0 * h)) * np.outer(-n, J_d)
        end = -k * DIFF_POS
    J_l1 = common + end
    J_l2 = common - end
    J_l = (1.0 - lam) * J_l1 + lam * J_l2
    A_l = h * np.array([ca * s2, -ca * c2, sa]) * alpha_dot
    return xi_l1, xi_l2, xi_l, J_l1, J_l2, J_l, A_l, h


def formation_bar(
    q: np.ndarray,
    alpha: float,
    alpha_dot: float,
    geom: Geometry,
    jacobian: Literal["exact", "printed"] = "exact",
) -> tuple[Formation, BarModel]:
    """:func:`formation` and :func:`bar_model` at q in one compiled call (same inputs and
    results; the per-step path of the controller)."""
    if jacobian not in ("exact", "printed"):
        raise ValueError(f"controller.jacobian: expected 'exact' or 'printed', got {jacobian!r}")
    d, g1, g2, Jf, X, Jb, h = _formation_bar(
        np.ascontiguousarray(q, dtype=np.float64), float(alpha), float(alpha_dot), float(geom.bar_length),
        float(geom.cable_length), float(geom.attach_offset), float(geom.lam), jacobian == "exact")
    return Formation(d, g1, g2, Jf[0], Jf[1], Jf[2]), BarModel(X[0], X[1], X[2], Jb[0], Jb[1], Jb[2], X[3], h)


@njit(cache=True)
def _formation_bar(q, alpha, alpha_dot, lB, lC, attach_offset, lam, exact):
    """:func:`formation_bar`, compiled: (d, γ1, γ2, [J_d; J_γ1; J_γ2] (3, 8),
    [ξ_ℓ1; ξ_ℓ2; ξ_ℓ; A_ℓ] (4, 3), [J_ℓ1, J_ℓ2, J_ℓ] (3, 3, 8), h)."""
    d, g1, g2, Jf = _formation(q)
    xi_l1, xi_l2, xi_l, J_l1, J_l2, J_l, A_l, h = _bar_model(
        q, alpha, alpha_dot, lB, lC, attach_offset, lam, exact, d, g2, Jf[0], Jf[2])
    X = np.empty((4, 3))
    X[0], X[1], X[2], X[3] = xi_l1, xi_l2, xi_l, A_l
    Jb = np.empty((3, 3, 8))
    Jb[0], Jb[1], Jb[2] = J_l1, J_l2, J_l
    return d, g1, g2, Jf, X, Jb, h


@dataclass(frozen=True)
class FieldParams:
    """Potential-field parameters (eq. (8)): exponent n (even), a = (a_x, a_y, a_z), ς, k_V."""

    n: int = 2
    a: tuple[float, float, float] = (2.5, 2.5, 4.0)
    varsigma: float = 0.001


@dataclass
class Potential:
    """Collision-avoidance task: V, J_V (8,), A_V, per-obstacle V_i (after the ς cut-off),
    formation centre ξ_c (3,)."""

    V: float
    J_V: np.ndarray
    A_V: float
    V_i: np.ndarray
    xi_c: np.ndarray


def potential(
    q: np.ndarray,
    bar: BarModel,
    obstacles: np.ndarray | None,
    obstacle_velocities: np.ndarray | None,
    field: FieldParams,
) -> Potential:
    """V, J_V, A_V of eqs. (8)–(9) at q (8,) with the bar model ``bar`` (from the same q, α, α̇).

    obstacles (N, 3) m and obstacle_velocities (N, 3) m/s, world ENU (None or N = 0: V = 0).
    Compiled in two parts around numpy's exp (its SIMD exp is what the sums use, to the bit).
    """
    P = obstacle_points(obstacles)
    xi_c, r, expo, far = _potential_offsets(np.ascontiguousarray(q, dtype=np.float64),
                                            np.ascontiguousarray(bar.xi_l, dtype=np.float64), P,
                                            _field_scales(field.a), field.n, potential_cutoff(field))
    return potential_field(xi_c, r, expo, far, obstacle_velocities, bar, field)


def obstacle_points(obstacles: np.ndarray | None) -> np.ndarray:
    """Obstacle positions as a C-contiguous float (N, 3) array (N = 0 for None)."""
    return _NO_POINTS if obstacles is None or len(obstacles) == 0 else _points(obstacles)


def potential_cutoff(field: FieldParams) -> float:
    """Exponent below which exp() is below ς with a margin far beyond rounding (ln ς − 1e-6)."""
    return math.log(field.varsigma) - 1e-6


def potential_field(
    xi_c: np.ndarray,
    r: np.ndarray,
    expo: np.ndarray,
    far: bool,
    obstacle_velocities: np.ndarray | None,
    bar: BarModel,
    field: FieldParams,
) -> Potential:
    """:func:`potential` from the offsets of its compiled first part ``_potential_offsets``: ξ_c
    (3,), r = ξ_c − ξ_o (N, 3), the exponents (N,) and ``far`` (every exponent below
    :func:`potential_cutoff`: all V_i are cut to 0 — the result the full evaluation gives); else
    V_i = exp(exponent) with numpy's exp (its SIMD exp, to the bit) and the compiled second part."""
    N = r.shape[0]
    if far:
        return Potential(0.0, np.zeros(8), 0.0, np.zeros(N), xi_c)
    Vo = np.zeros((N, 3)) if obstacle_velocities is None else _points(obstacle_velocities)
    Vi = np.exp(expo)
    V, J_V, A_V = _potential_field(Vi, r, Vo, _field_scales(field.a), field.n, float(field.varsigma),
                                   np.ascontiguousarray(bar.J_l, dtype=np.float64),
                                   np.ascontiguousarray(bar.A_l, dtype=np.float64))
    return Potential(V, J_V, A_V, Vi, xi_c)


_NO_POINTS = np.zeros((0, 3))


def _points(x) -> np.ndarray:
    """x as a C-contiguous float (N, 3) array."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    return x if x.ndim == 2 and x.shape[1] == 3 else x.reshape(-1, 3)


@functools.lru_cache(maxsize=16)
def _field_scales(a: tuple[float, float, float]) -> np.ndarray:
    """(a_x, a_y, a_z) as a read-only array (cached per field)."""
    arr = np.array(a, dtype=np.float64)
    arr.flags.writeable = False
    return arr


@njit(cache=True)
def _centre(q, xi_l):
    """Formation centre ξ_c = (ξ1 + ξ2 + ξ_ℓ)/3 (3,)."""
    xi_c = np.empty(3)
    for k in range(3):
        xi_c[k] = (q[k] + q[4 + k] + xi_l[k]) / 3.0
    return xi_c


@njit(cache=True)
def _npow(x, k):
    """x**k for an integer k ≥ 1 as numpy computes it (k = 1: x, k = 2: x·x; otherwise pow, which
    may differ from numpy's SIMD pow in the last bit)."""
    if k == 1:
        return x
    if k == 2:
        return x * x
    return x ** float(k)


@njit(cache=True)
def _np_sum(x):
    """Σ x of a contiguous 1-D array in numpy's order: pairwise, blocks of ≤ 128 summed with 8
    accumulators, longer runs split in halves (a multiple of 8 first); iterative post-order walk
    of that split tree (compiled recursion does not cache)."""
    n = x.size
    if n <= 128:
        return 0.0 + _sum_block(x, 0, n)
    st_i = np.empty(64, np.int64)
    st_n = np.empty(64, np.int64)
    st_s = np.zeros(64, np.int64)
    vals = np.empty(64)
    sp, nv = 0, 0
    st_i[0], st_n[0] = 0, n
    while sp >= 0:
        i0, m = st_i[sp], st_n[sp]
        if m <= 128:
            vals[nv] = _sum_block(x, i0, m)
            nv += 1
            sp -= 1
            continue
        m2 = m // 2
        m2 -= m2 % 8
        if st_s[sp] == 0:  # left half
            st_s[sp] = 1
            sp += 1
            st_i[sp], st_n[sp], st_s[sp] = i0, m2, 0
        elif st_s[sp] == 1:  # right half
            st_s[sp] = 2
            sp += 1
            st_i[sp], st_n[sp], st_s[sp] = i0 + m2, m - m2, 0
        else:  # left + right
            nv -= 1
            vals[nv - 1] = vals[nv - 1] + vals[nv]
            sp -= 1
    return 0.0 + vals[0]


@njit(cache=True)
def _sum_block(x, i0, n):
    """numpy's pairwise sum of x[i0:i0 + n], n ≤ 128."""
    if n < 8:
        res = 0.0
        for i in range(i0, i0 + n):
            res += x[i]
        return res
    r = x[i0:i0 + 8].copy()
    i = 8
    while i < n - (n % 8):
        for j in range(8):
            r[j] += x[i0 + i + j]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        res += x[i0 + i]
        i += 1
    return res


@njit(cache=True)
def _potential_offsets(q, xi_l, P, a, n, expo_far):
    """ξ_c (3,), r = ξ_c − ξ_o (N, 3), the exponents −Σ_k r_k^n / a_k (N,) of eq. (8) and
    whether every exponent is below ``expo_far`` (ln ς minus a margin: no V_i survives the cut)."""
    xi_c = _centre(q, xi_l)
    N = P.shape[0]
    r = np.empty((N, 3))
    expo = np.empty(N)
    far = True
    for i in range(N):
        acc = 0.0
        for k in range(3):
            r[i, k] = xi_c[k] - P[i, k]
            acc += _npow(r[i, k], n) / a[k]
        expo[i] = -acc
        far = far and expo[i] < expo_far
    return xi_c, r, expo, far


@njit(cache=True)
def _potential_field(Vi, r, Vo, a, n, varsigma, J_l, A_l):
    """V, J_V (8,), A_V of eqs. (8)–(9) from V_i = exp(expo) (N,), cut to 0 below ς in place."""
    N = Vi.size
    for i in range(N):
        if Vi[i] < varsigma:
            Vi[i] = 0.0
    J_V = np.zeros(8)
    if not Vi.any():
        return 0.0, J_V, 0.0
    ai = np.empty((N, 3))
    asum = np.zeros(3)
    aV = np.empty((N, 3))
    for i in range(N):
        for k in range(3):
            ai[i, k] = n * Vi[i] * _npow(r[i, k], n - 1) / a[k]
            asum[k] += ai[i, k]
            aV[i, k] = ai[i, k] * Vo[i, k]
    J_c = (J_l + SUM_POS) / 3.0
    J_V = (-asum) @ J_c
    A_V = _np_sum(aV.ravel()) - (asum @ A_l) / 3.0
    return _np_sum(Vi), J_V, A_V


@dataclass
class Robots:
    """Ground-robot formation (Section 3.5): ξ_m (2,), d_m, γ_m; J_m (2×4), J_dm, J_γm (4,)."""

    xi_m: np.ndarray
    dm: float
    gamma_m: float
    J_m: np.ndarray
    J_dm: np.ndarray
    J_gamma_m: np.ndarray


J_M = 0.5 * np.hstack([np.eye(2), np.eye(2)])


def robots(qm: np.ndarray) -> Robots:
    """Midpoint, distance, relative orientation and their Jacobians at q_m (4,) m."""
    return robots_with_rate(qm, None)[0]


def robots_with_rate(qm: np.ndarray, qm_dot: np.ndarray | None) -> tuple[Robots, np.ndarray]:
    """:func:`robots` at q_m (4,) m and the midpoint velocity ξ̇_m = J_m q̇_m (2,) m/s (zeros
    without qm_dot (4,) m/s), in one compiled call."""
    rate = qm_dot is not None
    out, dm, gm = _robots(np.ascontiguousarray(qm, dtype=np.float64),
                          np.ascontiguousarray(qm_dot, dtype=np.float64) if rate else _ZERO4, rate)
    return Robots(out[0:2], dm, gm, J_M, out[2:6], out[6:10]), out[10:12]


_ZERO4 = np.zeros(4)


@njit(cache=True)
def _robots(qm, qm_dot, rate):
    """:func:`robots_with_rate`, compiled: ([ξ_m (2), J_dm (4), J_γm (4), ξ̇_m (2)], d_m, γ_m)."""
    dx, dy = qm[0] - qm[2], qm[1] - qm[3]  # ξ_m1 − ξ_m2
    d2 = max(dx * dx + dy * dy, EPS_DIST**2)
    dm = math.sqrt(d2)
    out = np.zeros(12)
    out[0], out[1] = 0.5 * (qm[0] + qm[2]), 0.5 * (qm[1] + qm[3])
    out[2], out[3], out[4], out[5] = dx / dm, dy / dm, -dx / dm, -dy / dm
    out[6], out[7], out[8], out[9] = -dy / d2, dx / d2, dy / d2, -dx / d2
    if rate:
        out[10:12] = J_M @ qm_dot
    return out, dm, math.atan2(-dy, -dx)


def bar_yaw_pitch(end1: np.ndarray, end2: np.ndarray) -> tuple[float, float]:
    """Bar yaw atan2(Δy, Δx) and pitch asin(Δz/‖Δ‖), Δ = end2 − end1 (NOTES §3), rad."""
    D = np.asarray(end2, float) - np.asarray(end1, float)
    L = float(np.linalg.norm(D))
    if L < EPS_DIST:
        return 0.0, 0.0
    return math.atan2(D[1], D[0]), math.asin(max(-1.0, min(1.0, D[2] / L)))


def measured_alpha(xi1: np.ndarray, xi2: np.ndarray, end1: np.ndarray, end2: np.ndarray) -> float:
    """α from points (NOTES §3): m = (ξ1 + ξ2)/2, c = (end1 + end2)/2, r = c − m,
    e⊥ = [sγ2, −cγ2, 0] with γ2 = atan2(y2 − y1, x2 − x1) of the UAVs; α = atan2(r·e⊥, −r·ẑ)."""
    xi1, xi2 = np.asarray(xi1, float), np.asarray(xi2, float)
    r = 0.5 * (np.asarray(end1, float) + np.asarray(end2, float)) - 0.5 * (xi1 + xi2)
    g2 = math.atan2(xi2[1] - xi1[1], xi2[0] - xi1[0])
    return math.atan2(r[0] * math.sin(g2) - r[1] * math.cos(g2), -r[2])



@njit(cache=True)
def _hang_ends(phi: float, D: float, H: float, L: float, b: float):
    """Bar ends (ok, u1, w1, u2, w2) of the planar cable–bar linkage with cable 1 at angle φ from
    the vertical (attachment 1 at (0, 0), attachment 2 at (D, H)); ok = False if it cannot close."""
    e1u, e1w = L * math.sin(phi), -L * math.cos(phi)
    du, dw = D - e1u, H - e1w
    r = math.hypot(du, dw)
    if not abs(L - b) < r < L + b:
        return False, 0.0, 0.0, 0.0, 0.0
    a = (b * b - L * L + r * r) / (2.0 * r)
    hh = math.sqrt(max(b * b - a * a, 0.0))
    pu, pw = e1u + a * du / r, e1w + a * dw / r
    w_a, w_b = pw + hh * du / r, pw - hh * du / r
    if w_a < w_b:  # the lower of the two closures: the hanging one
        return True, e1u, e1w, pu - hh * dw / r, w_a
    return True, e1u, e1w, pu + hh * dw / r, w_b


_GOLD = 0.5 * (3.0 - math.sqrt(5.0))


@njit(cache=True)
def _hang_height(phi: float, D: float, H: float, L: float, b: float) -> float:
    """Bar-centre height of the linkage at φ (equal end masses), +inf if it cannot close."""
    ok, _, w1, _, w2 = _hang_ends(phi, D, H, L, b)
    return 0.5 * (w1 + w2) if ok else math.inf


@njit(cache=True)
def _hang_slope(phi: float, D: float, H: float, L: float, b: float) -> float:
    """d(centre height)/dφ of the linkage (virtual work): end 1 moves ⊥ cable 1, end 2 ⊥ cable 2
    at the rate that keeps the bar length; zero at the equilibrium; NaN if it cannot close."""
    ok, u1, w1, u2, w2 = _hang_ends(phi, D, H, L, b)
    if not ok:
        return math.nan
    v1u, v1w = L * math.cos(phi), L * math.sin(phi)
    n2u, n2w = -(w2 - H), u2 - D  # ⊥ cable 2
    bu, bw = u2 - u1, w2 - w1
    den = bu * n2u + bw * n2w
    if abs(den) < 1e-12:
        return math.nan
    lam2 = (bu * v1u + bw * v1w) / den
    return 0.5 * (v1w + lam2 * n2w)


@njit(cache=True)
def _static_hang(D: float, H: float, L: float, b: float, lam: float):
    phi0 = math.asin(max(-1.0, min(1.0, (D - b) / (2.0 * L))))
    lo, hi = phi0 - 0.8, phi0 + 0.8
    x1, x2 = lo + _GOLD * (hi - lo), hi - _GOLD * (hi - lo)
    f1, f2 = _hang_height(x1, D, H, L, b), _hang_height(x2, D, H, L, b)
    for _ in range(30):  # golden section: interval 1.6 · 0.618^30 ≈ 9e-7 rad
        if f1 < f2:
            hi, x2, f2 = x2, x1, f1
            x1 = lo + _GOLD * (hi - lo)
            f1 = _hang_height(x1, D, H, L, b)
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = hi - _GOLD * (hi - lo)
            f2 = _hang_height(x2, D, H, L, b)
    # then the simple root of the slope by secant steps (the flat minimum alone leaves φ
    # uncertain to ≈ √ε; the root is accurate to rounding)
    pa, pb = lo, hi
    ga, gb = _hang_slope(pa, D, H, L, b), _hang_slope(pb, D, H, L, b)
    for _ in range(12):
        if not (math.isfinite(ga) and math.isfinite(gb)) or gb == ga:
            break
        pc = pb - gb * (pb - pa) / (gb - ga)
        if not lo - 1e-3 <= pc <= hi + 1e-3:
            break
        pa, ga, pb, gb = pb, gb, pc, _hang_slope(pc, D, H, L, b)
        if abs(pb - pa) < 1e-15:
            break
    if math.isfinite(gb) and lo - 1e-3 <= pb <= hi + 1e-3:
        lo = hi = pb
    ok, u1, w1, u2, w2 = _hang_ends(0.5 * (lo + hi), D, H, L, b)
    if not ok:
        d = math.hypot(D, H)
        h = math.sqrt(max(L * L - 0.25 * (d - b) ** 2, EPS_DIST**2))
        return 0.5 * D, 0.5 * H - h, math.atan2(H, D)
    return (1.0 - lam) * u1 + lam * u2, (1.0 - lam) * w1 + lam * w2, math.atan2(w2 - w1, u2 - u1)


def static_hang(D: float, H: float, cable_length: float, bar_length: float, lam: float = 0.5) -> tuple[float, float, float]:
    """Static equilibrium of the bar on two inextensible cables under fixed attachment points,
    in their vertical plane: attachment 1 at (0, 0), attachment 2 at (D, H) (D > 0 horizontal
    along e∥ toward attachment 2, H up; m). The bar's two equal end masses hang where the bar
    centre is lowest (the linkage has one degree of freedom: cable 1's angle φ; a golden-section
    search, then secant steps on the slope of the centre height; compiled, one call). Returns
    (u, w, θ): the bar point (1 − λ)·end 1 + λ·end 2 (m, along e∥ and up from attachment 1) and
    the bar pitch θ = atan2(w2 − w1, u2 − u1) (rad). With H = 0 it is the trapezoid of eqs.
    (4)–(5) (u = D/2, w = −h, θ = 0); with H ≠ 0 the bar pitches by ≈ 2γ1 for the paper's
    geometry and its centre moves along e∥ (the model of eqs. (4)–(5) keeps it parallel to the
    UAV segment, below the midpoint). Falls back to that model when the linkage cannot close
    (e.g. D < ℓB − 2ℓC)."""
    return _static_hang(float(D), float(H), float(cable_length), float(bar_length), float(lam))


@dataclass
class SwayOffset:
    """The measured bar's offset from its static hang under the suspension (:func:`sway_offset`).

    s (5,): [lateral (m, along e⊥ = [sγ2, −cγ2, 0]), longitudinal (m, along e∥ = [cγ2, sγ2, 0]),
    vertical (m, ẑ), yaw (rad, bar yaw − γ2 wrapped to (−π, π]), pitch (rad, bar pitch − the
    static hang's pitch)]; s_dot (5,) its rate (m/s, rad/s) or None without measured
    velocities; e_perp, e_par (3,) the horizontal unit vectors; hang (u, w, θ) of
    :func:`static_hang`.
    """

    s: np.ndarray
    s_dot: np.ndarray | None
    e_perp: np.ndarray
    e_par: np.ndarray
    hang: tuple[float, float, float]


def sway_offset(
    q: np.ndarray,
    bar_ends: np.ndarray,
    geom: Geometry,
    form: Formation | None = None,
    bar_end_velocities: np.ndarray | None = None,
    q_dot: np.ndarray | None = None,
) -> SwayOffset:
    """Offset of the measured bar from its static hang under the suspension.

    The static hang (:func:`static_hang`) is the equilibrium of the bar on its cables below the
    attachment points p_i = ξ_i − a ẑ, in their vertical plane: no lateral offset, yaw γ2, and
    the centre and pitch of the planar linkage. Every oscillation of the suspended bar relative
    to its suspension shows in this offset: the lateral pendulum (≈ h sin α along e⊥), the
    longitudinal swing (e∥), the vertical bounce on the elastic cables (ẑ; its static part, the
    cables' stretch, is a constant), the torsional swing about the vertical (yaw) and the
    pitching of the bar (anti-phase bounce).

    Inputs: q (8,) [m, rad]; bar_ends (2, 3) m (measured, world ENU); geom; form
    (:func:`formation` at q, optional); bar_end_velocities (2, 3) m/s and q_dot (8,) [m/s,
    rad/s] (both needed for the rate). The rate is the measured bar's rate minus that of the
    model bar of eqs. (4)–(5) at α = 0 (J_ℓ q̇, γ̇2, γ̇1): the static hang's own rate, which
    differs from it only through the slow change of the hang's shape with d and γ1, is not
    differentiated. Returns :class:`SwayOffset`.
    """
    args = sway_args(q, bar_ends, geom, form, bar_end_velocities, q_dot)
    s, s_dot, e_perp, e_par, hang = _sway_offset(*args)
    return SwayOffset(s, s_dot if args[11] else None, e_perp, e_par, hang)


def sway_args(
    q: np.ndarray,
    bar_ends: np.ndarray,
    geom: Geometry,
    form: Formation | None = None,
    bar_end_velocities: np.ndarray | None = None,
    q_dot: np.ndarray | None = None,
) -> tuple:
    """The arguments of the compiled :func:`sway_offset` kernel ``_sway_offset`` (same inputs)."""
    f = form if form is not None else formation(q)
    e, rate, ev, qd = sway_arrays(bar_ends, bar_end_velocities, q_dot)
    return (np.ascontiguousarray(q, dtype=np.float64), e, float(geom.bar_length), float(geom.cable_length),
            float(geom.attach_offset), float(geom.lam), float(f.d), float(f.gamma2), f.J_d, f.J_gamma1, f.J_gamma2,
            rate, ev, qd)


def sway_arrays(bar_ends: np.ndarray, bar_end_velocities: np.ndarray | None, q_dot: np.ndarray | None) -> tuple:
    """(bar ends (2, 3), rate known, bar-end velocities (2, 3), q̇ (8,)) as the sway kernel takes
    them (without the rate: the ends and zeros stand in for the velocities)."""
    e = np.ascontiguousarray(bar_ends, dtype=np.float64).reshape(2, 3)
    rate = bar_end_velocities is not None and q_dot is not None
    ev = np.ascontiguousarray(bar_end_velocities, dtype=np.float64).reshape(2, 3) if rate else e
    qd = np.ascontiguousarray(q_dot, dtype=np.float64).reshape(8) if rate else _ZERO8
    return e, rate, ev, qd


_ZERO8 = np.zeros(8)


@njit(cache=True)
def _sway_offset(q, e, lB, lC, attach_offset, lam, d, gamma2, J_d, J_gamma1, J_gamma2, rate, ev, qd):
    """:func:`sway_offset`, compiled: (s, s_dot (zeros without ``rate``), e_perp, e_par, hang)."""
    a1 = np.array([q[0], q[1], q[2] - attach_offset])
    s2, c2 = math.sin(gamma2), math.cos(gamma2)
    e_perp = np.array([s2, -c2, 0.0])
    e_par = np.array([c2, s2, 0.0])
    D = math.hypot(q[4] - q[0], q[5] - q[1])
    H = q[6] - q[2]
    hang = _static_hang(D, H, lC, lB, lam)
    r = (1.0 - lam) * e[0] + lam * e[1] - a1
    Db = e[1] - e[0]
    nb2 = Db[0] * Db[0] + Db[1] * Db[1] + Db[2] * Db[2]
    nb = math.sqrt(max(nb2, EPS_DIST**2))
    rho2 = max(Db[0] * Db[0] + Db[1] * Db[1], EPS_DIST**2)
    yaw = math.atan2(Db[1], Db[0])
    pitch = math.asin(max(-1.0, min(1.0, Db[2] / nb)))
    s = np.array([r @ e_perp, r @ e_par - hang[0], r[2] - hang[1], nb_wrap_2pi(yaw - gamma2), pitch - hang[2]])
    s_dot = np.zeros(5)
    if rate:
        model = _bar_model(q, 0.0, 0.0, lB, lC, attach_offset, lam, True, d, gamma2, J_d, J_gamma2)
        xi_l, J_l = model[2], model[5]
        g2_dot = J_gamma2 @ qd
        g1_dot = J_gamma1 @ qd
        rd = (1.0 - lam) * ev[0] + lam * ev[1] - J_l @ qd  # relative to the model bar
        rm = (1.0 - lam) * e[0] + lam * e[1] - xi_l
        Dd = ev[1] - ev[0]
        yaw_dot = (Db[0] * Dd[1] - Db[1] * Dd[0]) / rho2
        pitch_dot = (Dd[2] * nb2 - Db[2] * (Db @ Dd)) / (nb2 * math.sqrt(rho2))
        # components in the rotating frame: ė⊥ = γ̇2 e∥, ė∥ = −γ̇2 e⊥
        s_dot[0] = rd @ e_perp + g2_dot * (rm @ e_par)
        s_dot[1] = rd @ e_par - g2_dot * (rm @ e_perp)
        s_dot[2] = rd[2]
        s_dot[3] = yaw_dot - g2_dot
        s_dot[4] = pitch_dot - g1_dot
    return s, s_dot, e_perp, e_par, hang
