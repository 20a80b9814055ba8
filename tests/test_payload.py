"""Validation of the lumped-mass cables and bar (sims/payload.py) against the checks of
models/cable_bar.md: static hang, lateral pendulum period, energy, steady wind, platforms."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from scipy.optimize import brentq

from barlift.sims.payload import Payload, PayloadParams

RHO, G = 1.151, 9.7917
D, LB, LC = 4.0, 2.0, 4.0
H0 = math.sqrt(LC**2 - (D - LB) ** 2 / 4)  # hang depth of unstretched straight cables, NOTES §4
ATT = np.array([[12.0, -D / 2, 14.0 + H0], [12.0, D / 2, 14.0 + H0]])
Z = np.zeros((2, 3))

QUIET = dict(spring_damping=0.0, bar_damping_ratio=0.0, air_friction=0.0, cable_drag_coefficient=0.0,
             bar_drag_coefficient=0.0)


#: the two integrators the physics checks run with: the explicit scheme at its 100 µs step and
#: the linearly implicit one (the default) at the 1 ms exchange period (one inner step per exchange)
SCHEMES = {"explicit": {"integrator": "explicit", "inner_dt": 1e-4}, "implicit": {"integrator": "implicit", "inner_dt": 1e-3}}


def make(scheme: str = "explicit", **kw) -> Payload:
    return Payload(PayloadParams(**{**SCHEMES[scheme], **kw}), rho=RHO, g=G)


@pytest.fixture(scope="module", params=list(SCHEMES))
def scheme(request) -> str:
    return request.param


@pytest.fixture(scope="module")
def hang(scheme) -> Payload:
    """Table 1 payload in its static hang under the paper's initial attachment points."""
    p = make(scheme)
    p.reset(ATT, shape="static")
    return p


def _copy(p: Payload, **kw) -> Payload:
    q = Payload(msgspec.structs.replace(p.params, **kw), rho=RHO, g=G)
    q.reset(p.attach, shape="straight")
    q.pos[:] = p.pos
    q.vel[:] = p.vel
    return q


def run(p: Payload, T: float, dt: float = 1e-3, **kw):
    """Step p for T s with fixed attachment points; returns times and the list of outputs."""
    out = []
    for _ in range(int(round(T / dt))):
        out.append(p.step(dt, p.attach, Z, **kw))
    return dt * (np.arange(len(out)) + 1), out


def upward_crossings(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    i = np.where((x[:-1] < 0.0) & (x[1:] >= 0.0))[0]
    return t[i] + (-x[i]) / (x[i + 1] - x[i]) * (t[i + 1] - t[i])


# ----------------------------------------------------------------------------- static hang


def test_static_hang_balances_weight_and_stretches_by_spring_rate(hang):
    """Vertical top tensions add up to the suspended weight (bar + 78 cable masses) within
    0.5 %, split equally; each cable's stretch equals Σ T_j / k with T_j from statics."""
    p = _copy(hang)
    _, outs = run(p, 0.5)  # the relaxed state stays at rest under the normal dynamics
    F = np.mean([o.attach_force for o in outs[-100:]], axis=0)  # force of cable c on UAV c, N
    W = p.suspended_mass * G
    assert p.suspended_mass == pytest.approx(4.75 + 78 * 0.0033, rel=1e-12)
    assert -(F[0, 2] + F[1, 2]) == pytest.approx(W, rel=5e-3)
    assert abs(F[0, 2] - F[1, 2]) < 5e-3 * W
    assert abs(F[0, 1] + F[1, 1]) < 5e-3 * W and abs(F[:, 0]).max() < 5e-3 * W
    # stretch: H (horizontal tension) is constant along the cable and equals the bar tension
    # (bar end at rest: cable, bar link and weight balance); V_j = weight hanging below link j.
    prm = p.params
    H = -p.bar_compression()
    assert H > 0.0
    nc = p.nc
    m_end, m = prm.bar_mass / 2, prm.cable_mass
    V = np.array([(m_end + (nc - 1 - j) * m) * G for j in range(nc)])
    T = np.hypot(H, V)
    stretch = p.link_lengths().sum(axis=1) - prm.cable_length
    for c in range(2):
        assert stretch[c] == pytest.approx(T.sum() / prm.spring_rate, rel=1e-2)
        assert np.linalg.norm(F[c]) == pytest.approx(T[0], rel=5e-3)
    # H from the geometry of the (nearly straight) cables: H/V = horizontal offset / depth
    depth = ATT[0, 2] - p.pos[nc - 1, 2]
    assert H == pytest.approx(np.mean(V) * ((D - LB) / 2) / depth, rel=1e-2)


def test_tension_only_links_push_nothing():
    """A cable compressed below its rest length: tension-only links exert no force; otherwise
    the links push the UAV up."""
    for tonly in (True, False):
        p = make(tension_only=tonly)
        p.reset(ATT, shape="straight")
        p.attach = ATT - [0.0, 0.0, 0.05]  # lowered towards the first mass: link 0 shorter than ℓ0
        o = p.outputs()
        if tonly:
            assert np.all(o.attach_force == 0.0)
        else:
            assert np.all(o.attach_force[:, 2] > 1000.0)  # k·(ℓ0 − ℓ) ≈ 40 000 × 0.05 N, pushing up


# ----------------------------------------------------------------------------- pendulum


def test_alpha_sign_and_initial_swing(hang):
    p = make()
    p.reset(ATT, shape="static", alpha=0.05)
    o = p.outputs()
    assert o.alpha == pytest.approx(0.05, abs=1e-12)
    # γ2 = π/2 (UAV 1 → UAV 2 along +y), e⊥ = [sγ2, −cγ2, 0] = +x
    depth = ATT[0, 2] - hang.outputs().bar_center[2]
    assert o.bar_center[0] - 12.0 == pytest.approx(depth * math.sin(0.05), rel=1e-9)
    assert o.bar_yaw == pytest.approx(math.pi / 2) and abs(o.bar_pitch) < 1e-9


def pendulum_period(hang: Payload, a0: float) -> tuple[float, float]:
    """(period s, hang depth m) of the lateral swing derived in
    :func:`test_lateral_pendulum_period` for the static hang ``hang`` and amplitude ``a0``."""
    prm = PayloadParams()
    n, m, me = prm.cable_masses, prm.cable_mass, prm.bar_mass / 2
    s = np.arange(1, n + 1) / (n + 1)
    assert s.sum() == pytest.approx(19.5) and (s**2).sum() == pytest.approx(12.8375)
    # stretch from the static link tensions (bar tension H, weights below each link)
    H = -hang.bar_compression()
    V = np.array([(me + (n - j) * m) * G for j in range(n + 1)])
    delta = np.hypot(H, V).sum() / prm.spring_rate
    h = math.sqrt((prm.cable_length + delta) ** 2 - ((D - LB) / 2) ** 2)
    T = 2 * math.pi * math.sqrt(h / G) * math.sqrt((me + m * (s**2).sum()) / (me + m * s.sum())) * (1 + a0**2 / 16)
    return T, h


def test_lateral_pendulum_period(hang, scheme):
    """Period of the lateral swing α (small amplitude, Table 1 damping on) against the derived
    value, within 2 % (the spec's tolerance).

    Derivation. The attachment points A1, A2 are fixed; a lateral swing rotates the trapezoid
    A1 B1 B2 A2 (B = bar ends) rigidly about the line A1A2 — the cables stay taut and straight
    to first order (their transverse string modes, ≥ c/2ℓC = √(T/μ)/2ℓC ≈ 3.4 Hz, are far above
    the swing's 0.25 Hz, so they follow quasi-statically). Each bar end is at distance h from
    the axis; the bar lies along the axis, so its lumped end masses m_e = m_B/2 contribute
    m_e h² each. Cable mass j (j = 1 … n, n = 39, link rest length ℓC/(n+1)) lies at the
    fraction s_j = j/(n+1) of its cable, at distance s_j h. The system is a compound pendulum:

        I = 2 (m_e + m Σ s_j²) h²,   S = 2 (m_e + m Σ s_j) h,   T = 2π √(I / (g S))
          = 2π √(h/g) · √((m_e + m Σ s_j²) / (m_e + m Σ s_j)),

    with Σ s_j = n/2 = 19.5 and Σ s_j² = n(2n+1)/(6(n+1)) = 12.8375: the factor is
    √((2.375 + 0.04236)/(2.375 + 0.06435)) = 0.99548 — the cables' mass shortens the period
    by 0.45 % (the cable's centre of mass is at h/2 but its inertia at h²/3 per unit mass).
    The hang depth h includes the elastic stretch: each cable is δ = Σ T_j/k ≈ 2.47 cm longer
    (T_j the link tensions, ≈ 24.6–25.2 N, k = 40 000 N/m), so
    h = √((ℓC + δ)² − ((d − ℓB)/2)²) ≈ 3.898 m instead of 3.873 m (+0.33 % on T). The finite
    amplitude adds the factor 1 + α0²/16 (1.6e-4 at α0 = 0.05). Damping (ζ < 1e-3) changes
    T by < 1e-6. Result: T ≈ 3.947 s (the naive 2π√(h0/g) with the unstretched h0 = 3.873 m
    gives 3.952 s).
    """
    a0 = 0.05
    T_derived, h = pendulum_period(hang, a0)

    p = make(scheme)
    p.reset(ATT, shape="static", alpha=a0)
    t, outs = run(p, 12.5)
    alpha = np.array([o.alpha for o in outs])
    tc = upward_crossings(t, alpha)
    assert len(tc) >= 3
    T_meas = float(np.mean(np.diff(tc)))
    assert T_meas == pytest.approx(T_derived, rel=0.02)
    # and the derivation's geometry is the model's: h vs the relaxed hang depth
    assert ATT[0, 2] - hang.pos[hang.nc - 1, 2] == pytest.approx(h, rel=1e-3)
    # the swing is lateral: the bar stays along y, centred at y = 0
    assert max(abs(o.bar_yaw - math.pi / 2) for o in outs) < 1e-3
    assert max(abs(o.bar_center[1]) for o in outs) < 1e-4


# ----------------------------------------------------------------------------- energy


def _energy_run(p: Payload, e_eq: float, T: float):
    e = [p.energy() - e_eq]
    for _ in range(int(round(T / 0.01))):
        for _ in range(10):
            p.step(1e-3, p.attach, Z)
        e.append(p.energy() - e_eq)
    return np.array(e)


def test_energy_conserved_without_dissipation(scheme):
    """Link damping, drag and air friction off: the oscillation energy (total minus its value
    at the static equilibrium) drifts < 1 % of its initial value over 10 s."""
    p = make(scheme, **QUIET)
    p.reset(ATT, shape="static")
    e_eq = p.energy()
    p.reset(ATT, shape="static", alpha=0.1)
    e = _energy_run(p, e_eq, 10.0)
    # initial oscillation energy ≈ M g h (1 − cos α0) for the swing
    assert e[0] == pytest.approx(p.suspended_mass * G * 3.9 * (1 - math.cos(0.1)), rel=0.05)
    assert np.max(np.abs(e - e[0])) < 0.01 * e[0]


def test_energy_only_decreases_with_dissipation(scheme):
    """Table 1 damping, drag and air friction on: the oscillation energy never increases
    (beyond the integrator's own energy error, bounded by the conservative run's drift, which
    is < 1e-4 of E0 at the chosen step) and has clearly decreased after 10 s."""
    p = make(scheme)
    p.reset(ATT, shape="static")
    e_eq = p.energy()
    p.reset(ATT, shape="static", alpha=0.1)
    e = _energy_run(p, e_eq, 10.0)
    assert np.all(np.diff(e) <= 1e-4 * e[0])
    assert e[-1] < 0.95 * e[0]


# ----------------------------------------------------------------------------- wind


def test_steady_wind_deflection_matches_force_balance(scheme):
    """In a steady wind W along +x the hanging bar settles at the angle α* where the moments of
    drag, air friction and weight about the attachment line balance (tension has no moment
    about it). α* is computed independently: the static hang shape rotated rigidly by α, drag
    ½ρC_dD ℓ |w_n| w_n on each straight cable (uniform along it, acting at its middle) and on
    the bar, linear air friction b·w on every mass, weight at the lumped masses."""
    W = 10.0
    wind = np.array([W, 0.0, 0.0])
    prm = PayloadParams()
    p = make(scheme)
    p.reset(ATT, shape="static")
    base = p.pos.copy()
    u = np.array([0.0, 1.0, 0.0])  # the attachment line

    def moment(alpha: float, fx: list | None = None) -> float:
        c, s = math.cos(-alpha), math.sin(-alpha)
        r = base - ATT[0]
        rot = np.stack([r[:, 0] * c + r[:, 2] * s, r[:, 1], -r[:, 0] * s + r[:, 2] * c], axis=1)
        pts = ATT[0] + rot
        F = np.zeros_like(pts)
        F[:, 2] -= p.mass * G
        F += prm.air_friction * wind
        M = float(np.sum(np.cross(pts - ATT[0], F) @ u))
        Fx = p.n * prm.air_friction * W
        for cb in range(2):
            a, b = ATT[cb], pts[(cb + 1) * p.nc - 1]
            L = np.linalg.norm(b - a)
            e = (b - a) / L
            wn = wind - (wind @ e) * e
            f = 0.5 * RHO * prm.cable_drag_coefficient * prm.cable_diameter * L * np.linalg.norm(wn) * wn
            M += float(np.cross(0.5 * (a + b) - ATT[0], f) @ u)
            Fx += f[0]
        e = pts[-1] - pts[p.nc - 1]
        e /= np.linalg.norm(e)
        wn = wind - (wind @ e) * e
        fb = 0.5 * RHO * prm.bar_drag_coefficient * prm.bar_diameter * prm.bar_length * np.linalg.norm(wn) * wn
        M += float(np.cross(0.5 * (pts[-1] + pts[p.nc - 1]) - ATT[0], fb) @ u)
        if fx is not None:
            fx.append(Fx + fb[0])
        return M

    a_star = brentq(moment, 0.0, 0.5)
    assert 0.05 < a_star < 0.2

    p.reset(ATT, shape="static", wind=wind)  # relaxed to rest under the wind
    _, outs = run(p, 1.0, wind=wind)
    alpha = np.array([o.alpha for o in outs])
    assert np.ptp(alpha) < 1e-3 * a_star  # it is at rest: the equilibrium
    assert alpha.mean() == pytest.approx(a_star, rel=0.01)
    # force balance: the UAVs take the whole wind load and the weight
    F = outs[-1].attach_force.sum(axis=0)
    fx: list = []
    moment(a_star, fx)
    assert F[0] == pytest.approx(fx[0], rel=0.01)
    assert F[1] == pytest.approx(0.0, abs=1e-6)
    assert -F[2] == pytest.approx(p.suspended_mass * G, rel=5e-3)


# ----------------------------------------------------------------------------- contact

HR = 0.4  # platform height


def _platforms(vx=0.0, vy=0.0, t=0.0, y0=(-1.0, 1.0)):
    return np.array([[12.0 + vx * t, y0[j] + vy * t, HR, math.pi / 2, vx, vy, 0.0] for j in range(2)])


@pytest.fixture(scope="module")
def landed(scheme):
    """Bar hung 0.2 m above two platforms under its ends, then lowered at 0.2 m/s by 0.3 m and
    held for 3 s: it rests on the platforms with slack cables."""
    p = make(scheme)
    att = ATT.copy()
    att[:, 2] = HR + 0.2 + 3.898
    p.reset(att, shape="static")
    plat = _platforms()
    v = np.zeros((2, 3))
    v[:, 2] = -0.2
    for _ in range(1500):
        p.step(1e-3, p.attach, v, plat)
    outs = [p.step(1e-3, p.attach, Z, plat) for _ in range(3000)]
    return p, outs


def test_bar_rests_on_two_platforms_each_end_half_the_weight(landed):
    p, outs = landed
    last = outs[-500:]
    N = np.mean([[o.contact_force[0, 0], o.contact_force[1, 1]] for o in last], axis=0)
    Fz = np.mean([o.attach_force[:, 2].sum() for o in last])
    assert all(o.in_contact[0, 0] and o.in_contact[1, 1] for o in last)
    assert not any(o.in_contact[0, 1] or o.in_contact[1, 0] for o in last)
    assert np.all(np.array([o.ground_force for o in last]) == 0.0)
    W = p.suspended_mass * G
    # whole-payload balance: platforms + UAVs carry the weight
    assert N.sum() - Fz == pytest.approx(W, rel=5e-3)
    # each end carries half (of the bar and of the slack cable resting on it)
    assert N[0] / N.sum() == pytest.approx(0.5, abs=5e-3)
    cable_w = p.params.cable_masses * p.params.cable_mass * G
    for c in range(2):
        assert abs(N[c] - p.params.bar_mass * G / 2) < cable_w
        assert p.outputs().bar_ends[c, 2] == pytest.approx(HR, abs=1e-3)
    assert np.max(np.abs(last[-1].bar_end_velocities)) < 1e-3


def test_bar_carried_by_moving_platforms_without_sliding_off(landed):
    """Platforms (and the UAVs, keeping the cables slack) move at constant velocity v from
    rest: the bar ends slip only while friction accelerates them — Coulomb slip distance
    |v|²/(2 μ g) ≈ 1 cm — then move with the platforms, staying on them."""
    p0, _ = landed
    p = _copy(p0)
    p.attach = p0.attach.copy()
    v = np.array([0.4, 0.2, 0.0])
    va = np.tile(v, (2, 1))
    rel0 = p.outputs().bar_ends[:, :2] - _platforms()[:, :2]
    T = 5.0
    t = 0.0
    rel = []
    for _ in range(int(T / 1e-3)):
        plat = _platforms(v[0], v[1], t)
        o = p.step(1e-3, p.attach, va, plat)
        t += 1e-3
        rel.append(o.bar_ends[:, :2] - _platforms(v[0], v[1], t)[:, :2])
        assert o.in_contact[0, 0] and o.in_contact[1, 1]
    rel = np.array(rel)
    slip = np.max(np.linalg.norm(rel - rel0, axis=2))
    mu = p.params.contact_friction
    assert slip < 2.0 * (v @ v) / (2 * mu * G)
    assert np.all(np.abs(rel[..., 1]) < p.params.platform_length / 2)  # heading +y: length along y
    assert np.all(np.abs(rel[..., 0]) < p.params.platform_width / 2)
    assert np.allclose(o.bar_end_velocities[:, :2], v[:2], atol=1e-3)
    assert np.max(np.linalg.norm(rel[-1000:] - rel[-1], axis=2)) < 1e-3  # no creep


def test_inner_step_above_stability_limit_is_refused():
    with pytest.raises(ValueError, match="payload.inner_dt"):
        make(inner_dt=3e-4)
    p = make(inner_dt=1.5e-4)
    assert p.inner_steps(1e-3) == (7, pytest.approx(1e-3 / 7))  # h never exceeds inner_dt


def test_bar_set_down_on_the_ground(scheme):
    """Without platforms the bar ends land on the ground (stiff contact, z = 0) and carry the bar;
    the lowest cable masses rest on the soft Table 1 ground (10 N/m: a 3.3 g mass sinks
    m g / k ≈ 3 mm)."""
    p = make(scheme)
    att = ATT.copy()
    att[:, 2] = 0.1 + 3.898
    p.reset(att, shape="static")
    v = np.zeros((2, 3))
    v[:, 2] = -0.4
    for _ in range(1000):  # lowered by 0.4 m: bar on the ground, 0.3 m of slack
        p.step(1e-3, p.attach, v)
    outs = [p.step(1e-3, p.attach, Z) for _ in range(2000)]
    gf = np.mean([o.ground_force for o in outs[-500:]], axis=0)
    ends = outs[-1].bar_ends
    assert np.allclose(ends[:, 2], -gf / p.params.contact_stiffness, atol=1e-4)
    cable_w = p.params.cable_masses * p.params.cable_mass * G
    for c in range(2):
        assert abs(gf[c] - p.params.bar_mass * G / 2) < cable_w
    assert p.pos[:, 2].min() > -0.01  # nothing sinks through the ground


# ----------------------------------------------------------------------------- implicit scheme


def test_implicit_kernel_matches_dense_reference():
    """The compiled implicit step (tridiagonal link-impulse solve, tension-only set re-checked)
    equals the readable dense form (implicit_step_reference: the 240 × 240 system assembled and
    solved by numpy) to rounding, in flight with wind, while landing on moving, turning platforms
    (stiff contact and friction implicit) and with slack links."""
    from barlift.sims.payload import implicit_step_reference

    h = 1e-3
    att = ATT.copy()
    att[:, 2] = HR + 0.15 + 3.898
    plat = np.array([[12.0, -1.0, HR, math.pi / 2, 0.1, 0.05, 0.02], [12.0, 1.0, HR, math.pi / 2, 0.1, 0.05, 0.0]])
    wind = np.array([4.0, 1.0, 0.0])
    p = make("implicit")
    p.reset(att, shape="static", alpha=0.05)
    v = np.zeros((2, 3))
    v[:, 2] = -0.3
    v[0, 0] = 0.2
    seen = set()
    for k in range(1400):
        p.step(h, p.attach, v, plat, wind)
        if k % 100 != 99:
            continue
        x, u, f = implicit_step_reference(p, h, v, plat, wind)
        q = _copy(p)
        q.attach = p.attach.copy()
        o = q.step(h, p.attach, v, plat, wind)
        scale = np.abs(p.vel).max() + 1e-3
        assert np.allclose(q.pos, x, rtol=0.0, atol=1e-12)
        assert np.allclose(q.vel, u, rtol=0.0, atol=1e-12 * scale)
        assert np.allclose(o.attach_force, f, rtol=1e-10, atol=1e-10)
        seen.add(("contact", bool(o.in_contact.any())))
        seen.add(("slack", bool((p.link_lengths() < p.l0).any())))
    assert {("contact", True), ("contact", False), ("slack", True), ("slack", False)} <= seen


def _bounce_zeta(p: Payload, T: float = 4.0) -> tuple[float, float]:
    """(ζ, ω rad/s) of the bar's bounce on the cables' axial stiffness: the static hang released
    with every mass moving down at 0.05 m/s; ζ from the logarithmic decrement of the bar
    centre's height over its peaks, ω from their spacing."""
    p.reset(ATT, shape="static")
    z0 = p.outputs().bar_center[2]
    p.reset(ATT, shape="static", velocity=[0.0, 0.0, -0.05])
    t, outs = run(p, T)
    z = np.array([o.bar_center[2] - z0 for o in outs])
    i = np.where((z[1:-1] > z[:-2]) & (z[1:-1] >= z[2:]))[0] + 1
    assert len(i) >= 5
    delta = math.log(z[i[0]] / z[i[-1]]) / (len(i) - 1)
    return delta / math.sqrt(4 * math.pi**2 + delta**2), 2 * math.pi * (len(i) - 1) / (t[i[-1]] - t[i[0]])


def test_implicit_numerical_damping_is_backward_eulers():
    """Implicit Euler dissipates: on a mode of angular frequency ω it multiplies the amplitude
    by 1/√(1 + ω²h²) per step, an added damping ratio ζ_num = ln(1 + ω²h²)/(2ωh) ≈ ωh/2. The
    bar's bounce (≈20 rad/s, physical ζ ≈ 9e-4 from link damping, drag and air friction, as
    the explicit scheme measures it) must show exactly that: at h = 1 ms ζ ≈ 0.011, ten times
    the physical value — the price of the step, which the paper run's trajectories absorb (see
    bench/payload.py --study). The pendulum (≈1.6 rad/s, transverse: its restoring terms stay
    explicit) keeps its energy: test_energy_conserved_without_dissipation runs both schemes."""
    z_phys, w = _bounce_zeta(make("explicit"))
    z_imp, w_imp = _bounce_zeta(make("implicit"))
    assert 15.0 < w < 25.0 and w_imp == pytest.approx(w, rel=0.01)
    h = 1e-3
    z_num = math.log(1 + (w * h) ** 2) / (2 * w * h)
    assert 3e-4 < z_phys < 3e-3
    assert z_imp == pytest.approx(z_phys + z_num, rel=0.1)


def test_implicit_inner_step_limit():
    """The implicit scheme is bounded by its explicit remainder, the cables' transverse modes at
    the reference tension (2 × the suspended weight): h < √(m ℓ0 / T) ≈ 1.8 ms, so the 1 ms
    exchange period is allowed, 2 ms is refused (0.9 × the limit)."""
    from barlift.sims.payload import stability_limit

    h_max, what = stability_limit(PayloadParams(integrator="implicit"))
    T = 2 * (4.75 + 78 * 0.0033) * 9.81
    assert h_max == pytest.approx(math.sqrt(0.0033 * 0.1 / T), rel=1e-9) and "transverse" in what
    make("implicit", inner_dt=1e-3)
    with pytest.raises(ValueError, match="payload.inner_dt.*implicit"):
        make("implicit", inner_dt=1.7e-3)


def test_settle_once_per_process_gives_the_relaxed_state():
    """The static hang is relaxed once per process (``sims.payload._SETTLED``): a second model
    reset from the same state takes the stored result, which is the relaxation's own — the same
    positions and the same steps afterwards, bit for bit — while another inner step or another
    swing start relaxes again."""
    from barlift.sims import payload as pl

    att = np.array([[12.0, -2.0, 17.8], [12.0, 2.0, 17.8]])
    pl._SETTLED.clear()
    a = Payload(PayloadParams(), rho=RHO, g=G)
    a.reset(att, shape="static", alpha=0.05, velocity=[0.3, 0.0, 0.0])
    assert len(pl._SETTLED) == 1
    b = Payload(PayloadParams(), rho=RHO, g=G)
    b.reset(att, shape="static", alpha=0.05, velocity=[0.3, 0.0, 0.0])
    assert len(pl._SETTLED) == 1  # taken, not relaxed again
    for x, y in ((a.pos, b.pos), (a.vel, b.vel), (a.attach, b.attach), (a.attach_vel, b.attach_vel)):
        assert np.array_equal(x, y)
    attv = np.array([[0.3, 0.0, 0.0], [0.3, 0.0, 0.0]])
    for _ in range(20):
        oa, ob = a.step(0.005, a.attach, attv), b.step(0.005, b.attach, attv)
        assert np.array_equal(oa.attach_force, ob.attach_force) and np.array_equal(a.pos, b.pos)
    pl._SETTLED.clear()
    c = Payload(PayloadParams(), rho=RHO, g=G)
    c.reset(att, shape="static")
    c2 = Payload(PayloadParams(inner_dt=5e-5), rho=RHO, g=G)
    c2.reset(att, shape="static")
    assert len(pl._SETTLED) == 2  # another inner step: another relaxation
