"""Kinematic closed-loop harness on the paper scenario (issue 6 acceptance, Section 4.3 bounds)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from barlift.controller import tasks as tk
from barlift.controller.formation import ControllerParams, LandingParams
from barlift.controller.harness import HangingBar, HangingBarParams, run_harness, summary

#: the harness studies the paper's law (19) with the d band as a constraint — the pre-issue-14
#: typed defaults — and each extra term on its own: the family's extra terms (d margin, A_ℓ gain
#: 0, anti-sway, d-rate feed-forward, README "Terms beyond the paper's law") are off unless a
#: test sets them
_LAW = dict(d_margin=0.0, a_l_gain=1.0, sway_damping=[0.0] * 5, sway_washout=0.0, d_observer_tau=0.0,
            d_centering=0.0)


def _cp(**kw) -> ControllerParams:
    return ControllerParams(**{**_LAW, **kw})


DT = 0.02
P = _cp()
L = LandingParams()


@pytest.fixture(scope="module")
def paper():
    return run_harness(P, duration=175.0, dt=DT)


def _windows(t, mask, gap=1.0):
    idx = np.flatnonzero(mask)
    if not idx.size:
        return []
    out, start, prev = [], idx[0], idx[0]
    for i in idx[1:]:
        if t[i] - t[prev] > gap:
            out.append((t[start], t[prev]))
            start = i
        prev = i
    out.append((t[start], t[prev]))
    return out


def test_paper_obstacle_encounters_V_small(paper):
    t, V = paper["t"], paper["V"]
    wins = _windows(t, V > 0)
    # both encounters happen: the dynamic obstacle early (paper ≈ 7–12 s), the static one
    # around the eight's crossing at 45 s (paper ≈ 41–49 s)
    assert any(a < 12 and b > 6 for a, b in wins), wins
    assert any(a < 47 and b > 42 for a, b in wins), wins
    # with perfect tracking V̇ = −k_V V once V ≥ ς: V never rises much above ς (and < 0.1)
    assert V.max() < 0.1
    assert V.max() < 2 * P.varsigma


def test_paper_distance_band(paper):
    # d stays in [d_min, d_max] up to the second-order drift of constant-velocity steps: a
    # segment turning at ω grows by d(ωΔt)²/2 per step, balanced by the band law's slope
    # k_d1 k_d2 → overshoot ≤ d_max ω² Δt / (2 k_d1 k_d2) with ω ≤ k_γ2,1 + max|θ̇*| ≈ 0.56 rad/s
    w = P.k_gamma2[0] + 0.5 / 9.0
    tol = P.d_max * w * w * DT / (2 * P.k_d[0] * P.k_d[1])
    d = paper["d"]
    assert d.min() >= P.d_min - tol and d.max() <= P.d_max + tol, (d.min(), d.max(), tol)
    nav = paper["stage"] == "navigation"
    assert d[nav].max() <= P.d_max + 0.005


def test_paper_switch_and_landing(paper):
    s = summary(paper)
    assert s["switch_time"] is not None and abs(s["switch_time"] - 134.1) < 2.0
    stages = [x for i, x in enumerate(paper["stage"]) if i == 0 or x != paper["stage"][i - 1]]
    assert stages == ["navigation", "landing", "touchdown", "settled"]
    assert paper["touchdown_time"] < paper["settled_time"] < 175.0
    kinds = [e[1] for e in paper["events"]]
    assert kinds == ["stage_switch", "touchdown", "settled"]
    # by 175 s the bar rests on the platforms: centre at the landing height h_r ...
    t = paper["t"]
    end = t >= 174.0
    bc, mid = paper["bar_center"][end], paper["robot_mid"][end]
    assert np.abs(bc[:, 2] - L.h_r).max() < 0.05
    # ... and over the robots' midpoint within the touchdown tolerance (once both ends are down
    # the bar moves with the robots: the x-y offset at contact is kept)
    assert np.hypot(*(bc[:, :2] - mid).T).max() < L.touchdown_xy
    # each end carries (about) half the bar's weight once settled
    cf = paper["contact_force"][end]
    W = 4.75 * 9.7917
    assert np.all(cf >= L.settle_fraction * W)


def test_paper_tight_touchdown_reaches_5cm():
    """Issue acceptance: by 175 s the bar centre is within 5 cm (x-y) of the robots' midpoint.
    With the paper's gains the x-y error decays at k_ℓx,1 k_ℓx,2 = 0.19 /s, so the offset at
    contact is set by the touchdown threshold: 10 cm (NOTES default) leaves ≈ 9 cm, 5 cm < 5 cm."""
    r = run_harness(P, landing=LandingParams(touchdown_xy=0.05), duration=175.0, dt=DT)
    assert r["settled_time"] is not None and r["settled_time"] < 175.0
    end = r["t"] >= 174.0
    bc, mid = r["bar_center"][end], r["robot_mid"][end]
    assert np.hypot(*(bc[:, :2] - mid).T).max() < 0.05
    assert np.abs(bc[:, 2] - L.h_r).max() < 0.05


def test_paper_weight_share_and_tracking(paper):
    t, F = paper["t"], paper["force_filtered"]
    share = F[:, 0] / F.sum(axis=1)
    m = (t >= 35) & (t <= 40)
    assert np.abs(share[m] - 0.6).max() < 0.02  # ρ = 3/5 before 45 s
    m = (t >= 80) & (t <= 130)
    assert np.abs(share[m] - 0.5).max() < 0.01  # ρ = 1/2 after
    m = (t >= 100) & (t <= 134)
    e = paper["errors"]
    assert np.hypot(e["x"][m], e["y"][m]).max() < 0.02
    assert np.abs(e["z"][m]).max() < 0.02
    assert np.abs(e["gamma2"][m]).max() < 0.01
    assert max(np.abs(e["psi1"][m]).max(), np.abs(e["psi2"][m]).max()) < 0.01


def _vtilde(t, q):
    """Bounded velocity error: pushes the UAVs apart (J_d ṽ ≈ −0.2 m/s) plus slow wobbles."""
    f = tk.formation(q)
    wob = np.array([math.sin(0.7 * t), math.cos(0.5 * t), 0.5 * math.sin(0.3 * t), 0.02 * math.sin(t),
                    -math.sin(0.6 * t), math.cos(0.4 * t), -0.5 * math.sin(0.2 * t), 0.02 * math.cos(t)])
    return -0.1 * f.J_d + 0.05 * wob


def test_error_bounds_with_velocity_error():
    """Section 4.3: with q̇ = v_c − ṽ, |tanh(k_d2 d̃)| ≤ ‖J_d ṽ‖∞ / k_d1 and V ≤ ‖J1 ṽ‖∞ / k_V
    (ultimate bounds; the states start inside them, so they hold throughout, up to O(Δt))."""
    r = run_harness(P, duration=60.0, dt=DT, velocity_error=_vtilde)
    d = r["d"]
    dt_ = np.where(d > P.d_max, P.d_max - d, np.where(d < P.d_min, P.d_min - d, 0.0))
    lhs = np.abs(np.tanh(P.k_d[1] * dt_))
    bound = np.maximum.accumulate(r["Jd_vt"]) / P.k_d[0]
    assert lhs.max() > 0.5 * bound.max()  # the error really pushes d out of the band
    assert np.all(lhs <= bound + 0.01)
    # V: V̇ = −k_V V − J1 ṽ once V ≥ ς, so V ≤ max(V at entry, sup ‖J1 ṽ‖ / k_V)
    t, V = r["t"], r["V"]
    wins = _windows(t, V > 0)
    assert len(wins) >= 2
    for a, b in wins:
        m = (t >= a) & (t <= b)
        entry = V[m][:3].max()
        assert V[m].max() <= max(entry, r["J1_vt"][m].max() / P.k_v) * 1.05 + 1e-5


def test_coupled_swing_without_swing_feedforward():
    """With the swing driven by the UAVs' own (perfectly tracked) motion, the A_ℓ feedforward
    closes a loop of gain a_l_gain through the pendulum: moving the suspension against the
    measured swing changes the measured swing rate itself (with a_l_gain = 1 it diverges — not
    run here). Without it (a_l_gain = 0) the swing stays small and the bar on its reference."""
    r = run_harness(_cp(a_l_gain=0.0), bar=HangingBarParams(swing="coupled"), duration=40.0, dt=DT)
    assert np.abs(r["alpha"]).max() < 0.3
    m = r["t"] >= 30
    assert np.hypot(r["errors"]["x"][m], r["errors"]["y"][m]).max() < 1.0


def test_hanging_bar_statics():
    hb = HangingBar(HangingBarParams())
    W = 4.75 * 9.7917
    p1, p2 = np.array([0.0, -2.0, 10.0]), np.array([0.0, 2.0, 10.0])
    ends, T = hb.equilibrium(p1, p2)
    assert abs(np.linalg.norm(ends[0] - ends[1]) - 2.0) < 1e-9
    for e, p in zip(ends, (p1, p2)):
        assert abs(np.linalg.norm(e - p) - 4.0) < 1e-9
    U = [(p - e) / 4.0 for e, p in zip(ends, (p1, p2))]
    assert abs(T[0] * U[0][2] + T[1] * U[1][2] - W) < 1e-9 and abs(T[0] - T[1]) < 1e-9
    # the higher UAV carries more of the weight (what the weight-distribution task uses)
    ends, T = hb.equilibrium(p1, p2 + [0, 0, 0.5])
    assert T[1] > T[0]
    assert abs(T[0] * (p1 - ends[0])[2] / 4 + T[1] * (p2 + [0, 0, 0.5] - ends[1])[2] / 4 - W) < 1e-6


def test_hanging_bar_swing_period():
    """Free lateral swing, no damping: period 2π√(L/g) with L the hang depth."""
    p = HangingBarParams(zeta=0.0)
    hb = HangingBar(p, alpha0=0.05)
    q = np.array([0.0, -2.0, 10.0, 0.0, 0.0, 2.0, 10.0, 0.0])
    a = []
    for _ in range(1500):
        a.append(hb.step(q, np.zeros(8), 0.005, np.zeros(3), None)["alpha"])
    a = np.array(a)
    zc = np.flatnonzero((a[:-1] < 0) & (a[1:] >= 0))
    T_meas = (zc[-1] - zc[0]) * 0.005 / (len(zc) - 1)
    Lh = math.sqrt(16 - 1)
    assert abs(T_meas - 2 * math.pi * math.sqrt(Lh / p.g)) < 0.02 * T_meas


# --- swing damping of the landing law (issue 7) ------------------------------------------------
def _landing_start(d=4.0, off=3.0, z=3.0):
    """Formation 3 m outside the robots' start (9, ±1) on the circle, bar 2.6 m above h_r, along
    the path with UAV 1 ahead: d_r < 10 m and no obstacles, so the first step switches to landing."""
    h = math.sqrt(16.0 - 0.25 * (d - 2.0) ** 2)
    q = np.array([9 + off, d / 2, z + h + 0.25, math.pi / 2, 9 + off, -d / 2, z + h + 0.25, math.pi / 2])
    return q, np.array([9.0, 1.0, 9.0, -1.0])


def test_landing_swing_damping_term():
    """The term added to the x-y rows is c·h·(sin α + τ_s cos α α̇)·[sγ2, −cγ2]: it points from the
    suspension toward the swinging bar (eqs. (4)–(5): the bar centre moves by h sin α e⊥); the
    washout removes a constant α and lets a change decay as exp(−t/τ_w)."""
    from barlift.controller.formation import FormationController, Measurement

    q, qm = _landing_start()
    geom = tk.Geometry()
    a, ad, c, ts = 0.05, 0.1, 1.0, 0.8
    outs = {}
    for name, lp in (("off", LandingParams()), ("on", LandingParams(swing_damping=c, swing_lead=ts))):
        ctl = FormationController(_cp(a_l_gain=0.0), lp, geometry=geom)
        outs[name] = ctl.update(Measurement(t=0.0, q=q, qm=qm, qm_dot=np.zeros(4), alpha=a, alpha_dot=ad), DT)
        assert ctl.stage == "landing"
    f = tk.formation(q)
    h = tk.bar_model(q, a, 0.0, geom).h
    e_perp = np.array([math.sin(f.gamma2), -math.cos(f.gamma2)])
    expect = c * h * (math.sin(a) + ts * math.cos(a) * ad) * e_perp
    db = outs["on"].diag["b_landing"] - outs["off"].diag["b_landing"]
    assert np.allclose(db[3:5], expect, atol=1e-12) and np.allclose(np.delete(db, [3, 4]), 0.0, atol=1e-12)
    bar = tk.bar_model(q, a, 0.0, geom)
    assert (bar.xi_l[:2] - 0.5 * (q[0:2] + q[4:6])) @ expect > 0  # toward the bar's offset
    # washout: constant α → no term; a step in α → c·h·Δsin α, decaying with τ_w
    tw = 4.0
    ctl = FormationController(_cp(a_l_gain=0.0), LandingParams(swing_damping=c, swing_washout=tw), geometry=geom)
    sw = []
    for k in range(int(round(8.0 / DT)) + 1):
        al = a if k * DT < 4.0 else 2 * a
        sw.append(ctl.update(Measurement(t=k * DT, q=q, qm=qm, qm_dot=np.zeros(4), alpha=al), DT).diag["swing_damping"])
    sw = np.array(sw) @ e_perp
    k4 = int(round(4.0 / DT))
    assert np.abs(sw[:k4]).max() < 1e-12
    step = c * h * (math.sin(2 * a) - math.sin(a))
    assert sw[k4] == pytest.approx(step, rel=0.01)
    assert sw[-1] == pytest.approx(step * math.exp(-4.0 / tw), rel=0.02)


@pytest.mark.parametrize("c", [0.0, 1.0])
def test_landing_swing_damping_closed_loop(c):
    """Coupled swing, kinematic UAVs, landing from 3 m beside the robots. With the suspension
    following its velocity command, the x-y loop on the measured bar (slope k = k_ℓ,1 k_ℓ,2) and the
    damping term c give (s² + 2ζω0 s + ω0²)(s + k) + (c − k)s² = 0: for ω0 ≫ k, c the swing decays at
    σ ≈ ζω0 + (c − k)/2 — the measured-bar loop alone removes k/2 of the bar's own damping, c = 1/s
    adds ≈ 0.4/s. The bar settles on the robots either way, within the touchdown tolerance. (The
    paper's height reference, ``funnel = false``: the landing guard would hold the undamped bar,
    c = 0, above the platforms until its swing is within ``touchdown_swing``; the paper's x-y
    rows on the measured bar, ``xy_blend_tau = 0``.)"""
    lp = LandingParams(swing_damping=c, swing_washout=4.0 if c else 0.0, funnel=False, xy_blend_tau=0.0)
    bp = HangingBarParams(swing="coupled")
    r = run_harness(_cp(a_l_gain=0.0), lp, bar=bp, duration=30.0, dt=DT, obstacles=None, wind=None,
                    initial=_landing_start())
    t, a = r["t"], r["alpha"]
    n = int(round(4.0 / DT))
    osc = a - np.convolve(a, np.ones(n) / n, mode="same")
    peaks = []
    for s in np.arange(2.0, 12.0, 2.0):  # one peak of |α| per half period (≈ 2 s)
        m = (t >= s) & (t < s + 2.0)
        i = int(np.argmax(np.abs(osc[m])))
        peaks.append((t[m][i], abs(osc[m][i])))
    tp, ap = np.array(peaks).T
    sigma = -np.polyfit(tp, np.log(ap), 1)[0]
    h = math.sqrt(bp.cable_length**2 - 0.25 * (4.0 - bp.bar_length) ** 2)
    w0 = math.sqrt(bp.g / h)
    k = P.k_lx[0] * P.k_lx[1]
    assert sigma == pytest.approx(bp.zeta * w0 + (c - k) / 2, rel=0.3)
    assert r["settled_time"] is not None
    assert np.hypot(*(r["bar_center"][-1, :2] - r["robot_mid"][-1])) < L.touchdown_xy


def test_landing_xy_rows_on_the_complementary_bar_estimate():
    """The same landing (coupled swing, c = 1/s) with the x-y rows on the complementary estimate
    x̂ = x_s − LP_τb(x_s − x_ℓ) (``landing.xy_blend_tau``): the rows see the suspension itself, at
    the slope k_b = xy_blend_gain = 0.5/s instead of the bar-limited 0.19/s, so from 3 m beside
    the robots the bar is within the touchdown tolerance after 10 s (the paper's rows: ≈ 0.5 m
    off then); the swing stays damped (it enters the rows only through the low-pass, attenuated
    1/√(1 + (ω0 τb)²) ≈ 0.16), and in steady state x̂ = x_ℓ: the bar ends over the robots."""
    res = {}
    for tau in (0.0, 4.0):
        lp = LandingParams(swing_damping=1.0, swing_washout=4.0, funnel=False, xy_blend_tau=tau)
        r = run_harness(_cp(a_l_gain=0.0), lp, bar=HangingBarParams(swing="coupled"), duration=30.0, dt=DT,
                        obstacles=None, wind=None, initial=_landing_start())
        bc, mid = r["bar_center"], r["robot_mid"]
        e = np.hypot(bc[:, 0] - mid[:, 0], bc[:, 1] - mid[:, 1])
        t, a = r["t"], r["alpha"]
        late = (t > 12.0) & (t < 24.0)
        res[tau] = (float(e[int(round(10.0 / DT))]), float(np.max(np.abs(a[late] - a[late].mean()))), r)
    e_paper, _, _ = res[0.0]
    e_blend, swing_blend, r = res[4.0]
    assert e_paper > 3.0 * L.touchdown_xy, e_paper
    assert e_blend < L.touchdown_xy, e_blend
    assert swing_blend < 0.01, swing_blend  # rad: the swing from the 3 m approach decayed
    assert r["settled_time"] is not None


#: a lissajous of the robustness family (robustness-quad v0042) whose reference slows to
#: 0.03 m/s at t ≈ 23.8 s, where its tangent turns at 3.2 rad/s
NEAR_STOP = dict(kind="lissajous", period=84.835, center=[-1.240, 0.335, 11.795], amplitude=[6.335, 7.462, 0.0],
                 frequency=[0.5, 1.5, 0.0], phase=[-2.576, -1.072, 0.0], drift=[0.0, 0.0, -6.084])


@pytest.mark.parametrize("w_max", [0.6, 0.0])
def test_bar_yaw_reference_rate_bound_at_a_near_stop(w_max):
    """Through the trajectory's near-stop the UAV line turns at most at the γ2 row's bound:
    the reference's rate (``gamma2_rate_max``) plus the row's own saturation k_γ2,1, plus the
    anti-sway yaw term (≤ 0.5/s × the bar's small torsion here: 0.1 rad/s allowed). With the
    bound off (the paper's γ2*) the line follows the tangent's 3.2 rad/s: each UAV crosses it
    at (d/2)·γ̇ ≈ 6 m/s, which vehicles lagging their commands cannot follow (the d-band
    failures of the robustness families)."""
    from barlift.sims.paths import BarTrajectory, BarTrajectoryParams

    tr = BarTrajectoryParams(**NEAR_STOP)
    ts = np.arange(0.0, 40.0, 0.01)
    rate = [abs(D[1, 0] * D[2, 1] - D[1, 1] * D[2, 0]) / max(float(D[1, :2] @ D[1, :2]), 1e-12)
            for D in (BarTrajectory(tr).evaluate(t) for t in ts)]
    assert max(rate) > 3.0  # the reference itself: the tangent's turn at the near-stop
    p = ControllerParams(trajectory=tr, gamma2_rate_max=w_max)
    r = run_harness(p, obstacles=None, wind=None, robots=False, duration=40.0)
    q = r["q"]
    line = np.unwrap(np.arctan2(q[:, 1] - q[:, 5], q[:, 0] - q[:, 4]))
    turn = np.abs(np.gradient(line, r["t"]))
    bound = w_max + p.k_gamma2[0] + 0.1
    print(f"gamma2_rate_max = {w_max}: UAV line turned at up to {turn.max():.2f} rad/s (bound {bound:.2f}); "
          f"d in [{r['d'].min():.2f}, {r['d'].max():.2f}] m")
    if w_max > 0.0:
        assert turn.max() <= bound
    else:
        assert turn.max() > 2.0
