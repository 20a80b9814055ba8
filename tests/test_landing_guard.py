"""The landing guard (controller/landing.py, issue 14): funnel, descent bound, go-around, hold.

With the kinematic harness (controller/harness.py: perfect velocity tracking, quasi-static
hanging bar, the robots on the paper's 9 m circle at 0.5 m/s):

- a landing commanded with the bar 10 m above the platforms and 5 m to the side never brings
  the bar below the clearance height (0.5 m above h_r) before it is aligned within the
  touchdown tolerances, and descends no faster than ``landing.max_descent_rate``; the paper's
  reference (``funnel = false``) drives the same bar down at more than 1 m/s;
- robots pushed away during the final descent trigger a go-around (the bar climbs back above
  the clearance height), and the landing then settles; pushed at every descent, the landing
  is held after ``max_go_arounds`` with a ``landing_hold`` event and the run's outcome is
  ``incomplete``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from barlift.bus.messages import RunEvent
from barlift.controller import landing as lg
from barlift.controller.formation import ControllerParams, LandingParams
from barlift.controller.harness import HangingBarParams, paper_initial_state, run_harness
from barlift.deploy.outcome import decide

H_R = 0.4


def _high_start(height: float = 10.0, offset: float = 5.0):
    """UAVs hanging the bar `height` m above the platforms, `offset` m from the robots in x."""
    b = HangingBarParams()
    _, qm = paper_initial_state()
    xm = 0.5 * (qm[0:2] + qm[2:4])
    zu = H_R + height + math.sqrt(b.cable_length**2 - 1.0) + b.attach_offset
    x = xm[0] - offset
    q = np.array([x, xm[1] + 2.0, zu, math.pi / 2, x, xm[1] - 2.0, zu, math.pi / 2])
    return q, qm


def _aligned(res, L):
    """Per step: bar aligned over the robots within the touchdown tolerances (x-y and yaw)."""
    bc, mid = res["bar_center"], res["robot_mid"]
    exy = np.hypot(bc[:, 0] - mid[:, 0], bc[:, 1] - mid[:, 1])
    qm = res["qm"]
    gm = np.arctan2(qm[:, 3] - qm[:, 1], qm[:, 2] - qm[:, 0])
    eyaw = np.abs((res["bar_yaw"] - gm + math.pi) % (2 * math.pi) - math.pi)
    return (exy <= L.touchdown_xy) & (eyaw <= L.touchdown_yaw), exy


def test_high_misaligned_switch_stays_above_the_clearance_until_aligned():
    L = LandingParams()
    res = run_harness(landing=L, initial=_high_start(), obstacles=None, wind=None, duration=70.0,
                      command_landing_at=0.0, stop_after_settled=2.0)
    z = res["bar_center"][:, 2] - H_R
    aligned, exy = _aligned(res, L)
    k_al = int(np.argmax(aligned))
    assert aligned.any(), "the bar never aligned over the robots"
    # before the first aligned sample the bar stays above the clearance height (perfect
    # tracking: the reference itself; 1 cm for the bar model's sampling)
    assert z[:k_al].min() > L.clearance - 0.01, (z[:k_al].min(), res["t"][k_al])
    # descent rate bounded by max_descent_rate (+ the x-y row's share of the sampled law, 5 %)
    vz = np.diff(res["bar_center"][:, 2]) / np.diff(res["t"])
    assert -vz.min() < 1.05 * L.max_descent_rate, -vz.min()
    assert res["settled_time"] is not None, res["events"]
    assert not [e for e in res["events"] if e[1] == "go_around"], res["events"]


def test_paper_reference_from_a_high_switch_descends_fast():
    """Without the guard (the paper's z_m, which follows the measured bar height) the same
    switch drives the bar down at more than 1 m/s: the guard is what bounds it."""
    res = run_harness(landing=LandingParams(funnel=False), initial=_high_start(), obstacles=None, wind=None,
                      duration=12.0, command_landing_at=0.0)
    vz = np.diff(res["bar_center"][:, 2]) / np.diff(res["t"])
    assert -vz.min() > 1.0


def _push_in_final(holder, times: int, shift: float = 0.5, below: float = 0.1):
    """Robot displacement: both robots pushed `shift` m in +x each time the guard's final
    descent comes below `below` m above the platform tops (its reference; the harness tracks it
    perfectly) — by default the touchdown height, where an abort is a go-around (at most
    `times` times)."""
    state = {"n": 0, "armed": True}

    def f(t):
        ctl = holder.get("controller")
        final = ctl is not None and ctl.guard.phase == lg.FINAL and ctl.guard.z_ref - H_R < below
        if final and state["armed"] and state["n"] < times:
            state["n"] += 1
            state["armed"] = False
            return np.array([shift, 0.0, shift, 0.0])
        if not final:
            state["armed"] = True
        return None

    return f, state


def test_robots_pushed_away_in_the_final_descent_trigger_a_go_around():
    L = LandingParams()
    holder: dict = {}
    push, state = _push_in_final(holder, times=1)
    res = run_harness(landing=L, initial=_high_start(3.0, 2.0), obstacles=None, wind=None, duration=90.0,
                      command_landing_at=0.0, robot_displacement=push, expose=holder, stop_after_settled=2.0)
    ga = [e for e in res["events"] if e[1] == "go_around"]
    assert state["n"] == 1 and len(ga) == 1, res["events"]
    t_ga = ga[0][0]
    t, z = res["t"], res["bar_center"][:, 2] - H_R
    after = t > t_ga
    # the bar climbs back above the clearance before the next approach
    assert z[after].max() > L.clearance + 0.1
    assert res["settled_time"] is not None and res["settled_time"] > t_ga, res["events"]


def test_robots_pushed_away_above_the_touchdown_height_send_the_bar_back_to_the_approach():
    """The same push at the start of the final descent (0.5 m above the tops, no contact):
    with ``landing.realign`` no go-around is spent — a ``realign`` event, the funnel lifts the
    bar back to the clearance, it descends again once aligned and settles; without it the push
    is a go-around."""
    for realign in (True, False):
        L = LandingParams(realign=realign)
        holder: dict = {}
        push, state = _push_in_final(holder, times=1, below=math.inf)
        res = run_harness(landing=L, initial=_high_start(3.0, 2.0), obstacles=None, wind=None, duration=90.0,
                          command_landing_at=0.0, robot_displacement=push, expose=holder, stop_after_settled=2.0)
        kinds = [e[1] for e in res["events"]]
        assert state["n"] == 1, res["events"]
        if not realign:
            assert kinds.count("go_around") == 1 and "realign" not in kinds, res["events"]
            continue
        assert kinds.count("realign") == 1 and "go_around" not in kinds, res["events"]
        t_re = next(e[0] for e in res["events"] if e[1] == "realign")
        t, z = res["t"], res["bar_center"][:, 2] - H_R
        aligned, _ = _aligned(res, L)
        after = t > t_re
        # back above the clearance before it is aligned again, then settled
        k_al = int(np.argmax(aligned & after))
        assert z[after & (t < t[k_al])].min() > L.clearance - 0.05 - 0.01
        assert z[(t > t_re + 2.0) & (t < t[k_al])].max() >= L.clearance - 0.01
        assert res["settled_time"] is not None and res["settled_time"] > t_re, res["events"]


def test_repeated_push_ends_in_a_hold_and_an_incomplete_outcome():
    L = LandingParams(max_go_arounds=2)
    holder: dict = {}
    push, state = _push_in_final(holder, times=10)
    res = run_harness(landing=L, initial=_high_start(3.0, 2.0), obstacles=None, wind=None, duration=120.0,
                      command_landing_at=0.0, robot_displacement=push, expose=holder)
    kinds = [e[1] for e in res["events"]]
    assert kinds.count("go_around") == 2 and kinds.count("landing_hold") == 1, res["events"]
    assert res["settled_time"] is None
    t_hold = next(e[0] for e in res["events"] if e[1] == "landing_hold")
    z = res["bar_center"][:, 2] - H_R
    # held: the bar ends over the go-around height, not on the ground
    assert z[-1] == pytest.approx(L.go_around_height, abs=0.05)
    assert z[res["t"] > t_hold].min() > 0.0
    events = [RunEvent(t=t, k=0, kind=k, detail=d, node="controller") for t, k, d in res["events"]]
    outcome, reason = decide(error="", events=events, mission=True, sim_time=120.0)
    assert outcome == "incomplete" and "landing held" in reason


def _inputs(t, z, robots=True, age=0.0):
    return lg.GuardInputs(t=t, bar_center=(0.0, 0.0, z), bar_yaw=math.pi / 2, h_pend=3.87, alpha=0.0,
                          alpha_dot=0.0, z_m=H_R, robots_mid=(0.0, 0.0) if robots else None,
                          robots_yaw=math.pi / 2 if robots else None, robots_age=age)


@pytest.mark.parametrize("lost", ["missing", "stale"])
def test_lost_platform_in_the_final_descent_goes_around(lost):
    """The guard alone: aligned bar in its final descent (0.3 m above h_r), then the robots'
    states disappear (or grow older than platform_timeout): a go-around, the reference climbs
    at climb_rate toward the go-around height, and no new approach while they stay lost."""
    L = LandingParams()
    g = lg.LandingGuard(L, 2.0)
    g.start(0.0, H_R + 0.3)
    dt = 0.02
    out = g.update(_inputs(0.0, H_R + 0.3), dt)
    assert out.phase == lg.FINAL and not out.events
    kw = dict(robots=False) if lost == "missing" else dict(age=2.0 * L.platform_timeout)
    out = g.update(_inputs(dt, H_R + 0.3, **kw), dt)
    assert out.phase == lg.GO_AROUND and out.events[0][0] == "go_around" and "platforms lost" in out.events[0][1]
    z = [out.z_ref]
    for k in range(2, 200):
        out = g.update(_inputs(k * dt, H_R + 0.3, **kw), dt)
        z.append(out.z_ref)
    assert out.phase == lg.GO_AROUND
    assert np.diff(z).max() <= L.climb_rate * dt + 1e-12
    assert z[-1] == pytest.approx(H_R + L.go_around_height)


def _final_inputs(t: float, z: float, e_xy: float) -> lg.GuardInputs:
    """The bar z m high (centre), e_xy m beside the robots' midpoint (x), aligned in yaw, no swing."""
    return lg.GuardInputs(t=t, bar_center=(e_xy, 0.0, z), bar_yaw=math.pi / 2, h_pend=3.87, alpha=0.0,
                          alpha_dot=0.0, z_m=H_R, robots_mid=(0.0, 0.0), robots_yaw=math.pi / 2)


@pytest.mark.parametrize(("gate", "hover"), [(True, 0.15), (True, 0.0), (False, 0.15)])
def test_final_gate_holds_a_misaligned_bar_and_slows_the_last_centimetres(gate, hover):
    """Below the clearance the guard's reference descends only while aligned (final_gate), and
    toward the platform tops no faster than (height above them)/final_tau, ≥ final_descent_rate;
    misaligned, it holds its height (final_hover = 0) or climbs, no faster than climb_rate, to
    h_r + final_hover and no higher. Pure guard: the bar is where its reference is (perfect
    tracking), 20 ms steps."""
    L = LandingParams(final_gate=gate, final_hover=hover)
    g = lg.LandingGuard(L, bar_length=2.0)
    dt, z = 0.02, H_R + 0.4
    g.start(0.0, z)
    zs, t = [], 0.0
    for k in range(1, 200):  # 4 s aligned (5 cm off), then misaligned (15 cm: beyond tol, below the go-around's 25 cm)
        t = k * dt
        e = 0.05 if t <= 2.0 else 0.15
        out = g.update(_final_inputs(t, z, e), dt)
        assert out.phase == lg.FINAL, out.events
        rate = (z - out.z_ref) / dt
        if gate:
            bound = max((z - H_R) / L.final_tau, L.final_descent_rate)
            assert rate <= bound + 1e-9, f"t={t:.2f}: {rate:.3f} m/s > {bound:.3f} m/s"
            assert -rate <= L.climb_rate + 1e-9, f"t={t:.2f}: climbs at {-rate:.3f} m/s"
        z = out.z_ref
        zs.append((t, z))
    z_at_2 = next(z for t, z in zs if t >= 2.0)
    if gate and hover > 0.0:  # lifted from its height at the misalignment to the hover height
        assert z_at_2 < H_R + hover  # 2 s aligned from 0.4 m above: ≈ 5 cm above the tops
        assert zs[-1][1] == pytest.approx(H_R + hover, abs=1e-12)
    elif gate:  # held from the misalignment on, above the platform tops
        assert zs[-1][1] == pytest.approx(z_at_2, abs=1e-12) and z_at_2 > H_R
    else:  # the descent goes on at max_descent_rate to the platform tops whatever the alignment
        assert zs[-1][1] == pytest.approx(H_R, abs=1e-12)


def _edge_inputs(t: float, z: float, across: float, heading: float = 0.3) -> lg.GuardInputs:
    """Robots 2 m apart along ``heading`` (rad), each bar end over its robot's control point
    shifted ``across`` m to the robots' left, the bar z m high (centre and ends): the centre is
    ``across`` m off the robots' midpoint, the yaw aligned."""
    c, s = math.cos(heading), math.sin(heading)
    r1, r2 = (1.0 * c, 1.0 * s), (-1.0 * c, -1.0 * s)
    n = (-s * across, c * across)
    ends = [(r1[0] + n[0], r1[1] + n[1], z), (r2[0] + n[0], r2[1] + n[1], z)]
    return lg.GuardInputs(t=t, bar_center=(n[0], n[1], z), bar_yaw=heading + math.pi, h_pend=3.87,
                          alpha=0.0, alpha_dot=0.0, z_m=H_R, robots_mid=(0.0, 0.0),
                          robots_yaw=heading + math.pi, bar_ends=ends, robots=(*r1, *r2),
                          robots_heading=(heading, heading), contact=z <= H_R)


@pytest.mark.parametrize("on", [True, False])
def test_a_bar_end_at_its_platform_edge_aborts_the_touchdown(on):
    """The guard alone, on platforms of 0.5 × 0.4 m ([ugv] platform_size): a bar resting on the
    platforms (its ends 0.1 mm into them, the contact's penetration) slides across them at
    0.15 m/s (robustness-xcell v0191). Its centre stays within the 25 cm abort
    (k·touchdown_xy) the whole way, so only the platform-edge test sees the ends leave: it
    aborts when they are platform_margin from the edge (across = 0.2 − 0.03 m, to one 20 ms
    step of drift). The same offset with the bar 3 cm above the tops closes the final gate and
    aborts nothing. Off, the guard lets the ends go over the edge (across > 0.2 m)."""
    L = LandingParams(platform_edge=on)
    g = lg.LandingGuard(L, bar_length=2.0, platform=(0.5, 0.4))
    assert L.go_around_factor * L.touchdown_xy > 0.24  # the centre test alone lets it go over the edge
    dt, v, z = 0.02, 0.15, H_R - 1e-4
    g.start(0.0, z)
    out = g.update(_edge_inputs(0.0, z, 0.0), dt)
    assert out.phase == lg.FINAL and out.misalignment["gate"], out
    if on:
        assert out.misalignment["edge"] == pytest.approx(0.2)
    else:
        assert math.isnan(out.misalignment["edge"])
    abort = None
    for k in range(1, 80):  # 0 → 0.237 m across
        across = v * k * dt
        out = g.update(_edge_inputs(k * dt, z, across), dt)
        if out.events:
            abort = (across, out.events)
            break
    if not on:
        assert abort is None and out.phase == lg.FINAL
        return
    assert abort is not None, "no go-around before the ends went over the edge"
    across, ev = abort
    assert ev[0][0] == "go_around" and "platform's edge" in ev[0][1], ev
    assert 0.2 - L.platform_margin <= across <= 0.2 - L.platform_margin + v * dt + 1e-9, across
    assert out.phase == lg.GO_AROUND
    # above the tops the same offset closes the gate but aborts nothing
    g2 = lg.LandingGuard(L, bar_length=2.0, platform=(0.5, 0.4))
    g2.start(0.0, H_R + 0.03)
    assert g2.update(_edge_inputs(0.0, H_R + 0.03, 0.0), dt).phase == lg.FINAL  # entered aligned
    for k in range(1, 50):
        out = g2.update(_edge_inputs(k * dt, H_R + 0.03, 0.19), dt)
        assert out.phase == lg.FINAL and not out.events and not out.misalignment["gate"]


@pytest.mark.parametrize("tau", [2.0, 0.0])
def test_xy_rate_observer_takes_a_vehicle_rate_error_out_of_the_landing(tau):
    """Both UAVs fly 0.06 m/s slower than commanded along +x, as in a steady wind (harness: q̇ =
    v_c − ṽ). The paper's landing x-y rows (on the measured bar, xy_blend_tau = 0) have the
    slope k ≈ 0.19/s and leave an offset ≈ ṽ/k ≈ 0.3 m: beyond the 10 cm the final gate needs,
    the bar never touches down. With the x-y rate observer (landing.xy_observer_tau) the offset
    comes within the touchdown tolerance."""
    L = LandingParams(xy_observer_tau=tau, xy_blend_tau=0.0)
    v_err = np.array([0.06, 0.0, 0.0, 0.0, 0.06, 0.0, 0.0, 0.0])
    res = run_harness(landing=L, initial=_high_start(2.0, 0.0), obstacles=None, wind=None, duration=90.0,
                      command_landing_at=0.0, velocity_error=v_err, stop_after_settled=2.0)
    t = res["t"]
    _, exy = _aligned(res, L)
    late = t > t[-1] - 10.0
    e_late = float(np.median(exy[late]))
    if tau > 0.0:  # within the touchdown tolerance (the final gate's 4 cm margin may still hold it)
        assert e_late < L.touchdown_xy, f"x-y error {e_late:.3f} m with the observer"
    else:
        assert res["settled_time"] is None, res["events"]
        assert e_late > 2.0 * L.touchdown_xy, f"x-y error {e_late:.3f} m: no offset without the observer"


def test_complementary_bar_estimate_is_the_vehicles_own_default():
    """landing.xy_blend_tau unset: 4 s with X-Cells, off with quadrotors, kinematic UAVs, a mix
    (the smallest) or vehicles another autopilot flies; a value the scenario gives is kept, and
    the paper's law turns it off."""
    from barlift.controller.formation import _law, blend_default

    CP = ControllerParams

    assert blend_default(LandingParams(), ["xcell", "xcell"]).xy_blend_tau == 4.0
    assert blend_default(LandingParams(), ["quad", "quad"]).xy_blend_tau == 0.0
    assert blend_default(LandingParams(), ["xcell", "quad"]).xy_blend_tau == 0.0
    assert blend_default(LandingParams(), ["kinematic"]).xy_blend_tau == 0.0
    assert blend_default(LandingParams(xy_blend_tau=2.0), ["quad"]).xy_blend_tau == 2.0
    assert _law(CP(law="paper"), LandingParams(xy_blend_tau=4.0))[1].xy_blend_tau == 0.0
    # the controller node: the models its own adaptation stages fly (an ArduPilot link: none)
    from barlift.controller.controller_node import ControllerNode
    from barlift.deploy import scenario as scn

    for name, tau in (("paper", 4.0), ("paper-quad", 0.0), ("paper-ardupilot", 0.0)):
        sc, _ = scn.load(name)
        assert ControllerNode("controller", sc).lp.xy_blend_tau == tau, name


def test_complementary_bar_estimate_shrinks_a_vehicle_rate_error_offset():
    """The same 0.06 m/s rate error with the x-y rows on the complementary bar estimate
    (landing.xy_blend_tau): their slope is k_b = xy_blend_gain, so the steady offset is the
    e with k_1 tanh(k_b e / k_1) = ṽ: 0.12 m for k_1 = 0.5 m/s, k_b = 0.5/s (0.33 m on the
    paper's rows) — the bar ends over where the rows put the suspension, x̂ = x_ℓ."""
    L = LandingParams(xy_blend_tau=4.0)  # the X-Cells' (blend_default)
    v = 0.06
    v_err = np.array([v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0])
    res = run_harness(landing=L, initial=_high_start(2.0, 0.0), obstacles=None, wind=None, duration=60.0,
                      command_landing_at=0.0, velocity_error=v_err, stop_after_settled=2.0)
    t = res["t"]
    _, exy = _aligned(res, L)
    k1 = ControllerParams().k_lx[0]  # the rows' saturation (the harness's defaults)
    expect = math.atanh(v / k1) * k1 / L.xy_blend_gain
    e_late = float(np.median(exy[t > t[-1] - 10.0]))
    assert e_late == pytest.approx(expect, rel=0.1), (e_late, expect)


@pytest.mark.parametrize("liftoff", [0.3, 0.0])
def test_a_carry_ends_when_the_bar_bounces_off_before_it_rests(liftoff):
    """The touchdown carry (LandingParams.touchdown_carry) starts at the first bar-end contact
    with the final gate open, outlasts the contact flicker of the stiff cables' bounce (contact
    lost for less than carry_liftoff), and ends once no end has touched for carry_liftoff, so
    that the landing law takes a bar that bounced off back; with carry_liftoff = 0 it lasts."""
    from barlift.controller.formation import FormationController, Measurement

    ctl = FormationController(landing=LandingParams(carry_liftoff=liftoff))
    q = np.zeros(8)

    def carrying(t, touching):
        return ctl._carrying(Measurement(t=t, q=q, contact=(touching, False)))

    assert not carrying(0.0, False)  # no contact yet: no carry
    assert carrying(0.02, True)  # first contact, gate open: the carry begins
    ctl._hold = {}  # the carry's state (FormationController._settled creates it at the first contact)
    dt, t = 0.02, 0.02
    for _ in range(10):  # 0.2 s without contact (the bounce): still carrying
        t += dt
        assert carrying(t, False)
    t += dt
    assert carrying(t, True)  # touches again: the lift-off clock restarts
    t_touch, ends = t, None
    for _ in range(40):  # 0.8 s without contact
        t += dt
        if not carrying(t, False):
            ends = t
            break
    if liftoff == 0.0:
        assert ends is None and ctl._hold is not None
    else:
        # the first step at least carry_liftoff after the last contact (the first free step
        # starts the clock, one step after the contact)
        assert ends is not None and liftoff <= ends - t_touch - dt + 1e-9 <= liftoff + dt, (ends, t_touch)
        assert ctl._hold is None
        assert carrying(ends + dt, True)  # the next contact begins a new carry
