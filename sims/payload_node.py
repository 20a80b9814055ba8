"""The ``payload`` node (DESIGN §2): adapts :class:`barlift.sims.payload.Payload` to the bus.

Inputs (any may be None — no producer — and is then treated as described):

- ``uav/{i}/state`` (:class:`UavState`, i = 1, 2; node param ``uav_topic``, a template with
  ``{i}``, reads another topic, e.g. ``uav/{i}/truth`` when an autopilot link publishes its own
  ``uav/{i}/state``): the attachment point is ``attach_point`` /
  ``attach_velocity`` when present, else position + R·[0, 0, −attach_offset] (``attach_offset``
  from ``[uav.i]``) with velocity v + R·(ω × [0, 0, −attach_offset]). The sample is extrapolated
  with its velocity from its stamp to the start of the period, then the point moves with that
  velocity through the inner steps. None: the attachment point holds still where it is.
- ``ugv/{j}/state`` (:class:`UgvState`, j = 1, 2): platform j centred on the control point
  ``position`` at ``platform_height``, oriented along ``heading``, moving with ``velocity`` (or
  ``speed``·[cos, sin] of the heading) and ``yaw_rate``. None: no platform j.
- ``env/wind`` (:class:`EnvWind`): uniform wind. None: still air.

Outputs: ``payload/attach/{i}`` (force of cable i on UAV i averaged over the period, world N,
and the attachment point at the end of the period), ``payload/state`` (NOTES §3 quantities; α
from the UAV positions as the reference segment; ``contact_force[j]`` = normal force of robot j
on bar end j, averaged over the period; ``in_contact[j]`` = bar end j on robot j at the last
inner step; ``ground_contacts`` / ``body_contacts`` = periods so far that ended with a bar point
on the ground / inside a robot's body, :mod:`barlift.sims.robot_body`) and, decimated (``[payload] cables_period`` or node param ``cables_period``, s),
``payload/cables`` (each cable's attachment point then its 40 masses).

Initial state: attachment points from ``[uav.i] position`` (level attitude) and
``attach_offset``; shape ``[payload] initial_shape`` (default the static hang), then swung by
``[payload] initial_alpha`` about the attachment segment line; every mass moves with the mean
initial UAV velocity.
"""

from __future__ import annotations

import math

import numpy as np

from barlift.bus.messages import EnvWind, PayloadAttach, PayloadCables, PayloadState, UavState, UgvState
from barlift.bus.node import Node
from barlift.sims import robot_body
from barlift.sims.frames import quat_to_matrix
from barlift.sims.payload import (
    U_ATT,
    U_ATTV,
    U_PLAT,
    U_REF,
    U_REFV,
    U_WIND,
    Payload,
    PayloadOutputs,
    check_inner_dt,
    input_size,
)

_PARAMS = {"cables_period", "uav_topic"}
_NO_PLATFORM = np.array([0.0, 0.0, -1.0e9, 0.0, 0.0, 0.0, 0.0])


class PayloadNode(Node):
    """Two cables + bar; kind ``payload``; default period 1 ms (the exchange period)."""

    kind = "payload"
    default_period = 0.001

    def __init__(self, name, scenario, params=None):
        super().__init__(name, scenario, params)
        unknown = set(self.params) - _PARAMS
        if unknown:
            raise ValueError(
                f"nodes.{name}.params: unknown key(s) {sorted(unknown)}: expected any of {sorted(_PARAMS)}"
            )
        for i in (1, 2):
            if str(i) not in scenario.uav:
                raise ValueError(f"uav.{i}: the payload node needs a [uav.{i}] section (initial position)")
        cp = self.params.get("cables_period", scenario.payload.cables_period)
        if not isinstance(cp, int | float) or not cp > 0:
            raise ValueError(f"nodes.{name}.params.cables_period: expected a positive number of s, got {cp!r}")
        self.cables_period = float(cp)
        check_inner_dt(scenario.payload)
        ut = self.params.get("uav_topic", "uav/{i}/state")
        if not isinstance(ut, str) or "{i}" not in ut:
            raise ValueError(f"nodes.{name}.params.uav_topic: expected a topic with '{{i}}' (e.g. 'uav/{{i}}/truth'), got {ut!r}")
        self._uav_topics = (ut.format(i=1), ut.format(i=2))
        self.inputs = {
            self._uav_topics[0]: UavState,
            self._uav_topics[1]: UavState,
            "ugv/1/state": UgvState,
            "ugv/2/state": UgvState,
            "env/wind": EnvWind,
        }
        self.outputs = {
            "payload/attach/1": PayloadAttach,
            "payload/attach/2": PayloadAttach,
            "payload/state": PayloadState,
            "payload/cables": PayloadCables,
        }
        self.output_periods = {"payload/cables": self.cables_period}
        self.offsets = [float(scenario.uav[str(i)].attach_offset) for i in (1, 2)]
        self.model: Payload | None = None
        # the model's flat input vector (Payload.advance) and views of its parts
        self._u = np.zeros(input_size(2))
        u = self._u
        self._att = u[U_ATT:U_ATTV].reshape(2, 3)
        self._attv = u[U_ATTV:U_REF].reshape(2, 3)
        self._ref = u[U_REF:U_REFV].reshape(2, 3)
        self._ref_vel = u[U_REFV:U_WIND].reshape(2, 3)
        self._wind = u[U_WIND:U_PLAT]
        self._plat = u[U_PLAT:].reshape(2, 7)
        self._plat[:] = _NO_PLATFORM
        self._steps = 0
        self._dt: float | None = None
        self._layout: dict | None = None  # Payload.output_layout of the flat output buffer
        ugv = getattr(scenario, "ugv", None)
        self._body = (float(getattr(ugv, "a", 0.15)), tuple(getattr(ugv, "body_size", (0.511, 0.40))),
                      float(getattr(ugv, "body_offset", -0.045)), float(scenario.payload.contact_depth))
        self.ground_contacts = 0  # periods ending with a bar point on the ground / in a robot body
        self.body_contacts = 0

    def _count_contacts(self, e1z: float, e2z: float, ends) -> None:
        """Count this period's bar–ground and bar–robot-body contacts (sims/robot_body.py); a bar
        whose ends are both above every body top needs no test."""
        a, body, off, depth = self._body
        top = max(float(self._plat[0, 2]), float(self._plat[1, 2])) - depth
        if min(e1z, e2z) >= max(top, 0.0):
            return
        g, hits = robot_body.bar_contacts(ends, self._plat, a, body, off, depth)
        self.ground_contacts += int(g)
        self.body_contacts += int(any(hits))

    # ------------------------------------------------------------------ lifecycle
    def _build(self) -> Payload:
        if self.model is None:
            env = self.scenario.env
            self.model = Payload(self.scenario.payload, rho=env.air_density, g=env.gravity)
        return self.model

    def warmup(self) -> None:
        self._build().warmup()

    def initial(self):
        m = self._build()
        sp = self.scenario.payload
        for c, i in enumerate((1, 2)):
            u = self.scenario.uav[str(i)]
            self._ref[c] = u.position
            self._ref_vel[c] = u.velocity
            self._att[c] = np.asarray(u.position, dtype=float) - np.array([0.0, 0.0, self.offsets[c]])
        self._attv[:] = self._ref_vel
        m.reset(self._att, shape=sp.initial_shape, alpha=sp.initial_alpha, velocity=self._ref_vel.mean(axis=0))
        m.attach_vel[:] = self._attv
        out = m.outputs(self._plat, ref_pos=self._ref, ref_vel=self._ref_vel)
        return self._messages(out, True)

    # ------------------------------------------------------------------ step
    def _read_uav(self, c: int, msg: UavState | None, t: float) -> None:
        if msg is None:  # no producer: hold the attachment point still
            self._att[c] = self.model.attach[c]
            self._attv[c] = 0.0
            self._ref_vel[c] = 0.0
            return
        if msg.attach_point is not None:
            # plain floats: the same IEEE operations as the array expressions below, cheaper
            v = msg.velocity
            ap = msg.attach_point
            av = msg.attach_velocity if msg.attach_velocity is not None else v
            age = max(0.0, t - msg.t)
            pos = msg.position
            self._att[c] = [ap[0] + av[0] * age, ap[1] + av[1] * age, ap[2] + av[2] * age]
            self._attv[c] = av
            self._ref[c] = [pos[0] + v[0] * age, pos[1] + v[1] * age, pos[2] + v[2] * age]
            self._ref_vel[c] = v
            return
        v = np.asarray(msg.velocity, dtype=float)
        R = quat_to_matrix(msg.quaternion)
        o = self.offsets[c]
        wx, wy, _ = msg.angular_velocity
        ap = np.asarray(msg.position, dtype=float) - o * R[:, 2]
        # ω × r_b with r_b = [0, 0, −o] (body FLU) is [−o ωy, o ωx, 0]
        av = v + o * (wx * R[:, 1] - wy * R[:, 0])
        age = max(0.0, t - msg.t)
        self._att[c] = ap + av * age
        self._attv[c] = av
        self._ref[c] = np.asarray(msg.position, dtype=float) + v * age
        self._ref_vel[c] = v

    def _read_ugv(self, j: int, msg: UgvState | None, t: float) -> None:
        if msg is None:
            self._plat[j] = _NO_PLATFORM
            return
        if msg.velocity is not None:
            vx, vy = msg.velocity
        else:
            vx, vy = msg.speed * math.cos(msg.heading), msg.speed * math.sin(msg.heading)
        age = max(0.0, t - msg.t)
        row = self._plat[j]
        row[0] = msg.position[0] + vx * age
        row[1] = msg.position[1] + vy * age
        row[2] = msg.platform_height
        row[3] = msg.heading + msg.yaw_rate * age
        row[4] = vx
        row[5] = vy
        row[6] = msg.yaw_rate

    def step(self, t, dt, inputs):
        m = self.model if self.model is not None else self._build()
        for c, topic in enumerate(self._uav_topics):
            self._read_uav(c, inputs.get(topic), t)
        for j in (0, 1):
            self._read_ugv(j, inputs.get(f"ugv/{j + 1}/state"), t)
        w = inputs.get("env/wind")
        self._wind[:] = w.velocity if w is not None else 0.0
        b = m.advance(dt, self._u)
        self._steps += 1
        self._dt = dt
        stamp = t + dt
        n = stamp / self.cables_period
        return self._messages_flat(b, abs(n - round(n)) < 1e-6)

    def _messages_flat(self, b: np.ndarray, cables: bool) -> dict:
        """:meth:`_messages` from the flat output buffer of :meth:`Payload.advance` (the same
        values; one ``tolist`` instead of one per field)."""
        lay = self._layout
        if lay is None:
            lay = self._layout = Payload.output_layout(self.model.nc, self._plat.shape[0])
        npl = self._plat.shape[0]
        cb, cn, ic = lay["cb"], lay["cn"], lay["ic"]
        v = b[:cb].tolist()
        f = [v[0:3], v[3:6]]
        self._count_contacts(v[14], v[17], [v[12:15], v[15:18]])
        out = {
            "payload/attach/1": self.msg(PayloadAttach, force=f[0], point=v[6:9]),
            "payload/attach/2": self.msg(PayloadAttach, force=f[1], point=v[9:12]),
            "payload/state": self.msg(
                PayloadState,
                bar_ends=[v[12:15], v[15:18]],
                bar_end_velocities=[v[18:21], v[21:24]],
                bar_center=v[24:27],
                bar_yaw=v[27],
                bar_pitch=v[28],
                alpha=v[29],
                alpha_dot=v[30],
                cable_force=f,
                contact_force=[v[cn], v[cn + npl + 1]],
                in_contact=[v[ic] > 0.0, v[ic + npl + 1] > 0.0],
                ground_contacts=self.ground_contacts,
                body_contacts=self.body_contacts,
            ),
        }
        if cables:
            out["payload/cables"] = self.msg(PayloadCables, points=b[cb:].reshape(2, self.model.nc + 1, 3).tolist())
        return out

    def _messages(self, o: PayloadOutputs, cables: bool) -> dict:
        f = o.attach_force.tolist()
        p = o.attach_point.tolist()
        out = {
            "payload/attach/1": self.msg(PayloadAttach, force=f[0], point=p[0]),
            "payload/attach/2": self.msg(PayloadAttach, force=f[1], point=p[1]),
            "payload/state": self.msg(
                PayloadState,
                bar_ends=o.bar_ends.tolist(),
                bar_end_velocities=o.bar_end_velocities.tolist(),
                bar_center=o.bar_center.tolist(),
                bar_yaw=o.bar_yaw,
                bar_pitch=o.bar_pitch,
                alpha=o.alpha,
                alpha_dot=o.alpha_dot,
                cable_force=f,
                contact_force=[float(o.contact_force[0, 0]), float(o.contact_force[1, 1])],
                in_contact=[bool(o.in_contact[0, 0]), bool(o.in_contact[1, 1])],
                ground_contacts=self.ground_contacts,
                body_contacts=self.body_contacts,
            ),
        }
        if cables:
            out["payload/cables"] = self.msg(PayloadCables, points=o.cables.tolist())
        return out

    def status(self):
        m = self.model
        if m is None or self._dt is None:
            return {}
        n, h = m.inner_steps(self._dt)
        return {"inner_dt": h, "inner_steps": n, "steps": self._steps}


def initial_load(scenario) -> np.ndarray | None:
    """Forces (2, 3) (world ENU, N) the payload exerts on UAVs 1 and 2 at t = 0 — exactly what
    the payload node publishes then — or None when the scenario has no payload node. Vehicles
    start trimmed for it and autopilots take it as their static load feed-forward, so a run
    starts from a steady loaded hover rather than from an unloaded trim that drops."""
    if not getattr(scenario.payload, "enabled", True):
        return None
    if not any(nd.kind == "payload" and nd.enabled for nd in scenario.nodes.values()):
        return None
    if any(str(i) not in scenario.uav for i in (1, 2)):
        return None
    key = _load_key(scenario)
    if key not in _LOAD_CACHE:
        node = PayloadNode("payload", scenario, {})
        msgs = node.initial()
        _LOAD_CACHE[key] = np.array([msgs[f"payload/attach/{i}"].force for i in (1, 2)])
    return _LOAD_CACHE[key].copy()


_LOAD_CACHE: dict = {}


def _load_key(scenario) -> bytes:
    import msgspec

    return msgspec.msgpack.encode((scenario.payload, scenario.env, {k: scenario.uav[k] for k in ("1", "2")}))
