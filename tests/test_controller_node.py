"""ControllerNode driven directly (initial()/step()) with hand-made messages."""

from __future__ import annotations

import math

import msgspec
import numpy as np

from barlift.bus.messages import EnvObstacles, PayloadState, UavState, UgvState
from barlift.controller.controller_node import ControllerNode
from barlift.controller.harness import HangingBar, paper_initial_state, paper_obstacle_states
from barlift.deploy.scenario import Scenario, from_dict

DT = 0.02


def _roundtrip(msg):
    """Encode/decode with validation against the message's own schema."""
    return msgspec.json.decode(msgspec.json.encode(msg), type=type(msg))


def _uav(t, k, q, i, v=(0.0, 0.0, 0.0)):
    o = 4 * (i - 1)
    return UavState(t=t, k=k, position=[float(x) for x in q[o : o + 3]], velocity=list(v),
                    quaternion=[1.0, 0.0, 0.0, 0.0], angular_velocity=[0.0, 0.0, 0.0], yaw=float(q[o + 3]))


def _payload(t, k, bs):
    return PayloadState(
        t=t, k=k, bar_ends=bs["bar_ends"].tolist(), bar_end_velocities=[[0.0] * 3, [0.0] * 3],
        bar_center=bs["bar_center"].tolist(), bar_yaw=bs["bar_yaw"], bar_pitch=bs["bar_pitch"],
        alpha=bs["alpha"], alpha_dot=bs["alpha_dot"], cable_force=bs["cable_force"].tolist(),
        contact_force=list(bs["contact_force"]), in_contact=list(bs["contact"]),
    )


def _ugv(t, k, qm, vm, j):
    p = qm[2 * (j - 1) : 2 * j]
    v = vm[2 * (j - 1) : 2 * j]
    return UgvState(t=t, k=k, position=[float(p[0]), float(p[1])], heading=math.atan2(v[1], v[0]) if np.any(v) else 0.0,
                    speed=float(np.hypot(*v)), yaw_rate=0.0, platform_height=0.4, velocity=[float(v[0]), float(v[1])])


def _drive(node, q, qm, steps, obstacles=True, payload=True, robots=True):
    """Close the loop around the node: kinematic UAVs and robots, the harness's hanging bar."""
    bar = HangingBar()
    obst = paper_obstacle_states()
    vm = np.zeros(4)
    qdot = np.zeros(8)
    outs = []
    for k in range(steps):
        t = k * DT
        bs = bar.step(q, qdot, DT if k else 0.0, np.zeros(3), qm if robots else None)
        P, V = obst(t)
        inputs = {
            "uav/1/state": _uav(t, k, q, 1), "uav/2/state": _uav(t, k, q, 2),
            "payload/state": _payload(t, k, bs) if payload else None,
            "ugv/1/state": _ugv(t, k, qm, vm, 1) if robots else None,
            "ugv/2/state": _ugv(t, k, qm, vm, 2) if robots else None,
            "env/obstacles": EnvObstacles(t=t, k=k, positions=P.tolist(), velocities=V.tolist()) if obstacles else None,
        }
        node.t_out, node.k_out = t + DT, k + 1
        out = node.step(t, DT, inputs)
        assert set(out) == set(node.outputs)
        c1, c2 = out["uav/1/cmd_vel"], out["uav/2/cmd_vel"]
        qdot = np.array([*c1.velocity, c1.yaw_rate, *c2.velocity, c2.yaw_rate])
        vm = np.array([*out["ugv/1/cmd_vel"].velocity, *out["ugv/2/cmd_vel"].velocity])
        q = q + DT * qdot
        if robots:
            qm = qm + DT * vm
        outs.append(out)
    return outs, q, qm


def test_initial_outputs_are_valid_messages():
    node = ControllerNode("controller", Scenario(), {})
    assert node.default_period == 0.02 and node.kind == "formation"
    assert set(node.inputs) == {"uav/1/state", "uav/2/state", "payload/state", "ugv/1/state", "ugv/2/state",
                                "env/obstacles", "controller/command"}
    out = node.initial()
    assert set(out) == set(node.outputs)
    for m in out.values():
        _roundtrip(m)
    assert out["controller/status"].stage == "idle"
    assert out["uav/1/cmd_vel"].velocity == [0.0, 0.0, 0.0]


def test_node_closed_loop_navigation():
    sc = Scenario()
    node = ControllerNode("controller", sc, {})
    node.initial()
    q, qm = paper_initial_state()
    outs, q, qm = _drive(node, q, qm, 300)  # 6 s, through the start of the dynamic-obstacle encounter
    st = outs[-1]["controller/status"]
    _roundtrip(st)
    for o in outs[-1].values():
        _roundtrip(o)
    assert st.stage == "navigation"
    assert 3.0 <= st.d <= 5.0
    assert st.rho == 0.6
    assert all(math.isfinite(getattr(st.errors, f)) for f in ("d", "gamma1", "z", "x", "y", "gamma2", "psi1", "psi2"))
    assert st.errors.xm is not None and st.errors.dm is not None
    assert st.uav_reference is not None and st.robot_reference is not None
    # forces filtered (τ = 2 s) toward the raw ones; weight ≈ shared
    assert sum(st.force_filtered) > 40.0
    # the bar follows ξ_ℓ*(t) (the dynamic obstacle bends it by < 2 m in these seconds)
    err = np.hypot(st.errors.x, st.errors.y)
    assert err < 2.0
    # robots move along the circle at ≈ v_m* = 0.5 m/s, ℓB apart
    v1 = np.array(outs[-1]["ugv/1/cmd_vel"].velocity)
    assert abs(np.linalg.norm(v1) - 0.5) < 0.05
    assert abs(np.linalg.norm(qm[0:2] - qm[2:4]) - 2.0) < 0.02
    assert node.take_events() == []


def test_node_switch_to_landing_event():
    sc = from_dict({"controller": {"trajectory": {"kind": "line", "center": [9.0, 0.0, 3.0], "drift": [0, 0, 0],
                                                  "heading": math.pi / 2}}})
    node = ControllerNode("controller", sc, {})
    h = math.sqrt(16 - 1)
    q = np.array([9.0, 2.0, 3 + h + 0.25, math.pi / 2, 9.0, -2.0, 3 + h + 0.25, math.pi / 2])
    qm = np.array([9.0, 1.0, 9.0, -1.0])
    outs, *_ = _drive(node, q, qm, 5, obstacles=False)
    ev = node.take_events()
    assert [e.kind for e in ev] == ["stage_switch"]
    assert outs[-1]["controller/status"].stage == "landing"
    assert "navigation -> landing" in ev[0].detail


def test_node_without_payload_and_robots():
    node = ControllerNode("controller", Scenario(), {})
    q, qm = paper_initial_state()
    outs, q2, _ = _drive(node, q, qm, 50, payload=False, robots=False, obstacles=False)
    st = outs[-1]["controller/status"]
    assert st.stage == "navigation" and st.errors.xm is None
    assert outs[-1]["ugv/1/cmd_vel"].velocity == [0.0, 0.0]
    assert np.linalg.norm(np.array(outs[-1]["uav/1/cmd_vel"].velocity)) > 0.5  # following the eight
    # no UAV states at all -> hold, stage idle
    node.t_out = 2.0
    out = node.step(1.0, DT, {k: None for k in node.inputs})
    assert out["controller/status"].stage == "idle" and out["uav/2/cmd_vel"].velocity == [0.0, 0.0, 0.0]


def test_node_failsafe_on_stale_input_realtime():
    node = ControllerNode("controller", Scenario(), {})
    node.mode = "realtime"
    q, qm = paper_initial_state()
    inputs = {"uav/1/state": _uav(0.0, 0, q, 1), "uav/2/state": _uav(0.0, 0, q, 2), "payload/state": None,
              "ugv/1/state": None, "ugv/2/state": None, "env/obstacles": None}
    node.input_age = {"uav/1/state": 0.01, "uav/2/state": 0.01}
    node.t_out = 2.02
    out = node.step(2.0, DT, inputs)
    assert out["controller/status"].stage == "navigation"
    node.input_age = {"uav/1/state": 0.01, "uav/2/state": 0.9}  # stale beyond 0.25 s
    node.t_out = 2.04
    out = node.step(2.02, DT, inputs)
    ev = node.take_events()
    assert [e.kind for e in ev] == ["failsafe"] and "uav/2/state" in ev[0].detail
    assert out["controller/status"].stage == "failsafe"
    assert out["uav/1/cmd_vel"].velocity == [0.0, 0.0, 0.0] and out["uav/1/cmd_vel"].yaw_rate == 0.0
    # latched
    node.input_age = {"uav/1/state": 0.01, "uav/2/state": 0.01}
    out = node.step(2.04, DT, inputs)
    assert out["controller/status"].stage == "failsafe" and node.take_events() == []


def test_node_stale_ignored_in_lockstep_and_before_grace():
    node = ControllerNode("controller", Scenario(), {})
    q, _ = paper_initial_state()
    inputs = {"uav/1/state": _uav(0.0, 0, q, 1), "uav/2/state": _uav(0.0, 0, q, 2)}
    inputs.update({k: None for k in node.inputs if k not in inputs})
    node.input_age = {"uav/1/state": 5.0}
    assert node.step(3.0, DT, inputs)["controller/status"].stage == "navigation"  # lockstep
    node.mode = "realtime"
    assert node.step(0.5, DT, inputs)["controller/status"].stage == "navigation"  # startup grace


def test_node_lost_enters_failsafe():
    node = ControllerNode("controller", Scenario(), {})
    node.t_out = 1.0
    node.on_node_lost("payload")
    ev = node.take_events()
    assert [e.kind for e in ev] == ["failsafe"] and "payload" in ev[0].detail
    q, _ = paper_initial_state()
    inputs = {"uav/1/state": _uav(1.0, 50, q, 1), "uav/2/state": _uav(1.0, 50, q, 2)}
    inputs.update({k: None for k in node.inputs if k not in inputs})
    out = node.step(1.0, DT, inputs)
    assert out["controller/status"].stage == "failsafe"
    assert out["ugv/2/cmd_vel"].velocity == [0.0, 0.0]
    assert node.status()["stage"] == "failsafe"


def test_node_feeds_measured_velocities_to_the_sway_lead():
    """The anti-sway lead (controller.sway_lead) uses the rates of the measured bar (payload/state
    bar_end_velocities) relative to the suspension (uav/i/state velocities): the node passes both;
    a bar moving with its suspension has no offset rate, and without the lead the rates are unused."""
    hover = {"kind": "line", "center": [12.0, 0.0, 14.0], "drift": [0, 0, 0]}
    q, _ = paper_initial_state()
    bs = HangingBar().step(q, np.zeros(8), 0.0, np.zeros(3), None)

    def cmd(lead, v_bar, v_uav):
        sc = from_dict({"controller": {"trajectory": hover, "sway_damping": [1.0] * 5, "sway_lead": lead,
                                         "sway_washout": 0.0}})  # no washout: the first step's term is not 0
        node = ControllerNode("controller", sc, {})
        node.initial()
        ps = _payload(0.0, 0, bs)
        ps.bar_end_velocities = [list(v_bar), list(v_bar)]
        inputs = {"uav/1/state": _uav(0.0, 0, q, 1, v_uav), "uav/2/state": _uav(0.0, 0, q, 2, v_uav), "payload/state": ps}
        node.t_out, node.k_out = DT, 1
        out = node.step(0.0, DT, inputs)
        return np.array([*out["uav/1/cmd_vel"].velocity, *out["uav/2/cmd_vel"].velocity])

    v = (0.3, -0.2, 0.1)
    base = cmd(0.8, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert np.abs(cmd(0.8, v, (0.0, 0.0, 0.0)) - base).max() > 0.05  # the bar moves relative to the UAVs
    assert np.allclose(cmd(0.8, v, v), base, atol=1e-9)  # bar and UAVs translate together
    assert np.allclose(cmd(0.0, v, (0.0, 0.0, 0.0)), cmd(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), atol=1e-12)
