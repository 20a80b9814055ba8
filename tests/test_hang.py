"""Hung and silent nodes are detected within ``[deploy] loss_timeout`` (issue 16 item 1).

A plug-in node (``tests.faulty_nodes:HangingController``, replacing the toy's PD controller)
stops returning from its step at t = 1 s, through the real launcher, multi-process and
in-process: the run stops naming the node and what waits for it, within the loss timeout plus
the watchdog's check period (with a generous margin for a loaded machine), and the recording
reads back with the mcap library up to the last complete step.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

from barlift.bridges.mcapio import read_json
from barlift.bus.watchdog import heartbeat_period
from barlift.deploy import scenario as scn
from barlift.deploy.launcher import Launcher

ROOT = Path(__file__).resolve().parents[1]
LOSS = 1.0
#: the watchdog sees a hang at most one heartbeat plus one supervision tick (0.02 s) late; the
#: rest is room for a loaded machine (scheduling, Zenoh delivery), not part of the rule
BOUND = LOSS + heartbeat_period(LOSS) + 0.02 + 2.0


def _run(tmp_path, how: str, inproc: bool):
    mark = tmp_path / "hang.mark"
    sc, text = scn.load("toy", [
        "run.duration=20.0",
        f"deploy.loss_timeout={LOSS}",
        'nodes.pd.kind="tests.faulty_nodes:HangingController"',
        f'nodes.pd.params={{kp = 6.0, kd = 2.0, at = 1.0, how = "{how}", mark = "{mark}"}}',
    ])
    path = tmp_path / "hang.mcap"
    res = Launcher(sc, text, record=str(path), inproc=inproc, quiet=True).run()
    return res, path, float(mark.read_text())


@pytest.mark.parametrize("how,inproc", [("loop", False), ("deadlock", False), ("loop", True)])
def test_a_hung_node_stops_the_run_naming_it(tmp_path, monkeypatch, how, inproc):
    monkeypatch.setenv("PYTHONPATH", str(ROOT))  # the worker processes import the plug-in
    t_start = time.time()
    res, path, hung_at = _run(tmp_path, how, inproc)
    assert not res.ok
    assert "node pd hung" in res.reason and res.lost == ["pd"], res.reason
    # what waits for it: the plant, for the controller's force of the step that never ended
    # (in-process: the plant cannot step either, the one engine thread is inside pd's step)
    expect = "plant is held: its process is inside pd's step" if inproc else "plant waits for toy/force @ 1.010 s from pd"
    assert expect in res.reason, res.reason
    assert hung_at > t_start
    # time the hung thread spent runnable without a CPU (a loaded machine) is not counted as
    # time without progress (bus/runqueue.py): the verdict comes that much later, and says so
    starved = re.search(r"\(([0-9.]+) s of it waiting for a CPU\)", res.reason)
    assert res.detected_at - hung_at <= BOUND + (float(starved[1]) if starved else 0.0), (res.detected_at - hung_at, res.reason)
    rec = read_json(path)  # the file is finished and readable
    lost = [e for e in rec["run/events"] if e["kind"] == "node_lost"]
    assert [e["node"] for e in lost] == ["pd"] and "hung" in lost[0]["detail"]
    # every step before the hang was recorded: the plant (2 ms) runs up to t = 1 s plus at most
    # one controller period (it had the controller's sample for [1.00, 1.01))
    ts = [m["t"] for m in rec["toy/state"]]
    assert ts == sorted(ts)
    assert ts[-1] <= 1.01 + 1e-9
    forces = [m["t"] for m in rec["toy/force"]]
    assert forces[-1] == pytest.approx(1.0)  # the last complete controller step


def test_a_stopped_process_is_silent_and_named(tmp_path, monkeypatch):
    """SIGSTOP of a worker: alive for Zenoh (its token stays until the session lease ends)
    but sending nothing; the missing heartbeat names its node."""
    import signal

    from tests.conftest import signal_during_run

    sc, text = scn.load("toy", ["run.duration=30.0", f"deploy.loss_timeout={LOSS}"])
    path = tmp_path / "stop.mcap"
    launcher = Launcher(sc, text, record=str(path), quiet=True, rt_factor=10.0)
    res, stopped = signal_during_run(launcher, "pd", signal.SIGSTOP, timeout=60)
    assert not res.ok
    assert "node pd silent" in res.reason and res.lost == ["pd"], res.reason
    assert res.detected_at - stopped <= BOUND
    rec = read_json(path)
    assert [e["node"] for e in rec["run/events"] if e["kind"] == "node_lost"] == ["pd"]
    assert len(rec["toy/state"]) > 100
    assert launcher.children["pd"].poll() is not None  # killed at the end, stopped or not


def test_a_lost_sample_stalls_lockstep_and_is_named(tmp_path, monkeypatch):
    """A transport that loses one sample (the controller's force stamped 0.5 s): the plant
    waits for it forever; the watchdog names the plant, the input and its producer."""
    from barlift.bus.engine import LocalTransport
    from barlift.deploy import launcher as launcher_mod

    class Lossy(LocalTransport):
        def publish(self, topic, stamp, msg, periodic):
            if topic == "toy/force" and stamp == 500:
                return
            super().publish(topic, stamp, msg, periodic)

    monkeypatch.setattr(launcher_mod, "LocalTransport", Lossy)
    sc, text = scn.load("toy", ["run.duration=5.0", f"deploy.loss_timeout={LOSS}"])
    path = tmp_path / "lost.mcap"
    t0 = time.time()
    res = Launcher(sc, text, record=str(path), inproc=True, quiet=True).run()
    assert not res.ok
    assert "node plant waits for toy/force @ 0.500 s, which pd produced" in res.reason, res.reason
    assert "the sample was lost" in res.reason and res.lost == ["plant"]
    assert res.detected_at - t0 <= BOUND + 5.0  # the run itself takes a few tenths of a second before
    rec = read_json(path)
    assert [e["node"] for e in rec["run/events"] if e["kind"] == "node_lost"] == ["plant"]
    assert max(m["t"] for m in rec["toy/state"]) == pytest.approx(0.5)


def _plan():
    sc, _ = scn.load("toy", [])
    from barlift.deploy.build import make_plan

    return make_plan(sc)[0]


def test_watchdog_rules_on_snapshots():
    """The verdicts themselves, on synthetic snapshots (no clock): what counts as hung, silent
    or stalled, and what does not (a node still starting, a node that is slow, not stuck)."""
    from barlift.bus.watchdog import Watchdog

    plan = _plan()
    dog = Watchdog(plan, timeout=1.0, first_step=30.0)

    def h(t, steps, busy=0.0, waits=()):
        return {"t": t, "steps": steps, "done": False, "busy": busy, "waits": [list(w) for w in waits]}

    # first step / initial(): the start-up bound applies, not loss_timeout
    assert dog.check(0.0, {"plant": h(0, 0, busy=5.0), "pd": h(0, 0)}) is None
    assert "node plant hung" in dog.check(0.0, {"plant": h(0, 0, busy=31.0), "pd": h(0, 0)})
    assert "node pd hung" in dog.check(0.0, {"plant": h(10, 5), "pd": h(10, 1, busy=1.5)})
    # a process never heard from may still be starting; one heard from then quiet is silent
    assert dog.check(0.0, {}, {"pd": (5.0, ["pd"], False)}) is None
    assert "node pd silent" in dog.check(0.0, {}, {"pd": (1.5, ["pd"], True)})
    # no progress while one node could step: slow, not stalled
    dog = Watchdog(plan, timeout=1.0)
    snap = {"plant": h(500, 250, waits=[("toy/force", 500)]), "pd": h(500, 50)}
    assert dog.check(0.0, snap) is None and dog.check(5.0, snap) is None
    # everyone waits and nothing moves for more than the timeout: stalled; the producer had
    # published the stamp the plant waits for, so that sample was lost
    snap = {"plant": h(500, 250, waits=[("toy/force", 500)]), "pd": h(510, 51, waits=[("toy/state", 510)])}
    assert dog.check(10.0, snap) is None and dog.check(10.9, snap) is None
    v = dog.check(11.1, snap)
    assert "node plant waits for toy/force @ 0.500 s, which pd produced" in v and dog.culprits == ["plant"]
    # CPU starvation is not a hang: the run-queue wait of the window is not counted
    dog = Watchdog(plan, timeout=1.0)
    starved = {"plant": h(10, 5), "pd": h(10, 1, busy=1.8)}
    assert dog.check(0.0, starved, waited=lambda name, window: 1.5 if name == "pd" else 0.0) is None
    v = dog.check(0.0, {"plant": h(10, 5), "pd": h(10, 1, busy=3.0)}, waited=lambda name, window: 1.2)
    assert "node pd hung" in v and "(1.20 s of it waiting for a CPU)" in v
    # at most half the window is excused: within 2 x timeout whatever the load
    assert "node pd hung" in dog.check(0.0, {"plant": h(10, 5), "pd": h(10, 1, busy=2.1)}, waited=lambda name, window: window)
    assert dog.check(0.0, {}, {"w": (1.8, ["pd"], True)}, waited=lambda name, window: 2.5) is None
    assert "node pd silent" in dog.check(0.0, {}, {"w": (2.1, ["pd"], True)}, waited=lambda name, window: 2.5)
    # pacing (--rt-factor) holding the nodes back is not a stall
    dog = Watchdog(plan, timeout=1.0)
    assert dog.check(0.0, snap) is None and dog.check(5.0, snap, held_until=4.5) is None
