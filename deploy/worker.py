"""A worker process: hosts some nodes of a run and runs them over Zenoh.

Started by the launcher as ``python -m barlift.deploy.worker PLAN.json PROCESS``, or by
``barlift node NAME`` for one node on another host. Sequence: build the nodes from the resolved
scenario, compile them (``warmup``), open the Zenoh session, declare subscriptions, publishers
and one liveliness token per node, pass the start barrier, wait for ``start``, run, report
``done`` and wait for ``exit``. A lost launcher (its liveliness token disappears) ends the
worker; Ctrl-C or SIGTERM aborts it.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
import traceback

import zenoh

from barlift.bus.engine import Abort, ProcessEngine
from barlift.bus.session import key, make_config
from barlift.bus.zenoh_transport import Barrier, ZenohTransport

from . import scenario as scn
from .build import make_plan

LAUNCHER_TOKEN = "_launcher"


def set_parent_death_signal() -> None:
    """Linux: receive SIGTERM when the parent (launcher) dies, so no worker outlives a run."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
    except OSError:
        pass


def run_worker(plan_doc: dict, proc: str) -> int:
    sc, _ = scn.load(text=plan_doc["scenario"])
    run_id = plan_doc["run_id"]
    plan, nodes, _ = make_plan(sc)
    names = plan_doc["processes"][proc]
    mine = [nodes[n] for n in names]
    for n in mine:
        n.warmup()
    cfg = make_config(
        connect=plan_doc.get("connect") or [],
        shm=plan_doc.get("shm", False),
        config_file=plan_doc.get("zenoh_config") or None,
    )
    session = zenoh.open(cfg)
    mode = plan_doc.get("mode", sc.run.mode)
    transport = ZenohTransport(session, run_id, shm=plan_doc.get("shm", False))
    engine = ProcessEngine(mine, plan, transport, mode=mode, rt_factor=plan_doc.get("rt_factor", 0.0),
                           stop_after_settled=sc.run.stop_after_settled)
    start = threading.Event()
    exit_ev = threading.Event()
    t0 = [0.0]

    def on_ctl(sample: zenoh.Sample) -> None:
        what = str(sample.key_expr).rsplit("/", 1)[-1]
        if what == "start":
            try:
                t0[0] = float(sample.payload.to_bytes().decode())
            except ValueError:
                t0[0] = time.time()
            start.set()
        elif what == "abort":
            engine.abort(sample.payload.to_bytes().decode() or "aborted by the launcher")
            exit_ev.set()
        elif what == "exit":
            exit_ev.set()

    ctl = session.declare_subscriber(key(run_id, "_ctl/*"), on_ctl)
    tokens = [session.liveliness().declare_token(key(run_id, f"_alive/{n}")) for n in names]

    node_proc = {n: p for p, ns in plan_doc["processes"].items() for n in ns}
    finished: set[str] = set()  # processes that reported done: their tokens go away normally

    def on_done(sample: zenoh.Sample) -> None:
        finished.add(str(sample.key_expr).rsplit("/", 1)[-1])

    def on_alive(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            who = str(sample.key_expr).rsplit("/", 1)[-1]
            if who == LAUNCHER_TOKEN:
                engine.abort("launcher lost")
                exit_ev.set()
                start.set()
            elif who not in names and node_proc.get(who) not in finished and mode == "realtime":
                # realtime: the controller's failsafe reacts; lockstep: the launcher stops the run
                engine.node_lost(who)

    done_sub = session.declare_subscriber(key(run_id, "_ctl/done/*"), on_done)

    alive = session.liveliness().declare_subscriber(key(run_id, "_alive/*"), on_alive)

    def on_signal(signum, frame):
        engine.abort(f"signal {signum}")
        exit_ev.set()
        start.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    rc = 0
    done_pub = session.declare_publisher(key(run_id, f"_ctl/done/{proc}"))
    try:
        barrier = Barrier(session, run_id, proc, list(plan_doc["processes"]))
        barrier.wait(plan_doc.get("start_timeout", 60.0), abort=lambda: engine.abort_reason is not None)
        while not start.wait(0.05):
            if engine.abort_reason:
                raise Abort(engine.abort_reason)
        if engine.abort_reason:
            raise Abort(engine.abort_reason)
        engine.start(t0[0])
        if mode == "realtime":
            engine._run_realtime(None)
        else:
            engine._run_lockstep(None)
        engine.publish_status()
        done_pub.put(json.dumps({"end": engine.plan.end}).encode())
        # stay up (session open, token declared) until the launcher says exit or is lost:
        # our last samples must reach the recorder, and our token's loss would look like a crash
        while not exit_ev.wait(0.5):
            pass
    except Abort as e:
        print(f"barlift worker {proc}: aborted: {e}", file=sys.stderr)
        rc = 3
    except Exception:  # noqa: BLE001 - report any node failure by name, then exit non-zero
        print(f"barlift worker {proc} (nodes {', '.join(names)}) failed:", file=sys.stderr)
        traceback.print_exc()
        rc = 2
    finally:
        engine.close()
        for tok in tokens:
            try:
                tok.undeclare()
            except Exception:  # noqa: BLE001
                pass
        for obj in (alive, ctl, done_sub):
            try:
                obj.undeclare()
            except Exception:  # noqa: BLE001
                pass
        transport.close()
        session.close()
    return rc


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print("usage: python -m barlift.deploy.worker PLAN.json PROCESS", file=sys.stderr)
        return 2
    set_parent_death_signal()
    # hand the GIL to Zenoh's delivery thread quickly (default 5 ms would add up to a
    # whole switch interval of latency to every hop while the node computes)
    sys.setswitchinterval(float(os.environ.get("BARLIFT_SWITCH_INTERVAL", "0.0002")))
    with open(argv[0]) as f:
        plan_doc = json.load(f)
    return run_worker(plan_doc, argv[1])


if __name__ == "__main__":
    sys.exit(main())
