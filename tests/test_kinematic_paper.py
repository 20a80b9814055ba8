"""The paper's mission through the bus with kinematic UAVs (issue 6, last acceptance bullet).

``barlift run paper --set uav.1.model=kinematic --set uav.2.model=kinematic``: the real payload
(2 × 40 lumped masses + bar) and ground-robot nodes, UAVs that integrate their velocity command
exactly (the autopilot nodes drop out), lockstep, one process per node over Zenoh. Scored from
the recording with ``barlift.bridges.report.compute_metrics``: V < 0.1 through both obstacle
encounters, d in [3, 5] m, the switch to landing within 5 s of 134.1 s, the stage reaching
``settled``.

Why it needs the anti-sway term (``controller.sway_damping``, scenarios/paper.toml): with UAVs
that track their command, the bar rows' feedback of the measured bar takes k/2 of damping from
every oscillation of the bar on its cables (k the row's slope). The short in-process runs below
measure it on the lumped-mass payload: the bar's lateral swing under UAVs holding still decays
at its own rate σ0 (≈ 0.007/s, `pendulum`); under the formation controller without the term it
grows at k/2 − σ0; with the term it decays at ≈ (c − k)/2.
"""

from __future__ import annotations

import numpy as np
import pytest

from barlift.bridges.mcapio import read_json
from barlift.bridges.report import compute_metrics
from barlift.controller.formation import ControllerParams
from tests.conftest import run

KINEMATIC = ["uav.1.model=kinematic", "uav.2.model=kinematic"]


@pytest.fixture(scope="module")
def kinematic_paper(tmp_path_factory):
    res, path = run("paper", tmp_path_factory.mktemp("kinematic_paper"), name="kinematic", overrides=KINEMATIC)
    assert res.ok, res.reason
    return compute_metrics(path), path


def test_kinematic_paper_meets_the_issue_bounds(kinematic_paper):
    m, _ = kinematic_paper
    assert m["V_max"] < 0.1
    windows = m["avoidance_windows"]
    assert any(a < 12.0 and b > 7.0 for a, b in windows), windows  # the moving obstacle
    assert any(a < 49.0 and b > 41.0 for a, b in windows), windows  # the static one
    assert m["d_band_fraction"] == 1.0 and m["d_nav_min"] >= 3.0 and m["d_nav_max"] <= 5.0
    assert m["stage_switch_time"] == pytest.approx(134.1, abs=5.0)
    assert m["settled_time"] is not None and m["final_stage"] == "settled"
    # the bar rests on the platforms, set down within the touchdown tolerance (10 cm) of the
    # robots' midpoint and carried there (a few cm of play on the platforms)
    assert abs(m["final_bar_error_z"]) < 0.01
    assert m["final_bar_error_xy"] < 0.15
    # the bar follows its reference and yaw (before: 0.73 rad RMS, the bar turned 90° off)
    assert m["bar_yaw_rms"] < 0.05


def test_kinematic_paper_cables_stay_taut_and_calm(kinematic_paper):
    """Away from the avoidance windows (where V's cut-off at ς switches the avoidance task on and
    off: velocity steps of up to 1.5 m/s that the kinematic UAVs follow exactly, exciting the
    ≈ 3 Hz bounce of the bar on its elastic cables), the top-link forces hold their static
    ≈ 25 N (before: slack and −60…−500 N spikes all along)."""
    _, path = kinematic_paper
    ps = read_json(path, ["payload/state"])["payload/state"]
    t = np.array([p["t"] for p in ps])
    fz = np.array([[p["cable_force"][0][2], p["cable_force"][1][2]] for p in ps])
    for a, b in ((20.0, 40.0), (60.0, 130.0), (140.0, 160.0)):
        w = (t >= a) & (t < b)
        assert fz[w].max() < -10.0, (a, b)  # never slack
        for s in np.arange(a, b, 10.0):
            ww = (t >= s) & (t < s + 10.0)
            assert fz[ww].std(axis=0).max() < 2.0, (s, fz[ww].std(axis=0))


# --- the cause, measured on the lumped-mass payload (in-process, short) -----------------------
HOVER = """
base = "paper"
[run]
duration = 22.0
[uav.1]
model = "kinematic"
[uav.2]
model = "kinematic"
[controller.trajectory]
kind = "line"
center = [12.0, 0.0, 14.0]
drift = [0.0, 0.0, 0.0]
heading = -1.5707963267948966
[env]
obstacles = []
[env.wind]
segments = []
[payload]
initial_alpha = 0.02
"""


def _swing_rate(path, t0=2.0, t1=20.0) -> float:
    """Decay rate σ (1/s, < 0: growth) of the peaks of payload/state α, one per half period."""
    ps = read_json(path, ["payload/state"])["payload/state"]
    t = np.array([p["t"] for p in ps])
    a = np.array([p["alpha"] for p in ps])
    peaks = []
    for s in np.arange(t0, t1, 2.0):
        m = (t >= s) & (t < s + 2.0)
        i = int(np.argmax(np.abs(a[m])))
        peaks.append((t[m][i], abs(a[m][i])))
    tp, ap = np.array(peaks).T
    return float(-np.polyfit(tp, np.log(ap), 1)[0])


def test_measured_bar_feedback_undamps_the_swing_anti_sway_restores_it(tmp_path):
    res, pend = run("pendulum", tmp_path, name="pendulum", overrides=["run.duration=22.0"], inproc=True)
    assert res.ok, res.reason
    sigma0 = _swing_rate(pend)
    assert 0.0 < sigma0 < 0.02  # the payload alone: a lightly damped pendulum
    p = ControllerParams()
    k = p.k_lx[0] * p.k_lx[1]
    res, off = run(HOVER, tmp_path, name="off", overrides=["controller.sway_damping=[0.0, 0.0, 0.0, 0.0, 0.0]"],
                   inproc=True)
    assert res.ok, res.reason
    assert _swing_rate(off) == pytest.approx(sigma0 - k / 2, rel=0.2)
    res, on = run(HOVER, tmp_path, name="on", inproc=True)  # the paper's anti-sway (c = 1/s)
    assert res.ok, res.reason
    assert _swing_rate(on, 0.5, 8.0) == pytest.approx(sigma0 + (1.0 - k) / 2, rel=0.25)
