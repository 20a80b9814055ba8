"""MCAP recorder: every topic of a run to one MCAP file (DESIGN §3).

One channel per topic (named as the bus topic), message encoding ``json``, schema encoding
``jsonschema`` with the schema generated from the message definition (Foxglove ``viz/*`` topics
use the vendored official schemas), zstd chunks, log_time = publish_time = sim time in ns.
Run metadata (resolved scenario, seed, version, mode, start time) is written both as an MCAP
metadata record ``run`` and as one ``run/meta`` message.

Determinism: samples are held in a reorder buffer and written in (t, topic) order once every
periodic producer has delivered a later sample, so a lockstep run gives the same file content
whatever the process scheduling; samples stamped after the run's end are dropped. Only
``node/*/status`` (wall-clock figures) is written as it arrives.

Live view: a :class:`barlift.bridges.live.LiveServer` given as ``live`` gets every message
as it is written (the same JSON bytes, the same order), so a live Foxglove view costs no
second stream (see that module).

Outcome: :meth:`Recorder.close` takes the run's :class:`~barlift.bus.messages.RunOutcome`
(decided by the launcher, :mod:`barlift.deploy.outcome`), fills in the report's metrics
computed from the messages written (a :class:`barlift.bridges.report.Collector` fed as they
are written: the values ``barlift report`` computes from the file) and writes it on
``run/outcome``, stamped at the run's end, as the last message.

Crash safety: chunks are small (256 KiB) and :meth:`Recorder.close` (``Writer.finish``) runs on
every exit path of the launcher (normal end, node loss, SIGINT/SIGTERM); if the process is
killed outright, readers still recover every complete chunk.
"""

from __future__ import annotations

import heapq
import json
import os
import struct
import sys
import threading
import time
from pathlib import Path

import msgspec
from mcap.records import MessageIndex
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from barlift.bus import codec, messages
from barlift.bus.engine import Plan, recorded
from barlift.bus.gcpolicy import freeze_heap

from . import report


def schema_for(topic: str) -> tuple[str, dict]:
    """(schema name, JSON Schema) of a topic's channel: generated from the message definition,
    the official Foxglove schema for ``viz/*`` (also used by the live Foxglove server)."""
    if topic.startswith("viz/"):
        name = messages.FOXGLOVE_TOPICS.get(topic) if hasattr(messages, "FOXGLOVE_TOPICS") else None
        if name and hasattr(messages, "foxglove_schema"):
            return name, messages.foxglove_schema(name)
        return "object", {"type": "object"}
    typ = codec.topic_type(topic)
    return messages.schema_name(typ), messages.json_schema(typ)


#: MCAP Message record header: opcode 0x05, record length, channel id, sequence, log time,
#: publish time (then the data)
_MSG_HEAD = struct.Struct("<BQHIQQ")


class FastMessages:
    """``Writer.add_message`` of mcap-python (chunked writer) without building a ``Message``
    record object per message: appends the same record bytes to the open chunk and updates the
    same statistics, chunk bounds and message index, so the file is byte for byte the one
    ``add_message`` writes. Uses the writer's internals; :meth:`available` says whether they
    are the expected ones (else the recorder keeps ``add_message``)."""

    def __init__(self, w: Writer):
        self.w = w
        self.stats = w._Writer__statistics
        self.cb = w._Writer__chunk_builder
        self.chunk_size = w._Writer__chunk_size
        self.finish_chunk = w._Writer__maybe_finalize_chunk

    @staticmethod
    def available(w: Writer) -> bool:
        try:
            cb = w._Writer__chunk_builder
            st = w._Writer__statistics
            ok = (cb is not None and hasattr(cb.record_writer, "_buffer") and isinstance(cb.message_indices, dict)
                  and hasattr(cb, "num_messages") and hasattr(st, "channel_message_counts")
                  and isinstance(w._Writer__chunk_size, int) and callable(w._Writer__maybe_finalize_chunk))
        except AttributeError:
            return False
        return bool(ok)

    def add(self, channel_id: int, t: int, data: bytes, sequence: int) -> None:
        """One message: :meth:`add_many` of it."""
        self.add_many(((channel_id, t, data, sequence),))

    def add_many(self, records) -> None:
        """``add_message`` of each ``(channel_id, t, data, sequence)`` of ``records`` in turn
        (log and publish time ``t``): the same statistics, chunk bounds, message index and
        record bytes, with the lookups done once per batch (the recorder's write loop)."""
        st = self.stats
        counts = st.channel_message_counts
        head = _MSG_HEAD.pack
        limit = self.chunk_size
        cb = self.cb
        buf = cb.record_writer._buffer
        write, tell = buf.write, buf.tell
        indices = cb.message_indices
        for channel_id, t, data, sequence in records:
            if st.message_count == 0 or t < st.message_start_time:
                st.message_start_time = t
            if t > st.message_end_time:
                st.message_end_time = t
            counts[channel_id] += 1
            st.message_count += 1
            if cb.num_messages == 0 or t < cb.message_start_time:
                cb.message_start_time = t
            if t > cb.message_end_time:
                cb.message_end_time = t
            idx = indices.get(channel_id)
            if idx is None:
                idx = indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
            idx.records.append((t, tell()))
            cb.num_messages += 1
            write(head(5, 22 + len(data), channel_id, sequence, t, t))
            write(data)
            if tell() > limit:
                self.finish_chunk()  # a new chunk: a new buffer
                buf = cb.record_writer._buffer
                write, tell = buf.write, buf.tell


class _TopicState:
    """The recorder's per-topic write state: MCAP channel id ``cid``, next sequence number
    ``seq``, message type ``typ`` (None: ``run/meta``, decoded as RunMeta) and whether the
    report's collector reads the topic (``collected``)."""

    __slots__ = ("cid", "seq", "typ", "collected")

    def __init__(self, cid: int, typ, collected: bool):
        self.cid, self.seq, self.typ, self.collected = cid, 0, typ, collected


class RecordFilter:
    """Which samples a run records: every sporadic topic, ``node/*/status`` and ``run/events``,
    and the periodic topics selected for recording at their record period (``[record]``)."""

    def __init__(self, plan: Plan):
        self.plan = plan
        # topic -> what `wants` needs (see _want_entry), built on first use
        self._want: dict[str, object] = {}

    def _want_entry(self, topic: str):
        """What :meth:`wants` needs for ``topic``: False (never), True (always), or, for a
        recorded periodic topic, the recorder's part of the plan's needed-stamp rule
        (:meth:`~barlift.bus.engine.Plan.stamp_map`)."""
        if topic.startswith("_"):
            return False
        if topic.startswith("node/") or topic == "run/events":
            return True
        if topic not in self.plan.record:
            # sporadic topics are recorded; produced topics only if selected for recording
            return topic not in self.plan.producers
        return self.plan.stamp_map(topic, recorded)

    def wants(self, topic: str, stamp: int | None) -> bool:
        e = self._want.get(topic)
        if e is None:
            e = self._want[topic] = self._want_entry(topic)
        if e is True or e is False:
            return e
        return True if stamp is None else e(stamp)


class Recorder:
    """Writes a run to MCAP. ``put`` may be called from any thread."""

    def __init__(self, path: str | Path, plan: Plan, meta: messages.RunMeta, *, chunk_size: int = 256 * 1024,
                 flush_every: float | None = None, live=None):
        """``flush_every`` (s of wall time, None = only by size): end the open chunk and flush
        the file at least this often while samples arrive, so that a recorder killed with its
        process (SIGKILL of the launcher) leaves a file readable up to that long before."""
        self.flush_every = flush_every
        self._flushed_at = time.monotonic()
        self.path = Path(path)
        #: the live Foxglove server fed with what is written (barlift.bridges.live), or None
        self.live = live
        self.plan = plan
        self.meta = meta
        self.f = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self.w = Writer(self.f, compression=CompressionType.ZSTD, chunk_size=chunk_size)
        self.w.start(profile="", library=f"barlift {meta.version}")
        self._fast = FastMessages(self.w) if FastMessages.available(self.w) else None
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        #: topic -> its write state (_TopicState)
        self._ts: dict[str, _TopicState] = {}
        self.lock = threading.Lock()
        self.heap: list = []
        # periodic topics recorded -> latest stamp delivered (for the reorder watermark)
        self.latest: dict[str, int] = {tp: -1 for tp in plan.record}
        self.finished_topics: set[str] = set()
        # the watermark min(latest over unfinished topics), kept incrementally: its value and
        # how many unfinished topics sit at it (recomputed only when that count drops to 0)
        self._wm = -1
        self._wm_count = 0
        self._recompute_watermark()
        self._filter = RecordFilter(plan)
        self.closed = False
        self.count = 0
        #: latest decoded controller/status (for progress display)
        self.last_status = None
        #: what the report reads, as written (the run's metrics at close)
        self.collector = report.Collector(self.path, chunk=4096)
        self.w.add_metadata("run", {k: str(v) for k, v in json.loads(codec.to_json(meta)).items()})
        self._write("run/meta", 0, codec.encode(meta))

    # -- channels --------------------------------------------------------------------------
    def _channel(self, topic: str) -> int:
        cid = self.channels.get(topic)
        if cid is None:
            name, schema = schema_for(topic)
            sid = self.schemas.get(name)
            if sid is None:
                sid = self.w.register_schema(name, SchemaEncoding.JSONSchema, json.dumps(schema).encode())
                self.schemas[name] = sid
            cid = self.w.register_channel(topic, MessageEncoding.JSON, sid, metadata={})
            self.channels[topic] = cid
        return cid

    def _topic_state(self, topic: str) -> _TopicState:
        """What writing a message of ``topic`` needs, looked up once (:class:`_TopicState`)."""
        ts = self._ts[topic] = _TopicState(self._channel(topic), None if topic == "run/meta" else codec.topic_type(topic),
                                           self.collector.wants(topic))
        return ts

    def _write(self, topic: str, t_ns: int, data: bytes) -> None:
        self._write_many(((topic, t_ns, data),))

    def _write_many(self, items) -> None:
        """Write ``(topic, t_ns, bus bytes)`` items in their order: each decoded (one that does
        not decode is dropped), to JSON, to the file (:class:`FastMessages`), the live server
        and the report's collector."""
        records = []
        states = self._ts
        enc = codec.to_json
        col = self.collector
        live = self.live
        for topic, t_ns, data in items:
            ts = states.get(topic) or self._topic_state(topic)
            typ = ts.typ
            try:
                msg = codec.decode(topic, data, typ) if typ is not None else msgspec_decode_meta(data)
            except codec.DecodeError:
                continue
            if topic == "controller/status":
                self.last_status = msg
            lv = live if typ is not None else None
            if lv is not None and not lv.subscriptions and topic in lv.channels and topic != "run/events":
                # nobody subscribed (the usual case): the server only keeps the time
                if t_ns > lv.t_ns:
                    lv.t_ns = t_ns
                lv = None
            for m in msg if isinstance(msg, list) else (msg,):
                seq = ts.seq
                ts.seq = seq + 1
                js = enc(m)
                records.append((ts.cid, t_ns, js, seq))
                if lv is not None:
                    lv.log(topic, t_ns, js)
                if ts.collected:
                    col.take(topic, t_ns, js)
        self.count += len(records)
        if self._fast is not None:
            self._fast.add_many(records)
        else:
            for cid, t_ns, js, seq in records:
                self.w.add_message(cid, log_time=t_ns, publish_time=t_ns, data=js, sequence=seq)

    # -- input -----------------------------------------------------------------------------
    def wants(self, topic: str, stamp: int | None) -> bool:
        """Is this sample recorded (:class:`RecordFilter`)?"""
        return self._filter.wants(topic, stamp)

    def put(self, topic: str, stamp: int | None, data: bytes) -> None:
        """A sample arrived (bus bytes)."""
        self.put_many(((topic, stamp, data),))

    def put_many(self, items) -> None:
        """:meth:`put` of each ``(topic, stamp, bus bytes)`` of ``items`` in turn (a batch of
        the bus or of the nodes' process: the lock taken once)."""
        if self.closed:
            return
        wants = self._filter.wants
        tick = self.plan.tick
        with self.lock:
            if self.closed:
                return
            heap, latest, finished = self.heap, self.latest, self.finished_topics
            for topic, stamp, data in items:
                if not wants(topic, stamp):
                    continue
                if stamp is None:
                    try:
                        stamp = int(round(codec.decode(topic, data).t / tick))
                    except codec.DecodeError:
                        continue
                if topic.startswith("node/"):
                    self._write(topic, int(round(stamp * tick * 1e9)), data)
                    continue
                heapq.heappush(heap, (stamp, topic, data))
                old = latest.get(topic)
                if old is not None and stamp > old:
                    latest[topic] = stamp
                    if old == self._wm and topic not in finished:
                        self._wm_count -= 1
                        if self._wm_count <= 0:
                            self._recompute_watermark()
                wm = self._wm if self._wm is not None else self.plan.end
                if heap[0][0] <= wm:
                    self._flush(wm)
            if self.flush_every is not None and time.monotonic() - self._flushed_at > self.flush_every:
                self._flushed_at = time.monotonic()
                self.w.flush()  # the chunk so far, and the file, to disk (readable without the summary)

    def producer_done(self, topics) -> None:
        """Producers of these topics finished: they no longer hold the watermark back."""
        with self.lock:
            self.finished_topics |= set(topics)
            self._recompute_watermark()

    def _recompute_watermark(self) -> None:
        vals = [s for tp, s in self.latest.items() if tp not in self.finished_topics]
        if vals:
            self._wm = min(vals)
            self._wm_count = vals.count(self._wm)
        else:  # no unfinished topic holds it back: the run's end (which may still move)
            self._wm = None
            self._wm_count = 0

    def _watermark(self) -> int:
        return self._wm if self._wm is not None else self.plan.end

    def _flush(self, upto: int) -> None:
        heap = self.heap
        end = self.plan.end
        tick = self.plan.tick
        pop = heapq.heappop
        last, t_ns = None, 0
        items = []
        while heap and heap[0][0] <= upto:
            stamp, topic, data = pop(heap)
            if stamp > end:
                continue
            if stamp != last:
                last, t_ns = stamp, int(round(stamp * tick * 1e9))
            items.append((topic, t_ns, data))
        if items:
            self._write_many(items)

    def close(self, outcome: messages.RunOutcome | None = None) -> dict | None:
        """Write what is buffered (up to the run's end), then ``outcome`` (if given) on
        ``run/outcome`` with the report's metrics filled in, and finish the file. Returns those
        metrics (None without ``outcome``). Idempotent."""
        with self.lock:
            if self.closed:
                return None
            self.closed = True
            metrics = None
            try:
                self._flush(self.plan.end)
                if outcome is not None:
                    metrics = self._metrics()
                    t_ns = int(round(self.plan.end * self.plan.tick * 1e9))
                    self._write("run/outcome", t_ns, codec.encode(msgspec.structs.replace(outcome, metrics=metrics)))
                self.w.finish()
            finally:
                self.f.close()
            return metrics

    def _metrics(self) -> dict:
        """The report's metrics of what was written ({} for a run without the mission's topics)."""
        col = self.collector
        if not col.complete():
            return {}
        try:
            return report.outcome_metrics(report.metrics_of(col.recording()))
        except Exception as e:  # noqa: BLE001 - the file must still be finished; `barlift report` tells why
            print(f"barlift recorder: the closing metrics failed ({type(e).__name__}: {e}); the recording is "
                  f"complete and `barlift report` recomputes them", file=sys.stderr, flush=True)
            return {}


def msgspec_decode_meta(data: bytes):
    return msgspec.msgpack.decode(data, type=messages.RunMeta)


def _widen_pipe(fd: int, size: int = 1 << 20) -> None:
    """Let a pipe hold ``size`` bytes (Linux F_SETPIPE_SZ; 64 KiB by default), so that the
    nodes' process can hand over a whole batch while the recorder process still compresses
    the previous one instead of blocking in the write. Best effort: the limit may be lower."""
    import fcntl

    setsz = getattr(fcntl, "F_SETPIPE_SZ", None)
    if setsz is None:
        return
    for sz in (size, size // 4):
        try:
            fcntl.fcntl(fd, setsz, sz)
            return
        except OSError:
            continue


class RecorderProcess:
    """A :class:`Recorder` in a child process, for in-process runs: the nodes' process only
    filters the samples (:class:`RecordFilter`, the same rule) and sends them in batches over a
    pipe; the child decodes, encodes JSON, compresses and writes — on the other core. The child
    receives exactly the samples, in exactly the order, that a :class:`Recorder` in the same
    process would (so the file is the same, byte for byte, but for the start time in run/meta).

    Same interface as :class:`Recorder` for the launcher: :meth:`put`, :attr:`last_status`,
    :meth:`close` (sends the run's final end, waits for the child to finish the file; idempotent;
    raises :class:`RuntimeError` if the child failed). The child ignores SIGINT/SIGTERM (a Ctrl-C
    reaches the whole process group: the parent decides when the run ends) and finishes the
    file when the pipe closes, also if the parent dies. ``cpu_time``: the child's CPU time (s)
    once closed."""

    BATCH = 512

    def __init__(self, path: str | Path, plan: Plan, meta: messages.RunMeta, live=None):
        import multiprocessing as mp

        import msgspec

        self._enc = msgspec.msgpack.Encoder()
        self.plan = plan
        self._filter = RecordFilter(plan)
        ctx = mp.get_context("fork")
        r, self._conn = ctx.Pipe(duplex=False)
        _widen_pipe(self._conn.fileno())
        self._res, res_w = ctx.Pipe(duplex=False)
        # live view (a barlift.bridges.live.LiveSpec): the child runs the server and sends back
        # its port, then the commands its clients send (see _live_child)
        self._live, live_w = ctx.Pipe(duplex=False) if live is not None else (None, None)
        parent_ends = (self._conn, self._res) + ((self._live,) if live is not None else ())
        self.proc = ctx.Process(target=_recorder_child, args=(r, res_w, str(path), plan, meta, parent_ends, live, live_w),
                                daemon=True, name="barlift-recorder")
        self.proc.start()
        r.close()
        res_w.close()
        #: where the live server's commands go (callable(bytes)), set by the launcher
        self.command_sink = None
        self.live_port: int | None = None
        if live is not None:
            live_w.close()
            first = self._live.recv() if self._live.poll(60.0) else {"error": "the recorder process did not start it"}
            if "error" in first:
                self.close_quietly()
                raise live.failure(first["error"])
            self.live_port = int(first["port"])
            threading.Thread(target=self._commands, name="barlift-live-commands", daemon=True).start()
        self._buf: list = []
        self._status: bytes | None = None
        self.closed = False
        self.cpu_time = 0.0
        self.count = 0

    def _commands(self) -> None:
        """Commands of the live server's clients (the child's pipe) to :attr:`command_sink`."""
        while True:
            try:
                m = self._live.recv()
            except (EOFError, OSError):
                return
            sink = self.command_sink
            if sink is not None and "cmd" in m:
                try:
                    sink(m["cmd"])
                except Exception:  # noqa: BLE001 - a bad command must not stop the reader
                    pass

    def close_quietly(self) -> None:
        """Stop the child without a recording (a failed start)."""
        self.closed = True
        self._conn.close()
        self.proc.join(10.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()

    def put(self, topic: str, stamp: int | None, data: bytes) -> None:
        """A sample arrived (bus bytes)."""
        if self.closed or not self._filter.wants(topic, stamp):
            return
        self.put_selected(topic, stamp, data)

    def put_selected(self, topic: str, stamp: int | None, data: bytes) -> None:
        """:meth:`put` of a sample the caller found recorded by the same rule (the in-process
        bus: :meth:`barlift.bus.engine.LocalTransport.publisher`)."""
        self.put_selected_many(((topic, stamp, data),))

    def put_selected_many(self, items) -> None:
        """:meth:`put_selected` of every ``(topic, stamp, data)`` of ``items``, in their order
        (a closed in-process engine hands its recorded samples over ``HAND_OFF`` at a time)."""
        if self.closed or not items:
            return
        for tp, _, data in items:
            if tp == "controller/status":
                self._status = data
        buf = self._buf
        buf.extend(items)
        if len(buf) >= self.BATCH:
            self._send()

    def _send(self) -> None:
        if self._buf:
            batch, self._buf = self._buf, []
            try:
                self._conn.send_bytes(self._enc.encode(batch))
            except OSError as e:
                raise RuntimeError(f"the recorder process stopped ({e}); see its error above") from e

    @property
    def last_status(self):
        """The latest ``controller/status`` sent to the recorder (decoded), for progress."""
        try:
            return None if self._status is None else codec.decode("controller/status", self._status)
        except codec.DecodeError:
            return None

    def close(self, outcome: messages.RunOutcome | None = None) -> dict | None:
        """As :meth:`Recorder.close`: the child writes ``outcome`` with the metrics, returned here."""
        if self.closed:
            return None
        self.closed = True
        err = None
        try:
            self._send()
            end = {"end": self.plan.end}
            if outcome is not None:
                end["outcome"] = codec.encode(outcome)
            self._conn.send_bytes(self._enc.encode(end))
        except (OSError, RuntimeError) as e:
            err = e
        finally:
            self._conn.close()
        self.proc.join(120.0)
        if self.proc.is_alive():  # pragma: no cover - a stuck writer
            self.proc.kill()
            self.proc.join()
        try:
            res = self._res.recv() if self._res.poll(1.0) else {}
        except (EOFError, OSError):
            res = {}
        self._res.close()
        if self._live is not None:
            self._live.close()
        self.cpu_time = float(res.get("cpu", 0.0))
        self.count = int(res.get("count", 0))
        if self.proc.exitcode != 0 or err is not None or "error" in res:
            raise RuntimeError(f"recording failed: {res.get('error') or err or f'exit code {self.proc.exitcode}'}")
        return res.get("metrics")


def _live_child(spec, conn):
    """The live server of the recorder process (``spec`` a LiveSpec): its port goes to the
    parent first (or the error), then each command of its clients (``{"cmd": bytes}``)."""
    lock = threading.Lock()

    def send(data: bytes) -> None:
        with lock:
            conn.send({"cmd": data})

    try:
        server = spec.start(send)
    except Exception as e:  # noqa: BLE001 - reported to the parent, which refuses the run
        conn.send({"error": str(e)})
        return None
    conn.send({"port": server.port})
    return server


def _recorder_child(conn, res, path: str, plan: Plan, meta, parent_ends=(), live=None, live_conn=None) -> None:
    """The recorder process: put every batch into a :class:`Recorder` until the end message
    (or the pipe closes), then close the file; report CPU time and message count.
    ``parent_ends``: the parent's ends of the pipes, inherited by the fork, closed here (else
    the pipe would never close when the parent dies). ``live``: a LiveSpec of the live
    Foxglove server to feed (:func:`_live_child`, pipe ``live_conn``)."""
    import signal
    import time

    for c in parent_ends:
        c.close()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)
    try:  # background work: where both cores are busy, the simulation goes first (the pipe buffers)
        os.nice(5)
    except OSError:
        pass
    out: dict = {}
    rec = None
    outcome = None
    server = None
    if live is not None:
        server = _live_child(live, live_conn)
        if server is None:
            return
    try:
        rec = Recorder(path, plan, meta, live=server)
        freeze_heap()
        dec = msgspec.msgpack.Decoder()
        while True:
            try:
                b = conn.recv_bytes()
            except EOFError:
                break
            m = dec.decode(b)
            if isinstance(m, dict):
                plan.end = int(m["end"])
                if m.get("outcome") is not None:
                    outcome = codec.decode("run/outcome", m["outcome"])
                break
            rec.put_many(m)
    except BaseException as e:  # noqa: BLE001 - reported to the parent, the file still closed
        out["error"] = f"{type(e).__name__}: {e}"
    finally:
        if rec is not None:
            try:
                out["metrics"] = rec.close(outcome)
                out["count"] = rec.count
            except Exception as e:  # noqa: BLE001
                out.setdefault("error", f"{type(e).__name__}: {e}")
        if server is not None:
            server.stop()
        out["cpu"] = time.process_time()
        try:
            res.send(out)
        except OSError:
            pass
