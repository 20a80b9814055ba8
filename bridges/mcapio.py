"""Reading barlift recordings: per-topic message lists from an MCAP file."""

from __future__ import annotations

import json
from pathlib import Path

from mcap.reader import make_reader


def read_raw(path: str | Path, topics: list[str] | None = None) -> dict[str, list[tuple[int, bytes]]]:
    """topic -> [(log_time ns, JSON bytes)] in file order (which is (t, topic) order)."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(topics=topics, log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, bytes(message.data)))
    return out


def read_json(path: str | Path, topics: list[str] | None = None) -> dict[str, list[dict]]:
    """topic -> decoded JSON messages."""
    return {tp: [json.loads(d) for _, d in msgs] for tp, msgs in read_raw(path, topics).items()}


def deterministic_view(path: str | Path) -> dict[str, list[bytes]]:
    """Every topic but ``node/*/status`` and ``run/meta`` (the wall-clock ones), as message
    bytes; ``run/events`` sorted (events of one stamp from different nodes have no order)."""
    raw = read_raw(path)
    view = {tp: [d for _, d in msgs] for tp, msgs in raw.items() if not tp.startswith("node/") and tp != "run/meta"}
    if "run/events" in view:
        view["run/events"] = sorted(view["run/events"])
    return view
