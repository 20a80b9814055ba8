"""Task variables and Jacobians (paper Section 3, NOTES §2) against central finite differences."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from barlift.controller import tasks as tk

GEOM = tk.Geometry(bar_length=2.0, cable_length=4.0, attach_offset=0.25, lam=0.5)
H = 1e-6  # central-difference step: truncation ~H² f''' and rounding ~eps f / H, both < 1e-9
TOL = 1e-6


def rel_err(J, J_fd) -> float:
    J, J_fd = np.atleast_2d(J), np.atleast_2d(J_fd)
    return float(np.abs(J - J_fd).max() / max(np.abs(J_fd).max(), 1.0))


def fd(fun, x, h=H, wrap=False):
    """Central difference of fun (scalar or array valued) w.r.t. every entry of x -> (m, n)."""
    x = np.asarray(x, float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        diff = np.atleast_1d(np.asarray(fun(x + e), float) - np.asarray(fun(x - e), float))
        if wrap:
            diff = np.array([tk.wrap_2pi(v) for v in diff])
        cols.append(diff / (2 * h))
    return np.array(cols).T


@st.composite
def configs(draw):
    """Valid configurations: |d − ℓB| < 2ℓC (h real), UAVs not stacked (|γ1| < 1.2 rad)."""
    p1 = np.array([draw(st.floats(-20, 20)), draw(st.floats(-20, 20)), draw(st.floats(2, 30))])
    d = draw(st.floats(2.3, 9.0))
    g1 = draw(st.floats(-1.2, 1.2))
    g2 = draw(st.floats(-math.pi, math.pi))
    p2 = p1 + d * np.array([math.cos(g1) * math.cos(g2), math.cos(g1) * math.sin(g2), math.sin(g1)])
    q = np.array([*p1, draw(st.floats(-3, 3)), *p2, draw(st.floats(-3, 3))])
    alpha = draw(st.floats(-1.2, 1.2))
    alpha_dot = draw(st.floats(-2, 2))
    qdot = np.array([draw(st.floats(-2, 2)) for _ in range(8)])
    return q, alpha, alpha_dot, qdot


@settings(max_examples=60, deadline=None)
@given(configs())
def test_formation_jacobians(c):
    q, *_ = c
    f = tk.formation(q)
    assert abs(f.d - np.linalg.norm(q[0:3] - q[4:7])) < 1e-12
    assert rel_err(f.J_d, fd(lambda x: tk.formation(x).d, q)) < TOL
    # the repaired J_γ1 (NOTES §2.1)
    assert rel_err(f.J_gamma1, fd(lambda x: tk.formation(x).gamma1, q)) < TOL
    assert rel_err(f.J_gamma2, fd(lambda x: tk.formation(x).gamma2, q, wrap=True)) < TOL
    # yaw Jacobians: unit rows at positions 4 and 8 (NOTES §2.2)
    assert rel_err(tk.J_PSI1, fd(lambda x: x[3], q)) < TOL
    assert rel_err(tk.J_PSI2, fd(lambda x: x[7], q)) < TOL


@settings(max_examples=60, deadline=None)
@given(configs())
def test_bar_jacobians_exact(c):
    q, alpha, alpha_dot, _ = c
    b = tk.bar_model(q, alpha, alpha_dot, GEOM)
    for name in ("xi_l1", "xi_l2", "xi_l"):
        J_fd = fd(lambda x, n=name: getattr(tk.bar_model(x, alpha, 0.0, GEOM), n), q)
        J = {"xi_l1": b.J_l1, "xi_l2": b.J_l2, "xi_l": b.J_l}[name]
        assert rel_err(J, J_fd) < TOL, name
    # A_ℓ = ∂ξ_ℓi/∂α · α̇ (the same for both joint points)
    dxa = fd(lambda a: tk.bar_model(q, a[0], 0.0, GEOM).xi_l1, np.array([alpha]))[:, 0]
    assert rel_err(b.A_l, dxa * alpha_dot) < TOL
    # geometry of (4)–(5): joint points ℓB apart; cables of length ℓC when the UAVs are level
    assert abs(np.linalg.norm(b.xi_l1 - b.xi_l2) - GEOM.bar_length) < 1e-9


@settings(max_examples=30, deadline=None)
@given(configs(), st.floats(0.1, 0.9))
def test_bar_jacobian_general_lambda(c, lam):
    q, alpha, alpha_dot, _ = c
    g = tk.Geometry(2.0, 4.0, 0.25, lam)
    b = tk.bar_model(q, alpha, alpha_dot, g)
    assert rel_err(b.J_l, fd(lambda x: tk.bar_model(x, alpha, 0.0, g).xi_l, q)) < TOL


def test_level_cables_have_length_lC():
    q = np.array([1.0, 2.0, 9.0, 0.3, 4.0, 5.5, 9.0, -0.2])  # γ1 = 0
    for a in (0.0, 0.4, -0.7):
        b = tk.bar_model(q, a, 0.0, GEOM)
        p1, p2 = q[0:3] - [0, 0, 0.25], q[4:7] - [0, 0, 0.25]
        assert abs(np.linalg.norm(b.xi_l1 - p1) - 4.0) < 1e-12
        assert abs(np.linalg.norm(b.xi_l2 - p2) - 4.0) < 1e-12
        yaw, pitch = tk.bar_yaw_pitch(b.xi_l1, b.xi_l2)
        f = tk.formation(q)
        assert abs(tk.wrap_2pi(yaw - f.gamma2)) < 1e-12 and abs(pitch) < 1e-12
        # α recovered from the points (NOTES §3) when measured from the attachment points
        assert abs(tk.measured_alpha(p1, p2, b.xi_l1, b.xi_l2) - a) < 1e-12


@settings(max_examples=40, deadline=None)
@given(configs())
def test_printed_jacobian_differs_as_notes_say(c):
    """NOTES §2.3: printed J_ℓi has the ℓB/2d block's sign flipped, lacks −(ℓB/2d²)(ξ1−ξ2)J_d and
    has d/4h instead of (d−ℓB)/4h; with λ = ½ only the last difference survives in J_ℓ."""
    q, alpha, _, _ = c
    ex = tk.bar_model(q, alpha, 0.0, GEOM, "exact")
    pr = tk.bar_model(q, alpha, 0.0, GEOM, "printed")
    f = tk.formation(q)
    d, lB, h = f.d, GEOM.bar_length, ex.h
    n = np.array([math.sin(alpha) * math.sin(f.gamma2), -math.sin(alpha) * math.cos(f.gamma2), -math.cos(alpha)])
    diff = (q[0:3] - q[4:7])
    expected_1 = -(lB / d) * tk.DIFF_POS + (lB / (2 * d * d)) * np.outer(diff, f.J_d) + (lB / (4 * h)) * np.outer(-n, f.J_d)
    assert np.abs(pr.J_l1 - ex.J_l1 - expected_1).max() < 1e-10
    expected = (lB / (4 * h)) * np.outer(-n, f.J_d)
    assert np.abs(pr.J_l - ex.J_l - expected).max() < 1e-10
    # the surviving difference is not small: the printed J_ℓ fails the finite-difference check
    J_fd = fd(lambda x: tk.bar_model(x, alpha, 0.0, GEOM).xi_l, q)
    assert rel_err(ex.J_l, J_fd) < TOL
    if np.abs(expected).max() > 1e-3:
        assert rel_err(pr.J_l, J_fd) > 1e-4


@st.composite
def with_obstacles(draw):
    q, alpha, alpha_dot, qdot = draw(configs())
    b = tk.bar_model(q, alpha, 0.0, GEOM)
    xi_c = (q[0:3] + q[4:7] + b.xi_l) / 3
    n = draw(st.integers(1, 3))
    # close enough that every V_i is well above ς = 0.001 (no cut-off inside the FD stencil)
    P = np.array([xi_c + [draw(st.floats(-1.2, 1.2)) for _ in range(3)] for _ in range(n)])
    Vo = np.array([[draw(st.floats(-1.5, 1.5)) for _ in range(3)] for _ in range(n)])
    nexp = draw(st.sampled_from([2, 4]))
    return q, alpha, alpha_dot, qdot, P, Vo, nexp


@settings(max_examples=60, deadline=None)
@given(with_obstacles())
def test_potential_jacobian_and_drift(c):
    q, alpha, alpha_dot, qdot, P, Vo, nexp = c
    field = tk.FieldParams(n=nexp, a=(2.5, 2.5, 4.0), varsigma=0.001)

    def V_of(x, a=alpha, PP=P):
        return tk.potential(x, tk.bar_model(x, a, 0.0, GEOM), PP, None, field).V

    b = tk.bar_model(q, alpha, alpha_dot, GEOM)
    pot = tk.potential(q, b, P, Vo, field)
    assert np.all(pot.V_i >= 0.001)
    assert rel_err(pot.J_V, fd(V_of, q)) < TOL
    # V̇ = J_V q̇ + A_V along q(t) = q + t q̇, α(t) = α + t α̇, ξ_o(t) = ξ_o + t ξ̇_o (eq. (9))
    def V_t(tt):
        return V_of(q + tt * qdot, alpha + tt * alpha_dot, P + tt * Vo)

    dV = (V_t(H) - V_t(-H)) / (2 * H)
    assert abs(pot.J_V @ qdot + pot.A_V - dV) < TOL * max(1.0, abs(dV))


def test_potential_cutoff():
    q = np.array([0.0, 0.0, 10.0, 0.0, 4.0, 0.0, 10.0, 0.0])
    b = tk.bar_model(q, 0.0, 0.0, GEOM)
    field = tk.FieldParams()
    far = tk.potential(q, b, np.array([[100.0, 0.0, 0.0]]), np.zeros((1, 3)), field)
    assert far.V == 0.0 and not far.J_V.any() and far.A_V == 0.0
    none = tk.potential(q, b, None, None, field)
    assert none.V == 0.0 and not none.J_V.any()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-20, 20), min_size=4, max_size=4))
def test_robot_jacobians(qm):
    qm = np.array(qm)
    if np.hypot(qm[0] - qm[2], qm[1] - qm[3]) < 0.2:
        qm[2] += 1.0
    r = tk.robots(qm)
    assert rel_err(r.J_m, fd(lambda x: tk.robots(x).xi_m, qm)) < TOL
    assert rel_err(r.J_dm, fd(lambda x: tk.robots(x).dm, qm)) < TOL
    assert rel_err(r.J_gamma_m, fd(lambda x: tk.robots(x).gamma_m, qm, wrap=True)) < TOL


def test_wraps():
    assert abs(tk.wrap_pi(math.pi - 0.1) + 0.1) < 1e-12  # line angles: modulo π
    assert abs(tk.wrap_2pi(2 * math.pi - 0.1) + 0.1) < 1e-12
    assert abs(tk.wrap_pi(0.3) - 0.3) < 1e-15
