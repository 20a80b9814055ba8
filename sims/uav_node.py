"""``uav`` node: one vehicle model on the bus (DESIGN §2, issue 4 item 5).

Params: ``index`` (int, 1-based UAV index i; the model is ``[uav.i]``), ``cmd_topic``
(kinematic only, default ``uav/{i}/cmd_vel``).

Inputs:
- ``uav/{i}/actuators`` (:class:`UavActuators`) for ``model = "xcell" | "quad"``, or
  ``cmd_topic`` (:class:`UavCmdVel`) for ``model = "kinematic"``;
- ``payload/attach/{i}`` (:class:`PayloadAttach`): cable force (world, N) at the attachment point;
- ``env/wind`` (:class:`EnvWind`): wind velocity (world, m/s).

Missing inputs (None): zero force, calm air, hold still (kinematic), the model's trim
actuators for dynamic models (its ``trim_actuators()``, else the actuator fields of its
``trim_point`` dict, else its initial ``ctrl``/previous command: an empty dict).

Output: ``uav/{i}/state`` (:class:`UavState`, every optional field filled, ``model`` = model name).
"""

from __future__ import annotations

import numpy as np

from barlift.bus.messages import EnvWind, PayloadAttach, UavActuators, UavCmdVel, UavState
from barlift.bus.node import Node
from barlift.sims.vehicles import make_vehicle

_ACT_FIELDS = tuple(f for f in UavActuators.__struct_fields__ if f not in ("t", "k"))


def node_index(name: str, scenario, params: dict, allowed: set[str]) -> int:
    """Validated 1-based UAV index from node params (shared by the uav and autopilot nodes)."""
    unknown = set(params) - allowed
    if unknown:
        raise ValueError(f"nodes.{name}.params: unknown key(s) {sorted(unknown)}; expected {sorted(allowed)}")
    idx = params.get("index")
    if isinstance(idx, bool) or not isinstance(idx, int) or idx < 1:
        raise ValueError(f"nodes.{name}.params.index: expected a UAV index (int >= 1), got {idx!r}")
    if str(idx) not in scenario.uav:
        raise ValueError(f"nodes.{name}.params.index = {idx}: no [uav.{idx}] section (have {sorted(scenario.uav)})")
    return idx


def trim_actuators(model) -> dict:
    """The actuator inputs that hold ``model`` at its initial trim (see the module docstring)."""
    f = getattr(model, "trim_actuators", None)
    if callable(f):
        return dict(f())
    tp = getattr(model, "trim_point", None)
    if isinstance(tp, dict):
        return {k: float(tp[k]) for k in _ACT_FIELDS if k in tp and np.isscalar(tp[k])}
    return {}


def state_message(node: Node, st: dict, model: str) -> UavState:
    """UavState from a vehicle state dict (see :func:`barlift.sims.vehicles.make_vehicle`)."""
    rs = st.get("rotor_speed", 0.0)
    if not np.isscalar(rs):
        rs = float(np.mean(rs))
    return node.msg(
        UavState,
        position=list(st["position"]),
        velocity=list(st["velocity"]),
        quaternion=list(st["quaternion"]),
        angular_velocity=list(st["angular_velocity"]),
        yaw=float(st["yaw"]),
        acceleration=list(st["acceleration"]),
        rotor_speed=float(rs),
        attach_point=list(st["attach_point"]),
        attach_velocity=list(st["attach_velocity"]),
        model=model,
    )


class UavNode(Node):
    """Vehicle model of ``[uav.i]`` (xcell, quad or kinematic), stepped at the node period."""

    kind = "uav"
    default_period = 0.001

    def __init__(self, name, scenario, params=None):
        super().__init__(name, scenario, params)
        self.index = i = node_index(name, scenario, self.params, {"index", "cmd_topic"})
        self.cfg = scenario.uav[str(i)]
        self.model_name = self.cfg.model
        self.kinematic = self.model_name == "kinematic"
        if self.kinematic:
            self.cmd_topic = str(self.params.get("cmd_topic", f"uav/{i}/cmd_vel"))
            self.inputs = {self.cmd_topic: UavCmdVel}
        else:
            if "cmd_topic" in self.params:
                raise ValueError(
                    f"nodes.{name}.params.cmd_topic: only for model = 'kinematic' (uav.{i}.model = "
                    f"{self.model_name!r} takes uav/{i}/actuators)"
                )
            self.cmd_topic = f"uav/{i}/actuators"
            self.inputs = {self.cmd_topic: UavActuators}
        self.attach_topic = f"payload/attach/{i}"
        self.state_topic = f"uav/{i}/state"
        self.inputs[self.attach_topic] = PayloadAttach
        self.inputs["env/wind"] = EnvWind
        self.outputs = {self.state_topic: UavState}
        self.model = None
        self._trim: dict = {}
        self._zero3 = np.zeros(3)

    def _load(self):
        if self.kinematic:
            return None
        from barlift.sims.payload_node import initial_load

        load = initial_load(self.scenario)
        return None if load is None else load[self.index - 1]

    def _build(self):
        return make_vehicle(self.cfg, self.scenario.env, f_ext=self._load())

    def warmup(self) -> None:
        m = self._build()  # compiles (or loads) the numba step
        m.step(self.default_period, trim_actuators(m), np.zeros(3), np.zeros(3))

    def initial(self):
        self.model = self._build()
        self._trim = trim_actuators(self.model)
        return {self.state_topic: state_message(self, self.model.state(), self.model_name)}

    def step(self, t, dt, inputs):
        if self.model is None:
            self.initial()
        cmd = inputs.get(self.cmd_topic)
        if cmd is None:
            act = self._trim
        elif self.kinematic:
            act = {"velocity": cmd.velocity, "yaw_rate": cmd.yaw_rate}
        else:
            act = {f: getattr(cmd, f) for f in _ACT_FIELDS}
        att = inputs.get(self.attach_topic)
        wind = inputs.get("env/wind")
        f_ext = self._zero3 if att is None else np.asarray(att.force, dtype=float)
        w = self._zero3 if wind is None else np.asarray(wind.velocity, dtype=float)
        self.model.step(dt, act, f_ext, w)
        return {self.state_topic: state_message(self, self.model.state(), self.model_name)}
