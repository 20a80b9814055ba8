"""Anti-sway of the bar rows (``controller.sway_*``): the term itself and the closed-loop
damping it restores with perfectly tracking (kinematic) UAVs.

Theory (ControllerParams ``sway_damping`` docstring): a suspension that follows its velocity
command, ẋ_u = −k x_b (k = k_1 k_2 the slope of a bar row), under an undamped bar that swings
on it, ẍ_b = ω²(x_u − x_b), has s³ + ω²s + kω² = 0: roots ≈ ±jω + k/2, the swing grows at k/2.
With the anti-sway term, ẋ_u = −k x_b + c(x_b − x_u): s³ + cs² + ω²s + kω² = 0, decay
≈ (c − k)/2 for ω ≫ c, k.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from barlift.controller import tasks as tk
from barlift.controller.formation import ControllerParams, FormationController, LandingParams, Measurement
from barlift.controller.harness import HangingBarParams, run_harness
from barlift.sims.paths import BarTrajectoryParams

#: the harness studies the paper's law (19) with the d band as a constraint — the pre-issue-14
#: typed defaults — and each extra term on its own: the family's extra terms (d margin, A_ℓ gain
#: 0, anti-sway, d-rate feed-forward, README "Terms beyond the paper's law") are off unless a
#: test sets them
_LAW = dict(d_margin=0.0, a_l_gain=1.0, sway_damping=[0.0] * 5, sway_washout=0.0, d_observer_tau=0.0,
            d_centering=0.0)


def _cp(**kw) -> ControllerParams:
    return ControllerParams(**{**_LAW, **kw})


DT = 0.02
GEOM = tk.Geometry()
HOVER = BarTrajectoryParams(kind="line", center=[12.0, 0.0, 14.0], drift=[0.0, 0.0, 0.0])
C = [1.0, 1.0, 1.0, 1.0, 1.0]


def _hang(q):
    """Bar ends (2, 3) of the static hang under q (8,)."""
    a1 = q[0:3] - [0.0, 0.0, GEOM.attach_offset]
    g2 = math.atan2(q[5] - q[1], q[4] - q[0])
    epar = np.array([math.cos(g2), math.sin(g2), 0.0])
    D, H = math.hypot(q[4] - q[0], q[5] - q[1]), q[6] - q[2]
    u, w, th = tk.static_hang(D, H, GEOM.cable_length, GEOM.bar_length)
    c = a1 + u * epar + [0.0, 0.0, w]
    b = 0.5 * GEOM.bar_length * (math.cos(th) * epar + [0.0, 0.0, math.sin(th)])
    return np.array([c - b, c + b])


def _q():
    z = 14.0 + math.sqrt(15.0) + 0.25
    return np.array([12.0, -2.0, z, -math.pi / 2, 12.0, 2.0, z + 0.3, -math.pi / 2])


def _nav_rows(ctl, meas):
    out = ctl.update(meas, DT)
    assert ctl.stage == "navigation"
    b = [bb for _, bb in out.diag["tasks"]]
    return np.array([b[2][0], b[2][1], b[1][2], b[2][2]]), out  # x, y, z, γ2 rows


def test_sway_term_in_the_navigation_rows():
    """The term added to the rows is c ⊙ s (x-y along e⊥/e∥, z, γ2) for a bar displaced from its
    static hang, zero at the static hang; the washout lets it decay as exp(−t/τ_w); the lead
    adds τ_s·ṡ to the horizontal components only."""
    q = _q()
    ends = _hang(q)
    v = np.array([0.05, -0.08, 0.03])
    moved = ends + v
    meas = lambda t, e, **kw: Measurement(t=t, q=q, bar_ends=e, bar_center=e.mean(axis=0), **kw)  # noqa: E731
    traj = dict(trajectory=HOVER)
    off, _ = _nav_rows(FormationController(_cp(**traj), geometry=GEOM), meas(0.0, moved))
    on, out = _nav_rows(FormationController(_cp(sway_damping=C, **traj), geometry=GEOM), meas(0.0, moved))
    so = tk.sway_offset(q, moved, GEOM)
    expect_xy = so.s[0] * so.e_perp + so.s[1] * so.e_par
    assert np.allclose(on - off, [expect_xy[0], expect_xy[1], so.s[2], so.s[3]], atol=1e-12)
    assert np.allclose(so.s[:3], [v @ so.e_perp, v @ so.e_par, v[2]], atol=1e-6)
    assert out.diag["sway"][:2] @ v[:2] > 0  # toward the displaced bar
    # at the static hang: nothing
    on0, _ = _nav_rows(FormationController(_cp(sway_damping=C, **traj), geometry=GEOM), meas(0.0, ends))
    off0, _ = _nav_rows(FormationController(_cp(**traj), geometry=GEOM), meas(0.0, ends))
    assert np.allclose(on0, off0, atol=1e-6)
    # washout: a constant offset gives no term; a step decays with τ_w
    tw = 4.0
    ctl = FormationController(_cp(sway_damping=C, sway_washout=tw, **traj), geometry=GEOM)
    sw = []
    for k in range(int(round(8.0 / DT)) + 1):
        t = k * DT
        sw.append(ctl.update(meas(t, moved if t >= 4.0 else ends + 0.5 * v), DT).diag["sway"][2])
    sw = np.array(sw)
    k4 = int(round(4.0 / DT))
    assert np.abs(sw[:k4]).max() < 1e-9
    assert sw[k4] == pytest.approx(0.5 * v[2], rel=0.02)
    assert sw[-1] == pytest.approx(0.5 * v[2] * math.exp(-4.0 / tw), rel=0.03)
    # lead on the horizontal components (lateral, longitudinal, yaw), not on z and pitch
    ts = 0.8
    ev = np.array([[0.1, 0.2, -0.3], [0.0, 0.1, 0.2]])
    qd = np.zeros(8)
    so = tk.sway_offset(q, moved, GEOM, bar_end_velocities=ev, q_dot=qd)
    ctl = FormationController(_cp(sway_damping=C, sway_lead=ts, **traj), geometry=GEOM)
    sway = ctl.update(meas(0.0, moved, bar_end_velocities=ev, q_dot=qd), DT).diag["sway"]
    x = so.s + ts * so.s_dot * np.array([1, 1, 0, 1, 0])
    assert np.allclose(sway, [*(x[0] * so.e_perp + x[1] * so.e_par)[:2], x[2], x[3], x[4]], atol=1e-12)


def test_sway_term_in_the_landing_rows_and_off_after_contact():
    """In landing the pitch component joins the γ1 row (which feeds back the measured bar
    pitch); once a bar end touches its platform the bar no longer hangs and the term is off."""
    z = 3.0 + math.sqrt(15.0) + 0.25
    q = np.array([12.0, 2.0, z, math.pi / 2, 12.0, -2.0, z, math.pi / 2])
    qm = np.array([9.0, 1.0, 9.0, -1.0])
    ends = _hang(q)
    th = 0.05  # pitch the bar about its centre
    c = ends.mean(axis=0)
    b = 0.5 * (ends[1] - ends[0])
    moved = np.array([c - b * math.cos(th) - [0, 0, 1.0 * math.sin(th)], c + b * math.cos(th) + [0, 0, 1.0 * math.sin(th)]])
    yaw, pitch = tk.bar_yaw_pitch(moved[0], moved[1])

    def run(params, contact=(False, False)):
        ctl = FormationController(params, LandingParams(), geometry=GEOM)
        m = Measurement(t=0.0, q=q, qm=qm, qm_dot=np.zeros(4), bar_ends=moved, bar_center=moved.mean(axis=0),
                        bar_yaw=yaw, bar_pitch=pitch, contact=contact, contact_force=(0.0, 0.0))
        out = ctl.update(m, DT)
        assert ctl.stage == "landing"
        return out

    off = run(_cp()).diag["b_landing"]
    out = run(_cp(sway_damping=C))
    s = tk.sway_offset(q, moved, GEOM).s
    assert s[4] == pytest.approx(th, abs=1e-9)
    db = out.diag["b_landing"] - off
    assert db[1] == pytest.approx(s[4], abs=1e-12)  # γ1 row
    assert np.allclose(np.delete(db, [1, 2, 3, 4, 5]), 0.0, atol=1e-12)
    assert np.allclose(run(_cp(sway_damping=C), (True, False)).diag["b_landing"], off, atol=1e-12)


def _hover_swing(sway):
    """Kinematic UAVs holding a hover (line trajectory at rest, no obstacles, wind or robots),
    the harness bar's lateral swing coupled to the suspension and undamped (ζ = 0), excited by a
    0.2 s lateral velocity pulse. Returns the decay rate σ (1/s) of the swing's peaks (< 0: grows)."""
    bp = HangingBarParams(swing="coupled", zeta=0.0)

    def pulse(t, q):
        return np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0]) if t < 0.2 else np.zeros(8)  # across the UAV line (along x)

    r = run_harness(_cp(trajectory=HOVER, a_l_gain=0.0, sway_damping=sway), bar=bp, duration=22.0, dt=DT,
                    obstacles=None, wind=None, robots=False, velocity_error=pulse)
    t, a = r["t"], r["alpha"]
    peaks = []
    for s in np.arange(2.0, 20.0, 2.0):  # one peak of |α| per half period (≈ 2 s)
        m = (t >= s) & (t < s + 2.0)
        i = int(np.argmax(np.abs(a[m])))
        peaks.append((t[m][i], abs(a[m][i])))
    tp, ap = np.array(peaks).T
    return -np.polyfit(tp, np.log(ap), 1)[0]


def test_measured_bar_feedback_undamps_the_swing_and_the_term_restores_it():
    """Navigation, the paper's x-y slope k = 0.5·0.375: without the term the swing grows at ≈ k/2,
    with c = 1/s it decays at ≈ (c − k)/2."""
    k = _cp().k_lx[0] * _cp().k_lx[1]
    assert _hover_swing([0.0] * 5) == pytest.approx(-k / 2, rel=0.15)
    assert _hover_swing([1.0, 0.0, 0.0, 0.0, 0.0]) == pytest.approx((1.0 - k) / 2, rel=0.15)
