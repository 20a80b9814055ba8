"""The payload node driven directly (initial()/step()) with fixed UAV state messages."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np
import pytest

from barlift.bus.messages import EnvWind, PayloadAttach, PayloadCables, PayloadState, UavState, UgvState
from barlift.deploy.scenario import ScenarioError, from_dict, load
from barlift.sims.frames import euler_to_quat, quat_to_matrix
from barlift.sims.payload import Payload
from barlift.sims.payload_node import PayloadNode

ROOT = Path(__file__).resolve().parents[1]
G = 9.7917


def uav_msg(t, pos, vel=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0), **kw) -> UavState:
    return UavState(t=t, k=int(round(t * 1000)), position=list(pos), velocity=list(vel), quaternion=list(q),
                    angular_velocity=list(w), yaw=0.0, **kw)


def drive(node: PayloadNode, inputs_at, T: float, dt: float = 1e-3):
    """Call step like the lockstep engine: stamp t + dt, inputs from inputs_at(t)."""
    outs = []
    t = 0.0
    for k in range(int(round(T / dt))):
        node.t_out, node.k_out = t + dt, k + 1
        outs.append(node.step(t, dt, inputs_at(t)))
        t = (k + 1) * dt
    return outs


@pytest.fixture(scope="module")
def pendulum():
    sc, _ = load(str(ROOT / "scenarios" / "pendulum.toml"))
    return sc


def _roundtrip(msg):
    """Encode/decode with validation against the message type (what the codec does)."""
    return msgspec.json.decode(msgspec.json.encode(msg), type=type(msg))


def test_initial_state_from_scenario(pendulum):
    node = PayloadNode("payload", pendulum, {})
    assert node.output_periods == {"payload/cables": 0.1}
    assert set(node.inputs) == {"uav/1/state", "uav/2/state", "ugv/1/state", "ugv/2/state", "env/wind"}
    out = node.initial()
    assert set(out) == {"payload/attach/1", "payload/attach/2", "payload/state", "payload/cables"}
    for m in out.values():
        _roundtrip(m)
    st = out["payload/state"]
    assert isinstance(st, PayloadState) and st.t == 0.0
    assert st.alpha == pytest.approx(0.05, abs=1e-9)  # swung by initial_alpha
    assert st.bar_yaw == pytest.approx(math.pi / 2)
    W = node.model.suspended_mass * G
    for i in (1, 2):
        a = out[f"payload/attach/{i}"]
        assert isinstance(a, PayloadAttach)
        ref = np.array(pendulum.uav[str(i)].position) - [0.0, 0.0, 0.25]
        assert np.allclose(a.point, ref)
        # static hang swung rigidly: each cable still carries about half the weight
        assert -a.force[2] == pytest.approx(W / 2, rel=0.01)
    cab = out["payload/cables"]
    assert isinstance(cab, PayloadCables) and len(cab.points[0]) == 41
    assert np.allclose(cab.points[0][-1], st.bar_ends[0])


def test_node_pendulum_with_fixed_uav_states(pendulum):
    """Fixed UAV state messages (hover, level): α oscillates at the lateral pendulum period
    (≈ 3.947 s, derived in tests/test_payload.py) and the node matches the pure model fed the
    same attachment points step for step."""
    node = PayloadNode("payload", pendulum, {})
    node.warmup()
    node.initial()
    msgs = {f"uav/{i}/state": uav_msg(0.0, pendulum.uav[str(i)].position) for i in (1, 2)}
    inputs = {**msgs, "ugv/1/state": None, "ugv/2/state": None, "env/wind": None}
    outs = drive(node, lambda t: inputs, 9.0)
    alpha = np.array([o["payload/state"].alpha for o in outs])
    t = 1e-3 * (np.arange(len(alpha)) + 1)
    i = np.where((alpha[:-1] < 0) & (alpha[1:] >= 0))[0]
    tc = t[i] + (-alpha[i]) / (alpha[i + 1] - alpha[i]) * 1e-3
    assert len(tc) >= 2
    assert float(np.mean(np.diff(tc))) == pytest.approx(3.947, rel=0.02)
    assert max(alpha) == pytest.approx(0.05, rel=0.01)
    # α̇ is the derivative of α
    ad = np.array([o["payload/state"].alpha_dot for o in outs])
    fd = np.gradient(alpha, 1e-3)
    assert np.max(np.abs(ad[5:-5] - fd[5:-5])) < 1e-3 * np.max(np.abs(ad))
    # cables only every 100 ms (stamps 0.1, 0.2, ...)
    ks = [k for k, o in enumerate(outs) if "payload/cables" in o]
    assert len(ks) == 90 and all((k + 1) % 100 == 0 for k in ks)
    # the node is the pure model with the attachment points of the messages
    sc = pendulum
    ref = Payload(sc.payload, rho=sc.env.air_density, g=sc.env.gravity)
    att = np.array([sc.uav["1"].position, sc.uav["2"].position]) - [0.0, 0.0, 0.25]
    ref.reset(att, shape="static", alpha=0.05)
    for _ in range(len(outs)):
        o = ref.step(1e-3, att, np.zeros((2, 3)))
    assert np.array_equal(o.bar_ends.tolist(), outs[-1]["payload/state"].bar_ends)
    assert outs[-1]["payload/attach/1"].force == o.attach_force[0].tolist()


def test_attach_point_from_attitude_and_moving_uav():
    """Without attach_point: position + R·[0, 0, −offset]; velocity v + R(ω × r_b); the point
    moves with that velocity through the period and the sample is extrapolated from its stamp.
    With attach_point/attach_velocity: used as given."""
    sc = from_dict({
        "uav": {"1": {"model": "kinematic", "position": [0.0, -2.0, 10.0], "attach_offset": 0.3},
                "2": {"model": "kinematic", "position": [0.0, 2.0, 10.0]}},
    })
    node = PayloadNode("payload", sc, {"cables_period": 0.05})
    assert node.output_periods == {"payload/cables": 0.05}
    node.initial()
    q = euler_to_quat(0.1, -0.2, 0.3)
    R = quat_to_matrix(q)
    w = np.array([0.5, -0.4, 0.2])
    v = np.array([1.0, 0.5, -0.2])
    m1 = uav_msg(0.0, [0.0, -2.0, 10.0], v, q, w)
    m2 = uav_msg(0.0, [0.0, 2.0, 10.0], attach_point=[0.0, 2.0, 9.75], attach_velocity=[0.0, 0.0, 0.1])
    node.t_out, node.k_out = 0.003, 3
    out = node.step(0.002, 0.001, {"uav/1/state": m1, "uav/2/state": m2, "ugv/1/state": None,
                                   "ugv/2/state": None, "env/wind": EnvWind(t=0.0, k=0, velocity=[1.0, 0.0, 0.0])})
    rb = np.array([0.0, 0.0, -0.3])
    av = v + R @ np.cross(w, rb)
    expect1 = np.array([0.0, -2.0, 10.0]) + R @ rb + av * 0.003  # 2 ms extrapolation + 1 ms period
    assert np.allclose(out["payload/attach/1"].point, expect1, atol=1e-12)
    assert np.allclose(out["payload/attach/2"].point, [0.0, 2.0, 9.75 + 0.1 * 0.003], atol=1e-12)
    assert "payload/cables" not in out


def test_platforms_from_ugv_states_and_missing_inputs():
    """Robots under the bar ends (UgvState: control point = platform centre at platform_height):
    the UAVs descend until the bar rests on them; contact_force[j] is robot j's normal force on
    bar end j. Missing UAV inputs hold the attachment points still."""
    h = math.sqrt(15.0)
    z = 0.4 + 0.08 + h + 0.25  # bar ≈ 5.5 cm above the platform tops (cables stretch 2.5 cm)
    sc = from_dict({
        "uav": {"1": {"model": "kinematic", "position": [12.0, -2.0, z]},
                "2": {"model": "kinematic", "position": [12.0, 2.0, z]}},
    })
    node = PayloadNode("payload", sc, {})
    first = node.initial()["payload/state"]
    assert first.in_contact == [False, False]
    ugv = {f"ugv/{j}/state": UgvState(t=0.0, k=0, position=[12.0, y], heading=math.pi / 2, speed=0.0,
                                      yaw_rate=0.0, platform_height=0.4) for j, y in ((1, -1.0), (2, 1.0))}

    def inputs_at(t):
        zz = z - min(t, 0.5) * 0.2  # descend 0.1 m in 0.5 s, then hold
        vz = -0.2 if t < 0.5 else 0.0
        u = {f"uav/{i}/state": uav_msg(t, [12.0, y, zz], [0.0, 0.0, vz]) for i, y in ((1, -2.0), (2, 2.0))}
        return {**u, **ugv, "env/wind": None}

    outs = drive(node, inputs_at, 2.5)
    last = outs[-500:]
    assert all(o["payload/state"].in_contact == [True, True] for o in last)
    N = np.mean([o["payload/state"].contact_force for o in last], axis=0)
    Fz = np.mean([o["payload/attach/1"].force[2] + o["payload/attach/2"].force[2] for o in last])
    assert N.sum() - Fz == pytest.approx(node.model.suspended_mass * G, rel=5e-3)
    assert N[0] == pytest.approx(N[1], rel=1e-3)
    # no producers at all: attachment points hold still, nothing breaks
    none = {k: None for k in node.inputs}
    before = outs[-1]["payload/attach/1"].point
    more = drive(node, lambda t: none, 0.01)
    assert more[-1]["payload/attach/1"].point == before
    with pytest.raises(ValueError, match="nodes.payload.params"):
        PayloadNode("payload", sc, {"bogus": 1})


def test_integrator_from_the_scenario():
    """``[payload] integrator`` picks the scheme; a bad name or an inner step beyond the chosen
    scheme's limit is refused naming the key."""
    uav = {str(i): {"model": "kinematic", "position": [12.0, 2.0 * (2 * i - 3), 18.12]} for i in (1, 2)}
    sc = from_dict({"uav": uav, "payload": {"integrator": "implicit", "inner_dt": 1e-3}})
    node = PayloadNode("payload", sc, {})
    node.initial()
    msgs = {f"uav/{i}/state": uav_msg(0.0, sc.uav[str(i)].position) for i in (1, 2)}
    drive(node, lambda t: {**msgs, "ugv/1/state": None, "ugv/2/state": None, "env/wind": None}, 0.01)
    assert node.status()["inner_steps"] == 1 and node.model.params.integrator == "implicit"
    with pytest.raises(ScenarioError, match="payload.integrator"):
        from_dict({"uav": uav, "payload": {"integrator": "rk4"}})
    with pytest.raises(ValueError, match="payload.inner_dt"):
        PayloadNode("payload", from_dict({"uav": uav, "payload": {"integrator": "explicit", "inner_dt": 1e-3}}), {})
