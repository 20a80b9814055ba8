"""A node started by hand (``barlift node``), as on another host: the launcher leaves it out
(``barlift run --external NAME``), the node asks the launcher for the run's scenario and process
map, joins the start barrier, and the run — over real Zenoh sessions on loopback — is
bit-identical to the same scenario in one process."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time

from barlift.bridges.mcapio import deterministic_view
from tests.conftest import run


def test_external_node_joins_the_run_and_changes_nothing(tmp_path):
    path = tmp_path / "ext.mcap"
    launcher = subprocess.Popen(
        [sys.executable, "-m", "barlift", "run", "toy", "--external", "pd", "--duration", "5",
         "--set", 'run.run_id="ext1"', "--record", str(path)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(launcher.stderr), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60.0
        endpoint = None
        while endpoint is None and time.monotonic() < deadline and launcher.poll() is None:
            m = re.search(r"barlift node NAME --run-id ext1 --connect (tcp/127\.0\.0\.1:\d+)", "".join(err))
            endpoint = m.group(1) if m else None
            time.sleep(0.05)
        assert endpoint, "".join(err)
        node = subprocess.run(
            [sys.executable, "-m", "barlift", "node", "pd", "--run-id", "ext1", "--connect", endpoint],
            capture_output=True, text=True, timeout=120,
        )
        assert node.returncode == 0, node.stderr[-3000:]
        assert launcher.wait(timeout=60) == 0, "".join(err)[-3000:]
    finally:
        if launcher.poll() is None:
            launcher.kill()
        reader.join(5)
    res, ref = run("toy", tmp_path, name="ref", overrides=["run.duration=5"], inproc=True)
    assert res.ok, res.reason
    a, b = deterministic_view(path), deterministic_view(ref)
    assert set(a) == set(b) and a["toy/state"]
    for topic in a:
        assert a[topic] == b[topic], f"{topic} differs with an external node"


def test_external_node_of_an_unknown_run_fails_clearly():
    p = subprocess.run([sys.executable, "-m", "barlift", "node", "pd", "--run-id", "nope", "--timeout", "1"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "no launcher of run 'nope' answered" in p.stderr


def test_run_refuses_an_unknown_external_node():
    p = subprocess.run([sys.executable, "-m", "barlift", "run", "toy", "--external", "nosuch", "--duration", "1"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "nosuch" in p.stderr and "not nodes of the scenario" in p.stderr
