"""``autopilot`` node: the adaptation stage of UAV i on the bus (DESIGN §2, issue 4 items 4–5).

Params: ``index`` (int, 1-based UAV index i; vehicle ``[uav.i]``), ``cmd_topic`` (default
``uav/{i}/cmd_vel``), ``load_feedforward`` (default true: the payload's static load at t = 0,
:func:`barlift.sims.payload_node.initial_load`, is fed forward as a known slung-load weight;
the integrators take the rest).

Inputs: ``cmd_topic`` (:class:`UavCmdVel`, world velocity command and yaw rate),
``uav/{i}/state`` (:class:`UavState`), and ``payload/attach/{i}`` (:class:`PayloadAttach`: the
cable's force on the vehicle, a load cell at the hook) only when the stage reads it
(:func:`barlift.controller.adaptation.cable_force_used`); optional — absent in a run without a
payload — and given to the stage as the state's ``cable_force``.
Outputs: ``uav/{i}/actuators`` (:class:`UavActuators`), ``uav/{i}/attitude_target``
(:class:`UavAttitudeTarget`).

No command yet: zero velocity command (the velocity integrators hold the position). No state
yet (realtime start): the previous outputs (trim at t = 0). Realtime: a command older than
``[controller] stale_timeout`` (its producer, the controller, is lost or late), or the loss of
a node of kind ``controller``, makes the stage hold (zero velocity command) until a fresh
command arrives; the first hold raises a ``command_lost`` event. ``[uav.i] model = "kinematic"``
needs no autopilot: the node is then left out of the run (:meth:`AutopilotNode.applies`).

The t = 0 outputs are one cascade step evaluated on a throw-away copy of the stage at the
vehicle's initial state (its trim), so the stage's own integrators start untouched.
"""

from __future__ import annotations

import copy

from barlift.bus.messages import PayloadAttach, UavActuators, UavAttitudeTarget, UavCmdVel, UavState
from barlift.bus.node import Node
from barlift.controller.adaptation import cable_force_used, make_adaptation
from barlift.sims.vehicles import make_vehicle, node_index

_ACT_FIELDS = frozenset(f for f in UavActuators.__struct_fields__ if f not in ("t", "k"))
_ZERO3 = (0.0, 0.0, 0.0)
_STATE_FIELDS = ("position", "velocity", "quaternion", "angular_velocity", "yaw", "acceleration", "rotor_speed",
                 "attach_point", "attach_velocity")


def state_dict(msg: UavState) -> dict:
    """Vehicle state dict (the adaptation-stage input) from a ``uav/i/state`` message (keys
    :data:`_STATE_FIELDS`); optional fields the producer left out stay None, except
    ``acceleration`` (zeros)."""
    acc = msg.acceleration
    return {
        "position": msg.position,
        "velocity": msg.velocity,
        "quaternion": msg.quaternion,
        "angular_velocity": msg.angular_velocity,
        "yaw": msg.yaw,
        "acceleration": [0.0, 0.0, 0.0] if acc is None else acc,
        "rotor_speed": msg.rotor_speed,
        "attach_point": msg.attach_point,
        "attach_velocity": msg.attach_velocity,
    }


class AutopilotNode(Node):
    """Adaptation stage (:func:`barlift.controller.adaptation.make_adaptation`) of UAV i."""

    kind = "autopilot"
    default_period = 0.005

    @classmethod
    def applies(cls, scenario, params) -> bool:
        """Left out of the run when its UAV is kinematic (it integrates its command itself)."""
        u = scenario.uav.get(str(params.get("index")))
        return u is None or u.model != "kinematic"

    def __init__(self, name, scenario, params=None):
        super().__init__(name, scenario, params)
        self.index = i = node_index(name, scenario, self.params, {"index", "cmd_topic", "load_feedforward"})
        #: feed the payload's static load at t = 0 forward (a known slung-load weight trimmed in)
        self.load_ff = bool(self.params.get("load_feedforward", True))
        self.cfg = scenario.uav[str(i)]
        if self.cfg.model == "kinematic":
            raise ValueError(
                f"nodes.{name}: uav.{i}.model = 'kinematic' integrates its command itself and takes no "
                f"autopilot; remove the node or set nodes.{name}.enabled = false"
            )
        self.cmd_topic = str(self.params.get("cmd_topic", f"uav/{i}/cmd_vel"))
        self.state_topic = f"uav/{i}/state"
        self.act_topic = f"uav/{i}/actuators"
        self.target_topic = f"uav/{i}/attitude_target"
        self.inputs = {self.cmd_topic: UavCmdVel, self.state_topic: UavState}
        #: the measured cable force's topic when the stage reads it, else None
        self.attach_topic = f"payload/attach/{i}" if cable_force_used(self.cfg) else None
        if self.attach_topic is not None:
            self.inputs[self.attach_topic] = PayloadAttach
        self.outputs = {self.act_topic: UavActuators, self.target_topic: UavAttitudeTarget}
        self.adaptation = None
        #: the last outputs (actuator fields, target quaternion, yaw rate, thrust), re-sent with a
        #: new stamp while no state arrives
        self._last: tuple | None = None
        self._vector = None  # the stage's update_vector (flat fast path), if it has one
        self._zero = (0.0, 0.0, 0.0, 0.0)
        #: realtime: a command older than this (s) is not followed (the stage holds)
        self.cmd_timeout = float(getattr(scenario.controller, "stale_timeout", 0.25))
        self._holding = False
        self._controller_lost = False

    @staticmethod
    def _fields(act: dict, tgt: dict) -> tuple:
        """Message fields of the stage's ``update`` result (validated, as floats)."""
        if not act.keys() <= _ACT_FIELDS:
            bad = set(act) - _ACT_FIELDS
            raise ValueError(f"adaptation stage returned unknown actuator field(s) {sorted(bad)}; "
                             f"expected some of {sorted(_ACT_FIELDS)}")
        fields = {k: ([float(x) for x in v] if k == "rotor_speeds" else float(v)) for k, v in act.items()}
        q0, q1, q2, q3 = tgt["quaternion"]
        return fields, [float(q0), float(q1), float(q2), float(q3)], float(tgt["yaw_rate"]), float(tgt["thrust"])

    def _fields_vector(self, o: list) -> tuple:
        """Message fields of the stage's ``update_vector`` result (floats already)."""
        n = self._nvec
        return dict(zip(self._vec_fields, o)), o[n:n + 4], o[n + 4], o[n + 5]

    def _messages(self, f: tuple) -> dict:
        fields, q, yaw_rate, thrust = f
        t, k = self.t_out, self.k_out
        return {
            self.act_topic: UavActuators(t=t, k=k, **fields),
            self.target_topic: UavAttitudeTarget(t=t, k=k, quaternion=list(q), yaw_rate=yaw_rate, thrust=thrust),
        }

    def _period(self) -> float:
        nd = getattr(self.scenario, "nodes", {}).get(self.name)
        return float(nd.period) if nd is not None and nd.period else self.default_period

    def warmup(self) -> None:
        """Build the adaptation stage (trim table) and load its compiled step (numba cache) on a
        throw-away copy, before t = 0."""
        self.adaptation = make_adaptation(self.cfg, self.scenario.env)
        st0 = make_vehicle(self.cfg, self.scenario.env).state()
        copy.deepcopy(self.adaptation).update(self._period(), self._zero, st0)

    def initial(self):
        from barlift.sims.payload_node import initial_load

        env = self.scenario.env
        if self.adaptation is None:  # else built, untouched, by warmup()
            self.adaptation = make_adaptation(self.cfg, env)
        load = initial_load(self.scenario)
        load = None if load is None else load[self.index - 1]
        #: the feed-forward hint as a list (cheaper to hand to the stage at every step)
        self.f_ff = [float(x) for x in load] if self.load_ff and load is not None else None
        st0 = make_vehicle(self.cfg, env, f_ext=load).state()
        probe = copy.deepcopy(self.adaptation)
        self._last = self._fields(*probe.update(self._period(), self._zero, st0, f_ext=self.f_ff))
        self._vector = getattr(self.adaptation, "update_vector", None)
        if self._vector is not None:
            self._vec_fields = tuple(self.adaptation.vector_fields)
            self._nvec = len(self._vec_fields)
            if not set(self._vec_fields) <= _ACT_FIELDS - {"rotor_speeds"}:
                raise ValueError(f"adaptation stage vector_fields {self._vec_fields}: expected scalar fields of "
                                 f"UavActuators ({sorted(_ACT_FIELDS - {'rotor_speeds'})})")
        return self._messages(self._last)

    def _stale_command(self, t: float) -> bool:
        """Realtime: hold (True) while the command is older than ``cmd_timeout`` or after the
        loss of the controller; a ``command_lost`` event when the hold begins."""
        age = self.input_age.get(self.cmd_topic, 0.0)
        hold = self._controller_lost or age > self.cmd_timeout
        if hold and not self._holding:
            why = "the controller was lost" if self._controller_lost else f"command age {age:.3f} s > {self.cmd_timeout:.3f} s"
            self.event("command_lost", f"{self.cmd_topic}: {why}; holding (zero velocity command)")
        self._holding = hold
        return hold

    def on_node_lost(self, name: str) -> None:
        nd = getattr(self.scenario, "nodes", {}).get(name)
        if nd is not None and nd.kind in ("controller", "formation", "scripted"):
            self._controller_lost = True

    def step(self, t, dt, inputs):
        if self._last is None:
            self.initial()
        st = inputs.get(self.state_topic)
        if st is not None:
            c = inputs.get(self.cmd_topic)
            if c is not None and self.mode == "realtime" and self._stale_command(t):
                c = None
            cmd = self._zero if c is None else [*c.velocity, c.yaw_rate]
            if self._vector is not None:  # the same numbers as update(), without the dicts
                acc = st.acceleration
                self._last = self._fields_vector(self._vector(
                    dt, cmd, st.velocity, st.quaternion, st.angular_velocity, _ZERO3 if acc is None else acc,
                    self.f_ff))
            else:
                sd = state_dict(st)
                att = inputs.get(self.attach_topic) if self.attach_topic is not None else None
                if att is not None:
                    sd["cable_force"] = att.force
                self._last = self._fields(*self.adaptation.update(dt, cmd, sd, f_ext=self.f_ff))
        return self._messages(self._last)
