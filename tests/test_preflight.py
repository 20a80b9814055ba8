"""The controller's pre-flight gate (issue 19): with UAVs flown through flight-controller links the
mission starts once every link reports ready (``uav/N/link``), within a bounded wait.

No autopilot here: the link's ``uav/N/link`` reports are the gate's input (the link itself is
tested against SITL in tests/test_ardupilot_sitl.py); the controller node and the env node are
driven step by step in realtime mode as the engine drives them.
"""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from barlift.bus.messages import EnvObstacles, MissionClock, UavLink, UavState
from barlift.controller.controller_node import ControllerNode
from barlift.controller.harness import paper_initial_state, paper_obstacle_states
from barlift.deploy.scenario import load
from barlift.sims.env_node import EnvNode
from barlift.sims.vehicles import mission_gated

DT = 0.02


def _uav(t, q, i):
    o = 4 * (i - 1)
    return UavState(t=t, k=0, position=[float(x) for x in q[o:o + 3]], velocity=[0.0, 0.0, 0.0],
                    quaternion=[1.0, 0.0, 0.0, 0.0], angular_velocity=[0.0, 0.0, 0.0], yaw=float(q[o + 3]))


def _link(t, stage, detail="mode GUIDED, armed"):
    return UavLink(t=t, k=0, stage=stage, ready=stage == "active", detail=detail)


def _scenario(**controller):
    sc, _ = load("paper-ardupilot")
    if controller:
        sc = msgspec.structs.replace(sc, controller=msgspec.structs.replace(sc.controller, **controller))
    return sc


def _node(sc):
    node = ControllerNode("controller", sc, {})
    node.mode = "realtime"
    return node


def _step(node, t, inputs):
    node.t_out, node.k_out = t + DT, int(round(t / DT)) + 1
    return node.step(t, DT, {k: inputs.get(k) for k in node.inputs})


def test_scenario_gates_both_links():
    sc = _scenario()
    assert mission_gated(sc) == [1, 2]
    node = _node(sc)
    assert {"uav/1/link", "uav/2/link"} <= set(node.inputs) and "run/mission" in node.outputs
    assert node.initial()["controller/status"].stage == "preflight"
    assert mission_gated(_scenario(preflight="off")) == []  # the switch: the mission starts at t = 0
    assert "uav/1/link" not in _node(_scenario(preflight="off")).inputs
    sitl, _ = load("ardupilot-sitl")  # one link, the scripted controller: no gate (its schedule is run time)
    assert mission_gated(sitl) == [] and not EnvNode("env", sitl, {}).inputs


def test_late_link_does_not_trip_the_failsafe_and_the_mission_starts_when_both_are_ready():
    """ArduPilot SITL's timeline (shared notes): no telemetry for tens of seconds, then one link
    active before the other. The controller holds in preflight without a failsafe, starts the
    mission when the second link is ready, and only then applies its stale-input failsafe."""
    node = _node(_scenario())
    q, _ = paper_initial_state()
    t1, t2 = 30.0, 47.3  # link 1 / link 2 active
    events = []
    for k in range(int(60.0 / DT)):
        t = k * DT
        inp = {"uav/1/link": _link(t, "active" if t >= t1 else "arm"),
               "uav/2/link": _link(t, "active" if t >= t2 else ("position" if t < 20 else "arm"))}
        if t >= 25.0:  # the links' telemetry starts late (None before: age inf)
            inp["uav/1/state"], inp["uav/2/state"] = _uav(t, q, 1), _uav(t, q, 2)
        out = _step(node, t, inp)
        events += node.take_events()
        stage = out["controller/status"].stage
        clock = out["run/mission"]
        if t < t2 - 1e-9:
            assert stage == "preflight" and not clock.started, t
            assert out["controller/status"].rho == 0.6  # the weight schedule at mission time 0
            assert out["uav/1/cmd_vel"].velocity == [0.0, 0.0, 0.0]
        else:
            assert stage == "navigation", (t, stage)
            assert clock.started and clock.t_start == pytest.approx(t2, abs=DT)
    kinds = [e.kind for e in events]
    assert "failsafe" not in kinds and kinds[:2] == ["preflight", "mission_start"]
    start = events[1]
    assert start.t == pytest.approx(t2 + DT, abs=DT) and "uav 1 ready at 30.00 s" in start.detail
    # the mission's reference starts at its own t = 0: ξ_ℓ*(0) = (12, 0, 14) of the paper
    links = {"uav/1/link": _link(60.0, "active"), "uav/2/link": _link(60.0, "active")}
    ref = _step(node, 60.0, {"uav/1/state": _uav(60.0, q, 1), "uav/2/state": _uav(60.0, q, 2), **links})
    assert node.ctl.t0 == pytest.approx(t2, abs=DT)
    np.testing.assert_allclose(node.ctl.traj.evaluate(0.0)[0], [12.0, 0.0, 14.0], atol=1e-12)
    assert ref["controller/status"].stage == "navigation"
    # after the start the stale-input failsafe is armed again (startup grace from t_start)
    node.input_age = {"uav/1/state": 0.01, "uav/2/state": 0.9}
    _step(node, 60.02, {"uav/1/state": _uav(60.02, q, 1), "uav/2/state": _uav(60.02, q, 2), **links})
    ev = node.take_events()
    assert [e.kind for e in ev] == ["failsafe"] and "uav/2/state" in ev[0].detail


def test_a_link_that_never_gets_ready_fails_the_run_with_the_reason_within_the_bounded_wait():
    node = _node(_scenario(preflight_timeout=5.0))
    text = "mode GUIDED, disarmed, last STATUSTEXT 'Arm: Need Position Estimate'"
    events = []
    k = 0
    with pytest.raises(RuntimeError) as err:
        while k * DT < 10.0:
            t = k * DT
            _step(node, t, {"uav/2/link": _link(t, "arm", text)})  # uav 1's link never reports
            events += node.take_events()
            k += 1
    assert 5.0 <= k * DT <= 5.0 + 2 * DT  # within the bounded wait (and one step to publish)
    reason = str(err.value)
    assert "controller.preflight_timeout = 5 s" in reason
    assert "uav 1: no link status received (uav/1/link)" in reason
    assert "uav 2: link stage 'arm'" in reason and "Need Position Estimate" in reason
    kinds = [e.kind for e in events]
    assert kinds == ["preflight", "preflight_timeout", "node_error"] and events[-1].detail == reason


def test_mission_after_a_late_start_is_the_mission_from_zero_shifted_in_time():
    """The commands of a mission started at t_start = 47.3 s equal those of the same mission
    started at 0, step for step, with the same (mission-time) inputs: the gate only shifts time."""
    q, _ = paper_initial_state()
    obst = paper_obstacle_states()
    late, ref = _node(_scenario()), _node(_scenario(preflight="off"))
    t0 = 47.3
    for k in range(int(t0 / DT) + 1):
        _step(late, k * DT, {"uav/1/link": _link(k * DT, "active" if k * DT >= t0 else "climb"),
                             "uav/2/link": _link(k * DT, "active")})
    assert late.gate.state == "started"
    ts = late.gate.t_start
    qa, qb = q.copy(), q.copy()
    for k in range(150):
        tau = k * DT
        P, V = obst(tau)
        ob = EnvObstacles(t=tau, k=k, positions=P.tolist(), velocities=V.tolist())
        outs = []
        for node, qq, t in ((late, qa, ts + tau), (ref, qb, tau)):
            inp = {"uav/1/state": _uav(t, qq, 1), "uav/2/state": _uav(t, qq, 2), "env/obstacles": ob,
                   "uav/1/link": _link(t, "active"), "uav/2/link": _link(t, "active")}
            outs.append(_step(node, t, inp))
        va, vb = (np.array([*o["uav/1/cmd_vel"].velocity, *o["uav/2/cmd_vel"].velocity]) for o in outs)
        np.testing.assert_allclose(va, vb, atol=1e-9)
        qa[[0, 1, 2, 4, 5, 6]] += DT * va
        qb[[0, 1, 2, 4, 5, 6]] += DT * vb
    assert np.abs(va).max() > 0.01  # the mission moved


def test_env_schedules_run_on_mission_time():
    sc = _scenario()
    env, free = EnvNode("env", sc, {}), EnvNode("env", _scenario(preflight="off"), {})
    assert set(env.inputs) == {"run/mission"} and not free.inputs
    env.initial(), free.initial()

    def obstacles(node, t, clock):
        node.t_out = t + 0.01
        return node.step(t, 0.01, {"run/mission": clock})["env/obstacles"].positions

    waiting = MissionClock(t=40.0, k=0, started=False)
    assert obstacles(env, 40.0, waiting) == free.initial()["env/obstacles"].positions  # held at t = 0
    started = MissionClock(t=50.0, k=0, started=True, t_start=40.0)
    np.testing.assert_allclose(obstacles(env, 45.0, started), obstacles(free, 5.0, None), atol=1e-12)
