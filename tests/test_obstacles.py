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


def test_reference_obstacle_sits_on_the_bar_reference_and_disabled_entries_are_left_out():
    """``kind = "reference"``: static at ξ_ℓ*(time) + offset of the scenario's trajectory (the
    paper's static obstacle [0, 0, 10] is the paper eight at T/2); ``enabled = false`` drops it."""
    from barlift.sims.paths import BarTrajectory, BarTrajectoryParams

    eight = BarTrajectory()
    obs = Obstacles([ObstacleParams(kind="reference", time=45.0),
                     ObstacleParams(kind="reference", time=10.0, offset=[0.0, 0.0, 1.5]),
                     ObstacleParams(kind="static", position=[1, 2, 3], enabled=False)], reference=eight.position)
    assert len(obs) == 2
    pos, vel = obs.state(77.0)
    assert np.allclose(pos[0], [0.0, 0.0, 10.0], atol=1e-12) and np.allclose(vel, 0.0)
    x10 = [12 * math.cos(math.pi * 10 / 90), -12 * math.sin(2 * math.pi * 10 / 90), 14 - 8 * 10 / 90 + 1.5]
    assert np.allclose(pos[1], x10, atol=1e-12)
    circ = BarTrajectory(BarTrajectoryParams(kind="circle", period=60.0, center=[1, 2, 5], amplitude=[3, 0, 0],
                                             drift=[0, 0, 0]))
    p15 = Obstacles([ObstacleParams(kind="reference", time=15.0)], reference=circ.position).state(0.0)[0][0]
    assert np.allclose(p15, circ.position(15.0)) and math.dist(p15, [1, 2, 5]) == pytest.approx(3.0)
    with pytest.raises(ValueError, match="needs the bar reference"):
        Obstacles([ObstacleParams(kind="reference", time=1.0)])
    with pytest.raises(ScenarioError, match=r"env\.obstacles\[0\].*needs 'time'"):
        from_dict({"env": {"obstacles": [{"kind": "reference"}]}})
    with pytest.raises(ScenarioError, match=r"env\.obstacles\[0\].*'position' does not apply"):
        from_dict({"env": {"obstacles": [{"kind": "reference", "time": 3.0, "position": [0, 0, 0]}]}})
    with pytest.raises(ScenarioError, match=r"env\.obstacles\[0\]\.time"):
        from_dict({"env": {"obstacles": [{"kind": "reference", "time": -3.0}]}})


def test_env_node_places_reference_obstacles_on_the_scenario_trajectory():
    from barlift.deploy.scenario import load
    from barlift.sims.env_node import EnvNode

    sc, _ = load("paper", ["env.obstacles=[{kind='reference', time=45.0}, {kind='reference', time=30.0, enabled=false}]"])
    node = EnvNode("env", sc)
    out = node.initial()["env/obstacles"]
    assert len(out.positions) == 1 and np.allclose(out.positions[0], [0.0, 0.0, 10.0], atol=1e-12)
