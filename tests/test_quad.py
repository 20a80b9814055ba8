"""Quadrotor model (sims/quad.py) and its adaptation stage (controller/adaptation_quad.py):
hover trim, sign tests, analytic motor-lag and torque checks, closed-loop step responses with
and without a 25 N load at the attachment point, station keeping in a steady 5.5 m/s wind."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from barlift.controller.adaptation_quad import QuadAdaptation, QuadCascadeParams
from barlift.sims.frames import quat_to_matrix
from barlift.sims.quad import ROTOR_DIR, ROTOR_SPIN, Quad, QuadParams, rotor_constants

#: the plain cascade (the stage's own behaviour, the figures of its docstring): the slung-load
#: options, on in the typed defaults (README "Terms beyond the paper's law"), off unless a test
#: sets them
_PLAIN = dict(load_observer_tau=0.0, moment_feedforward=False, ref_tau_h=0.0, load_hint="world")


def _plain(**kw) -> QuadCascadeParams:
    return QuadCascadeParams(**{**_PLAIN, **kw})

RHO, G = 1.225, 9.81  # model tests; the paper scenario uses 1.151 / 9.7917


def make(yaw=0.0, rho=RHO, g=G, params=None):
    return Quad(params or QuadParams(), rho=rho, g=g, position=[0.0, 0.0, 10.0], velocity=[0.0, 0.0, 0.0],
                yaw=yaw, attach_offset=0.25)


def test_hover_trim_thrust_equals_weight():
    for rho, g in ((1.225, 9.81), (1.151, 9.7917)):
        q = make(rho=rho, g=g)
        p = q.params
        kt = p.thrust_coefficient * rho * p.prop_diameter**4 / (4 * math.pi**2)
        assert q.kt == pytest.approx(kt, rel=1e-12)
        weight = p.mass * g
        assert q.rotor_thrusts().sum() == pytest.approx(weight, rel=0.005)
        for _ in range(500):
            q.step(0.002, q.trim_actuators())
        s = q.state()
        # held at trim: no acceleration, no drift
        assert np.allclose(s["velocity"], 0.0, atol=1e-9)
        assert np.allclose(s["position"], [0.0, 0.0, 10.0], atol=1e-9)
        assert np.allclose(s["acceleration"], 0.0, atol=1e-9)
        assert np.allclose(s["attach_point"], [0.0, 0.0, 9.75], atol=1e-12)


def test_load_capacity_margin():
    """Half the bar + a cable (≈ 25 N) with margin: thrust-to-weight ≥ 1.5 when loaded."""
    for rho, g in ((1.225, 9.81), (1.151, 9.7917)):
        q = make(rho=rho, g=g)
        t_max = 4 * q.kt * q.params.rotor_speed_max**2
        assert t_max / (q.params.mass * g + 25.0) > 1.5


def _initial_accel(rotor_speeds, f_ext=None, wind=None, yaw=0.0):
    """Body-rate and velocity change over a very short step with rotors pre-set (no lag)."""
    q = make(yaw=yaw)
    q.x[13:17] = rotor_speeds
    h = 1e-4
    q.step(h, {"rotor_speeds": list(rotor_speeds)}, f_ext, wind)
    s = q.state()
    return np.array(s["velocity"]) / h, np.array(s["angular_velocity"]) / h, q


def test_sign_more_thrust_climbs():
    q = make()
    wh = q.hover_speed
    q.step(0.5, {"rotor_speeds": [1.1 * wh] * 4})
    assert q.state()["velocity"][2] > 0.1
    q2 = make()
    q2.step(0.5, {"rotor_speeds": [0.9 * wh] * 4})
    assert q2.state()["velocity"][2] < -0.1


def test_sign_differential_thrust_roll_pitch_yaw_flu():
    wh = make().hover_speed
    d = 0.05 * wh
    # rotors: 1 front-right CCW, 2 back-left CCW, 3 front-left CW, 4 back-right CW
    left = np.array([wh - d, wh + d, wh + d, wh - d])  # left side faster -> roll right-side-down: p_dot > 0
    front = np.array([wh + d, wh - d, wh + d, wh - d])  # front faster -> nose up: q_dot < 0 in FLU
    cw = np.array([wh - d, wh - d, wh + d, wh + d])  # CW rotors faster -> reaction CCW: r_dot > 0
    _, wd, q = _initial_accel(left)
    assert wd[0] > 0 and abs(wd[1]) < 1e-6 * abs(wd[0]) and abs(wd[2]) < 1e-6 * abs(wd[0])
    _, wd, _ = _initial_accel(front)
    assert wd[1] < 0 and abs(wd[0]) < 1e-6 * abs(wd[1])
    _, wd, _ = _initial_accel(cw)
    assert wd[2] > 0 and abs(wd[0]) < 1e-6 * abs(wd[2]) and abs(wd[1]) < 1e-6 * abs(wd[2])


def test_torque_magnitudes_match_geometry():
    """ṗ = Σ y_i T_i / I_xx and ṙ = −Σ s_i k_Q Ω_i² / I_zz at the first instant (RK4, 0.1 ms)."""
    q0 = make()
    kt, kq = q0.kt, q0.kq
    p = q0.params
    wh = q0.hover_speed
    w = np.array([wh * 0.97, wh * 1.04, wh * 1.02, wh * 0.99])
    _, wd, _ = _initial_accel(w)
    T = kt * w**2
    pos = p.arm * ROTOR_DIR
    tau = np.array([np.sum(pos[:, 1] * T), -np.sum(pos[:, 0] * T), -np.sum(ROTOR_SPIN * kq * w**2)])
    assert np.allclose(wd, tau / np.array(p.inertia), rtol=2e-3, atol=1e-6)


def test_motor_first_order_lag():
    q = make()
    wh, tau = q.hover_speed, q.params.motor_time_constant
    cmd = 1.2 * wh
    q.step(tau, {"rotor_speeds": [cmd] * 4})
    expect = cmd + (wh - cmd) * math.exp(-1.0)
    assert np.allclose(q.state()["rotor_speeds"], expect, rtol=1e-5)
    # clipping at the maximum rotor speed
    q.step(1.0, {"rotor_speeds": [1e4] * 4})
    assert max(q.state()["rotor_speeds"]) <= q.params.rotor_speed_max + 1e-9


def test_external_force_and_moment_at_attach_point():
    wh = make().hover_speed
    f = np.array([10.0, 0.0, 0.0])  # push the point 0.25 m below the g.c. toward +x (forward, yaw 0)
    vd, wd, q = _initial_accel(np.full(4, wh), f_ext=f)
    m, iyy = q.params.mass, q.params.inertia[1]
    assert vd[0] == pytest.approx(10.0 / m, rel=1e-3)
    # r × F = (0, 0, -0.25) × (10, 0, 0) = (0, -2.5, 0): bottom swings forward, nose up (q < 0 in FLU)
    assert wd[1] == pytest.approx(-2.5 / iyy, rel=2e-3)
    # 25 N straight down at the attach point: no moment, weight-like acceleration
    vd, wd, q = _initial_accel(np.full(4, wh), f_ext=np.array([0.0, 0.0, -25.0]))
    assert vd[2] == pytest.approx(-25.0 / m, rel=1e-3)
    assert np.allclose(wd, 0.0, atol=1e-9)


def test_wind_drag_air_relative():
    """Wind toward +x drags the hovering vehicle toward +x with F = D v + ½ρ C_D A v²."""
    wh = make().hover_speed
    vd, _, q = _initial_accel(np.full(4, wh), wind=np.array([5.5, 0.0, 0.0]))
    p = q.params
    f = p.drag_linear[0] * 5.5 + 0.5 * RHO * p.drag_area[0] * 5.5**2
    assert vd[0] == pytest.approx(f / p.mass, rel=1e-3)
    # moving at +3 m/s in calm air = hovering in a -3 m/s wind
    q1 = Quad(p, rho=RHO, g=G, position=[0, 0, 0], velocity=[3.0, 0, 0], yaw=0.0, attach_offset=0.25)
    q2 = make()
    q1.step(1e-3, {})
    q2.step(1e-3, {}, None, np.array([-3.0, 0.0, 0.0]))
    assert q1.state()["acceleration"] == pytest.approx(q2.state()["acceleration"], rel=1e-9)


def test_yawed_body_frame_consistency():
    """Same differential input at yaw 90°: roll torque about body x, which points north."""
    wh = make().hover_speed
    d = 0.05 * wh
    q = make(yaw=math.pi / 2)
    left = [wh - d, wh + d, wh + d, wh - d]
    q.x[13:17] = left
    for _ in range(100):
        q.step(0.001, {"rotor_speeds": left})
    s = q.state()
    R = quat_to_matrix(s["quaternion"])
    # body x = north (+y world); positive roll tilts thrust toward body -y = east (+x world)
    assert R[1, 0] == pytest.approx(1.0, abs=1e-2)
    assert s["velocity"][0] > 0


def test_params_validation():
    with pytest.raises(msgspec.ValidationError, match="mass"):
        msgspec.convert({"mass": -1.0}, QuadParams)
    with pytest.raises(msgspec.ValidationError, match="rotor_speed_min"):
        msgspec.convert({"rotor_speed_min": 700.0}, QuadParams)
    with pytest.raises(msgspec.ValidationError, match="unknown field `bogus`"):
        msgspec.convert({"bogus": 1}, QuadCascadeParams)
    with pytest.raises(ValueError, match="cannot hover"):
        make(params=QuadParams(mass=60.0))
    q = make()
    with pytest.raises(ValueError, match="rotor_speeds"):
        q.step(0.001, {"rotor_speeds": [1.0, 2.0]})
    assert rotor_constants(QuadParams(), RHO)[1] / rotor_constants(QuadParams(), RHO)[0] == pytest.approx(
        0.0064 * 0.4572 / 0.10
    )


# ---------------------------------------------------------------- closed loop (direct calls)
AP_DT, UAV_DT = 0.005, 0.001


def fly(cmd, load=0.0, wind=(0.0, 0.0, 0.0), t_step=5.0, T=10.0, rho=1.151, g=9.7917, yaw=0.0):
    """Adaptation every 5 ms, model every 1 ms; constant downward ``load`` (N) at the attach
    point and steady ``wind`` from t = 0; ``cmd`` from ``t_step``. Returns (t, velocity, states)."""
    p = QuadParams()
    q = Quad(p, rho=rho, g=g, position=[0.0, 0.0, 10.0], velocity=[0.0, 0.0, 0.0], yaw=yaw, attach_offset=0.25)
    a = QuadAdaptation(_plain(), p, rho=rho, g=g)
    f = np.array([0.0, 0.0, -load])
    w = np.array(wind, dtype=float)
    n = round(T / AP_DT)
    ts, vs, tilts = [], [], []
    zero = np.zeros(4)
    cmd = np.asarray(cmd, dtype=float)
    for k in range(n):
        t = k * AP_DT
        act, tgt = a.update(AP_DT, cmd if t >= t_step - 1e-9 else zero, q.state())
        for _ in range(round(AP_DT / UAV_DT)):
            q.step(UAV_DT, act, f, w)
        s = q.state()
        ts.append(t + AP_DT)
        vs.append(s["velocity"])
        tilts.append(math.acos(min(1.0, quat_to_matrix(s["quaternion"])[2, 2])))
    return np.array(ts), np.array(vs), np.array(tilts)


def step_metrics(t, v, axis, target, t_step):
    after = t > t_step
    v0 = v[~after][-1, axis]
    rel = (v[after, axis] - v0) / (target - v0)
    t90 = t[after][np.argmax(rel >= 0.9)] - t_step if np.any(rel >= 0.9) else math.inf
    return t90, max(0.0, rel.max() - 1.0)


@pytest.mark.parametrize("load", [0.0, 25.0], ids=["no-load", "25N-load"])
@pytest.mark.parametrize(
    "name,cmd,axis,target,yaw",
    [
        ("north", [0, 2.0, 0, 0], 1, 2.0, 0.0),
        ("east", [2.0, 0, 0, 0], 0, 2.0, 0.0),
        ("north-yawed", [0, 2.0, 0, 0], 1, 2.0, 0.7),
        ("climb", [0, 0, 1.0, 0], 2, 1.0, 0.0),
    ],
)
def test_closed_loop_steps(name, cmd, axis, target, yaw, load):
    t, v, tilt = fly(cmd, load=load, yaw=yaw)
    t90, ov = step_metrics(t, v, axis, target, 5.0)
    print(f"quad {name} load={load:.0f} N: t90 = {t90:.2f} s, overshoot = {100 * ov:.1f} %, "
          f"max tilt = {math.degrees(tilt.max()):.1f} deg, final v = {v[-1].round(3).tolist()}")
    assert t90 <= 2.5
    assert ov < 0.25
    # before the step it hovers (integrators took the load), after it settles on the command
    assert np.abs(v[(t > 4.0) & (t <= 5.0)]).max() < 0.05
    assert np.allclose(v[-1], np.asarray(cmd[:3]), atol=0.05)


def test_station_keeping_in_steady_wind():
    t, v, tilt = fly([0, 0, 0, 0], wind=(5.5, 0.0, 0.0), T=20.0, t_step=0.0)
    drift = np.linalg.norm(v[t >= 10.0], axis=1).max()
    print(f"quad 5.5 m/s wind: drift (max |v|, 10-20 s) = {drift:.4f} m/s, tilt = {math.degrees(tilt[-1]):.1f} deg")
    assert drift < 0.1
    # the steady tilt balances the drag: tan(tilt) = D/(m g)
    p = QuadParams()
    drag = p.drag_linear[0] * 5.5 + 0.5 * 1.151 * p.drag_area[0] * 5.5**2
    assert tilt[-1] == pytest.approx(math.atan(drag / (p.mass * 9.7917)), abs=math.radians(0.5))


def test_attitude_target_and_yaw_rate():
    p = QuadParams()
    q = Quad(p, rho=1.151, g=9.7917, position=[0, 0, 10], velocity=[0, 0, 0], yaw=3.0, attach_offset=0.25)
    a = QuadAdaptation(_plain(), p, rho=1.151, g=9.7917)
    act, tgt = a.update(0.0, np.zeros(4), q.state())
    assert tgt["thrust"] == pytest.approx(p.mass * 9.7917, rel=1e-9)
    assert np.allclose(act["rotor_speeds"], q.hover_speed, rtol=1e-6)
    assert np.allclose(tgt["quaternion"], q.state()["quaternion"], atol=1e-9)
    yaws = []
    for _ in range(round(6.0 / AP_DT)):
        act, tgt = a.update(AP_DT, np.array([0, 0, 0, 0.5]), q.state())
        for _ in range(5):
            q.step(UAV_DT, act)
        yaws.append(q.state()["yaw"])
    rate = np.diff(np.unwrap(yaws))[-200:].mean() / AP_DT
    assert rate == pytest.approx(0.5, rel=0.01)
    assert tgt["yaw_rate"] == 0.5
    with pytest.raises(ValueError, match="cmd"):
        a.update(AP_DT, np.zeros(3), q.state())


def test_state_attach_point_velocity_and_acceleration():
    """attach point = p + R r, attach velocity = v + R (ω × r) with r = (0, 0, −offset) body;
    acceleration = finite difference of the velocity; after a tumbling manoeuvre."""
    q = Quad(QuadParams(), rho=1.151, g=9.7917, position=[1, 2, 10], velocity=[0.3, 0, 0], yaw=0.8, attach_offset=0.25)
    w = q.hover_speed
    act = {"rotor_speeds": [w * 1.02, w * 0.99, w * 1.01, w * 0.97]}
    f, wind = np.array([3.0, 1.0, -20.0]), np.array([2.0, 1.0, 0.0])
    for _ in range(300):
        q.step(0.001, act, f, wind)
    s = q.state()
    R = quat_to_matrix(s["quaternion"])
    r = np.array([0.0, 0.0, -0.25])
    wb = np.array(s["angular_velocity"])
    assert np.linalg.norm(wb) > 0.1  # really rotating
    assert np.allclose(s["attach_point"], np.array(s["position"]) + R @ r, atol=1e-12)
    assert np.allclose(s["attach_velocity"], np.array(s["velocity"]) + R @ np.cross(wb, r), atol=1e-12)
    assert s["yaw"] == pytest.approx(math.atan2(R[1, 0], R[0, 0]), abs=1e-12)
    assert s["rotor_speed"] == pytest.approx(np.mean(s["rotor_speeds"]))
    v0 = np.array(s["velocity"])
    h = 1e-5
    q.step(h, act, f, wind)
    fd = (np.array(q.state()["velocity"]) - v0) / h
    assert np.allclose(fd, s["acceleration"], rtol=1e-3, atol=1e-4)


# ------------------------------------------- external-force observer, moment feed-forward, 2-DOF
def hover_under(cas, force, t_on=1.0, T=3.0, rho=1.151, g=9.7917, *, yaw=0.4, wind=None, hint=False,
                measured=False):
    """Hover on a zero command; ``force`` (3,) world N (or a function of t returning it) at the
    attach point from ``t_on``, in a steady ``wind`` (3,) world m/s (None: calm); ``hint``: the
    force is also the stage's ``f_ext`` hint, ``measured``: the state's ``cable_force``.
    Returns (t, positions, observer estimates or None, attitude-target errors in rad)."""
    p = QuadParams()
    q = Quad(p, rho=rho, g=g, position=[0.0, 0.0, 10.0], velocity=[0.0, 0.0, 0.0], yaw=yaw, attach_offset=0.25)
    a = QuadAdaptation(cas, p, rho=rho, g=g)
    f_on = None if callable(force) else np.asarray(force, dtype=float)
    ts, ps, fo, att = [], [], [], []
    for k in range(round(T / AP_DT)):
        t = k * AP_DT
        f = (np.asarray(force(t), dtype=float) if f_on is None else f_on) if t >= t_on - 1e-9 else np.zeros(3)
        st = q.state()
        if measured:
            st["cable_force"] = f.tolist()
        act, tgt = a.update(AP_DT, np.zeros(4), st, f_ext=f if hint else None)
        for _ in range(round(AP_DT / UAV_DT)):
            q.step(UAV_DT, act, f, wind)
        s = q.state()
        ts.append(t + AP_DT)
        ps.append(s["position"])
        fo.append(None if a.f_obs is None else a.f_obs.copy())
        qd, qm = np.array(tgt["quaternion"]), np.array(s["quaternion"])
        att.append(2.0 * math.acos(min(1.0, abs(float(qd @ qm)))))
    return np.array(ts), np.array(ps), fo, np.array(att)


def test_observer_takes_a_vertical_load_step_within_its_time_constant():
    """The residual m a − T R ẑ + m g ẑ (+ modelled drag) is the external force itself, so the
    estimate is the step through the first-order lag τ: 1 − e⁻¹ of it one τ after the step (the
    step reaches the estimate with at most one 5 ms update of delay: ±25·e⁻¹·0.005/0.1 ≈ 0.5 N,
    plus ≲ 0.5 N for the mean-rotor-speed thrust). The force left uncompensated is the step
    through the observer lag τ, the motor lag τ_m and one update Δt in series, an impulse
    F (τ + τ_m + Δt): the vertical velocity loop (k_v = 3/s) turns it into a sag of at most
    F (τ + τ_m + Δt) / (m k_v) ≈ 0.16 m, against ≈ 1.1 m with the integrator alone."""
    tau, load = 0.1, 25.0
    cas = _plain(load_observer_tau=tau)
    t, p, fo, _ = hover_under(cas, [0.0, 0.0, -load])
    i1 = np.argmin(np.abs(t - (1.0 + tau)))
    i5 = np.argmin(np.abs(t - (1.0 + 5 * tau)))
    assert fo[i1][2] == pytest.approx(-load * (1.0 - math.exp(-1.0)), abs=1.0)
    assert fo[i5][2] == pytest.approx(-load, abs=0.5)
    assert fo[-1][2] == pytest.approx(-load, abs=0.1)
    sag = 10.0 - p[:, 2].min()
    bound = load * (tau + QuadParams().motor_time_constant + AP_DT) / (QuadParams().mass * cas.k_v[2])
    _, p0, _, _ = hover_under(_plain(), [0.0, 0.0, -load])
    sag0 = 10.0 - p0[:, 2].min()
    print(f"observer tau = {tau} s: estimate {fo[i1][2]:.2f} N at 1 tau, sag {sag:.3f} m "
          f"(bound {bound:.3f} m; integrator only: {sag0:.3f} m)")
    assert sag < bound
    assert sag < 0.2 * sag0
    # 'vertical' leaves the horizontal hint alone; 'all' estimates the horizontal force as well
    cas = _plain(load_observer_tau=tau, load_observer_axes="all")
    _, _, fo, _ = hover_under(cas, [4.0, -3.0, -load])
    assert np.allclose(fo[-1], [4.0, -3.0, -load], atol=0.3)


def test_horizontal_observer_rejects_a_slow_side_pull():
    """A side pull F sin ωt at the attach point (a gust on the vehicle, the bar's drag through
    its cable) at a period of 8 s, the band where the quads' velocity loops let the bar wander
    over the platforms (issue 14). The velocity PI alone ('vertical': the observer leaves the
    horizontal axes to the integrators) answers with a velocity error of (F/m)·|s/(s² + k_v s +
    k_vi)| at s = jω, 0.36 m/s for 8 N on the 8 kg vehicle. With 'all' the pull reaches the
    velocity loop only through the observer's lag τ, the motor lag τ_m and one update Δt in
    series: a high-pass of the force, |jωτ'/(1 + jωτ')| ≈ 0.12 of it at τ' = 0.155 s; the
    bound below allows twice that for the attitude loop's own lag."""
    F, period, T = 8.0, 8.0, 26.0
    w = 2.0 * math.pi / period
    pull = lambda t: [F * math.sin(w * (t - 1.0)), 0.0, 0.0]  # noqa: E731 - a force history
    c = QuadCascadeParams()
    amp = {}
    for axes in ("vertical", "all"):
        cas = _plain(load_observer_tau=0.1, load_observer_axes=axes, moment_feedforward=True)
        t, p, _, _ = hover_under(cas, pull, T=T)
        v = np.gradient(p[:, 0], t)
        late = t >= T - 2 * period  # two periods, after the integrators' transient
        amp[axes] = 0.5 * (v[late].max() - v[late].min())
    s = 1j * w
    pi_amp = F / QuadParams().mass * abs(s / (s * s + c.k_v[0] * s + c.k_vi[0]))
    tau_s = 0.1 + QuadParams().motor_time_constant + AP_DT
    hp = abs(s * tau_s / (1.0 + s * tau_s))
    print(f"8 N side pull at 8 s: velocity error {amp['vertical']:.3f} m/s with the PI alone (predicted "
          f"{pi_amp:.3f}), {amp['all']:.3f} m/s with the horizontal observer (bound {2 * hp * pi_amp:.3f})")
    assert amp["vertical"] == pytest.approx(pi_amp, rel=0.3)
    assert amp["all"] < 2.0 * hp * pi_amp


def test_moment_feedforward_keeps_the_attitude_under_a_side_pull():
    """A side pull F at the attach point (0.25 m below the g.c.) is a moment 0.25 F: without its
    feed-forward the attitude loop holds it on an attitude error ≈ 0.25 F / (J k_att k_rate)
    (≈ 0.07 rad for 6 N, until the rate integrator takes it), which tilts the thrust against
    the pull (the vehicle is held stiff against the cable). With the observed force's moment fed
    forward only the part the observer has not yet taken (a torque decaying with τ = 0.05 s,
    shorter than the attitude loop's ≈ 0.1 s) is left: a peak less than half, and a second after
    the pull, when the observer has converged, a small fraction of the error without it."""
    F = 6.0
    kw = dict(load_observer_tau=0.05, load_observer_axes="vertical")
    t, _, _, att0 = hover_under(_plain(**kw), [F, 0.0, 0.0], T=2.0)
    _, _, _, att1 = hover_under(_plain(moment_feedforward=True, **kw), [F, 0.0, 0.0], T=2.0)
    late = t >= 1.9
    c = _plain()
    est = 0.25 * F / (QuadParams().inertia[1] * c.k_att[1] * c.k_rate[1])
    print(f"side pull {F} N: max attitude error {att0.max():.4f} rad without, {att1.max():.4f} rad with "
          f"the moment feed-forward (estimate {est:.4f} rad)")
    assert att0.max() == pytest.approx(est, rel=0.5)
    assert att1.max() < 0.5 * att0.max()
    assert att1[late].max() < 0.25 * att0[late].max()


@pytest.mark.parametrize("moment_force", ["measured", "observed"])
def test_moment_feedforward_of_the_measured_cable_force_in_wind(moment_force):
    """Hovering under a 25 N cable load in an 8 m/s wind, the observer ('all') sees the cable
    force plus the wind's drag (2·8 + ½ρ·0.25·8² ≈ 25 N along the wind). The drag acts at the
    g.c., the cable at the hook 0.25 m below. With ``moment_force = "observed"`` the moment of
    the whole residual is fed forward: a spurious 0.25 m × 25 N ≈ 6.2 N m, of which the rate
    integrators hold at most J·rate_i_max = 1.6 N m; the rest stands on the rate and attitude
    errors, θ_e ≈ (6.2 − 1.6)/(J k_rate k_att) ≈ 0.2 rad between the target and the vehicle.
    With the measured cable force the moment is the cable's only and the error vanishes (the
    rate integrator takes what the motor lag leaves)."""
    p = QuadParams()
    rho = 1.151
    c = QuadCascadeParams(moment_force=moment_force)
    _, _, _, errs = hover_under(c, [0.0, 0.0, -25.0], t_on=0.0, T=6.0, rho=rho, yaw=0.0, wind=[8.0, 0.0, 0.0],
                                hint=True, measured=True)
    late = float(np.mean(errs[-round(1.0 / AP_DT):]))
    drag = p.drag_linear[0] * 8.0 + 0.5 * rho * p.drag_area[0] * 64.0
    J = p.inertia[1]
    spurious = max(0.0, 0.25 * drag - J * c.rate_i_max[1]) / (J * c.k_rate[1] * c.k_att[1])
    print(f"moment of the {moment_force} force: attitude error {late:.3f} rad (spurious-moment estimate {spurious:.3f})")
    if moment_force == "observed":
        assert late == pytest.approx(spurious, rel=0.35)
    else:
        assert late < 0.1 * spurious


def test_two_dof_reference_model_keeps_the_integrators_off_a_step():
    """With ``ref_tau_h`` the horizontal integrators see (lagged command − velocity): on a command
    step they wind up far less (overshoot below the plain PI's) and the step still settles."""
    p = QuadParams()
    res = {}
    for tau in (0.0, 0.8):
        q = Quad(p, rho=1.151, g=9.7917, position=[0.0, 0.0, 10.0], velocity=[0.0, 0.0, 0.0], yaw=0.7,
                 attach_offset=0.25)
        a = QuadAdaptation(_plain(ref_tau_h=tau), p, rho=1.151, g=9.7917)
        vs = []
        for _ in range(round(8.0 / AP_DT)):
            act, _ = a.update(AP_DT, np.array([0.0, 2.0, 0.0, 0.0]), q.state())
            for _ in range(round(AP_DT / UAV_DT)):
                q.step(UAV_DT, act)
            vs.append(q.state()["velocity"])
        vs = np.array(vs)
        res[tau] = (vs[:, 1].max() / 2.0 - 1.0, vs[-1])
    print(f"2 m/s step overshoot: plain PI {100 * res[0.0][0]:.1f} %, 2-DOF {100 * res[0.8][0]:.1f} %")
    assert res[0.8][0] < res[0.0][0]
    assert np.allclose(res[0.8][1], [0.0, 2.0, 0.0], atol=0.05)
