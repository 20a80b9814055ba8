"""Zenoh session factory with a safe default: peer mode, loopback only, no multicast.

Zenoh's own defaults listen on every interface (``tcp/[::]:0``) and scout by multicast; barlift
never ships them (middleware notes §1). The default here: peer mode, listen on
``tcp/127.0.0.1:0`` (every peer listens, so gossip builds the full mesh that peer-to-peer
routing needs), connect to the launcher's endpoint, multicast scouting off. A user config file
(``--zenoh-config``, ``[deploy] zenoh_config``) replaces the default for multi-host runs; see
``deploy/zenoh-*.json5``. Shared memory is on only with ``[deploy] shm = true``.
"""

from __future__ import annotations

import json
import socket

import zenoh

PREFIX = "barlift"


def key(run_id: str, topic: str) -> str:
    """Zenoh key of a topic: ``barlift/<run_id>/<topic>``."""
    return f"{PREFIX}/{run_id}/{topic}"


def free_port() -> int:
    """A free TCP port on 127.0.0.1 (for the launcher's fixed endpoint)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_config(
    *,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    shm: bool = False,
    config_file: str | None = None,
    mode: str = "peer",
) -> zenoh.Config:
    """A Zenoh config. Without ``config_file``: ``mode`` (peer), listen ``listen`` (default
    ``tcp/127.0.0.1:0``), connect ``connect``, multicast scouting off, SHM per ``shm``."""
    if config_file:
        cfg = zenoh.Config.from_file(config_file)
    else:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(mode))
        cfg.insert_json5("listen/endpoints", json.dumps(listen if listen is not None else ["tcp/127.0.0.1:0"]))
        cfg.insert_json5("connect/endpoints", json.dumps(connect or []))
        cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("transport/shared_memory/enabled", "true" if shm else "false")
    return cfg


def open_session(**kw) -> zenoh.Session:
    """Open a Zenoh session with :func:`make_config` (same keyword arguments)."""
    return zenoh.open(make_config(**kw))


def effective(cfg: zenoh.Config) -> dict:
    """The effective config as a dict (to check what a session will do)."""
    return json.loads(str(cfg))
