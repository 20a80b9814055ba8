"""The compiled per-step paths of the controller give the same numbers as the public functions
they stand for, to the bit: the fused formation + bar model, the robots' geometry with the
midpoint velocity, numpy's summation order, the Python and compiled angle wraps, the stacked
paper law, the low-pass step for floats and arrays, and the potential's cut-off short-cut."""

from __future__ import annotations

import math

import numpy as np

from barlift.controller import nullspace as ns
from barlift.controller import tasks as tk
from barlift.controller.formation import LowPass

GEOM = tk.Geometry()
RNG = np.random.default_rng(7)


def _bits(a) -> bytes:
    return np.asarray(a, dtype=np.float64).tobytes()


def _q():
    h = math.sqrt(15.0)
    return np.array([12.0, -2.0, 14.0 + h + 0.25, -1.5, 12.0, 2.0, 14.0 + h + 0.25, -1.6]) + RNG.normal(0, 0.5, 8)


def test_formation_bar_is_formation_and_bar_model():
    for k in range(50):
        q, al, ad = _q(), RNG.normal(0, 0.1), RNG.normal(0, 0.1)
        jac = "exact" if k % 2 else "printed"
        f0 = tk.formation(q)
        b0 = tk.bar_model(q, al, ad, GEOM, jac, f0)
        f1, b1 = tk.formation_bar(q, al, ad, GEOM, jac)
        for name in ("d", "gamma1", "gamma2", "J_d", "J_gamma1", "J_gamma2"):
            assert _bits(getattr(f0, name)) == _bits(getattr(f1, name)), name
        for name in ("xi_l1", "xi_l2", "xi_l", "J_l1", "J_l2", "J_l", "A_l", "h"):
            assert _bits(getattr(b0, name)) == _bits(getattr(b1, name)), name


def test_robots_rate_is_the_midpoint_jacobian():
    for _ in range(50):
        qm, qm_dot = RNG.normal(0, 5, 4), RNG.normal(0, 1, 4)
        rb, rate = tk.robots_with_rate(qm, qm_dot)
        assert _bits(rate) == _bits(tk.J_M @ qm_dot)
        assert _bits(tk.robots_with_rate(qm, None)[1]) == _bits(np.zeros(2))
        assert abs(rb.dm - np.linalg.norm(qm[:2] - qm[2:])) < 1e-12


def test_sum_in_numpy_order():
    for n in [*range(0, 40), 127, 128, 129, 255, 256, 1000, 4099]:
        x = RNG.normal(0, 1, n) * 10.0 ** RNG.uniform(-6, 6, n)
        assert _bits(tk._np_sum(x)) == _bits(x.sum()), n


def test_compiled_wraps_match_python():
    x = np.concatenate([RNG.normal(0, s, 2000) for s in (1e-9, 1.0, 4.0, 1e3)] + [[0.0, math.pi, -math.pi]])
    for a in x:
        assert _bits(tk.nb_wrap_2pi(a)) == _bits(tk.wrap_2pi(a))
        assert _bits(tk.nb_wrap_pi(a)) == _bits(tk.wrap_pi(a))


def test_paper_law_on_stacked_tasks_is_navigation_law():
    for _ in range(20):
        tasks = [(RNG.normal(0, 1, (m, 8)), RNG.normal(0, 1, m)) for m in (1, 3, 3)] + [(tk.J4, RNG.normal(0, 1, 2))]
        a = ns.navigation_law(tasks)
        J = np.vstack([J for J, _ in tasks])
        b = np.concatenate([b for _, b in tasks])
        r = ns.paper_law(J, b, np.array([0, 1, 4, 7, 9]))
        assert _bits(a.v) == _bits(r.v) and _bits(a.contributions) == _bits(r.contributions)
        # v_c realises the highest task exactly and is the sum of the contributions
        assert np.allclose(tasks[0][0] @ r.v, tasks[0][1], atol=1e-9)
        assert np.allclose(r.contributions.sum(axis=0), r.v, atol=1e-12)


def test_lowpass_float_and_array_paths_agree():
    a, b = LowPass(0.3), LowPass(0.3)
    for _ in range(100):
        x = float(RNG.normal())
        ya = a.update(x, 0.02)
        yb = b.update(np.array([x, -x]), 0.02)
        assert _bits(ya) == _bits(yb[0]) and _bits(-ya) == _bits(yb[1])
    assert isinstance(ya, float)


def test_potential_far_from_every_obstacle_is_zero():
    """The cut-off short-cut (every V_i below ς by a margin): V, J_V, A_V and V_i are zero, as
    the full evaluation gives them, and ξ_c is the formation centre."""
    field = tk.FieldParams()
    q = _q()
    f, bar = tk.formation_bar(q, 0.0, 0.0, GEOM)
    far = tk.potential(q, bar, np.array([[100.0, 0.0, 0.0], [0.0, -80.0, 5.0]]), np.ones((2, 3)), field)
    assert far.V == 0.0 and far.A_V == 0.0 and not far.J_V.any() and far.V_i.shape == (2,) and not far.V_i.any()
    assert _bits(far.xi_c) == _bits((q[0:3] + q[4:7] + bar.xi_l) / 3.0)
    near = tk.potential(q, bar, np.array([far.xi_c + [0.5, 0.0, 0.0]]), None, field)
    assert near.V > field.varsigma and near.J_V.any()
