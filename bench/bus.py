"""Bus benchmark: Zenoh latency between two processes, and lockstep steps per second.

    python bench/bus.py [--samples N] [--quick]

1. One-way and round-trip latency (median, p99) of a state-sized message (a msgpack
   ``UavState``, ~300 B) between two OS processes over Zenoh peer sessions on loopback, with
   plain bytes and with Zenoh shared memory (``[deploy] shm = true``).
2. Lockstep steps per second of a chain of 2, 4 and 8 nodes (toy plant + relays, 1 ms
   period), multi-process (one process per node) and in-process, and the implied cost per
   step and edge compared with one Zenoh hop.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import threading
import time

import zenoh

from barlift.bus import codec
from barlift.bus.messages import UavState
from barlift.bus.session import free_port, make_config


def _state_bytes() -> bytes:
    m = UavState(t=1.0, k=1000, position=[1.0, 2.0, 3.0], velocity=[0.1, 0.2, 0.3], quaternion=[1.0, 0.0, 0.0, 0.0],
                 angular_velocity=[0.0, 0.0, 0.0], yaw=0.5, acceleration=[0.0, 0.0, 0.0], rotor_speed=167.0,
                 attach_point=[1.0, 2.0, 2.75], attach_velocity=[0.1, 0.2, 0.3], model="xcell")
    return codec.encode(m)


def _pong(port: int, shm: bool, ready) -> None:
    s = zenoh.open(make_config(listen=[f"tcp/127.0.0.1:{port}"], shm=shm))
    pub = s.declare_publisher("bench/pong", express=True, congestion_control=zenoh.CongestionControl.BLOCK)
    done = threading.Event()

    def cb(sample):
        if sample.payload.to_bytes() == b"quit":
            done.set()
            return
        # echo, stamping the receive time (one-way latency = recv - send, same monotonic clock)
        pub.put(sample.payload, attachment=str(time.perf_counter_ns()).encode())

    sub = s.declare_subscriber("bench/ping", cb)
    ready.set()
    done.wait(120)
    sub.undeclare()
    s.close()


def latency(samples: int, shm: bool) -> dict:
    port = free_port()
    ctx = mp.get_context("spawn")  # never fork a process that already runs a Zenoh runtime
    ready = ctx.Event()
    p = ctx.Process(target=_pong, args=(port, shm, ready), daemon=True)
    p.start()
    ready.wait(30)
    s = zenoh.open(make_config(connect=[f"tcp/127.0.0.1:{port}"], shm=shm))
    sub = s.declare_subscriber("bench/pong", zenoh.handlers.FifoChannel(16))
    pub = s.declare_publisher("bench/ping", express=True, congestion_control=zenoh.CongestionControl.BLOCK)
    while not pub.matching_status.matching:
        time.sleep(0.01)
    time.sleep(0.3)
    data = _state_bytes()
    provider = None
    if shm:
        import zenoh.shm as zshm

        provider = zshm.ShmProvider.default_backend(1 << 20)
        policy = zshm.BlockOn(zshm.GarbageCollect())
    rtt, one = [], []
    for i in range(samples + 200):
        t0 = time.perf_counter_ns()
        if provider is not None:
            buf = provider.alloc(len(data), policy=policy)
            buf[0:len(data)] = data
            pub.put(buf)
        else:
            pub.put(data)
        r = sub.recv()
        t1 = time.perf_counter_ns()
        if i >= 200:
            rtt.append((t1 - t0) / 1e3)
            one.append((int(r.attachment.to_bytes()) - t0) / 1e3)
    pub.put(b"quit")
    time.sleep(0.1)
    s.close()
    p.join(5)

    def q(v, f):
        v = sorted(v)
        return v[min(len(v) - 1, int(f * len(v)))]

    return {"bytes": len(data), "oneway_median_us": statistics.median(one), "oneway_p99_us": q(one, 0.99),
            "rtt_median_us": statistics.median(rtt), "rtt_p99_us": q(rtt, 0.99)}


def chain_scenario(n: int, duration: float) -> str:
    lines = [
        "[run]", f"duration = {duration}", "tick = 0.001",
        "[controller]", 'kind = "none"', "[payload]", "enabled = false",
        "[nodes.n1]", 'kind = "toy-plant"', "period = 0.001",
    ]
    for i in range(1, n):
        lines += [f"[nodes.n{i + 1}]", 'kind = "toy-relay"', "period = 0.001", f"params = {{ index = {i} }}"]
    return "\n".join(lines) + "\n"


def chain(n: int, duration: float, inproc: bool) -> float:
    from barlift.deploy import scenario as scn
    from barlift.deploy.launcher import Launcher

    sc, text = scn.load(text=chain_scenario(n, duration))
    res = Launcher(sc, text, record=None, inproc=inproc, quiet=True).run()
    assert res.ok, res.reason
    return (duration / 0.001) / res.wall_time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    dur = 2.0 if a.quick else 10.0
    print("Zenoh latency between two processes, state-sized message (UavState msgpack)")
    for shm in (False, True):
        r = latency(a.samples, shm)
        print(f"  shm={'on ' if shm else 'off'} {r['bytes']} B: one-way median {r['oneway_median_us']:.0f} µs, "
              f"p99 {r['oneway_p99_us']:.0f} µs; round trip median {r['rtt_median_us']:.0f} µs, p99 {r['rtt_p99_us']:.0f} µs")
    print(f"Lockstep chain, 1 ms period, {dur} s of sim time (steps = sim steps of each node)")
    for n in (2, 4, 8):
        mp_rate = chain(n, dur, False)
        in_rate = chain(n, dur, True)
        print(f"  {n} nodes: multi-process {mp_rate:8.0f} steps/s ({1e6 / mp_rate:6.0f} µs per step, "
              f"{1e6 / mp_rate / (n - 1):5.0f} µs per edge); in-process {in_rate:8.0f} steps/s")


if __name__ == "__main__":
    main()
