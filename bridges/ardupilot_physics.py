"""``ardupilot-physics`` node: barlift's X-Cell or quadrotor as ArduPilot SITL's physics (issue 19).

ArduPilot SITL started with ``--model JSON`` sends its servo outputs once per physics frame to
UDP 127.0.0.1:9002 + 10·instance and waits for the vehicle's state
(:mod:`barlift.bridges.ardupilot_json`). This node serves that port: for each frame it maps the
PWM to the model's actuators (:mod:`barlift.bridges.ardupilot_mixer`), steps ``[uav.N]``'s
model by dt = 1/frame_rate with the payload's cable force at the attachment point and the
wind, holds it on the ground when it rests there, and answers at once. On the bus it takes the
place of the ``uav`` node: the payload exchanges with it exactly as with ``uav`` N.

Params (``[nodes.NAME] params``; :class:`PhysicsParams`): ``index`` (UAV N), ``instance``
(SITL ``-I``; port 9002 + 10·instance), ``port`` (overrides the port; 0 = any free port),
``parm`` (the ArduPilot parameter file SITL loads: ``"xcell"``, ``"quad"`` — the bundled
``deploy/ardupilot/*.parm`` — or a path; default by model), ``ground_height`` (world ENU z of
the ground, m), ``gear_height`` (g.c. above the ground when landed, m), ``start``
(``"ground"``: at rest on the ground below ``[uav.N] position``, where SITL's home is;
``"air"``: at ``[uav.N] position`` on a launch support that holds it, and any load it
carries, until its first lift-off; SITL's home is the start point either way),
``frame_timeout`` (s without a
frame before a lockstep step fails), ``state_topic``, and for the helicopter ``cyclic_max``,
``pedal_max`` (:class:`barlift.bridges.ardupilot_mixer.HeliGeometry`).

Inputs: ``payload/attach/N`` (:class:`PayloadAttach`, world ENU N at the attachment point),
``env/wind`` (:class:`EnvWind`, world ENU m/s). None: no force, calm air.
Output: ``uav/N/state`` (:class:`UavState`, the model's true state, as the ``uav`` node).

Timing: in realtime mode a thread answers every frame as it arrives (SITL paces itself to the
wall clock × ``--speedup``) and each bus step publishes the latest state and hands the latest
inputs to that thread; frames that stop for ``frame_timeout`` raise a ``sitl_lost`` event on
``run/events`` (``sitl_restored`` when they come back); the status's ``physics_lag`` (s) is how
far SITL's time is behind the bus's since SITL's first frame (SITL boots when its link
connects), the measure of that pacing. In lockstep mode the node is a lockstep participant: a step of period P
serves exactly P·frame_rate SITL frames (P must be a multiple of 1/frame_rate) with the step's
inputs, so the physics sees the same inputs for the same frames whatever the wall clock does.

Ground: the models have no ground. While the g.c. is at or below ``ground_height +
gear_height`` (or the launch support), the endpoint holds the vehicle there: level at the
heading and on the spot where it touched down, at rest; the IMU then reads [0, 0, −g] FRD, as
a vehicle on its skids.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import numpy as np
from msgspec import Meta

from barlift.bus.messages import EnvWind, PayloadAttach, UavState
from barlift.bus.node import Node
from barlift.sims import frames
from barlift.sims.uav_node import state_message
from barlift.sims.vehicles import make_vehicle, node_index

from .ardupilot_json import JsonEndpoint, ServoFrame, encode_reply, json_port, state_reply
from .ardupilot_mixer import HeliGeometry, HeliMixer, QuadMotorMap, read_parm

PARM_DIR = Path(__file__).resolve().parent.parent / "deploy" / "ardupilot"


class PhysicsParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Node params of ``ardupilot-physics`` (module docstring)."""

    index: int
    instance: Annotated[int, Meta(ge=0, le=99)] = 0
    port: Annotated[int, Meta(ge=0, le=65535)] | None = None
    parm: str = ""
    ground_height: float = 0.0
    gear_height: Annotated[float, Meta(ge=0.0, le=5.0)] = 0.3
    start: Literal["ground", "air"] = "ground"
    frame_timeout: Annotated[float, Meta(gt=0.0)] = 10.0
    state_topic: str = ""
    cyclic_max: Annotated[float, Meta(gt=0.0, le=0.5)] = HeliGeometry().cyclic_max
    pedal_max: Annotated[float, Meta(gt=0.0, le=1.0)] = HeliGeometry().pedal_max


def parm_path(name: str, model: str) -> Path:
    """The parameter file: a bundled name (``xcell``, ``quad``), a path, or by model if empty."""
    name = name or model
    p = PARM_DIR / f"{name}.parm"
    if p.is_file():
        return p
    p = Path(name)
    if p.is_file():
        return p
    raise ValueError(f"parm: {name!r} is neither a bundled parameter file ({sorted(q.stem for q in PARM_DIR.glob('*.parm'))}) nor a file")


class SitlVehicle:
    """One vehicle model answering SITL frames (pure of I/O: frames in, reply bytes out).

    Constructor: ``uav`` (a ``[uav.N]`` section, model ``xcell`` or ``quad``), ``env`` (the
    ``[env]`` section: air density, gravity), ``parm`` ({name: value} of the ArduPilot
    parameter file), ``geometry`` (:class:`HeliGeometry`), ``ground_height``, ``gear_height``
    (m), ``start`` (``"ground"`` | ``"air"``), ``f_ext`` (initial load for the trim, world N).

    State for the caller: ``t`` (physics time, s: ``steps``/frame_rate), ``state`` (the model's
    last ``state()`` dict, ENU/FLU), ``home`` (3, world ENU m: SITL's home, the g.c. at rest on
    the ground below ``[uav.N] position``), ``f_ext`` and ``wind`` (3, world ENU; set them before
    a frame), ``on_ground`` (bool), ``resets`` (SITL restarts seen), ``resends``.
    """

    def __init__(self, uav, env, parm: dict, geometry: HeliGeometry | None = None, *, ground_height=0.0,
                 gear_height=0.3, start="ground", f_ext=None):
        if uav.model not in ("xcell", "quad"):
            raise ValueError(f"model {uav.model!r}: the ArduPilot physics endpoint flies 'xcell' or 'quad'")
        self.uav, self.env = uav, env
        self.g = float(env.gravity)
        self.z_ground = float(ground_height) + float(gear_height)
        x, y, z = (float(v) for v in uav.position)
        if start == "air" and z < self.z_ground:
            raise ValueError(f"uav position z = {z} m is below the ground + gear height {self.z_ground} m")
        self.z_start = self.z_ground if start == "ground" else z
        self.home = np.array([x, y, self.z_start])
        self.start_position = [x, y, self.z_start]
        self._f_init = f_ext
        if uav.model == "xcell":
            self.mixer = HeliMixer(parm, geometry)
            self.motors = None
        else:
            self.mixer = None
            self.motors = QuadMotorMap(parm, uav.quad.rotor_speed_max)
        self.f_ext = [0.0, 0.0, 0.0]
        self.wind = [0.0, 0.0, 0.0]
        self.resets = 0
        self.resends = 0
        self._reset()

    def _reset(self) -> None:
        cfg = msgspec.structs.replace(self.uav, position=list(self.start_position), velocity=[0.0, 0.0, 0.0])
        self.model = make_vehicle(cfg, self.env, f_ext=self._f_init)
        self.t = 0.0
        self.steps = 0
        self.frame_rate = 0
        self.last_count: int | None = None
        self.last_reply = b""
        self.on_ground = False
        self.z_rest = self.z_start  # the launch support until the first lift-off, then the ground
        self.state = self._ground()

    def actuators(self, pwm) -> dict:
        """The model's actuator dict for a frame's PWM (and, for the X-Cell, its governor set-point)."""
        if self.mixer is not None:
            act, frac = self.mixer.actuators(pwm)
            self.model.set_governor_setpoint(self.uav.xcell.omega_nom * frac)
            return act
        return {"rotor_speeds": self.motors.rotor_speeds(pwm)}

    def _ground(self) -> dict:
        """Hold the vehicle on the ground when its g.c. is at or below the rest height (level
        at its heading, at rest); returns the model's state after that."""
        st = self.model.state()
        p = st["position"]
        if p[2] > self.z_rest:
            if self.on_ground:
                self.z_rest = self.z_ground  # lift-off: a launch support stays behind
            self.on_ground = False
            return st
        if not self.on_ground:  # touch-down: static friction holds this point and heading
            self.on_ground = True
            self._rest = ([p[0], p[1], self.z_rest], frames.euler_to_quat(0.0, 0.0, st["yaw"]))
        self.model.set_rigid_state(self._rest[0], [0.0, 0.0, 0.0], self._rest[1], [0.0, 0.0, 0.0])
        return self.model.state()

    def frame(self, fr: ServoFrame) -> bytes:
        """Answer one SITL frame: step dt = 1/frame_rate (a repeated ``frame_count`` is answered
        again without stepping; a smaller one — SITL restarted — resets the vehicle first)."""
        if self.last_count is not None:
            if fr.frame_count == self.last_count:
                self.resends += 1
                return self.last_reply
            if fr.frame_count < self.last_count:
                self.resets += 1
                self._reset()
        self.frame_rate = fr.frame_rate
        dt = 1.0 / fr.frame_rate
        self.model.step(dt, self.actuators(fr.pwm), self.f_ext, self.wind)
        self.state = st = self._ground()
        self.steps += 1
        self.t = self.steps / fr.frame_rate
        self.last_count = fr.frame_count
        self.last_reply = encode_reply(state_reply(self.t, st["position"], st["velocity"], st["quaternion"],
                                                   st["angular_velocity"], st["acceleration"], self.wind,
                                                   self.home, self.g))
        return self.last_reply


class ArdupilotPhysicsNode(Node):
    """SITL JSON physics endpoint on the bus (module docstring)."""

    kind = "ardupilot-physics"
    default_period = 0.005

    def __init__(self, name, scenario, params=None):
        super().__init__(name, scenario, params)
        node_index(name, scenario, {"index": self.params.get("index")}, {"index"})
        try:
            self.cfg = msgspec.convert(self.params, PhysicsParams)
        except msgspec.ValidationError as e:
            raise ValueError(f"nodes.{name}.params: {e}") from None
        i = self.index = self.cfg.index
        self.uav = scenario.uav[str(i)]
        if self.uav.model not in ("xcell", "quad"):
            raise ValueError(f"nodes.{name}: uav.{i}.model = {self.uav.model!r}: expected 'xcell' or 'quad'")
        self.parm_file = parm_path(self.cfg.parm, self.uav.model)
        self.port = self.cfg.port if self.cfg.port is not None else json_port(self.cfg.instance)
        self.attach_topic = f"payload/attach/{i}"
        self.state_topic = self.cfg.state_topic or f"uav/{i}/state"
        self.inputs = {self.attach_topic: PayloadAttach, "env/wind": EnvWind}
        self.outputs = {self.state_topic: UavState}
        self.vehicle: SitlVehicle | None = None
        self.endpoint: JsonEndpoint | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error = ""
        self._last_frame: float | None = None  # monotonic time of the last frame (realtime)
        self._bus_t = 0.0  # the bus time this node has reached (s)
        self._bus_t0: float | None = None  # bus time of the first SITL frame seen by a step (s)
        self._lost = False

    def _build(self) -> SitlVehicle:
        from barlift.sims.payload_node import initial_load

        load = initial_load(self.scenario) if self.cfg.start == "air" else None  # on the ground: slack
        geo = HeliGeometry(cyclic_max=self.cfg.cyclic_max, pedal_max=self.cfg.pedal_max)
        return SitlVehicle(self.uav, self.scenario.env, read_parm(self.parm_file), geo,
                           ground_height=self.cfg.ground_height, gear_height=self.cfg.gear_height,
                           start=self.cfg.start, f_ext=None if load is None else load[self.index - 1])

    def warmup(self) -> None:
        v = self._build()  # compiles (or loads) the model's numba step
        v.model.step(0.001, v.actuators([1500] * 16), [0.0] * 3, [0.0] * 3)

    def initial(self):
        self.vehicle = self._build()
        if self.endpoint is None:
            self.endpoint = JsonEndpoint(self.port)
            self.port = self.endpoint.port  # the bound port (port = 0: any free one)
        if self.mode == "realtime" and self._thread is None:
            self._thread = threading.Thread(target=self._serve, name=f"{self.name}-json", daemon=True)
            self._thread.start()
        return {self.state_topic: state_message(self, self.vehicle.state, self.uav.model)}

    def _serve(self) -> None:
        ep, v = self.endpoint, self.vehicle
        try:
            while not self._stop.is_set():
                got = ep.receive(0.2)
                if got is not None:
                    ep.reply(got[1], v.frame(got[0]))
                    self._last_frame = time.monotonic()
        except Exception as e:  # noqa: BLE001 - reported by the next step
            self._error = f"{type(e).__name__}: {e}"

    def _serve_until(self, t_end: float) -> None:
        ep, v = self.endpoint, self.vehicle
        deadline = time.monotonic() + self.cfg.frame_timeout
        while v.frame_rate == 0 or v.t < t_end - 0.5 / v.frame_rate:
            got = ep.receive(max(deadline - time.monotonic(), 0.0))
            if got is None:
                raise RuntimeError(f"{self.name}: no SITL frame on udp 127.0.0.1:{self.port} for "
                                   f"{self.cfg.frame_timeout} s (is SITL running with --model JSON -I {self.cfg.instance}?)")
            ep.reply(got[1], v.frame(got[0]))
            deadline = time.monotonic() + self.cfg.frame_timeout
        n = v.t * v.frame_rate
        if abs(n - round(n)) > 1e-6 or abs(v.t - t_end) > 0.5 / v.frame_rate:
            raise ValueError(f"{self.name}: period must be a multiple of 1/frame_rate = {1.0 / v.frame_rate:g} s")

    def step(self, t, dt, inputs):
        if self.vehicle is None:
            self.initial()
        if self._error:
            raise RuntimeError(f"{self.name}: JSON physics thread failed: {self._error}")
        v = self.vehicle
        att = inputs.get(self.attach_topic)
        wind = inputs.get("env/wind")
        v.f_ext = [0.0, 0.0, 0.0] if att is None else list(att.force)
        v.wind = [0.0, 0.0, 0.0] if wind is None else list(wind.velocity)
        if self._bus_t0 is None and v.steps:
            self._bus_t0 = t - v.t
        self._bus_t = t + dt
        if self.mode != "realtime":
            self._serve_until(t + dt)
        elif self._last_frame is not None:
            age = time.monotonic() - self._last_frame
            if (age > self.cfg.frame_timeout) != self._lost:
                self._lost = not self._lost
                self.event("sitl_lost" if self._lost else "sitl_restored",
                           f"no SITL frame on udp 127.0.0.1:{self.port} for {age:.1f} s" if self._lost else "")
        return {self.state_topic: state_message(self, v.state, self.uav.model)}

    def status(self):
        ep, v = self.endpoint, self.vehicle
        if ep is None or v is None:
            return {}
        out = {"sitl_frames": ep.frames, "sitl_dropped": ep.dropped, "sitl_resets": v.resets,
               "sitl_resends": v.resends, "physics_time": v.t, "on_ground": v.on_ground}
        if self._bus_t0 is not None:  # realtime pacing: SITL's time behind the bus's since its first frame
            out["physics_lag"] = self._bus_t - self._bus_t0 - v.t
        return out

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.endpoint is not None:
            self.endpoint.close()
            self.endpoint = None
