"""A worker process: hosts some nodes of a run and runs them over Zenoh.

Started by the launcher as ``python -m barlift.deploy.worker PLAN.json PROCESS``, or by
``barlift node NAME`` for one node on another host. Sequence: build the nodes from the resolved
scenario, compile them (``warmup``), open the Zenoh session, declare subscriptions, publishers
and one liveliness token per node, pass the start barrier, wait for ``start``, run, report
``done`` and wait for ``exit``. From the start on, a heartbeat thread publishes the process's
health (``_ctl/health/<process>``, :mod:`barlift.bus.watchdog`) and sends what it recorded, so
the launcher sees a node stuck in its step. A lost launcher (its liveliness token disappears)
ends the worker; Ctrl-C or SIGTERM aborts it; in realtime, ``_ctl/lost`` from the launcher
reports a lost node to its nodes (the controller's failsafe).

Zygote (:func:`zygote_main`; what the launcher forks from itself when its process has no other thread
and never opened a Zenoh session, else ``python -m barlift.deploy.worker --zygote PLAN.json``,
and always with ``BARLIFT_ZYGOTE=exec``): one process with barlift, numpy, scipy, numba and
Zenoh imported once (forked: the launcher's own imports), loads or compiles every node's numba
code (``warmup``) and the payload's initial load, then forks one worker per process the launcher
asks for (stdin: ``PROCESS<TAB>LOG`` lines; stdout: ``pid PROCESS PID`` and ``exit PID STATUS``
lines). A forked worker runs exactly :func:`run_worker`, with the modules and compiled code
already in memory: the start-up of a run costs one import instead of one per process. The
zygote opens no Zenoh session and starts no thread before forking; its workers get SIGTERM if it
dies, and it gets SIGTERM if the launcher dies.
"""

from __future__ import annotations

import json
import os
import select
import signal
import sys
import threading
import time
import traceback
from typing import NoReturn

import msgspec
import zenoh

from barlift.bus.engine import Abort, ProcessEngine
from barlift.bus.gcpolicy import freeze_heap
from barlift.bus.session import TlsParams, key, link_lease, make_config
from barlift.bus.shm_transport import transport_for
from barlift.bus.watchdog import heartbeat_period
from barlift.bus.zenoh_transport import Barrier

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
    if plan_doc.get("mode", sc.run.mode) == "lockstep":
        yield_to_fast_nodes(plan, names)
    # a node started by hand on another host brings its own certificate (barlift node --tls-*)
    tls = msgspec.convert(plan_doc["tls"], TlsParams) if plan_doc.get("tls") else sc.deploy.tls
    cfg = make_config(
        connect=plan_doc.get("connect"),
        listen=plan_doc.get("listen"),
        shm=plan_doc.get("shm", False),
        config_file=plan_doc.get("zenoh_config") or None,
        lease=link_lease(sc.deploy.loss_timeout),
        tls=tls,
        acl=sc.deploy.acl,
    )
    session = zenoh.open(cfg)
    mode = plan_doc.get("mode", sc.run.mode)
    transport = transport_for(session, run_id, plan_doc, proc, mode, shm=plan_doc.get("shm", False))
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
        elif what == "lost" and mode == "realtime":  # the launcher's watchdog or its supervision
            engine.node_lost(sample.payload.to_bytes().decode())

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

    # history: the tokens already up are announced too — a client (of a router) hears of a
    # token's loss only if it heard of the token
    alive = session.liveliness().declare_subscriber(key(run_id, "_alive/*"), on_alive, history=True)

    def on_signal(signum, frame):
        engine.abort(f"signal {signum}")
        exit_ev.set()
        start.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    rc = 0
    done_pub = session.declare_publisher(key(run_id, f"_ctl/done/{proc}"))
    # the heartbeat: this process's health (bus/watchdog.py) for the launcher's watchdog, from
    # a thread of its own, so that it goes on while a node is stuck inside its step
    hb_pub = session.declare_publisher(key(run_id, f"_ctl/health/{proc}"))
    hb_stop = threading.Event()

    def heartbeat() -> None:
        period = heartbeat_period(sc.deploy.loss_timeout)
        while not hb_stop.wait(period):
            try:
                transport.flush()  # what this process recorded reaches the recorder, whatever its nodes do
                hb_pub.put(msgspec.msgpack.encode(engine.health()))
            except Exception:  # noqa: BLE001 - a closing session: the next beat or the end
                pass

    try:
        barrier = Barrier(session, run_id, proc, list(plan_doc["processes"]))
        try:
            barrier.wait(plan_doc.get("start_timeout", 60.0), abort=lambda: engine.abort_reason is not None)
        except RuntimeError:
            raise Abort(f"{engine.abort_reason} (before the start)") from None
        while not start.wait(0.05):
            if engine.abort_reason:
                raise Abort(engine.abort_reason)
        if engine.abort_reason:
            raise Abort(engine.abort_reason)
        threading.Thread(target=heartbeat, name="barlift-heartbeat", daemon=True).start()
        freeze_heap()
        engine.start(t0[0])
        if mode == "realtime":
            engine._run_realtime(None)
        else:
            engine._run_lockstep(None)
        engine.publish_status()
        done_pub.put(json.dumps({"end": engine.plan.end}).encode())
        cpu = os.times()  # for the log (BARLIFT_LOG_DIR): where a run's CPU time goes, by process
        print(f"barlift worker {proc}: CPU {cpu.user:.2f} s user + {cpu.system:.2f} s sys; data path "
              + (f"shared memory {transport.stats}" if getattr(transport, "stats", None) else "Zenoh"),
              file=sys.stderr, flush=True)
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
        hb_stop.set()
        engine.close()
        for tok in tokens:
            try:
                tok.undeclare()
            except Exception:  # noqa: BLE001
                pass
        for obj in (alive, ctl, done_sub, hb_pub):
            try:
                obj.undeclare()
            except Exception:  # noqa: BLE001
                pass
        transport.close()
        try:
            session.close()
        except Exception as e:  # noqa: BLE001 - e.g. a close that times out on links cut under it
            print(f"barlift worker {proc}: closing the Zenoh session: {e}", file=sys.stderr)
    return rc


def yield_to_fast_nodes(plan, names: list[str]) -> None:
    """Lockstep: a process whose nodes all step slower than the fastest node of the run has
    slack (its outputs are used a whole period later), so it lowers its CPU priority (nice
    ``BARLIFT_SLOW_NICE``, default 5; 0 = off). On a machine with fewer cores than processes
    the scheduler then runs the fast exchange loop (vehicles, payload, autopilots) first, and the
    slow nodes (controller, environment, robots, viz) in the gaps. Results do not depend on it."""
    try:
        nice = int(os.environ.get("BARLIFT_SLOW_NICE", "5"))
    except ValueError:
        nice = 5
    fastest = min(sp.period for sp in plan.nodes.values())
    if nice > 0 and names and all(plan.nodes[n].period > fastest for n in names if n in plan.nodes):
        try:
            os.nice(nice)
        except OSError:
            pass


def _switch_interval() -> None:
    # hand the GIL to Zenoh's callback threads (events, control) quickly while a node computes
    sys.setswitchinterval(float(os.environ.get("BARLIFT_SWITCH_INTERVAL", "0.0002")))


def preload(plan_doc: dict) -> None:
    """What every worker of the run would do first: import, build the nodes, compile (numba
    caches) and compute the payload's initial load (cached per process)."""
    from barlift.sims.payload_node import initial_load

    sc, _ = scn.load(text=plan_doc["scenario"])
    _, nodes, _ = make_plan(sc)
    hosted = {n for ns in plan_doc["processes"].values() for n in ns}
    for name in sorted(hosted):
        if name in nodes:
            nodes[name].warmup()
    initial_load(sc)


def _fork_worker(plan_doc: dict, proc: str, log: str) -> int:
    sys.stdout.flush()
    sys.stderr.flush()
    zygote = os.getpid()
    pid = os.fork()
    if pid:
        return pid

    def body() -> int:
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        nul = os.open(os.devnull, os.O_RDONLY)
        os.dup2(nul, 0)
        os.close(nul)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        set_parent_death_signal()
        if os.getppid() != zygote:  # the zygote died before the death signal was armed
            return 3
        _switch_interval()
        return run_worker(plan_doc, proc)

    exit_forked(body)


def exit_forked(body) -> NoReturn:
    """In a forked child: run ``body()`` (it returns the exit status), report anything it
    raises on stderr, flush the standard streams and leave with ``os._exit`` — never running the
    parent's code after the fork (its ``finally`` blocks, atexit handlers, finalisers)."""
    rc = 2
    try:
        rc = body()
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else 1
    except BaseException:  # noqa: BLE001 - report anything, then leave
        traceback.print_exc()
        rc = 2
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except Exception:  # noqa: BLE001
            pass
        os._exit(rc)


def zygote_main(plan_path: str) -> int:
    """Preload, then fork workers on request until stdin closes and every worker has exited.
    Ctrl-C (SIGINT to the whole process group) is ignored here: the workers abort on it, the
    zygote goes on reporting their exit, and the launcher decides when it ends (stdin closes)."""
    set_parent_death_signal()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with open(plan_path) as f:
        plan_doc = json.load(f)
    try:
        preload(plan_doc)
    except Exception:  # noqa: BLE001 - the workers redo it and report the error by node
        traceback.print_exc()
    # what the workers inherit is frozen before the first fork: their collections then never
    # scan it, nor write to (and so copy) its pages (bus/gcpolicy.py)
    freeze_heap()
    out = sys.stdout

    def say(line: str) -> None:
        out.write(line + "\n")
        out.flush()

    say("ready")
    children: dict[int, str] = {}
    buf = b""
    fd = sys.stdin.fileno()
    eof = False
    t_term = None
    while True:
        if not eof:
            r, _, _ = select.select([fd], [], [], 0.02)
            if r:
                chunk = os.read(fd, 4096)
                if not chunk:
                    eof = True
                buf += chunk
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    proc, log = line.decode().split("\t", 1)
                    pid = _fork_worker(plan_doc, proc, log)
                    children[pid] = proc
                    say(f"pid {proc} {pid}")
        else:
            time.sleep(0.02)
        while children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                children.clear()
                break
            if pid == 0:
                break
            children.pop(pid, None)
            say(f"exit {pid} {os.waitstatus_to_exitcode(status)}")
        if eof:
            if not children:
                return 0
            now = time.monotonic()
            if t_term is None:  # the launcher is gone or done: no worker outlives it
                t_term = now
                for pid in children:
                    _kill(pid, signal.SIGTERM)
            elif now - t_term > 3.0:
                for pid in children:
                    _kill(pid, signal.SIGKILL)
                t_term = now


def _kill(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) == 2 and argv[0] == "--zygote":
        return zygote_main(argv[1])
    if len(argv) != 2:
        print("usage: python -m barlift.deploy.worker PLAN.json PROCESS", file=sys.stderr)
        return 2
    set_parent_death_signal()
    _switch_interval()
    with open(argv[0]) as f:
        plan_doc = json.load(f)
    return run_worker(plan_doc, argv[1])


if __name__ == "__main__":
    # a worker or zygote ends without tearing the interpreter down (~0.5 s of CPU with the
    # nodes' modules and compiled kernels loaded, on the run's closing path): its output flushed,
    # its Zenoh session closed and its workers reaped, nothing else needs it
    _rc = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(_rc if isinstance(_rc, int) else 1)
