"""The worker zygote (deploy/launcher.py, deploy/worker.py): forked from the launcher when that
is safe, an interpreter of its own otherwise, the same run either way.

- ``barlift run paper`` (multi-process, 3 s) forks its zygote from the launcher (its log says
  so) and records exactly what the same run with ``BARLIFT_ZYGOTE=exec`` (a zygote started as
  ``python -m barlift.deploy.worker --zygote``) records;
- a process that has opened a Zenoh session never forks one: the runtime's threads (named
  ``app-0``, ``net-0``, ...) outlive the session and would be missing in the child.
"""

from __future__ import annotations

import os
import subprocess
import sys

from barlift.bridges.mcapio import deterministic_view
from barlift.deploy.outcome import EXIT_CODES


def _run(tmp_path, name: str, zygote: str | None):
    logs = tmp_path / f"logs-{name}"
    rec = tmp_path / f"{name}.mcap"
    env = dict(os.environ, BARLIFT_LOG_DIR=str(logs))
    env.pop("BARLIFT_ZYGOTE", None)
    if zygote is not None:
        env["BARLIFT_ZYGOTE"] = zygote
    proc = subprocess.run([sys.executable, "-m", "barlift", "run", "paper", "--duration", "3", "--record", str(rec),
                           "--quiet"], capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == EXIT_CODES["incomplete"], proc.stderr[-3000:]  # 3 s: no landing
    return rec, (logs / "zygote.log").read_text()


def test_forked_and_started_zygote_give_the_same_run(tmp_path):
    rec_fork, log_fork = _run(tmp_path, "fork", None)
    rec_exec, log_exec = _run(tmp_path, "exec", "exec")
    assert "forked from the launcher" in log_fork, log_fork
    assert "forked from the launcher" not in log_exec, log_exec
    a, b = deterministic_view(rec_fork), deterministic_view(rec_exec)
    assert set(a) == set(b) and len(a["payload/state"]) > 100
    for topic in a:
        assert a[topic] == b[topic], f"{topic} differs between the forked and the started zygote"


def test_no_fork_from_a_process_that_opened_a_zenoh_session():
    code = ("import zenoh\nfrom barlift.bus.session import make_config\nfrom barlift.deploy.launcher import _fork_safe\n"
            "before = _fork_safe()\ns = zenoh.open(make_config())\ns.close()\nprint(before, _fork_safe())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["True", "False"], out.stdout + out.stderr
