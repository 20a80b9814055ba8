"""Kinematic UAV (sims/kinematic.py): integrates its velocity command exactly, holds still
without one, reports the level attitude and the attachment point below the g.c."""

from __future__ import annotations

import math

import numpy as np
import pytest

from barlift.sims.frames import quat_to_matrix
from barlift.sims.kinematic import Kinematic


def make(**kw):
    args = dict(position=[1.0, 2.0, 10.0], velocity=[0.0, 0.0, 0.0], yaw=0.2, attach_offset=0.25)
    args.update(kw)
    return Kinematic(None, rho=1.151, g=9.7917, **args)


def test_integrates_command_exactly():
    k = make()
    v = [0.3, -1.2, 0.7]
    n, dt = 1000, 0.001
    for _ in range(n):
        k.step(dt, {"velocity": v, "yaw_rate": 0.5})
    s = k.state()
    assert np.allclose(s["position"], np.array([1.0, 2.0, 10.0]) + np.array(v) * n * dt, rtol=0, atol=1e-12)
    assert s["yaw"] == pytest.approx(0.2 + 0.5 * n * dt, abs=1e-12)
    assert s["velocity"] == v
    assert s["angular_velocity"] == [0.0, 0.0, 0.5]
    assert s["acceleration"] == [0.0, 0.0, 0.0]
    R = quat_to_matrix(s["quaternion"])
    assert R[2, 2] == pytest.approx(1.0)
    assert math.atan2(R[1, 0], R[0, 0]) == pytest.approx(s["yaw"])
    assert np.allclose(s["attach_point"], np.array(s["position"]) - [0, 0, 0.25], atol=1e-15)
    assert s["attach_velocity"] == v


def test_piecewise_command_and_hold():
    k = make()
    p0 = np.array(k.state()["position"])
    k.step(0.5, {"velocity": [2.0, 0.0, 0.0], "yaw_rate": 0.0})
    k.step(0.25, {"velocity": [0.0, -4.0, 1.0], "yaw_rate": 0.0})
    expect = p0 + [1.0, -1.0, 0.25]
    assert np.allclose(k.state()["position"], expect, atol=1e-14)
    for _ in range(10):
        k.step(0.1, None)  # no command: hold still
    k.step(0.1, {})
    assert np.allclose(k.state()["position"], expect, atol=1e-14)
    assert k.state()["velocity"] == [0.0, 0.0, 0.0]


def test_forces_and_wind_have_no_effect_and_yaw_wraps():
    k = make(yaw=3.1)
    k.step(0.1, {"velocity": [0, 0, 0], "yaw_rate": 1.0}, np.array([0, 0, -1e4]), np.array([20.0, 0, 0]))
    s = k.state()
    assert np.allclose(s["position"], [1.0, 2.0, 10.0])
    assert s["yaw"] == pytest.approx(3.2 - 2 * math.pi)


def test_bad_command():
    with pytest.raises(ValueError, match="velocity command"):
        make().step(0.01, {"velocity": [1.0, 2.0]})
