"""Static hang of the bar under its suspension and the suspension (anti-sway) offset.

:func:`barlift.controller.tasks.static_hang` is the equilibrium of the bar on two inextensible
cables in the vertical plane of the attachment points; :func:`sway_offset` measures how far
the measured bar is from it (lateral, longitudinal, vertical, yaw, pitch) and how fast that
offset changes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from barlift.controller import tasks as tk
from barlift.controller.harness import HangingBar, HangingBarParams

LC, LB = 4.0, 2.0
GEOM = tk.Geometry(bar_length=LB, cable_length=LC, attach_offset=0.25)


def _ends(D, H, u_w_th=None):
    """Bar ends (2, 2) in the plane (u, w) of :func:`static_hang` (attachment 1 at the origin)."""
    u, w, th = u_w_th if u_w_th is not None else tk.static_hang(D, H, LC, LB)
    b = 0.5 * LB * np.array([math.cos(th), math.sin(th)])
    return np.array([[u, w] - b, [u, w] + b])


def test_level_suspension_hangs_the_trapezoid():
    for D in (2.5, 4.0, 5.0):
        u, w, th = tk.static_hang(D, 0.0, LC, LB)
        assert u == pytest.approx(0.5 * D, abs=1e-6)
        assert w == pytest.approx(-math.sqrt(LC**2 - 0.25 * (D - LB) ** 2), abs=1e-9)
        assert th == pytest.approx(0.0, abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(st.floats(3.0, 5.0), st.floats(-1.5, 1.5))
def test_static_hang_closes_and_is_a_three_force_equilibrium(D, H):
    """The linkage closes (cables ℓC, bar ℓB), and the bar is in moment balance: its weight (at
    the centre, equal end masses) and the two cable tensions are concurrent — the cable lines
    meet on the vertical through the bar centre."""
    e = _ends(D, H)
    A = np.array([[0.0, 0.0], [D, H]])
    assert np.linalg.norm(e[1] - e[0]) == pytest.approx(LB, abs=1e-9)
    for k in range(2):
        assert np.linalg.norm(A[k] - e[k]) == pytest.approx(LC, abs=1e-9)
    d1, d2 = A[0] - e[0], A[1] - e[1]
    s = np.linalg.solve(np.column_stack([d1, -d2]), e[1] - e[0])
    meet = e[0] + s[0] * d1
    assert meet[0] == pytest.approx(0.5 * (e[0, 0] + e[1, 0]), abs=1e-5)


@settings(max_examples=25, deadline=None)
@given(st.floats(3.0, 5.0), st.floats(-1.5, 1.5))
def test_static_hang_agrees_with_the_harness_bar(D, H):
    """Same physics, independent solver: the harness's quasi-static bar (Newton on the bar angle,
    warm-started — as in a harness run the suspension is brought there gradually: from a cold
    start its Newton step can leave the hanging branch for large |H|)."""
    hb = HangingBar(HangingBarParams(bar_length=LB, cable_length=LC))
    p1 = np.array([1.0, 2.0, 10.0])
    for f in np.linspace(0.0, 1.0, 21):
        ends, _ = hb.equilibrium(p1, p1 + [D, 0.0, f * H])
    u, w, th = tk.static_hang(D, H, LC, LB)
    c = ends.mean(axis=0) - p1
    assert c[0] == pytest.approx(u, abs=1e-6) and c[2] == pytest.approx(w, abs=1e-6)
    assert tk.bar_yaw_pitch(ends[0], ends[1])[1] == pytest.approx(th, abs=1e-6)


def test_static_hang_matches_the_lumped_mass_payload():
    """The 40-mass elastic cables of sims/payload hang the bar where the model says, up to their
    stretch (static ≈ 2.5 cm at 25 N with 1000 N/m in series) and their own mass: pitch within
    1 %, centre along the UAV line within 1 cm, height 0–4 cm lower. A raised UAV pitches the
    bar about twice as much as the UAV segment (the trapezoid deforms)."""
    from barlift.sims.payload import Payload, PayloadParams

    pay = Payload(PayloadParams(), rho=1.151, g=9.7917)
    for D, H in ((4.0, 1.0), (3.5, -0.8)):
        att = np.array([[0.0, 0.0, 20.0], [D, 0.0, 20.0 + H]])
        pay.reset(att, shape="static", settle_time=20.0)
        o = pay.outputs()
        c = o.bar_center - att[0]
        u, w, th = tk.static_hang(D, H, LC, LB)
        assert o.bar_pitch == pytest.approx(th, rel=0.01)
        assert abs(c[0] - u) < 0.01 and -0.04 < c[2] - w < 0.0
        assert th / math.asin(H / math.hypot(D, H)) > 1.5


def _state(rng):
    """Random UAV configuration q (8,) and the static-hang bar ends (2, 3) under it."""
    x1 = rng.uniform(-10, 10, 3)
    g2 = rng.uniform(-math.pi, math.pi)
    D, H = rng.uniform(3.0, 5.0), rng.uniform(-1.0, 1.0)
    x2 = x1 + np.array([D * math.cos(g2), D * math.sin(g2), H])
    q = np.array([*x1, rng.uniform(-3, 3), *x2, rng.uniform(-3, 3)])
    e2 = _ends(D, H)
    a1 = x1 - [0.0, 0.0, GEOM.attach_offset]
    epar = np.array([math.cos(g2), math.sin(g2), 0.0])
    ends = np.array([a1 + p[0] * epar + [0.0, 0.0, p[1]] for p in e2])
    return q, ends, epar, np.array([math.sin(g2), -math.cos(g2), 0.0])


def _rot(v, axis, ang):
    axis = axis / np.linalg.norm(axis)
    return v * math.cos(ang) + np.cross(axis, v) * math.sin(ang) + axis * (axis @ v) * (1 - math.cos(ang))


def test_sway_offset_components():
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, ends, epar, eperp = _state(rng)
        so = tk.sway_offset(q, ends, GEOM)
        assert np.allclose(so.s, 0.0, atol=1e-6)  # at the static hang
        assert np.allclose(so.e_par, epar) and np.allclose(so.e_perp, eperp)
        # a displacement of the whole bar shows in the position components
        v = rng.normal(size=3) * 0.1
        s = tk.sway_offset(q, ends + v, GEOM).s
        assert np.allclose(s[:3], [v @ eperp, v @ epar, v[2]], atol=1e-6) and np.allclose(s[3:], 0.0, atol=1e-6)
        # a turn of the bar about the vertical through its centre: the yaw component
        c = ends.mean(axis=0)
        dy = rng.uniform(-0.5, 0.5)
        s = tk.sway_offset(q, np.array([c + _rot(e - c, np.array([0, 0, 1.0]), dy) for e in ends]), GEOM).s
        assert s[3] == pytest.approx(dy, abs=1e-6) and np.allclose(s[:3], 0.0, atol=1e-6) and abs(s[4]) < 1e-6
        # a pitch of the bar about its centre (in the vertical plane of the UAVs)
        dp = rng.uniform(-0.3, 0.3)
        s = tk.sway_offset(q, np.array([c + _rot(e - c, eperp, dp) for e in ends]), GEOM).s  # e⊥ × e∥ = ẑ
        assert np.allclose(s[[0, 1, 2, 3]], 0.0, atol=1e-6)
        assert s[4] == pytest.approx(dp, abs=1e-6)
    # lateral swing of a level hang by α about the attachment line: h sin α along e⊥
    q = np.array([0.0, -2.0, 18.0, 0.0, 0.0, 2.0, 18.0, 0.0])
    a1 = q[0:3] - [0, 0, 0.25]
    u, w, _ = tk.static_hang(4.0, 0.0, LC, LB)
    ends = np.array([a1 + [0.0, u - 1.0, w], a1 + [0.0, u + 1.0, w]])
    alpha = 0.1
    axis = np.array([0.0, 1.0, 0.0])
    sw = np.array([a1 + _rot(e - a1, axis, -alpha) for e in ends])
    s = tk.sway_offset(q, sw, GEOM).s
    h = -w
    assert s[0] == pytest.approx(h * math.sin(alpha), abs=1e-9)
    assert s[2] == pytest.approx(h * (1 - math.cos(alpha)), abs=1e-9)  # the bar rises
    # payload/state's α is taken about the UAVs' g.c. (0.25 m above the attachment line)
    a_m = tk.measured_alpha(q[0:3], q[4:7], sw[0], sw[1])
    assert math.tan(a_m) == pytest.approx(h * math.sin(alpha) / (h * math.cos(alpha) + 0.25), rel=1e-9)


def test_sway_offset_rate_is_its_time_derivative():
    """With a suspension that moves rigidly (translation and turn, d and γ1 constant) the rate is
    exactly ds/dt, the bar ends moving arbitrarily (central difference, 1e-6 relative)."""
    rng = np.random.default_rng(7)
    for _ in range(10):
        q0, ends0, _, _ = _state(rng)
        vel = rng.normal(size=3)
        om = rng.uniform(-0.5, 0.5)
        W = rng.normal(size=(2, 3)) * 0.3
        P = rng.normal(size=(2, 3))
        c0 = 0.5 * (q0[0:3] + q0[4:7])

        def at(t, q0=q0, ends0=ends0, c0=c0, vel=vel, om=om, W=W, P=P):
            q = q0.copy()
            for o in (0, 4):
                q[o : o + 3] = c0 + vel * t + _rot(q0[o : o + 3] - c0, np.array([0, 0, 1.0]), om * t)
            qd = np.zeros(8)
            for o in (0, 4):
                r = q[o : o + 3] - (c0 + vel * t)
                qd[o : o + 3] = vel + np.cross([0.0, 0.0, om], r)
            ends = ends0 + 0.1 * np.sin(W * t + P)
            ev = 0.1 * W * np.cos(W * t + P)
            return q, ends, qd, ev

        t, h = rng.uniform(0, 2), 1e-5
        q, e, qd, ev = at(t)
        so = tk.sway_offset(q, e, GEOM, bar_end_velocities=ev, q_dot=qd)
        sp = tk.sway_offset(*at(t + h)[:2], GEOM).s
        sm = tk.sway_offset(*at(t - h)[:2], GEOM).s
        fd = (sp - sm) / (2 * h)
        assert np.allclose(so.s_dot, fd, rtol=1e-6, atol=1e-6 * (1 + np.abs(fd).max()))
