"""Touchdown in turbulence through the in-process engine (issue 14): the real lumped-mass
payload with its contact and friction, the X-Cell helicopters and their adaptation stages,
the MobileSim robots on the paper's circle at 0.5 m/s, Dryden turbulence σ = 1 m/s on every
axis for the whole run.

The landing starts at once (bar 1.75 m above the platforms over the robots' start); the guard
holds the bar above the clearance height until it is aligned, the touchdown hands the weight
over, and the settle holds for the 10 s the run goes on after it. Asserted from the recording
(bridges/report.py): outcome ``completed`` (no ``settle_lost``), the bar never on the ground nor
in a robot's body, carried without slipping on the platforms (bar–robots' midpoint x-y offset
changes by less than 5 cm after settling: the platforms are 0.5 × 0.4 m), each end carrying
≥ 40 % of the weight from settling to the end.
"""

from __future__ import annotations

import math

import numpy as np

from barlift.bridges.mcapio import read_json
from barlift.bridges.report import compute_metrics
from tests.conftest import run

Z_UAV = 0.4 + 1.75 + math.sqrt(15.0) + 0.25  # bar 1.75 m above h_r in its static hang (d = 4 m)

TURBULENT_TOUCHDOWN = f"""
base = "paper"
[run]
duration = 60.0
stop_after_settled = 10.0
seed = 3
[uav.1]
position = [9.0, 2.0, {Z_UAV}]
yaw = 1.5707963267948966
[uav.2]
position = [9.0, -2.0, {Z_UAV}]
yaw = 1.5707963267948966
[controller.trajectory]
kind = "line"
center = [9.0, 0.0, 2.15]
drift = [0.0, 0.0, 0.0]
heading = 1.5707963267948966
[env]
obstacles = []
[env.wind]
segments = []
[env.turbulence]
enabled = true
sigma = [1.0, 1.0, 1.0]
"""


def test_touchdown_in_turbulence_settles_without_dragging(tmp_path):
    res, path = run(TURBULENT_TOUCHDOWN, tmp_path, name="turbulent", inproc=True)
    assert res.outcome == "completed", res.outcome_reason
    m = compute_metrics(path)
    assert m["settled_time"] is not None and m["duration"] >= m["settled_time"] + 10.0 - 1e-6
    assert m["bar_ground_contacts"] == 0 and m["bar_body_contacts"] == 0
    assert m["settled_slip_xy"] < 0.05, m["settled_slip_xy"]
    assert m["final_bar_error_xy"] < 0.10
    ps = read_json(path, ["payload/state"])["payload/state"]
    t = np.array([p["t"] for p in ps])
    cf = np.array([p["contact_force"] for p in ps])
    after = t >= m["settled_time"]
    assert cf[after].min() >= 0.4 * 4.75 * 9.7917 * 0.98, cf[after].min()  # 40 % of m_B g (2 % sampling)
