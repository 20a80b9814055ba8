"""The closed process's precomputed step order (bus/schedule.py, ProcessEngine._run_closed).

An in-process run has every producer in its own process, so the lockstep engine's choice of the
next step depends on the stamps alone and is computed before the run. These tests check that
the order computed is the order the engine finds at run time (so the same steps take the same
inputs), that each topic's ring is deep enough (the exact lag on small graphs worked by hand),
that the end moving earlier mid-run (``stop_after_settled``) ends every node where the engine
ends it, that a malformed sample fails the run naming it, and that paper and toy recordings are
the same bytes either way.
"""

from __future__ import annotations

import pytest

from barlift.bridges.mcapio import deterministic_view
from barlift.bus.engine import Abort, LocalTransport, Plan, ProcessEngine, Runner
from barlift.bus.messages import ToyForce, ToyState
from barlift.bus.node import Node
from barlift.bus.schedule import build_schedule
from tests.conftest import run


class Source(Node):
    """No inputs; ``toy/force`` = its step count; at ``settle_at`` (s) it reports ``settled``."""

    kind = "test-source"

    def __init__(self, name, scenario, params):
        super().__init__(name, scenario, params)
        self.outputs = {"toy/force": ToyForce}
        self.n = 0
        self.settle_at = params.get("settle_at")
        self.bad_at = params.get("bad_at")

    def initial(self):
        return {"toy/force": self.msg(ToyForce, f=0.0)}

    def step(self, t, dt, inputs):
        self.n += 1
        if self.settle_at is not None and abs(self.t_out - self.settle_at) < 1e-9:
            self.event("settled")
        f = "not a number" if self.bad_at is not None and abs(self.t_out - self.bad_at) < 1e-9 else float(self.n)
        return {"toy/force": self.msg(ToyForce, f=f)}


class Sink(Node):
    """Takes ``toy/force``; ``toy/state.x`` = the force it took, ``v`` = the stamp it took it at."""

    kind = "test-sink"

    def __init__(self, name, scenario, params):
        super().__init__(name, scenario, params)
        self.inputs = {"toy/force": ToyForce}
        self.outputs = {"toy/state": ToyState}
        self.took: list[tuple[float, float]] = []

    def initial(self):
        return {"toy/state": self.msg(ToyState, x=0.0, v=0.0)}

    def step(self, t, dt, inputs):
        f = inputs["toy/force"]
        self.took.append((t, f.t, f.f))
        return {"toy/state": self.msg(ToyState, x=f.f, v=f.t)}


def engine(order: tuple[str, ...], periods: dict[str, float], duration: float, closed: bool, **params):
    nodes = {}
    for name in order:
        cls = Source if name == "src" else Sink
        nodes[name] = cls(name, None, params if cls is Source else {})
    plan = Plan.build(nodes, periods, 0.001, duration)
    return ProcessEngine([nodes[n] for n in order], plan, LocalTransport(), closed=closed,
                         stop_after_settled=params.get("stop_after", 0.0))


def recorded_engine(source_cls) -> tuple[ProcessEngine, list]:
    """A closed process of ``source_cls`` (1 ms) and a sink (10 ms) over 1 s, every sample
    recorded; the list the recorder's three entry points append (topic, stamp, data) to."""
    got: list = []
    nodes = {"src": source_cls("src", None, {}), "sink": Sink("sink", None, {})}
    plan = Plan.build(nodes, {"src": 0.001, "sink": 0.01}, 0.001, 1.0)
    plan.set_recording(0.0, {}, [])
    tr = LocalTransport(sink=lambda *a: got.append(a), selected=lambda *a: got.append(a), selected_many=got.extend)
    return ProcessEngine([nodes["src"], nodes["sink"]], plan, tr, closed=True), got


def step_log(eng: ProcessEngine) -> list[tuple[str, int]]:
    """Run ``eng``; the (node, stamp) of every step in the order they ran."""
    log = []
    orig = Runner.step

    def logged(self, inputs, periods=1):
        log.append((self.node.name, self.t))
        return orig(self, inputs, periods)

    Runner.step = logged
    try:
        eng.run()
    finally:
        Runner.step = orig
    return log


@pytest.mark.parametrize("order", [("src", "sink"), ("sink", "src")])
def test_depth_and_cycle_of_a_fast_source_and_a_slow_sink(order):
    """Source every tick, sink every 10 ticks. Source first: on each of the sink's steps the
    source is one stamp ahead (it won the tie at the common stamp), so a sample is read with the
    next one already out: depth 2. Sink first: it reads at the tie, before the source: depth 1.
    Either way a cycle is the source's 10 steps and the sink's one."""
    src, snk = order.index("src"), order.index("sink")
    periods = [1, 1]
    periods[snk] = 10
    inputs = [[], []]
    inputs[snk] = [(src, 1, "toy/force")]
    sch = build_schedule(periods, inputs, end=10_000)
    assert sch is not None
    assert sch.depth == {"toy/force": 2 if src == 0 else 1}
    assert sorted(sch.cycle) == sorted([src] * 10 + [snk])


def test_an_order_that_does_not_repeat_soon_enough_is_left_to_the_engine():
    """Periods of 7 and 11 ticks repeat every 77 ticks (18 steps); with room for fewer steps
    than that, no order is computed (the engine then finds each step at run time)."""
    inputs = [[], [(0, 7, "x")]]
    assert build_schedule([7, 11], inputs, end=10**6, max_steps=10) is None
    sch = build_schedule([7, 11], inputs, end=10**6)
    assert sch.cycle.count(0) == 11 and sch.cycle.count(1) == 7


@pytest.mark.parametrize("order", [("src", "sink"), ("sink", "src")])
@pytest.mark.parametrize("periods", [{"src": 0.001, "sink": 0.01}, {"src": 0.01, "sink": 0.001},
                                     {"src": 0.003, "sink": 0.007}])
def test_the_order_computed_is_the_order_the_engine_finds(order, periods):
    """The closed process steps in the order the engine finds at run time (stamp by stamp),
    and each of the sink's steps takes the same sample (the producer's at ⌊t / P⌋·P)."""
    dyn = engine(order, periods, 0.5, closed=False)
    cl = engine(order, periods, 0.5, closed=True)
    assert cl.closed_schedule() is not None and dyn.closed_schedule() is None
    a, b = step_log(dyn), step_log(cl)
    assert a == b and len(a) > 100
    took_dyn = dyn.runners[order.index("sink")].node.took
    took_cl = cl.runners[order.index("sink")].node.took
    assert took_dyn == took_cl
    P = round(periods["src"] * 1000)
    for t, stamp, _ in took_cl:  # the lockstep rule: the sample stamped ⌊t / P⌋·P
        assert round(stamp * 1000) == (round(t * 1000) // P) * P


def test_the_end_moved_by_settled_ends_every_node_where_the_engine_does():
    """``settled`` at 0.2 s with 0.05 s more: the end moves from 1 s to 0.25 s mid-run. The
    closed process skips the steps past it and ends each node at the stamp the engine does."""
    runs = {}
    for closed in (False, True):
        eng = engine(("src", "sink"), {"src": 0.001, "sink": 0.01}, 1.0, closed=closed, settle_at=0.2, stop_after=0.05)
        log = step_log(eng)
        runs[closed] = (log, [(r.node.name, r.t, r.done) for r in eng.runners])
    assert runs[True] == runs[False]
    assert runs[True][1] == [("src", 250, True), ("sink", 250, True)]


def test_a_malformed_sample_fails_the_closed_run_naming_it():
    """A sample that does not decode as its topic's type is dropped and counted; the step that
    needs it fails naming the node, the topic, the stamp and its producer."""
    eng = engine(("src", "sink"), {"src": 0.001, "sink": 0.01}, 1.0, closed=True, bad_at=0.02)
    with pytest.raises(RuntimeError, match=r"node sink takes toy/force @ 0\.020 s, which src published but was "
                                           r"dropped as malformed \(1 sample"):
        eng.run()
    assert eng.runners[1].dropped == {"toy/force": 1}


def test_a_failing_step_still_hands_every_recorded_sample_over():
    """The source fails in its step to t = 0.5 s. The recorder gets every sample made before
    it — those of the last batch too, which the failure cut short (ProcessEngine._run_closed
    hands them over a batch at a time)."""

    class Failing(Source):
        def step(self, t, dt, inputs):
            if abs(self.t_out - 0.5) < 1e-9:
                raise RuntimeError("source failed")
            return super().step(t, dt, inputs)

    eng, got = recorded_engine(Failing)
    with pytest.raises(RuntimeError, match="source failed"):
        eng.run()
    stamps = {tp: sorted(s for t, s, _ in got if t == tp) for tp in ("toy/force", "toy/state")}
    assert stamps["toy/force"] == list(range(0, 500))
    # the sink's step from 0.49 s (force @ 0.49) comes before the source's from 0.499 s
    assert stamps["toy/state"] == list(range(0, 501, 10))


def test_a_supervisor_hands_over_what_a_stuck_process_recorded():
    """The source blocks inside its step to t = 0.5 s (a hung node whose thread may never come
    back). The supervising thread hands the recorder every sample made before it
    (ProcessEngine.hand_off_pending); when the step does return, after the abort, its outputs
    are not published and nothing is handed over twice."""
    import threading

    gate, inside = threading.Event(), threading.Event()

    class Stuck(Source):
        def step(self, t, dt, inputs):
            if abs(self.t_out - 0.5) < 1e-9:
                inside.set()
                gate.wait(30.0)
            return super().step(t, dt, inputs)

    eng, got = recorded_engine(Stuck)
    errors: list = []
    th = threading.Thread(target=lambda: errors.append(pytest.raises(Abort, eng.run).value), daemon=True)
    th.start()
    assert inside.wait(30.0)
    eng.abort("node src hung")
    eng.hand_off_pending()
    forces = sorted(s for t, s, _ in got if t == "toy/force")
    assert forces == list(range(0, 500))  # every one before the hang, the last batch too
    gate.set()
    th.join(30.0)
    assert "node src hung" in str(errors[0])
    assert sorted(s for t, s, _ in got if t == "toy/force") == forces  # no more, none twice


def test_a_process_with_inputs_from_elsewhere_is_not_closed():
    """The sink alone (its producer is in another process): no precomputed order."""
    src, snk = Source("src", None, {}), Sink("sink", None, {})
    plan = Plan.build({"src": src, "sink": snk}, {"src": 0.001, "sink": 0.01}, 0.001, 1.0)
    assert ProcessEngine([snk], plan, LocalTransport(), closed=True).closed_schedule() is None
    assert ProcessEngine([src, snk], plan, LocalTransport(), closed=True).closed_schedule() is not None
    # paced lockstep finds each step at run time (it sleeps between them)
    assert ProcessEngine([src, snk], plan, LocalTransport(), closed=True, rt_factor=1.0).closed_schedule() is None


@pytest.mark.parametrize("scenario,duration", [("toy", "2.0"), ("paper", "2.0")])
def test_closed_and_found_orders_record_the_same(tmp_path, monkeypatch, scenario, duration):
    """In-process runs of the toy and the paper scenario record the same bytes with the order
    precomputed and found at each step (the paper run: 11 nodes of 5 periods, decimated
    outputs, the recorder's own periods)."""
    views = {}
    for flag in ("1", "0"):
        monkeypatch.setenv("BARLIFT_CLOSED_SCHEDULE", flag)
        res, path = run(scenario, tmp_path, name=f"{scenario}{flag}", inproc=True, overrides=[f"run.duration={duration}"])
        assert res.sim_time == pytest.approx(float(duration)), res.reason
        views[flag] = deterministic_view(path)
    assert views["1"] == views["0"]
    assert sum(map(len, views["1"].values())) > 100
