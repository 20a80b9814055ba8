"""X-Cell model + adaptation stage in closed loop, direct calls (no bus): issue 4 acceptance.

From hover: 2 m/s steps north (+y ENU) and east (+x ENU) and a 1 m/s climb reach 90 % within
2.5 s with overshoot < 25 %, with and without a constant 25 N downward load at the attachment
point; in a steady 5.5 m/s wind, station keeping drifts < 0.1 m/s. Model exchange 1 ms,
controller every 5 ms (its default period), paper scenario air density and gravity."""

import math

import numpy as np
import pytest

from barlift.controller.adaptation_xcell import XCellAdaptation, XCellCascadeParams
from barlift.sims import frames
from barlift.sims.xcell import XCell, XCellParams

#: the plain cascade (the stage's own behaviour, the figures of its docstring): the slung-load
#: options, on in the typed defaults (README "Terms beyond the paper's law"), off unless a test
#: sets them
_PLAIN = dict(ref_frame="world", load_hint="world", load_observer_tau=0.0)


def _plain(**kw) -> XCellCascadeParams:
    return XCellCascadeParams(**{**_PLAIN, **kw})

RHO, G = 1.151, 9.7917
DT = 0.001
T_STEP = 5.0  # s of settling (load transient) before the step


def fly(cmd_of_t, duration, *, load=0.0, wind=(0.0, 0.0, 0.0), yaw=0.0, tail="linear", hint=False):
    """Closed loop; returns (t, velocity ENU, yaw, rotor speed, last attitude target)."""
    p = XCellParams(tail_rotor=tail)
    heli = XCell(p, rho=RHO, g=G, position=[0.0, 0.0, 10.0], velocity=[0.0, 0.0, 0.0], yaw=yaw,
                 attach_offset=0.25)
    cas = _plain()
    ap = XCellAdaptation(cas, p, rho=RHO, g=G)
    f = np.array([0.0, 0.0, -load])
    w = np.asarray(wind, float)
    every = int(round(cas.period / DT))
    n = int(round(duration / DT))
    ts, vs, yaws, oms = np.empty(n), np.empty((n, 3)), np.empty(n), np.empty(n)
    act = tgt = None
    for k in range(n):
        t = k * DT
        st = heli.state()
        if k % every == 0:
            act, tgt = ap.update(cas.period, cmd_of_t(t), st, f_ext=f if hint else None)
        heli.step(DT, act, f, w)
        ts[k], vs[k], yaws[k], oms[k] = t, st["velocity"], st["yaw"], st["rotor_speed"]
    return ts, vs, yaws, oms, tgt


def step_metrics(t, y, amp):
    m = t >= T_STEP
    tt, yy = t[m] - T_STEP, y[m] / amp
    above = np.nonzero(yy >= 0.9)[0]
    rise = tt[above[0]] if above.size else math.inf
    return rise, yy.max() - 1.0


CASES = [("north", 1, 2.0), ("east", 0, 2.0), ("climb", 2, 1.0)]


@pytest.mark.parametrize("load", [0.0, 25.0], ids=["no-load", "25N-load"])
@pytest.mark.parametrize("name,axis,amp", CASES, ids=[c[0] for c in CASES])
def test_velocity_step(name, axis, amp, load):
    def cmd(t):
        c = np.zeros(4)
        if t >= T_STEP:
            c[axis] = amp
        return c

    t, v, yaw, om, _ = fly(cmd, T_STEP + 5.0, load=load)
    rise, over = step_metrics(t, v[:, axis], amp)
    assert rise < 2.5, f"{name}: 90 % after {rise:.2f} s"
    assert over < 0.25, f"{name}: overshoot {100 * over:.1f} %"
    # settled on the command at the end, other axes small throughout the step
    end = t >= t[-1] - 1.0
    assert np.all(np.abs(v[end, axis] - amp) < 0.1 * amp)
    others = [i for i in range(3) if i != axis]
    assert np.max(np.abs(v[t >= T_STEP][:, others])) < 0.3
    assert np.max(np.abs(np.unwrap(yaw))) < math.radians(15)
    # governor: the rotor speed is back near Ω_nom at the end (climb droops it most)
    assert abs(om[-1] - XCellParams().omega_nom) < 0.5


def test_north_step_nonlinear_tail_rotor():
    def cmd(t):
        return np.array([0.0, 2.0 if t >= T_STEP else 0.0, 0.0, 0.0])

    t, v, _, _, _ = fly(cmd, T_STEP + 4.0, tail="nonlinear")
    rise, over = step_metrics(t, v[:, 1], 2.0)
    assert rise < 2.5 and over < 0.25


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2], ids=["tail-wind", "cross-wind"])
def test_station_keeping_in_steady_wind(yaw):
    """5.5 m/s wind toward +x (paper); after the onset transient the drift is < 0.1 m/s."""
    t, v, _, _, tgt = fly(lambda t: np.zeros(4), 12.0, wind=(5.5, 0.0, 0.0), yaw=yaw)
    late = t >= 8.0
    assert np.max(np.linalg.norm(v[late], axis=1)) < 0.1
    # the attitude target leans into the wind: thrust axis tilted toward −x ENU relative to the
    # calm-air hover attitude (which hangs right side down)
    calm = XCell(XCellParams(), rho=RHO, g=G, position=[0, 0, 10], velocity=[0, 0, 0], yaw=yaw, attach_offset=0.25)
    R0 = frames.quat_to_matrix(calm.state()["quaternion"])
    R = frames.quat_to_matrix(tgt["quaternion"])
    assert R[0, 2] < R0[0, 2] - 0.02


def test_attitude_target_and_outputs_at_hover():
    p = XCellParams()
    heli = XCell(p, rho=RHO, g=G, position=[0, 0, 10], velocity=[0, 0, 0], yaw=0.7, attach_offset=0.25)
    ap = XCellAdaptation(_plain(), p, rho=RHO, g=G)
    act, tgt = ap.update(0.005, np.array([0.0, 0.0, 0.0, 0.2]), heli.state())
    assert set(act) >= {"collective", "lon", "lat", "pedal", "throttle"}
    tp = heli.trim_point
    assert act["collective"] == pytest.approx(tp["collective"], abs=1e-3)
    assert act["lat"] == pytest.approx(tp["lat"], abs=1e-3)
    assert act["pedal"] < tp["pedal"]  # positive ENU yaw rate = counter-clockwise = nose left
    q = np.array(tgt["quaternion"])
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
    assert frames.yaw_of_quaternion(q) == pytest.approx(0.7 + 0.2 * 0.005, abs=1e-6)
    assert tgt["yaw_rate"] == pytest.approx(0.2 + _plain().k_psi * 0.2 * 0.005, abs=1e-9)
    assert tgt["thrust"] == pytest.approx(tp["thrust"], rel=0.01)
    with pytest.raises(ValueError, match="cmd"):
        ap.update(0.005, np.zeros(3), heli.state())


def test_yaw_rate_command_is_followed():
    t, v, yaw, _, _ = fly(lambda t: np.array([0.0, 0.0, 0.0, 0.5 if t >= 1.0 else 0.0]), 5.0)
    rate = np.gradient(np.unwrap(yaw), t)
    assert np.mean(rate[t >= 3.5]) == pytest.approx(0.5, abs=0.02)
    assert np.max(np.linalg.norm(v, axis=1)) < 0.3


def test_load_hint_reduces_the_load_transient():
    """With the optional f_ext feed-forward hint the 25 N load barely disturbs the hover."""
    zero = lambda t: np.zeros(4)  # noqa: E731
    _, v0, _, _, _ = fly(zero, 3.0, load=25.0)
    _, v1, _, _, _ = fly(zero, 3.0, load=25.0, hint=True)
    assert np.max(np.abs(v1[:, 2])) < 0.3 * np.max(np.abs(v0[:, 2]))


# --- coordinated turn, load hint and load observer (issue 7: landing on the robots' circle) -----
V_TURN, W_TURN = 0.5, 0.5 / 9.0  # the robots' circle: 0.5 m/s on R = 9 m
PULL = np.array([-9.7, 0.0, -24.5])  # cable pull in the heading frame (fwd, left, up), N: landing
HINT_H = 6.1  # the t = 0 hint's horizontal part, N, backward at the initial heading (paper.toml)


def turn(cascade: XCellCascadeParams, *, hint: bool, duration=35.0, psi0=math.pi / 2):
    """From hover, a 0.5 m/s velocity command turning at ω = v/R with yaw rate ω (the landing on
    the 9 m circle), a cable pull fixed in the heading frame; optional world-fixed t = 0 hint.
    Returns the command-minus-velocity error (along-track, toward the centre) over the last 10 s."""
    p = XCellParams()
    heli = XCell(p, rho=RHO, g=G, position=[0.0, 0.0, 10.0], velocity=[0.0, 0.0, 0.0], yaw=psi0, attach_offset=0.25)
    ap = XCellAdaptation(cascade, p, rho=RHO, g=G)
    h = np.array([-HINT_H * math.cos(psi0), -HINT_H * math.sin(psi0), PULL[2]]) if hint else None
    every = int(round(cascade.period / DT))
    act, errs = None, []
    for k in range(int(round(duration / DT))):
        t = k * DT
        st = heli.state()
        th = psi0 + W_TURN * max(t - 5.0, 0.0)
        cmd = np.array([V_TURN * math.cos(th), V_TURN * math.sin(th), 0.0, W_TURN]) if t >= 5.0 else np.zeros(4)
        psi = st["yaw"]
        f = np.array([PULL[0] * math.cos(psi) - PULL[1] * math.sin(psi),
                      PULL[0] * math.sin(psi) + PULL[1] * math.cos(psi), PULL[2]])
        if k % every == 0:
            act, _ = ap.update(cascade.period, cmd, st, f_ext=h)
        heli.step(DT, act, f, np.zeros(3))
        if t >= duration - 10.0:
            tan, nrm = np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
            e = cmd[:2] - np.asarray(st["velocity"][:2])
            errs.append((e @ tan, e @ nrm))
    return np.array(errs)


def test_turn_lag_of_the_world_frame_reference_model():
    """Filtered in NED, the reference model of a command turning with the vehicle lags by
    ref_tau_h·ω: the integrators hold the velocity ≈ ref_tau_h·ω·v short toward the centre."""
    cas = _plain(ref_frame="world")
    e = turn(cas, hint=False)
    lag = cas.ref_tau_h * W_TURN * V_TURN  # 0.022 m/s
    assert np.mean(e[:, 1]) == pytest.approx(lag, rel=0.1)
    assert np.max(np.abs(e[:, 0])) < 0.2 * lag


def test_turn_world_fixed_hint_error():
    """A world-fixed horizontal hint rotates in the loops' frame at ω: the PI velocity loop
    follows that tilt disturbance of amplitude H/T with the error (H/T)/|k_u + k_ui/(jω)|."""
    cas = _plain(ref_frame="heading", load_hint="world")
    e = turn(cas, hint=True)
    T = XCellParams().mass * G - PULL[2]
    expect = (HINT_H / T) / abs(complex(cas.k_u, -cas.k_ui / W_TURN))  # ≈ 0.064 m/s
    assert np.mean(np.hypot(e[:, 0], e[:, 1])) == pytest.approx(expect, rel=0.1)


def test_turn_heading_frame_reference_and_hint():
    """ref_frame = load_hint = "heading": the command and the hint are constant in the loops' frame,
    so the turn is flown without a steady velocity error (< 10 % of the world-frame lag)."""
    cas = _plain(ref_frame="heading", load_hint="heading")
    e = turn(cas, hint=True)
    assert np.max(np.hypot(e[:, 0], e[:, 1])) < 0.1 * cas.ref_tau_h * W_TURN * V_TURN


K_CABLE = 1000.0  # N/m: series stiffness of a 40-link cable of 40000 N/m links


def set_down(cascade: XCellCascadeParams, duration=14.0, t0=8.0, v=0.05):
    """Hover with a 24.5 N load hanging on a cable of stiffness K_CABLE (hint = the load); from
    t0 the load rests on a platform (tension 24.5 + K_CABLE·(z − z(t0)), ≥ 0) and the vehicle is
    commanded down at v. Returns (t, tension)."""
    p = XCellParams()
    heli = XCell(p, rho=RHO, g=G, position=[0.0, 0.0, 10.0], velocity=[0.0, 0.0, 0.0], yaw=0.0, attach_offset=0.25)
    ap = XCellAdaptation(cascade, p, rho=RHO, g=G)
    hint = np.array([0.0, 0.0, -24.5])
    every = int(round(cascade.period / DT))
    act, z0, ts, fs = None, None, [], []
    for k in range(int(round(duration / DT))):
        t = k * DT
        st = heli.state()
        if t >= t0 and z0 is None:
            z0 = st["position"][2]
        load = 24.5 if z0 is None else float(np.clip(24.5 + K_CABLE * (st["position"][2] - z0), 0.0, 24.5))
        if k % every == 0:
            act, _ = ap.update(cascade.period, np.array([0.0, 0.0, -v if t >= t0 else 0.0, 0.0]), st, f_ext=hint)
        heli.step(DT, act, np.array([0.0, 0.0, -load]), np.zeros(3))
        ts.append(t)
        fs.append(load)
    return np.array(ts), np.array(fs)


def test_load_observer_sets_a_load_down():
    """Setting a slung load down on a stiff cable: with the collective integrator alone the vehicle
    descends at ≈ v·I/(I + k_c) (I = k_wi ∂T/∂col ≈ 33 N/m), the cable unloads at ≈ 1.6 N/s and
    still carries more than half the load 5 s after the start; the load observer takes the
    weight change as it comes, so the cable is slack within the observer lag + 24.5 N/(k_c v)."""
    t, f0 = set_down(_plain())
    t, f1 = set_down(_plain(load_observer_tau=0.3))
    at = np.searchsorted(t, 8.0 + 5.0)
    assert f0[at] > 0.5 * 24.5
    assert f1[at] < 0.1 * 24.5


@pytest.mark.parametrize("name,axis,amp", CASES, ids=[c[0] for c in CASES])
def test_velocity_step_with_load_observer(name, axis, amp):
    """The observer keeps the issue 4 step responses (with the 25 N load and its hint)."""
    cas = _plain(load_observer_tau=0.3)
    p = XCellParams()
    heli = XCell(p, rho=RHO, g=G, position=[0.0, 0.0, 10.0], velocity=[0.0, 0.0, 0.0], yaw=0.0, attach_offset=0.25)
    ap = XCellAdaptation(cas, p, rho=RHO, g=G)
    f = np.array([0.0, 0.0, -25.0])
    every = int(round(cas.period / DT))
    n = int(round((T_STEP + 5.0) / DT))
    ts, vs = np.empty(n), np.empty(n)
    act = None
    for k in range(n):
        t = k * DT
        st = heli.state()
        c = np.zeros(4)
        if t >= T_STEP:
            c[axis] = amp
        if k % every == 0:
            act, _ = ap.update(cas.period, c, st, f_ext=f)
        heli.step(DT, act, f, np.zeros(3))
        ts[k], vs[k] = t, st["velocity"][axis]
    rise, over = step_metrics(ts, vs, amp)
    assert rise < 2.5 and over < 0.25, (rise, over)
    assert abs(vs[-1] - amp) < 0.1 * amp


def test_update_paths_equal_the_compiled_cascade():
    """``update`` and ``update_vector`` (inputs packed into one array) give the numbers of the
    compiled cascade called with its seven input arrays, outputs and states bit for bit."""
    import copy

    from barlift.controller import adaptation_xcell as AX

    cas = _plain(ref_frame="heading", load_hint="heading", load_observer_tau=0.3, k_acc_ff=0.5)
    a = XCellAdaptation(cas, XCellParams(), rho=RHO, g=G)
    b, c = copy.deepcopy(a), copy.deepcopy(a)
    rng = np.random.default_rng(2)
    out = np.empty(11)
    for k in range(200):
        cmd = list(rng.normal(size=4) * [2.0, 2.0, 0.5, 0.3])
        q = rng.normal(size=4)
        st = {"velocity": list(rng.normal(size=3)), "quaternion": list(q / np.linalg.norm(q)),
              "angular_velocity": list(rng.normal(size=3) * 0.3),
              "acceleration": None if k % 5 == 0 else list(rng.normal(size=3))}
        f = None if k % 7 == 0 else list(rng.normal(size=3) * [2.0, 2.0, 5.0] + [0.0, 0.0, -25.0])
        w = None if k % 2 else list(rng.normal(size=3))
        z3 = np.zeros(3)
        arr = [np.asarray(x, dtype=float) if x is not None else z3 for x in (st["acceleration"], f, w)]
        AX._cascade(a._P, a._tbl, a.S, 0.005, np.asarray(cmd, dtype=float), np.asarray(st["velocity"]),
                    np.asarray(st["quaternion"]), np.asarray(st["angular_velocity"]), arr[0],
                    st["acceleration"] is not None, arr[1], f is not None, arr[2], w is not None, out)
        act, tgt = b.update(0.005, cmd, st, f_ext=f, wind=w)
        vec = c.update_vector(0.005, cmd, st["velocity"], st["quaternion"], st["angular_velocity"],
                              st["acceleration"], f, w)
        ref = out.tolist()
        assert np.asarray(vec).tobytes() == out.tobytes() and [act[k] for k in c.vector_fields] == ref[:5]
        assert tgt["quaternion"] == ref[5:9] and [tgt["yaw_rate"], tgt["thrust"]] == ref[9:]
        assert a.S.tobytes() == b.S.tobytes() == c.S.tobytes()
    with pytest.raises(ValueError, match="cmd"):
        c.update_vector(0.005, [0.0, math.nan, 0.0, 0.0], [0.0] * 3, [1.0, 0.0, 0.0, 0.0], [0.0] * 3)
    with pytest.raises(ValueError, match="cmd"):
        c.update(0.005, [0.0, 0.0, 0.0], {"velocity": [0.0] * 3, "quaternion": [1.0, 0, 0, 0],
                                           "angular_velocity": [0.0] * 3})
