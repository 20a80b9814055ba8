"""The shared-memory lockstep data path between the processes of one host (issue 18 item 1,
``barlift.bus.shm_transport``): the paper's recording is the same bit for bit over shared
memory and over Zenoh; a killed peer stops the run within ``[deploy] loss_timeout`` naming it,
with a readable recording; corrupt records are dropped and counted, a sample too large for a
mailbox still arrives (over Zenoh); ``[deploy] bus`` is validated."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest
import zenoh

from barlift.bridges.mcapio import deterministic_view, read_json
from barlift.bus import codec
from barlift.bus import shm_transport as shm
from barlift.bus.engine import ProcessEngine
from barlift.bus.session import make_config
from barlift.deploy import scenario as scn
from barlift.deploy.build import make_plan
from barlift.deploy.launcher import Launcher
from tests.conftest import run

pytestmark = pytest.mark.skipif(not shm.available(), reason="LOUD SKIP: the shared-memory bus needs Linux "
                                "memfd/eventfd on x86-64; this machine runs every sample on Zenoh")


def test_paper_recording_is_bit_identical_over_shared_memory_and_zenoh(tmp_path):
    res_s, p_s = run("paper", tmp_path, name="shm", overrides=["run.duration=3.0"])
    res_z, p_z = run("paper", tmp_path, name="zenoh", overrides=["run.duration=3.0", 'deploy.bus="zenoh"'])
    # 3 s cannot settle: both runs end 'incomplete' at their end, not failed
    assert res_s.outcome == res_z.outcome == "incomplete", (res_s.reason, res_z.reason)
    a, b = deterministic_view(p_s), deterministic_view(p_z)
    for topic in ("uav/1/state", "payload/state", "payload/cables", "controller/status", "env/wind"):
        assert len(a.get(topic, [])) > 0, topic
    assert set(a) == set(b)
    for topic in a:
        assert a[topic] == b[topic], f"{topic} differs between the shared-memory and the Zenoh path"


def test_paper_default_deployment_uses_shared_memory_and_zenoh_on_request():
    sc, text = scn.load("paper", ["run.duration=0.01"])
    assert sc.deploy.bus == "auto"
    plan, _, _ = make_plan(sc)
    from barlift.deploy.build import process_map

    procs = process_map(sc, list(plan.nodes), False)
    b = shm.bus_for_run("auto", "lockstep", plan, procs)
    assert b is not None
    try:
        # a mailbox for every pair of processes with an edge (uav1 -> payload, ...), none else
        assert "uav1>payload" in b.lay["rings"] and "payload>uav1" in b.lay["rings"]
        assert "viz>payload" not in b.lay["rings"]  # viz consumes only
    finally:
        b.close()
    assert shm.bus_for_run("zenoh", "lockstep", plan, procs) is None
    assert shm.bus_for_run("auto", "realtime", plan, procs) is None  # realtime stays on Zenoh


def test_bus_key_is_validated():
    with pytest.raises(scn.ScenarioError, match="deploy.bus"):
        scn.load("toy", ['deploy.bus="shared"'])


def test_a_killed_peer_stops_the_run_naming_it_with_a_readable_recording(tmp_path):
    sc, text = scn.load("toy", ["run.duration=30.0", "deploy.loss_timeout=2.0"])
    path = tmp_path / "killed.mcap"
    launcher = Launcher(sc, text, record=str(path), quiet=True, rt_factor=10.0)
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("res", launcher.run()))
    th.start()
    deadline = time.monotonic() + 120
    while launcher.progress_t < 1.0:
        assert time.monotonic() < deadline and th.is_alive()
        time.sleep(0.01)
    assert launcher.data_path == "shm"
    killed_at = time.time()
    os.kill(launcher.children["plant"].pid, signal.SIGKILL)
    th.join(60)
    res = out["res"]
    assert not res.ok and res.outcome == "failed"
    assert "plant" in res.lost and "plant" in res.reason
    assert res.detected_at - killed_at < sc.deploy.loss_timeout
    rec = read_json(path)  # complete and readable, with what was recorded before the loss
    ts = [m["t"] for m in rec["toy/state"]]
    assert len(ts) > 100 and ts == sorted(ts) and ts[-1] < 30.0
    assert [e["node"] for e in rec["run/events"] if e["kind"] == "node_lost"][:1] == ["plant"]
    for c in launcher.children.values():
        assert c.poll() is not None


@pytest.fixture
def pair():
    """The toy's two nodes in two engines of this process, each with its ShmTransport, joined
    by the mailboxes of one ShmBus (128-byte rings) and by two real Zenoh sessions."""
    sc, _ = scn.load("toy", [])
    plan, nodes, _ = make_plan(sc)
    node_proc = {"plant": "a", "pd": "b"}
    bus = shm.ShmBus(plan, node_proc, ["a", "b"], cap=128)
    port = __import__("barlift.bus.session", fromlist=["free_port"]).free_port()
    sb = zenoh.open(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    sa = zenoh.open(make_config(connect=[f"tcp/127.0.0.1:{port}"]))
    ta = shm.ShmTransport(sa, "shmtest", bus=bus.doc(), me="a", node_proc=node_proc, recorder_remote=False)
    tb = shm.ShmTransport(sb, "shmtest", bus=bus.doc(), me="b", node_proc=node_proc, recorder_remote=False)
    ea = ProcessEngine([nodes["plant"]], plan, ta)
    eb = ProcessEngine([nodes["pd"]], plan, tb)
    yield ea, eb, ta, tb
    for t in (ta, tb):
        t.close()
    sa.close()
    sb.close()
    bus.close()


def test_corrupt_records_are_dropped_and_counted_and_the_mailbox_recovers(pair):
    ea, eb, ta, tb = pair
    ring = ta._out["b"][0]
    pd = eb.runners[0]
    state = codec.encode(ea.runners[0].node.initial()["toy/state"])
    assert ring.try_put(b"toy/state", 0, b"\x00\xffnot msgpack")  # frames well, fails to decode
    assert ring.try_put(b"no/such/topic", 0, b"x")  # a topic no node of this process has
    tb.drain()
    assert pd.dropped == {"toy/state": 1, "_shm/bad": 1}
    # corrupt framing: a length beyond the ring; the unframeable rest goes with it
    assert ring.try_put(b"toy/state", 2, state)
    ring.data[ring.words[8] % ring.cap:ring.words[8] % ring.cap + 4] = (10 ** 6).to_bytes(4, "little")
    tb.drain()
    assert pd.dropped["_shm/bad"] == 2 and not ring.pending()
    assert tb.stats["bad"] == 2
    # the mailbox goes on: the next record arrives, decoded, under its stamp
    assert ring.try_put(b"toy/state", 0, state)
    tb.drain()
    assert pd.buf["toy/state"][0] == codec.decode("toy/state", state)


def test_a_sample_too_large_for_a_mailbox_arrives_over_zenoh(pair):
    ea, eb, ta, tb = pair
    pd = eb.runners[0]
    msg = ea.runners[0].node.initial()["toy/state"]
    data = codec.encode(msg)
    port = ta._fan_map("toy/state")(0)[0][0]
    assert isinstance(port, shm._Port) and len(data) > port.limit  # a 128-byte ring takes records of 32 bytes
    deadline = time.monotonic() + 30
    while 0 not in pd.buf["toy/state"]:  # the first puts may precede the route
        assert time.monotonic() < deadline
        port.put(data, codec.pack_stamp(0))
        tb.poll(0.2)
    assert ta.stats["oversize"] >= 1 and ta.stats["sent"] == 0
    assert pd.buf["toy/state"][0] == msg and pd.dropped == {}


def test_ring_fifo_wraps_and_refuses_when_full():
    import mmap

    mm = mmap.mmap(-1, shm.Ring.size(256))
    mv = memoryview(mm)
    ring = shm.Ring(mv, 0, 256)
    got: list = []
    n = 0
    for k in range(200):  # many wraps of a 256-byte ring, records of varying size
        data = bytes([k % 251]) * (k % 37)
        assert ring.try_put(b"t", k, data)
        if k % 3 == 2:
            ring.take(got)
        n += 1
    ring.take(got)
    assert [s for _, s, _ in got] == list(range(200))
    assert all(d == bytes([s % 251]) * (s % 37) for _, s, d in got)
    while ring.try_put(b"t", 0, b"y" * 40):
        pass
    assert ring.pending()  # full: refused, nothing overwritten
    got.clear()
    ring.take(got)
    assert got and all(d == b"y" * 40 for _, _, d in got)
    ring.release()
    mv.release()
    mm.close()
