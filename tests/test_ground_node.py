"""UgvsNode driven in a loop: command conversion, None = stop, state fields, overlap events."""

import math

import numpy as np
import pytest

from barlift.bus.messages import UgvCmdVel, UgvState
from barlift.deploy.scenario import from_dict
from barlift.sims.ugv_node import UgvsNode

DT = 0.01


class Loop:
    def __init__(self, raw=None):
        self.node = UgvsNode("ugvs", from_dict(raw or {}), {})
        self.node.warmup()
        self.k = 0
        self.node.t_out, self.node.k_out = 0.0, 0
        self.last = self.node.initial()
        self.events = []

    def run(self, n, cmds):
        """cmds: j -> (2,) velocity or None."""
        hist = []
        for _ in range(n):
            t = self.k * DT
            inputs = {
                f"ugv/{j}/cmd_vel": (None if v is None else UgvCmdVel(t=t, k=self.k, velocity=list(map(float, v))))
                for j, v in cmds.items()
            }
            self.k += 1
            self.node.t_out, self.node.k_out = self.k * DT, self.k
            self.last = self.node.step(t, DT, inputs)
            self.events += self.node.take_events()
            hist.append(self.last)
        return hist


def test_ports_and_initial_state():
    lp = Loop()
    n = lp.node
    assert n.kind == "ugvs" and n.default_period == 0.01
    assert n.inputs == {"ugv/1/cmd_vel": UgvCmdVel, "ugv/2/cmd_vel": UgvCmdVel}
    assert n.outputs == {"ugv/1/state": UgvState, "ugv/2/state": UgvState}
    s1, s2 = lp.last["ugv/1/state"], lp.last["ugv/2/state"]
    assert s1.position == [9.0, 1.0] and s2.position == [9.0, -1.0]
    assert s1.heading == pytest.approx(math.pi / 2) and s1.platform_height == 0.4
    assert s1.speed == 0.0 and s1.velocity == [0.0, 0.0] and not s1.overlap


@pytest.mark.parametrize("model", ["mobilesim", "identified"])
def test_robots_follow_constant_point_velocity_then_stop_without_command(model):
    lp = Loop({"ugv": {"model": model}})
    v = np.array([0.0, 0.5])
    hist = lp.run(1000, {1: v, 2: v})
    for j in (1, 2):
        traj = np.array([h[f"ugv/{j}/state"].position for h in hist])
        fd = (traj[-1] - traj[-101]) / 1.0
        assert np.linalg.norm(fd - v) < 0.01
        s = hist[-1][f"ugv/{j}/state"]
        assert np.linalg.norm(np.array(s.velocity) - v) < 0.01 and abs(s.heading - math.pi / 2) < 0.01
    # the pair keeps its 2 m spacing while moving
    p1, p2 = (np.array(hist[-1][f"ugv/{j}/state"].position) for j in (1, 2))
    assert np.linalg.norm(p1 - p2) == pytest.approx(2.0, abs=1e-3)
    # no producer: both stop (MobileSim decelerates at 0.6 m/s², 0.5 m/s in < 1 s)
    hist = lp.run(300, {1: None, 2: None})
    for j in (1, 2):
        assert abs(hist[-1][f"ugv/{j}/state"].speed) < 1e-3
    assert lp.events == []


def test_overlap_flag_and_one_event_per_onset():
    lp = Loop()
    # robot 2 drives up (+y) into robot 1, which stays put
    hist = lp.run(800, {1: None, 2: [0.0, 0.5]})
    over = [h["ugv/2/state"].overlap for h in hist]
    assert any(over)
    first = over.index(True)
    # the bodies touch when robot 2's nose (0.2105 m ahead of its axle) reaches robot 1's tail
    y2 = hist[first]["ugv/2/state"].position[1] - 0.15 + 0.2105
    y1_tail = 1.0 - 0.15 - 0.3005
    assert y2 == pytest.approx(y1_tail, abs=0.01)
    assert hist[first]["ugv/1/state"].overlap
    kinds = [e.kind for e in lp.events]
    assert kinds == ["ugv_overlap"] and "ugv 1 and ugv 2" in lp.events[0].detail
    # back off, then drive in again: a second onset, a second event
    lp.run(400, {1: None, 2: [0.0, -0.5]})
    assert not lp.last["ugv/2/state"].overlap
    lp.run(800, {1: None, 2: [0.0, 0.5]})
    assert [e.kind for e in lp.events] == ["ugv_overlap", "ugv_overlap"]


def test_non_finite_command_stops_the_robot_and_is_reported_once():
    lp = Loop()
    lp.run(200, {1: [0.0, 0.5], 2: [0.0, 0.5]})
    lp.run(300, {1: [float("nan"), 0.0], 2: [0.0, 0.5]})
    assert abs(lp.last["ugv/1/state"].speed) < 1e-9 and lp.last["ugv/2/state"].speed > 0.4
    assert [e.kind for e in lp.events] == ["ugv_bad_command"]


def test_three_robots_from_the_scenario():
    lp = Loop({"ugv": {"initial_poses": [[0, 0, 0], [0, 3, 0], [0, 6, 0]]}})
    assert set(lp.node.outputs) == {"ugv/1/state", "ugv/2/state", "ugv/3/state"}
    lp.run(10, {1: [0.1, 0], 2: [0.1, 0], 3: None})
    assert lp.last["ugv/3/state"].position == [0.0, 6.0]
