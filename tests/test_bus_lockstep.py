"""Lockstep engine on the toy plant: determinism, the analytic discrete solution, edge shifts.

The toy plant (mass–spring–damper, 2 ms, exact zero-order-hold integration) and the PD
controller (10 ms) run as separate processes over Zenoh and in-process. The lockstep rule
(DESIGN §4) fixes the discrete solution exactly:

    x[n+1] = Φ x[n] + Γ f(⌊n·2 ms / 10 ms⌋·10 ms),    f(0) = f0,
    f(m·10 ms + 10 ms) = −k_p x(m·10 ms) − k_d v(m·10 ms),

so the recorded trajectory must equal this recursion to rounding (1e-12).
"""

from __future__ import annotations

import numpy as np
import pytest

from barlift.bridges.mcapio import deterministic_view, read_json
from barlift.sims.toy import zoh
from tests.conftest import run

TOY = "toy"


def analytic(m=1.0, c=0.4, k=4.0, x0=1.0, v0=0.0, kp=6.0, kd=2.0, f0=0.0, dt=0.002, pc=5, n=2500):
    phi, gam = zoh(m, c, k, dt)
    s = np.array([x0, v0])
    xs = [s.copy()]
    f = f0
    for i in range(n):
        if i % pc == 0 and i > 0:
            xp = xs[i - pc]  # controller step from (i-pc)·dt used the state stamped (i-pc)·dt
            f = -kp * xp[0] - kd * xp[1]
        s = phi @ s + gam * f
        xs.append(s.copy())
    return np.array(xs)


@pytest.fixture(scope="module")
def toy_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("toy")
    runs = {}
    for label, inproc in (("mp1", False), ("mp2", False), ("in1", True), ("in2", True)):
        res, path = run(TOY, tmp, name=label, inproc=inproc)
        assert res.ok, res.reason
        runs[label] = path
    return runs


def test_runs_leave_the_heap_thawed(toy_runs):
    """The heap each run freezes for its loop (bus/gcpolicy.py) is thawed when the run ends,
    in-process and multi-process (the launcher's own recorder loop): a process that runs one
    run after another (a campaign's Ray worker) still collects each run's reference cycles."""
    import gc

    assert gc.get_freeze_count() == 0


def test_bit_identical_multiprocess_inprocess_twice(toy_runs):
    views = {k: deterministic_view(p) for k, p in toy_runs.items()}
    ref = views["mp1"]
    # and the run's outcome (no mission: `completed`), recorded the same whatever the deployment
    assert set(ref) == {"toy/state", "toy/force", "run/outcome"}
    assert len(ref["toy/state"]) == 2501 and len(ref["toy/force"]) == 501 and len(ref["run/outcome"]) == 1
    assert b'"outcome":"completed"' in ref["run/outcome"][0]
    for k, v in views.items():
        assert v == ref, f"{k} differs from mp1"


def test_matches_analytic_discrete_solution(toy_runs):
    rec = read_json(toy_runs["mp1"])
    xs = np.array([[m["x"], m["v"]] for m in rec["toy/state"]])
    ts = np.array([m["t"] for m in rec["toy/state"]])
    np.testing.assert_allclose(ts, np.arange(2501) * 0.002, atol=1e-12)
    ref = analytic()
    np.testing.assert_allclose(xs, ref, rtol=0, atol=1e-12)
    # and it is a decaying closed-loop response (k_eff = 10 N/m, c_eff ≈ 2.4 N·s/m)
    assert abs(xs[-1, 0]) < 0.05


PROBES = """
[run]
duration = 0.1
tick = 0.001
[controller]
kind = "none"
[payload]
enabled = false
[record]
period = 0.0
# a cycle a -> b -> c -> a with three periods, plus a self-contained source d -> a
[nodes.a]
kind = "toy-probe"
period = 0.002
params = { inputs = ["toy/probe/c", "toy/probe/d"] }
[nodes.b]
kind = "toy-probe"
period = 0.005
params = { inputs = ["toy/probe/a"] }
[nodes.c]
kind = "toy-probe"
period = 0.001
params = { inputs = ["toy/probe/b", "toy/probe/a"] }
[nodes.d]
kind = "toy-probe"
period = 0.003
params = { inputs = [] }
"""

PERIOD = {"a": 2, "b": 5, "c": 1, "d": 3}
INPUTS = {"a": ["c", "d"], "b": ["a"], "c": ["b", "a"], "d": []}


@pytest.mark.parametrize("inproc", [False, True], ids=["multiprocess", "inproc"])
def test_every_edge_shifts_by_one_producer_period(tmp_path, inproc):
    res, path = run(PROBES, tmp_path, inproc=inproc)
    assert res.ok, res.reason
    rec = read_json(path)
    for node, period in PERIOD.items():
        steps = rec[f"toy/probe/{node}"][1:]
        # the node stepped from every multiple of its period to the end (100 ms)
        assert [round(m["step_start"] * 1000) for m in steps] == list(range(0, 100 - period + 1, period))
        for m in steps:
            t = round(m["step_start"] * 1000)
            assert round(m["t"] * 1000) == t + period  # outputs stamped t + P
            for src in INPUTS[node]:
                expect = (t // PERIOD[src]) * PERIOD[src]  # largest multiple of the producer period <= t
                assert round(m["used"][f"toy/probe/{src}"] * 1000) == expect, (node, t, src)


def test_recorder_decimation_and_meta(tmp_path):
    res, path = run(TOY, tmp_path, overrides=["record.period=0.02", "run.duration=1.0"])
    assert res.ok
    rec = read_json(path)
    ts = [round(m["t"] * 1000) for m in rec["toy/state"]]
    assert ts == list(range(0, 1001, 20))
    meta = rec["run/meta"][0]
    assert meta["mode"] == "lockstep" and meta["seed"] == 0 and "[nodes.plant]" in meta["scenario"]
