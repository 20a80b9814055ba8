"""Flight-controller link: the formation controller drives a real or SITL autopilot (issues 8, 15).

Node kind ``mavlink-autopilot`` (:class:`MavlinkAutopilotNode`, params ``index``), realtime mode,
configured by ``[mavlink.N]`` (``role = "autopilot"``). It replaces UAV N's ``autopilot`` + ``uav``
node pair: the controller does not know the difference::

    controller --uav/N/cmd_vel-->  [mavlink-autopilot]  <== MAVLink 2 ==>  ArduPilot / PX4
              <--uav/N/state----                                         (SITL or hardware:
                                                                          UDP, TCP or serial)

Handshake. Every stage re-sends its request every second (or what it must stream), has a
timeout, and on a timeout raises ``stage_timeout`` on ``run/events`` naming the stage, the
autopilot's last STATUSTEXT and its last COMMAND_ACK to us; the stage is then retried (a
``link_retry`` count) and after ``max_retries`` the link gives up: ``node_error`` (the run ends
non-zero; see the launcher) and stage ``failed``. ``link_stage`` events trace the transitions.

==================  =================================================================  ==========================
stage               done when (what the autopilot reports)                             timeout
==================  =================================================================  ==========================
``connect``         the transport is up (TCP connected; UDP/serial at once)             ``stage_timeout``
``wait_heartbeat``  a HEARTBEAT from an autopilot (system ``system_id`` or the first)    ``stage_timeout``
``params``          PARAM_VALUE of every parameter relied on (ArduPilot attitude mode:  ``stage_timeout``
                    GUID_OPTIONS) and of each ``set_params`` entry, after PARAM_SET
``position``        LOCAL_POSITION_NED (the autopilot's position estimate) and ATTITUDE  ``position_timeout``
``prestream``       PX4: 1 s of zero-velocity setpoints (OFFBOARD needs a stream)       --
``mode``            HEARTBEAT reports GUIDED / OFFBOARD (an ACK alone is not trusted)   ``stage_timeout``
``interlock_off``   heli (ArduPilot): interlock released (DO_AUX_FUNCTION ACK / RC low)  ``stage_timeout``
``arm``             HEARTBEAT reports armed                                             ``stage_timeout``
``interlock``       heli: interlock engaged (DO_AUX_FUNCTION ACK, or RC override sent)  ``stage_timeout``
``takeoff``         ArduPilot: COMMAND_ACK ACCEPTED of our NAV_TAKEOFF                   ``stage_timeout``
``runup``           heli: the takeoff leaves the ground (EXTENDED_SYS_STATE landed_state ``runup_timeout``
                    no longer ON_GROUND, or 0.3 m climbed): the rotor run-up is complete
``climb``           altitude >= 95 % of ``takeoff_altitude`` (PX4: velocity setpoints)   ``climb_timeout``
``active``          streaming the controller's commands                                 --
==================  =================================================================  ==========================

What ArduPilot reports for the heli run-up: nothing direct. ``AP_MotorsHeli::set_rotor_runup_complete``
writes only a dataflash event (ROTOR_RUNUP_COMPLETE); over MAVLink the observable is that an
accepted takeoff stays ``land_complete`` (landed_state ON_GROUND) until the spool state is
THROTTLE_UNLIMITED (``Mode::_TakeOff``, ``AP_MotorsHeli::output`` spool logic), plus the RPM
message of the rotor speed sensor (SITL's heli parameters: RPM1_TYPE 10), quoted in the event.

Each stage checks what the HEARTBEAT says: if the mode leaves GUIDED/OFFBOARD before
``active`` the link goes back to ``mode``; if the autopilot disarms itself (ArduPilot's
DISARM_DELAY after a refused takeoff on the ground: ``Copter::auto_disarm_check``) the link goes
back to arming (``autopilot_disarmed`` event, counted as a retry). A COMMAND_ACK advances a
stage only if it answers the command this stage sent, after it sent it, addressed to our system
and component. Helicopters (HEARTBEAT MAV_TYPE_HELICOPTER, ArduPilot): arming needs the motor
interlock off (``AP_Arming_Copter`` "Motor Interlock Enabled"; SITL's RC8 = 1800 engages it),
a takeoff needs it on (``Mode::do_user_takeoff``); ``interlock = "auto"`` drives it with
MAV_CMD_DO_AUX_FUNCTION MOTOR_INTERLOCK (aux function 32, ArduPilot >= 4.1:
``GCS_MAVLINK::handle_command_do_aux_function``) and, if the autopilot refuses that, with
RC_CHANNELS_OVERRIDE of ``interlock_channel`` re-sent every 0.2 s for the whole flight (an
override lapses after RC_OVERRIDE_TIME, 3 s).

Parameters (``params`` stage): ArduPilot Copter reads SET_ATTITUDE_TARGET.thrust as a climb-rate
demand unless GUID_OPTIONS bit 3 (8) is set (``ModeGuided::set_attitude_target_provides_thrust``;
table: :data:`barlift.bridges.mavlink_dialect.FAMILY`). With ``command = "attitude"`` the link
reads GUID_OPTIONS; if bit 3 is clear and ``set_params`` does not set it, the link refuses to
start (``node_error`` naming the parameter). ``set_params`` entries are written by PARAM_SET and
confirmed by the PARAM_VALUE the autopilot answers.

Then it streams ``uav/N/cmd_vel`` every step as SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED,
type mask 1479: velocity + yaw rate), or with ``command = "attitude"`` the adaptation stage's
``uav/N/attitude_target`` as SET_ATTITUDE_TARGET with type mask 0 (quaternion, all three body
rates: roll and pitch rate 0, the target's yaw rate, valid for both families; never a mixed
rate mask) and thrust normalized so that the UAV's weight maps to ``hover_thrust``. A command
older than ``setpoint_timeout`` is replaced by zero velocity (hold). If the autopilot leaves
GUIDED/OFFBOARD or disarms while ``active`` (a pilot took over, or its own failsafe), the link
stops streaming and does not fight back (``autopilot_override`` event).
:meth:`MavlinkAutopilotNode.request_land` (and ``land_at``, and :meth:`close` with ``on_close = "land"``) lands:
ArduPilot mode LAND, PX4 MAV_CMD_NAV_LAND.

Telemetry: SET_MESSAGE_INTERVAL for LOCAL_POSITION_NED, then ATTITUDE_QUATERNION (one request at
a time: a COMMAND_ACK does not say which message it is for), and ATTITUDE if the autopilot
refuses ATTITUDE_QUATERNION. ``uav/N/link`` (:class:`~barlift.bus.messages.UavLink`) reports the stage every step, ``ready`` once
``active``: the formation controller's pre-flight gate starts the mission when every link is
ready (:mod:`barlift.controller.preflight`). ``uav/N/state`` (ENU/FLU, plus ``origin``) is published every step
from the latest sample (``telemetry_age`` in the status says how old) — and nothing at all until
the autopilot has reported a position and an attitude: no invented state (the consumers wait, as
for a missing producer). No HEARTBEAT for ``link_timeout`` raises ``link_lost`` (the
controller's failsafe); its return raises ``link_restored``. A run that ends with the link short
of ``active`` (or overridden) raises ``node_error`` naming the stage where it stopped. Each link
sends as system 255 (a GCS) with its own component id (``component_id``, default one per UAV
index), so links through one router do not collide. Signing: ``signing_key_file``. Frame
conversions: :mod:`barlift.bridges.mavlink_frames` (the one place). The socket is opened at the
first step, in the process that runs the node.
"""

from __future__ import annotations

from barlift.bus.messages import RunEvent, UavAttitudeTarget, UavCmdVel, UavLink, UavState
from barlift.bus.node import Node

from . import mavlink_config as cfgmod
from . import mavlink_dialect as md
from . import mavlink_frames as mf
from .mavlink_dialect import M
from .mavlink_transport import COUNTERS, MavConnection, parse_endpoint

#: our system id on the link: a ground station (ArduPilot's GCS failsafe listens to SYSID_MYGCS 255)
GCS_SYSTEM_ID = 255

_RETRY = 1.0  # s between two copies of a handshake request
_RC_RESEND = 0.2  # s between two RC overrides (they lapse after RC_OVERRIDE_TIME = 3 s)
_PRESTREAM = 1.0  # s of setpoints streamed before PX4's OFFBOARD request
_CLIMB_DONE = 0.95  # the climb is done within 5 % of takeoff_altitude
_RUNUP_CLIMB = 0.3  # m climbed: the heli's takeoff has left the ground (run-up complete)
_ACK_NAMES = {v: k[len("MAV_RESULT_"):] for k, v in vars(M).items()
              if k.startswith("MAV_RESULT_") and isinstance(v, int) and not k.endswith("ENUM_END")}
_CMD_NAMES = {v: k[len("MAV_CMD_"):] for k, v in vars(M).items()
              if k.startswith("MAV_CMD_") and isinstance(v, int) and not k.endswith("ENUM_END")}
_NOT_VEHICLES = {
    M.MAV_TYPE_GCS,
    M.MAV_TYPE_GIMBAL,
    M.MAV_TYPE_ADSB,
    M.MAV_TYPE_ONBOARD_CONTROLLER,
    M.MAV_TYPE_CAMERA,
    M.MAV_TYPE_ANTENNA_TRACKER,
}
#: stages before ``active`` in which the autopilot must be in GUIDED/OFFBOARD
_NEED_MODE = ("interlock_off", "arm", "interlock", "takeoff", "runup", "climb")
#: stages in which the autopilot must be armed
_NEED_ARMED = ("interlock", "takeoff", "runup", "climb")
#: stages a run may end in and still have done its job
_OK_AT_END = ("active", "landing", "landed")


class MavlinkAutopilotNode(Node):
    """Link from the formation controller to an external autopilot (see the module docstring).

    Params: ``index`` (UAV index N). Configuration ``[mavlink.N]`` with ``role = "autopilot"``:
    ``endpoint``, ``family``, ``command``, ``setpoint_timeout``, ``link_timeout``,
    ``telemetry_rate``, ``signing_key_file``, ``system_id``, ``component_id``,
    ``takeoff_altitude``, ``takeoff_speed``, ``origin``, ``on_close``, ``hover_thrust``,
    ``set_params``, ``stage_timeout``, ``position_timeout``, ``runup_timeout``,
    ``climb_timeout``, ``max_retries``, ``interlock``, ``interlock_channel``, ``land_at``.

    Inputs: ``uav/N/cmd_vel`` (UavCmdVel, world ENU m/s, yaw rate rad/s) and, with
    ``command = "attitude"``, ``uav/N/attitude_target`` (UavAttitudeTarget). Output:
    ``uav/N/state`` (UavState, ENU/FLU, from the autopilot's telemetry; none before the
    autopilot reports a position) and ``uav/N/link`` (UavLink, every step: the stage, ready
    once ``active``; the controller's pre-flight gate). Sporadic: ``run/events``.
    """

    kind = "mavlink-autopilot"
    default_period = 0.02

    def __init__(self, name, scenario, params=None):
        super().__init__(name, scenario, params)
        self.index, self.cfg = cfgmod.bridge_config(scenario, self.params, "autopilot", self.kind)
        i, cfg = self.index, self.cfg
        self.family = cfg.family
        self.fam = md.FAMILY[cfg.family]
        self.uav_cfg = scenario.uav[str(i)]
        self.cmd_topic = f"uav/{i}/cmd_vel"
        self.att_topic = f"uav/{i}/attitude_target"
        self.state_topic = f"uav/{i}/state"
        self.inputs = {self.cmd_topic: UavCmdVel}
        if cfg.command == "attitude":
            self.inputs[self.att_topic] = UavAttitudeTarget
        self.link_topic = f"uav/{i}/link"
        self.outputs = {self.state_topic: UavState, self.link_topic: UavLink}
        self.sporadic = {"run/events": RunEvent}
        alt = cfg.takeoff_altitude or self.uav_cfg.position[2]
        self.takeoff_altitude = alt if alt > 0.0 else 2.5
        self._weight = cfgmod.uav_weight(scenario, i)
        self._duration = float(scenario.run.duration)
        self.component_id = cfgmod.link_component_id(cfg, i)
        self._key = cfgmod.signing_key_of(cfg, i)  # a bad key file is refused before the run
        self.conn: MavConnection | None = None

        self.stage = "connect"
        self.target_system = cfg.system_id
        self.target_component = M.MAV_COMP_ID_AUTOPILOT1
        self.custom_mode: int | None = None
        self.armed = False
        self.heli = False  # the autopilot reports MAV_TYPE_HELICOPTER
        self.link = "none"  # none | up | lost
        self._t = 0.0
        self._hb_t: float | None = None
        self._hb_bad = 0  # consecutive heartbeats outside our external mode (while active)
        self._stage_t = 0.0
        self._sent: dict[str, float] = {}  # request name -> last time sent
        self._cmd_sent: dict[int, float] = {}  # command -> last time sent (for ACK matching)
        self._acks: dict[int, tuple[int, float]] = {}  # command -> (result, time) of ACKs to us
        self.last_ack = ""
        self._lpos = None
        self._att_q = None
        self._att = None
        self._tel_t: float | None = None
        self._landed_state: int | None = None
        self._rpm: float | None = None
        self._alt0 = 0.0  # altitude when the takeoff was accepted (m)
        self._cmd_ok = False
        self._land_requested = False
        self._texts: dict[str, float] = {}
        self.last_text = ""
        #: parameters read from the autopilot (name -> value)
        self.ap_params: dict[str, float] = {}
        self._param_t: dict[str, float] = {}  # name -> time of the last PARAM_VALUE
        # telemetry requests, one at a time: [msg id, state]; state pending | accepted | refused
        self._intervals = [[M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "pending"],
                           [M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, "pending"]]
        self._interval_tries = 0
        self._interval_t = 0.0  # time the pending request was first sent
        self.interlock_method = cfg.interlock  # auto -> aux_function | rc_override once decided
        self._rc_interlock: int | None = None  # PWM the link holds on the interlock channel
        self.retries = 0
        self.was_active = False  # the link reached ``active`` at some point of the run
        self._ended = False
        self.counts = {"setpoints_sent": 0, "attitude_targets_sent": 0, "cmd_stale": 0, "link_losses": 0,
                       "handler_errors": 0, "stage_timeouts": 0, "auto_disarms_seen": 0, "mode_regressions": 0,
                       "acks_not_ours": 0, "rc_overrides_sent": 0}
        self.last_error = ""

    # -- life cycle -------------------------------------------------------------------------
    def warmup(self) -> None:
        """Nothing: the connection is opened at the first step, in the process that runs the
        node. The worker zygote builds and warms every node before it forks the workers; a
        TCP connection opened there would be the one a one-client server (ArduPilot SITL)
        serves, and the worker's own would wait unanswered."""

    def _open(self) -> None:
        if self.conn is not None:
            return
        conn = MavConnection(
            parse_endpoint(self.cfg.endpoint, f"mavlink.{self.index}.endpoint"),
            source_system=GCS_SYSTEM_ID,
            source_component=self.component_id,
            signing_key=self._key,
            peer_timeout=max(5.0, self.cfg.link_timeout),
            link_id=self.index,
        )
        conn.open()
        self.conn = conn  # set once bound/connected

    def close(self) -> None:
        if self.conn is None:
            return
        if self.link == "up" and self.stage in ("takeoff", "runup", "climb", "active"):
            if self.cfg.on_close == "land":
                self._send_land()
            else:
                self._send_velocity([0.0, 0.0, 0.0], 0.0)
                if self.family == "px4":
                    self._command(M.MAV_CMD_DO_SET_MODE, 1, md.PX4_MAIN_AUTO, md.PX4_AUTO_LOITER)
                else:
                    self._command(M.MAV_CMD_DO_SET_MODE, 1, M.COPTER_MODE_LOITER)
            self.conn.poll(self._t)  # flush a TCP send buffer
        self.conn.close()
        self.conn = None

    def initial(self):
        return {self.state_topic: None, self.link_topic: self._link_msg()}

    def _link_msg(self) -> UavLink:
        """``uav/N/link``: the handshake stage; ready once ``active`` (the pre-flight gate)."""
        mode = md.mode_name(self.family, self.custom_mode) if self.custom_mode is not None else "no heartbeat"
        detail = f"mode {mode}, {'armed' if self.armed else 'disarmed'}"
        if self.last_text:
            detail += f", last STATUSTEXT {self.last_text!r}"
        return self.msg(UavLink, stage=self.stage, ready=self.stage == "active", detail=detail)

    def request_land(self) -> None:
        """Land the UAV (ArduPilot LAND mode, PX4 MAV_CMD_NAV_LAND) and stop streaming."""
        self._land_requested = True

    # -- step -------------------------------------------------------------------------------
    def step(self, t, dt, inputs):
        self._open()
        self._t = t
        for m in self.conn.poll(t):
            try:
                self._handle(m, t)
            except Exception as e:  # noqa: BLE001 - a message never raises through the node
                self.counts["handler_errors"] += 1
                self.last_error = f"{m.get_type()}: {type(e).__name__}: {e}"
        self._heartbeat(t)
        self._watch_link(t)
        self._advance(t, inputs)
        self._hold_interlock(t)
        if not self._ended and t + dt >= self._duration - 1e-9:
            self._ended = True
            if self.stage != "failed" and not (self.was_active and self.stage in _OK_AT_END):
                self._fail(f"the run ended with the link in stage {self.stage!r}, short of 'active'"
                           if not self.was_active else f"the run ended with the link {self.stage!r}")
        return {self.state_topic: self._state_msg(), self.link_topic: self._link_msg()}

    def _heartbeat(self, t: float) -> None:
        if t - self._sent.get("heartbeat", -1e9) >= 1.0:
            self._sent["heartbeat"] = t
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)

    def _watch_link(self, t: float) -> None:
        if self._hb_t is None:
            return
        age = t - self._hb_t
        if self.link == "up" and age > self.cfg.link_timeout:
            self.link = "lost"
            self.counts["link_losses"] += 1
            self.event("link_lost", f"uav {self.index}: no HEARTBEAT from system {self.target_system} for {age:.2f} s")

    def _where(self) -> str:
        """The autopilot's last words: STATUSTEXT and COMMAND_ACK to us."""
        return f"last STATUSTEXT {self.last_text!r}, last COMMAND_ACK {self.last_ack or 'none'}"

    def _set_stage(self, stage: str, t: float, why: str = "") -> None:
        if stage == "active":
            self.was_active = True
        if stage != self.stage:
            self.event("link_stage", f"uav {self.index}: {self.stage} -> {stage}" + (f" ({why})" if why else ""))
            self.stage, self._stage_t = stage, t
            self._sent = {k: v for k, v in self._sent.items() if k in ("heartbeat", "intervals", "rc")}

    def _fail(self, why: str) -> None:
        """Give up: ``node_error`` (a run with it ends non-zero) naming the stage and the
        autopilot's last words; the link stays in stage ``failed`` (it sends nothing more than
        heartbeats: the autopilot keeps its own failsafes)."""
        self.last_error = why
        self.event("node_error", f"uav {self.index}: MAVLink link failed in stage {self.stage!r}: {why}; {self._where()}")
        self._set_stage("failed", self._t)

    def _stage_timeout(self, t: float, limit: float, back: str | None = None) -> bool:
        """True (and handled) if the current stage has run longer than ``limit`` s: event,
        retry count, back to ``back`` (default: the same stage again) or give up."""
        if t - self._stage_t <= limit:
            return False
        self.counts["stage_timeouts"] += 1
        st = self.stage
        self.event("stage_timeout", f"uav {self.index}: stage {st!r} timed out after {limit:g} s; {self._where()}")
        self._retry(t, back or st, f"stage {st!r} timed out")
        return True

    def _retry(self, t: float, back: str, why: str) -> None:
        self.retries += 1
        if self.retries > self.cfg.max_retries:
            self._fail(f"{why}; gave up after {self.cfg.max_retries} retries")
            return
        self.event("link_retry", f"uav {self.index}: retry {self.retries}/{self.cfg.max_retries} from stage {back!r} ({why})")
        if back == self.stage:
            self._stage_t = t
            self._sent = {k: v for k, v in self._sent.items() if k in ("heartbeat", "intervals", "rc")}
        else:
            self._set_stage(back, t, why)

    def _due(self, name: str, t: float, every: float = _RETRY) -> bool:
        if t - self._sent.get(name, -1e9) >= every:
            self._sent[name] = t
            return True
        return False

    def _acked(self, command: int) -> int | None:
        """Result of the autopilot's answer to our ``command`` sent in this stage, or None."""
        r = self._acks.get(command)
        sent = self._cmd_sent.get(command)
        if r is None or sent is None or r[1] < self._stage_t or r[1] < sent - _RETRY:
            return None
        return r[0]

    # -- handshake / streaming state machine ----------------------------------------------------
    def _external(self) -> bool:
        return self.custom_mode is not None and md.is_external_mode(self.family, self.custom_mode)

    def _altitude(self) -> float | None:
        return None if self._lpos is None else -float(self._lpos.z)

    def _uses_interlock(self) -> bool:
        return self.heli and self.family == "ardupilot" and self.cfg.interlock != "none"

    def _after_mode(self) -> str:
        return "interlock_off" if self._uses_interlock() else "arm"

    def _advance(self, t: float, inputs) -> None:
        st = self.stage
        cfg = self.cfg
        if st in ("failed", "landed", "overridden"):
            return
        if st == "connect":
            if self.conn.connected():
                self._set_stage("wait_heartbeat", t)
            else:
                self._stage_timeout(t, cfg.stage_timeout)
            return
        if st == "wait_heartbeat":
            self._stage_timeout(t, cfg.stage_timeout)  # the HEARTBEAT handler advances it
            return
        if cfg.land_at > 0.0 and t >= cfg.land_at:
            self._land_requested = True
        if self._land_requested and st not in ("landing", "landed"):
            self._set_stage("landing", t, "land requested")
            st = self.stage
        self._request_intervals(t)
        px4 = self.family == "px4"
        # what the HEARTBEAT says, checked in every stage before active
        if st in _NEED_ARMED and not self.armed and self._hb_t is not None and self._hb_t > self._stage_t:
            self.counts["auto_disarms_seen"] += 1
            self.event("autopilot_disarmed", f"uav {self.index}: the autopilot disarmed in stage {st!r}; {self._where()}")
            self._retry(t, self._after_mode(), "the autopilot disarmed")
            return
        if st in _NEED_MODE and not self._external() and self._hb_t is not None and self._hb_t > self._stage_t:
            self.counts["mode_regressions"] += 1
            mode = md.mode_name(self.family, self.custom_mode or 0)
            self.event("mode_lost", f"uav {self.index}: the autopilot reports {mode} in stage {st!r}: back to 'mode'")
            self._set_stage("mode", t, f"autopilot in {mode}")
            return
        if st == "params":
            self._stage_params(t)
        elif st == "position":
            if self._lpos is not None and (self._att_q is not None or self._att is not None):
                self._set_stage("prestream" if px4 else "mode", t)
            else:
                self._stage_timeout(t, cfg.position_timeout)
        elif st == "prestream":
            self._send_velocity([0.0, 0.0, 0.0], 0.0)
            if t - self._stage_t >= _PRESTREAM:
                self._set_stage("mode", t)
        elif st == "mode":
            if px4:
                self._send_velocity([0.0, 0.0, 0.0], 0.0)
            if self._external() and self._hb_t is not None and self._hb_t > self._stage_t:
                self._set_stage("active" if self._flying() and self.armed else self._after_mode(), t)
            elif not self._stage_timeout(t, cfg.stage_timeout) and self._due("mode", t):
                if px4:
                    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                    self._command(M.MAV_CMD_DO_SET_MODE, base, md.PX4_MAIN_OFFBOARD)
                else:
                    self._command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.COPTER_MODE_GUIDED)
        elif st == "interlock_off":
            if self.armed:
                self._set_stage("interlock", t)
            elif self._drive_interlock(t, on=False):
                self._set_stage("arm", t)
            else:
                self._stage_timeout(t, cfg.stage_timeout)
        elif st == "arm":
            if px4:
                self._send_velocity([0.0, 0.0, 0.0], 0.0)
            if self.armed and self._hb_t is not None and self._hb_t > self._stage_t:
                self._set_stage("climb" if px4 else ("interlock" if self._uses_interlock() else "takeoff"), t)
            elif not self._stage_timeout(t, cfg.stage_timeout) and self._due("arm", t, _RETRY if px4 else 2.0):
                self._command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        elif st == "interlock":
            if self._drive_interlock(t, on=True):
                self._set_stage("takeoff", t)
            else:
                self._stage_timeout(t, cfg.stage_timeout)
        elif st == "takeoff":  # ArduPilot
            self._stage_takeoff(t)
        elif st == "runup":  # ArduPilot heli: the accepted takeoff waits for the rotor
            alt = self._altitude()
            left = self._landed_state not in (None, M.MAV_LANDED_STATE_ON_GROUND)
            if left or (alt is not None and alt - self._alt0 >= _RUNUP_CLIMB):
                rpm = f", rotor {self._rpm:.0f} rpm" if self._rpm is not None else ""
                self.event("runup_complete", f"uav {self.index}: the takeoff left the ground after "
                           f"{t - self._stage_t:.1f} s of run-up{rpm}")
                self._set_stage("climb", t)
            else:
                self._stage_timeout(t, cfg.runup_timeout, back="takeoff")
        elif st == "climb":
            alt = self._altitude()
            done = alt is not None and alt >= _CLIMB_DONE * self.takeoff_altitude
            if px4 and not done:
                self._send_velocity([0.0, 0.0, cfg.takeoff_speed], 0.0)
            if done:
                self._set_stage("active", t)
                self._hb_bad = 0
            elif t - self._stage_t > cfg.climb_timeout and alt is not None and alt > 1.0:
                self.event("stage_timeout", f"uav {self.index}: climb reached {alt:.2f} m of "
                           f"{self.takeoff_altitude:g} m in {cfg.climb_timeout:g} s: flying from here; {self._where()}")
                self.counts["stage_timeouts"] += 1
                self._set_stage("active", t)
                self._hb_bad = 0
            else:
                self._stage_timeout(t, cfg.climb_timeout, back="mode" if px4 else "takeoff")
        elif st == "active":
            if self._hb_bad >= 2:
                self.event(
                    "autopilot_override",
                    f"uav {self.index}: autopilot in {md.mode_name(self.family, self.custom_mode or 0)}"
                    f"{'' if self.armed else ', disarmed'}: link stops streaming",
                )
                self._set_stage("overridden", t)
            else:
                self._stream(t, inputs)
        elif st == "landing":
            if not self.armed and self._hb_t is not None and self._hb_t > self._stage_t:
                self.event("landed", f"uav {self.index}: autopilot disarmed")
                self._set_stage("landed", t)
            elif self._due("land", t):
                self._send_land()

    def _flying(self) -> bool:
        alt = self._altitude()
        return alt is not None and alt >= 0.5 * self.takeoff_altitude

    def _stage_takeoff(self, t: float) -> None:
        if self._flying():
            self._set_stage("climb", t, "already flying")
            return
        ack = self._acked(M.MAV_CMD_NAV_TAKEOFF)
        if ack == M.MAV_RESULT_ACCEPTED:
            alt = self._altitude()
            self._alt0 = alt if alt is not None else 0.0
            self._set_stage("runup" if self._uses_interlock() else "climb", t)
        elif not self._stage_timeout(t, self.cfg.stage_timeout, back=self._after_mode()) and self._due("takeoff", t):
            self._command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, self.takeoff_altitude)

    # -- parameters -----------------------------------------------------------------------------
    def _needed_params(self) -> list[str]:
        names = list(self.cfg.set_params)
        if self.cfg.command == "attitude" and self.fam.thrust_param and self.fam.thrust_param not in names:
            names.append(self.fam.thrust_param)
        return names

    def _stage_params(self, t: float) -> None:
        names = self._needed_params()
        missing = [n for n in names if self._param_t.get(n, -1.0) < self._stage_t]
        want = {k: float(v) for k, v in self.cfg.set_params.items()}
        wrong = [n for n in names if n in want and n not in missing and self.ap_params[n] != want[n]]
        if not missing and not wrong:
            if self.cfg.command == "attitude" and not md.thrust_is_thrust(self.family, self.ap_params):
                p, bit = self.fam.thrust_param, self.fam.thrust_bit
                self._fail(f"command = 'attitude' needs {p} bit {bit.bit_length() - 1} ({bit}) set: the autopilot "
                           f"reads SET_ATTITUDE_TARGET thrust as a climb rate with {p} = {self.ap_params.get(p, 0):g}; "
                           f"set it on the autopilot, or let the link set it: mavlink.{self.index}.set_params = "
                           f"{{{p} = {int(self.ap_params.get(p, 0)) | bit}}}")
                return
            self._set_stage("position", t)
            return
        if self._stage_timeout(t, self.cfg.stage_timeout):
            return
        if self._due("params", t):
            for n in missing:
                self.conn.mav.param_request_read_send(self.target_system, self.target_component, n.encode(), -1)
            for n in wrong:
                typ = M.MAV_PARAM_TYPE_INT32 if want[n].is_integer() else M.MAV_PARAM_TYPE_REAL32
                self.conn.mav.param_set_send(self.target_system, self.target_component, n.encode(), want[n], typ)
                self.event("param_set", f"uav {self.index}: {n} {self.ap_params[n]:g} -> {want[n]:g}")

    # -- helicopter interlock -------------------------------------------------------------------
    def _drive_interlock(self, t: float, on: bool) -> bool:
        """Drive the heli motor interlock (see the module docstring); True once done."""
        pos = md.AUX_POS_HIGH if on else md.AUX_POS_LOW
        if self.interlock_method in ("auto", "aux_function"):
            ack = self._acked(M.MAV_CMD_DO_AUX_FUNCTION)
            if ack == M.MAV_RESULT_ACCEPTED:
                self.event("interlock", f"uav {self.index}: motor interlock {'on' if on else 'off'} (DO_AUX_FUNCTION)")
                return True
            if ack is not None and self.interlock_method == "auto":
                self.interlock_method = "rc_override"
                self.event("interlock", f"uav {self.index}: DO_AUX_FUNCTION answered {_ACK_NAMES.get(ack, ack)}: "
                           f"driving RC{self.cfg.interlock_channel} by RC_CHANNELS_OVERRIDE")
            elif self._due("aux", t):
                self._command(M.MAV_CMD_DO_AUX_FUNCTION, md.AUX_MOTOR_INTERLOCK, pos)
            if self.interlock_method != "rc_override":
                return False
        pwm = 2000 if on else 1000
        first = self._rc_interlock != pwm
        self._rc_interlock = pwm
        self._hold_interlock(t, force=True)
        if first:
            self.event("interlock", f"uav {self.index}: motor interlock {'on' if on else 'off'} "
                       f"(RC{self.cfg.interlock_channel} {pwm} us, re-sent every {_RC_RESEND} s)")
        # no direct confirmation: arming (off) and the takeoff (on) are refused otherwise
        return t - self._stage_t >= 2 * _RC_RESEND

    def _hold_interlock(self, t: float, force: bool = False) -> None:
        """Keep an RC override of the interlock channel alive (every 0.2 s, for the whole flight)."""
        if self._rc_interlock is None or self.stage in ("failed", "landed") or self.conn is None:
            return
        if not force and t - self._sent.get("rc", -1e9) < _RC_RESEND:
            return
        self._sent["rc"] = t
        ch = [md.RC_NO_CHANGE] * 18
        ch[self.cfg.interlock_channel - 1] = self._rc_interlock
        self.conn.mav.rc_channels_override_send(self.target_system, self.target_component, *ch)
        self.counts["rc_overrides_sent"] += 1

    # -- telemetry requests ---------------------------------------------------------------------
    def _request_intervals(self, t: float) -> None:
        """SET_MESSAGE_INTERVAL, one message at a time (5 tries each; a COMMAND_ACK does not say
        which message it is for); ATTITUDE when the autopilot refuses ATTITUDE_QUATERNION."""
        for item in self._intervals:
            mid, state = item
            if state != "pending":
                continue
            ack = self._acks.get(M.MAV_CMD_SET_MESSAGE_INTERVAL)
            if ack is not None and ack[1] >= self._interval_t:
                item[1] = "accepted" if ack[0] == M.MAV_RESULT_ACCEPTED else "refused"
                self._interval_tries = 0
                del self._acks[M.MAV_CMD_SET_MESSAGE_INTERVAL]
                if item[1] == "refused" and mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
                    self.event("telemetry", f"uav {self.index}: ATTITUDE_QUATERNION refused "
                               f"({_ACK_NAMES.get(ack[0], ack[0])}): requesting ATTITUDE")
                    self._intervals.append([M.MAVLINK_MSG_ID_ATTITUDE, "pending"])
                continue
            if self._interval_tries >= 5:
                item[1] = "refused"
                self._interval_tries = 0
                continue
            if self._due("intervals", t):
                if self._interval_tries == 0:
                    self._interval_t = t
                self._interval_tries += 1
                self._command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / self.cfg.telemetry_rate)
            return

    def _stream(self, t: float, inputs) -> None:
        timeout = self.cfg.setpoint_timeout
        if self.cfg.command == "attitude":
            att = inputs.get(self.att_topic)
            if att is not None and self.input_age.get(self.att_topic, 0.0) <= timeout:
                self._cmd_ok = True
                self._send_attitude(att)
                return
        else:
            cmd = inputs.get(self.cmd_topic)
            if cmd is not None and self.input_age.get(self.cmd_topic, 0.0) <= timeout:
                self._cmd_ok = True
                self._send_velocity(cmd.velocity, cmd.yaw_rate)
                return
        if self._cmd_ok:
            self._cmd_ok = False
            self.counts["cmd_stale"] += 1
            self.event("setpoint_timeout", f"uav {self.index}: command older than {timeout} s: sending zero velocity")
        self._send_velocity([0.0, 0.0, 0.0], 0.0)

    # -- sending --------------------------------------------------------------------------------
    def _command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self._cmd_sent[command] = self._t
        self.conn.mav.command_long_send(self.target_system, self.target_component, command, 0, *p)

    def _send_velocity(self, v_enu, yaw_rate_enu: float) -> None:
        v, r = mf.velocity_setpoint_ned(v_enu, yaw_rate_enu)
        self.conn.mav.set_position_target_local_ned_send(
            int(self._t * 1000) & 0xFFFFFFFF,
            self.target_system,
            self.target_component,
            M.MAV_FRAME_LOCAL_NED,
            md.MASK_VELOCITY_YAW_RATE,
            0.0,
            0.0,
            0.0,
            *v,
            0.0,
            0.0,
            0.0,
            0.0,
            r,
        )
        self.counts["setpoints_sent"] += 1

    def _send_attitude(self, att: UavAttitudeTarget) -> None:
        q, r = mf.attitude_target_ned(att.quaternion, att.yaw_rate)
        thrust = mf.thrust_normalized(att.thrust, self._weight, self.cfg.hover_thrust)
        self.conn.mav.set_attitude_target_send(
            int(self._t * 1000) & 0xFFFFFFFF,
            self.target_system,
            self.target_component,
            md.ATT_MASK_Q_RATES_THRUST,
            q,
            0.0,
            0.0,
            r,
            thrust,
        )
        self.counts["attitude_targets_sent"] += 1

    def _send_land(self) -> None:
        if self.family == "px4":
            self._command(M.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))
        else:
            self._command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.COPTER_MODE_LAND)

    # -- receiving ------------------------------------------------------------------------------
    def _handle(self, m, t: float) -> None:
        typ = m.get_type()
        src = m.get_srcSystem()
        if typ == "HEARTBEAT":
            if m.type in _NOT_VEHICLES or m.autopilot == M.MAV_AUTOPILOT_INVALID:
                return
            if self.target_system == 0:
                self.target_system = src
            if src != self.target_system:
                return
            self.target_component = m.get_srcComponent()
            self._on_heartbeat(m, t)
            return
        if src != self.target_system:
            return
        if typ == "LOCAL_POSITION_NED":
            self._lpos, self._tel_t = m, t
        elif typ == "ATTITUDE_QUATERNION":
            self._att_q = m
        elif typ == "ATTITUDE":
            self._att = m
        elif typ == "EXTENDED_SYS_STATE":
            self._landed_state = int(m.landed_state)
        elif typ == "RPM":
            self._rpm = float(m.rpm1)
        elif typ == "PARAM_VALUE":
            name = m.param_id.decode(errors="replace") if isinstance(m.param_id, bytes) else str(m.param_id)
            name = name.split("\x00", 1)[0]
            if name in self._needed_params():
                self.ap_params[name] = float(m.param_value)
                self._param_t[name] = t
        elif typ == "COMMAND_ACK":
            self._on_ack(m, t)
        elif typ == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
            self.last_text = text
            if m.severity <= M.MAV_SEVERITY_WARNING and t - self._texts.get(text, -1e9) > 10.0:
                self._texts[text] = t
                self.event("autopilot_text", f"uav {self.index}: {text}")

    def _on_ack(self, m, t: float) -> None:
        """Keep a COMMAND_ACK only if it answers a command we sent, to our system and component
        (a MAVLink 1 ACK has no target: then only if we sent that command in the last second)."""
        cmd = int(m.command)
        tgt = (getattr(m, "target_system", 0), getattr(m, "target_component", 0))
        sent = self._cmd_sent.get(cmd)
        ours = tgt == (GCS_SYSTEM_ID, self.component_id) or (tgt == (0, 0) and sent is not None and t - sent <= _RETRY)
        if not ours or sent is None:
            self.counts["acks_not_ours"] += 1
            return
        self._acks[cmd] = (int(m.result), t)
        if cmd != M.MAV_CMD_SET_MESSAGE_INTERVAL:  # the handshake's commands, for the events
            self.last_ack = f"{_CMD_NAMES.get(cmd, cmd)} {_ACK_NAMES.get(int(m.result), m.result)}"

    def _on_heartbeat(self, m, t: float) -> None:
        first = self._hb_t is None
        self._hb_t = t
        self.custom_mode = int(m.custom_mode)
        self.armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        self.heli = m.type == M.MAV_TYPE_HELICOPTER
        if self.stage == "active":
            self._hb_bad = 0 if (self._external() and self.armed) else self._hb_bad + 1
        if first:
            expected = M.MAV_AUTOPILOT_PX4 if self.family == "px4" else M.MAV_AUTOPILOT_ARDUPILOTMEGA
            if m.autopilot != expected:
                self.event(
                    "autopilot_family",
                    f"uav {self.index}: mavlink.{self.index}.family is {self.family!r} but the autopilot reports MAV_AUTOPILOT {m.autopilot}",
                )
        if self.link != "up":
            if self.link == "lost":
                self.event("link_restored", f"uav {self.index}: HEARTBEAT from system {self.target_system} again")
            self.link = "up"
        if self.stage in ("connect", "wait_heartbeat"):
            self._set_stage("params" if self._needed_params() else "position", t)

    # -- output -------------------------------------------------------------------------------
    def _state_msg(self) -> UavState | None:
        if self._lpos is None or (self._att_q is None and self._att is None):
            return None  # no invented state: nothing until the autopilot reports a position
        f = mf.bus_state_fields(self._lpos, self._att_q, self._att, self.cfg.origin)
        return self.msg(UavState, model="mavlink", **f)

    def status(self):
        c = self.conn.counters if self.conn is not None else dict.fromkeys(COUNTERS, 0)
        out: dict[str, float | int | str | bool] = {
            "stage": self.stage,
            "link": self.link,
            "mode": md.mode_name(self.family, self.custom_mode) if self.custom_mode is not None else "",
            "armed": self.armed,
            "target_system": self.target_system,
            "component_id": self.component_id,
            "endpoint": self.cfg.endpoint,
            "command": self.cfg.command,
            "signing": bool(self.cfg.signing_key_file),
            "last_text": self.last_text,
            "last_ack": self.last_ack,
            "retries": self.retries,
        }
        if self.heli:
            out["interlock_method"] = self.interlock_method
        if self._hb_t is not None:
            out["heartbeat_age"] = self._t - self._hb_t
        if self._tel_t is not None:
            out["telemetry_age"] = self._t - self._tel_t
        out.update(c)
        out["rejected"] = sum(c[k] for k in COUNTERS if k not in ("rx", "tx"))
        out.update(self.counts)
        if self.last_error:
            out["last_error"] = self.last_error
        return out
