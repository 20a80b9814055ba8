"""Launcher: runs a scenario's nodes as processes (or in-process), records, and supervises.

Multi-process (default, one process per node unless ``[deploy] processes`` groups them): the
launcher opens a Zenoh peer session listening on a loopback port (or as its Zenoh config says:
:mod:`barlift.deploy.endpoints`), writes the run plan, starts
one worker per process (``python -m barlift.deploy.worker``), waits until every node's
liveliness token is up and the start barrier has passed, sends ``start`` and then only watches:
progress (sim time, real-time factor, stage), child processes, liveliness tokens and the
processes' heartbeats (:mod:`barlift.bus.watchdog`). A node whose process exits, whose token
disappears before it reported ``done``, or that is hung, silent or stalled stops the run within
``[deploy] loss_timeout`` (2 s by default), is named in the error, and the exit status is
non-zero; in realtime the run goes on in failsafe for ``[deploy] failsafe_grace`` first. The
recorder lives in the launcher's process, flushing its chunks every ``RECORD_FLUSH`` s (in-process
runs: in a child process of it, :class:`barlift.bridges.recorder.RecorderProcess`) and is closed
on every exit path. Ctrl-C (SIGINT, to the launcher or its whole process group) and SIGTERM stop
everything the same way. No worker outlives the launcher (parent-death signal) and no Zenoh
shared-memory segment created by the run is left behind.
"""

from __future__ import annotations

import datetime as _dt
import glob
import json
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import zenoh

import barlift
from barlift.bus import codec
from barlift.bus.engine import Abort, LocalTransport, ProcessEngine
from barlift.bus.gcpolicy import freeze_heap, thaw_heap
from barlift.bus.messages import RunEvent, RunMeta
from barlift.bus.runqueue import RunQueueWait
from barlift.bus.session import key
from barlift.bus.shm_transport import ShmTransport, bus_for_run
from barlift.bus.watchdog import Watchdog
from barlift.bus.zenoh_transport import Barrier, ZenohTransport

from . import outcome
from .build import LAUNCHER, make_plan, process_map
from .endpoints import run_bus
from .scenario import Scenario
from .worker import LAUNCHER_TOKEN


@dataclass
class RunResult:
    ok: bool
    reason: str = ""
    sim_time: float = 0.0
    wall_time: float = 0.0
    events: list = field(default_factory=list)
    record_path: str | None = None
    failsafe: bool = False
    lost: list = field(default_factory=list)
    run_id: str = ""
    #: wall-clock time (time.time()) at which a node loss was detected
    detected_at: float | None = None
    #: completed / incomplete / failsafe / failed, why, the time settled and the report's
    #: metrics ({} without a recording or the mission's topics): barlift.deploy.outcome
    outcome: str = ""
    outcome_reason: str = ""
    settled_time: float | None = None
    metrics: dict = field(default_factory=dict)
    #: wall time (s) from t = 0 (the start) to the end of the last step: the loop alone, without
    #: the start-up before it and the closing part after it (0 if the run did not start)
    loop_time: float = 0.0

    @property
    def rtf(self) -> float:
        return self.sim_time / self.wall_time if self.wall_time > 0 else 0.0


class Progress:
    """Progress line: sim time, real-time factor, stage."""

    def __init__(self, duration: float, quiet: bool = False, stream=None):
        self.duration = duration
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.t_wall0 = time.time()
        self.last = 0.0
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def show(self, sim_t: float, stage: str = "", force: bool = False) -> None:
        if self.quiet:
            return
        now = time.time()
        every = 0.5 if self.tty else 10.0
        if not force and now - self.last < every:
            return
        self.last = now
        wall = now - self.t_wall0
        rtf = sim_t / wall if wall > 0 else 0.0
        line = f"t = {sim_t:7.2f} / {self.duration:.1f} s   {rtf:6.2f}x real time   stage: {stage or '-'}"
        if self.tty:
            print("\r" + line, end="", file=self.stream, flush=True)
        else:
            print(line, file=self.stream, flush=True)

    def close(self) -> None:
        if self.tty and not self.quiet:
            print(file=self.stream)


class _ZygoteChild:
    """A worker forked by the zygote (see :mod:`barlift.deploy.worker`), with the part of the
    ``subprocess.Popen`` interface the launcher uses: ``pid``, ``returncode``, ``poll``,
    ``wait``, ``terminate``, ``kill``."""

    def __init__(self, zygote: _Zygote, proc: str):
        self.zygote = zygote
        self.proc = proc
        self.pid: int | None = None
        self.returncode: int | None = None
        self._exited = threading.Event()

    def _exit(self, rc: int) -> None:
        self.returncode = rc
        self._exited.set()

    def poll(self) -> int | None:
        if self.returncode is None and self.zygote.dead and self.pid is not None:
            try:  # not our child: it can no longer be reaped once the zygote is gone
                os.kill(self.pid, 0)
            except ProcessLookupError:
                self._exit(-signal.SIGTERM)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        while not self._exited.wait(0.05):
            if self.poll() is not None:
                break
            if end is not None and time.monotonic() > end:
                raise subprocess.TimeoutExpired(f"worker {self.proc}", timeout)
        return self.returncode

    def _signal(self, sig: int) -> None:
        if self.pid is not None and self.returncode is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self._signal(signal.SIGTERM)

    def kill(self) -> None:
        self._signal(signal.SIGKILL)


#: BLAS/OpenMP thread pools of the worker processes: one thread each (a node steps small
#: matrices; with one process per node on a few cores, pooled threads only contend). An
#: explicit setting in the environment is kept.
_WORKER_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def worker_env() -> dict[str, str]:
    """The environment of a worker process (the launcher's, one BLAS thread by default)."""
    env = dict(os.environ)
    for k in _WORKER_THREADS:
        env.setdefault(k, "1")
    return env


class _ForkedZygote:
    """The part of ``subprocess.Popen`` that :class:`_Zygote` uses (stdin, stdout, wait, kill),
    for a zygote forked from this process: pid, and the pipes to its stdin and from its stdout."""

    def __init__(self, pid: int, stdin_fd: int, stdout_fd: int):
        self.pid = pid
        self.stdin = os.fdopen(stdin_fd, "wb")
        self.stdout = os.fdopen(stdout_fd, "rb")
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if end is not None and time.monotonic() > end:
                raise subprocess.TimeoutExpired("worker zygote", timeout)
            time.sleep(0.01)
        return self.returncode

    def kill(self) -> None:
        if self.returncode is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def _fork_safe() -> bool:
    """This process may fork the zygote itself: ``BARLIFT_ZYGOTE`` is not ``exec``, no Python
    thread runs but this one (no recorder or live-server thread) and every native thread is
    unnamed (it has the process's own name: OpenBLAS's pools, which its fork handler restarts
    in the child). A Zenoh runtime names its threads (``app-0``, ``net-0``, ``acc-0``, ...) and
    keeps them after its session closes: a child forked from a process that ever opened a
    session inherits a runtime without its threads, and its own sessions never open (a test
    process that ran a launcher before, a Python program that talks to the bus)."""
    if os.environ.get("BARLIFT_ZYGOTE", "1") == "exec" or threading.active_count() != 1:
        return False
    try:
        me = Path(f"/proc/self/task/{threading.get_native_id()}/comm").read_text()
        return all(Path(f"/proc/self/task/{t}/comm").read_text() == me for t in os.listdir("/proc/self/task"))
    except OSError:
        return False


class _Zygote:
    """The launcher's end of the worker zygote: forked from the launcher (``fork=True``: the
    modules it already imported are the zygote's, no second interpreter start-up and import),
    or ``python -m barlift.deploy.worker --zygote`` (see :mod:`barlift.deploy.worker`)."""

    def __init__(self, plan_file: Path, log: Path, pass_fds: tuple[int, ...] = (), fork: bool = False):
        from .worker import exit_forked, set_parent_death_signal, zygote_main

        self.log = open(log, "wb")  # noqa: SIM115 - closed in close()
        if fork:
            self.p = self._fork(plan_file, zygote_main, exit_forked)
        else:
            self.p = subprocess.Popen(
                [sys.executable, "-m", "barlift.deploy.worker", "--zygote", str(plan_file)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log, preexec_fn=set_parent_death_signal,
                env=worker_env(), pass_fds=pass_fds,
            )
        self.children: dict[str, _ZygoteChild] = {}
        self.by_pid: dict[int, _ZygoteChild] = {}
        self.dead = False
        self.lock = threading.Condition()
        self.reader = threading.Thread(target=self._read, name="barlift-zygote", daemon=True)
        self.reader.start()

    def _fork(self, plan_file: Path, zygote_main, exit_forked) -> _ForkedZygote:
        """Fork the zygote: its stdin and stdout are pipes from and to this process, its stderr
        the log; it runs :func:`barlift.deploy.worker.zygote_main` and leaves with ``os._exit``
        (no atexit handler, finaliser or buffered file of this process runs in it)."""
        in_r, in_w = os.pipe()
        out_r, out_w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # the zygote

            def body() -> int:
                os.dup2(in_r, 0)
                os.dup2(out_w, 1)
                os.dup2(self.log.fileno(), 2)
                for fd in (in_r, in_w, out_r, out_w):
                    os.close(fd)
                # the standard streams on fds 0-2 (this process's may be replaced, e.g. by a
                # test runner's capture)
                sys.stdin = open(0, closefd=False)  # noqa: SIM115
                sys.stdout = open(1, "w", closefd=False)  # noqa: SIM115
                sys.stderr = open(2, "w", closefd=False)  # noqa: SIM115
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                print(f"worker zygote forked from the launcher (pid {os.getppid()})", file=sys.stderr, flush=True)
                for k in _WORKER_THREADS:  # what worker_env gives an exec'd zygote
                    os.environ.setdefault(k, "1")
                return zygote_main(str(plan_file))

            exit_forked(body)
        os.close(in_r)
        os.close(out_w)
        return _ForkedZygote(pid, in_w, out_r)

    def _read(self) -> None:
        for raw in self.p.stdout:
            parts = raw.decode(errors="replace").split()
            with self.lock:
                if len(parts) == 3 and parts[0] == "pid" and parts[1] in self.children:
                    c = self.children[parts[1]]
                    c.pid = int(parts[2])
                    self.by_pid[c.pid] = c
                elif len(parts) == 3 and parts[0] == "exit" and int(parts[1]) in self.by_pid:
                    self.by_pid[int(parts[1])]._exit(int(parts[2]))
                self.lock.notify_all()
        with self.lock:
            self.dead = True
            self.lock.notify_all()

    def spawn(self, proc: str, log: Path) -> _ZygoteChild:
        c = _ZygoteChild(self, proc)
        with self.lock:
            self.children[proc] = c
        self.p.stdin.write(f"{proc}\t{log}\n".encode())
        self.p.stdin.flush()
        return c

    def wait_pids(self, timeout: float) -> bool:
        """Wait until every spawned worker has its pid (False: the zygote died or timed out)."""
        end = time.monotonic() + timeout
        with self.lock:
            while any(c.pid is None for c in self.children.values()):
                if self.dead or time.monotonic() > end:
                    return False
                self.lock.wait(0.05)
        return True

    def close(self) -> None:
        """Stdin closed: the zygote stops its remaining workers and exits."""
        try:
            self.p.stdin.close()
        except OSError:
            pass
        try:
            self.p.wait(5.0)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait()
        self.reader.join(1.0)
        self.log.close()


#: wall seconds between chunk flushes of a recorder in the launcher's process: a SIGKILL of the
#: launcher leaves an MCAP file readable (without its summary) up to about this long before
RECORD_FLUSH = 0.5


def _shm_segments() -> set[str]:
    return set(glob.glob("/dev/shm/*zenoh*"))


class Launcher:
    """One run of a scenario. ``run()`` returns a :class:`RunResult`."""

    def __init__(self, sc: Scenario, text: str, *, record: str | None = None, inproc: bool = False,
                 mode: str | None = None, rt_factor: float = 0.0, quiet: bool = False,
                 external: list[str] | None = None, zenoh_config: str | None = None, foxglove: str | None = None):
        self.sc = sc
        #: ``[HOST:]PORT`` of the live Foxglove server (None: the scenario's ``[viz] foxglove``)
        self.foxglove = foxglove
        self.live_port: int | None = None
        self.text = text
        self.record_path = record
        self.inproc = inproc
        self.mode = mode or sc.run.mode
        self.rt_factor = rt_factor
        self.quiet = quiet
        self.external = list(external or [])
        self.zenoh_config = zenoh_config or sc.deploy.zenoh_config or None
        self.run_id = sc.run.run_id or secrets.token_hex(4)
        self.plan, self.nodes, _ = make_plan(sc)
        unknown = [n for n in self.external if n not in self.nodes]
        if unknown:
            raise ValueError(f"external node(s) {unknown}: not nodes of the scenario (nodes: {sorted(self.nodes)})")
        if self.external and inproc:
            raise ValueError("external nodes need a multi-process run (not --inproc)")
        #: processes started here (external nodes are started by hand, `barlift node`)
        self.procs = process_map(sc, [n for n in self.nodes if n not in self.external], inproc)
        self.events: list[RunEvent] = []
        self.stage = ""
        self.lock = threading.Lock()
        self.recorder = None
        self._stop_reason: str | None = None
        self.progress_t = 0.0
        #: set while a multi-process run is up: launcher endpoint and worker processes
        self.endpoint: str | None = None
        self.children: dict[str, subprocess.Popen] = {}
        #: the lockstep data path between the processes started here ("shm" | "zenoh"; "" in-process)
        self.data_path = ""
        #: multi-process: the Zenoh configs and endpoints (refuses a bad config or TLS file now)
        self.bus = None if self._in_process() else run_bus(sc.deploy, self.zenoh_config)

    # -- shared pieces ---------------------------------------------------------------------
    def _meta(self) -> RunMeta:
        return RunMeta(scenario=self.text, seed=self.sc.run.seed, version=barlift.__version__, mode=self.mode,
                       started=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"), run_id=self.run_id)

    def _in_process(self) -> bool:
        return set(self.procs) == {LAUNCHER} and not self.external

    def _open_recorder(self):
        """The recorder: in the launcher's process for multi-process runs (its samples arrive over
        Zenoh), in a child process for in-process runs (``BARLIFT_RECORDER_PROCESS=0``: in the
        launcher's process too), so that the nodes' process does not also encode and write."""
        if self.record_path:
            from barlift.bridges.recorder import Recorder, RecorderProcess

            child = self._in_process() and os.environ.get("BARLIFT_RECORDER_PROCESS", "1") != "0"
            live = self._live_spec()
            if child:  # finishes the file whatever happens to this process (the pipe closes)
                self.recorder = RecorderProcess(self.record_path, self.plan, self._meta(), live=live)
                self.live_port = self.recorder.live_port
            else:  # dies with this process: chunks on disk at least every RECORD_FLUSH s
                server = live.start() if live is not None else None
                self.recorder = Recorder(self.record_path, self.plan, self._meta(), flush_every=RECORD_FLUSH, live=server)
                self.live_port = server.port if server is not None else None
            if live is not None:  # also with --quiet: the one line a viewer needs
                print(f"Foxglove live view: ws://{live.host}:{self.live_port} (Foxglove: Open connection -> "
                      f"Foxglove WebSocket)", file=sys.stderr, flush=True)
        elif self._live_spec() is not None:
            raise ValueError("the live Foxglove server serves the recorder's stream: give a recording path")

    # -- live Foxglove view (barlift.bridges.live) -----------------------------------------
    def _live_spec(self):
        """The live server to start (``--foxglove`` or ``[viz] foxglove``), or None."""
        spec = self.foxglove if self.foxglove is not None else self.sc.viz.foxglove
        if not spec:
            return None
        from barlift.bridges.live import LiveSpec, parse_endpoint
        from barlift.controller.controller_node import ControllerNode, steerable

        host, port = parse_endpoint(spec)
        steer = any(isinstance(n, ControllerNode) for n in self.nodes.values())
        return LiveSpec(host, port, self.sc.viz.foxglove_rate, self.mode,
                        steerable(self.sc.controller, self.sc.landing) if steer else None)

    def _live_commands(self, send) -> None:
        """Route the live server's commands (msgpack ControllerCommand) to ``send(bytes)``: the
        controller's bus input (Zenoh key, or the in-process engine)."""
        rec = self.recorder
        if hasattr(rec, "command_sink"):
            rec.command_sink = send
        elif getattr(rec, "live", None) is not None and rec.live.steering is not None:
            rec.live.steering.send = send

    def _close_live(self) -> None:
        live = getattr(self.recorder, "live", None)
        if live is not None:
            live.stop()

    def _on_event(self, ev: RunEvent) -> None:
        with self.lock:
            self.events.append(ev)
        if ev.kind == "settled" and self.sc.run.stop_after_settled > 0:
            end = int(round(ev.t / self.plan.tick)) + int(round(self.sc.run.stop_after_settled / self.plan.tick))
            if end < self.plan.end:
                self.plan.end = end
        if not self.quiet and ev.kind not in ("stop",):
            print(f"[t = {ev.t:8.3f} s] event {ev.kind} from {ev.node or '?'}: {ev.detail}", file=sys.stderr)

    def _stage(self) -> str:
        rec = self.recorder
        st = getattr(rec, "last_status", None) if rec else None
        return getattr(st, "stage", "") if st is not None else self.stage

    def _failsafe(self) -> bool:
        return any(e.kind == "failsafe" for e in self.events)

    def _watchdog(self) -> Watchdog:
        d = self.sc.deploy
        return Watchdog(self.plan, d.loss_timeout, lockstep=self.mode != "realtime", first_step=d.start_timeout)

    def _held_until(self, t_start: float, health: dict[str, dict]) -> float | None:
        """Pacing (``--rt-factor``): the monotonic time before which the slowest node may not
        step (a run paced slower than real time is not stalled while it waits)."""
        ts = [h["t"] for h in health.values() if not h.get("done")]
        if self.rt_factor <= 0 or not ts:
            return None
        return t_start + min(ts) * self.plan.tick / self.rt_factor

    def stop(self, reason: str) -> None:
        """Ask the run to stop (from any thread): it ends ``failed`` with ``reason``."""
        self._stop_reason = reason

    def _request_stop(self, signum, frame) -> None:
        self._stop_reason = "interrupted (SIGINT)" if signum == signal.SIGINT else f"terminated (signal {signum})"

    # -- run -------------------------------------------------------------------------------
    def run(self) -> RunResult:
        old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        if threading.current_thread() is threading.main_thread():
            for s in old:
                signal.signal(s, self._request_stop)
        shm_before = _shm_segments()
        t_wall0 = time.time()
        # multi-process: the plan and the worker zygote first, forked while this process has
        # one thread and no file of the run open (_MultiProcessRun)
        mp = None if self._in_process() else _MultiProcessRun(self)
        try:
            self._open_recorder()
        except BaseException:
            if mp is not None:
                mp.close()
            raise
        res = None
        try:
            if mp is None:
                res = self._run_inproc()
            else:
                res = self._run_multiprocess(mp)
        finally:
            outcome.conclude(self, res)  # decides the outcome, records it, closes the recorder
            self._close_live()
            if threading.current_thread() is threading.main_thread():
                for s, h in old.items():
                    signal.signal(s, h)
            for seg in _shm_segments() - shm_before:
                try:
                    os.unlink(seg)
                except OSError:
                    pass
        res.wall_time = time.time() - t_wall0
        res.events = list(self.events)
        res.record_path = self.record_path
        res.failsafe = res.failsafe or self._failsafe()
        res.run_id = self.run_id
        if res.failsafe and res.ok:
            res.ok = False
            res.reason = res.reason or "the run ended in failsafe"
        if res.outcome == "failed" and res.ok:  # e.g. a node_error (outcome.decide: the one rule)
            res.ok = False
            res.reason = res.outcome_reason
        return res

    def _run_inproc(self) -> RunResult:
        """All nodes in this process: the engine runs in a thread of its own, this thread
        supervises it (stop requests, the watchdog of hung and stalled nodes, progress)."""
        sink = self.recorder.put if self.recorder else None
        transport = LocalTransport(sink=sink, selected=getattr(self.recorder, "put_selected", None),
                                   selected_many=getattr(self.recorder, "put_selected_many", None))
        engine = ProcessEngine(list(self.nodes.values()), self.plan, transport, mode=self.mode,
                               rt_factor=self.rt_factor, stop_after_settled=self.sc.run.stop_after_settled)
        engine.on_event = self._on_event
        self._live_commands(lambda data: engine.deliver("controller/command", None, data))
        prog = Progress(self.sc.run.duration, self.quiet)
        dog = self._watchdog()
        rq = RunQueueWait()  # CPU starvation is not a hang (bus/runqueue.py)
        failure: list[BaseException] = []
        loop_end: list[float] = []

        def run_engine():
            try:
                engine.run()
            except BaseException as e:  # noqa: BLE001 - handed to the supervising thread
                failure.append(e)
            finally:
                loop_end.append(time.monotonic())

        freeze_heap()
        th = threading.Thread(target=run_engine, name="barlift-engine", daemon=True)
        th.start()
        try:
            while th.is_alive():
                th.join(0.02)
                if self._stop_reason and engine.abort_reason is None:
                    engine.abort(self._stop_reason)
                if engine.started_at is not None and th.is_alive():
                    health = engine.health()
                    now = time.monotonic()
                    rq.sample(LAUNCHER, os.getpid(), now)
                    verdict = dog.check(now, health, held_until=self._held_until(engine.started_at, health),
                                        waited=lambda _name, window, now=now: rq.waited(LAUNCHER, window, now))
                    if verdict:
                        detected = time.time()
                        engine.abort(verdict)
                        engine.hand_off_pending()  # its thread may never leave the hung step
                        self._record_loss(dog.culprits, verdict, engine.progress())
                        return RunResult(False, verdict, sim_time=engine.progress(), lost=list(dog.culprits),
                                         detected_at=detected)
                prog.show(engine.progress(), self._stage())
            if failure:
                if isinstance(failure[0], Abort):
                    return RunResult(False, str(failure[0]), sim_time=engine.progress())
                e = failure[0]  # a node raised: the run failed (its outcome says why)
                return RunResult(False, f"node error: {type(e).__name__}: {e}", sim_time=engine.progress())
        finally:
            thaw_heap()
            engine.close()
            prog.show(engine.progress(), self._stage(), force=True)
            prog.close()
        return RunResult(True, sim_time=self.plan.end * self.plan.tick,
                         loop_time=loop_end[0] - engine.started_at if loop_end and engine.started_at else 0.0)

    def _record_loss(self, nodes: list[str], reason: str, t: float) -> None:
        """A ``node_lost`` event per node (detail: the reason), recorded at sim time ``t``."""
        stamp = int(t / self.plan.tick)
        for n in nodes:
            ev = RunEvent(t=stamp * self.plan.tick, k=0, kind="node_lost", detail=reason, node=n)
            with self.lock:
                self.events.append(ev)
            if self.recorder is not None:
                self.recorder.put("run/events", stamp, codec.encode(ev))

    def _run_multiprocess(self, run: _MultiProcessRun) -> RunResult:
        try:
            res = run.execute()
        finally:
            run.close()
        if self._stop_reason and self.children:  # interrupted: how each process ended
            res.reason += "; " + ", ".join(f"{p}: exit {c.returncode}" for p, c in sorted(self.children.items()))
        return res


class _MultiProcessRun:
    """One multi-process run of a :class:`Launcher`, in the order :meth:`execute` calls the
    parts: open the launcher's bus side (session, subscribers, plan queryable, tokens), the
    engine of the nodes hosted in the launcher's process, the plan file, start the worker
    processes, wait for the start barrier and every node's token, send ``start``, supervise
    until every process reported ``done`` (or fail naming what was lost), stop; :meth:`close`
    releases everything on every exit path."""

    def __init__(self, launcher: Launcher):
        self.L = launcher
        sc = launcher.sc
        self.run_id = launcher.run_id
        self.tmp = tempfile.TemporaryDirectory(prefix="barlift-")
        #: the workers' output (BARLIFT_LOG_DIR: kept there)
        self.log_dir = Path(os.environ.get("BARLIFT_LOG_DIR") or self.tmp.name)
        # every process of the run, the external ones too (the start barrier waits for all)
        self.all_procs = {**launcher.procs, **{f"external-{n}": [n] for n in launcher.external}}
        self.node_proc = {n: p for p, ns in self.all_procs.items() for n in ns}
        self.everyone = sorted(self.all_procs)
        self.local_nodes = [launcher.nodes[n] for n in launcher.procs.get(LAUNCHER, [])]
        self.workers = [p for p in launcher.procs if p != LAUNCHER]
        self.children = launcher.children
        self.logs: dict[str, Path] = {}
        self.done: set[str] = set()
        self.lost: list[str] = []
        self.alive_now: set[str] = set()
        self.status_t: dict[str, float] = {}
        self.rec = None  # the launcher's recorder, opened after the zygote forks (execute)
        self.prefix = f"barlift/{self.run_id}/"
        self.prog = Progress(sc.run.duration, launcher.quiet)
        self.session = None
        self.subs: list = []
        self.ctl = None
        self.token = None
        self.local_tokens: list = []
        self.engine: ProcessEngine | None = None
        self.eng_thread_exc: list = []
        self.zygote: _Zygote | None = None
        #: process -> (time.monotonic() of its last heartbeat, its health snapshot)
        self.health_rx: dict[str, tuple[float, dict]] = {}
        self.watchdog = launcher._watchdog()
        self.runqueue = RunQueueWait()  # CPU starvation of local processes is not a hang
        self.t_go: float | None = None
        self.realtime = launcher.mode == "realtime"
        #: realtime: nodes whose loss was handled (the run goes on in failsafe), and since when
        self.handled: set[str] = set()
        self.failsafe_since: float | None = None
        self.failsafe_until = 0.0
        self.failsafe_reason = ""
        #: shared-memory mailboxes between the processes started here ([deploy] bus, None: Zenoh)
        self.shm_bus = bus_for_run(sc.deploy.bus, launcher.mode, launcher.plan, launcher.procs)
        self.fds = tuple(self.shm_bus.fds()) if self.shm_bus is not None else ()
        launcher.data_path = "shm" if self.shm_bus is not None else "zenoh"
        self.plan_file = self.write_plan()
        if self.workers and os.environ.get("BARLIFT_ZYGOTE", "1") != "0" and _fork_safe():
            # the zygote forked from here: it preloads (builds the nodes, loads their compiled
            # code) while this process opens the recorder and the bus (no second interpreter)
            self.log_dir.mkdir(parents=True, exist_ok=True)
            self.zygote = _Zygote(self.plan_file, self.log_dir / "zygote.log", self.fds, fork=True)

    def execute(self) -> RunResult:
        self.rec = self.L.recorder
        self.open_bus()
        self.start_local_engine()
        failed = self.start_processes(self.plan_file) or self.wait_ready()
        if failed is not None:
            return failed
        self.go()
        failed = self.supervise()
        if failed is not None:
            return failed
        loop_time = time.monotonic() - self.t_go
        res = self.finish()
        res.loop_time = loop_time
        return res

    # -- bus side of the launcher ---------------------------------------------------------
    def open_bus(self) -> None:
        L, run_id = self.L, self.run_id
        bus = L.bus
        self.session = session = zenoh.open(bus.config)
        L.endpoint = self.endpoint = bus.endpoint
        # the recorder's samples come on _rec/** (periodic topics, decimated at the source);
        # sporadic topics (events, node status, ...) on their own keys
        sporadic = {"run/events", "node/*/status"} | {tp for sp in L.plan.nodes.values() for tp in sp.sporadic}
        self.subs = [
            session.declare_subscriber(f"{self.prefix}_rec/**", self.on_data, allowed_origin=zenoh.Locality.REMOTE),
            *[session.declare_subscriber(key(run_id, tp), self.on_data, allowed_origin=zenoh.Locality.REMOTE)
              for tp in sorted(sporadic)],
            session.declare_subscriber(key(run_id, "_ctl/done/*"), self.on_done),
            session.declare_subscriber(key(run_id, "_ctl/health/*"), self.on_health),
            session.liveliness().declare_subscriber(key(run_id, "_alive/*"), self.on_alive, history=True),
        ]
        self.ctl = session.declare_publisher(key(run_id, "_ctl/run"))
        # what an external node (`barlift node NAME --run-id ... --connect ...`) asks for: the
        # run's resolved scenario and process map (it takes part in the start barrier with them)
        self.run_doc = json.dumps({
            "scenario": L.text, "mode": L.mode, "rt_factor": L.rt_factor, "shm": L.sc.deploy.shm,
            "start_timeout": L.sc.deploy.start_timeout,
            "processes": self.all_procs,
        }).encode()
        self.subs.append(session.declare_queryable(key(run_id, "_ctl/plan"), self.on_plan_query))
        self.token = session.liveliness().declare_token(key(run_id, f"_alive/{LAUNCHER_TOKEN}"))

    def on_data(self, sample: zenoh.Sample) -> None:
        rec = self.rec
        topic = str(sample.key_expr)[len(self.prefix):]
        if topic.startswith("_rec/_batch/"):  # recorded samples of one process (see zenoh_transport)
            if rec is not None:
                try:
                    rec.put_many(msgspec.msgpack.decode(sample.payload.to_bytes()))
                except Exception:  # noqa: BLE001 - never let a bad sample kill the Zenoh thread
                    pass
            return
        if topic.startswith("_rec/"):
            topic = topic[len("_rec/"):]
        elif topic.startswith("_"):
            return
        try:
            data = sample.payload.to_bytes()
            stamp = codec.unpack_stamp(sample.attachment)
            if topic == "run/events":
                self.L._on_event(codec.decode(topic, data))
            elif topic.startswith("node/"):
                st = codec.decode(topic, data)
                self.status_t[st.node] = st.t
            if rec is not None:
                rec.put(topic, stamp, data)
        except Exception:  # noqa: BLE001 - never let a bad sample kill the Zenoh thread
            pass

    def on_done(self, sample: zenoh.Sample) -> None:
        proc = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.L.lock:
            self.done.add(proc)
        if self.rec is not None:
            procs = self.L.procs
            outs = set()
            for n in procs.get(proc, []) or ([proc[len("external-"):]] if proc.startswith("external-") else []):
                if n in self.L.plan.nodes:
                    outs |= set(self.L.plan.nodes[n].outputs)
            self.rec.producer_done(outs)

    def on_health(self, sample: zenoh.Sample) -> None:
        proc = str(sample.key_expr).rsplit("/", 1)[-1]
        try:
            self.health_rx[proc] = (time.monotonic(), msgspec.msgpack.decode(sample.payload.to_bytes()))
        except Exception:  # noqa: BLE001 - a bad heartbeat counts as a missing one
            pass

    def on_alive(self, sample: zenoh.Sample) -> None:
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        if sample.kind == zenoh.SampleKind.DELETE and who != LAUNCHER_TOKEN:
            with self.L.lock:
                if self.node_proc.get(who) not in self.done and who not in self.lost:
                    self.lost.append(who)
            self.alive_now.discard(who)
        elif sample.kind == zenoh.SampleKind.PUT:
            self.alive_now.add(who)

    def on_plan_query(self, q) -> None:
        try:
            q.reply(q.key_expr, self.run_doc)
        except Exception:  # noqa: BLE001 - a failed reply must not kill the Zenoh thread
            pass

    # -- the nodes hosted in the launcher's process ----------------------------------------
    def start_local_engine(self) -> None:
        L, rec = self.L, self.rec
        if not self.local_nodes:
            return
        for n in self.local_nodes:
            n.warmup()
        if self.shm_bus is not None:
            transport = ShmTransport(self.session, self.run_id, shm=L.sc.deploy.shm, recorder_remote=False,
                                     bus=self.shm_bus.doc(), me=LAUNCHER, node_proc=self.node_proc)
        else:
            transport = ZenohTransport(self.session, self.run_id, shm=L.sc.deploy.shm, recorder_remote=False)
        self.engine = ProcessEngine(self.local_nodes, L.plan, transport, mode=L.mode, rt_factor=L.rt_factor,
                                    stop_after_settled=L.sc.run.stop_after_settled)
        if rec is not None:
            orig, sink = transport.publish, rec.put

            def publish(topic, stamp, msg, periodic, _orig=orig):
                _orig(topic, stamp, msg, periodic)
                sink(topic, stamp, codec.encode(msg))

            transport.publish = publish
        self.engine.on_event = L._on_event
        self.local_tokens = [self.session.liveliness().declare_token(key(self.run_id, f"_alive/{n.name}"))
                             for n in self.local_nodes]

    def _run_local(self) -> None:
        engine = self.engine
        try:
            if self.L.mode == "realtime":
                engine._run_realtime(None)
            else:
                engine._run_lockstep(None)
            engine.publish_status()
            with self.L.lock:
                self.done.add(LAUNCHER)
            if self.rec is not None:
                outs = set()
                for n in self.local_nodes:
                    outs |= set(self.L.plan.nodes[n.name].outputs)
                self.rec.producer_done(outs)
        except Exception as e:  # noqa: BLE001
            self.eng_thread_exc.append(e)

    # -- processes ---------------------------------------------------------------------------
    def write_plan(self) -> Path:
        L = self.L
        plan_doc = {
            "run_id": self.run_id,
            "scenario": L.text,
            "processes": self.all_procs,
            "connect": L.bus.worker_connect,
            "listen": L.bus.worker_listen,
            "shm": L.sc.deploy.shm,
            "mode": L.mode,
            "rt_factor": L.rt_factor,
            "zenoh_config": L.zenoh_config,
            "start_timeout": L.sc.deploy.start_timeout,
            "bus_shm": self.shm_bus.doc() if self.shm_bus is not None else None,
        }
        plan_file = Path(self.tmp.name) / "plan.json"
        plan_file.write_text(json.dumps(plan_doc))
        return plan_file

    def start_processes(self, plan_file: Path) -> RunResult | None:
        """Start one worker per process (forked by one zygote that imports and compiles once:
        forked from this process at the run's start when that is safe (:func:`_fork_safe`), else
        and with BARLIFT_ZYGOTE=exec started as an interpreter of its own; BARLIFT_ZYGOTE=0: one
        fresh interpreter per worker). A failure result, or None."""
        from .worker import set_parent_death_signal

        self.log_dir.mkdir(parents=True, exist_ok=True)
        if self.workers and os.environ.get("BARLIFT_ZYGOTE", "1") != "0" and self.zygote is None:
            self.zygote = _Zygote(plan_file, self.log_dir / "zygote.log", self.fds)
        for proc in self.workers:
            log = self.logs[proc] = self.log_dir / f"{proc}.log"
            if self.zygote is not None:
                self.zygote.spawn(proc, log)
                continue
            self.children[proc] = subprocess.Popen(
                [sys.executable, "-m", "barlift.deploy.worker", str(plan_file), proc],
                stdout=open(log, "wb"), stderr=subprocess.STDOUT, env=worker_env(),  # noqa: SIM115
                preexec_fn=set_parent_death_signal, pass_fds=self.fds,
            )
        if self.zygote is not None:
            if not self.zygote.wait_pids(self.L.sc.deploy.start_timeout):
                self.lost.extend(n for p in self.workers for n in self.L.procs[p])
                zl = (self.log_dir / "zygote.log").read_text(errors="replace")[-3000:]
                return self.fail(f"start failed: the worker zygote did not fork the workers\n{zl}")
            self.children.update(self.zygote.children)
        return None

    def wait_ready(self) -> RunResult | None:
        """Wait for the start barrier (every process, external ones too) and every node's
        liveliness token. A failure result, or None."""
        L = self.L
        if not L.quiet:
            print(f"run {self.run_id} on the bus at {self.endpoint} (watch it live: barlift watch --run-id {self.run_id} "
                  f"--connect {self.endpoint} --foxglove)", file=sys.stderr, flush=True)
        if L.external and not L.quiet:
            print(f"waiting for external nodes {L.external}: start each with\n"
                  f"  barlift node NAME --run-id {self.run_id} --connect {self.endpoint}"
                  + (" --zenoh-config ZENOH_CONFIG" if L.zenoh_config else ""), file=sys.stderr, flush=True)
        barrier = Barrier(self.session, self.run_id, LAUNCHER, self.everyone)
        children = self.children

        def dead_child():
            return any(c.poll() is not None for c in children.values()) or L._stop_reason is not None

        try:
            barrier.wait(L.sc.deploy.start_timeout, abort=dead_child)
        except (RuntimeError, TimeoutError) as e:
            if L._stop_reason:
                return self.fail(L._stop_reason)
            return self._start_failed(f"start failed ({e}); processes exited:")
        # every node's liveliness token must be up before t = 0
        deadline = time.monotonic() + L.sc.deploy.start_timeout
        while not set(L.nodes) <= self.alive_now | {n.name for n in self.local_nodes}:
            if L._stop_reason:
                return self.fail(L._stop_reason)
            if dead_child():  # a worker that gave up (or crashed) after the barrier: its token never comes
                return self._start_failed("start failed (a process exited before its nodes' liveliness came up):")
            if time.monotonic() > deadline:
                missing = sorted(set(L.nodes) - self.alive_now)
                return self.fail(f"no liveliness from nodes {missing}")
            time.sleep(0.01)
        return None

    def _start_failed(self, why: str) -> RunResult:
        """The failure of a start that a process left: ``why``, the exited processes and the
        tail of each one's output; their nodes count as lost."""
        dead = [p for p, c in self.children.items() if c.poll() is not None]
        detail = "; ".join(f"{p}: {self.logs[p].read_text(errors='replace')[-2000:]}" for p in dead)
        self.lost.extend(n for p in dead for n in self.L.procs[p])
        return self.fail(f"{why} {dead} {detail}")

    def go(self) -> None:
        """Send ``start`` (t0 on the wall clock) and start the launcher's own nodes; from now
        on the live server's commands go to the controller (every node is subscribed)."""
        freeze_heap()  # the recorder's and the local nodes' loop
        t0 = time.time() + (0.2 if self.L.mode == "realtime" else 0.0)
        self.session.put(key(self.run_id, "_ctl/start"), str(t0).encode())
        session, command_key = self.session, key(self.run_id, "controller/command")
        self.L._live_commands(lambda data: session.put(command_key, data))
        self.prog.t_wall0 = time.time()
        self.t_go = time.monotonic()
        if self.engine is not None:
            self.engine.start(t0)
            threading.Thread(target=self._run_local, daemon=True).start()
        else:
            self.done.add(LAUNCHER)

    # -- supervision -------------------------------------------------------------------------
    def supervise(self) -> RunResult | None:
        """Watch until every process reported ``done``: a stop request, a process that exited,
        a liveliness token that vanished, a hung, stalled or silent node (the watchdog) or a
        failed local node ends the run (a failure result); progress is shown meanwhile. None
        when the run completed. Realtime: the loss of a node does not stop the run at once
        (:meth:`realtime_loss`): it goes on in failsafe for ``[deploy] failsafe_grace``."""
        L, children, engine = self.L, self.children, self.engine
        loss_timeout = L.sc.deploy.loss_timeout
        while True:
            time.sleep(0.02)
            if L._stop_reason:
                if engine:
                    engine.abort(L._stop_reason)
                return self.fail(L._stop_reason)
            for proc, c in children.items():
                rc = c.poll()
                if rc is not None and proc not in self.done and not set(L.procs[proc]) <= self.handled:
                    time.sleep(min(0.2, loss_timeout / 4))  # its done message may be in flight
                    if proc in self.done:
                        continue
                    names = L.procs[proc]
                    with L.lock:
                        self.lost.extend(n for n in names if n not in self.lost)
                    tail = self.logs[proc].read_text(errors="replace")[-3000:]
                    reason = f"node {', '.join(names)} lost: process exited with status {rc}\n{tail}"
                    if not self.realtime:
                        return self.fail(reason)
                    self.realtime_loss(names, reason)
            with L.lock:
                lost_now = [n for n in self.lost if n not in self.handled]
            if lost_now:
                reason = f"node {', '.join(lost_now)} lost: liveliness token disappeared{self._exit_tails(lost_now)}"
                if not self.realtime:
                    return self.fail(reason)
                self.realtime_loss(lost_now, reason)
            if engine is not None and self.eng_thread_exc:
                self.lost.extend(n.name for n in self.local_nodes)
                return self.fail(f"node in launcher process failed: {self.eng_thread_exc[0]!r}")
            verdict = self.watch()
            if verdict:
                with L.lock:
                    self.lost.extend(n for n in self.watchdog.culprits if n not in self.lost)
                if not self.realtime:
                    return self.fail(verdict)
                self.realtime_loss(self.watchdog.culprits, verdict)
            sim_t = self.sim_time()
            L.progress_t = sim_t
            self.prog.show(sim_t, L._stage())
            gone = {p for p, ns in self.all_procs.items() if ns and set(ns) <= self.handled}
            finished = self.done | gone >= set(self.everyone) | {LAUNCHER}
            if self.failsafe_since is not None and (finished or time.monotonic() > self.failsafe_until):
                return self.end_failsafe()
            if finished:
                return None

    def realtime_loss(self, nodes: list[str], reason: str) -> None:
        """Realtime: ``nodes`` are lost. Recorded (``node_lost``), told to every process
        (``_ctl/lost``: the controller enters its failsafe, the adaptation stages of a lost
        controller hold), and the run goes on for ``[deploy] failsafe_grace`` s — the remaining
        vehicles hold or land — before :meth:`end_failsafe` ends it."""
        new = [n for n in nodes if n not in self.handled]
        if not new:
            return
        self.handled |= set(new)
        self.L._record_loss(new, reason, self.sim_time())
        for n in new:
            self.session.put(key(self.run_id, "_ctl/lost"), n.encode())
            if self.engine is not None:
                self.engine.node_lost(n)
        if self.failsafe_since is None:
            self.failsafe_since = time.time()
            self.failsafe_until = time.monotonic() + self.L.sc.deploy.failsafe_grace
            self.failsafe_reason = reason

    def end_failsafe(self) -> RunResult:
        """The end of a realtime run that lost a node: the failsafe outcome."""
        grace = self.L.sc.deploy.failsafe_grace
        reason = f"failsafe after a node loss ({self.failsafe_reason}); the run went on in failsafe for {grace:g} s"
        ctl_abort = self.session.declare_publisher(key(self.run_id, "_ctl/abort"))
        ctl_abort.put(reason.encode())
        # ok as far as the run's machinery goes (no error): the outcome is decided by the
        # failsafe (outcome.conclude), and Launcher.run then marks the result not ok
        return RunResult(True, reason, sim_time=self.sim_time(), lost=sorted(self.handled),
                         detected_at=self.failsafe_since, failsafe=True)

    def watch(self) -> str | None:
        """The watchdog's verdict over every process's latest heartbeat (and the local
        engine's health): a hung, stalled or silent node, or None."""
        now = time.monotonic()
        health: dict[str, dict] = {}
        silent: dict[str, tuple[float, list[str], bool]] = {}
        for proc, nodes in self.all_procs.items():
            if proc == LAUNCHER or proc in self.done or set(nodes) <= self.handled:
                continue
            rx = self.health_rx.get(proc)
            age = now - (rx[0] if rx is not None else self.t_go)
            silent[proc] = (age, nodes, rx is not None)
            for n, h in (rx[1] if rx is not None else {}).items():
                h = dict(h)
                if h["busy"] > 0:  # the step has gone on since the snapshot was taken
                    h["busy"] += age
                health[n] = h
        if self.engine is not None and LAUNCHER not in self.done:
            health.update(self.engine.health())
        health = {n: h for n, h in health.items() if n not in self.handled}
        rq = self.runqueue
        for proc in silent:
            c = self.children.get(proc)
            rq.sample(proc, getattr(c, "pid", None), now)
        rq.sample(LAUNCHER, os.getpid(), now)

        def waited(name: str, window: float) -> float:
            # name: a process, or a node of one; a heartbeat is late when either end was starved
            # (the launcher's own Zenoh threads receive it)
            return max(rq.waited(self.node_proc.get(name, name), window, now), rq.waited(LAUNCHER, window, now))

        return self.watchdog.check(now, health, silent, self.L._held_until(self.t_go, health), waited)

    def _exit_tails(self, lost: list[str]) -> str:
        """The output of the processes of ``lost`` nodes that have exited (after a short grace
        to let a crashed process finish exiting)."""
        time.sleep(0.05)
        children = self.children
        exited = [p for p in {self.node_proc.get(n) for n in lost} if p in children and children[p].poll() is not None]
        return "".join(f"\n--- {p} (exit status {children[p].returncode}):\n" + self.logs[p].read_text(errors="replace")[-3000:]
                       for p in exited)

    def sim_time(self) -> float:
        """Sim time every node has reached (s): the slowest node status, the local engine."""
        st = self.status_t
        sim_t = min(st.values()) if st else 0.0
        if self.engine is not None:
            sim_t = min(sim_t, self.engine.progress()) if st else self.engine.progress()
        return sim_t

    # -- the end -----------------------------------------------------------------------------
    def finish(self) -> RunResult:
        """Completed: tell the workers to exit and wait for them."""
        self.session.put(key(self.run_id, "_ctl/exit"), b"")
        for c in self.children.values():
            try:
                c.wait(10.0)
            except subprocess.TimeoutExpired:
                c.kill()
        result = RunResult(True, sim_time=self.L.plan.end * self.L.plan.tick)
        self.prog.show(result.sim_time, self.L._stage(), force=True)
        return result

    def fail(self, reason: str) -> RunResult:
        """Abort the run (every process hears ``_ctl/abort``) and record a ``node_lost`` event
        per lost node, at the sim time every node had reached. The recording keeps every
        sample it received (it is not cut back to that time)."""
        detected = time.time()
        with self.L.lock:  # before the abort: the processes that then exit are not lost nodes
            lost = list(self.lost)
        ctl_abort = self.session.declare_publisher(key(self.run_id, "_ctl/abort"))
        ctl_abort.put(reason.encode())
        t = self.sim_time() if self.t_go is not None else 0.0
        self.L._record_loss(lost, reason, t)
        return RunResult(False, reason, sim_time=t, lost=lost, detected_at=detected)

    def close(self) -> None:
        """Stop every process (terminate, then kill after 3 s), the zygote and the local
        engine; undeclare everything; close the session; remove the run's temporary files."""
        self.prog.close()
        thaw_heap()
        children = self.children
        for c in children.values():
            if c.poll() is None:
                c.terminate()
        t_end = time.monotonic() + 3.0
        for c in children.values():
            try:
                c.wait(max(0.05, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.kill()
                c.wait()
        if self.zygote is not None:
            self.zygote.close()
        if self.engine is not None:
            self.engine.abort("run over")
            self.engine.close()
        for tk in self.local_tokens:
            tk.undeclare()
        if self.token is not None:
            self.token.undeclare()
        for s in self.subs:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001
                pass
        if self.ctl is not None:
            self.ctl.undeclare()
        if self.session is not None:
            self.session.close()
        if self.shm_bus is not None:
            self.shm_bus.close()
        self.tmp.cleanup()
