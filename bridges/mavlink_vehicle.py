"""MAVLink vehicle endpoint: a simulated UAV served as a MAVLink 2 vehicle (issue 8, part 1).

Node kind ``mavlink-vehicle`` (:class:`MavlinkVehicleNode`, params ``index``), realtime mode,
configured by ``[mavlink.N]`` (``role = "vehicle"``). It sits between the formation controller and
the UAV's autopilot node::

    controller --uav/N/cmd_vel--> [mavlink-vehicle] --uav/N/cmd_mux--> autopilot / kinematic uav
                 uav/N/state ---^        ^  |
                                  MAVLink 2 (GCS, MAVSDK, MAVProxy)

The autopilot node of that UAV is configured with ``cmd_topic = "uav/N/cmd_mux"``. The output's
``source`` says who commands: ``"controller"`` (the formation controller's command passed
through), ``"mavlink"`` (the external client's setpoints, takeoff or land) or ``"hold"`` (zero
velocity: disarmed, nothing fresh to follow, or a hold mode).

Served (system id = UAV index unless ``system_id`` is set, component 1):

- HEARTBEAT (1 Hz, and at once after a mode or arming change): MAV_TYPE_HELICOPTER (``xcell``) or MAV_TYPE_QUADROTOR, autopilot
  ArduPilot or PX4 per ``family``, armed flag, and the mode:

  ============================  =====================  =============================
  commander / phase             ArduPilot custom mode  PX4 main.sub
  ============================  =====================  =============================
  controller                    AUTO (3)               AUTO.MISSION (4.4)
  mavlink, external setpoints   GUIDED (4)             OFFBOARD (6)
  mavlink, takeoff              GUIDED (4)             AUTO.TAKEOFF (4.2)
  mavlink, land                 LAND (9)               AUTO.LAND (4.6)
  mavlink, hold                 LOITER/BRAKE/POSHOLD   AUTO.LOITER (4.3) / POSCTL / ALTCTL
  ============================  =====================  =============================

- SYS_STATUS, EXTENDED_SYS_STATE, HOME_POSITION (1 Hz); ATTITUDE, ATTITUDE_QUATERNION,
  LOCAL_POSITION_NED, GLOBAL_POSITION_INT (``telemetry_rate``; at most once per node period).
  LOCAL_POSITION_NED is relative to the world origin; GLOBAL_POSITION_INT maps it by the
  flat-earth approximation around ``home`` (the world origin's lat, lon, alt AMSL).
- COMMAND_LONG / COMMAND_INT, answered by COMMAND_ACK: COMPONENT_ARM_DISARM (400; disarm in the air
  only with the force magic 21196), DO_SET_MODE (176; table above, PX4 OFFBOARD only while a
  setpoint stream is present), NAV_TAKEOFF (22; ArduPilot in GUIDED, altitude param7 above home;
  PX4 from any mode, param7 AMSL), NAV_LAND (21), SET_MESSAGE_INTERVAL (511), GET_MESSAGE_INTERVAL
  (510), REQUEST_MESSAGE (512), REQUEST_AUTOPILOT_CAPABILITIES (520); anything else UNSUPPORTED.
  SET_MODE (message 11) works as DO_SET_MODE (ACK with command 11, as ArduPilot).
- SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED or MAV_FRAME_BODY_NED (velocities in the
  heading frame), type mask velocity + yaw rate (1479) or velocity only (3527). Other frames or
  masks are ignored, counted (``setpoints_ignored``) and reported by STATUSTEXT (setpoints have no
  acknowledgement in MAVLink). Velocities are clipped to ``max_speed``.
- SET_ATTITUDE_TARGET (quaternion + thrust, optional body yaw rate): published as
  ``uav/N/attitude_cmd`` (UavAttitudeTarget, ENU/FLU, thrust in N: ``hover_thrust`` maps to the
  UAV's weight). It keeps the external setpoint stream alive; ``cmd_mux`` then carries the last
  velocity setpoint (zero if none).
- PARAM_REQUEST_LIST / PARAM_REQUEST_READ: one read-only parameter, SYSID_THISMAV.

Timeouts: an external setpoint stream that stops for longer than ``setpoint_timeout`` makes the
UAV hold (zero velocity, ``source = "hold"``) and raises ``setpoint_timeout`` on ``run/events``; the
formation controller's command going stale for as long does the same. Random bytes, CRC errors,
malformed frames and (with ``signing_key_file``) unsigned or wrongly signed frames are counted
and ignored; see :meth:`MavlinkVehicleNode.status`. REQUEST_DATA_STREAM is ignored (rates change
only through SET_MESSAGE_INTERVAL, so one GCS cannot slow the stream every other peer sees).
Frame conversions: :mod:`barlift.bridges.mavlink_common` (the one place).
"""

from __future__ import annotations

import math

from barlift.bus.messages import RunEvent, UavAttitudeTarget, UavCmdVel, UavState
from barlift.bus.node import Node

from . import mavlink_common as mc
from .mavlink_common import M

_ON_GROUND_HEIGHT = 0.1  # m: at or below this height (ENU z) the UAV counts as on the ground
_FORCE_DISARM = 21196  # MAVLink magic of a forced disarm (param2)
_TEXT_INTERVAL = 2.0  # s between two identical STATUSTEXT warnings


def _int(x, default: int = 0) -> int:
    """A command parameter as an int (NaN, the "unused" of PX4-style senders, -> default)."""
    try:
        return int(x) if math.isfinite(x) else default
    except (TypeError, ValueError, OverflowError):
        return default

_STATE_MSGS = (
    M.MAVLINK_MSG_ID_ATTITUDE,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
)
_SLOW_MSGS = (
    M.MAVLINK_MSG_ID_HEARTBEAT,
    M.MAVLINK_MSG_ID_SYS_STATUS,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    M.MAVLINK_MSG_ID_HOME_POSITION,
)
_ONCE_MSGS = (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)

_SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
_CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
)
_ACCEPTED, _DENIED, _UNSUPPORTED, _FAILED = (
    M.MAV_RESULT_ACCEPTED,
    M.MAV_RESULT_DENIED,
    M.MAV_RESULT_UNSUPPORTED,
    M.MAV_RESULT_FAILED,
)


class MavlinkVehicleNode(Node):
    """One simulated UAV as a MAVLink 2 vehicle (see the module docstring).

    Params: ``index`` (UAV index N, 1-based). Configuration: ``[mavlink.N]`` with
    ``role = "vehicle"``: ``endpoint``, ``family``, ``setpoint_timeout``, ``telemetry_rate``,
    ``home``, ``signing_key_file``, ``system_id``, ``commander``, ``armed``, ``max_speed``,
    ``takeoff_speed``, ``land_speed``, ``takeoff_altitude``, ``hover_thrust``.

    Inputs: ``uav/N/state`` (UavState, ENU/FLU), ``uav/N/cmd_vel`` (UavCmdVel, the formation
    controller's command, world ENU m/s, yaw rate rad/s). Output: ``uav/N/cmd_mux`` (UavCmdVel,
    world ENU, ``source`` = who commands). Sporadic: ``run/events``, ``uav/N/attitude_cmd``
    (UavAttitudeTarget). The socket is opened in :meth:`warmup` (or at the first step) and
    closed in :meth:`close`; all I/O is non-blocking inside :meth:`step`.
    """

    kind = "mavlink-vehicle"
    default_period = 0.02

    def __init__(self, name, scenario, params=None):
        super().__init__(name, scenario, params)
        self.index, self.cfg = mc.bridge_config(scenario, self.params, "vehicle", self.kind)
        i, cfg = self.index, self.cfg
        uav = scenario.uav[str(i)]
        self.family = cfg.family
        self.sysid = cfg.system_id or i
        self.compid = M.MAV_COMP_ID_AUTOPILOT1
        self.mav_type = M.MAV_TYPE_HELICOPTER if uav.model == "xcell" else M.MAV_TYPE_QUADROTOR
        self.autopilot = M.MAV_AUTOPILOT_PX4 if cfg.family == "px4" else M.MAV_AUTOPILOT_ARDUPILOTMEGA
        self.state_topic = f"uav/{i}/state"
        self.cmd_topic = f"uav/{i}/cmd_vel"
        self.mux_topic = f"uav/{i}/cmd_mux"
        self.att_topic = f"uav/{i}/attitude_cmd"
        self.inputs = {self.state_topic: UavState, self.cmd_topic: UavCmdVel}
        self.outputs = {self.mux_topic: UavCmdVel}
        self.sporadic = {"run/events": RunEvent, self.att_topic: UavAttitudeTarget}
        self._initial_yaw = uav.yaw
        self._weight = mc.uav_weight(scenario, i)
        self.conn: mc.MavConnection | None = None

        # -- vehicle state ----------------------------------------------------------------
        self.armed = bool(cfg.armed)
        self.commander = cfg.commander  # "controller" | "mavlink"
        self.phase = "hold" if cfg.commander == "mavlink" else ""  # guided|takeoff|land|hold
        self.custom_mode = self._initial_mode()
        self.source = "hold"
        self._state: UavState | None = None
        self._sp_vel = [0.0, 0.0, 0.0]
        self._sp_yaw_rate = 0.0
        self._sp_t: float | None = None  # step time of the last external setpoint (s)
        self._sp_active = False  # an external stream is being followed
        self._ctrl_ok = False  # the controller's command is being followed
        self._takeoff_target = 0.0
        self._land_t0 = 0.0
        self._land_still = 0.0
        self._att_out: UavAttitudeTarget | None = None
        self._wire: mc.WireState | None = None
        self._t = 0.0
        period = 1.0 / cfg.telemetry_rate
        self.intervals: dict[int, float] = dict.fromkeys(_STATE_MSGS, period)
        self.intervals.update(dict.fromkeys(_SLOW_MSGS, 1.0))
        self._default_intervals = dict(self.intervals)
        self._due: dict[int, float] = {}
        self._texts: dict[object, float] = {}
        self.counts = {
            "setpoints": 0,
            "setpoints_ignored": 0,
            "attitude_targets": 0,
            "commands": 0,
            "commands_unsupported": 0,
            "setpoint_timeouts": 0,
            "not_for_us": 0,
            "telemetry_sent": 0,
            "handler_errors": 0,
        }
        self.last_error = ""
        self.last_setpoint_t: float | None = None
        self.hold_since: float | None = None

    # -- life cycle -------------------------------------------------------------------------
    def warmup(self) -> None:
        self._open()

    def _open(self) -> None:
        if self.conn is not None:
            return
        key = mc.signing_key_of(self.cfg, self.index)
        self.conn = mc.MavConnection(
            mc.parse_endpoint(self.cfg.endpoint, f"mavlink.{self.index}.endpoint"),
            source_system=self.sysid,
            source_component=self.compid,
            signing_key=key,
            peer_timeout=max(5.0, self.cfg.link_timeout),
            link_id=self.index,
        )
        self.conn.open()

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None

    def initial(self):
        return {self.mux_topic: self.msg(UavCmdVel, velocity=[0.0, 0.0, 0.0], yaw_rate=0.0, source="hold")}

    # -- step -------------------------------------------------------------------------------
    def step(self, t, dt, inputs):
        self._open()
        self._t = t
        st = inputs.get(self.state_topic)
        if st is not None:
            self._state = st
        before = (self.armed, self.custom_mode)
        for m in self.conn.poll(t):
            try:
                self._handle(m, t)
            except Exception as e:  # noqa: BLE001 - a message never raises through the node
                self.counts["handler_errors"] += 1
                self.last_error = f"{m.get_type()}: {type(e).__name__}: {e}"
        vel, yaw_rate, source = self._command(t, dt, inputs.get(self.cmd_topic))
        if (self.armed, self.custom_mode) != before:
            self._due[M.MAVLINK_MSG_ID_HEARTBEAT] = t  # announce a new mode / arming state now
        if source != self.source:
            self.hold_since = t if source == "hold" else None
        self.source = source
        self._telemetry(t, dt)
        out = {self.mux_topic: self.msg(UavCmdVel, velocity=vel, yaw_rate=yaw_rate, source=source)}
        if self._att_out is not None:
            out[self.att_topic] = self._att_out
            self._att_out = None
        return out

    # -- who commands -------------------------------------------------------------------------
    def _height(self) -> float | None:
        return None if self._state is None else float(self._state.position[2])

    def _on_ground(self) -> bool:
        h = self._height()
        return h is None or h <= _ON_GROUND_HEIGHT

    def _command(self, t, dt, cmd):
        zero = [0.0, 0.0, 0.0]
        timeout = self.cfg.setpoint_timeout
        if not self.armed:
            return zero, 0.0, "hold"
        if self.commander == "controller":
            age = self.input_age.get(self.cmd_topic, 0.0)
            if cmd is None or age > timeout:
                if self._ctrl_ok:
                    self._ctrl_ok = False
                    self.counts["setpoint_timeouts"] += 1
                    self.event("setpoint_timeout", f"uav {self.index}: controller command older than {timeout} s: holding")
                return zero, 0.0, "hold"
            self._ctrl_ok = True
            return list(cmd.velocity), float(cmd.yaw_rate), "controller"
        if self.phase == "guided":
            if self._sp_t is not None and t - self._sp_t <= timeout:
                self._sp_active = True
                return list(self._sp_vel), self._sp_yaw_rate, "mavlink"
            if self._sp_active:
                self._sp_active = False
                self.counts["setpoint_timeouts"] += 1
                self.event(
                    "setpoint_timeout",
                    f"uav {self.index}: no external setpoint for {t - self._sp_t:.2f} s > {timeout} s: holding",
                )
                self._text(M.MAV_SEVERITY_WARNING, "setpoint stream lost: holding", key="sp_timeout", force=True)
            return zero, 0.0, "hold"
        if self.phase == "takeoff":
            h = self._height()
            if h is None:
                return zero, 0.0, "hold"
            err = self._takeoff_target - h
            if abs(err) < 0.1:
                self.event("takeoff_complete", f"uav {self.index}: at {h:.2f} m")
                if self.family == "px4":
                    self._set_phase("hold", mc.px4_custom_mode(mc.PX4_MAIN_AUTO, mc.PX4_AUTO_LOITER))
                else:
                    self._set_phase("guided", M.COPTER_MODE_GUIDED)
                return zero, 0.0, "hold"
            v = self.cfg.takeoff_speed
            return [0.0, 0.0, max(-v, min(v, 1.5 * err))], 0.0, "mavlink"
        if self.phase == "land":
            vz = -self.cfg.land_speed
            st = self._state
            if st is not None:
                # land detector: on the ground, or descending commanded but not moving for 1 s
                moving = st.velocity[2] < 0.2 * vz
                self._land_still = 0.0 if moving else self._land_still + dt
                if self._on_ground() or (t - self._land_t0 > 1.0 and self._land_still > 1.0):
                    self.armed = False
                    self.event("landed", f"uav {self.index}: landed at {st.position[2]:.2f} m, disarmed")
                    self._text(M.MAV_SEVERITY_INFO, "Landed: disarmed", key="landed", force=True)
                    self._set_phase("hold", self.custom_mode)
                    return zero, 0.0, "hold"
            return [0.0, 0.0, vz], 0.0, "mavlink"
        return zero, 0.0, "hold"

    def _initial_mode(self) -> int:
        """AUTO / AUTO.MISSION under the controller; LOITER / AUTO.LOITER (hold) under MAVLink."""
        px4 = self.family == "px4"
        if self.commander == "controller":
            return mc.px4_custom_mode(mc.PX4_MAIN_AUTO, mc.PX4_AUTO_MISSION) if px4 else M.COPTER_MODE_AUTO
        return mc.px4_custom_mode(mc.PX4_MAIN_AUTO, mc.PX4_AUTO_LOITER) if px4 else M.COPTER_MODE_LOITER

    def _set_commander(self, who: str) -> None:
        if who != self.commander:
            self.event("commander", f"uav {self.index}: {self.commander} -> {who}")
            self.commander = who
            self._ctrl_ok = False

    def _set_phase(self, phase: str, custom_mode: int) -> None:
        old = mc.mode_name(self.family, self.custom_mode)
        self.phase, self.custom_mode = phase, int(custom_mode)
        if phase != "guided":
            self._sp_active = False
        new = mc.mode_name(self.family, self.custom_mode)
        if new != old:
            self.event("mode", f"uav {self.index}: {old} -> {new}")

    def _apply_mode(self, main: int, sub: int) -> int:
        """Switch to a requested mode (ArduPilot custom mode ``main``, or PX4 ``main``.``sub``)."""
        if self.family == "px4":
            key = (main, sub if main == mc.PX4_MAIN_AUTO else 0)
            if key == (mc.PX4_MAIN_OFFBOARD, 0):
                if self._sp_t is None or self._t - self._sp_t > self.cfg.setpoint_timeout:
                    self._text(M.MAV_SEVERITY_WARNING, "Offboard: no setpoint stream", key="offboard")
                    return _DENIED
                phase = "guided"
            elif key == (mc.PX4_MAIN_AUTO, mc.PX4_AUTO_MISSION):
                phase = "controller"
            elif key in ((mc.PX4_MAIN_AUTO, mc.PX4_AUTO_LOITER), (mc.PX4_MAIN_POSCTL, 0), (mc.PX4_MAIN_ALTCTL, 0)):
                phase = "hold"
            elif key == (mc.PX4_MAIN_AUTO, mc.PX4_AUTO_LAND):
                phase = "land"
            elif key == (mc.PX4_MAIN_AUTO, mc.PX4_AUTO_TAKEOFF):
                return self._takeoff(float("nan"))
            else:
                return _DENIED
            mode = mc.px4_custom_mode(*key)
        else:
            table = {
                M.COPTER_MODE_GUIDED: "guided",
                M.COPTER_MODE_AUTO: "controller",
                M.COPTER_MODE_LOITER: "hold",
                M.COPTER_MODE_BRAKE: "hold",
                M.COPTER_MODE_POSHOLD: "hold",
                M.COPTER_MODE_LAND: "land",
            }
            if main not in table:
                return _DENIED
            phase, mode = table[main], main
        if phase == "controller":
            self._set_commander("controller")
            self._set_phase("", mode)
        else:
            self._set_commander("mavlink")
            if phase == "land":
                self._start_land(mode)
            else:
                self._set_phase(phase, mode)
        return _ACCEPTED

    def _start_land(self, mode: int) -> None:
        self._land_t0, self._land_still = self._t, 0.0
        self._set_phase("land", mode)

    def _takeoff(self, alt: float) -> int:
        if not self.armed:
            self._text(M.MAV_SEVERITY_WARNING, "Takeoff: not armed", key="takeoff")
            return _DENIED
        if self.family == "px4":
            target = alt - self.cfg.home[2]  # PX4: param7 is AMSL
        else:
            if not (self.commander == "mavlink" and self.custom_mode == M.COPTER_MODE_GUIDED):
                self._text(M.MAV_SEVERITY_WARNING, "Takeoff: mode is not GUIDED", key="takeoff")
                return _FAILED
            target = alt
        if not math.isfinite(target) or target <= 0.0:
            target = self.cfg.takeoff_altitude or 2.5
        self._takeoff_target = target
        self._set_commander("mavlink")
        mode = mc.px4_custom_mode(mc.PX4_MAIN_AUTO, mc.PX4_AUTO_TAKEOFF) if self.family == "px4" else M.COPTER_MODE_GUIDED
        self._set_phase("takeoff", mode)
        return _ACCEPTED

    # -- incoming messages ------------------------------------------------------------------
    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        ok = target_system in (0, self.sysid) and (target_component is None or target_component in (0, self.compid))
        if not ok:
            self.counts["not_for_us"] += 1
        return ok

    def _handle(self, m, t: float) -> None:
        typ = m.get_type()
        if typ == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_us(m.target_system, m.target_component):
                self._on_position_target(m, t)
        elif typ == "SET_ATTITUDE_TARGET":
            if self._for_us(m.target_system, m.target_component):
                self._on_attitude_target(m, t)
        elif typ == "COMMAND_LONG":
            if self._for_us(m.target_system, m.target_component):
                p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
                self._ack(m, m.command, self._on_command(m.command, p, m))
        elif typ == "COMMAND_INT":
            if self._for_us(m.target_system, m.target_component):
                p = (m.param1, m.param2, m.param3, m.param4, m.x * 1e-7, m.y * 1e-7, m.z)
                self._ack(m, m.command, self._on_command(m.command, p, m))
        elif typ == "SET_MODE":
            if self._for_us(m.target_system):
                self.counts["commands"] += 1
                if not m.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                    result = _DENIED
                elif self.family == "px4":
                    result = self._apply_mode(*mc.px4_main_sub(m.custom_mode))
                else:
                    result = self._apply_mode(int(m.custom_mode), 0)
                self._ack(m, M.MAVLINK_MSG_ID_SET_MODE, result)
        elif typ == "PARAM_REQUEST_LIST":
            if self._for_us(m.target_system, m.target_component):
                self._send_param()
        elif typ == "PARAM_REQUEST_READ":
            if self._for_us(m.target_system, m.target_component):
                pid = m.param_id.decode(errors="replace") if isinstance(m.param_id, bytes) else m.param_id
                if pid == "SYSID_THISMAV" or m.param_index == 0:
                    self._send_param()

    def _on_position_target(self, m, t: float) -> None:
        frame, mask = int(m.coordinate_frame), int(m.type_mask)
        vals = (m.vx, m.vy, m.vz, m.yaw_rate)
        if frame not in mc.VELOCITY_FRAMES or mask not in mc.VELOCITY_MASKS or not all(map(math.isfinite, vals[:3])):
            self.counts["setpoints_ignored"] += 1
            self._text(
                M.MAV_SEVERITY_WARNING,
                f"SET_POSITION_TARGET frame {frame} mask {mask} ignored",
                key=("sp", frame, mask),
            )
            return
        yaw_enu = self._state.yaw if self._state is not None else self._initial_yaw
        v = mc.velocity_setpoint_enu(frame, m.vx, m.vy, m.vz, yaw_enu)
        speed = math.sqrt(sum(c * c for c in v))
        if speed > self.cfg.max_speed:
            v = [c * self.cfg.max_speed / speed for c in v]
        use_rate = mask == mc.MASK_VELOCITY_YAW_RATE and math.isfinite(m.yaw_rate)
        self._sp_vel = v
        self._sp_yaw_rate = mc.world_yaw_rate(m.yaw_rate) if use_rate else 0.0
        self._sp_t = self.last_setpoint_t = t
        self.counts["setpoints"] += 1

    def _on_attitude_target(self, m, t: float) -> None:
        mask = int(m.type_mask)
        if mask & (M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE | M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE):
            self.counts["setpoints_ignored"] += 1
            self._text(M.MAV_SEVERITY_WARNING, f"SET_ATTITUDE_TARGET mask {mask} ignored", key=("att", mask))
            return
        r = 0.0 if mask & M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE else m.body_yaw_rate
        if not all(map(math.isfinite, [*m.q, r, m.thrust])) or not any(m.q):
            self.counts["setpoints_ignored"] += 1
            self._text(M.MAV_SEVERITY_WARNING, "SET_ATTITUDE_TARGET not finite: ignored", key="att_nan")
            return
        q, r_flu = mc.attitude_target_enu(list(m.q), r)
        thrust = mc.thrust_newton(m.thrust, self._weight, self.cfg.hover_thrust)
        self._att_out = self.msg(UavAttitudeTarget, quaternion=q, yaw_rate=r_flu, thrust=thrust)
        self._sp_t = self.last_setpoint_t = t
        self.counts["attitude_targets"] += 1

    def _on_command(self, cmd: int, p, m) -> int:
        self.counts["commands"] += 1
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] >= 0.5:
                if not self.armed:
                    self.armed = True
                    self.event("armed", f"uav {self.index}")
                return _ACCEPTED
            if self.armed and not self._on_ground() and _int(p[1]) != _FORCE_DISARM:
                self._text(M.MAV_SEVERITY_WARNING, "Disarm: vehicle in the air", key="disarm")
                return _DENIED
            if self.armed:
                self.armed = False
                self.event("disarmed", f"uav {self.index}")
            return _ACCEPTED
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not _int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return _DENIED
            return self._apply_mode(_int(p[1], -1), _int(p[2]))
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(p[6])
        if cmd == M.MAV_CMD_NAV_LAND:
            self._set_commander("mavlink")
            px4 = self.family == "px4"
            self._start_land(mc.px4_custom_mode(mc.PX4_MAIN_AUTO, mc.PX4_AUTO_LAND) if px4 else M.COPTER_MODE_LAND)
            return _ACCEPTED
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, us = _int(p[0], -1), p[1]
            if mid not in self.intervals:
                return _UNSUPPORTED
            if not math.isfinite(us):
                return _DENIED
            if us < 0:
                self.intervals[mid] = 0.0
            elif us == 0:
                self.intervals[mid] = self._default_intervals[mid]
            else:
                self.intervals[mid] = us * 1e-6
            self._due.pop(mid, None)
            return _ACCEPTED
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = _int(p[0], -1)
            iv = self.intervals.get(mid)
            self.conn.mav.message_interval_send(mid, 0 if iv is None else (-1 if iv == 0 else int(iv * 1e6)))
            return _ACCEPTED
        if cmd in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else _int(p[0], -1)
            if mid not in self.intervals and mid not in _ONCE_MSGS:
                return _UNSUPPORTED
            self._ack(m, cmd, _ACCEPTED)
            self._wire = None
            self._send(mid, self._t)
            return -1  # already acknowledged
        self.counts["commands_unsupported"] += 1
        return _UNSUPPORTED

    def _ack(self, m, command: int, result: int) -> None:
        if result < 0:
            return
        self.conn.mav.command_ack_send(
            command, result, 0, 0, target_system=m.get_srcSystem(), target_component=m.get_srcComponent()
        )

    def _text(self, severity: int, text: str, key=None, force: bool = False) -> None:
        """STATUSTEXT, the same ``key`` at most once per 2 s."""
        key = text if key is None else key
        if len(self._texts) > 256:
            self._texts.clear()
        last = self._texts.get(key)
        if not force and last is not None and self._t - last < _TEXT_INTERVAL:
            return
        self._texts[key] = self._t
        if self.conn is not None:
            self.conn.mav.statustext_send(severity, text[:50].encode())

    def _send_param(self) -> None:
        self.conn.mav.param_value_send(b"SYSID_THISMAV", float(self.sysid), M.MAV_PARAM_TYPE_INT32, 1, 0)

    # -- telemetry ----------------------------------------------------------------------------
    def _telemetry(self, t: float, dt: float) -> None:
        self._wire = None  # the state converted to NED/FRD once per step, when first needed
        for mid, iv in self.intervals.items():
            if iv <= 0.0:
                continue
            due = self._due.get(mid, t)
            if t + 0.5 * dt < due:
                continue
            if self._send(mid, t):
                self.counts["telemetry_sent"] += 1
            due += iv
            self._due[mid] = due if due > t else t + iv

    def _base_mode(self) -> int:
        b = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.commander == "controller":
            b |= M.MAV_MODE_FLAG_AUTO_ENABLED
        elif self.phase in ("guided", "takeoff"):
            b |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            b |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return b

    def _landed_state(self) -> int:
        if self.phase == "takeoff" and self.commander == "mavlink":
            return M.MAV_LANDED_STATE_TAKEOFF
        if self.phase == "land" and self.commander == "mavlink":
            return M.MAV_LANDED_STATE_LANDING
        if not self.armed or self._on_ground():
            return M.MAV_LANDED_STATE_ON_GROUND
        return M.MAV_LANDED_STATE_IN_AIR

    def _send(self, mid: int, t: float) -> bool:
        """Send one message by id; False if there is nothing to send (no state yet)."""
        mav = self.conn.mav
        tb = int(t * 1000) & 0xFFFFFFFF
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
            mav.heartbeat_send(self.mav_type, self.autopilot, self._base_mode(), self.custom_mode, status)
            return True
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            mav.sys_status_send(_SENSORS, _SENSORS, _SENSORS, 0, 50400, -1, 100, 0, 0, 0, 0, 0, 0)
            return True
        if mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            mav.extended_sys_state_send(M.MAV_VTOL_STATE_UNDEFINED, self._landed_state())
            return True
        home = self.cfg.home
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            lat, lon, alt, _ = mc.global_position(home, [0.0, 0.0, 0.0])
            mav.home_position_send(lat, lon, alt, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(t * 1e6))
            return True
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            uid = (self.sysid << 8) | 0xBA
            mav.autopilot_version_send(_CAPABILITIES, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid)
            return True
        st = self._state
        if st is None:
            return False
        w = self._wire
        if w is None:
            w = self._wire = mc.wire_state(st.position, st.velocity, st.quaternion, st.angular_velocity)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            mav.attitude_send(tb, *w.euler, *w.rates)
        elif mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            mav.attitude_quaternion_send(tb, *w.quaternion, *w.rates)
        elif mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            mav.local_position_ned_send(tb, *w.position, *w.velocity)
        elif mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt, rel = mc.global_position(home, st.position)
            vx, vy, vz = (int(max(-32767, min(32767, round(100 * c)))) for c in w.velocity)
            hdg = int(round(math.degrees(mc.heading_ned(st.yaw)) * 100)) % 36000
            mav.global_position_int_send(tb, lat, lon, alt, rel, vx, vy, vz, hdg)
        else:
            return False
        return True

    # -- health -----------------------------------------------------------------------------
    def status(self):
        c = self.conn.counters if self.conn is not None else dict.fromkeys(mc.COUNTERS, 0)
        out: dict[str, float | int | str | bool] = {
            "commander": self.commander,
            "source": self.source,
            "mode": mc.mode_name(self.family, self.custom_mode),
            "armed": self.armed,
            "endpoint": self.cfg.endpoint,
            "system_id": self.sysid,
            "signing": bool(self.cfg.signing_key_file),
            "peers": self.conn.peer_count() if self.conn else 0,
        }
        out.update(c)
        out["rejected"] = sum(c[k] for k in mc.COUNTERS if k not in ("rx", "tx"))
        out.update(self.counts)
        if self._sp_t is not None:
            out["setpoint_age"] = self._t - self._sp_t
        if self.last_error:
            out["last_error"] = self.last_error
        return out
