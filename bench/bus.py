"""Bus benchmark: the lockstep data path between processes, Zenoh latency, lockstep chains.

    python bench/bus.py [--part compare|latency|chain|all] [--steps N] [--samples N] [--quick]

0. ``compare`` (the choice of ``[deploy] bus``): 9 processes on 2 cores in a lockstep ring —
   at step k each waits for every sample of step k - 1 from the one before it, then sends its
   own samples of step k to the one after it — with 24 deliveries per step made of the paper
   run's real msgpack samples (``payload/cables`` ~2 KB among them). Transports: the
   shared-memory mailboxes of :mod:`barlift.bus.shm_transport` (the ``Ring`` class itself,
   ``eventfd`` wake-up), OS pipes, AF_UNIX SEQPACKET socket pairs (the same framing), iceoryx2's
   Python bindings (byte slices + an event service, if ``iceoryx2`` is installed), and Zenoh
   peer sessions read the way ``ZenohTransport`` reads its inbox. Reports steps/s, CPU µs per
   delivery (all processes' CPU time / deliveries) and the delivery latency (median, p99).
1. One-way and round-trip latency (median, p99) of a state-sized message (a msgpack
   ``UavState``, ~300 B) between two OS processes over Zenoh peer sessions on loopback, with
   plain bytes and with Zenoh shared memory (``[deploy] shm = true``).
2. Lockstep steps per second of a chain of 2, 4 and 8 nodes (toy plant + relays, 1 ms
   period), multi-process (one process per node) and in-process, and the implied cost per
   step and edge compared with one Zenoh hop.
"""

from __future__ import annotations

import argparse
import importlib.util
import mmap
import multiprocessing as mp
import os
import select
import socket
import statistics
import struct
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


# -- transports compared on the lockstep exchange pattern (issue: shared-memory bus) -------------
N_PROC = 9
N_DELIV = 24
_FRAME = struct.Struct("<IqH")  # the same framing as the shared-memory records: length, stamp, topic length


def paper_samples(n: int = N_DELIV) -> list[tuple[str, bytes]]:
    """``n`` deliveries of one step made of the paper run's real samples (msgpack, as on the
    bus): the topics exchanged between processes in the default deployment (one process per
    node), by how often their samples cross a process boundary, the largest first among equals;
    ``payload/cables`` (~2 KB) always among them. Taken from a 50 ms in-process run."""
    from barlift.bus.engine import LocalTransport, ProcessEngine
    from barlift.deploy import scenario as scn
    from barlift.deploy.build import make_plan

    sc, _ = scn.load("paper")
    sc.run.duration = 0.05
    plan, nodes, _ = make_plan(sc)
    last: dict[str, bytes] = {}
    eng = ProcessEngine(list(nodes.values()), plan, LocalTransport(lambda tp, s, d: last.__setitem__(tp, d)))
    eng.run()
    rate = {}  # topic -> consumers per tick (each consumer its own process)
    for tp, (_, pp) in plan.producers.items():
        users = plan.consumers.get(tp, [])
        if tp in last and users:
            rate[tp] = sum(1.0 / max(pp, pc) for _, pc in users)
    order = sorted(rate, key=lambda tp: (-rate[tp], -len(last[tp])))
    picked = [tp for tp in order][: n - 1]
    if "payload/cables" not in picked:
        picked.append("payload/cables")
    out = [(tp, last[tp]) for tp in picked]
    i = 0
    while len(out) < n:
        out.append(out[i])
        i += 1
    return out[:n]


RING = 1 << 18  # bytes per mailbox, as in barlift.bus.shm_transport


def _chain_child(kind: str, i: int, links: dict, samples, steps: int, go, res) -> None:
    """Process ``i`` of the ring: at step k (> 0) it waits for every sample of step k - 1 from
    process i - 1, then sends its own samples of step k to process i + 1."""
    import os as _os

    try:
        _os.sched_setaffinity(0, {0, 1})
    except (AttributeError, OSError):
        pass
    n = N_PROC
    src, dst = (i - 1) % n, (i + 1) % n
    mine = [(tp.encode(), d) for m, (tp, d) in enumerate(samples) if m % n == i]  # link i -> i+1
    need = sum(1 for m in range(len(samples)) if m % n == src)  # link i-1 -> i
    lat: list[int] = []
    got: dict[int, int] = {}
    tsz = struct.Struct("<q")
    now = time.perf_counter_ns

    def on(stamp: int, data) -> None:
        lat.append(now() - tsz.unpack_from(data, 0)[0])
        got[stamp] = got.get(stamp, 0) + 1

    if kind == "shm":
        from barlift.bus.shm_transport import Ring

        mm = links["mm"]
        mv = memoryview(mm)
        out_ring = Ring(mv, links["off"][(i, dst)], RING)
        in_ring = Ring(mv, links["off"][(src, i)], RING)
        efd_out, efd_in = links["efd"][dst], links["efd"][i]
        poller = select.poll()
        poller.register(efd_in, select.POLLIN)

        def send(tb, stamp, data):
            while not out_ring.try_put(tb, stamp, data):
                time.sleep(0.001)
            _os.eventfd_write(efd_out, 1)

        def recv():
            if not in_ring.pending():
                poller.poll(1000)
                try:
                    _os.eventfd_read(efd_in)
                except BlockingIOError:
                    pass
            recs = []
            in_ring.take(recs)
            for _, stamp, data in recs:
                on(stamp, data)
    elif kind in ("pipe", "seqpacket"):
        wfd, rfd = links["w"][(i, dst)], links["r"][(src, i)]
        for fd in links["close"][i]:
            _os.close(fd)
        if kind == "pipe":
            buf = bytearray()

            def send(tb, stamp, data):
                _os.write(wfd, _FRAME.pack(_FRAME.size - 4 + len(tb) + len(data), stamp, len(tb)) + tb + data)

            def recv():
                nonlocal buf
                select.select([rfd], [], [], 1.0)
                buf += _os.read(rfd, 1 << 16)
                p = 0
                while len(buf) - p >= 4:
                    body, stamp, tl = _FRAME.unpack_from(buf, p) if len(buf) - p >= _FRAME.size else (None, 0, 0)
                    if body is None or len(buf) - p < body + 4:
                        break
                    s = p + _FRAME.size
                    on(stamp, bytes(buf[s + tl:p + 4 + body]))
                    p += 4 + body
                del buf[:p]
        else:
            ws, rs = links["w"][(i, dst)], links["r"][(src, i)]

            def send(tb, stamp, data):
                ws.send(_FRAME.pack(_FRAME.size - 4 + len(tb) + len(data), stamp, len(tb)) + tb + data)

            def recv():
                select.select([rs], [], [], 1.0)
                while True:
                    try:
                        m = rs.recv(1 << 16, socket.MSG_DONTWAIT)
                    except BlockingIOError:
                        return
                    body, stamp, tl = _FRAME.unpack_from(m, 0)
                    on(stamp, m[_FRAME.size + tl:])
    elif kind == "iceoryx2":  # its Python bindings: a byte-slice service per link, an event service per process
        import ctypes

        import iceoryx2 as iox2

        iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
        node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
        run = links["run"]

        def pubsub(link):
            return (node.service_builder(iox2.ServiceName.new(f"{run}/l{link}"))
                    .publish_subscribe(iox2.Slice[ctypes.c_uint8]).subscriber_max_buffer_size(256)
                    .max_publishers(1).max_subscribers(1).history_size(0).open_or_create())

        def event(p):
            return node.service_builder(iox2.ServiceName.new(f"{run}/ev{p}")).event().open_or_create()

        isub = pubsub(src).subscriber_builder().buffer_size(256).create()
        opub = pubsub(i).publisher_builder().initial_max_slice_len(4096).allocation_strategy(
            iox2.AllocationStrategy.PowerOfTwo).create()
        listener = event(i).listener_builder().create()
        notifier = event(dst).notifier_builder().create()
        wait = iox2.Duration.from_millis(1000)

        def send(tb, stamp, data):
            frame = _FRAME.pack(_FRAME.size - 4 + len(tb) + len(data), stamp, len(tb)) + tb + data
            smp = opub.loan_slice_uninit(len(frame))
            ctypes.memmove(smp.payload().data_ptr, frame, len(frame))
            smp.assume_init().send()
            notifier.notify()

        def recv():
            listener.timed_wait(wait)
            while (smp := isub.receive()) is not None:
                q = smp.payload()
                m = ctypes.string_at(q.data_ptr, q.len())
                body, stamp, tl = _FRAME.unpack_from(m, 0)
                on(stamp, m[_FRAME.size + tl:])
    else:  # zenoh: the real ZenohTransport pattern (inbox FIFO channel read by the stepping thread)
        ports = links["ports"]
        cfg = make_config(listen=[f"tcp/127.0.0.1:{ports[i]}"], connect=[f"tcp/127.0.0.1:{ports[j]}" for j in range(i)])
        s = zenoh.open(cfg)
        inbox = s.declare_subscriber(f"bench/in/{i}/**", zenoh.handlers.FifoChannel(1 << 16))
        pubs = {tb: s.declare_publisher(f"bench/in/{dst}/{tb.decode()}", express=True,
                                        congestion_control=zenoh.CongestionControl.BLOCK) for tb, _ in mine}
        deadline = time.monotonic() + 30
        while not all(p.matching_status.matching for p in pubs.values()) and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.5)

        def send(tb, stamp, data):
            pubs[tb].put(data, attachment=tsz.pack(stamp))

        def take(smp):
            on(tsz.unpack(smp.attachment.to_bytes())[0], smp.payload.to_bytes())

        def recv():
            smp = inbox.recv()
            take(smp)
            while (smp := inbox.try_recv()) is not None:
                take(smp)
    res.send("ready")
    go.recv()
    c0, w0 = time.process_time(), time.perf_counter()
    for k in range(steps):
        if k:
            while got.get(k - 1, 0) < need:
                recv()
            got.pop(k - 1, None)
        t = now()
        for tb, d in mine:
            send(tb, k, tsz.pack(t) + d)
    # the last step's samples to the next process: let it finish (it waits for them)
    c1, w1 = time.process_time(), time.perf_counter()
    res.send((w1 - w0, c1 - c0, lat))
    go.recv()  # stay until every process is done (a closing peer must not lose our samples)


def compare(kind: str, samples, steps: int) -> dict:
    """Steps/s, CPU µs per delivery and delivery latency (median, p99) of ``kind``."""
    n = N_PROC
    ctx = mp.get_context("spawn" if kind == "zenoh" else "fork")
    links: dict = {}
    if kind == "shm":
        mm = mmap.mmap(-1, n * (128 + RING))
        links = {"mm": mm, "off": {(j, (j + 1) % n): j * (128 + RING) for j in range(n)},
                 "efd": [os.eventfd(0, os.EFD_NONBLOCK) for _ in range(n)]}
    elif kind == "pipe":
        links = {"w": {}, "r": {}, "close": {j: [] for j in range(n)}}
        for j in range(n):
            r, w = os.pipe()
            links["w"][(j, (j + 1) % n)], links["r"][(j, (j + 1) % n)] = w, r
        allfds = [fd for d in (links["w"], links["r"]) for fd in d.values()]
        for j in range(n):
            keep = {links["w"][(j, (j + 1) % n)], links["r"][((j - 1) % n, j)]}
            links["close"][j] = [fd for fd in allfds if fd not in keep]
    elif kind == "seqpacket":
        links = {"w": {}, "r": {}, "close": {j: [] for j in range(n)}}
        for j in range(n):
            a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            links["w"][(j, (j + 1) % n)], links["r"][(j, (j + 1) % n)] = a, b
    elif kind == "iceoryx2":
        links = {"run": f"barlift-bench-{os.getpid()}-{time.monotonic_ns()}"}
    else:
        links = {"ports": [free_port() for _ in range(n)]}
    pipes = [ctx.Pipe() for _ in range(n)]
    procs = [ctx.Process(target=_chain_child, args=(kind, j, links, samples, steps, pipes[j][1], pipes[j][1]),
                         daemon=True) for j in range(n)]
    for p in procs:
        p.start()
    for a, _ in pipes:
        assert a.poll(120), f"{kind}: a process did not start"
        assert a.recv() == "ready"
    for a, _ in pipes:
        a.send("go")
    out = []
    for a, _ in pipes:
        assert a.poll(600), f"{kind}: a process did not finish"
        out.append(a.recv())
    for a, _ in pipes:
        a.send("end")
    for p in procs:
        p.join(10)
    wall = max(w for w, _, _ in out)
    cpu = sum(c for _, c, _ in out)
    lat = sorted(x for _, _, ls in out for x in ls)
    deliveries = sum(len(ls) for _, _, ls in out)
    return {"steps_s": steps / wall, "cpu_us": cpu / deliveries * 1e6,
            "lat_med_us": lat[len(lat) // 2] / 1e3, "lat_p99_us": lat[int(0.99 * len(lat))] / 1e3}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--steps", type=int, default=5000, help="steps of the transport comparison")
    ap.add_argument("--part", choices=["compare", "latency", "chain", "all"], default="all")
    ap.add_argument("--kinds", default="shm,pipe,seqpacket,iceoryx2,zenoh",
                    help="transports compared (iceoryx2: only if its wheel is installed)")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    dur = 2.0 if a.quick else 10.0
    if a.part in ("compare", "all"):
        samples = paper_samples()
        sizes = sorted({(tp, len(d)) for tp, d in samples}, key=lambda x: -x[1])
        print(f"Lockstep ring of {N_PROC} processes on 2 cores, {N_DELIV} deliveries per step "
              f"({sum(len(d) for _, d in samples)} B of samples per step): {a.steps} steps; load average "
              + " ".join(f"{x:.1f}" for x in os.getloadavg()))
        print("  samples: " + ", ".join(f"{tp} {n} B" for tp, n in sizes))
        for kind in a.kinds.split(","):
            if kind == "iceoryx2" and importlib.util.find_spec("iceoryx2") is None:
                print("  iceoryx2 : SKIPPED — not installed (pip install iceoryx2)")
                continue
            r = compare(kind, samples, a.steps)
            print(f"  {kind:9s}: {r['steps_s']:7.0f} steps/s, {r['cpu_us']:5.1f} µs CPU per delivery, "
                  f"latency median {r['lat_med_us']:6.0f} µs, p99 {r['lat_p99_us']:6.0f} µs", flush=True)
    if a.part in ("latency", "all"):
        print("Zenoh latency between two processes, state-sized message (UavState msgpack)")
        for shm in (False, True):
            r = latency(a.samples, shm)
            print(f"  shm={'on ' if shm else 'off'} {r['bytes']} B: one-way median {r['oneway_median_us']:.0f} µs, "
                  f"p99 {r['oneway_p99_us']:.0f} µs; round trip median {r['rtt_median_us']:.0f} µs, p99 {r['rtt_p99_us']:.0f} µs")
    if a.part in ("chain", "all"):
        print(f"Lockstep chain, 1 ms period, {dur} s of sim time (steps = sim steps of each node)")
        for n in (2, 4, 8):
            mp_rate = chain(n, dur, False)
            in_rate = chain(n, dur, True)
            print(f"  {n} nodes: multi-process {mp_rate:8.0f} steps/s ({1e6 / mp_rate:6.0f} µs per step, "
                  f"{1e6 / mp_rate / (n - 1):5.0f} µs per edge); in-process {in_rate:8.0f} steps/s")


if __name__ == "__main__":
    main()
