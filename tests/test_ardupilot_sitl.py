"""ArduPilot SITL flies barlift's vehicles (issue 19 acceptance, outside CI).

Needs the SITL binaries: ``BARLIFT_ARDUPILOT_SITL_HELI`` (arducopter-heli) for the X-Cell,
``BARLIFT_ARDUPILOT_SITL`` (arducopter) for the quadrotor; each test skips with that reason
otherwise. ``BARLIFT_ARDUPILOT_SITL_INSTANCE`` (default 7) picks the SITL instance (ports
5760/9002 + 10·instance). ``BARLIFT_RECORD_FIXTURES=1`` rewrites the replay fixtures of
``tests/test_ardupilot_json.py`` from the run (the first 200 frames, and 200 frames of the
velocity step).

The sequence (shared/notes/ardupilot.md): GUIDED, arm, (heli: interlock, rotor run-up), take off
to 10 m, hold 5 s, then a 2 m/s north velocity step held for 8 s of simulated time. Measured on
the vehicle's true velocity (the physics model), in simulated time: time to 90 % of 2 m/s and
the overshoot. Acceptance: 90 % within 3 s, overshoot < 25 %.
"""

from __future__ import annotations

import os
from pathlib import Path

import msgspec
import numpy as np
import pytest

from barlift.deploy.scenario import load

from .ardupilot_sitl import (
    CarriedBar,
    SitlFlight,
    mission_overrides,
    sitl_binary,
    start_json_sitl,
    step_metrics,
    stop_process,
)

DATA = Path(__file__).parent / "data"


@pytest.mark.timeout(900)
@pytest.mark.parametrize("model", ["xcell", "quad"])
def test_guided_velocity_step(model, tmp_path):
    binary = sitl_binary(model)
    var = "BARLIFT_ARDUPILOT_SITL_HELI" if model == "xcell" else "BARLIFT_ARDUPILOT_SITL"
    if not binary:
        pytest.skip(f"{var} is not set (path of the ArduPilot SITL binary)")
    sc, _ = load("vehicle-steps")
    uav = msgspec.structs.replace(sc.uav["1"], model=model)
    instance = int(os.environ.get("BARLIFT_ARDUPILOT_SITL_INSTANCE", "7"))
    record = os.environ.get("BARLIFT_RECORD_FIXTURES") == "1"
    f = SitlFlight(binary, uav, sc.env, instance=instance, workdir=tmp_path, record=record)
    n_step = None
    try:
        f.connect()
        t_arm = f.arm_guided()
        t_up = f.takeoff(10.0)
        f.fly_velocity(0.0, 0.0, 0.0, 5.0)
        n_step = len(f.packets)
        t0 = f.fly_velocity(2.0, 0.0, 0.0, 8.0)
        log = f.log_array()
        t90, overshoot = step_metrics(log, t0, 1, 2.0)
        after = log[log[:, 0] >= t0]
        print(f"\n{model}: armed at {t_arm:.1f} s, 10 m at {t_up:.1f} s (sim); 2 m/s north step: "
              f"t90 = {t90:.2f} s, overshoot = {100 * overshoot:.1f} %, final vN = {after[-1, 2]:.3f} m/s, "
              f"vE = {after[-1, 1]:.3f}, climb {after[-1, 3]:.3f}, physics frames {f.endpoint.frames}")
        assert t90 <= 3.0, f"2 m/s north: 90 % after {t90:.2f} s"
        assert overshoot < 0.25, f"overshoot {100 * overshoot:.1f} %"
        assert abs(np.mean(after[-120:, 2]) - 2.0) < 0.2
    finally:
        f.close()
        if record and f.packets:  # the first 200 frames and 200 from 2 s into the step (else the last)
            pk = f.packets
            later = pk[n_step + 2400:n_step + 2600] if n_step is not None and len(pk) >= n_step + 2600 else pk[-200:]
            (DATA / f"sitl_{'heli' if model == 'xcell' else 'quad'}_frames.bin").write_bytes(b"".join(pk[:200] + later))
        st = f.vehicle.state
        print(f"last state: t {f.vehicle.t:.2f} s, position {np.round(st['position'], 2)}, velocity "
              f"{np.round(st['velocity'], 2)}, rotor {st['rotor_speed']:.1f} rad/s, on ground {f.vehicle.on_ground}")
        print("STATUSTEXT:", f.texts[-12:])
        print((tmp_path / "sitl.out").read_text(errors="replace")[-1500:] if f.error else "")
    assert not f.error, f.error


@pytest.mark.timeout(1200)
@pytest.mark.parametrize("model", ["xcell", "quad"])
def test_guided_velocity_step_with_the_bar_on_its_cable(model, tmp_path):
    """The same GUIDED 2 m/s north step with the bar on the vehicle's cable (CarriedBar: the
    paper's payload, cable 2 on a partner 4 m east moving with the vehicle). The vehicle starts
    on a launch support at the paper's UAV 1 pose with the bar in its static hang, takes off 1 m,
    holds 5 s, steps. Acceptance: 90 % within 3 s as without the bar (the overshoot is reported:
    the swinging bar adds to it); the cable stays taut, and in the hover before the step it
    carries the static share within 5 %.
    SITL at --speedup 2 (the payload is stepped every 5 ms of physics time in the same thread)."""
    binary = sitl_binary(model)
    var = "BARLIFT_ARDUPILOT_SITL_HELI" if model == "xcell" else "BARLIFT_ARDUPILOT_SITL"
    if not binary:
        pytest.skip(f"{var} is not set (path of the ArduPilot SITL binary)")
    sc, _ = load("paper")
    uav = msgspec.structs.replace(sc.uav["1"], model=model, yaw=0.0)
    sc.uav["1"] = uav
    bar = CarriedBar(sc, offset=[4.0, 0.0, 0.0])
    instance = int(os.environ.get("BARLIFT_ARDUPILOT_SITL_INSTANCE", "7"))
    f = SitlFlight(binary, uav, sc.env, instance=instance, workdir=tmp_path, speedup=2.0, bar=bar)
    try:
        f.connect()
        t_arm = f.arm_guided()
        t_up = f.takeoff(1.0)
        t_hold = f.fly_velocity(0.0, 0.0, 0.0, 5.0)
        t0 = f.fly_velocity(2.0, 0.0, 0.0, 8.0)
        log, cab = f.log_array(), np.array(bar.log)
        t90, overshoot = step_metrics(log, t0, 1, 2.0)
        after = log[log[:, 0] >= t0]
        hover = cab[(cab[:, 0] >= t_hold + 3.0) & (cab[:, 0] < t0)]
        step = cab[cab[:, 0] >= t0]
        print(f"\n{model} with the bar: armed at {t_arm:.1f} s, +1 m at {t_up:.1f} s (sim); 2 m/s north: "
              f"t90 = {t90:.2f} s, overshoot = {100 * overshoot:.1f} %, final vN = {after[-1, 2]:.3f} m/s; "
              f"cable 1 force: static {bar.static_force:.2f} N, hover mean {hover[:, 1].mean():.2f} N, "
              f"during the step min {step[:, 1].min():.2f} / max {step[:, 1].max():.2f} N, "
              f"last {step[-1, 1]:.2f} N; bar centre lag N {after[-1, 5] - step[-1, 6]:.2f} m")
        assert t90 <= 3.0, f"2 m/s north with the bar: 90 % after {t90:.2f} s"
        # the overshoot is printed, not bounded: the issue sets its 25 % for the vehicle alone; with
        # the bar the vehicle's velocity carries the pendulum's swing (period 2π√(h/g) ≈ 4 s)
        assert cab[:, 1].min() > 0.0, "a cable went slack"
        assert abs(hover[:, 1].mean() - bar.static_force) < 0.05 * bar.static_force
    finally:
        f.close()
        print("STATUSTEXT:", f.texts[-12:])
    assert not f.error, f.error


@pytest.mark.timeout(300)
def test_lockstep_node_serves_sitl_frames(tmp_path):
    """The node in lockstep mode with a real SITL: each 5 ms bus step serves exactly 6 frames
    (SITL's 1200 Hz), 10 s of simulated time, no frame re-sent by SITL (it never waited 1 s)."""
    import subprocess
    import threading

    from pymavlink import mavutil

    from barlift.bridges.ardupilot_physics import PARM_DIR, ArdupilotPhysicsNode

    binary = sitl_binary("quad")
    if not binary:
        pytest.skip("BARLIFT_ARDUPILOT_SITL is not set (path of the ArduPilot SITL binary)")
    instance = int(os.environ.get("BARLIFT_ARDUPILOT_SITL_INSTANCE", "7"))
    sc, _ = load("vehicle-steps")
    sc.uav["1"] = msgspec.structs.replace(sc.uav["1"], model="quad")
    node = ArdupilotPhysicsNode("phys1", sc, {"index": 1, "instance": instance})
    node.mode = "lockstep"
    node.initial()
    out = open(tmp_path / "sitl.out", "wb")
    proc = subprocess.Popen([binary, "--model", "JSON", "--speedup", "10", "-I", str(instance), "-w", "--defaults",
                             str(PARM_DIR / "quad.parm")], cwd=tmp_path, stdout=out, stderr=subprocess.STDOUT)
    stop = threading.Event()

    def gcs():  # SITL boots once a client is connected; keep reading its stream
        import time

        for _ in range(100):
            try:
                m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{5760 + 10 * instance}", source_system=255,
                                               autoreconnect=False)
                break
            except OSError:
                time.sleep(0.2)
        while not stop.is_set():
            m.recv_match(blocking=True, timeout=0.1)
        m.close()

    th = threading.Thread(target=gcs, daemon=True)
    th.start()
    try:
        period = 0.005
        for k in range(2000):
            node.step(k * period, period, {})
            assert node.vehicle.steps == 6 * (k + 1)
        assert node.vehicle.resends == 0 and node.endpoint.dropped == 0
        print(f"\nlockstep: {node.vehicle.steps} SITL frames in 2000 steps of 5 ms, resends {node.vehicle.resends}")
    finally:
        stop_process(proc)
        stop.set()
        th.join(2)
        node.close()
        out.close()


@pytest.mark.timeout(900)
def test_mission_starts_when_both_links_are_ready(tmp_path):
    """The two-SITL paper mission (paper-ardupilot-quad, realtime, SITL --speedup 1): the links
    need tens of seconds (boot, EKF, GUIDED, arm, take-off) before their first telemetry; the
    controller waits in ``preflight`` without a failsafe and starts the mission when both are
    ready (``mission_start``), then flies 20 s of the navigation stage with the bar."""
    from barlift.bridges.mcapio import read_json
    from barlift.bus.messages import ControllerStatus, RunEvent

    from .conftest import run

    binary = sitl_binary("quad")
    if not binary:
        pytest.skip("BARLIFT_ARDUPILOT_SITL is not set (path of the ArduPilot SITL binary)")
    base = int(os.environ.get("BARLIFT_ARDUPILOT_SITL_INSTANCE", "7")) + 1
    inst = (base, base + 1)
    procs = [start_json_sitl(binary, "quad", i, tmp_path / f"sitl{i}") for i in inst]
    try:
        sets = mission_overrides(inst) + ["run.duration=150.0", "run.stop_after_settled=0"]
        res, path = run("paper-ardupilot-quad", tmp_path, overrides=sets, inproc=True)
    finally:
        for p in procs:
            stop_process(p)
    rec = read_json(path, ["run/events", "controller/status"])
    events = [msgspec.convert(m, RunEvent) for m in rec["run/events"]]
    status = [msgspec.convert(m, ControllerStatus) for m in rec["controller/status"]]
    kinds = [e.kind for e in events]
    print("\n" + "\n".join(f"{e.t:8.2f} {e.kind}: {e.detail}" for e in events if e.kind in (
        "preflight", "mission_start", "failsafe", "link_stage", "preflight_timeout", "node_error")))
    assert "mission_start" in kinds, f"the mission never started: {res.outcome_reason}"
    start = next(e for e in events if e.kind == "mission_start")
    assert "failsafe" not in kinds[:kinds.index("mission_start")], "failsafe before the mission start"
    nav = [s for s in status if s.stage == "navigation"]
    assert nav and nav[0].t >= start.t - 0.05 and nav[-1].t - nav[0].t >= 20.0
    assert all(s.stage == "preflight" for s in status if s.t < start.t - 0.05)
    inband = np.mean([3.0 <= s.d <= 5.0 for s in nav])
    print(f"mission start at {start.t:.2f} s; navigation {nav[-1].t - nav[0].t:.1f} s, d in band {100 * inband:.1f} %, "
          f"max V {max(s.V for s in nav):.3g}")
    assert inband >= 0.95

