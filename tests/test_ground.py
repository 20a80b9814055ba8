"""Ground-robot models (models/ground_robot.md): MobileSim ramps, identified dynamics,
point-velocity conversion, body overlap."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from barlift.sims.ground import (
    THETA_SETS,
    IdentifiedRobot,
    MobileSimRobot,
    UgvLimits,
    UgvParams,
    make_robot,
    point_velocity_to_unicycle,
    ramp,
    rectangles_overlap,
    robots_overlap,
    unicycle_to_point_velocity,
)

DT = 0.01


def _run_speed(robot, n, u_ref, w_ref=0.0):
    us, ws = [], []
    for _ in range(n):
        robot.step(DT, u_ref, w_ref)
        us.append(robot.u)
        ws.append(robot.w)
    return np.array(us), np.array(ws)


def test_defaults_match_spec_and_notes():
    p = UgvParams()
    lim = p.limits
    assert (lim.max_speed, lim.max_yaw_rate, lim.accel, lim.decel, lim.yaw_accel, lim.yaw_decel) == (
        1.0, 1.74, 0.3, 0.6, 1.74, 1.74)
    assert p.a == 0.15 and p.platform_height == 0.4 and p.platform_size == [0.5, 0.4]
    assert p.command_hold == 0.1 and p.model == "mobilesim"
    # NOTES §4, ℓB = 2: control points 2 m apart on the circle of radius 9, heading +y
    (x1, y1, h1), (x2, y2, h2) = p.initial_poses
    assert math.hypot(x1 - x2, y1 - y2) == pytest.approx(2.0)
    assert h1 == h2 == pytest.approx(math.pi / 2)
    r = make_robot(p, p.initial_poses[0])
    assert np.allclose(r.pose(), [9.0, 1.0, math.pi / 2])


def test_mobilesim_accelerates_clamps_and_decelerates_at_the_limits():
    p = UgvParams()
    r = MobileSimRobot(p, [0.0, 0.0, 0.0])
    t = DT * np.arange(1, 501)
    # command above the maximum: ramps at exactly 0.3 m/s², clamps at 1.0 m/s
    us, _ = _run_speed(r, 500, 2.5)
    assert np.allclose(us, np.minimum(0.3 * t, 1.0), atol=1e-12)
    # travelled distance = ∫u dt exactly (ramp 1/0.3 s then cruise) along +x
    t_r = 1.0 / 0.3
    dist = 0.5 * 0.3 * t_r**2 + 1.0 * (5.0 - t_r)
    x, y, h = r.pose()
    assert x == pytest.approx(dist, abs=1e-9) and abs(y) < 1e-12 and h == 0.0
    # stop: decelerates at exactly 0.6 m/s²
    us, _ = _run_speed(r, 300, 0.0)
    assert np.allclose(us, np.maximum(1.0 - 0.6 * t[:300], 0.0), atol=1e-12)
    # slowing to a smaller positive speed also uses the deceleration
    r2 = MobileSimRobot(p, [0.0, 0.0, 0.0])
    _run_speed(r2, 400, 0.9)
    us, _ = _run_speed(r2, 100, 0.3)
    assert np.allclose(us, np.maximum(0.9 - 0.6 * t[:100], 0.3), atol=1e-12)


def test_mobilesim_reversal_decelerates_then_accelerates():
    r = MobileSimRobot(UgvParams(), [0.0, 0.0, 0.0])
    _run_speed(r, 200, 0.5)
    assert r.u == pytest.approx(0.5)
    us, _ = _run_speed(r, 400, -0.5)
    t = DT * np.arange(1, 401)
    t0 = 0.5 / 0.6  # time to stop at the deceleration
    expect = np.where(t <= t0, 0.5 - 0.6 * t, np.maximum(-0.3 * (t - t0), -0.5))
    assert np.allclose(us, expect, atol=1e-12)


def test_mobilesim_rotation_ramps_and_clamps():
    r = MobileSimRobot(UgvParams(), [0.0, 0.0, 0.0])
    _, ws = _run_speed(r, 200, 0.0, -5.0)
    t = DT * np.arange(1, 201)
    assert np.allclose(ws, np.maximum(-1.74 * t, -1.74), atol=1e-12)
    _, ws = _run_speed(r, 200, 0.0, 0.0)
    assert np.allclose(ws, np.minimum(-1.74 + 1.74 * t, 0.0), atol=1e-12)
    # heading integrates ω exactly: 0.87 (ramp up) + 1.74 (1 s at the clamp) + 0.87 (ramp down) rad
    assert r.pose()[2] == pytest.approx(math.remainder(-3.48, 2 * math.pi), abs=1e-9)


def test_mobilesim_holds_commands_for_100_ms():
    r = MobileSimRobot(UgvParams(limits=UgvLimits(enabled=False)), [0.0, 0.0, 0.0])
    seen = []
    for k in range(25):
        r.step(DT, 0.01 * k, 0.0)  # a new command every step
        seen.append(r.u)
    # latched at steps 0, 10, 20 only
    assert np.allclose(seen, [0.01 * (10 * (k // 10)) for k in range(25)])


@pytest.mark.parametrize("which", sorted(THETA_SETS))
def test_identified_time_constants_and_gains(which):
    t1, t2, t3, t4, t5, t6 = THETA_SETS[which]
    p = UgvParams(model="identified", identified_set=which, limits=UgvLimits(enabled=False))
    for axis in ("u", "w"):
        r = IdentifiedRobot(p, [0.0, 0.0, 0.0])
        ref = 0.2
        n = 400
        us, ws = _run_speed(r, n, ref if axis == "u" else 0.0, ref if axis == "w" else 0.0)
        y = us if axis == "u" else ws
        tau_expect, gain_expect = (t1 / t4, 1 / t4) if axis == "u" else (t2 / t6, 1 / t6)
        gain = y[-1] / ref
        assert gain == pytest.approx(gain_expect, rel=0.02)
        # 63.2 % rise time, linearly interpolated between samples
        tt = DT * np.arange(1, n + 1)
        target = (1 - math.exp(-1)) * y[-1]
        k = int(np.argmax(y >= target))
        tau = tt[k - 1] + (target - y[k - 1]) / (y[k] - y[k - 1]) * DT
        assert tau == pytest.approx(tau_expect, rel=0.02)
        if axis == "u":  # ω stays exactly 0; an ω step drives u only through θ3 ω²
            assert np.all(ws == 0.0)
        else:
            assert np.all(np.abs(us) <= 1.01 * abs(t3) / t4 * ws[-1] ** 2)
    if which == "martins2008":  # the figures quoted in ground_robot.md
        assert t1 / t4 == pytest.approx(0.26, abs=0.005) and t2 / t6 == pytest.approx(0.23, abs=0.005)
        assert 1 / t4 == pytest.approx(1.00, abs=0.005) and 1 / t6 == pytest.approx(0.93, abs=0.005)


def test_identified_references_are_saturated():
    r = IdentifiedRobot(UgvParams(model="identified"), [0.0, 0.0, 0.0])
    _run_speed(r, 100, 3.0, 9.0)
    assert r.u_r == pytest.approx(0.3) and r.w_r == pytest.approx(1.74)  # ramps at the accel limits
    _run_speed(r, 1000, 3.0, 0.0)
    assert r.u_r == pytest.approx(1.0)  # clamped at the max speed
    assert r.u == pytest.approx(1.0 / THETA_SETS["martins2008"][3], rel=1e-3)


@given(
    st.floats(-2, 2), st.floats(-2, 2), st.floats(-math.pi, math.pi), st.floats(0.05, 1.0)
)
def test_point_velocity_conversion_inverts_the_kinematics(vx, vy, psi, a):
    u, w = point_velocity_to_unicycle([vx, vy], psi, a)
    assert np.allclose(unicycle_to_point_velocity(u, w, psi, a), [vx, vy], atol=1e-12)


@pytest.mark.parametrize("model", ["mobilesim", "identified"])
@pytest.mark.parametrize("v", [(0.3, 0.4), (-0.5, 0.0), (0.05, -0.8)])
def test_constant_point_velocity_command_moves_the_control_point_along_it(model, v):
    p = UgvParams(model=model)
    r = make_robot(p, [9.0, 1.0, math.pi / 2])
    v = np.array(v)
    n = 3000  # the identified model needs ~18 s to turn around for the near-reverse command
    pts = np.empty((n, 2))
    for k in range(n):
        u, w = point_velocity_to_unicycle(v, r.psi, p.a)
        r.step(DT, u, w)
        pts[k] = r.pose()[:2]
    # after the transient: 1 s finite differences over the last 5 s, and the reported velocity
    for k in range(n - 500, n, 100):
        fd = (pts[k] - pts[k - 100]) / 1.0
        assert np.linalg.norm(fd - v) < 0.01
    assert np.linalg.norm(r.point_velocity() - v) < 0.01
    assert abs(math.remainder(r.psi - math.atan2(v[1], v[0]), 2 * math.pi)) < 0.02


def test_ramp_mean_is_the_exact_integral():
    v, mean = ramp(0.0, 1.0, 0.3, 0.6, 1.0)
    assert v == pytest.approx(0.3) and mean == pytest.approx(0.15)
    v, mean = ramp(0.1, -0.1, 1.0, 1.0, 0.3)  # through zero: 0.1 s down to 0, 0.1 s to −0.1, hold
    assert v == pytest.approx(-0.1) and mean * 0.3 == pytest.approx(0.005 - 0.005 - 0.01)


def test_rectangle_overlap_side_by_side_and_rotated():
    L, W = 0.511, 0.40
    assert rectangles_overlap([0, 0], 0.0, [0, 0.39], 0.0, L, W)
    assert not rectangles_overlap([0, 0], 0.0, [0, 0.41], 0.0, L, W)
    # rotated 45°: the corner reaches (hypot(L, W)/2) from the centre along its diagonal
    diag = 0.5 * math.hypot(L, W)
    ang = math.atan2(W, L)
    c = np.array([math.cos(ang), math.sin(ang)])
    # the second rectangle's corner tip touches the first's corner along the same diagonal line
    assert rectangles_overlap([0, 0], 0.0, 2 * diag * c * 0.999, 0.0, L, W)
    assert not rectangles_overlap([0, 0], 0.0, 2 * diag * c * 1.001, 0.0, L, W)
    # the second turned 90°: x half-extents L/2 and W/2 meet at 0.4555 m
    assert not rectangles_overlap([0, 0], 0.0, [0.4561, 0.0], math.pi / 2, L, W)
    assert rectangles_overlap([0, 0], 0.0, [0.4551, 0.0], math.pi / 2, L, W)


def test_robot_overlap_uses_the_body_offset():
    p = UgvParams()
    front = 0.511 / 2 - 0.045  # body front ahead of the axle centre
    back = 0.511 / 2 + 0.045
    a = p.a

    def pair(d, h2):
        # axle centres at (0, 0) heading +x and (d, 0) with heading h2; poses are control points
        r1 = make_robot(p, [a, 0.0, 0.0])
        r2 = make_robot(p, [d + a * math.cos(h2), a * math.sin(h2), h2])
        return robots_overlap(r1, r2)

    assert pair(2 * front - 0.005, math.pi) and not pair(2 * front + 0.005, math.pi)  # nose to nose
    assert pair(front + back - 0.005, 0.0) and not pair(front + back + 0.005, 0.0)  # nose to tail
    assert pair(-(2 * back - 0.005), math.pi) and not pair(-(2 * back + 0.005), math.pi)  # tail to tail
    defaults = [make_robot(p, q) for q in p.initial_poses]
    assert not robots_overlap(*defaults)


def test_list_paths_equal_the_array_paths():
    """The ugvs node's float paths (``point_velocity_list``, the body centre of the overlap
    test) give the numbers of ``point_velocity`` and ``body``."""
    rng = np.random.default_rng(4)
    p = UgvParams()
    for _ in range(200):
        r = make_robot(p, [rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-4, 4)])
        r.u, r.w = rng.uniform(-1, 1), rng.uniform(-2, 2)
        assert np.asarray(r.point_velocity_list()).tobytes() == r.point_velocity().tobytes()
        c, h = r.body()
        assert np.asarray(r._body_center()).tobytes() == c.tobytes() and h == r.psi
