"""Test harness: ArduPilot SITL (``--model JSON``) flying barlift's vehicle (issue 19).

Used by ``tests/test_ardupilot_sitl.py`` (skipped without the SITL binaries) and to record the
replay fixtures of ``tests/test_ardupilot_json.py``. Not used by barlift itself.

:class:`SitlFlight` starts the physics endpoint (:class:`SitlVehicle` behind a
:class:`JsonEndpoint` on 127.0.0.1:9002 + 10·instance, answered by a thread), then SITL in a
scratch directory, connects with pymavlink on TCP 5760 + 10·instance (SITL waits for it before
it boots) and drives the GUIDED sequence of ``shared/notes/ardupilot.md``. Every physics frame
is logged (physics time, true ENU velocity and position) so step responses are measured on the
vehicle's true state in simulated time.

:class:`CarriedBar` hangs barlift's payload (two cables and the bar) from the SITL vehicle: cable 1
on its attachment point, cable 2 on a partner that moves rigidly with it (a perfect second
carrier), stepped every 5 ms of physics time in the same thread, its cable-1 force fed back as
the vehicle's external load.
"""

from __future__ import annotations

import os
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from barlift.bridges.ardupilot_json import JsonEndpoint, json_port, servo_packet
from barlift.bridges.ardupilot_mixer import read_parm
from barlift.bridges.ardupilot_physics import PARM_DIR, SitlVehicle
from barlift.sims.payload import Payload

M = mavutil.mavlink
HOME = "-35.363261,149.165230,584,0"  # ArduPilot's CMAC test site (lat, lon, alt m, heading)


class SitlFlight:
    """One SITL instance with barlift's physics. ``binary``: arducopter or arducopter-heli;
    ``uav``/``env``: scenario sections; ``instance``: SITL -I; ``workdir``: scratch directory;
    ``speedup``: SITL --speedup; ``record``: keep the raw servo datagrams."""

    def __init__(self, binary, uav, env, *, instance: int, workdir: Path, speedup: float = 10.0,
                 parm: Path | None = None, record: bool = False, bar: CarriedBar | None = None):
        self.model = uav.model
        self.parm = Path(parm or PARM_DIR / f"{self.model}.parm")
        self.bar = bar
        if bar is None:
            self.vehicle = SitlVehicle(uav, env, read_parm(self.parm))
        else:  # on a launch support at [uav] position with the bar hanging below, trimmed for it
            self.vehicle = SitlVehicle(uav, env, read_parm(self.parm), start="air", f_ext=bar.force.tolist())
            self.vehicle.f_ext = bar.force.tolist()
        self.instance = instance
        self.endpoint = JsonEndpoint(json_port(instance))
        self.log: list[tuple] = []  # (t, vE, vN, vU, x, y, z, yaw) per 12 frames
        self.packets: list[bytes] = []
        self.record = record
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()
        cmd = [str(binary), "--model", "JSON", "--speedup", str(speedup), "-I", str(instance), "-w",
               "--defaults", str(self.parm), "--home", HOME]
        self.stdout = open(Path(workdir) / "sitl.out", "wb")  # noqa: SIM115 - closed in close()
        self.proc = subprocess.Popen(cmd, cwd=workdir, stdout=self.stdout, stderr=subprocess.STDOUT)
        self.mav = None
        self.error = ""
        self.texts: list[tuple[float, str]] = []  # (simulated time, STATUSTEXT)

    def _serve(self):
        ep, v = self.endpoint, self.vehicle
        n = 0
        try:
            while not self._stop.is_set():
                got = ep.receive(0.2)
                if got is None:
                    continue
                fr, addr = got
                if self.record:
                    self.packets.append(servo_packet(fr.frame_rate, fr.frame_count, fr.pwm))
                ep.reply(addr, v.frame(fr))
                n += 1
                if self.bar is not None and v.frame_rate and n % self.bar.frames(v.frame_rate) == 0:
                    self.bar.step(v)
                if n % 12 == 0:
                    s = v.state
                    with self._lock:
                        self.log.append((v.t, *s["velocity"], *s["position"], s["yaw"]))
        except Exception as e:  # noqa: BLE001 - reported by the test
            self.error = f"{type(e).__name__}: {e}"

    # -- MAVLink ---------------------------------------------------------------------------
    def connect(self, timeout=60.0):
        port = 5760 + 10 * self.instance
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.mav = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, autoreconnect=False)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        hb = self.mav.wait_heartbeat(timeout=timeout)
        if hb is None:
            raise TimeoutError(f"no HEARTBEAT from SITL on tcp 127.0.0.1:{port}")
        for msg_id in (32, 33):
            self.command(511, msg_id, 100000)
        return hb

    def command(self, cmd, *p):
        p = list(p) + [0.0] * (7 - len(p))
        self.mav.mav.command_long_send(1, 0, cmd, 0, *p)

    def ack(self, cmd, timeout=3.0):
        m = self.mav.recv_match(type="COMMAND_ACK", blocking=True, timeout=timeout,
                                condition=f"COMMAND_ACK.command=={cmd}")
        return None if m is None else m.result

    def pump(self, seconds, every=None):
        """Read MAVLink for ``seconds`` of wall time (calling ``every`` at 10 Hz)."""
        end = time.monotonic() + seconds
        nxt = 0.0
        while time.monotonic() < end:
            if every is not None and time.monotonic() >= nxt:
                every()
                nxt = time.monotonic() + 0.1
            self.mav.recv_match(blocking=True, timeout=0.05)
            if self.error:
                raise RuntimeError(self.error)

    def sim_time(self) -> float:
        return self.vehicle.t

    def wait_sim(self, seconds, every=None):
        """Advance ``seconds`` of simulated time, reading MAVLink (``every`` at ~10 Hz of sim time)."""
        t_end = self.vehicle.t + seconds
        nxt = 0.0
        t_seen, wall = self.vehicle.t, time.monotonic()
        while self.vehicle.t < t_end:
            if self.vehicle.t != t_seen:
                t_seen, wall = self.vehicle.t, time.monotonic()
            elif time.monotonic() - wall > 30.0:
                raise TimeoutError(f"no SITL physics frame for 30 s (simulated time {t_seen:.2f} s)")
            if every is not None and self.vehicle.t >= nxt:
                every()
                nxt = self.vehicle.t + 0.1
            m = self.mav.recv_match(blocking=True, timeout=0.02)
            if m is not None and m.get_type() == "STATUSTEXT":
                self.texts.append((round(self.vehicle.t, 2), m.text))
            if self.error:
                raise RuntimeError(self.error)
            if self.proc.poll() is not None:
                raise RuntimeError(f"SITL exited with {self.proc.returncode}")

    def heli_interlock(self, high: bool):
        ch = [65535] * 8
        ch[7] = 2000 if high else 1000
        ch[2] = 1500
        self.mav.mav.rc_channels_override_send(1, 0, *ch)

    def arm_guided(self, timeout_sim=120.0):
        """GUIDED, then arm (retried every 2 s of simulated time until accepted)."""
        self.command(176, 1, 4)  # DO_SET_MODE custom GUIDED
        t0 = self.vehicle.t
        while self.vehicle.t - t0 < timeout_sim:
            if self.model == "xcell":
                self.heli_interlock(False)
            self.command(176, 1, 4)
            self.command(400, 1)
            r = self.ack(400, timeout=2.0)
            if r == 0:
                return self.vehicle.t
            self.wait_sim(2.0)
        raise TimeoutError("arming not accepted")

    def takeoff(self, alt=10.0, timeout_sim=60.0):
        if self.model == "xcell":
            self.wait_sim(15.0, every=lambda: self.heli_interlock(True))  # rotor run-up (H_RSC_RUNUP_TIME 10 s)
        t0 = self.vehicle.t
        keep = (lambda: self.heli_interlock(True)) if self.model == "xcell" else None
        while self.vehicle.t - t0 < timeout_sim:
            self.command(22, 0, 0, 0, 0, 0, 0, alt)
            if self.ack(22, timeout=1.0) == 0:
                break
            self.wait_sim(1.0, every=keep)
        while self.vehicle.t - t0 < timeout_sim:
            self.wait_sim(0.5, every=keep)
            if self.vehicle.state["position"][2] - self.vehicle.home[2] > 0.95 * alt:
                return self.vehicle.t
        raise TimeoutError(f"takeoff to {alt} m not reached (z = {self.vehicle.state['position'][2]:.2f})")

    def velocity(self, vn, ve, vd):
        self.mav.mav.set_position_target_local_ned_send(0, 1, 0, M.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0,
                                                        vn, ve, vd, 0, 0, 0, 0, 0)

    def fly_velocity(self, vn, ve, vd, seconds):
        """Stream a NED velocity set-point at 10 Hz for ``seconds`` of simulated time; returns
        the simulated time of the first set-point."""
        heli = self.model == "xcell"

        def send():
            self.velocity(vn, ve, vd)
            if heli:
                self.heli_interlock(True)

        t0 = self.vehicle.t
        self.wait_sim(seconds, every=send)
        return t0

    def log_array(self) -> np.ndarray:
        with self._lock:
            return np.array(self.log)

    def close(self):
        stop_process(self.proc)  # SITL before its physics (ardupilot.md)
        self._stop.set()
        self.thread.join(2)
        self.endpoint.close()
        if self.mav is not None:
            self.mav.close()
        self.stdout.close()


class CarriedBar:
    """The bar on the SITL vehicle's cable (module docstring). ``scenario``: its ``[payload]`` and
    ``[env]``, its ``[uav.1]`` the vehicle (attachment point ``attach_offset`` below the g.c.);
    ``offset`` (3, world ENU m): the partner's attachment point from the vehicle's; ``period``:
    the exchange period (s). ``force`` (3, world ENU N): cable 1's force on the vehicle;
    ``log``: (t, ‖F‖, F_E, F_N, F_U, bar centre E, N, U) per step."""

    def __init__(self, scenario, offset, period: float = 0.005):
        env = scenario.env
        self.payload = Payload(scenario.payload, rho=env.air_density, g=env.gravity)
        self.offset = np.asarray(offset, float)
        self.period = period
        u = scenario.uav["1"]
        a1 = np.asarray(u.position, float) - [0.0, 0.0, u.attach_offset]
        self.payload.reset(np.array([a1, a1 + self.offset]), shape="static")
        out = self.payload.outputs()
        self.force = np.array(out.attach_force[0])
        self.static_force = float(np.linalg.norm(self.force))
        self.t = 0.0
        self.log: list[tuple] = []

    def frames(self, frame_rate: int) -> int:
        return max(1, round(self.period * frame_rate))

    def step(self, vehicle: SitlVehicle) -> None:
        st = vehicle.state
        a1, v1 = np.asarray(st["attach_point"], float), np.asarray(st["attach_velocity"], float)
        out = self.payload.step(self.period, np.array([a1, a1 + self.offset]), np.array([v1, v1]))
        self.force = np.array(out.attach_force[0])
        vehicle.f_ext = self.force.tolist()
        self.t = vehicle.t
        self.log.append((vehicle.t, float(np.linalg.norm(self.force)), *self.force.tolist(), *out.bar_center.tolist()))


def start_json_sitl(binary, model: str, instance: int, workdir: Path, speedup: float = 1.0) -> subprocess.Popen:
    """ArduPilot SITL with ``--model JSON`` for a barlift run's ``ardupilot-physics`` node (the
    README's command line) in its own scratch directory ``workdir`` (output in ``sitl.out``)."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    out = open(workdir / "sitl.out", "wb")  # noqa: SIM115 - the child holds it
    cmd = [str(binary), "--model", "JSON", "--speedup", str(speedup), "-I", str(instance), "-w",
           "--defaults", str(PARM_DIR / f"{model}.parm"), "--home", HOME]
    try:
        return subprocess.Popen(cmd, cwd=workdir, stdout=out, stderr=subprocess.STDOUT)
    finally:
        out.close()


def mission_overrides(instances: tuple[int, int]) -> list[str]:
    """``--set`` overrides moving ``paper-ardupilot``'s two SITL instances to ``instances``."""
    out = []
    for n, i in zip((1, 2), instances, strict=True):
        out += [f"nodes.phys{n}.params.instance={i}", f'mavlink.{n}.endpoint="tcp:127.0.0.1:{5760 + 10 * i}"']
    return out


def stop_process(proc: subprocess.Popen) -> None:
    """SIGTERM, then SIGKILL after 5 s (SITL ignores SIGTERM while it waits for its physics)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def step_metrics(log: np.ndarray, t0: float, axis: int, target: float) -> tuple[float, float]:
    """(time from ``t0`` until the velocity component ``axis`` (0 E, 1 N, 2 U of the log's
    velocity columns) first reaches 90 % of ``target``, overshoot max/target − 1 after t0)."""
    t = log[:, 0]
    v = log[:, 1 + axis]
    after = t >= t0
    reach = np.nonzero(after & (v * np.sign(target) >= 0.9 * abs(target)))[0]
    t90 = float(t[reach[0]] - t0) if len(reach) else float("inf")
    return t90, float(np.max(v[after] * np.sign(target)) / abs(target) - 1.0)


def sitl_binary(model: str) -> str | None:
    return os.environ.get("BARLIFT_ARDUPILOT_SITL_HELI" if model == "xcell" else "BARLIFT_ARDUPILOT_SITL")
