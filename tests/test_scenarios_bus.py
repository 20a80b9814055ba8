"""Bundled scenarios through the real bus (lockstep, one process per node, Zenoh, MCAP).

- ``pendulum``: two kinematic UAVs hold still; the bar released at α0 = 0.05 rad swings
  sideways; the recorded ``payload/state.alpha`` oscillates at the lateral pendulum period
  derived in tests/test_payload.py (within 2 %).
- ``vehicle-steps``: the scripted command source flies both X-Cells without payload; a 2 m/s
  north step and a 1 m/s climb step reach 90 % within 2.5 s with overshoot < 25 %, through
  the bus, and the quadrotor flies the same schedule with only ``model = "quad"`` changed.
"""

from __future__ import annotations

import numpy as np
import pytest

from barlift.bridges.mcapio import read_json
from tests.conftest import run
from tests.test_payload import make, pendulum_period, upward_crossings


def test_pendulum_scenario_swings_at_the_pendulum_period(tmp_path):
    res, path = run("pendulum", tmp_path)
    assert res.ok, res.reason
    rec = read_json(path, ["payload/state", "uav/1/state"])
    st = rec["payload/state"]
    t = np.array([m["t"] for m in st])
    alpha = np.array([m["alpha"] for m in st])
    assert t[-1] == pytest.approx(20.0)
    assert alpha[0] == pytest.approx(0.05, abs=1e-6)
    # UAVs held still (kinematic, no command)
    p = np.array([m["position"] for m in rec["uav/1/state"]])
    assert np.ptp(p, axis=0).max() == 0.0
    tc = upward_crossings(t, alpha)
    assert len(tc) >= 4
    hang = make()
    hang.reset(np.array([[12.0, -2.0, 14.0 + np.sqrt(15.0)], [12.0, 2.0, 14.0 + np.sqrt(15.0)]]), shape="static")
    T_derived, _ = pendulum_period(hang, 0.05)
    assert float(np.mean(np.diff(tc))) == pytest.approx(T_derived, rel=0.02)
    # lightly damped: the amplitude after ~5 periods is still most of the initial one
    assert 0.8 * 0.05 < np.abs(alpha[t > 15]).max() <= 0.05 + 1e-6


def _step_metrics(t, v, t0, amp):
    after = t >= t0
    y = v[after] / amp
    tt = t[after] - t0
    rise = tt[np.argmax(y >= 0.9)]
    return rise, y.max() - 1.0


@pytest.mark.parametrize("model", ["xcell", "quad"])
def test_vehicle_steps_through_the_bus(tmp_path, model):
    ov = [] if model == "xcell" else ['uav.1.model="quad"', 'uav.2.model="quad"']
    res, path = run("vehicle-steps", tmp_path, overrides=ov)
    assert res.ok, res.reason
    rec = read_json(path, ["uav/1/state", "uav/2/state"])
    for idx, axis, amp in ((1, 1, 2.0), (2, 2, 1.0)):
        st = rec[f"uav/{idx}/state"]
        t = np.array([m["t"] for m in st])
        v = np.array([m["velocity"] for m in st])
        assert np.abs(v[t < 5.0]).max() < 0.1  # hovering before the step
        rise, over = _step_metrics(t, v[:, axis], 5.0, amp)
        assert rise < 2.5, f"uav{idx} ({model}): 90 % after {rise:.2f} s"
        assert over < 0.25, f"uav{idx} ({model}): overshoot {100 * over:.1f} %"
        assert abs(v[-1, axis] - amp) < 0.1 * amp
