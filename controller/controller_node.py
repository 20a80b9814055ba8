"""The ``controller`` node: the null-space formation controller on the bus (DESIGN §2, §3).

Kind ``formation`` (scenario ``[controller] kind = "formation"``), period 20 ms.

Inputs (any may be None — no producer or nothing received yet):
``uav/1/state``, ``uav/2/state`` (required to control: without both the node holds, zero
commands; their velocities and yaw rates are q̇ for the anti-sway lead), ``payload/state`` (bar
centre, ends and their velocities, yaw, pitch, α, α̇, cable forces, contacts; without it the
model bar of eqs. (4)–(5) with α = 0 stands in and the weight task is idle),
``ugv/1/state``, ``ugv/2/state`` (without both: no robot commands are computed — zero
``ugv/j/cmd_vel`` — and no landing), ``env/obstacles``, ``controller/command``
(:class:`barlift.bus.messages.ControllerCommand`, realtime runs only; no node produces it).

Live steering (realtime runs; a lockstep run never delivers a command, so it stays a function
of scenario and seed): ``set`` changes parameters of :func:`steerable` — each validated by the
scenario's own typing (the :class:`ControllerParams` / :class:`LandingParams` structs, the
same constraints and the same ``invalid value for 'KEY': ...`` reason as a refused ``--set``)
and used from this step on (:meth:`FormationController.retune`); ``land`` starts the landing
stage now (from navigation, with both robots' states), ``hold`` outputs zero velocity commands
(stage ``hold``) until ``resume``. Each outcome is a ``run/events`` entry stamped with this
step's output time: ``param_set`` (``NAME: OLD -> NEW``), ``param_refused`` (the reason, the
value kept), ``command``, ``command_refused`` (the reason), each ending in ``[ID]`` of the
command. A command is applied once (by its id); commands sent faster than one per step
(20 ms) replace each other (the realtime input keeps the latest).

Outputs every step: ``uav/1/cmd_vel``, ``uav/2/cmd_vel`` (v_c,i: world velocity and yaw rate),
``ugv/1/cmd_vel``, ``ugv/2/cmd_vel`` (v_m,c,j: world control-point velocity),
``controller/status`` (:class:`barlift.bus.messages.ControllerStatus`). Events on
``run/events``: ``stage_switch``, ``touchdown``, ``settled``, ``failsafe``, and from the
landing guard (controller/landing.py) ``go_around``, ``landing_hold``; ``settle_lost`` when a
settle breaks.

Pre-flight gate (:mod:`barlift.controller.preflight`): when UAVs are flown through
flight-controller links (:func:`barlift.sims.vehicles.mission_gated`; ``controller.preflight =
"off"`` disables it) the node also reads ``uav/N/link`` of each and publishes ``run/mission``
(:class:`barlift.bus.messages.MissionClock`) every step; it holds in stage ``preflight`` (zero
commands, no stale-input failsafe; event ``preflight``) until every link is ready, then starts
the mission (event ``mission_start``; the trajectory and the weight schedule run on
``t − t_start``, the startup grace counts from ``t_start``). A link not ready within
``controller.preflight_timeout`` s fails the run: events ``preflight_timeout`` and
``node_error`` with the reason (every vehicle not ready, its link stage, its autopilot's mode
and last words), then the node raises with it at its next step (the run ends ``failed``).

Failsafe (latched, zero velocity commands = hover / hold): in realtime mode when, after
``controller.startup_grace`` s, a UAV state — or the payload / a robot state once it has been
received — is older than ``controller.stale_timeout`` (``self.input_age``), or when the engine
reports a lost node (:meth:`ControllerNode.on_node_lost`).

Model geometry: ℓB and ℓC from ``[controller] bar_length / cable_length`` when set, else from
``[payload]`` (fields ``bar_length``; ``cable_length`` or ``n_links`` × ``link_length``),
else NOTES §4 (2.0 m, 4.0 m); the attachment offset from ``[uav.i] attach_offset``; the bar
weight from ``[payload] bar_mass`` × ``env.gravity`` (default 4.75 kg).
"""

from __future__ import annotations

import json
import math

import msgspec
import numpy as np

from barlift.bus.messages import (
    ControllerCommand,
    ControllerErrors,
    ControllerStatus,
    EnvObstacles,
    MissionClock,
    PayloadState,
    UavCmdVel,
    UavLink,
    UavState,
    UgvCmdVel,
    UgvState,
)
from barlift.bus.node import Node
from barlift.controller import tasks as tk
from barlift.controller.formation import (
    ControllerParams,
    FormationController,
    LandingParams,
    Measurement,
    blend_default,
)
from barlift.controller.preflight import PreflightGate
from barlift.controller.supervisor import FAILSAFE, IDLE, LANDING, NAVIGATION, RENDEZVOUS, SETTLED
from barlift.sims.ground import UgvParams
from barlift.sims.paths import PlanarPathParams
from barlift.sims.vehicles import mission_gated

UAV_TOPICS = ("uav/1/state", "uav/2/state")
UGV_TOPICS = ("ugv/1/state", "ugv/2/state")
COMMAND_TOPIC = "controller/command"
#: [controller] fields fixed for a run: the model (geometry, potential exponent) and the schedule
_FIXED = frozenset({"n", "lam", "bar_length", "cable_length", "rho_schedule"})


def _plain(v) -> bool:
    return isinstance(v, bool | int | float) or (
        isinstance(v, list) and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v))


def steerable(cp: ControllerParams, lp: LandingParams) -> dict[str, object]:
    """The parameters a live ``set`` may change: ``controller.NAME`` / ``landing.NAME`` -> value,
    every bool, number or list of numbers of ``[controller]`` (gains, d band, filters, anti-sway,
    failsafe timeouts) but the model's (:data:`_FIXED`), and of ``[landing]``."""
    out: dict[str, object] = {}
    for sec, obj, fixed in (("controller", cp, _FIXED), ("landing", lp, frozenset())):
        for f in msgspec.structs.fields(obj):
            v = getattr(obj, f.name)
            if f.name not in fixed and _plain(v):
                out[f"{sec}.{f.name}"] = v
    return out


def _first_attr(obj, names, default):
    for n in names:
        v = getattr(obj, n, None)
        if v is not None:
            return v
    return default


def geometry_from_scenario(scenario) -> tuple[tk.Geometry, float]:
    """(Geometry, bar weight N) of the controller model for a scenario (see module docstring)."""
    cp: ControllerParams = getattr(scenario, "controller", None) or ControllerParams()
    pay = getattr(scenario, "payload", None)
    lB = cp.bar_length or _first_attr(pay, ("bar_length",), 2.0)
    lC = cp.cable_length
    if lC is None:
        lC = _first_attr(pay, ("cable_length",), None)
        if lC is None:
            n, ll = getattr(pay, "n_links", None), getattr(pay, "link_length", None)
            lC = n * ll if n and ll else 4.0
    offs = []
    uav = getattr(scenario, "uav", {}) or {}
    for k in ("1", "2"):
        if k in uav:
            offs.append(float(uav[k].attach_offset))
    off = sum(offs) / len(offs) if offs else 0.25
    mass = _first_attr(pay, ("bar_mass",), 4.75)
    env = getattr(scenario, "env", None)
    g = getattr(env, "gravity", 9.7917) if env is not None else 9.7917
    return tk.Geometry(float(lB), float(lC), off, cp.lam), float(mass) * float(g)


def flown_models(scenario) -> list[str]:
    """The UAV models that barlift's own adaptation stages fly (nodes autopilot1/2 of kind
    ``autopilot`` enabled), for :func:`~barlift.controller.formation.blend_default`; a vehicle
    flown by anything else (an ArduPilot link) counts as ``"external"``."""
    uav = getattr(scenario, "uav", None) or {}
    nodes = getattr(scenario, "nodes", None) or {}
    out = []
    for k, u in sorted(uav.items()):
        spec = nodes.get(f"autopilot{k}")
        own = spec is None or (spec.enabled and spec.kind == "autopilot")
        out.append(u.model if own else "external")
    return out


class ControllerNode(Node):
    """Formation controller node (kind ``formation``)."""

    kind = "formation"
    default_period = 0.02

    def __init__(self, name, scenario, params=None):
        super().__init__(name, scenario, params)
        self.cp: ControllerParams = getattr(scenario, "controller", None) or ControllerParams()
        self.lp: LandingParams = blend_default(getattr(scenario, "landing", None) or LandingParams(),
                                               flown_models(scenario))
        ugv = getattr(scenario, "ugv", None)
        self.path: PlanarPathParams = getattr(ugv, "path", None) or PlanarPathParams()
        self.ugv_a = float(getattr(ugv, "a", 0.15)) if ugv is not None else 0.15
        self.geom, self.bar_weight = geometry_from_scenario(scenario)
        lim = getattr(ugv, "limits", None)
        #: the robots' (a, ω_max) for landing.robot_turn_bound (None: unlimited robots)
        self.robot_turn = (self.ugv_a, float(lim.max_yaw_rate)) if lim is not None and lim.enabled else None
        #: the robots' platform (length, width) m for landing.platform_edge
        plat = tuple(getattr(ugv, "platform_size", None) or UgvParams().platform_size)
        self.ctl = FormationController(self.cp, self.lp, self.path, self.geom, self.bar_weight, self.robot_turn,
                                       plat)
        self.inputs = {
            "uav/1/state": UavState,
            "uav/2/state": UavState,
            "payload/state": PayloadState,
            "ugv/1/state": UgvState,
            "ugv/2/state": UgvState,
            "env/obstacles": EnvObstacles,
            COMMAND_TOPIC: ControllerCommand,
        }
        self.outputs = {
            "uav/1/cmd_vel": UavCmdVel,
            "uav/2/cmd_vel": UavCmdVel,
            "ugv/1/cmd_vel": UgvCmdVel,
            "ugv/2/cmd_vel": UgvCmdVel,
            "controller/status": ControllerStatus,
        }
        #: pre-flight gate (module docstring): the UAVs flown through links
        self.gated = mission_gated(scenario)
        self.gate = PreflightGate(self.gated, self.cp.preflight_timeout)
        for i in self.gated:
            self.inputs[f"uav/{i}/link"] = UavLink
        if self.gated:
            self.outputs["run/mission"] = MissionClock
        self._seen: set[str] = set()
        self._qm_prev: tuple[float, np.ndarray] | None = None
        self.steps = 0
        self._cmd_id = ""  # the last live command applied
        self.held = False  # a live `hold` is in force

    # ------------------------------------------------------------------------------------------
    def _outputs(self, out, stage: str | None = None) -> dict:
        v, st = out.v_c.tolist(), out.status
        vm = [0.0, 0.0, 0.0, 0.0] if out.v_mc is None else out.v_mc.tolist()
        t, k = self.t_out, self.k_out  # the stamp being produced (as self.msg)
        res = {
            "uav/1/cmd_vel": UavCmdVel(t=t, k=k, velocity=v[0:3], yaw_rate=v[3]),
            "uav/2/cmd_vel": UavCmdVel(t=t, k=k, velocity=v[4:7], yaw_rate=v[7]),
            "ugv/1/cmd_vel": UgvCmdVel(t=t, k=k, velocity=vm[0:2]),
            "ugv/2/cmd_vel": UgvCmdVel(t=t, k=k, velocity=vm[2:4]),
        }
        err = {k: (None if x is None else float(x)) for k, x in st["errors"].items()}
        res["controller/status"] = ControllerStatus(
            t=t,
            k=k,
            stage=stage or st["stage"],
            V=float(st["V"]),
            errors=ControllerErrors(**err),
            d=float(st["d"]),
            gamma1=float(st["gamma1"]),
            gamma2=float(st["gamma2"]),
            rho=float(st["rho"]),
            force_raw=[float(x) for x in st["force_raw"]],
            force_filtered=[float(x) for x in st["force_filtered"]],
            reference=[float(x) for x in st["reference"]],
            reference_velocity=st.get("reference_velocity"),
            uav_reference=st.get("uav_reference"),
            robot_reference=st.get("robot_reference"),
            k_v=float(self.cp.k_v),
        )
        if self.gated:
            g = self.gate
            res["run/mission"] = MissionClock(t=t, k=k, started=g.state == "started", t_start=g.t_start)
        return res

    def warmup(self) -> None:
        """Load the compiled task, path, reference and null-space kernels (numba cache) once,
        before t = 0: steps of a throw-away controller on the paper's geometry in each stage
        (navigation with and without the d-band row, near an obstacle and without any, landing,
        settled), without touching this node's controller state."""
        q = np.array([0.0, -2.0, 18.0, 0.0, 0.0, 2.0, 18.0, 0.0])
        ends = np.array([[0.0, -1.0, 14.0], [0.0, 1.0, 14.0]])
        tk.formation(q)  # hold_output (failsafe)
        ctl = FormationController(self.cp, self.lp, self.path, self.geom, self.bar_weight, self.robot_turn)
        meas = Measurement(
            t=0.0, q=q, q_dot=np.zeros(8), bar_center=ends.mean(axis=0), bar_ends=ends, bar_yaw=0.0, bar_pitch=0.0,
            bar_end_velocities=np.zeros((2, 3)), forces=np.array([20.0, 20.0]), contact=(False, False),
            contact_force=(0.0, 0.0), qm=np.array([1.0, 1.0, 1.0, -1.0]), qm_dot=np.zeros(4),
            obstacles=np.array([[0.0, 0.0, 17.0]]), obstacle_velocities=np.zeros((1, 3)))
        wide = q + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 0.0, 0.0])  # d outside the band
        for stage in (NAVIGATION, LANDING, SETTLED):
            for qq in (q, wide):
                ctl.sup.stage = stage
                meas.q = qq
                meas.t += 0.02
                ctl.update(meas, 0.02)
        meas.obstacles = meas.obstacle_velocities = None  # no obstacle at all
        ctl.sup.stage = NAVIGATION
        ctl.update(meas, 0.02)

    def initial(self):
        stage = "preflight" if self.gate.waiting else IDLE
        return self._outputs(self.ctl.hold_output(0.0, stage), stage)

    #: event kind -> the supervisor's time of that transition (the event's ``at``)
    _EVENT_AT = {"stage_switch": "t_switch", "touchdown": "t_touchdown", "settled": "t_settled",
                 "failsafe": "t_failsafe", "settle_lost": "t_settle_lost"}

    def _event_at(self, kind: str) -> float | None:
        v = getattr(self.ctl.sup, self._EVENT_AT.get(kind, ""), None)
        return None if v is None else float(v)

    def on_node_lost(self, name: str) -> None:
        for kind, detail in self.ctl.failsafe(self.t_out, f"node '{name}' lost"):
            self.event(kind, detail, at=self._event_at(kind))

    def status(self):
        s = self.ctl.sup
        out: dict = {"stage": s.stage}
        for k in ("t_switch", "t_touchdown", "t_settled", "t_failsafe"):
            v = getattr(s, k)
            if v is not None:
                out[k] = float(v)
        return out

    # ------------------------------------------------------------------------------------------
    def _stale(self, t: float, inputs) -> str | None:
        if self.mode != "realtime" or self.gate.t_start is None or t < self.gate.t_start + self.cp.startup_grace:
            return None
        lim = self.cp.stale_timeout
        for topic in self.inputs:
            if (topic not in UAV_TOPICS and topic not in self._seen) or topic == COMMAND_TOPIC:
                continue
            age = self.input_age.get(topic, math.inf if inputs.get(topic) is None else 0.0)
            if age > lim:
                return f"stale input '{topic}' (age {age:.3f} s > {lim:.3f} s)"
        return None

    def _preflight(self, t: float, inputs) -> bool:
        """The gate's step: True once the mission has started (then ``ctl.t0`` = its start);
        raises when the bounded wait is over (module docstring)."""
        if self.gate.state == "failed":  # the step after the events were published
            raise RuntimeError(self.gate.reason)
        state, events = self.gate.update(t, {i: inputs.get(f"uav/{i}/link") for i in self.gated})
        for kind, detail in events:
            self.event(kind, detail)
        if state == "failed":
            self.event("node_error", self.gate.reason)
        if state == "started":
            self.ctl.t0 = float(self.gate.t_start)
            return True
        return False

    def _robot_state(self, t: float, inputs):
        u1, u2 = inputs.get("ugv/1/state"), inputs.get("ugv/2/state")
        if u1 is None or u2 is None:
            return None, None
        vel = []
        for u in (u1, u2):
            if u.velocity is not None:
                vel.extend(u.velocity)
            else:  # unicycle kinematics of the control point (models/ground_robot.md)
                c, s = math.cos(u.heading), math.sin(u.heading)
                vel.extend([u.speed * c - self.ugv_a * u.yaw_rate * s, u.speed * s + self.ugv_a * u.yaw_rate * c])
        r = np.array([[*u1.position, *u2.position], vel], float)  # [q_m; q̇_m]
        return r[0], r[1]

    def step(self, t, dt, inputs):
        self.steps += 1
        for k, v in inputs.items():
            if v is not None:
                self._seen.add(k)
        if self.gate.state != "started" and self.ctl.stage != FAILSAFE and not self._preflight(t, inputs):
            s1, s2 = inputs.get("uav/1/state"), inputs.get("uav/2/state")
            q = None if s1 is None or s2 is None else self._q(s1, s2)
            return self._outputs(self.ctl.hold_output(0.0, "preflight", q), "preflight")  # mission time 0
        reason = self._stale(t, inputs)
        if reason is not None:
            for kind, detail in self.ctl.failsafe(t, reason):
                self.event(kind, detail, at=self._event_at(kind))
        cmd = inputs.get(COMMAND_TOPIC)
        if cmd is not None and self.mode == "realtime" and cmd.id != self._cmd_id:
            self._cmd_id = cmd.id
            self._steer(cmd, inputs)
        s1, s2 = inputs.get("uav/1/state"), inputs.get("uav/2/state")
        if self.held and self.ctl.stage != FAILSAFE:
            q = None if s1 is None or s2 is None else self._q(s1, s2)
            return self._outputs(self.ctl.hold_output(t, "hold", q), "hold")
        if self.ctl.stage == FAILSAFE:
            q = None if s1 is None or s2 is None else self._q(s1, s2)
            return self._outputs(self.ctl.hold_output(t, FAILSAFE, q), FAILSAFE)
        if s1 is None or s2 is None:
            return self._outputs(self.ctl.hold_output(t, IDLE), IDLE)
        qq = self._q_rates(s1, s2)
        meas = Measurement(t=float(t), q=qq[0], q_dot=qq[1])
        ps = inputs.get("payload/state")
        if ps is not None:
            bar = np.array([*ps.bar_ends, *ps.bar_end_velocities, ps.bar_center], float)
            meas.bar_ends, meas.bar_end_velocities, meas.bar_center = bar[0:2], bar[2:4], bar[4]
            meas.bar_yaw = float(ps.bar_yaw)
            meas.bar_pitch = float(ps.bar_pitch)
            meas.alpha = float(ps.alpha)
            meas.alpha_dot = float(ps.alpha_dot)
            meas.forces = np.array([math.sqrt(x * x + y * y + z * z) for x, y, z in ps.cable_force])  # ‖F_i‖
            meas.contact = (bool(ps.in_contact[0]), bool(ps.in_contact[1]))
            meas.contact_force = (float(ps.contact_force[0]), float(ps.contact_force[1]))
        meas.qm, meas.qm_dot = self._robot_state(t, inputs)
        if meas.qm is not None:  # the landing guard's lost-platform and platform-edge tests
            meas.qm_age = max(0.0, float(t) - min(inputs["ugv/1/state"].t, inputs["ugv/2/state"].t))
            meas.qm_heading = np.array([inputs["ugv/1/state"].heading, inputs["ugv/2/state"].heading])
        ob = inputs.get("env/obstacles")
        if ob is not None and len(ob.positions):
            n = len(ob.positions)
            if len(ob.velocities) == n:
                o = np.array([*ob.positions, *ob.velocities], float)
                meas.obstacles, meas.obstacle_velocities = o[:n], o[n:]
            else:
                meas.obstacles = np.asarray(ob.positions, float)
        out = self.ctl.update(meas, dt)
        for kind, detail in out.events:
            self.event(kind, detail, at=self._event_at(kind))
        return self._outputs(out)

    # -- live steering (module docstring) ---------------------------------------------------------
    def _steer(self, cmd: ControllerCommand, inputs) -> None:
        tag = f"[{cmd.id}]"
        if cmd.command == "set":
            for name, value in cmd.params.items():
                self._set(name, value, tag)
            return
        stage = self.ctl.stage
        why = None
        if cmd.command == "land":
            if self.held or stage not in (NAVIGATION, RENDEZVOUS):
                why = (f"the controller is in stage '{'hold' if self.held else stage}' "
                       "(landing starts from navigation or rendezvous)")
            elif inputs.get("ugv/1/state") is None or inputs.get("ugv/2/state") is None:
                why = "no robot states (landing needs ugv/1/state and ugv/2/state)"
            else:
                for kind, detail in self.ctl.command_landing(self.t_out):
                    self.event(kind, detail, at=self._event_at(kind))
        elif cmd.command == "hold":
            why = "already holding" if self.held else ("the controller is in failsafe" if stage == FAILSAFE else None)
            self.held = True
        else:  # resume
            why = None if self.held else "not holding"
            self.held = False
        if why is None:
            self.event("command", f"{cmd.command} {tag}")
        else:
            self.event("command_refused", f"{cmd.command}: {why} {tag}")

    def _set(self, name: str, value, tag: str) -> None:
        """Validate one live parameter change like the scenario key it is and apply it."""
        cur = steerable(self.cp, self.lp)
        sec, _, field = name.partition(".")
        old = cur.get(name)
        if name not in cur:
            self.event("param_refused", f"{name} = {json.dumps(value)}: not a live parameter "
                                        f"(the live ones are the gains of [controller] and [landing]) {tag}")
            return
        typ, obj = (ControllerParams, self.cp) if sec == "controller" else (LandingParams, self.lp)
        try:
            new = msgspec.convert({**msgspec.to_builtins(obj), field: value}, typ)
        except (msgspec.ValidationError, ValueError) as e:
            msg = str(e).split(" - at `$", 1)[0]
            self.event("param_refused", f"{name} = {json.dumps(value)}: invalid value for '{name}': {msg} "
                                        f"(kept {json.dumps(old)}) {tag}")
            return
        if sec == "controller":
            self.cp = new
        else:
            self.lp = new
        self.ctl.retune(self.cp, self.lp)
        self.event("param_set", f"{name}: {json.dumps(old)} -> {json.dumps(getattr(new, field))} {tag}")

    @staticmethod
    def _q_rates(s1: UavState, s2: UavState) -> np.ndarray:
        """(2, 8): q = [ξ1, ψ1, ξ2, ψ2] (m, rad) and q̇ = [v1, ψ̇1, v2, ψ̇2] (world m/s; yaw rate ≈
        body z rate, rad/s)."""
        return np.array([[*s1.position, s1.yaw, *s2.position, s2.yaw],
                         [*s1.velocity, s1.angular_velocity[2], *s2.velocity, s2.angular_velocity[2]]], float)

    @staticmethod
    def _q(s1: UavState, s2: UavState) -> np.ndarray:
        return ControllerNode._q_rates(s1, s2)[0]
