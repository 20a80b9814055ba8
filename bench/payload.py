"""Benchmark of the lumped-mass payload (sims/payload.py) and its node (sims/payload_node.py).

Run: ``.venv/bin/python bench/payload.py`` (add ``--sweep`` for the inner-step study that
justifies ``inner_dt``). Prints:

- inner steps per second of the full 2 × 40-mass + bar model on one core (one compiled call
  of many steps — the kernel alone — and through ``Payload.step`` at 1 ms exchanges);
- the real-time factor of the payload node alone (``PayloadNode.step`` fed fixed UAV state
  messages, building its output messages) at the chosen inner step;
- with ``--sweep``: stability and accuracy versus the inner step h (pendulum period, mean top
  force, energy drift with damping off), reference h = 25 µs.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from barlift.bus.messages import UavState
from barlift.deploy.scenario import from_dict
from barlift.sims.payload import Payload, PayloadParams, _integrate, stability_limit
from barlift.sims.payload_node import PayloadNode

RHO, G = 1.151, 9.7917


def paper_attach(d: float = 4.0, lb: float = 2.0, lc: float = 4.0) -> np.ndarray:
    h = math.sqrt(lc**2 - (d - lb) ** 2 / 4)
    return np.array([[12.0, -d / 2, 14.0 + h], [12.0, d / 2, 14.0 + h]])


def bench_kernel(nsteps: int = 300_000) -> float:
    p = Payload(PayloadParams(), rho=RHO, g=G)
    p.warmup()
    att = paper_attach()
    p.reset(att, shape="static", alpha=0.05)
    cn_sum, cn_last, cn_tmp = p._cn_bufs(2)
    plat = np.array([[12.0, -1.0, 0.4, 1.5708, 0.0, 0.5, 0.0], [12.0, 1.0, 0.4, 1.5708, 0.0, 0.5, 0.0]])
    args = (p.pos, p.vel, nsteps, 1e-4, att, np.zeros((2, 3)), plat,
            np.array([5.5, 0.0, 0.0]), p.prm, p._f_sum, cn_sum, cn_last, p._f_tmp, cn_tmp, p._work)
    best = math.inf
    for _ in range(3):  # best of three: the machine is shared
        t0 = time.perf_counter()
        _integrate(*args)
        best = min(best, time.perf_counter() - t0)
    return nsteps / best


def bench_step(n_exch: int = 20_000) -> tuple[float, float]:
    p = Payload(PayloadParams(), rho=RHO, g=G)
    p.warmup()
    att = paper_attach()
    p.reset(att, shape="static", alpha=0.05)
    v = np.zeros((2, 3))
    w = np.array([5.5, 0.0, 0.0])
    plat = np.array([[12.0, -1.0, 0.4, 1.5708, 0.0, 0.5, 0.0], [12.0, 1.0, 0.4, 1.5708, 0.0, 0.5, 0.0]])
    n_in, _ = p.inner_steps(1e-3)
    t0 = time.perf_counter()
    for _ in range(n_exch):
        p.step(1e-3, att, v, plat, w)
    dt = time.perf_counter() - t0
    return n_exch * n_in / dt, n_exch * 1e-3 / dt


def bench_node(n_exch: int = 10_000) -> float:
    att = paper_attach()
    sc = from_dict({
        "uav": {"1": {"model": "kinematic", "position": (att[0] + [0, 0, 0.25]).tolist()},
                "2": {"model": "kinematic", "position": (att[1] + [0, 0, 0.25]).tolist()}},
        "payload": {"initial_alpha": 0.05},
    })
    node = PayloadNode("payload", sc, {})
    node.warmup()
    node.initial()
    msgs = {
        f"uav/{i}/state": UavState(t=0.0, k=0, position=sc.uav[str(i)].position, velocity=[0.0, 0.0, 0.0],
                                   quaternion=[1.0, 0.0, 0.0, 0.0], angular_velocity=[0.0, 0.0, 0.0], yaw=0.0)
        for i in (1, 2)
    }
    inputs = {**msgs, "ugv/1/state": None, "ugv/2/state": None, "env/wind": None}
    t0 = time.perf_counter()
    t = 0.0
    for k in range(n_exch):
        node.t_out, node.k_out = t + 1e-3, k + 1
        node.step(t, 1e-3, inputs)
        t += 1e-3
    return n_exch * 1e-3 / (time.perf_counter() - t0)


def _params(h: float, damped: bool) -> PayloadParams:
    if damped:
        return PayloadParams(inner_dt=h)
    return PayloadParams(inner_dt=h, spring_damping=0.0, bar_damping_ratio=0.0, air_friction=0.0,
                         cable_drag_coefficient=0.0, bar_drag_coefficient=0.0)


def _exchange(h: float) -> float:
    """Exchange period: the multiple of h nearest to 1 ms."""
    return h * max(1, round(1e-3 / h))


def _run_case(h: float, damped: bool, T: float) -> dict:
    """Paper pose, static hang swung to α0 = 0.05 rad under fixed attachment points."""
    p = Payload(_params(h, damped), rho=RHO, g=G, check_stability=False)
    dte = _exchange(h)
    att = paper_attach()
    z = np.zeros((2, 3))
    try:
        p.reset(att, shape="static")
        e_eq = p.energy()
        p.reset(att, shape="static", alpha=0.05)
        e0 = p.energy() - e_eq
        al, fz, de = [], [], 0.0
        for k in range(int(round(T / dte))):
            o = p.step(dte, att, z)
            al.append(o.alpha)
            fz.append(o.attach_force[:, 2].sum())
            if k % 50 == 0:
                de = max(de, abs(p.energy() - e_eq - e0) / e0)
    except FloatingPointError:
        return {"stable": False}
    al = np.array(al)
    ts = dte * (np.arange(len(al)) + 1)
    i = np.where((al[:-1] < 0) & (al[1:] >= 0))[0]
    tc = ts[i] + (-al[i]) / (al[i + 1] - al[i]) * dte
    period = float(np.mean(np.diff(tc))) if len(tc) > 1 else float("nan")
    return {"stable": bool(np.all(np.isfinite(al))), "period": period, "fz": float(np.mean(fz)), "drift": de}


def _driven(h: float, T: float = 3.0) -> np.ndarray | None:
    """Dynamic force seen by UAV 1 (N, 10 ms averages) while it moves with
    v = 0.5 sin(2π t) m/s along x (UAV 2 fixed): excites cable waves and the bar bounce."""
    p = Payload(PayloadParams(inner_dt=h), rho=RHO, g=G, check_stability=False)
    att = paper_attach()
    p.reset(att, shape="static")
    out = []
    t = 0.0
    try:
        while t < T - 1e-9:
            v = np.zeros((2, 3))
            v[0, 0] = 0.5 * math.sin(2 * math.pi * t)
            out.append(p.step(0.01, att, v).attach_force[0].copy())
            att = p.attach.copy()
            t += 0.01
    except FloatingPointError:
        return None
    return np.array(out)


def sweep(T: float = 10.0) -> None:
    href = 25e-6
    ref = _run_case(href, True, T)
    dref = _driven(href)
    print(f"{'h [us]':>8} {'stable':>7} {'period err':>11} {'mean Fz err':>12} {'E drift (undamped)':>19} "
          f"{'driven F err':>13}")
    for h in (333.3e-6, 300e-6, 280e-6, 270e-6, 260e-6, 250e-6, 200e-6, 125e-6, 100e-6, 50e-6):
        r = _run_case(h, True, T)
        if not r["stable"]:
            print(f"{h * 1e6:8.1f} {'no':>7}")
            continue
        u = _run_case(h, False, T)
        d = _driven(h)
        pe = (r["period"] - ref["period"]) / ref["period"]
        fe = (r["fz"] - ref["fz"]) / ref["fz"]
        ds = f"{u['drift']:.2e}" if u["stable"] else "unstable"
        dd = (np.sqrt(np.mean((d - dref) ** 2)) / np.sqrt(np.mean((dref - dref.mean(0)) ** 2))) if d is not None else None
        dds = f"{dd:.2e}" if dd is not None else "unstable"
        print(f"{h * 1e6:8.1f} {'yes':>7} {pe:11.2e} {fe:12.2e} {ds:>19} {dds:>13}")
    h_max, what = stability_limit(PayloadParams())
    print(f"predicted explicit stability limit: {h_max * 1e6:.0f} us ({what})")
    print(f"reference (25 us): period {ref['period']:.5f} s, mean sum Fz {ref['fz']:.4f} N")
    print("period/Fz: relative to the reference; E drift: max |E_osc(t) - E_osc(0)| / E_osc(0) over 10 s with")
    print("damping, drag and air friction off; driven F err: RMS error of UAV 1's 10 ms force series over its RMS")
    print("fluctuation, UAV 1 moving with v = 0.5 sin(2 pi t) m/s for 3 s.")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", action="store_true", help="inner-step stability/accuracy study")
    a = ap.parse_args()
    k = bench_kernel()
    print(f"kernel: {k:,.0f} inner steps/s (2 x 40 masses + bar, wind, 2 platforms, one core)")
    s, rtf = bench_step()
    print(f"Payload.step at 1 ms exchange, inner_dt 100 us: {s:,.0f} inner steps/s, real-time factor {rtf:.1f}")
    print(f"  -> the 167 s paper run's payload physics in {167.0 / rtf:.1f} s")
    print(f"PayloadNode.step (messages in and out): real-time factor {bench_node():.1f}")
    if a.sweep:
        sweep()


if __name__ == "__main__":
    main()
