"""Zenoh transport for :class:`barlift.bus.engine.ProcessEngine`, liveliness, start barrier.

Keys: data ``barlift/<run>/<topic>``; control ``barlift/<run>/_ctl/<what>``; liveliness
``barlift/<run>/_alive/<node>``. Each sample carries its stamp (base ticks, 8 bytes) as the
Zenoh attachment, so a receiver drops samples no local node needs without decoding them.
Samples published by this process reach its own nodes in memory (subscribers accept remote
samples only), so a topic costs one Zenoh hop per consuming process and nothing locally. A
periodic sample goes on its data key only if a node of another process uses its stamp, and on
``_rec/<topic>`` only if the recorder (in the launcher's process) records it: the recorder never
receives the 1 kHz samples it decimates away, and no process is flooded with stamps it drops.

Start barrier (:class:`Barrier`): every process repeats ``_ctl/hello/<proc>`` with the list of
processes it has heard from. Hearing A's hello proves A's session knows this session's
subscriptions (declarations travel before data on the same link, and all data subscribers are
declared before the hello subscriber), so once every process has heard every other, every
data route exists and no t = 0 sample can be lost.
"""

from __future__ import annotations

import threading
import time

import msgspec
import zenoh

from . import codec
from .engine import Transport, needed
from .session import key

_JSON = msgspec.json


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
        #: ``_rec/<topic>`` so that the recorder receives only what it records
        self.recorder_remote = recorder_remote
        self._local: set[str] = set()
        if shm:
            import zenoh.shm as zshm

            self.shm_provider = zshm.ShmProvider.default_backend(8 << 20)
            self._policy = zshm.BlockOn(zshm.GarbageCollect())

    def attach(self, engine) -> None:
        super().attach(engine)
        topics = set(engine.by_topic) | {"run/events"}
        for tp in sorted(topics):
            self.subs.append(
                self.session.declare_subscriber(
                    key(self.run_id, tp), self._callback(tp), allowed_origin=zenoh.Locality.REMOTE
                )
            )
        self._local = {r.node.name for r in engine.runners}
        outs = set()
        for r in engine.runners:
            outs |= set(r.spec.outputs) | set(r.spec.sporadic) | {f"node/{r.node.name}/status"}
        for tp in sorted(outs):
            self.declare_publisher(tp)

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

    def _remote_consumer_needs(self, topic: str, stamp: int) -> bool:
        """Does a node of another process use this sample (lockstep needed-stamp rule)?"""
        plan = self.engine.plan
        prod = plan.producers.get(topic)
        if prod is None:
            return True
        pp = prod[1]
        return any(n not in self._local and needed(stamp, pp, pc) for n, pc in plan.consumers.get(topic, ()))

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
        realtime = self.engine.mode == "realtime"
        if not periodic or realtime or self._remote_consumer_needs(topic, stamp):
            pub = self.pubs.get(topic) or self.declare_publisher(topic)
            self._put(pub, data, att)
        if periodic and self.recorder_remote:
            plan = self.engine.plan
            rp = plan.record.get(topic)
            if rp is not None and needed(stamp, plan.producers[topic][1], rp):
                pub = self.rec_pubs.get(topic)
                if pub is None:
                    pub = self.rec_pubs[topic] = self.session.declare_publisher(
                        key(self.run_id, f"_rec/{topic}"), encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM,
                        congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.DATA_HIGH,
                    )
                self._put(pub, data, att)

    def close(self) -> None:
        for s in self.subs:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001
                pass
        for p in list(self.pubs.values()) + list(self.rec_pubs.values()):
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
        self.pub = session.declare_publisher(key(run_id, f"_ctl/hello/{me}"))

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

    def wait(self, timeout: float, abort=None) -> None:
        deadline = time.monotonic() + timeout
        while True:
            with self.lock:
                heard = sorted(set(self.heard) | {self.me})
            self.pub.put(_JSON.encode(heard))
            if self.complete():
                # a few more rounds so that everyone else sees us complete too
                for _ in range(3):
                    time.sleep(0.02)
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
                self.lock.wait(0.05)

    def close(self) -> None:
        self.sub.undeclare()
        self.pub.undeclare()
