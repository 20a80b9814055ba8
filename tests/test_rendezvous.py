"""Rendezvous stage and reference floor (controller/rendezvous.py, issue 14 item 2), and the
paper-law switch of the typed defaults (issue 14 item 4).

The closed-loop test uses the kinematic harness (perfect velocity tracking, quasi-static
hanging bar): a descending line reference that the robots' path (a line 12 m to the side) never
comes near. The reference must stop at the floor (one ``reference_clipped`` event), the
trajectory end there, the formation fly to the robots and the paper's switch condition
(d_r < 10 m, V = 0) start the landing, while the robots keep to their own path.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from barlift.controller.formation import ControllerParams, FormationController, LandingParams, Measurement
from barlift.controller.harness import run_harness
from barlift.controller.rendezvous import (
    FloorParams,
    RendezvousParams,
    RendezvousReference,
    floor_clip,
    floor_height,
    trajectory_end,
)
from barlift.sims.paths import BarTrajectoryParams, PlanarPathParams


def test_trajectory_end_defaults():
    """End of the trajectory: the key if set, else one full cycle of a periodic kind."""
    assert trajectory_end(BarTrajectoryParams()) == 180.0  # the eight: x has period 2T
    assert trajectory_end(BarTrajectoryParams(end=120.0)) == 120.0
    assert trajectory_end(BarTrajectoryParams(kind="circle", period=60.0)) == 60.0
    assert trajectory_end(BarTrajectoryParams(kind="lissajous", frequency=[1.0, 2.0, 0.0])) == 90.0
    assert trajectory_end(BarTrajectoryParams(kind="lissajous", frequency=[1.0, 1.5, 0.0])) == math.inf
    assert trajectory_end(BarTrajectoryParams(kind="line")) == math.inf


def test_floor_clip_and_height():
    """z_min = max(floor.bar, floor.uav − hang); a clipped reference has no vertical motion."""
    assert floor_height(FloorParams(), 4.12) == 1.0
    assert floor_height(FloorParams(bar=0.5, uav=6.0), 4.12) == pytest.approx(1.88)
    D = np.array([[1.0, 2.0, 0.7], [0.1, 0.2, -0.3], [0.0, 0.0, 0.01], [0.0, 0.0, 0.02]])
    assert floor_clip(D, 1.0)
    assert D[0].tolist() == [1.0, 2.0, 1.0] and D[1:, 2].tolist() == [0.0, 0.0, 0.0]
    assert D[1, :2].tolist() == [0.1, 0.2]
    assert not floor_clip(D, 1.0)


def test_rendezvous_reference_reaches_a_moving_goal_without_overshoot():
    """τë + ė + ke = 0 with τ = 1/(4k): critically damped; the goal's velocity fed forward gives
    zero steady error on a goal moving at constant velocity; the bounds hold."""
    p = RendezvousParams()
    r = RendezvousReference(p)
    D0 = np.zeros((4, 3))
    D0[0] = [0.0, 0.0, 12.0]
    D0[1] = [0.8, 0.0, -0.1]  # the navigation reference's velocity at its end
    r.start(D0)
    dt, vg = 0.02, np.array([0.0, 0.5])
    h = 0.4 + p.height
    dist, speeds, acc = [], [], []
    for k in range(int(120 / dt)):
        g = np.array([20.0, 0.0]) + vg * k * dt
        D = r.update(dt, g, vg, h)
        dist.append(np.linalg.norm(g - D[0, :2]))
        speeds.append(np.linalg.norm(D[1, :2] - vg))
        acc.append(np.linalg.norm(D[2]))
        assert abs(D[1, 2]) <= p.climb_rate + 1e-9
    dist = np.array(dist)
    assert max(acc) <= p.accel + 1e-9
    # relative speed: the bound plus what the acceleration bound lets the start velocity exceed it by
    assert max(speeds) <= p.speed + np.linalg.norm(D0[1, :2] - vg) + 1e-9
    assert dist[-1] < 1e-3  # on the goal, following it
    assert abs(D[0, 2] - h) < 1e-3
    # no overshoot: once within 1 m, the distance only decreases (to rounding)
    k1 = int(np.argmax(dist < 1.0))
    assert np.all(np.diff(dist[k1:]) <= 1e-9)


def test_rendezvous_reaches_the_switch_with_robots_off_the_trajectory():
    """Kinematic harness: a line reference descending at 1 m/s toward (12, −t, 14 − t), robots on a
    line 12 m to the side (x = 24 m, +y at 0.5 m/s). The reference stops at the floor (1 m) at
    13 s — one ``reference_clipped`` event — which ends the trajectory; the rendezvous then flies
    the bar to the robots and the paper's switch (d_r < 10 m, V = 0) starts the landing. No
    navigation/rendezvous reference below the floor; the robots stay on their path (the path
    follower's error, cm); d stays in [3, 5] m."""
    traj = BarTrajectoryParams(kind="line", period=30.0, center=[12.0, 0.0, 14.0], drift=[0.0, -30.0, -30.0])
    p = ControllerParams(trajectory=traj)
    path = PlanarPathParams(kind="line", start=[24.0, 0.0], heading=0.5 * math.pi, speed=0.5)
    r = run_harness(p, path=path, duration=40.0, obstacles=None, wind=None)
    ev = r["events"]
    clips = [e for e in ev if e[1] == "reference_clipped"]
    assert len(clips) == 1 and clips[0][0] == pytest.approx(13.0, abs=0.05)
    switches = [(t, d) for t, k, d in ev if k == "stage_switch"]
    assert switches[0][1].startswith("navigation -> rendezvous") and switches[0][0] == pytest.approx(13.0, abs=0.05)
    assert switches[1][1].startswith("rendezvous -> landing")
    assert r["switch_time"] is not None and 20.0 < r["switch_time"] < 40.0
    st = r["stage"]
    nav = np.isin(st, ("navigation", "rendezvous"))
    assert r["reference"][nav, 2].min() >= 1.0 - 1e-9
    assert r["bar_center"][nav, 2].min() > 1.0 - 0.05  # the bar follows the clipped reference (cm)
    k = int(np.argmax(st == "landing"))
    bar, mid = r["bar_center"][k], r["robot_mid"][k]
    assert math.dist(bar, [*mid, 0.4]) < 10.0  # the paper's switch condition, measured bar
    assert np.abs(r["robot_mid"][:, 0] - 24.0).max() < 0.05  # robots on their own path
    assert 3.0 <= r["d"][nav].min() and r["d"][nav].max() <= 5.0


def test_rendezvous_switch_off_keeps_the_reference():
    """``rendezvous.enabled = false``: navigation goes on past the end (the floor still clips)."""
    traj = BarTrajectoryParams(kind="line", period=30.0, center=[12.0, 0.0, 14.0], drift=[0.0, -30.0, -30.0])
    p = ControllerParams(trajectory=traj, rendezvous=RendezvousParams(enabled=False))
    path = PlanarPathParams(kind="line", start=[24.0, 0.0], heading=0.5 * math.pi, speed=0.5)
    r = run_harness(p, path=path, duration=16.0, obstacles=None, wind=None)
    assert set(r["stage"]) == {"navigation"}
    assert [e[1] for e in r["events"]] == ["reference_clipped"]
    assert r["reference"][:, 2].min() >= 1.0 - 1e-9


def _meas(t: float) -> Measurement:
    q = np.array([12.0, -2.1, 18.1, -1.5, 12.2, 2.0, 18.2, -1.6])
    ends = np.array([[12.0, -0.9, 13.9], [12.1, 1.05, 14.1]])
    return Measurement(t=t, q=q, q_dot=np.zeros(8), bar_center=ends.mean(axis=0), bar_ends=ends, bar_yaw=-1.52,
                       bar_pitch=0.05, alpha=0.02, alpha_dot=0.1, bar_end_velocities=np.full((2, 3), 0.05),
                       forces=np.array([24.0, 20.0]), contact=(False, False), contact_force=(0.0, 0.0))


def test_paper_law_switch_gives_the_literal_law():
    """``controller.law = "paper"``: every term beyond (19) off, whatever the fields say — the same
    commands as the explicit literal parameters (d margin 0, d band "task", A_ℓ gain 1, no
    anti-sway, no d-rate feed-forward or centring); the family defaults differ from it."""
    literal = ControllerParams(d_margin=0.0, d_band="task", a_l_gain=1.0, sway_damping=[0.0] * 5, sway_washout=0.0,
                               d_observer_tau=0.0, d_centering=0.0)
    family = ControllerParams()
    paper = ControllerParams(law="paper", d_margin=0.4, sway_damping=[2.0] * 5)
    outs = {}
    for name, cp in (("literal", literal), ("family", family), ("paper", paper)):
        ctl = FormationController(cp, LandingParams())
        outs[name] = np.array([ctl.update(_meas(0.02 * k), 0.02).v_c for k in range(5)])
    assert np.array_equal(outs["paper"], outs["literal"])
    assert not np.allclose(outs["family"], outs["literal"])
    eff = FormationController(paper, LandingParams(swing_damping=1.0, swing_lead=0.8, swing_washout=4.0))
    assert (eff.p.d_margin, eff.p.d_band, eff.p.a_l_gain, eff.p.sway_damping) == (0.0, "task", 1.0, [0.0] * 5)
    assert (eff.p.d_observer_tau, eff.p.d_centering) == (0.0, 0.0)
    assert (eff.L.swing_damping, eff.L.swing_lead, eff.L.swing_washout) == (0.0, 0.0, 0.0)


def test_family_defaults_are_the_typed_defaults():
    """The values the paper scenarios used to set are the typed defaults now (one set per
    vehicle); the scenario no longer writes them."""
    from barlift.controller.adaptation_quad import QuadCascadeParams
    from barlift.controller.adaptation_xcell import XCellCascadeParams
    from barlift.deploy.scenario import load

    cp = ControllerParams()
    assert (cp.d_margin, cp.a_l_gain, cp.sway_damping, cp.sway_washout) == (0.25, 0.0, [1.0, 1.0, 1.0, 0.5, 1.0], 4.0)
    xc = XCellCascadeParams()
    assert (xc.ref_frame, xc.load_hint, xc.load_observer_tau) == ("heading", "heading", 0.3)
    qc = QuadCascadeParams()
    assert (qc.load_observer_tau, qc.moment_feedforward, qc.ref_tau_h, qc.load_hint) == (0.1, True, 0.8, "heading")
    for name in ("paper", "paper-quad"):
        sc, _ = load(name)
        assert sc.controller == cp  # the paper's [controller] is the typed defaults
        for u in sc.uav.values():
            assert u.xcell_cascade == xc and u.quad_cascade == qc
