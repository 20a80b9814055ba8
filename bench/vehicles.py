"""Vehicle-model benchmarks (issue 4): model steps per second for each vehicle type and the
real-time factor of the model + adaptation stage in closed loop (direct calls, no bus).

Run: ``.venv/bin/python bench/vehicles.py [xcell ...] [--seconds S]``. One function per vehicle
type, registered in :data:`BENCHES`; each prints its figures and returns them as a dict.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

EXCHANGE = 0.001  # s, the uav node's exchange period (DESIGN §2)


def _rate(fn, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return n / (time.perf_counter() - t0)


def bench_xcell(seconds: float = 10.0) -> dict:
    """X-Cell .60 (sims/xcell.py) and its adaptation stage (controller/adaptation_xcell.py)."""
    from barlift.controller.adaptation_xcell import XCellAdaptation, XCellCascadeParams
    from barlift.sims.xcell import XCell, XCellParams

    rho, g = 1.151, 9.7917
    p = XCellParams()
    t0 = time.perf_counter()
    heli = XCell(p, rho=rho, g=g, position=[0, 0, 10], velocity=[0, 0, 0], yaw=0.0, attach_offset=0.25)
    t_init = time.perf_counter() - t0
    t0 = time.perf_counter()
    cas = XCellCascadeParams()
    ap = XCellAdaptation(cas, p, rho=rho, g=g)
    t_ap_init = time.perf_counter() - t0
    tp = heli.trim_point
    act = {k: tp[k] for k in ("collective", "lon", "lat", "pedal")}
    f = np.array([0.0, 0.0, -25.0])
    w = np.array([5.5, 0.0, 0.0])
    n = int(seconds / EXCHANGE)
    # warm (compiled, caches hot)
    for _ in range(100):
        heli.step(EXCHANGE, act, f, w)
    step_rate = _rate(lambda: heli.step(EXCHANGE, act, f, w), n)
    state_rate = _rate(heli.state, n)

    def exchange():
        heli.step(EXCHANGE, act, f, w)
        heli.state()

    exch_rate = _rate(exchange, n)
    st = heli.state()
    cmd = np.array([1.0, 0.0, 0.0, 0.0])
    upd_rate = _rate(lambda: ap.update(cas.period, cmd, st), max(1, n // 5))
    # closed loop, model at the 1 ms exchange, controller every 5 ms
    heli = XCell(p, rho=rho, g=g, position=[0, 0, 10], velocity=[0, 0, 0], yaw=0.0, attach_offset=0.25)
    ap.reset()
    every = int(round(cas.period / EXCHANGE))
    t0 = time.perf_counter()
    for k in range(n):
        st = heli.state()
        if k % every == 0:
            act, _ = ap.update(cas.period, cmd, st)
        heli.step(EXCHANGE, act, f, w)
    wall = time.perf_counter() - t0
    res = {
        "init_s": t_init,
        "adaptation_init_s": t_ap_init,
        "model_steps_per_s": step_rate,
        "state_calls_per_s": state_rate,
        "exchanges_per_s": exch_rate,
        "adaptation_updates_per_s": upd_rate,
        "closed_loop_rtf": seconds / wall,
    }
    print(f"xcell: inner RK4 step {min(p.step, EXCHANGE) * 1e3:.1f} ms at a {EXCHANGE * 1e3:.0f} ms exchange")
    print(f"  model init (hover trim)            {t_init * 1e3:8.1f} ms")
    print(f"  adaptation init (trim table)       {t_ap_init * 1e3:8.1f} ms")
    print(f"  model step()                       {step_rate:10.0f} steps/s")
    print(f"  model state()                      {state_rate:10.0f} calls/s")
    print(f"  step() + state() (one exchange)    {exch_rate:10.0f} exchanges/s  (RTF {exch_rate * EXCHANGE:.1f})")
    print(f"  adaptation update()                {upd_rate:10.0f} updates/s")
    print(f"  closed loop model+adaptation       RTF {seconds / wall:.1f} ({seconds:.0f} s simulated in {wall:.2f} s)")
    return res


#: vehicle type -> benchmark function (the quadrotor adds ``"quad"``)
BENCHES = {"xcell": bench_xcell}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("vehicles", nargs="*", default=list(BENCHES), help=f"any of {sorted(BENCHES)}")
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per measurement")
    a = ap.parse_args(argv)
    for v in a.vehicles:
        if v not in BENCHES:
            raise SystemExit(f"unknown vehicle {v!r}: expected one of {sorted(BENCHES)}")
        BENCHES[v](a.seconds)



# ---------------------------------------------------------------------------------------------
# quadrotor, kinematic UAV, and uav + autopilot pairs through the lockstep engine


def _pair_scenario(model: str, seconds: float):
    from barlift.deploy.scenario import from_dict

    nodes = {"uav1": {"kind": "uav", "params": {"index": 1}}}
    if model != "kinematic":
        nodes["autopilot1"] = {"kind": "autopilot", "params": {"index": 1}}
    return from_dict({
        "run": {"mode": "lockstep", "duration": seconds},
        "nodes": nodes,
        "uav": {"1": {"model": model, "position": [0.0, 0.0, 10.0]}},
        "payload": {"enabled": False},
        "controller": {"kind": "none"},
        "record": {"viz": False},
    })


def _pair_rtf(model: str, seconds: float) -> float:
    """Real-time factor of ``uav1`` (1 ms) + ``autopilot1`` (5 ms) alone, lockstep, in-process
    engine (no recorder, no payload), hovering on a zero command; second of two runs."""
    from barlift.deploy.launcher import Launcher
    from barlift.deploy.scenario import to_toml

    sc = _pair_scenario(model, seconds)
    res = None
    for _ in range(2):  # the first run loads the numba caches
        res = Launcher(sc, to_toml(sc), inproc=True, quiet=True, mode="lockstep").run()
        if not res.ok:
            raise RuntimeError(f"{model} uav+autopilot run failed: {res.reason}")
    return res.rtf


def bench_quad(seconds: float = 10.0) -> dict:
    """Heavy-lift quadrotor (sims/quad.py), its adaptation stage (controller/adaptation_quad.py)
    and the uav + autopilot pair in lockstep."""
    from barlift.controller.adaptation_quad import QuadAdaptation, QuadCascadeParams
    from barlift.sims.quad import Quad, QuadParams

    rho, g = 1.151, 9.7917
    p = QuadParams()
    mk = dict(rho=rho, g=g, position=[0, 0, 10], velocity=[0, 0, 0], yaw=0.0, attach_offset=0.25)
    quad = Quad(p, **mk)
    cas = QuadCascadeParams()
    ap = QuadAdaptation(cas, p, rho=rho, g=g)
    act = quad.trim_actuators()
    f = np.array([0.0, 0.0, -25.0])
    w = np.array([5.5, 0.0, 0.0])
    n = int(seconds / EXCHANGE)
    for _ in range(100):
        quad.step(EXCHANGE, act, f, w)
    step_rate = _rate(lambda: quad.step(EXCHANGE, act, f, w), n)
    state_rate = _rate(quad.state, n)

    def exchange():
        quad.step(EXCHANGE, act, f, w)
        quad.state()

    exch_rate = _rate(exchange, n)
    st = quad.state()
    cmd = np.array([1.0, 0.0, 0.0, 0.0])
    ap_dt = 0.005
    upd_rate = _rate(lambda: ap.update(ap_dt, cmd, st), max(1, n // 5))
    quad = Quad(p, **mk)
    ap.reset()
    every = int(round(ap_dt / EXCHANGE))
    t0 = time.perf_counter()
    for k in range(n):
        st = quad.state()
        if k % every == 0:
            act, _ = ap.update(ap_dt, cmd, st)
        quad.step(EXCHANGE, act, f, w)
    wall = time.perf_counter() - t0
    pair = _pair_rtf("quad", seconds)
    res = {
        "model_steps_per_s": step_rate,
        "state_calls_per_s": state_rate,
        "exchanges_per_s": exch_rate,
        "adaptation_updates_per_s": upd_rate,
        "closed_loop_rtf": seconds / wall,
        "pair_lockstep_rtf": pair,
    }
    print(f"quad: RK4 step {min(p.max_step, EXCHANGE) * 1e3:.1f} ms at a {EXCHANGE * 1e3:.0f} ms exchange")
    print(f"  model step()                       {step_rate:10.0f} steps/s")
    print(f"  model state()                      {state_rate:10.0f} calls/s")
    print(f"  step() + state() (one exchange)    {exch_rate:10.0f} exchanges/s  (RTF {exch_rate * EXCHANGE:.1f})")
    print(f"  adaptation update()                {upd_rate:10.0f} updates/s")
    print(f"  closed loop model+adaptation       RTF {seconds / wall:.1f} ({seconds:.0f} s simulated in {wall:.2f} s)")
    print(f"  uav + autopilot nodes, lockstep    RTF {pair:.1f} (in-process engine)")
    return res


def bench_kinematic(seconds: float = 10.0) -> dict:
    """Kinematic UAV (sims/kinematic.py) and its uav node alone in lockstep."""
    from barlift.sims.kinematic import Kinematic

    k = Kinematic(None, position=[0, 0, 10], velocity=[0, 0, 0], yaw=0.0, attach_offset=0.25)
    cmd = {"velocity": [1.0, 0.0, 0.0], "yaw_rate": 0.0}
    n = int(seconds / EXCHANGE)
    step_rate = _rate(lambda: k.step(EXCHANGE, cmd), n)
    node = _pair_rtf("kinematic", seconds)
    print("kinematic:")
    print(f"  model step()                       {step_rate:10.0f} steps/s")
    print(f"  uav node alone, lockstep           RTF {node:.1f} (in-process engine)")
    return {"model_steps_per_s": step_rate, "node_lockstep_rtf": node}


def bench_pair_xcell(seconds: float = 10.0) -> dict:
    """X-Cell uav + autopilot nodes in lockstep (the pair figure of issue 4)."""
    rtf = _pair_rtf("xcell", seconds)
    print(f"xcell: uav + autopilot nodes, lockstep RTF {rtf:.1f} (in-process engine)")
    return {"pair_lockstep_rtf": rtf}


BENCHES["xcell-pair"] = bench_pair_xcell
BENCHES["quad"] = bench_quad
BENCHES["kinematic"] = bench_kinematic


if __name__ == "__main__":
    main()
