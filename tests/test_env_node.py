"""EnvNode driven in a loop through initial()/step(): wind and obstacle samples."""

import math

import numpy as np

from barlift.bus.messages import EnvObstacles, EnvWind
from barlift.deploy.scenario import from_dict
from barlift.sims.env_node import EnvNode

DT = 0.01
PAPER_OBSTACLES = [
    {"kind": "static", "position": [0.0, 0.0, 10.0]},
    {"kind": "circle", "center": [10.0, -5.0, 14.0], "radius": 2.0, "period": 11.25},
]


def _run(sc, n, dt=DT):
    node = EnvNode("env", sc, {})
    assert node.inputs == {} and set(node.outputs) == {"env/wind", "env/obstacles"}
    assert EnvNode.kind == "env" and EnvNode.default_period == 0.01
    node.warmup()
    node.t_out, node.k_out = 0.0, 0
    out = [node.initial()]
    for k in range(n):
        node.t_out, node.k_out = (k + 1) * dt, k + 1
        out.append(node.step(k * dt, dt, {}))
    return out


def test_moving_obstacle_matches_the_formula_at_every_sample():
    sc = from_dict({"env": {"obstacles": PAPER_OBSTACLES}})
    out = _run(sc, 9000)  # 90 s = T
    T = 90.0
    for k, o in enumerate(out):
        msg = o["env/obstacles"]
        assert isinstance(msg, EnvObstacles) and msg.k == k
        t = msg.t
        assert abs(t - k * DT) < 1e-9
        th = 16 * math.pi * t / T
        assert msg.positions[0] == [0.0, 0.0, 10.0]
        assert np.allclose(msg.positions[1], [2 * math.cos(th) + 10, 2 * math.sin(th) - 5, 14], atol=1e-12)
        assert len(msg.velocities) == 2
    assert type(out[5]["env/obstacles"].positions[1][0]) is float


def test_default_wind_schedule_and_empty_obstacles():
    out = _run(from_dict({}), 9500)
    for o in out:
        w = o["env/wind"]
        assert isinstance(w, EnvWind)
        on = 30.0 - 1e-6 <= w.t <= 90.0 + 1e-6
        if abs(w.t - 30.0) > 1e-6 and abs(w.t - 90.0) > 1e-6:
            assert w.velocity == ([5.5, 0.0, 0.0] if on else [0.0, 0.0, 0.0])
        assert o["env/obstacles"].positions == [] and o["env/obstacles"].velocities == []


def test_turbulent_wind_is_reproducible_from_the_run_seed():
    raw = {"run": {"seed": 11}, "env": {"turbulence": {"enabled": True}}}
    a = [o["env/wind"].velocity for o in _run(from_dict(raw), 300)]
    b = [o["env/wind"].velocity for o in _run(from_dict(raw), 300)]
    raw["run"]["seed"] = 12
    c = [o["env/wind"].velocity for o in _run(from_dict(raw), 300)]
    assert a == b and a != c
    arr = np.array(a)
    assert np.all(np.std(arr, axis=0) > 0) and np.all(np.isfinite(arr))
