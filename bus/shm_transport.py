"""Shared-memory lockstep data path between the processes of one host (``[deploy] bus``).

Why shared memory, and how (``bench/bus.py`` measures the alternatives with the paper's real
samples: a mailbox of our own is as fast as a pipe or a SEQPACKET socket and well ahead of
Zenoh's Python path, and it is what the design card asks for).

* **Mailboxes.** One single-producer single-consumer byte ring (:class:`Ring`) per ordered pair
  of processes that exchange lockstep samples, all of them in one ``memfd`` that the launcher
  creates and its worker processes inherit (``pass_fds``; the zygote forks them with it). A
  record is ``[u32 body length][i64 stamp][u16 topic length][topic][sample]``, 8-byte aligned;
  a record that does not fit before the end of the ring is preceded by a wrap marker. The
  producer writes the record, then publishes the ring's ``head`` (one aligned 8-byte store); the
  consumer reads ``head``, the records, then publishes ``tail``. Ordering: per ring, first in
  first out; across rings none is needed, the lockstep buffers are keyed by stamp (a run is
  the same bit for bit whatever the arrival order). The stores are ordered by the CPU
  (x86-64's total store order; :func:`available` turns the path off on other machines).
* **Wake-up.** One ``eventfd`` per consuming process: a producer writes it once per step for
  every process it wrote records to (:meth:`ShmTransport.end_step`, which the engine calls after
  each step; also before this process blocks or waits), so a consumer is woken once for all
  the samples of a step, not once per sample; the consumer blocks on it (``poll``, GIL released) when none of its nodes can step — no spinning. A
  full ring (a producer running ahead, e.g. a node without inputs) makes the producer wait in
  1 ms sleeps while it keeps draining its own mailboxes (so two processes each waiting on the
  other's full ring cannot deadlock), and gives up when the run is aborted.
* **Dead peers.** A mailbox cannot see its peer die: the nodes' Zenoh liveliness tokens and the
  launcher's watchdog do, as for the Zenoh path (the run stops within ``[deploy] loss_timeout``).
* **Bad and oversized samples.** A record whose framing is corrupt (a length beyond the ring, a
  topic no local node has) is dropped and counted in every local node's status
  (``dropped_by_topic["_shm/bad"]``); the rest of that ring's pending bytes cannot be framed
  and are dropped with it. A sample that fails to decode is dropped and counted by the engine,
  as on Zenoh. A sample larger than a quarter of a ring is not written to it: it goes over
  the Zenoh inbox instead (counted in ``stats["oversize"]``), so it is still delivered.

Everything else stays on Zenoh (:class:`ZenohTransport`, which this class extends): discovery,
the start barrier, liveliness, events, node status, the recorder's batches (so the recorder and
Foxglove see what they saw before), realtime runs, replays, foreign publishers, and samples to
processes on other hosts (external nodes): a node hosted outside the group gets its samples on
its Zenoh inbox, and the Zenoh inboxes of this process are still read (by callbacks that wake
the same ``eventfd``).
"""

from __future__ import annotations

import mmap
import os
import platform
import queue
import select
import struct
import time

from .codec import _STAMP, pack_stamp, raw_encoder
from .zenoh_transport import ZenohTransport

#: bytes of sample data per ring (each ordered pair of processes that exchange samples)
RING_BYTES = 1 << 18
_HDR = 128  # head at 0, tail at 64 (own cache lines)
_REC = struct.Struct("<IqH")  # body length (stamp + topic length + topic + data), stamp, topic length
_REC_SIZE = _REC.size  # 14
_WRAP = 0xFFFFFFFF


def available() -> bool:
    """Can this machine run the shared-memory path? (Linux memfd + eventfd, x86-64 ordering)"""
    return hasattr(os, "memfd_create") and hasattr(os, "eventfd") and platform.machine() in ("x86_64", "AMD64")


class BadRecord(ValueError):
    """A ring's framing is corrupt."""


class Ring:
    """One single-producer single-consumer ring of records in a shared buffer (``buf`` at
    ``off``: a 128-byte header, then ``cap`` bytes, ``cap`` a multiple of 8)."""

    __slots__ = ("cap", "data", "words", "off", "mv")

    def __init__(self, mv: memoryview, off: int, cap: int = RING_BYTES):
        if cap % 8 or cap < 64:
            raise ValueError(f"ring capacity {cap}: expected a multiple of 8, at least 64")
        self.mv = mv
        self.off = off
        self.cap = cap
        self.words = mv[off:off + _HDR].cast("Q")  # [0] head (bytes written), [8] tail (bytes read)
        self.data = mv[off + _HDR:off + _HDR + cap]

    @staticmethod
    def size(cap: int = RING_BYTES) -> int:
        return _HDR + cap

    def max_sample(self, topic: bytes) -> int:
        return self.cap // 4 - _REC_SIZE - len(topic)

    def try_put(self, topic: bytes, stamp: int, data: bytes) -> bool:
        """Write one record; False if the ring has no room for it now."""
        n = _REC_SIZE + len(topic) + len(data)
        need = (n + 7) & ~7
        words, cap = self.words, self.cap
        head = words[0]
        free = cap - (head - words[8])
        pos = head % cap
        room = cap - pos
        if need > room:  # wrap: a marker, then the record at the start
            if need + room > free:
                return False
            self.data[pos:pos + 4] = b"\xff\xff\xff\xff"
            head += room
            pos = 0
        elif need > free:
            return False
        d = self.data
        _REC.pack_into(d, pos, n - 4, stamp, len(topic))
        e = pos + _REC_SIZE + len(topic)
        d[pos + _REC_SIZE:e] = topic
        d[e:e + len(data)] = data
        words[0] = head + need  # publish (after the record: stores are ordered)
        return True

    def release(self) -> None:
        self.words.release()
        self.data.release()

    def pending(self) -> bool:
        return self.words[0] != self.words[8]

    def take(self, out: list) -> None:
        """Append every pending record to ``out`` as (topic bytes, stamp, data bytes); raises
        :class:`BadRecord` (after dropping the unframeable rest) on corrupt framing."""
        words, cap, d = self.words, self.cap, self.data
        head, tail = words[0], words[8]
        if head == tail:  # nothing: no store to the consumer's line the producer reads
            return
        try:
            while tail != head:
                pos = tail % cap
                if cap - pos >= 4 and d[pos:pos + 4] == b"\xff\xff\xff\xff":
                    tail += cap - pos
                    continue
                body, stamp, tl = _REC.unpack_from(d, pos)
                n = body + 4
                if n < _REC_SIZE or n > cap - pos or _REC_SIZE + tl > n or n > head - tail:
                    raise BadRecord(f"record of {n} bytes at {pos} ({head - tail} pending)")
                s = pos + _REC_SIZE
                out.append((bytes(d[s:s + tl]), stamp, bytes(d[s + tl:pos + n])))
                tail += (n + 7) & ~7
        except BadRecord:
            tail = head
            raise
        finally:
            words[8] = tail


def layout(plan, node_proc: dict[str, str], group: list[str], cap: int = RING_BYTES) -> dict:
    """The rings of a run: one per ordered pair (producer process, consumer process) of the
    ``group`` (the processes on this host) that exchange periodic samples. Returns
    ``{"group": [...], "cap": cap, "rings": {"SRC>DST": offset}, "size": bytes}``."""
    gs = set(group)
    pairs = set()
    for topic, (prod, _) in plan.producers.items():
        src = node_proc.get(prod)
        if src not in gs:
            continue
        for cons, _ in plan.consumers.get(topic, ()):
            dst = node_proc.get(cons)
            if dst in gs and dst != src:
                pairs.add((src, dst))
    rings = {}
    off = 0
    for src, dst in sorted(pairs):
        rings[f"{src}>{dst}"] = off
        off += Ring.size(cap)
    return {"group": sorted(gs), "cap": cap, "rings": rings, "size": max(off, mmap.PAGESIZE)}


class ShmBus:
    """The launcher's side: creates the memfd and one eventfd per process of the group, and the
    description (:meth:`doc`) its processes open with :class:`ShmTransport`."""

    def __init__(self, plan, node_proc: dict[str, str], group: list[str], cap: int = RING_BYTES):
        self.lay = layout(plan, node_proc, group, cap)
        self.memfd = os.memfd_create("barlift-bus", os.MFD_CLOEXEC)
        os.ftruncate(self.memfd, self.lay["size"])
        self.efds = {p: os.eventfd(0, os.EFD_CLOEXEC | os.EFD_NONBLOCK) for p in self.lay["group"]}

    def fds(self) -> list[int]:
        """The descriptors a worker process must inherit."""
        return [self.memfd, *self.efds.values()]

    def doc(self) -> dict:
        return {**self.lay, "memfd": self.memfd, "efds": self.efds}

    def close(self) -> None:
        for fd in self.fds():
            try:
                os.close(fd)
            except OSError:
                pass


class ShmTransport(ZenohTransport):
    """:class:`ZenohTransport` whose lockstep samples to the processes of its host's group go
    through shared-memory mailboxes (module docstring). ``bus``: :meth:`ShmBus.doc`; ``me``:
    this process; ``node_proc``: node -> process of the whole run."""

    def __init__(self, session, run_id: str, *, bus: dict, me: str, node_proc: dict[str, str], **kw):
        super().__init__(session, run_id, **kw)
        self.me = me
        self.node_proc = node_proc
        self.group = set(bus["group"])
        cap = bus["cap"]
        self._mm = mmap.mmap(bus["memfd"], bus["size"])
        mv = self._mv = memoryview(self._mm)
        self._efds = {p: int(fd) for p, fd in bus["efds"].items()}
        self._efd = self._efds[me]
        self._out: dict[str, tuple[Ring, int]] = {}  # destination process -> (ring, its eventfd)
        self._in: list[Ring] = []
        for pair, off in bus["rings"].items():
            src, dst = pair.split(">")
            if src == me:
                self._out[dst] = (Ring(mv, off, cap), self._efds[dst])
            elif dst == me:
                self._in.append(Ring(mv, off, cap))
        self._in_words = [r.words for r in self._in]  # [0] head, [8] tail: poll's pending test
        self._poller = select.poll()
        self._poller.register(self._efd, select.POLLIN)
        self._topics: dict[bytes, str] = {}
        self.stats = {"sent": 0, "received": 0, "bad": 0, "oversize": 0, "full_waits": 0}
        #: eventfds of the processes written to since the last :meth:`end_step`
        self._wake: set[int] = set()

    # -- set-up ------------------------------------------------------------------------------
    def attach(self, engine) -> None:
        super().attach(engine)
        self._topics = {tp.encode(): tp for tp in engine.by_topic}
        #: topic bytes -> (topic, its lockstep route in the engine) for the mailboxes' records
        self._routes = {tb: (tp, engine._routes.get(tp)) for tb, tp in self._topics.items()}

    def _declare_inboxes(self, names: list[str]) -> None:
        # the Zenoh inboxes (samples from other hosts) wake the same eventfd as the mailboxes
        self._queue = queue.SimpleQueue()
        put, efd, write = self._queue.put, self._efd, os.eventfd_write

        def cb(sample) -> None:
            put(sample)
            try:
                write(efd, 1)
            except OSError:
                pass

        for n in names:
            self.subs.append(self.session.declare_subscriber(self._inbox_key(n), cb))
        self.polls = True  # no waker thread: poll() has its own timeout

    def _fan_map(self, topic: str):
        """As :meth:`ZenohTransport._fan_map`, with one mailbox port per consuming process of
        the group (however many of its nodes use the stamp) instead of their Zenoh inboxes."""
        local, rec_remote, in_pub = self._local, self.recorder_remote, self._in_pub
        node_proc, out = self.node_proc, self._out
        ports: dict[str, _Port] = {}

        def port(dst: str) -> _Port:
            p = ports.get(dst)
            if p is None:
                ring, efd = out[dst]
                cons = [n for n, _ in self.engine.plan.consumers.get(topic, ()) if node_proc.get(n) == dst]
                p = ports[dst] = _Port(self, ring, efd, topic, cons)
            return p

        def fan(users: tuple[str, ...], rec: bool) -> tuple:
            sinks, seen = [], set()
            for n in users:
                if n in local:
                    continue
                dst = node_proc.get(n)
                if dst in out:
                    if dst not in seen:
                        seen.add(dst)
                        sinks.append(port(dst))
                else:
                    sinks.append(in_pub(n, topic))
            return tuple(sinks), rec_remote and rec

        return self.engine.plan.stamp_map(topic, fan)

    # -- data path -----------------------------------------------------------------------------
    def publisher(self, topic: str):
        """Lockstep: :meth:`ZenohTransport.publish` of a periodic output unrolled for ``topic``
        (the hot path of every worker): encode, the local consumers
        (:meth:`ProcessEngine._deliver_lockstep` over the topic's route), the stamp's users in
        other processes (:meth:`_fan_map`: mailboxes, Zenoh inboxes) and the remote recorder
        — the same calls in the same order, without the ones that would return at once.
        Realtime, events, or a transport with its own ``publish`` or ``remote_needed``: the
        general path."""
        eng = self.engine
        if (eng.mode == "realtime" or topic == "run/events" or not self.lockstep or self.remote_needed is not None
                or type(self).publish is not ZenohTransport.publish or type(self)._put is not ShmTransport._put):
            return super().publisher(topic)
        encode, pack = raw_encoder(), pack_stamp
        route = eng._routes.get(topic)
        deliver = eng._deliver_lockstep
        fan = self._fans.get(topic)
        if fan is None:
            fan = self._fans[topic] = self._fan_map(topic)
        zput, record = ZenohTransport._put, self._record

        def publish(stamp, msg):
            data = encode(msg)
            if route:
                deliver(topic, stamp, data, route)
            pubs, rec = fan(stamp)
            att = None
            for pub in pubs:
                if type(pub) is _Port:
                    pub.send(stamp, data)
                else:
                    if att is None:
                        att = pack(stamp)
                    zput(self, pub, data, att)
            if rec:
                record(topic, stamp, data)

        return publish

    def _put(self, pub, data: bytes, att: bytes) -> None:
        if type(pub) is _Port:
            pub.put(data, att)
        else:
            super()._put(pub, data, att)

    def end_step(self) -> None:
        """Wake every process this one wrote records to since the last call (the engine calls
        this after each step)."""
        wake = self._wake
        if wake:
            for efd in wake:
                os.eventfd_write(efd, 1)
            wake.clear()

    def wake(self) -> None:
        try:
            os.eventfd_write(self._efd, 1)
        except OSError:
            pass

    def poll(self, timeout: float) -> None:
        """Block on the eventfd (at most ``timeout`` s) unless samples are pending; deliver
        every pending sample (mailboxes, then Zenoh inboxes) to the engine."""
        self.end_step()
        if not any(w[0] != w[8] for w in self._in_words) and (self._queue is None or self._queue.empty()):
            if self._poller.poll(timeout * 1000.0):
                try:
                    os.eventfd_read(self._efd)
                except BlockingIOError:
                    pass
        self.drain()
        q = self._queue
        if q is not None:
            while True:
                try:
                    smp = q.get_nowait()
                except queue.Empty:
                    break
                self._take(smp)

    def drain(self) -> None:
        """Deliver the pending records of every mailbox of this process to the engine."""
        recs: list = []
        for ring in self._in:
            try:
                ring.take(recs)
            except BadRecord:
                self._count_bad()
        if not recs:
            return
        self.stats["received"] += len(recs)
        routes, deliver = self._routes, self.engine._deliver_lockstep
        for tb, stamp, data in recs:
            r = routes.get(tb)
            if r is None:
                self._count_bad()
                continue
            if r[1]:  # a lockstep sample: ProcessEngine.deliver's own path for it
                deliver(r[0], stamp, data, r[1])

    def _count_bad(self) -> None:
        self.stats["bad"] += 1
        for r in self.engine.runners:
            r.dropped["_shm/bad"] = r.dropped.get("_shm/bad", 0) + 1

    def close(self) -> None:
        try:
            self.end_step()
        except OSError:
            pass
        super().close()
        rings = [r for r, _ in self._out.values()] + self._in
        self._out, self._in, self._in_words = {}, [], []
        for r in rings:
            r.release()
        self._mv.release()
        try:
            self._mm.close()
        except (BufferError, ValueError):  # a view still exported: the process's exit frees it
            pass


class _Port:
    """Where one topic's samples to one process of the group go: its mailbox and eventfd (and,
    for a sample too large for the ring, the Zenoh inboxes of that process's nodes)."""

    __slots__ = ("tr", "ring", "efd", "topic", "tb", "nodes", "limit")

    def __init__(self, tr: ShmTransport, ring: Ring, efd: int, topic: str, nodes: list[str]):
        self.tr, self.ring, self.efd, self.topic = tr, ring, efd, topic
        self.tb = topic.encode()
        self.nodes = nodes
        self.limit = ring.max_sample(self.tb)

    def put(self, data: bytes, att: bytes) -> None:
        self.send(_STAMP.unpack(att)[0], data, att)

    def send(self, stamp: int, data: bytes, att: bytes | None = None) -> None:
        """Write the sample stamped ``stamp`` to the mailbox (``att``: its Zenoh attachment,
        made here if the sample must go over Zenoh)."""
        tr = self.tr
        if len(data) > self.limit:
            tr.stats["oversize"] += 1
            att = att if att is not None else pack_stamp(stamp)
            for n in self.nodes:  # that process's consumers of the topic (each takes what it needs)
                ZenohTransport._put(tr, tr._in_pub(n, self.topic), data, att)
            return
        ring = self.ring
        if not ring.try_put(self.tb, stamp, data):
            tr.stats["full_waits"] += 1
            while not ring.try_put(self.tb, stamp, data):
                tr.end_step()  # the consumer must know what is there to make room
                tr.drain()  # never wait on a peer that waits on our own full mailbox
                if tr.engine.abort_reason is not None:
                    from .engine import Abort

                    raise Abort(tr.engine.abort_reason)
                time.sleep(0.001)
        tr.stats["sent"] += 1
        tr._wake.add(self.efd)


def bus_for_run(bus: str, mode: str, plan, procs: dict[str, list[str]]) -> ShmBus | None:
    """The launcher's choice (``[deploy] bus``): shared-memory mailboxes between the processes it
    starts on this host (and itself, if it hosts nodes) for a lockstep run with ``bus = "auto"``
    on a machine that can (:func:`available`); None: every sample on Zenoh."""
    group = [p for p, ns in procs.items() if ns]
    if bus != "auto" or mode != "lockstep" or len(group) < 2 or not available():
        return None
    node_proc = {n: p for p, ns in procs.items() for n in ns}
    b = ShmBus(plan, node_proc, group)
    if not b.lay["rings"]:
        b.close()
        return None
    return b


def transport_for(session, run_id: str, plan_doc: dict, proc: str, mode: str, **kw) -> ZenohTransport:
    """A worker's transport: :class:`ShmTransport` if the launcher put ``proc`` in a
    shared-memory group (``plan_doc["bus_shm"]``), else :class:`ZenohTransport`."""
    bus = plan_doc.get("bus_shm")
    if bus and proc in bus["group"] and mode == "lockstep":
        node_proc = {n: p for p, ns in plan_doc["processes"].items() for n in ns}
        return ShmTransport(session, run_id, bus=bus, me=proc, node_proc=node_proc, **kw)
    return ZenohTransport(session, run_id, **kw)
