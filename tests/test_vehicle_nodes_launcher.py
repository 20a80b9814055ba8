"""vehicle-steps.toml through the real launcher (in-process lockstep engine, MCAP recorder):
the quadrotor flies the helicopter's scripted schedule with only ``uav.N.model = "quad"``
changed, and reaches 90 % of each step within 2.5 s with < 25 % overshoot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from barlift.bridges.mcapio import read_json

from .conftest import run
from .test_vehicle_nodes import _xcell_available


def _metrics(t, v, target, t_step=5.0):
    after = t > t_step + 1e-9
    v0 = v[~after][-1]
    rel = (v[after] - v0) / (target - v0)
    t90 = t[after][np.argmax(rel >= 0.9)] - t_step if np.any(rel >= 0.9) else math.inf
    return t90, max(0.0, rel.max() - 1.0)


@pytest.mark.parametrize("model", [
    "quad", pytest.param("xcell", marks=pytest.mark.skipif(not _xcell_available(), reason="X-Cell not built yet"))])
def test_vehicle_steps_through_launcher(tmp_path, model):
    over = ["uav.1.model=quad", "uav.2.model=quad"] if model == "quad" else []  # the file flies the X-Cell
    res, path = run("vehicle-steps", tmp_path, inproc=True, overrides=[*over, "run.duration=9.0"])
    assert res.ok, res.reason
    data = read_json(path, ["uav/1/state", "uav/2/state", "uav/1/attitude_target", "uav/1/cmd_vel"])
    for i, axis, target in ((1, 1, 2.0), (2, 2, 1.0)):
        msgs = data[f"uav/{i}/state"]
        assert msgs[-1]["model"] == model
        t = np.array([m["t"] for m in msgs])
        v = np.array([m["velocity"] for m in msgs])
        t90, ov = _metrics(t, v[:, axis], target)
        print(f"launcher {model} uav{i}: t90 = {t90:.2f} s, overshoot = {100 * ov:.1f} %")
        assert t90 <= 2.5 and ov < 0.25
    assert data["uav/1/cmd_vel"][-1]["velocity"] == [0.0, 2.0, 0.0]
    assert data["uav/1/attitude_target"][-1]["thrust"] > 0
