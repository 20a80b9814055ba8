"""MAVLink plumbing shared by the vehicle endpoint and the flight-controller link (issue 8).

Contents:

- **Dialect.** Both bridge directions use pymavlink's MAVLink 2 ``ardupilotmega`` dialect, for
  both autopilot families. It is a strict superset of ``common`` (it includes common.xml), so every
  common message has the same definition and therefore the same CRC_EXTRA: a PX4 autopilot or a
  MAVSDK client speaking ``common`` interoperates byte for byte (the tests decode the wire with
  ``common``), and ArduPilot's own messages and enums (``COPTER_MODE_GUIDED`` = 4) are there too;
  one dialect also means one set of constants for both families. PX4's custom-mode numbers are in
  no pymavlink dialect; they are defined below (``PX4_*``). The bridge imports the MAVLink 2
  dialect module directly and uses its own transports, not ``mavutil`` (whose dialect is a
  process-global that ``mavlink_connection(dialect=...)`` switches); ``MAVLINK20=1`` is still set
  first, for any ``mavutil`` user in the same process.
- **Endpoints and transports** (:func:`parse_endpoint`, :class:`MavConnection`):
  ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcpin:HOST:PORT``, ``tcp:HOST:PORT`` and
  ``serial:DEVICE[:BAUD]``. Every socket is non-blocking and explicitly bound: listeners to the
  configured host, outgoing UDP/TCP sockets to 127.0.0.1 whenever the peer is a loopback address
  (pymavlink's own ``udpout`` leaves the socket unbound, so the kernel binds it to 0.0.0.0 on the
  first send). Frames are parsed by pymavlink's protocol class, one parser per peer; bad frames
  (garbage, CRC errors, bad or missing signatures) are counted in :attr:`MavConnection.counters`
  and never returned.
- **Type masks and modes** of SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET / HEARTBEAT.
- **Frame conversion of MAVLink messages** (ENU/FLU on the bus <-> NED/FRD on the wire): the one
  place in the bridges where it happens; every function calls :mod:`barlift.sims.frames`
  (``world_vec``, ``body_vec``, ``attitude``, ``yaw``).
- **Signing keys** (:func:`load_signing_key`): 32 raw bytes or 64 hex digits in a file.
"""

from __future__ import annotations

import errno
import hashlib
import ipaddress
import math
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path

# before pymavlink is imported: MAVLink 2 framing for any mavutil user in this process too
os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from barlift.sims.frames import (  # noqa: E402
    attitude,
    body_vec,
    euler_to_quat,
    quat_to_euler,
    quat_to_matrix,
    world_vec,
    yaw,
    yaw_of_quaternion,
)

DIALECT = "ardupilotmega"

__all__ = [
    "DIALECT",
    "mavlink",
    "Endpoint",
    "parse_endpoint",
    "MavConnection",
    "load_signing_key",
]

# ---------------------------------------------------------------------------------------------
# constants
# ---------------------------------------------------------------------------------------------
M = mavlink

#: SET_POSITION_TARGET_LOCAL_NED type masks accepted by the vehicle endpoint and sent by the link.
_TM = (
    M.POSITION_TARGET_TYPEMASK_X_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)
#: velocity + yaw rate (0x05C7 = 1479): what MAVSDK's offboard velocity sends
MASK_VELOCITY_YAW_RATE = _TM
#: velocity only, yaw rate ignored too (0x0DC7 = 3527)
MASK_VELOCITY = _TM | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
VELOCITY_MASKS = (MASK_VELOCITY_YAW_RATE, MASK_VELOCITY)
#: frames accepted for velocity setpoints
VELOCITY_FRAMES = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED)

#: SET_ATTITUDE_TARGET: use the quaternion, body yaw rate and thrust; ignore roll/pitch rates (3)
ATT_MASK_Q_YAW_RATE_THRUST = (
    M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
)

# PX4 custom mode: custom_mode = main << 16 | sub << 24 (px4_custom_mode.h); not in any dialect
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7
PX4_AUTO_READY = 1
PX4_AUTO_TAKEOFF = 2
PX4_AUTO_LOITER = 3
PX4_AUTO_MISSION = 4
PX4_AUTO_RTL = 5
PX4_AUTO_LAND = 6

_PX4_NAMES = {
    (PX4_MAIN_MANUAL, 0): "MANUAL",
    (PX4_MAIN_ALTCTL, 0): "ALTCTL",
    (PX4_MAIN_POSCTL, 0): "POSCTL",
    (PX4_MAIN_ACRO, 0): "ACRO",
    (PX4_MAIN_OFFBOARD, 0): "OFFBOARD",
    (PX4_MAIN_STABILIZED, 0): "STABILIZED",
    (PX4_MAIN_AUTO, PX4_AUTO_READY): "AUTO.READY",
    (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF): "AUTO.TAKEOFF",
    (PX4_MAIN_AUTO, PX4_AUTO_LOITER): "AUTO.LOITER",
    (PX4_MAIN_AUTO, PX4_AUTO_MISSION): "AUTO.MISSION",
    (PX4_MAIN_AUTO, PX4_AUTO_RTL): "AUTO.RTL",
    (PX4_MAIN_AUTO, PX4_AUTO_LAND): "AUTO.LAND",
}

_COPTER_NAMES = {
    v: k[len("COPTER_MODE_"):]
    for k, v in vars(M).items()
    if k.startswith("COPTER_MODE_") and isinstance(v, int) and not k.endswith("ENUM_END")
}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT/SET_MODE custom_mode of a PX4 main/sub mode."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    return (int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF


def mode_name(family: str, custom_mode: int) -> str:
    """Human name of a HEARTBEAT custom_mode for an autopilot family."""
    if family == "px4":
        main, sub = px4_main_sub(custom_mode)
        return _PX4_NAMES.get((main, sub if main == PX4_MAIN_AUTO else 0), f"PX4({main},{sub})")
    return _COPTER_NAMES.get(int(custom_mode), f"MODE({int(custom_mode)})")


def is_external_mode(family: str, custom_mode: int) -> bool:
    """Whether a custom_mode is the family's external-control mode (GUIDED / OFFBOARD)."""
    if family == "px4":
        return px4_main_sub(custom_mode)[0] == PX4_MAIN_OFFBOARD
    return int(custom_mode) == M.COPTER_MODE_GUIDED


# ---------------------------------------------------------------------------------------------
# frame conversion of MAVLink messages: the one place (every map goes through barlift.sims.frames)
# ---------------------------------------------------------------------------------------------
def ned_from_enu(v) -> list[float]:
    """World vector ENU (bus) -> NED (wire)."""
    return world_vec(v).tolist()


def enu_from_ned(v) -> list[float]:
    """World vector NED (wire) -> ENU (bus)."""
    return world_vec(v).tolist()


def frd_from_flu(v) -> list[float]:
    """Body vector FLU (bus) -> FRD (wire), e.g. angular velocity."""
    return body_vec(v).tolist()


def flu_from_frd(v) -> list[float]:
    """Body vector FRD (wire) -> FLU (bus)."""
    return body_vec(v).tolist()


def world_yaw_rate(r: float) -> float:
    """Yaw rate ENU (about up, counter-clockwise) <-> NED (about down, clockwise), rad/s: the
    vertical component of the world angular velocity, i.e. the derivative of ``frames.yaw``."""
    return float(world_vec([0.0, 0.0, r])[2])


def body_yaw_rate(r: float) -> float:
    """Body z rate FLU (about body up) <-> FRD (about body down), rad/s."""
    return float(body_vec([0.0, 0.0, r])[2])


def heading_ned(yaw_enu: float) -> float:
    """Heading NED (from north, clockwise) of an ENU yaw (from east, counter-clockwise), rad."""
    return yaw(yaw_enu)


def heading_enu(yaw_ned: float) -> float:
    """ENU yaw of a NED heading, rad."""
    return yaw(yaw_ned)


def attitude_ned(q_enu) -> list[float]:
    """Quaternion FLU->ENU (bus) -> FRD->NED (wire), [w, x, y, z]."""
    return attitude(q_enu).tolist()


def attitude_enu(q_ned) -> list[float]:
    """Quaternion FRD->NED (wire) -> FLU->ENU (bus), [w, x, y, z]."""
    return attitude(q_ned).tolist()


@dataclass
class WireState:
    """A UAV state as MAVLink telemetry carries it (NED/FRD, SI units)."""

    position: list[float]  # LOCAL_POSITION_NED x, y, z (m)
    velocity: list[float]  # vx, vy, vz (m/s)
    quaternion: list[float]  # ATTITUDE_QUATERNION q1..q4 (FRD->NED)
    euler: tuple[float, float, float]  # ATTITUDE roll, pitch, yaw (rad)
    rates: list[float]  # body rates FRD (rad/s)


def wire_state(position, velocity, quaternion, angular_velocity, origin=(0.0, 0.0, 0.0)) -> WireState:
    """Bus state (ENU position/velocity, FLU->ENU quaternion, FLU body rates) -> wire state.

    ``origin``: world ENU position of the local NED origin (m)."""
    p = [a - b for a, b in zip(position, origin)]
    q = attitude(quaternion)
    return WireState(
        position=ned_from_enu(p),
        velocity=ned_from_enu(velocity),
        quaternion=q.tolist(),
        euler=quat_to_euler(q),
        rates=frd_from_flu(angular_velocity),
    )


def bus_state_fields(lpos, att_q=None, att=None, origin=(0.0, 0.0, 0.0)) -> dict:
    """UavState fields (ENU/FLU) from LOCAL_POSITION_NED and ATTITUDE_QUATERNION (or ATTITUDE).

    ``lpos``: LOCAL_POSITION_NED message (x, y, z, vx, vy, vz; NED, m and m/s);
    ``att_q``: ATTITUDE_QUATERNION (q1..q4 FRD->NED, rollspeed/pitchspeed/yawspeed FRD rad/s);
    ``att``: ATTITUDE (roll, pitch, yaw NED rad, rates FRD) used when ``att_q`` is None;
    ``origin``: world ENU position of the autopilot's local NED origin (m).
    Returns ``position``, ``velocity`` (ENU), ``quaternion`` (FLU->ENU), ``angular_velocity``
    (FLU), ``yaw`` (ENU, rad)."""
    p = enu_from_ned([lpos.x, lpos.y, lpos.z])
    v = enu_from_ned([lpos.vx, lpos.vy, lpos.vz])
    if att_q is not None:
        q_ned = [att_q.q1, att_q.q2, att_q.q3, att_q.q4]
        rates = [att_q.rollspeed, att_q.pitchspeed, att_q.yawspeed]
    elif att is not None:
        q_ned = euler_to_quat(att.roll, att.pitch, att.yaw)
        rates = [att.rollspeed, att.pitchspeed, att.yawspeed]
    else:
        q_ned = [1.0, 0.0, 0.0, 0.0]
        rates = [0.0, 0.0, 0.0]
    n = math.sqrt(sum(c * c for c in q_ned)) or 1.0
    q = attitude_enu([c / n for c in q_ned])
    return {
        "position": [a + b for a, b in zip(p, origin)],
        "velocity": v,
        "quaternion": q,
        "angular_velocity": flu_from_frd(rates),
        "yaw": yaw_of_quaternion(q),
    }


def velocity_setpoint_enu(frame: int, vx: float, vy: float, vz: float, yaw_enu: float) -> list[float]:
    """World ENU velocity of a SET_POSITION_TARGET_LOCAL_NED velocity.

    ``frame``: MAV_FRAME_LOCAL_NED (vx north, vy east, vz down) or MAV_FRAME_BODY_NED (vx forward,
    vy right, vz down in the vehicle's heading frame: rotated by the heading only, not by roll
    and pitch, as ArduPilot and PX4 interpret it); ``yaw_enu``: the vehicle's ENU yaw (rad).
    """
    if frame == M.MAV_FRAME_LOCAL_NED:
        return enu_from_ned([vx, vy, vz])
    if frame == M.MAV_FRAME_BODY_NED:
        v_flu = body_vec([vx, vy, vz])  # heading-frame FRD -> FLU
        r = quat_to_matrix(euler_to_quat(0.0, 0.0, yaw_enu))  # heading frame -> ENU
        return (r @ v_flu).tolist()
    raise ValueError(f"unsupported MAV_FRAME {frame}: expected LOCAL_NED (1) or BODY_NED (8)")


def velocity_setpoint_ned(v_enu, yaw_rate_enu: float) -> tuple[list[float], float]:
    """(vx, vy, vz) NED (m/s) and yaw rate NED (rad/s) of a bus velocity command."""
    return ned_from_enu(v_enu), world_yaw_rate(yaw_rate_enu)


def attitude_target_ned(q_enu, yaw_rate_flu: float) -> tuple[list[float], float]:
    """SET_ATTITUDE_TARGET q (FRD->NED) and body_yaw_rate (FRD) of a bus attitude target."""
    return attitude_ned(q_enu), body_yaw_rate(yaw_rate_flu)


def attitude_target_enu(q_ned, body_yaw_rate_frd: float) -> tuple[list[float], float]:
    """Bus quaternion (FLU->ENU) and body yaw rate (FLU) of a SET_ATTITUDE_TARGET."""
    n = math.sqrt(sum(c * c for c in q_ned)) or 1.0
    return attitude_enu([c / n for c in q_ned]), body_yaw_rate(body_yaw_rate_frd)


def thrust_normalized(thrust_n: float, weight_n: float, hover_thrust: float) -> float:
    """SET_ATTITUDE_TARGET thrust (0..1) of a thrust in N: hover (= weight) maps to ``hover_thrust``."""
    return min(1.0, max(0.0, thrust_n / weight_n * hover_thrust))


def thrust_newton(thrust: float, weight_n: float, hover_thrust: float) -> float:
    """Thrust in N of a normalized SET_ATTITUDE_TARGET thrust (inverse of :func:`thrust_normalized`)."""
    return float(thrust) / hover_thrust * weight_n


#: Earth radius for the flat-earth map between local NED metres and lat/lon (WGS-84 a), m
EARTH_RADIUS = 6378137.0


def global_position(home, position_enu) -> tuple[int, int, int, int]:
    """GLOBAL_POSITION_INT (lat 1e7 deg, lon 1e7 deg, alt mm AMSL, relative_alt mm) of a world
    ENU position, by the flat-earth approximation around ``home`` = [lat deg, lon deg, alt m AMSL]
    (the world origin)."""
    n, e, d = ned_from_enu(position_enu)
    lat0 = math.radians(home[0])
    lat = home[0] + math.degrees(n / EARTH_RADIUS)
    lon = home[1] + math.degrees(e / (EARTH_RADIUS * math.cos(lat0)))
    return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((home[2] - d) * 1000)), int(round(-d * 1000))


def local_from_global(home, lat_e7: int, lon_e7: int, alt_mm: int) -> list[float]:
    """World ENU position of a GLOBAL_POSITION_INT (inverse of :func:`global_position`)."""
    lat0 = math.radians(home[0])
    n = math.radians(lat_e7 * 1e-7 - home[0]) * EARTH_RADIUS
    e = math.radians(lon_e7 * 1e-7 - home[1]) * EARTH_RADIUS * math.cos(lat0)
    d = home[2] - alt_mm * 1e-3
    return enu_from_ned([n, e, d])


# ---------------------------------------------------------------------------------------------
# signing
# ---------------------------------------------------------------------------------------------
def load_signing_key(path: str | os.PathLike, field: str = "signing_key_file") -> bytes:
    """Read a MAVLink 2 signing key: a file of exactly 32 raw bytes, or of 64 hex digits
    (surrounding whitespace allowed). Raises ValueError naming ``field`` otherwise."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise ValueError(f"{field}: cannot read signing key file {str(p)!r}: {e.strerror or e}") from None
    if len(data) == 32:
        return data
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise ValueError(
        f"{field}: signing key file {str(p)!r} holds {len(data)} bytes: expected 32 raw bytes or 64 hex digits"
    )


def _signing_timestamp() -> int:
    """MAVLink signing timestamp now: 10 µs units since 2015-01-01 (as pymavlink's setup_signing)."""
    return int(max(time.time() - 1420070400, 0) * 100_000)


class _Parser(mavlink.MAVLink):
    """pymavlink's protocol class with the signature checked before the stream timestamp is
    recorded: pymavlink records it first, so one forged frame with a future timestamp would lock
    the genuine sender of that (link, system, component) stream out."""

    def check_signature(self, msgbuf, srcSystem, srcComponent):  # noqa: N803 (pymavlink's names)
        h = hashlib.sha256()
        h.update(self.signing.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != msgbuf[-6:]:
            return False
        return super().check_signature(msgbuf, srcSystem, srcComponent)


def _reset_parser(p: mavlink.MAVLink) -> int:
    """Drop a parser's pending bytes (end of a UDP datagram); returns how many were dropped."""
    left = len(p.buf) - p.buf_index
    p.buf = bytearray()
    p.buf_index = 0
    p.expected_length = mavlink.HEADER_LEN_V1 + 2
    return left


# ---------------------------------------------------------------------------------------------
# endpoints and transports
# ---------------------------------------------------------------------------------------------
_SCHEMES = ("udpin", "udpout", "tcpin", "tcp", "serial")
_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, tcp:HOST:PORT or serial:DEVICE[:BAUD]"


@dataclass(frozen=True)
class Endpoint:
    """A parsed endpoint. ``host``/``port`` for sockets, ``device``/``baud`` for serial."""

    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 115200

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.scheme}:{self.host}:{self.port}"


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def parse_endpoint(text: str, field: str = "endpoint") -> Endpoint:
    """Parse an endpoint string; ValueError naming ``field`` and the accepted forms otherwise.

    ``localhost`` is read as 127.0.0.1. A bare device path (``/dev/ttyACM0[,BAUD]``) is a serial
    endpoint."""
    s = str(text).strip()
    if s.startswith("/dev/") or s.startswith("COM"):
        dev, _, baud = s.partition(",")
        s = f"serial:{dev}" + (f":{baud}" if baud else "")
    scheme, _, rest = s.partition(":")
    if scheme not in _SCHEMES or not rest:
        raise ValueError(f"{field}: invalid MAVLink endpoint {text!r}: expected {_FORMS}")
    if scheme == "serial":
        dev, baud = rest, 115200
        head, _, tail = rest.rpartition(":")
        if head and tail.isdigit():
            dev, baud = head, int(tail)
        if not dev or baud <= 0:
            raise ValueError(f"{field}: invalid serial endpoint {text!r}: expected serial:DEVICE[:BAUD]")
        return Endpoint("serial", device=dev, baud=baud)
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{field}: invalid MAVLink endpoint {text!r}: expected {scheme}:HOST:PORT with PORT in 1..65535")
    if host == "localhost":
        host = "127.0.0.1"
    return Endpoint(scheme, host=host, port=int(port))


_WOULD_BLOCK = (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINPROGRESS)
_MAX_PEERS = 16


class _UdpIn:
    """UDP server: bound to HOST:PORT; sends to every peer that sent a valid frame recently."""

    datagram = True

    def __init__(self, ep: Endpoint, peer_timeout: float):
        self.ep = ep
        self.peer_timeout = peer_timeout
        self.sock: socket.socket | None = None
        self.peers: dict[tuple, float] = {}

    def open(self):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setblocking(False)
        try:
            s.bind((self.ep.host, self.ep.port))
        except OSError:
            s.close()
            raise
        self.sock = s

    def recv(self):
        out = []
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # ICMP port unreachable from an earlier send, etc.
                if e.errno == errno.ECONNREFUSED:
                    continue
                break
            out.append((addr, data))
        return out

    def promote(self, key, now: float):
        self.peers[key] = now
        if len(self.peers) > _MAX_PEERS:
            del self.peers[min(self.peers, key=self.peers.get)]

    def send(self, buf: bytes, now: float):
        for addr, seen in list(self.peers.items()):
            if now - seen > self.peer_timeout and len(self.peers) > 1:
                del self.peers[addr]
                continue
            try:
                self.sock.sendto(buf, addr)
            except OSError:
                pass

    def connected(self) -> bool:
        return bool(self.peers)

    def peer_count(self) -> int:
        return len(self.peers)

    def sockets(self):
        return [self.sock] if self.sock else []

    def close(self):
        if self.sock:
            self.sock.close()
            self.sock = None


class _UdpOut(_UdpIn):
    """UDP client: sends to HOST:PORT from a socket bound to 127.0.0.1 (loopback peers) or to an
    ephemeral port; receives from whoever answers."""

    def open(self):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setblocking(False)
        host = socket.gethostbyname(self.ep.host)
        s.bind(("127.0.0.1", 0) if is_loopback(host) else ("", 0))
        self.dest = (host, self.ep.port)
        self.sock = s

    def promote(self, key, now: float):
        self.peers[key] = now

    def send(self, buf: bytes, now: float):
        try:
            self.sock.sendto(buf, self.dest)
        except OSError:
            pass

    def connected(self) -> bool:
        return True

    def peer_count(self) -> int:
        return 1


class _Stream:
    """A connected TCP socket with an outgoing buffer: a frame is queued whole or dropped whole
    (a full buffer), so a partial non-blocking send never cuts a frame."""

    LIMIT = 256 * 1024

    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.out = bytearray()
        self.dropped = 0

    def queue(self, buf: bytes) -> bool:
        if len(self.out) + len(buf) > self.LIMIT:
            self.dropped += 1
        else:
            self.out += buf
        return self.flush()

    def flush(self) -> bool:
        """Send what the kernel takes; False if the connection failed."""
        while self.out:
            try:
                n = self.sock.send(self.out)
            except (BlockingIOError, InterruptedError):
                return True
            except OSError:
                return False
            del self.out[:n]
        return True

    def read(self, out: list, key) -> bool:
        """Append received chunks to ``out``; False on EOF or error."""
        for _ in range(64):
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return True
            except OSError:
                return False
            if not data:
                return False
            out.append((key, data))
        return True


class _TcpIn:
    """TCP server on HOST:PORT; accepts any number of clients (up to 16), sends to all of them."""

    datagram = False

    def __init__(self, ep: Endpoint, peer_timeout: float):
        self.ep = ep
        self.listen: socket.socket | None = None
        self.clients: dict[tuple, _Stream] = {}

    def open(self):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.setblocking(False)
        try:
            s.bind((self.ep.host, self.ep.port))
            s.listen(8)
        except OSError:
            s.close()
            raise
        self.listen = s

    def _accept(self):
        while len(self.clients) < _MAX_PEERS:
            try:
                c, addr = self.listen.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            c.setblocking(False)
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.clients[addr] = _Stream(c)

    def _drop(self, addr):
        c = self.clients.pop(addr, None)
        if c:
            c.sock.close()

    def recv(self):
        self._accept()
        out = []
        for addr, c in list(self.clients.items()):
            if not (c.flush() and c.read(out, addr)):
                self._drop(addr)
        return out

    def promote(self, key, now: float):
        pass

    def send(self, buf: bytes, now: float):
        for addr, c in list(self.clients.items()):
            if not c.queue(buf):
                self._drop(addr)

    def connected(self) -> bool:
        return bool(self.clients)

    def peer_count(self) -> int:
        return len(self.clients)

    def sockets(self):
        return ([self.listen] if self.listen else []) + [c.sock for c in self.clients.values()]

    def close(self):
        for addr in list(self.clients):
            self._drop(addr)
        if self.listen:
            self.listen.close()
            self.listen = None


class _TcpClient:
    """TCP client to HOST:PORT; non-blocking connect, reconnects every ``retry`` s when down."""

    datagram = False

    def __init__(self, ep: Endpoint, peer_timeout: float, retry: float = 1.0):
        self.ep = ep
        self.retry = retry
        self.stream: _Stream | None = None
        self.state = "down"  # down | connecting | up
        self.next_try = 0.0
        self.key = (ep.host, ep.port)

    def open(self):
        self._connect(time.monotonic())

    def _connect(self, now: float):
        self.next_try = now + self.retry
        host = socket.gethostbyname(self.ep.host)
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setblocking(False)
        if is_loopback(host):
            s.bind(("127.0.0.1", 0))
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        err = s.connect_ex((host, self.ep.port))
        if err in (0, *_WOULD_BLOCK):
            self.stream, self.state = _Stream(s), ("up" if err == 0 else "connecting")
        else:
            s.close()
            self.stream, self.state = None, "down"

    def _drop(self):
        if self.stream:
            self.stream.sock.close()
        self.stream, self.state = None, "down"

    def _progress(self):
        if self.state == "down":
            now = time.monotonic()
            if now >= self.next_try:
                self._connect(now)
        if self.state == "connecting":
            err = self.stream.sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err:
                if err not in (*_WOULD_BLOCK, errno.EALREADY):
                    self._drop()
                return
            try:
                self.stream.sock.getpeername()
            except OSError:
                return  # still connecting
            self.state = "up"

    def recv(self):
        self._progress()
        out = []
        if self.state == "up" and not (self.stream.flush() and self.stream.read(out, self.key)):
            self._drop()
        return out

    def promote(self, key, now: float):
        pass

    def send(self, buf: bytes, now: float):
        if self.state == "up" and not self.stream.queue(buf):
            self._drop()

    def connected(self) -> bool:
        return self.state == "up"

    def peer_count(self) -> int:
        return int(self.state == "up")

    def sockets(self):
        return [self.stream.sock] if self.stream else []

    def close(self):
        self._drop()


class _Serial:
    """Serial device (pyserial, non-blocking); reopened every ``retry`` s after an error."""

    datagram = False

    def __init__(self, ep: Endpoint, peer_timeout: float, retry: float = 1.0):
        self.ep = ep
        self.retry = retry
        self.port = None
        self.next_try = 0.0
        self.key = ep.device

    def open(self):
        try:
            import serial  # pyserial
        except ImportError:
            raise ValueError(f"serial endpoint {self.ep}: the pyserial package is not installed") from None
        self._serial = serial
        self._reopen()

    def _reopen(self):
        self.next_try = time.monotonic() + self.retry
        try:
            self.port = self._serial.Serial(self.ep.device, self.ep.baud, timeout=0, write_timeout=0)
        except (OSError, self._serial.SerialException):
            self.port = None

    def recv(self):
        if self.port is None:
            if time.monotonic() >= self.next_try:
                self._reopen()
            return []
        try:
            n = self.port.in_waiting
            data = self.port.read(n or 1)
        except (OSError, self._serial.SerialException):
            self.port = None
            return []
        return [(self.key, data)] if data else []

    def promote(self, key, now: float):
        pass

    def send(self, buf: bytes, now: float):
        if self.port is None:
            return
        try:
            self.port.write(buf)
        except (OSError, self._serial.SerialException):
            pass

    def connected(self) -> bool:
        return self.port is not None

    def peer_count(self) -> int:
        return int(self.port is not None)

    def sockets(self):
        return []

    def close(self):
        if self.port is not None:
            self.port.close()
            self.port = None


_TRANSPORTS = {"udpin": _UdpIn, "udpout": _UdpOut, "tcpin": _TcpIn, "tcp": _TcpClient, "serial": _Serial}

#: counters of :class:`MavConnection` (all start at 0)
COUNTERS = (
    "rx",  # valid frames received
    "tx",  # frames sent
    "bad_prefix",  # runs of bytes that are not a frame (random bytes)
    "bad_crc",  # frames whose CRC did not match
    "bad_frame",  # malformed frames (length, flags, truncated at the end of a datagram)
    "bad_signature",  # signed frames whose signature or timestamp was refused
    "unsigned_rejected",  # unsigned frames refused while signing is on
    "unknown",  # valid frames of message ids the dialect does not know
)


class MavConnection:
    """One MAVLink 2 endpoint: transport, a parser per peer, a sender, counters, signing.

    ``endpoint``: string or :class:`Endpoint`; ``source_system``/``source_component``: ids of
    what we send; ``signing_key``: 32 bytes (None = no signing): outgoing frames are signed and
    incoming frames must carry a valid signature, except the message ids in ``allow_unsigned``
    (default RADIO_STATUS, as ArduPilot); ``peer_timeout`` (s): a UDP server stops sending to a
    peer silent for that long (it keeps the last one).

    :meth:`open` binds/connects (non-blocking), :meth:`poll` returns the valid messages received
    since the last call, ``mav`` is the pymavlink sender (``conn.mav.heartbeat_send(...)``).
    """

    def __init__(
        self,
        endpoint: str | Endpoint,
        *,
        source_system: int,
        source_component: int,
        signing_key: bytes | None = None,
        allow_unsigned: frozenset[int] = frozenset({M.MAVLINK_MSG_ID_RADIO_STATUS}),
        peer_timeout: float = 5.0,
        link_id: int = 0,
    ):
        self.endpoint = endpoint if isinstance(endpoint, Endpoint) else parse_endpoint(endpoint)
        self.transport = _TRANSPORTS[self.endpoint.scheme](self.endpoint, peer_timeout)
        self.source_system = source_system
        self.source_component = source_component
        self.signing_key = signing_key
        self.allow_unsigned = allow_unsigned
        self.link_id = link_id
        self.counters = dict.fromkeys(COUNTERS, 0)
        self._parsers: dict[object, mavlink.MAVLink] = {}
        self._now = time.monotonic()
        self.mav = mavlink.MAVLink(self, srcSystem=source_system, srcComponent=source_component)
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError(f"signing key must be 32 bytes, got {len(signing_key)}")
            s = self.mav.signing
            s.secret_key, s.sign_outgoing, s.link_id, s.timestamp = signing_key, True, link_id, _signing_timestamp()
        self.is_open = False
        #: peer key of the last valid message returned by :meth:`poll`
        self.last_peer = None

    # -- life cycle ---------------------------------------------------------------------------
    def open(self) -> None:
        """Bind / connect the transport (non-blocking). Raises OSError if a bind fails."""
        if not self.is_open:
            self.transport.open()
            self.is_open = True

    def close(self) -> None:
        if self.is_open:
            self.transport.close()
            self.is_open = False

    def sockets(self) -> list[socket.socket]:
        """The sockets this connection holds (for checks)."""
        return self.transport.sockets()

    def connected(self) -> bool:
        """Whether there is a peer to send to (TCP connected, UDP server has heard a peer)."""
        return self.is_open and self.transport.connected()

    def peer_count(self) -> int:
        """Peers currently sent to (UDP server: heard from recently; TCP server: clients)."""
        return self.transport.peer_count() if self.is_open else 0

    # -- pymavlink file interface -------------------------------------------------------------
    def write(self, buf: bytes) -> None:
        self.counters["tx"] += 1
        if self.is_open:
            self.transport.send(bytes(buf), self._now)

    # -- receiving ----------------------------------------------------------------------------
    def _allow_unsigned(self, _mav, msg_id: int) -> bool:
        return msg_id in self.allow_unsigned

    def _parser(self, key) -> mavlink.MAVLink:
        p = self._parsers.get(key)
        if p is None:
            if len(self._parsers) >= 4 * _MAX_PEERS:
                self._parsers.clear()
            p = _Parser(None, srcSystem=self.source_system, srcComponent=self.source_component)
            p.robust_parsing = True
            if self.signing_key is not None:
                p.signing.secret_key = self.signing_key
                p.signing.allow_unsigned_callback = self._allow_unsigned
                p.signing.timestamp = _signing_timestamp()
            self._parsers[key] = p
        return p

    def _classify(self, m) -> bool:
        """Count a parsed object; True if it is a valid, known message."""
        if isinstance(m, mavlink.MAVLink_bad_data):
            reason = str(m.reason)
            if reason.startswith("Bad prefix"):
                self.counters["bad_prefix"] += 1
            elif "CRC" in reason:
                self.counters["bad_crc"] += 1
            elif "signature" in reason:
                data = bytes(m.data)
                signed = len(data) > 2 and data[0] == mavlink.PROTOCOL_MARKER_V2 and data[2] & mavlink.MAVLINK_IFLAG_SIGNED
                self.counters["bad_signature" if signed else "unsigned_rejected"] += 1
            else:
                self.counters["bad_frame"] += 1
            return False
        if m.get_msgId() < 0 or isinstance(m, mavlink.MAVLink_unknown):
            self.counters["unknown"] += 1
            return False
        self.counters["rx"] += 1
        return True

    def poll(self, now: float | None = None) -> list:
        """Valid messages received since the last call (non-blocking). ``now`` (s, any clock)
        times UDP peers; each message gets ``_peer`` (the peer key it came from)."""
        self._now = time.monotonic() if now is None else now
        if not self.is_open:
            return []
        out = []
        for key, data in self.transport.recv():
            p = self._parser(key)
            try:
                msgs = p.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - wire input never raises through a node
                self.counters["bad_frame"] += 1
                _reset_parser(p)
                continue
            good = False
            for m in msgs:
                if self._classify(m):
                    m._peer = key
                    out.append(m)
                    good = True
            if self.transport.datagram and _reset_parser(p):
                self.counters["bad_frame"] += 1  # a frame cut at the end of the datagram
            if good:
                self.transport.promote(key, self._now)
                self.last_peer = key
        return out


# ---------------------------------------------------------------------------------------------
# node helpers
# ---------------------------------------------------------------------------------------------
def bridge_config(scenario, params: dict, role: str, kind: str):
    """(UAV index, ``[mavlink.N]`` section) of a bridge node; ValueError naming the key otherwise.

    ``params["index"]``: UAV index (1-based) with a ``[uav.N]`` section. A missing
    ``[mavlink.N]`` section means its defaults."""
    from barlift.deploy.scenario import MavlinkSection

    raw = params.get("index")
    if isinstance(raw, bool) or not isinstance(raw, int | str) or not str(raw).isdigit() or int(raw) < 1:
        raise ValueError(f"{kind} node: params.index must be a UAV index >= 1, got {raw!r}")
    i = int(raw)
    if str(i) not in scenario.uav:
        raise ValueError(f"{kind} node: params.index = {i} but the scenario has no [uav.{i}] section")
    cfg = scenario.mavlink.get(str(i)) or MavlinkSection(role=role)
    if cfg.role != role:
        raise ValueError(f"{kind} node for UAV {i}: mavlink.{i}.role is {cfg.role!r}, expected {role!r}")
    parse_endpoint(cfg.endpoint, f"mavlink.{i}.endpoint")
    return i, cfg


#: X-Cell .60 mass (models/xcell.md table, Gavrilets), kg: used when the model parameters carry none
XCELL_MASS = 8.2


def uav_weight(scenario, i: int) -> float:
    """Weight (N) of UAV i from its model parameters and ``env.gravity``."""
    uav = scenario.uav[str(i)]
    params = getattr(uav, "xcell" if uav.model == "xcell" else "quad", None)
    mass = getattr(params, "mass", None) or XCELL_MASS
    return float(mass) * scenario.env.gravity


def signing_key_of(cfg, i: int) -> bytes | None:
    """The signing key of a ``[mavlink.N]`` section (None if ``signing_key_file`` is empty)."""
    if not cfg.signing_key_file:
        return None
    return load_signing_key(cfg.signing_key_file, f"mavlink.{i}.signing_key_file")
