"""Point obstacles: kinds, analytic positions and velocities, validation."""

import math

import msgspec
import numpy as np
import pytest

from barlift.deploy.scenario import ScenarioError, from_dict
from barlift.sims.obstacles import ObstacleParams, Obstacles, paper_obstacles


def test_paper_obstacles_follow_notes_2_4():
    T = 90.0
    obs = Obstacles(paper_obstacles(T))
    for t in np.linspace(0.0, 200.0, 401):
        pos, vel = obs.state(t)
        assert np.allclose(pos[0], [0, 0, 10]) and np.allclose(vel[0], 0)
        th = 16 * math.pi * t / T
        assert np.allclose(pos[1], [2 * math.cos(th) + 10, 2 * math.sin(th) - 5, 14], atol=1e-12)
        w = 16 * math.pi / T
        assert np.allclose(vel[1], [-2 * w * math.sin(th), 2 * w * math.cos(th), 0], atol=1e-12)


@pytest.mark.parametrize(
    "o",
    [
        ObstacleParams(kind="circle", center=[1, 2, 3], radius=0.5, period=7.0, phase=0.3, direction=-1),
        ObstacleParams(kind="linear", start=[1, 2, 3], velocity=[0.2, -0.1, 0.05], t0=4.0),
    ],
)
def test_velocities_are_the_time_derivative_of_positions(o):
    obs = Obstacles([o])
    h = 1e-5
    for t in (0.0, 1.3, 8.7):
        fd = (obs.state(t + h)[0] - obs.state(t - h)[0]) / (2 * h)
        assert np.allclose(obs.state(t)[1], fd, atol=1e-8)


def test_circle_direction_phase_and_linear_start():
    c = Obstacles([ObstacleParams(kind="circle", center=[0, 0, 5], radius=1.0, period=4.0, phase=0.5 * math.pi,
                                  direction=-1)])
    assert np.allclose(c.state(0.0)[0], [0, 1, 5], atol=1e-12)
    assert np.allclose(c.state(1.0)[0], [1, 0, 5], atol=1e-12)  # a clockwise quarter turn
    lin = Obstacles([ObstacleParams(kind="linear", start=[1, 1, 1], velocity=[1, 0, 0], t0=2.0)])
    assert np.allclose(lin.state(2.0)[0], [1, 1, 1]) and np.allclose(lin.state(5.0)[0], [4, 1, 1])
    empty = Obstacles([])
    pos, vel = empty.state(3.0)
    assert pos.shape == (0, 3) and vel.shape == (0, 3) and len(empty) == 0


def test_scenario_lists_obstacles_without_code_and_refuses_bad_entries():
    sc = from_dict({"env": {"obstacles": [
        {"kind": "static", "position": [0, 0, 10]},
        {"kind": "circle", "center": [10, -5, 14], "radius": 2, "period": 11.25},
        {"kind": "linear", "start": [0, 0, 3], "velocity": [1, 0, 0]},
    ]}})
    assert [o.kind for o in sc.env.obstacles] == ["static", "circle", "linear"]
    assert from_dict({}).env.obstacles == []
    with pytest.raises(ScenarioError, match=r"env\.obstacles\[0\].*needs 'radius'"):
        from_dict({"env": {"obstacles": [{"kind": "circle", "center": [0, 0, 0], "period": 1}]}})
    with pytest.raises(ScenarioError, match=r"env\.obstacles\[1\].*'velocity' does not apply"):
        from_dict({"env": {"obstacles": [{"position": [0, 0, 0]}, {"kind": "static", "position": [0, 0, 0],
                                                                   "velocity": [1, 0, 0]}]}})
    with pytest.raises(ScenarioError, match=r"env\.obstacles\[0\]\.radius"):
        from_dict({"env": {"obstacles": [{"kind": "circle", "center": [0, 0, 0], "radius": -1, "period": 1}]}})
    with pytest.raises(ScenarioError, match="env.obstacles"):
        from_dict({"env": {"obstacles": [{"kind": "spiral"}]}})
    with pytest.raises(msgspec.ValidationError, match="direction"):
        msgspec.convert({"kind": "circle", "center": [0, 0, 0], "radius": 1, "period": 1, "direction": 2},
                        ObstacleParams)


def test_state_lists_are_the_state_arrays():
    """The env node's list path gives the numbers of ``state`` (static, circle, linear; none)."""
    obs = Obstacles(paper_obstacles() + [
        ObstacleParams(kind="linear", start=[1.0, -2.0, 3.0], velocity=[0.5, 0.25, -0.125], t0=2.0),
        ObstacleParams(kind="circle", center=[0.0, 1.0, 2.0], radius=0.7, period=3.0, phase=0.4, direction=-1),
    ])
    for t in np.linspace(0.0, 30.0, 301):
        pos, vel = obs.state(t)
        lp, lv = obs.state_lists(t)
        assert pos.shape == vel.shape == (4, 3)
        assert np.asarray(lp).tobytes() == pos.tobytes() and np.asarray(lv).tobytes() == vel.tobytes()
    pos, vel = Obstacles([]).state(1.0)
    assert pos.shape == vel.shape == (0, 3) and Obstacles([]).state_lists(1.0) == ([], [])
