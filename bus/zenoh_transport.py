"""Zenoh transport for :class:`barlift.bus.engine.ProcessEngine`, liveliness, start barrier.

Keys: data ``barlift/<run>/<topic>``; control ``barlift/<run>/_ctl/<what>``; liveliness
``barlift/<run>/_alive/<node>``. Each sample carries its stamp (base ticks, 8 bytes) as the
Zenoh attachment, so a receiver drops samples no local node needs without decoding them.
Samples published by this process reach its own nodes in memory (subscribers accept remote
samples only), so a topic costs one Zenoh hop per consuming process and nothing locally.

Lockstep routing. A periodic sample goes to ``_in/<node>/<topic>`` of each node of another
process that uses its stamp (the needed-stamp rule, from the plan's per-topic table over the
LCM of the periods, :meth:`Plan.stamp_map`): no process receives a stamp it would drop. A
process reads its nodes' inboxes itself: its engine thread blocks on one Zenoh FIFO channel
(``_in/<node>/**``, GIL released) when no local node can step, so a sample costs no Python callback thread and no GIL hand-over
while a node computes (a process hosting several nodes collects their inboxes through
callbacks into one queue). The data keys ``<topic>`` stay open for foreign publishers (tools,
replay, tests): every node listens to its inputs there too. Realtime runs use the data keys
throughout (every sample to every consumer, each keeps the latest).

Recording (both modes). The samples the recorder (in the launcher's process) records go to it
in batches on ``_rec/_batch/<node>`` (msgpack list of [topic, stamp, bytes], sent every 64
samples, with each status, i.e. every 0.5 s, and at the end): the recorder never receives the
samples it decimates away, and a recorded sample costs no Zenoh message of its own.

Start barrier (:class:`Barrier`): every process repeats ``_ctl/hello/<proc>`` with the list of
processes it has heard from. Hearing A's hello proves A's session knows this session's
subscriptions (declarations travel before data on the same link, and all data subscribers are
declared before the hello subscriber), so once every process has heard every other, every
data route exists and no t = 0 sample can be lost.
"""

from __future__ import annotations

import queue
import threading
import time

import msgspec
import zenoh

from . import codec
from .engine import Transport, recorded
from .session import key

_JSON = msgspec.json
_MSGPACK = msgspec.msgpack.Encoder()


class ZenohTransport(Transport):
    """Publishes every output on Zenoh; delivers remote samples to the engine."""

    def __init__(self, session: zenoh.Session, run_id: str, *, shm: bool = False, remote_needed=None,
                 recorder_remote: bool = True):
        self.session = session
        self.run_id = run_id
        self.pubs: dict[str, zenoh.Publisher] = {}
        self.rec_pubs: dict[str, zenoh.Publisher] = {}
        self.subs = []
        self.shm_provider = None
        #: callable(topic) -> bool: does any other process need this topic (None: always)
        self.remote_needed = remote_needed
        #: the recorder runs in another process (the launcher's): recorded samples also go to
        #: it, batched on ``_rec/_batch/<node>`` (see the module docstring)
        self.recorder_remote = recorder_remote
        self._local: set[str] = set()
        #: lockstep: the engine reads the inbox itself (:meth:`poll`) instead of waiting
        self.polls = False
        self.lockstep = True
        self._fans: dict[str, object] = {}  # topic -> StampMap: stamp -> (inbox publishers, recorded?)
        self._in_pubs: dict[tuple[str, str], zenoh.Publisher] = {}
        self._inbox = None
        self._queue: queue.SimpleQueue | None = None
        self._in_prefixes: list[str] = []
        self._closed = threading.Event()
        self._waker: threading.Thread | None = None
        self._batch: list = []  # recorded samples not yet sent: [topic, stamp, bytes]
        self._batch_pub = None
        self._batch_lock = threading.Lock()
        if shm:
            import zenoh.shm as zshm

            self.shm_provider = zshm.ShmProvider.default_backend(8 << 20)
            self._policy = zshm.BlockOn(zshm.GarbageCollect())

    def attach(self, engine) -> None:
        super().attach(engine)
        self.lockstep = engine.mode != "realtime"
        topics = set(engine.by_topic) | {"run/events"}
        for tp in sorted(topics):
            self.subs.append(
                self.session.declare_subscriber(
                    key(self.run_id, tp), self._callback(tp), allowed_origin=zenoh.Locality.REMOTE
                )
            )
        self._local = {r.node.name for r in engine.runners}
        if engine.runners and self.recorder_remote:
            self._batch_pub = self.session.declare_publisher(
                key(self.run_id, f"_rec/_batch/{sorted(self._local)[0]}"),
                encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM, congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.DATA_HIGH)
        if self.lockstep and engine.runners:
            names = sorted(self._local)
            self._in_prefixes = sorted((key(self.run_id, f"_in/{n}/") for n in names), key=len, reverse=True)
            self._declare_inboxes(names)
        outs = set()
        for r in engine.runners:
            outs |= set(r.spec.outputs) | set(r.spec.sporadic) | {f"node/{r.node.name}/status"}
        for tp in sorted(outs):
            self.declare_publisher(tp)
        if self.lockstep:
            for r in engine.runners:
                for tp in r.spec.outputs:
                    self._fans[tp] = self._fan_map(tp)

    # -- lockstep inbox ----------------------------------------------------------------------
    def _inbox_key(self, node: str) -> str:
        return key(self.run_id, f"_in/{node}/**")

    def _declare_inboxes(self, names: list[str]) -> None:
        """Subscribe to the lockstep inboxes of this process's nodes (read by :meth:`poll`)."""
        if len(names) == 1:
            # origin ANY: the wake-up samples of this process reach it too
            self._inbox = self.session.declare_subscriber(self._inbox_key(names[0]), zenoh.handlers.FifoChannel(1 << 20))
        else:
            self._queue = queue.SimpleQueue()
            for n in names:
                self.subs.append(self.session.declare_subscriber(self._inbox_key(n), self._queue.put))
        self._wake_key = key(self.run_id, f"_in/{names[0]}/_wake")
        self.polls = True
        self._waker = threading.Thread(target=self._wake_loop, name="barlift-wake", daemon=True)
        self._waker.start()

    def _wake_loop(self) -> None:
        # a blocked poll returns at least every 0.1 s (abort checks, signals, status)
        while not self._closed.wait(0.1):
            self.wake()

    def wake(self) -> None:
        """Make a blocked :meth:`poll` return (any thread)."""
        try:
            self.session.put(self._wake_key, b"")
        except Exception:  # noqa: BLE001 - the session may be closing
            pass

    def poll(self, timeout: float) -> None:
        """Block until inbox samples arrive (at most ~0.1 s), deliver them all to the engine."""
        if self._queue is not None:
            try:
                smp = self._queue.get(timeout=timeout)
            except queue.Empty:
                return
            self._take(smp)
            while True:
                try:
                    smp = self._queue.get_nowait()
                except queue.Empty:
                    return
                self._take(smp)
        inbox = self._inbox
        self._take(inbox.recv())
        while (smp := inbox.try_recv()) is not None:
            self._take(smp)

    def _take(self, smp) -> None:
        try:
            k = str(smp.key_expr)
            for pre in self._in_prefixes:  # "barlift/<run>/_in/<node>/" of each local node
                if k.startswith(pre):
                    topic = k[len(pre):]
                    break
            else:
                return
            if topic == "_wake":
                return
            self.engine.deliver(topic, codec.unpack_stamp(smp.attachment), smp.payload.to_bytes())
        except Exception:  # noqa: BLE001 - a bad sample must never stop the engine
            pass

    def _in_pub(self, node: str, topic: str):
        pub = self._in_pubs.get((node, topic))
        if pub is None:
            pub = self._in_pubs[(node, topic)] = self.session.declare_publisher(
                key(self.run_id, f"_in/{node}/{topic}"),
                encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM,
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.DATA_HIGH,
                express=True,
            )
        return pub

    # -- recorder batches ------------------------------------------------------------------
    def _record(self, topic: str, stamp: int, data: bytes) -> None:
        with self._batch_lock:
            self._batch.append((topic, stamp, data))
            full = len(self._batch) >= 64
        if full:
            self.flush()

    def flush(self) -> None:
        """Send the recorded samples not yet sent (called with each status, by the worker's
        heartbeat thread — so a node stuck in its step does not hold back what its process
        recorded before — and at the end). Batches leave in the order they were filled."""
        with self._batch_lock:
            batch, self._batch = self._batch, []
            if batch and self._batch_pub is not None:
                self._batch_pub.put(_MSGPACK.encode(batch))

    def _fan_map(self, topic: str):
        """Where a periodic sample goes (lockstep), from the plan's users of its stamp
        (:meth:`Plan.stamp_map`): stamp -> (the inbox publishers of the users in other
        processes, recorded by the remote recorder?)."""
        local, rec_remote, in_pub = self._local, self.recorder_remote, self._in_pub

        def fan(users: tuple[str, ...], rec: bool) -> tuple:
            return tuple(in_pub(n, topic) for n in users if n not in local), rec_remote and rec

        return self.engine.plan.stamp_map(topic, fan)

    def declare_publisher(self, topic: str):
        if topic not in self.pubs:
            self.pubs[topic] = self.session.declare_publisher(
                key(self.run_id, topic),
                encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM,
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.DATA_HIGH,
                express=True,
            )
        return self.pubs[topic]

    def _callback(self, topic: str):
        deliver = self.engine.deliver

        def cb(sample: zenoh.Sample) -> None:
            try:
                stamp = codec.unpack_stamp(sample.attachment)
                deliver(topic, stamp, sample.payload.to_bytes())
            except Exception:  # noqa: BLE001 - a bad sample must never kill the Zenoh thread
                pass

        return cb

    def _put(self, pub, data: bytes, att: bytes) -> None:
        if self.shm_provider is not None:
            buf = self.shm_provider.alloc(len(data), policy=self._policy)
            buf[0 : len(data)] = data
            pub.put(buf, attachment=att)
        else:
            pub.put(data, attachment=att)

    def publish(self, topic, stamp, msg, periodic):
        data = codec.encode(msg)
        self.engine.deliver(topic, stamp, data)
        if self.remote_needed is not None and not self.remote_needed(topic):
            return
        att = codec.pack_stamp(stamp)
        if periodic and self.lockstep:
            fan = self._fans.get(topic)
            if fan is None:
                fan = self._fans[topic] = self._fan_map(topic)
            pubs, rec = fan(stamp)
            for pub in pubs:
                self._put(pub, data, att)
            if rec:
                self._record(topic, stamp, data)
            return
        # realtime (every sample to every consumer, each keeps the latest), or sporadic
        pub = self.pubs.get(topic) or self.declare_publisher(topic)
        self._put(pub, data, att)
        if periodic and self.recorder_remote and self.engine.plan.stamp_map(topic, recorded)(stamp):
            self._record(topic, stamp, data)

    def close(self) -> None:
        self.flush()
        self._closed.set()
        if self._waker is not None:
            self._waker.join(1.0)
        for s in self.subs + ([self._inbox] if self._inbox is not None else []):
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001
                pass
        pubs = list(self.pubs.values()) + list(self.rec_pubs.values()) + list(self._in_pubs.values())
        for p in pubs + ([self._batch_pub] if self._batch_pub is not None else []):
            try:
                p.undeclare()
            except Exception:  # noqa: BLE001
                pass


class Barrier:
    """All-to-all hello among the processes of a run (see module docstring)."""

    def __init__(self, session: zenoh.Session, run_id: str, me: str, everyone: list[str]):
        self.session = session
        self.run_id = run_id
        self.me = me
        self.everyone = set(everyone)
        self.heard: dict[str, set[str]] = {}
        self.lock = threading.Condition()
        self.sub = session.declare_subscriber(key(run_id, "_ctl/hello/*"), self._on_hello)
        # never dropped (the last hello must reach everyone: :meth:`wait`)
        self.pub = session.declare_publisher(key(run_id, f"_ctl/hello/{me}"),
                                             congestion_control=zenoh.CongestionControl.BLOCK)

    def _on_hello(self, sample: zenoh.Sample) -> None:
        try:
            who = str(sample.key_expr).rsplit("/", 1)[-1]
            heard = set(_JSON.decode(sample.payload.to_bytes()))
        except Exception:  # noqa: BLE001
            return
        with self.lock:
            self.heard[who] = heard
            self.lock.notify_all()

    def complete(self) -> bool:
        """Every process has heard from every other (as far as this process knows)."""
        with self.lock:
            mine = set(self.heard) | {self.me}
            if not self.everyone <= mine:
                return False
            return all(self.everyone <= (self.heard.get(p, set()) | {p}) for p in self.everyone if p != self.me)

    #: s between repeats of an unchanged hello
    PERIOD = 0.05

    def wait(self, timeout: float, abort=None) -> None:
        """Until every process has heard every other (:meth:`complete`). The hello goes out when
        the set heard from grows and every :attr:`PERIOD` otherwise — not at every hello
        received: with every process answering every hello at once, n processes kept each other
        busy (about 30 % of a core each on 10 processes) and slowed the start they waited for."""
        deadline = time.monotonic() + timeout
        sent = None
        next_put = 0.0
        while True:
            with self.lock:
                heard = sorted(set(self.heard) | {self.me})
            now = time.monotonic()
            if heard != sent or now >= next_put:
                self.pub.put(_JSON.encode(heard))
                sent, next_put = heard, now + self.PERIOD
            if self.complete():
                # Complete here means every other process reported hearing from everyone, us
                # included: our hellos already reach each of them, so one more hello with the
                # whole set (which the last one sent may lack: it grew since) tells them all
                # that we heard everyone (a put is reliable on a link that is up).
                with self.lock:
                    heard = sorted(set(self.heard) | {self.me})
                self.pub.put(_JSON.encode(heard))
                return
            if abort is not None and abort():
                raise RuntimeError("aborted while waiting for the other processes")
            if time.monotonic() > deadline:
                missing = sorted(self.everyone - set(self.heard) - {self.me})
                raise TimeoutError(f"start barrier: no contact with {missing or 'all peers both ways'} after {timeout} s")
            with self.lock:
                self.lock.wait(max(0.001, next_put - time.monotonic()))

    def close(self) -> None:
        self.sub.undeclare()
        self.pub.undeclare()
