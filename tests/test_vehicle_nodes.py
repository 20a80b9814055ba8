"""Vehicle nodes through a hand-written lockstep loop (the DESIGN §4 rule): ``uav`` (1 ms),
``autopilot`` (5 ms) and ``scripted`` (20 ms) nodes built from ``scenarios/vehicle-steps.toml``
by their registered kinds; a test-only node applies a constant load or wind. Checks the step
responses (90 % within 2.5 s, overshoot < 25 %), station keeping in wind, the kinematic UAV's
exact integration through the bus, and the nodes' errors on bad configuration."""

from __future__ import annotations

import importlib
import math
import tomllib
from types import SimpleNamespace

import msgspec
import numpy as np
import pytest

from barlift.bus.messages import EnvWind, PayloadAttach, UavActuators, UavAttitudeTarget, UavCmdVel, UavState
from barlift.bus.node import Node
from barlift.controller.autopilot_node import AutopilotNode
from barlift.controller.scripted import ScriptedNode, ScriptedParams
from barlift.deploy import scenario as S
from barlift.deploy.kinds import load_class, resolve_kind
from barlift.sims.uav_node import UavNode

TICK = 0.001


def _xcell_available() -> bool:
    try:
        mod = importlib.import_module("barlift.sims.xcell")
        importlib.import_module("barlift.controller.adaptation_xcell").XCellAdaptation  # noqa: B018
        return hasattr(mod, "XCell")
    except (ImportError, AttributeError):
        return False


def load_steps(overrides=(), edit=None):
    """vehicle-steps.toml with ``--set`` overrides and an optional edit of the raw dict, validated."""
    raw = tomllib.loads(S.resolve_path("vehicle-steps").read_text())
    raw = S.apply_overrides(raw, list(overrides))
    if edit:
        edit(raw)
    return S.from_dict(raw)


class ConstantSource(Node):
    """Test-only node: constant ``payload/attach/i`` forces and/or ``env/wind``."""

    kind = "test-constant"
    default_period = 0.001

    def __init__(self, name, scenario, params=None):
        super().__init__(name, scenario, params)
        self.force = self.params.get("force")
        self.wind = self.params.get("wind")
        if self.force is not None:
            for i in scenario.uav:
                self.outputs[f"payload/attach/{i}"] = PayloadAttach
        if self.wind is not None:
            self.outputs["env/wind"] = EnvWind

    def _out(self):
        out = {}
        for tp in self.outputs:
            if tp == "env/wind":
                out[tp] = self.msg(EnvWind, velocity=list(self.wind))
            else:
                out[tp] = self.msg(PayloadAttach, force=list(self.force), point=[0.0, 0.0, 0.0])
        return out

    def initial(self):
        return self._out()

    def step(self, t, dt, inputs):
        return self._out()


def build_nodes(sc, extra=()):
    nodes = []
    for name, nd in sc.nodes.items():
        if not nd.enabled:
            continue
        cls = load_class(resolve_kind(nd.kind, sc.controller.kind))
        node = cls(name, sc, nd.params)
        nodes.append((node, nd.period or cls.default_period))
    for node in extra:
        nodes.append((node, node.default_period))
    return nodes


def run_lockstep(nodes, duration, record=("uav/1/state", "uav/2/state")):
    """Lockstep: a node stepping from t gets, per input, the producer's sample stamped at the
    largest multiple of the producer's period <= t; its outputs are stamped t + P."""
    periods = []
    producer = {}
    latest: dict[str, dict[int, object]] = {}
    rec: dict[str, list] = {tp: [] for tp in record}
    for node, P in nodes:
        n = round(P / TICK)
        assert abs(n * TICK - P) < 1e-12
        periods.append(n)
        for tp in node.outputs:
            assert tp not in producer, f"two producers of {tp}"
            producer[tp] = n
    for node, _ in nodes:
        node.warmup()
    for node, _ in nodes:
        node.t_out, node.k_out = 0.0, 0
        out = node.initial()
        assert set(node.outputs) <= set(out), f"{node.name} initial() misses {set(node.outputs) - set(out)}"
        for tp, m in out.items():
            latest.setdefault(tp, {})[0] = m
            if tp in rec:
                rec[tp].append(m)
    for tick in range(round(duration / TICK)):
        t = tick * TICK
        for (node, _), n in zip(nodes, periods):
            if tick % n:
                continue
            ins = {}
            for tp in node.inputs:
                if tp in producer:
                    pn = producer[tp]
                    ins[tp] = latest[tp][(tick // pn) * pn]
                else:
                    ins[tp] = None
            node.t_out, node.k_out = (tick + n) * TICK, tick // n + 1
            out = node.step(t, n * TICK, ins)
            assert set(node.outputs) <= set(out), f"{node.name} step() misses {set(node.outputs) - set(out)}"
            for tp, m in out.items():
                assert m.t == pytest.approx(node.t_out)
                buf = latest.setdefault(tp, {})
                buf[tick + n] = m
                if len(buf) > 4:  # keep the few samples a consumer can still ask for
                    for key in sorted(buf)[:-4]:
                        del buf[key]
                if tp in rec:
                    rec[tp].append(m)
    return rec


def step_metrics(t, v, target, t_step):
    after = t > t_step + 1e-9
    v0 = v[~after][-1]
    rel = (v[after] - v0) / (target - v0)
    t90 = t[after][np.argmax(rel >= 0.9)] - t_step if np.any(rel >= 0.9) else math.inf
    return t90, max(0.0, rel.max() - 1.0)


def _series(msgs):
    t = np.array([m.t for m in msgs])
    return t, np.array([m.velocity for m in msgs]), np.array([m.position for m in msgs])


def _east(raw):
    raw["controller"]["scripted"]["uav"][0]["segments"][0]["velocity"] = [2.0, 0.0, 0.0]


DURATION = 10.0
MODELS = ["quad", pytest.param("xcell", marks=pytest.mark.skipif(not _xcell_available(), reason="X-Cell not built yet"))]


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("load", [0.0, 25.0], ids=["no-load", "25N-load"])
@pytest.mark.parametrize("variant", ["north+climb", "east"])
def test_scripted_steps_through_lockstep(model, load, variant):
    sc = load_steps([f"uav.1.model={model}", f"uav.2.model={model}"], edit=_east if variant == "east" else None)
    extra = [ConstantSource("load", sc, {"force": [0.0, 0.0, -load]})] if load else []
    rec = run_lockstep(build_nodes(sc, extra), DURATION)
    targets = {1: ((0, 2.0) if variant == "east" else (1, 2.0)), 2: (2, 1.0)}
    for i, (axis, target) in targets.items():
        msgs = rec[f"uav/{i}/state"]
        assert msgs[-1].model == model
        t, v, p = _series(msgs)
        t90, ov = step_metrics(t, v[:, axis], target, 5.0)
        hover = np.abs(v[(t > 4.0) & (t <= 5.0)]).max()
        print(f"{model} {variant} load={load:.0f} N uav{i}: t90 = {t90:.2f} s, overshoot = {100 * ov:.1f} %, "
              f"|v| before step = {hover:.4f} m/s, final v = {v[-1].round(3).tolist()}")
        assert t90 <= 2.5
        assert ov < 0.25
        assert hover < 0.1
        cmd = np.zeros(3)
        cmd[axis] = target
        assert np.allclose(v[-1], cmd, atol=0.1)


@pytest.mark.parametrize("model", MODELS)
def test_station_keeping_in_wind_through_lockstep(model):
    def no_steps(raw):
        raw["controller"]["scripted"]["uav"] = []

    sc = load_steps([f"uav.1.model={model}", f"uav.2.model={model}"], edit=no_steps)
    rec = run_lockstep(build_nodes(sc, [ConstantSource("wind", sc, {"wind": [5.5, 0.0, 0.0]})]), 15.0,
                       record=("uav/1/state",))
    t, v, p = _series(rec["uav/1/state"])
    drift = np.linalg.norm(v[t >= 8.0], axis=1).max()
    print(f"{model} 5.5 m/s wind: drift (max |v|, 8-15 s) = {drift:.4f} m/s, displacement {p[-1] - p[0]}")
    assert drift < 0.1


def test_no_command_holds_position_with_load():
    """Autopilot without any command source: zero velocity command. A 25 N load step pulls the
    quad down until the vertical integrator has taken the load, then it holds still."""
    sc = load_steps(["uav.1.model=quad", "uav.2.model=quad", "nodes.controller.enabled=false"])
    rec = run_lockstep(build_nodes(sc, [ConstantSource("load", sc, {"force": [0.0, 0.0, -25.0]})]), 8.0,
                       record=("uav/1/state", "uav/1/actuators", "uav/1/attitude_target"))
    t, v, p = _series(rec["uav/1/state"])
    assert np.abs(v[t > 6.0]).max() < 0.02
    sag = 10.0 - p[:, 2].min()
    # bound: P-only sink rate d/k_v (d = 25 N / m) for the time the clamped integrator needs to
    # reach d at its fastest rate k_vi,z * i_band,z
    cp, m = sc.uav["1"].quad_cascade, sc.uav["1"].quad.mass
    d = 25.0 / m
    assert 0.0 < sag < (d / cp.k_v[2]) * d / (cp.k_vi[2] * cp.i_band[2])
    print(f"quad hold under a 25 N load step: sag = {sag:.2f} m, height error at 8 s = {p[-1, 2] - 10.0:.3f} m")
    assert np.abs(p[-1] - p[t >= 6.0][0]).max() < 0.02  # then it holds where it is
    acts = rec["uav/1/actuators"]
    assert isinstance(acts[0], UavActuators) and len(acts[0].rotor_speeds) == 4
    tgt = rec["uav/1/attitude_target"][-1]
    assert isinstance(tgt, UavAttitudeTarget)
    assert tgt.thrust == pytest.approx(8.0 * sc.env.gravity + 25.0, rel=0.02)


def test_kinematic_uavs_integrate_scripted_commands_exactly():
    sc = load_steps([
        "uav.1.model=kinematic", "uav.2.model=kinematic",
        "nodes.autopilot1.enabled=false", "nodes.autopilot2.enabled=false",
    ])
    rec = run_lockstep(build_nodes(sc), DURATION)
    s1, s2 = rec["uav/1/state"][-1], rec["uav/2/state"][-1]
    # command stamped 5.0 s is used from the uav step starting at 5.0 s: 5 s at the new velocity
    assert s1.t == pytest.approx(DURATION)
    assert np.allclose(s1.position, [0.0, 2.0 * (DURATION - 5.0), 10.0], atol=1e-9)
    assert np.allclose(s2.position, [10.0, 0.0, 10.0 + 1.0 * (DURATION - 5.0)], atol=1e-9)
    assert s1.model == "kinematic" and s1.attach_point[2] == pytest.approx(s1.position[2] - 0.25)
    t, v, p = _series(rec["uav/1/state"])
    assert np.all(v[t < 5.0 - 1e-9] == 0.0)


def test_uav_node_ports_and_missing_inputs():
    sc = load_steps(["uav.1.model=quad", "uav.2.model=kinematic"])
    n1 = UavNode("uav1", sc, {"index": 1})
    assert n1.inputs == {"uav/1/actuators": UavActuators, "payload/attach/1": PayloadAttach, "env/wind": EnvWind}
    assert n1.outputs == {"uav/1/state": UavState}
    n2 = UavNode("uav2", sc, {"index": 2, "cmd_topic": "uav/2/cmd_ext"})
    assert set(n2.inputs) == {"uav/2/cmd_ext", "payload/attach/2", "env/wind"}
    # no inputs at all: quad holds its trim, hovering in place
    s0 = n1.initial()["uav/1/state"]
    assert s0.model == "quad" and s0.rotor_speed > 0 and s0.attach_point == [0.0, 0.0, 9.75]
    for k in range(200):
        n1.t_out = (k + 1) * TICK
        out = n1.step(k * TICK, TICK, {tp: None for tp in n1.inputs})
    s = out["uav/1/state"]
    assert np.allclose(s.velocity, 0.0, atol=1e-9) and np.allclose(s.position, [0.0, 0.0, 10.0], atol=1e-9)
    assert UavState.__struct_fields__ and all(getattr(s, f) is not None for f in UavState.__struct_fields__)
    ap = AutopilotNode("autopilot1", sc, {"index": 1})
    assert ap.inputs == {"uav/1/cmd_vel": UavCmdVel, "uav/1/state": UavState, "payload/attach/1": PayloadAttach}
    assert ap.outputs == {"uav/1/actuators": UavActuators, "uav/1/attitude_target": UavAttitudeTarget}
    # the cable force only where the stage reads it: not the X-Cell's, not the quad's on the observed moment
    for sets in (["uav.1.model=xcell"], ["uav.1.model=quad", 'uav.1.quad_cascade.moment_force="observed"']):
        ap = AutopilotNode("autopilot1", load_steps(sets + ["uav.2.model=kinematic"]), {"index": 1})
        assert ap.inputs == {"uav/1/cmd_vel": UavCmdVel, "uav/1/state": UavState}, sets


def test_bad_node_config_errors():
    sc = load_steps(["uav.2.model=kinematic", "uav.1.model=quad"])
    with pytest.raises(ValueError, match=r"params.index"):
        UavNode("uav1", sc, {})
    with pytest.raises(ValueError, match=r"no \[uav.3\]"):
        UavNode("uav3", sc, {"index": 3})
    with pytest.raises(ValueError, match="unknown key"):
        UavNode("uav1", sc, {"index": 1, "idx": 2})
    with pytest.raises(ValueError, match="cmd_topic: only for model = 'kinematic'"):
        UavNode("uav1", sc, {"index": 1, "cmd_topic": "x"})
    with pytest.raises(ValueError, match="kinematic"):
        AutopilotNode("autopilot2", sc, {"index": 2})
    bad = SimpleNamespace(uav=sc.uav, controller=SimpleNamespace(scripted=msgspec.convert(
        {"uav": [{"index": 5, "segments": []}]}, ScriptedParams)))
    with pytest.raises(ValueError, match=r"index 5 has no \[uav.5\]"):
        ScriptedNode("controller", bad, {})


def test_scripted_node_schedule():
    sp = msgspec.convert({"uav": [{"index": 1, "segments": [
        {"kind": "step", "t": 1.0, "velocity": [0, 2, 0]},
        {"kind": "ramp", "t": 2.0, "duration": 1.0, "velocity": [1, 0, 0], "yaw_rate": 0.4},
    ]}]}, ScriptedParams)
    sc = SimpleNamespace(uav={"1": None, "2": None}, controller=SimpleNamespace(scripted=sp))
    node = ScriptedNode("controller", sc, {})
    assert set(node.outputs) == {"uav/1/cmd_vel", "uav/2/cmd_vel"}
    assert ScriptedNode.default_period == 0.02
    got = {}
    for k in range(0, 200):
        node.t_out = (k + 1) * 0.02
        out = node.step(k * 0.02, 0.02, {})
        got[k + 1] = out
    c = got[50]["uav/1/cmd_vel"]  # t = 1.0: the step is on
    assert c.velocity == [0.0, 2.0, 0.0] and c.source == "scripted"
    assert got[49]["uav/1/cmd_vel"].velocity == [0.0, 0.0, 0.0]
    mid = got[125]["uav/1/cmd_vel"]  # t = 2.5: half-way through the ramp
    assert mid.velocity == pytest.approx([0.5, 1.0, 0.0]) and mid.yaw_rate == pytest.approx(0.2)
    assert got[200]["uav/1/cmd_vel"].velocity == [1.0, 0.0, 0.0]
    assert all(o["uav/2/cmd_vel"].velocity == [0.0, 0.0, 0.0] for o in got.values())


def test_scripted_params_validation():
    for bad, msg in (
        ({"uav": [{"index": 1, "segments": [{"kind": "ramp", "t": 1.0}]}]}, "ramp needs duration"),
        ({"uav": [{"index": 1, "segments": [{"t": 2.0}, {"t": 1.0}]}]}, "time order"),
        ({"uav": [{"index": 1, "segments": [{"kind": "jump", "t": 1.0}]}]}, "kind"),
        ({"uav": [{"index": 1}, {"index": 1}]}, "scheduled twice"),
        ({"uav": [{"index": 0}]}, "index"),
    ):
        with pytest.raises(msgspec.ValidationError, match=msg):
            msgspec.convert(bad, ScriptedParams)


def test_vehicle_steps_scenario_values():
    sc = load_steps()
    assert sc.run.duration == 20.0 and sc.payload.enabled is False
    assert sc.uav["1"].position == [0.0, 0.0, 10.0] and sc.uav["2"].position == [10.0, 0.0, 10.0]
    assert {n: d.kind for n, d in sc.nodes.items()} == {
        "uav1": "uav", "uav2": "uav", "autopilot1": "autopilot", "autopilot2": "autopilot", "controller": "controller"}
    assert sc.controller.kind == "scripted"
    assert resolve_kind("controller", sc.controller.kind) == "barlift.controller.scripted:ScriptedNode"
    sp = sc.controller.scripted
    assert sp.schedule(1)[0].velocity == [0.0, 2.0, 0.0] and sp.schedule(1)[0].t == 5.0
    assert sp.schedule(2)[0].velocity == [0.0, 0.0, 1.0] and sp.schedule(2)[0].t == 5.0


@pytest.mark.skipif(not _xcell_available(), reason="X-Cell not built yet")
def test_fast_paths_give_the_generic_messages(monkeypatch):
    """The uav node's ``step_state`` path and the autopilot's ``update_vector`` path (one call,
    no dicts) publish the same messages, byte for byte, as the generic ``step``/``state`` and
    ``update`` paths (steps, a wind, a load)."""
    from barlift.controller.adaptation_xcell import XCellAdaptation
    from barlift.sims.xcell import XCell

    topics = ("uav/1/state", "uav/2/state", "uav/1/actuators", "uav/2/attitude_target")

    def run():
        sc = load_steps()
        extra = [ConstantSource("env", sc, {"force": [1.0, -2.0, -25.0], "wind": [2.0, 0.5, 0.0]})]
        return run_lockstep(build_nodes(sc, extra), 6.0, record=topics)

    fast = run()
    monkeypatch.delattr(XCell, "step_state")
    monkeypatch.delattr(XCellAdaptation, "update_vector")
    monkeypatch.setattr(XCellAdaptation, "update", _former_update)
    generic = run()
    for tp in topics:
        assert len(fast[tp]) == len(generic[tp]) > 1000
        assert [msgspec.json.encode(m) for m in fast[tp]] == [msgspec.json.encode(m) for m in generic[tp]], tp


def _former_update(self, dt, cmd, state, *, f_ext=None, wind=None):
    """XCellAdaptation.update through the seven-array kernel call (without update_vector)."""
    from barlift.controller.adaptation_xcell import _cascade

    z = np.zeros(3)
    acc = state.get("acceleration")
    o = self._out
    _cascade(self._P, self._tbl, self.S, float(dt), np.asarray(cmd, dtype=float), np.asarray(state["velocity"], float),
             np.asarray(state["quaternion"], float), np.asarray(state["angular_velocity"], float),
             z if acc is None else np.asarray(acc, float), acc is not None,
             z if f_ext is None else np.asarray(f_ext, float), f_ext is not None,
             z if wind is None else np.asarray(wind, float), wind is not None, o)
    col, lon, lat, ped, thr, qw, qx, qy, qz, yr, thrust = o.tolist()
    return ({"collective": col, "lon": lon, "lat": lat, "pedal": ped, "throttle": thr},
            {"quaternion": [qw, qx, qy, qz], "yaw_rate": yr, "thrust": thrust})
