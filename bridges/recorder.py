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

Crash safety: chunks are small (256 KiB) and :meth:`Recorder.close` (``Writer.finish``) runs on
every exit path of the launcher (normal end, node loss, SIGINT/SIGTERM); if the process is
killed outright, readers still recover every complete chunk.
"""

from __future__ import annotations

import heapq
import json
import threading
from pathlib import Path

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from barlift.bus import codec, messages
from barlift.bus.engine import Plan, needed


def _schema_for(topic: str) -> tuple[str, dict]:
    if topic.startswith("viz/"):
        name = messages.FOXGLOVE_TOPICS.get(topic) if hasattr(messages, "FOXGLOVE_TOPICS") else None
        if name and hasattr(messages, "foxglove_schema"):
            return name, messages.foxglove_schema(name)
        return "object", {"type": "object"}
    typ = codec.topic_type(topic)
    return messages.schema_name(typ), messages.json_schema(typ)


class Recorder:
    """Writes a run to MCAP. ``put`` may be called from any thread."""

    def __init__(self, path: str | Path, plan: Plan, meta: messages.RunMeta, *, chunk_size: int = 256 * 1024):
        self.path = Path(path)
        self.plan = plan
        self.meta = meta
        self.f = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self.w = Writer(self.f, compression=CompressionType.ZSTD, chunk_size=chunk_size)
        self.w.start(profile="", library=f"barlift {meta.version}")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.seq: dict[str, int] = {}
        self.lock = threading.Lock()
        self.heap: list = []
        # periodic topics recorded -> latest stamp delivered (for the reorder watermark)
        self.latest: dict[str, int] = {tp: -1 for tp in plan.record}
        self.finished_topics: set[str] = set()
        self.closed = False
        self.count = 0
        #: latest decoded controller/status (for progress display)
        self.last_status = None
        self.w.add_metadata("run", {k: str(v) for k, v in json.loads(codec.to_json(meta)).items()})
        self._write("run/meta", 0, codec.encode(meta))

    # -- channels --------------------------------------------------------------------------
    def _channel(self, topic: str) -> int:
        cid = self.channels.get(topic)
        if cid is None:
            name, schema = _schema_for(topic)
            sid = self.schemas.get(name)
            if sid is None:
                sid = self.w.register_schema(name, SchemaEncoding.JSONSchema, json.dumps(schema).encode())
                self.schemas[name] = sid
            cid = self.w.register_channel(topic, MessageEncoding.JSON, sid, metadata={})
            self.channels[topic] = cid
        return cid

    def _write(self, topic: str, t_ns: int, data: bytes) -> None:
        msg = codec.decode(topic, data) if topic != "run/meta" else msgspec_decode_meta(data)
        if topic == "controller/status":
            self.last_status = msg
        cid = self._channel(topic)
        for m in msg if isinstance(msg, list) else (msg,):
            seq = self.seq.get(topic, 0)
            self.seq[topic] = seq + 1
            self.w.add_message(cid, log_time=t_ns, publish_time=t_ns, data=codec.to_json(m), sequence=seq)
            self.count += 1

    # -- input -----------------------------------------------------------------------------
    def wants(self, topic: str, stamp: int | None) -> bool:
        if topic.startswith("_"):
            return False
        if topic.startswith("node/") or topic == "run/events":
            return True
        rp = self.plan.record.get(topic)
        if rp is None:
            # sporadic topics are recorded; produced topics only if selected for recording
            return topic not in self.plan.producers
        if stamp is None:
            return True
        return needed(stamp, self.plan.producers[topic][1], rp)

    def put(self, topic: str, stamp: int | None, data: bytes) -> None:
        """A sample arrived (bus bytes)."""
        if self.closed or not self.wants(topic, stamp):
            return
        try:
            if stamp is None:
                stamp = int(round(codec.decode(topic, data).t / self.plan.tick))
        except codec.DecodeError:
            return
        with self.lock:
            if self.closed:
                return
            if topic.startswith("node/"):
                try:
                    self._write(topic, int(round(stamp * self.plan.tick * 1e9)), data)
                except codec.DecodeError:
                    pass
                return
            heapq.heappush(self.heap, (stamp, topic, data))
            if topic in self.latest and stamp > self.latest[topic]:
                self.latest[topic] = stamp
            self._flush(self._watermark())

    def producer_done(self, topics) -> None:
        """Producers of these topics finished: they no longer hold the watermark back."""
        with self.lock:
            self.finished_topics |= set(topics)

    def _watermark(self) -> int:
        vals = [s for tp, s in self.latest.items() if tp not in self.finished_topics]
        return min(vals) if vals else self.plan.end

    def _flush(self, upto: int) -> None:
        heap = self.heap
        end = self.plan.end
        while heap and heap[0][0] <= upto:
            stamp, topic, data = heapq.heappop(heap)
            if stamp > end:
                continue
            try:
                self._write(topic, int(round(stamp * self.plan.tick * 1e9)), data)
            except codec.DecodeError:
                pass

    def close(self) -> None:
        """Write what is buffered (up to the run's end) and finish the file. Idempotent."""
        with self.lock:
            if self.closed:
                return
            self.closed = True
            try:
                self._flush(self.plan.end)
                self.w.finish()
            finally:
                self.f.close()


def msgspec_decode_meta(data: bytes):
    import msgspec

    return msgspec.msgpack.decode(data, type=messages.RunMeta)
