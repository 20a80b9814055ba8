"""``barlift replay`` republishes a recording on Zenoh with its content and timing."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import zenoh

from barlift.bridges.mcapio import read_json
from barlift.bus import codec
from barlift.bus.session import free_port, make_config
from tests.conftest import run


def test_replay_republishes_every_message_with_original_timing(tmp_path):
    res, path = run("toy", tmp_path, overrides=["run.duration=1.0", 'run.run_id="rec1"', "record.period=0.01"])
    assert res.ok
    rec = read_json(path)
    port = free_port()
    got: list[tuple[float, str, object]] = []
    lock = threading.Lock()
    s = zenoh.open(make_config(listen=[f"tcp/127.0.0.1:{port}"]))

    def cb(sample):
        topic = str(sample.key_expr)[len("barlift/rec1/"):]
        with lock:
            got.append((time.monotonic(), topic, codec.decode(topic, sample.payload.to_bytes())))

    sub = s.declare_subscriber("barlift/rec1/**", cb)
    proc = subprocess.run(
        [sys.executable, "-m", "barlift", "replay", str(path), "--speed", "2", "--listen", "",
         "--connect", f"tcp/127.0.0.1:{port}"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    time.sleep(0.2)
    sub.undeclare()
    s.close()
    states = [m for _, tp, m in got if tp == "toy/state"]
    assert [m.t for m in states] == [m["t"] for m in rec["toy/state"]]
    assert [m.x for m in states] == [m["x"] for m in rec["toy/state"]]
    # original timing at 2x: the 1 s of sim time spans ~0.5 s of wall time
    ts = [w for w, tp, _ in got if tp == "toy/state"]
    assert 0.35 < ts[-1] - ts[0] < 0.9
