"""Timing engines: lockstep and realtime execution of nodes over a transport (DESIGN §4).

Lockstep rule. Every period is an integer number of base ticks. A node publishes its outputs
for t = 0 from its initial state. To advance from t to t + P_n it takes, for each input, the
producer's sample stamped s(t) = ⌊t / P_p⌋·P_p (the largest multiple of the producer's period
<= t), then publishes its outputs stamped t + P_n. Each edge therefore delays by at most one
producer period and the result depends only on the scenario and seed, never on scheduling.
There is no coordinator in the step loop: each node keeps, per input, the samples keyed by
stamp and waits only for the one it needs; a producer publishes a stamp only if some consumer
(or the recorder) will ever need it — stamp s of a topic of period P_p is needed by a consumer
of period P_c iff a multiple of P_c lies in [s, s + P_p) (:func:`needed`). That rule is applied
to a topic's users in one place, :meth:`Plan.stamp_users`; publishing, the routing between
processes and the recorder's selection all read it through :meth:`Plan.stamp_map`, and a
consumer's buffer through :func:`takes`.

Realtime rule. Each node steps on the wall clock at its period with the latest sample of each
input; input ages (sim time of the step minus the sample's stamp) and deadline misses are
measured and published in ``node/NAME/status``.

:class:`ProcessEngine` runs the nodes of one process (all of them with ``--inproc``) in a single
thread; a :class:`Transport` carries their messages (:class:`LocalTransport` in memory, or
:class:`barlift.bus.zenoh_transport.ZenohTransport`).
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass, field

from . import codec
from .messages import NodeStatus, RunEvent
from .node import Node
from .schedule import Schedule, build_schedule

_encode = codec.raw_encoder()


def ticks_of(seconds: float, tick: float, what: str) -> int:
    """Seconds -> integer ticks; raises ValueError naming ``what`` if not a multiple."""
    n = seconds / tick
    r = round(n)
    if r < 1 or abs(n - r) > 1e-6 * max(1.0, n):
        raise ValueError(f"{what}: {seconds} s is not a positive integer multiple of the tick {tick} s")
    return r


def stamp_for(t: int, period: int) -> int:
    """Stamp (ticks) of the producer sample a step starting at ``t`` uses."""
    return (t // period) * period


def needed(s: int, p_prod: int, p_cons: int) -> bool:
    """Is the sample stamped ``s`` of a producer of period ``p_prod`` ever used by a consumer
    of period ``p_cons``?  (a multiple of p_cons in [s, s + p_prod))"""
    return -(-s // p_cons) * p_cons < s + p_prod


def takes(s: int, p_prod: int, p_cons: int, t: int) -> bool:
    """Will a consumer of period ``p_cons`` whose next step starts at ``t`` still take the
    sample stamped ``s`` of a producer of period ``p_prod``? (:func:`needed`, and not older
    than the sample that step uses)"""
    return needed(s, p_prod, p_cons) and s >= (t // p_prod) * p_prod


@dataclass
class NodeSpec:
    """Ports and period of a node, as the plan sees them."""

    name: str
    period: int
    inputs: dict[str, type]
    outputs: dict[str, type]
    output_periods: dict[str, int]
    sporadic: dict[str, type]

    def topic_period(self, topic: str) -> int:
        return self.output_periods.get(topic, self.period)


@dataclass
class Plan:
    """The node graph of a run: who produces each topic at which period, who consumes it."""

    tick: float
    end: int
    nodes: dict[str, NodeSpec]
    producers: dict[str, tuple[str, int]] = field(default_factory=dict)
    consumers: dict[str, list[tuple[str, int]]] = field(default_factory=dict)
    #: topic -> recorder period in ticks (the recorder is a consumer of every topic it records)
    record: dict[str, int] = field(default_factory=dict)
    #: (topic, view) -> :class:`StampMap` (:meth:`stamp_map`, built on first use)
    _need: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def build(cls, nodes: dict[str, Node], periods: dict[str, float], tick: float, duration: float) -> Plan:
        specs = {}
        for name, node in nodes.items():
            p = ticks_of(periods[name], tick, f"nodes.{name}.period")
            ops = {}
            for topic, sec in node.output_periods.items():
                po = ticks_of(sec, tick, f"nodes.{name}: period of output {topic}")
                if po % p:
                    raise ValueError(f"nodes.{name}: period of output {topic} must be a multiple of the node period")
                ops[topic] = po
            specs[name] = NodeSpec(name, p, dict(node.inputs), dict(node.outputs), ops, dict(node.sporadic))
        plan = cls(tick=tick, end=int(round(duration / tick)), nodes=specs)
        for name, sp in specs.items():
            for topic in sp.outputs:
                if topic in plan.producers:
                    raise ValueError(f"topic {topic!r} is produced by two nodes: {plan.producers[topic][0]} and {name}")
                plan.producers[topic] = (name, sp.topic_period(topic))
        for name, sp in specs.items():
            for topic in sp.inputs:
                plan.consumers.setdefault(topic, []).append((name, sp.period))
        return plan

    def set_recording(self, period: float, periods: dict[str, float], exclude: list[str]) -> None:
        """Record every produced topic at most every ``period`` s (0 = every sample), with
        per-topic-glob overrides; ``exclude`` globs are not recorded."""
        from fnmatch import fnmatch

        self.record = {}
        self._need = {}
        for topic, (_, pp) in self.producers.items():
            if any(fnmatch(topic, g) for g in exclude):
                continue
            sec = period
            for g, v in periods.items():
                if fnmatch(topic, g):
                    sec = v
            self.record[topic] = max(pp, int(round(sec / self.tick)) if sec > 0 else pp)

    def stamp_users(self, topic: str, s: int) -> tuple[tuple[str, ...], bool]:
        """THE needed-stamp rule of a run: who uses the sample of ``topic`` stamped ``s`` —
        (the consumer nodes whose steps take it, does the recorder keep it?), :func:`needed`
        for each of them. Everything that decides whether a stamp is published, sent to a
        process or recorded asks this, through :meth:`stamp_map` (which tabulates it)."""
        pp = self.producers[topic][1]
        users = tuple(n for n, pc in self.consumers.get(topic, ()) if needed(s, pp, pc))
        rp = self.record.get(topic)
        return users, rp is not None and needed(s, pp, rp)

    def stamp_map(self, topic: str, view=None) -> StampMap:
        """``view(*stamp_users(topic, s))`` as a :class:`StampMap` of the stamp ``s``; ``view``
        defaults to :func:`used` (is the stamp used at all, by a consumer or the recorder).
        Cached per (topic, view); build maps after :meth:`set_recording`."""
        view = view or used
        m = self._need.get((topic, view))
        if m is None:
            m = self._need[topic, view] = StampMap(self, topic, view)
        return m

    def topic_needed(self, topic: str, s: int) -> bool:
        """Will some consumer (or the recorder) ever use the sample of ``topic`` stamped ``s``?"""
        return self.stamp_map(topic)(s)


def used(users: tuple[str, ...], recorded: bool) -> bool:
    """A view of :meth:`Plan.stamp_users`: is the stamp used by a consumer or the recorder?"""
    return bool(users) or recorded


def recorded(users: tuple[str, ...], recorded: bool) -> bool:
    """A view of :meth:`Plan.stamp_users`: does the recorder keep the stamp?"""
    return recorded


class StampMap:
    """``view(*plan.stamp_users(topic, s))`` for any stamp ``s`` (ticks), tabulated: for stamps
    that are multiples of the producer period pp it depends only on s mod L, L = lcm(pp, every
    consumer period, the record period), so it is computed once over [0, L) in steps of pp
    (unless L / pp > 65536); other stamps are evaluated directly. ``m(s)`` is the lookup."""

    __slots__ = ("L", "pp", "table", "_direct")

    def __init__(self, plan: Plan, topic: str, view):
        pp = plan.producers[topic][1]
        pcs = {pc for _, pc in plan.consumers.get(topic, ())}
        if topic in plan.record:
            pcs.add(plan.record[topic])
        L = math.lcm(pp, *pcs)
        self.L, self.pp = L, pp
        self._direct = lambda s: view(*plan.stamp_users(topic, s))
        self.table = None if L // pp > 1 << 16 else tuple(self._direct(k * pp) for k in range(L // pp))

    def __call__(self, s: int):
        tbl = self.table
        if tbl is not None and s % self.pp == 0:
            return tbl[(s % self.L) // self.pp]
        return self._direct(s)


class Transport:
    """Carries messages between the nodes of a process and the rest of the run."""

    def attach(self, engine: ProcessEngine) -> None:
        self.engine = engine

    def publish(self, topic: str, stamp: int, msg, periodic: bool) -> None:
        raise NotImplementedError

    def publisher(self, topic: str):
        """``callable(stamp, msg)`` that publishes a periodic output of ``topic`` (a stamp some
        consumer or the recorder uses): :meth:`publish`, looked up at each call (a transport
        may be wrapped after the engine was built). Called by the engine after :meth:`attach`."""
        return lambda stamp, msg: self.publish(topic, stamp, msg, True)

    def close(self) -> None:
        pass


class LocalTransport(Transport):
    """In-memory bus: same semantics as Zenoh (encode → decode, validation, drop and count)."""

    def __init__(self, sink=None, selected=None, selected_many=None):
        #: optional callable(topic, stamp, data_bytes) — the recorder
        self.sink = sink
        #: optional: the same recorder without its own selection (``put_selected``), for the
        #: samples :meth:`publisher` already found recorded by the same rule
        self.selected = selected
        #: optional: ``selected`` of a list of (topic, stamp, data) at once (``put_selected_many``:
        #: a closed process hands its recorded samples over in batches)
        self.selected_many = selected_many

    def publish(self, topic, stamp, msg, periodic):
        data = codec.encode(msg)
        self.engine.deliver(topic, stamp, data)
        if self.sink is not None:
            self.sink(topic, stamp, data)

    def publisher(self, topic: str):
        """Lockstep: :meth:`publish` of a periodic output unrolled for ``topic`` (the hot path
        of an in-process run) — encode, :meth:`ProcessEngine._deliver_lockstep` over the
        topic's route, and the recorder only for the stamps it keeps (``Plan.stamp_map(topic,
        recorded)``, the rule its own filter applies). The same calls in the same order as
        :meth:`publish`, without the ones that would return at once. A subclass that overrides
        :meth:`publish`, a realtime run or a sink set after the engine was built: :meth:`publish`."""
        eng = self.engine
        if type(self).publish is not LocalTransport.publish or eng.mode == "realtime" or topic == "run/events":
            return super().publisher(topic)
        encode = codec.encode
        route = eng._routes.get(topic)
        deliver = eng._deliver_lockstep
        sink = self.sink
        put = self.selected or sink
        rec = eng.plan.stamp_map(topic, recorded) if sink is not None and topic in eng.plan.record else None
        tbl, L, pp = (rec.table, rec.L, rec.pp) if rec is not None else (None, 1, 1)

        def publish(stamp, msg):
            if self.sink is not sink:  # replaced since: the general path
                self.publish(topic, stamp, msg, True)
                return
            data = encode(msg)
            if route:
                deliver(topic, stamp, data, route)
            if rec is not None and (tbl[(stamp % L) // pp] if tbl is not None and not stamp % pp else rec(stamp)):
                put(topic, stamp, data)

        return publish


class Runner:
    """One node inside a :class:`ProcessEngine`.

    Lockstep bookkeeping: ``need[topic]`` is the stamp of each input the next step takes
    (:func:`stamp_for` of the current ``t``) and ``nmiss`` how many of them have not arrived;
    :meth:`ProcessEngine.deliver` decrements it, :meth:`prune` (at the start and after each step)
    recounts it, so the scheduler tests readiness in O(1)."""

    def __init__(self, node: Node, plan: Plan, engine: ProcessEngine):
        self.node = node
        self.spec = plan.nodes[node.name]
        self.plan = plan
        self.engine = engine
        self.P = self.spec.period
        self.t = 0  # stamp of the last outputs produced (ticks)
        self.end = plan.end
        self.started = False
        self.done = False
        # input topic -> producer period (None: no producer)
        self.in_periods = {tp: plan.producers[tp][1] if tp in plan.producers else None for tp in self.spec.inputs}
        self.buf: dict[str, dict[int, object]] = {tp: {} for tp in self.spec.inputs}
        self.latest: dict[str, object] = {}
        self.dropped: dict[str, int] = {}
        self.steps = 0
        self.wall_total = 0.0
        self.wall_max = 0.0
        self.misses = 0
        self.overruns = 0
        #: perf_counter() when the running ``node.step`` call began (None between steps)
        self.step_started: float | None = None
        self.age_max: dict[str, float] = {}
        node.mode = engine.mode
        # precomputed port lists (hot path)
        self._ins = [(tp, pp, self.buf[tp]) for tp, pp in self.in_periods.items() if pp is not None]
        self._gather = [(tp, None if pp is None else self.buf[tp]) for tp, pp in self.in_periods.items()]
        #: (topic, output period, is a stamp used: Plan.stamp_map, its publisher) per output;
        #: the publishers are the transport's (:meth:`bind`)
        self._outs = [(tp, self.spec.topic_period(tp), plan.stamp_map(tp), None) for tp in self.spec.outputs]
        self._spor = frozenset(tp for tp in self.spec.sporadic if tp != "run/events")
        self.need: dict[str, int] = {tp: 0 for tp, _, _ in self._ins}
        self.nmiss = 0
        self._prunes = 0
        #: closed process (:meth:`ProcessEngine._run_closed`): (topic, its ring or None, topic
        #: period, ring size) per input, and ``_csched`` the outputs per stamp; None otherwise
        self._cgather: list | None = None
        self._csched: tuple[int, list] | None = None
        self.prune()

    def bind(self, transport: Transport) -> None:
        """Take each output's publisher from the transport (attached to the engine); lockstep:
        tabulate what each step publishes (:meth:`_lockstep_schedule`)."""
        self._outs = [(tp, po, used, transport.publisher(tp)) for tp, po, used, _ in self._outs]
        self._sched = None if self.engine.mode == "realtime" else self._lockstep_schedule()

    def _lockstep_schedule(self) -> tuple[int, list] | None:
        """(K, entries): in lockstep the outputs a step publishes depend only on its stamp
        t = k P modulo L, the common period of the outputs' stamp maps (:meth:`Plan.stamp_map`):
        entry k mod K (K = L / P) lists (topic, publisher) of the outputs due at that stamp (a
        multiple of their own period), the publisher None for a stamp no one uses — what
        :meth:`_publish` evaluates per output otherwise. None if K > 4096."""
        P = self.P
        L = P
        for _, po, used, _ in self._outs:
            L = math.lcm(L, po, used.L)
        K = L // P
        if K > 4096:
            return None
        entries = []
        for k in range(K):
            s = k * P
            entries.append(tuple((tp, pub if used(s) else None) for tp, po, used, pub in self._outs if not s % po))
        return K, entries

    # -- lockstep ------------------------------------------------------------------------
    def wants(self, topic: str, s: int) -> bool:
        """Does the next step take this sample? Realtime: every sample of an input, also of
        one no node produces (commands of tools, e.g. ``controller/command``); lockstep: only
        the stamps of a producer it will take (a run is then a function of scenario and seed)."""
        if topic not in self.in_periods:
            return False
        if self.engine.mode == "realtime":
            return True
        pp = self.in_periods[topic]
        if pp is None:
            return False
        return takes(s, pp, self.P, self.t)

    def missing(self) -> list[tuple[str, int]]:
        """Inputs (topic, stamp) the next lockstep step still waits for (none in a closed
        process: its steps come in an order that has every input there)."""
        if self._cgather is not None:
            return []
        return [(tp, stamp_for(self.t, pp)) for tp, pp, b in self._ins if stamp_for(self.t, pp) not in b]

    def ready(self) -> bool:
        return self.nmiss == 0

    def gather_lockstep(self) -> dict:
        need = self.need
        return {tp: None if b is None else b[need[tp]] for tp, b in self._gather}

    def prune(self) -> None:
        """Drop the samples no later step can use and recount what the next step waits for.

        The samples kept are stamped >= the stamp the last step used (``need`` before this
        call), multiples of the producer period: those below the new ``need`` are popped by
        stamp, in O(1) per step however many later samples a producer that runs ahead (one
        with no inputs, multi-process) has already delivered."""
        t, need = self.t, self.need
        n = 0
        for tp, pp, b in self._ins:
            keep = (t // pp) * pp
            old = need[tp]
            if old != keep:  # (t only grows: old < keep)
                need[tp] = keep
                if b:
                    if keep - old == pp:
                        b.pop(old, None)
                    else:
                        for s in range(old, keep, pp):
                            b.pop(s, None)
            if keep not in b:
                n += 1
        self.nmiss = n
        self._prunes += 1
        if not self._prunes & 4095:  # now and then: stray stamps off the grid (foreign publishers)
            for tp, _, b in self._ins:
                keep = need[tp]
                for s in [s for s in b if s < keep]:
                    del b[s]

    # -- closed process (ProcessEngine._run_closed) ----------------------------------------
    def close_over(self, rings: dict[str, list], depth: dict[str, int], record) -> None:
        """Switch to the closed process's data path: inputs read from the topics' ``rings``
        (``depth[topic]`` slots, slot ⌊s / pp⌋ mod depth holding (s, sample)), outputs written
        to them and, for the stamps the recorder keeps, ``record((topic, stamp, data))`` (None:
        no recorder). The samples already delivered (stamp 0) move to the rings."""
        plan = self.plan
        self._record = record
        self._cgather = []
        for tp, pp in self.in_periods.items():
            ring = rings.get(tp) if pp is not None else None
            self._cgather.append((tp, ring, pp, depth.get(tp, 1)))
            if ring is not None:
                for s, m in self.buf[tp].items():
                    ring[(s // pp) % depth[tp]] = (s, m)
                self.buf[tp].clear()
        K, entries = self._sched
        csched = []
        for k in range(K):
            s = k * self.P
            row = []
            for tp, pub in entries[k]:
                if pub is None:  # a stamp no one uses
                    row.append((tp, None, 1, 1, None, False))
                    continue
                users, rec = plan.stamp_users(tp, s)
                ring = rings.get(tp) if users else None
                row.append((tp, ring, plan.producers[tp][1], depth.get(tp, 1),
                            codec.raw_decoder(tp) if ring is not None else None, rec and record is not None))
            csched.append(tuple(row))
        self._csched = (K, csched)
        self._publish = self._publish_closed

    def gather_closed(self) -> dict:
        """The next step's inputs, from the rings (:meth:`close_over`)."""
        t = self.t
        inputs = {}
        for tp, ring, pp, R in self._cgather:
            if ring is None:
                inputs[tp] = None
                continue
            s = t - t % pp
            e = ring[(s // pp) % R]
            if e[0] != s:
                raise self._lost(tp, s)
            inputs[tp] = e[1]
        return inputs

    def _lost(self, topic: str, stamp: int) -> RuntimeError:
        """The error of a closed process's step whose input sample is not in its ring: it was
        dropped (malformed: it did not decode as its topic's type)."""
        n = self.dropped.get(topic, 0)
        return RuntimeError(f"node {self.node.name} takes {topic} @ {stamp * self.plan.tick:.3f} s, which "
                            f"{self.plan.producers[topic][0]} published but was dropped as malformed "
                            f"({n} sample(s) of {topic} dropped)")

    def _publish_closed(self, outs: dict, stamp: int, prev: int | None = None) -> None:
        """:meth:`_publish` of a closed process (lockstep: ``prev`` is ``stamp - P``): each output
        due and used is encoded, decoded once into its topic's ring if a consumer takes that
        stamp (the in-process bus's encode -> decode, as :class:`LocalTransport`), and handed
        to the recorder if it keeps that stamp. A sample that does not decode is dropped and
        counted at its consumers (whose step then fails naming it: :meth:`_lost`)."""
        node = self.node
        if node._events:
            for ev in node.take_events():
                self.engine.publish_event(ev, stamp)
        K, rows = self._csched
        for topic, ring, pp, R, dec, rec in rows[(stamp // self.P) % K]:
            msg = outs.get(topic)
            if msg is None:
                if topic not in outs:
                    raise self._missing(topic, stamp)
                continue
            if dec is None and not rec:
                continue
            data = _encode(msg)
            if ring is not None:
                try:
                    ring[(stamp // pp) % R] = (stamp, dec(data))
                except codec.DECODE_ERRORS:
                    for r in self.engine.by_topic.get(topic, ()):
                        r.dropped[topic] = r.dropped.get(topic, 0) + 1
            if rec:
                self._record((topic, stamp, data))
        if self._spor:
            self._publish_sporadic(outs, stamp)

    # -- realtime ------------------------------------------------------------------------
    def gather_realtime(self, now: float) -> dict:
        """The latest sample of each input, and its age: ``now`` (s, the run's wall-clock time
        since t0, when the step reads its inputs) minus the sample's stamp. A sample is
        published no earlier than its stamp's wall time and read after it was published, so
        an age is > 0 (by the delivery time at least); inf when nothing has arrived."""
        inputs, ages = {}, {}
        for tp in self.spec.inputs:
            m = self.latest.get(tp)
            inputs[tp] = m
            age = math.inf if m is None else max(0.0, now - m.t)
            ages[tp] = age
            if m is not None:
                self.age_max[tp] = max(self.age_max.get(tp, 0.0), age)
        self.node.input_age = ages
        return inputs

    # -- stepping ------------------------------------------------------------------------
    def _publish(self, outs: dict, stamp: int, prev: int | None = None) -> None:
        """Publish the outputs stamped ``stamp``; an output of its own period po goes out when
        ``stamp`` is a multiple of po, or (a realtime step over several periods from ``prev``)
        when the step crossed one."""
        eng = self.engine
        node = self.node
        if node._events:
            for ev in node.take_events():
                eng.publish_event(ev, stamp)
        sched = self._sched
        if sched is not None:  # lockstep (prev is None or stamp - P): the tabulated outputs
            for topic, pub in sched[1][(stamp // self.P) % sched[0]]:
                msg = outs.get(topic)
                if msg is None:
                    if topic not in outs:
                        raise self._missing(topic, stamp)
                    continue
                if pub is not None:
                    pub(stamp, msg)
            self._publish_sporadic(outs, stamp)
            return
        realtime = eng.mode == "realtime"
        for topic, po, used, pub in self._outs:
            if stamp % po and (prev is None or stamp // po == prev // po):
                continue
            msg = outs.get(topic)
            if msg is None:
                # required at its own stamps; a realtime step that only crossed one (it integrated
                # several periods) may leave a decimated output out (the node decides on its stamp)
                if topic not in outs and not stamp % po:
                    raise self._missing(topic, stamp)
                continue  # ``{topic: None}``: nothing to publish yet (consumers wait, as for a missing producer)
            if realtime or used(stamp):
                pub(stamp, msg)
        self._publish_sporadic(outs, stamp)

    def _missing(self, topic: str, stamp: int) -> RuntimeError:
        """The error of a step whose outputs lack ``topic``, due at ``stamp``."""
        return RuntimeError(f"node {self.node.name} did not produce its output {topic} at t = {stamp * self.plan.tick}")

    def _publish_sporadic(self, outs: dict, stamp: int) -> None:
        spor = self._spor
        if spor:
            publish = self.engine.transport.publish
            for topic, msg in outs.items():
                if topic in spor:
                    publish(topic, stamp, msg, False)

    def start(self) -> None:
        n = self.node
        n.t_out, n.k_out = 0.0, 0
        self.step_started = time.perf_counter()  # initial() counts as the first step (watchdog)
        outs = n.initial()
        self.step_started = None
        self._publish(outs, 0)
        self.started = True
        if self.t + self.P > self.end:
            self.done = True

    def step(self, inputs: dict, periods: int = 1) -> None:
        """One step of the node from ``t`` over ``periods`` of its periods (more than one only
        in realtime, for a node released late: see :meth:`ProcessEngine._run_realtime`)."""
        n = self.node
        P = self.P
        tick = self.plan.tick
        t_prev = self.t
        t_next = t_prev + P * periods
        n.t_out = t_next * tick
        n.k_out = t_next // P
        w0 = self.step_started = time.perf_counter()
        outs = n.step(t_prev * tick, P * periods * tick, inputs)
        self.step_started = None
        if self.engine.abort_reason is not None:  # aborted while inside the step (a hung node the
            raise Abort(self.engine.abort_reason)  # run was stopped for): its outputs are not the run's
        w = time.perf_counter() - w0
        self.wall_total += w
        if w > self.wall_max:
            self.wall_max = w
        self.steps += 1
        self.t = t_next
        self._publish(outs, t_next, t_prev)
        if t_next + P > self.end:
            self.done = True

    def status(self) -> NodeStatus:
        tick = self.plan.tick
        return NodeStatus(
            t=self.t * tick,
            k=self.t // self.P,
            node=self.node.name,
            dropped=sum(self.dropped.values()),
            dropped_by_topic=dict(self.dropped),
            input_age=dict((k, v) for k, v in self.node.input_age.items() if math.isfinite(v)),
            input_age_max=dict(self.age_max),
            deadline_misses=self.misses,
            overruns=self.overruns,
            steps=self.steps,
            wall_per_step=self.wall_total / self.steps if self.steps else 0.0,
            wall_per_step_max=self.wall_max,
            extra=dict(self.node.status()),
        )


class Abort(RuntimeError):
    """The run was aborted (a node was lost, Ctrl-C, or the launcher asked)."""


class ProcessEngine:
    """Runs the nodes of one process, in lockstep or realtime, single-threaded."""

    def __init__(self, nodes: list[Node], plan: Plan, transport: Transport, *, mode: str = "lockstep",
                 rt_factor: float = 0.0, stop_after_settled: float = 0.0, status_interval: float = 0.5,
                 closed: bool | None = None):
        self.mode = mode
        #: run a closed process in its precomputed order (:meth:`_run_closed`); None: unless
        #: the environment has ``BARLIFT_CLOSED_SCHEDULE=0``
        self.closed = os.environ.get("BARLIFT_CLOSED_SCHEDULE", "1") != "0" if closed is None else closed
        self.plan = plan
        self.rt_factor = rt_factor
        self.stop_after_settled = stop_after_settled
        self.status_interval = status_interval
        #: guards the runners' buffers against deliveries from other threads; ``cond`` waits on it
        self.lock = threading.RLock()
        self.cond = threading.Condition(self.lock)
        self.transport = transport
        self.runners = [Runner(n, plan, self) for n in nodes]
        self.by_topic: dict[str, list[Runner]] = {}
        #: topic -> [(runner, producer period, consumer period, its buffer)] (lockstep delivery)
        self._routes: dict[str, list[tuple[Runner, int, int, dict]]] = {}
        for r in self.runners:
            for tp in r.spec.inputs:
                self.by_topic.setdefault(tp, []).append(r)
                pp = r.in_periods[tp]
                if pp is not None:
                    self._routes.setdefault(tp, []).append((r, pp, r.P, r.buf[tp]))
        #: topic -> codec.raw_decoder(topic) (lockstep delivery)
        self._decoders: dict = {}
        self.abort_reason: str | None = None
        self.t0_wall: float | None = None
        #: time.monotonic() at :meth:`start` (None before: warming up, waiting for the start)
        self.started_at: float | None = None
        self.events: list[RunEvent] = []
        self.on_event = None  # callable(RunEvent) for the launcher
        #: closed process: (recorded samples not yet handed over, the recorder's put_selected_many),
        #: how many of them a supervising thread already handed over, and the lock of both
        self._pending: tuple[list, object] | None = None
        self._handed = 0
        self._hand_lock = threading.Lock()
        transport.attach(self)
        for r in self.runners:
            r.bind(transport)

    # -- delivery (any thread) -------------------------------------------------------------
    def deliver(self, topic: str, stamp: int | None, data: bytes) -> None:
        """A message arrived for ``topic`` (from the local bus or Zenoh)."""
        if topic == "run/events":
            self._deliver_event(data)
        if stamp is not None and self.mode != "realtime":
            route = self._routes.get(topic)
            if route:
                self._deliver_lockstep(topic, stamp, data, route)
            return
        runners = self.by_topic.get(topic)
        if not runners:
            return
        with self.lock:
            wanting = [r for r in runners if stamp is None or r.wants(topic, stamp)]
            if not wanting:
                return
            try:
                msg = codec.decode(topic, data)
            except codec.DecodeError:
                for r in runners:
                    r.dropped[topic] = r.dropped.get(topic, 0) + 1
                return
            if stamp is None:
                stamp = int(round(msg.t / self.plan.tick))
                wanting = [r for r in wanting if r.wants(topic, stamp)]
            if self.mode == "realtime":
                for r in wanting:
                    old = r.latest.get(topic)
                    if old is None or msg.t >= old.t:
                        r.latest[topic] = msg
            else:
                for r in wanting:
                    b = r.buf[topic]
                    if stamp not in b and r.need.get(topic) == stamp:
                        r.nmiss -= 1
                    b[stamp] = msg
            if self.cond._waiters:  # nobody waits in-process (single thread) or on a polling transport
                self.cond.notify_all()

    def _deliver_lockstep(self, topic: str, stamp: int, data: bytes, route) -> None:
        """Lockstep delivery of a stamped sample: :meth:`Runner.wants` and the buffer update,
        unrolled over the topic's local consumers (the hot path of every in-process run)."""
        with self.lock:
            msg = None
            for r, pp, P, b in route:
                # takes(stamp, pp, P, r.t), inlined
                if stamp >= (r.t // pp) * pp and -(-stamp // P) * P < stamp + pp:
                    if msg is None:
                        dec = self._decoders.get(topic)
                        if dec is None:
                            dec = self._decoders[topic] = codec.raw_decoder(topic)
                        try:
                            msg = dec(data)
                        except codec.DECODE_ERRORS:
                            for r2, *_ in route:
                                r2.dropped[topic] = r2.dropped.get(topic, 0) + 1
                            return
                    if stamp not in b and r.need[topic] == stamp:
                        r.nmiss -= 1
                    b[stamp] = msg
            if msg is not None and self.cond._waiters:  # nobody waits in-process or on a polling transport
                self.cond.notify_all()

    def _deliver_event(self, data: bytes) -> None:
        try:
            ev = codec.decode("run/events", data)
        except codec.DecodeError:
            return
        self.handle_event(ev)

    def handle_event(self, ev: RunEvent) -> None:
        with self.cond:
            self.events.append(ev)
            if ev.kind == "settled" and self.stop_after_settled > 0:
                new_end = int(round(ev.t / self.plan.tick)) + int(round(self.stop_after_settled / self.plan.tick))
                self.set_end(new_end)
            self.cond.notify_all()
        if self.on_event:
            self.on_event(ev)

    def set_end(self, end: int) -> None:
        if end < self.plan.end:
            self.plan.end = end
        for r in self.runners:
            r.end = min(r.end, end)
            if r.started and r.t + r.P > r.end:
                r.done = True

    def publish_event(self, ev: RunEvent, stamp: int) -> None:
        self.transport.publish("run/events", stamp, ev, False)

    def abort(self, reason: str) -> None:
        with self.cond:
            if self.abort_reason is None:
                self.abort_reason = reason
            self.cond.notify_all()
        if getattr(self.transport, "polls", False):
            self.transport.wake()

    def node_lost(self, name: str) -> None:
        """Another node's liveliness was lost."""
        if self.mode == "realtime":
            for r in self.runners:
                r.node.on_node_lost(name)
        else:
            self.abort(f"node {name} lost")

    # -- status ----------------------------------------------------------------------------
    def publish_status(self) -> None:
        for r in self.runners:
            st = r.status()
            self.transport.publish(f"node/{r.node.name}/status", r.t, st, False)
        flush = getattr(self.transport, "flush", None)
        if flush is not None:  # buffered samples (the Zenoh transport's recorder batches)
            flush()

    def health(self) -> dict[str, dict]:
        """Per node: ``t`` (stamp of its last outputs, ticks), ``steps``, ``done``, ``busy`` (s
        the running ``step`` call has taken so far, 0 between steps), in lockstep between
        steps ``waits``: the [topic, stamp] its next step still waits for, and ``held_by``: the
        node of this process inside its step (the process's one engine thread is there) or "". For a watchdog
        (:mod:`barlift.bus.watchdog`) in another thread: plain reads, no lock."""
        now = time.perf_counter()
        lockstep = self.mode != "realtime" and self.started_at is not None
        out = {}
        busy = ""
        for r in self.runners:
            s = r.step_started
            if s is not None:
                busy = r.node.name
            waits = [[tp, st] for tp, st in r.missing()] if lockstep and s is None and not r.done else []
            out[r.node.name] = {"t": r.t, "steps": r.steps, "done": r.done, "busy": 0.0 if s is None else now - s,
                                "waits": waits}
        for h in out.values():  # the one thread of this process is inside another node's step
            h["held_by"] = busy if busy and not h["busy"] else ""
        return out

    def progress(self) -> float:
        """Sim time (s) reached by the slowest unfinished node of this process."""
        ts = [r.t for r in self.runners if not r.done] or [r.t for r in self.runners] or [0]
        return min(ts) * self.plan.tick

    def waiting_for(self) -> str:
        parts = []
        for r in self.runners:
            if not r.done:
                miss = r.missing()
                if miss:
                    parts.append(f"{r.node.name} waits for " + ", ".join(f"{tp}@{s * self.plan.tick:.3f}s" for tp, s in miss))
        return "; ".join(parts)

    # -- main loop -------------------------------------------------------------------------
    def start(self, t0_wall: float | None = None) -> None:
        self.t0_wall = t0_wall if t0_wall is not None else time.time()
        self.started_at = time.monotonic()
        for r in self.runners:
            r.start()

    def run(self, t0_wall: float | None = None, on_progress=None) -> None:
        """Run every node of this process to the end. Raises :class:`Abort` on abort."""
        for r in self.runners:
            r.node.warmup()
        self.start(t0_wall)
        if self.mode == "realtime":
            self._run_realtime(on_progress)
        else:
            self._run_lockstep(on_progress)
        self.publish_status()

    def _check_abort(self) -> None:
        if self.abort_reason is not None:
            raise Abort(self.abort_reason)

    def _status_due(self, now: float, next_status: float, on_progress) -> float:
        """Publish every node's status (and report progress) if ``now`` (monotonic s) reached
        ``next_status``; returns when the next one is due."""
        if now < next_status:
            return next_status
        self.publish_status()
        if on_progress:
            on_progress(self)
        return now + self.status_interval

    def closed_schedule(self) -> Schedule | None:
        """The precomputed step order (:mod:`barlift.bus.schedule`) when this process is closed
        — lockstep, unpaced (no ``rt_factor``), every input that has a producer produced by a
        node of this process, the in-memory bus as it is (:class:`LocalTransport`, neither its
        ``publish`` nor its ``publisher`` replaced), every node's outputs tabulated — and
        :attr:`closed` is on; else None (the order is then found at each step)."""
        tr = type(self.transport)
        if (not self.closed or self.mode == "realtime" or self.rt_factor > 0
                or not issubclass(tr, LocalTransport) or tr.publish is not LocalTransport.publish
                or tr.publisher is not LocalTransport.publisher):
            return None
        index = {r.node.name: i for i, r in enumerate(self.runners)}
        inputs = []
        for r in self.runners:
            if r._sched is None:
                return None
            ins = []
            for tp, pp in r.in_periods.items():
                if pp is None:
                    continue
                j = index.get(self.plan.producers[tp][0])
                if j is None:  # produced in another process
                    return None
                ins.append((j, pp, tp))
            inputs.append(ins)
        return build_schedule([r.P for r in self.runners], inputs, self.plan.end)

    def _run_closed(self, sch: Schedule, on_progress) -> None:
        """The lockstep loop of a closed process: the steps in the order ``sch`` gives (its
        prefix, then its cycle over and over), each node's inputs read from the topics' rings
        (:meth:`Runner.close_over`) — the same steps with the same inputs as
        :meth:`_run_lockstep`, without its readiness counts, pruning and search for the next
        node. The steps of a node past the end (which may move earlier: ``stop_after_settled``)
        are skipped; the run ends when every node is done. The samples the recorder keeps go
        to it :attr:`HAND_OFF` at a time (``LocalTransport.selected_many``), and all of them
        before each status, at the end, and when a step fails or the run is aborted."""
        tr = self.transport
        many = tr.selected_many
        pending: list = []  # recorded samples not yet handed to the recorder (``many``)
        if many is not None:
            record = pending.append
            self._pending = (pending, many)
        else:
            put = tr.selected or tr.sink
            record = None if put is None else (lambda item: put(*item))
        rings = {tp: [(-1, None)] * sch.depth[tp] for r in self.runners for tp, pp in r.in_periods.items()
                 if pp is not None}
        for r in self.runners:
            r.close_over(rings, sch.depth, record)
        try:
            self._closed_loop(sch, on_progress, pending)
        finally:  # what the run recorded, also when a step failed or the run was aborted
            self._hand_off()

    #: recorded samples a closed process hands to the recorder at once
    HAND_OFF = 256

    def _hand_off(self) -> None:
        """Hand the recorded samples not yet handed over to the recorder, and empty the list
        (the engine thread)."""
        self.hand_off_pending(empty=True)

    def hand_off_pending(self, empty: bool = False) -> None:
        """Hand the recorder the recorded samples not yet handed over. A supervising thread
        calls it when the engine thread is stuck inside a node's step (a hung node: it may never
        come back to hand over what it recorded before); the engine thread only appends to the
        list without the lock (atomic), and what is handed here is not handed again.
        ``empty``: also empty the list (only the engine thread, which appends to it, may)."""
        if self._pending is None:
            return
        pending, many = self._pending
        with self._hand_lock:
            n = len(pending)
            if n > self._handed:
                many(pending[self._handed:n])
            if empty:
                pending.clear()
                n = 0
            self._handed = n

    def _closed_loop(self, sch: Schedule, on_progress, pending: list) -> None:
        """:meth:`_run_closed`'s loop (``pending``: recorded samples not yet handed over)."""
        runners = self.runners
        hand_off = self.HAND_OFF
        monotonic = time.monotonic
        next_status = monotonic() + self.status_interval
        end = self.plan.end
        live = sum(not r.done for r in runners)
        order = sch.prefix
        while live:
            for i in order:
                r = runners[i]
                if r.done:
                    continue
                r.step(r.gather_closed())
                if len(pending) >= hand_off:
                    self._hand_off()
                if self.plan.end != end:  # an event moved the end: some nodes may be done now
                    end = self.plan.end
                    live = sum(not x.done for x in runners)
                elif r.done:
                    live -= 1
                if self.abort_reason is not None:
                    raise Abort(self.abort_reason)
                if not live:
                    break
                now = monotonic()
                if now >= next_status:
                    self._hand_off()  # the samples before the status, as they were made
                    next_status = self._status_due(now, next_status, on_progress)
            if not sch.cycle:
                break
            order = sch.cycle
        if live:
            raise RuntimeError("the closed process's step order ended before its nodes did: "
                               + ", ".join(f"{r.node.name} at t = {r.t * self.plan.tick:.3f} s" for r in runners if not r.done))

    def _run_lockstep(self, on_progress) -> None:
        sch = self.closed_schedule()
        if sch is not None:
            self._run_closed(sch, on_progress)
            return
        next_status = time.monotonic() + self.status_interval
        runners = self.runners
        lock = self.lock
        tick = self.plan.tick
        monotonic = time.monotonic
        # a transport that polls (Zenoh inboxes) is read by this thread when no node can step
        polls = getattr(self.transport, "polls", False)
        # a transport that batches its wake-ups (shared-memory mailboxes) sends them after each step
        end_step = getattr(self.transport, "end_step", None)
        rt_factor = self.rt_factor
        stepped = None  # the runner that stepped last: pruned under the lock of the next pass
        while True:
            if self.abort_reason is not None:
                raise Abort(self.abort_reason)
            with lock:
                if stepped is not None:
                    stepped.prune()
                    stepped = None
                best = None
                bt = 0
                for r in runners:
                    if not r.nmiss and not r.done and (best is None or r.t < bt):
                        best = r
                        bt = r.t
                if best is None:
                    if all(r.done for r in runners):
                        break
                    if not polls:
                        self.cond.wait(0.05)
                    inputs = None
                else:
                    inputs = best.gather_lockstep()
            if best is None:
                if polls:
                    self.transport.poll(0.05)
            else:
                if rt_factor > 0:
                    due = self.t0_wall + bt * tick / rt_factor
                    delay = due - time.time()
                    if delay > 0:
                        time.sleep(delay)
                best.step(inputs)
                if end_step is not None:
                    end_step()
                stepped = best
            next_status = self._status_due(monotonic(), next_status, on_progress)

    def _run_realtime(self, on_progress) -> None:
        """Each node is released at its own due time: the step from t to t + P at wall time
        t0 + t + P, so no output is published before its stamp's time on the wall clock (an
        input's age is then never negative). A node released late by n >= 1 whole periods
        (it, or the process, was busy) integrates the time that actually passed in one step of
        (n + 1) P — simulated time and the model's time never drift apart — and counts the n
        periods in ``deadline_misses`` and the step in ``overruns``."""
        tick = self.plan.tick
        t0 = self.t0_wall
        next_status = time.monotonic() + self.status_interval
        while True:
            self._check_abort()
            pending = [r for r in self.runners if not r.done]
            if not pending:
                break
            r = min(pending, key=lambda x: x.t + x.P)
            due = t0 + (r.t + r.P) * tick
            now = time.time()
            if due > now:
                with self.cond:
                    self.cond.wait(min(due - now, 0.05))
                continue
            # whole periods that have passed since the node's last output (>= 1), within the run
            n = max(1, min(int((now - t0) / tick) // r.P - r.t // r.P, (r.end - r.t) // r.P))
            if n > 1:
                r.misses += n - 1
                r.overruns += 1
            with self.cond:
                inputs = r.gather_realtime(now - t0)
            r.step(inputs, n)
            next_status = self._status_due(time.monotonic(), next_status, on_progress)

    def close(self) -> None:
        for r in self.runners:
            try:
                r.node.close()
            except Exception:  # noqa: BLE001 - closing must reach every node
                pass
