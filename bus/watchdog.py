"""Watchdog: hung, stalled and silent nodes of a run (issue 16 item 1).

A node whose process is alive (its liveliness token is up) can still stop stepping: an
infinite loop or a deadlock inside its ``step``, or, in lockstep, a sample it waits for that
never arrives. Every engine exposes a health snapshot (:meth:`ProcessEngine.health`: per node
its stamp, step count, how long the current ``step`` call has run, and in lockstep the inputs
its next step still waits for); worker processes publish theirs as a heartbeat on
``_ctl/health/<process>`` every ``heartbeat_period(timeout)``. The launcher feeds the snapshots
to :class:`Watchdog`, which names, once ``timeout`` (``[deploy] loss_timeout``) of wall time has
passed without progress:

- a node **hung** inside ``step`` (its current call has run longer than ``timeout``; its first
  call, which may load code, ``first_step``), with the inputs the other nodes wait for from it;
- a **silent** process: no heartbeat for ``timeout`` (a process that holds the GIL or is stopped);
- on a loaded machine a process may be starved of CPU for seconds: the wall time of the hung and
  silent rules is reduced by the run-queue wait the caller reports (``waited``,
  :mod:`barlift.bus.runqueue`): time the process's threads were runnable but had no CPU does
  not count as time without progress (a deadlocked, blocked or stopped process does not wait on
  a run queue; a busy loop runs), so a starved node is not declared dead; at most half of the
  window is excused, so a real hang is still named within twice ``timeout`` of wall time;
- a lockstep **stall**: no node stepped for ``timeout`` while every unfinished node waits for
  an input and the pacing (``--rt-factor``) does not hold them back: each waiting node with the
  input and stamp it waits for, and, when its producer already produced that stamp, that the
  sample was lost on the way. (A node that could step but does not — its process's thread is
  blocked elsewhere — is slow, not stalled; its heartbeat shows it alive.)

Pure bookkeeping over snapshots and times given by the caller (no clock, no I/O).
"""

from __future__ import annotations

from collections.abc import Callable


def heartbeat_period(timeout: float) -> float:
    """How often a process reports its health (s): four times per ``timeout``, within [0.02, 0.5]."""
    return min(0.5, max(0.02, timeout / 4.0))


class Watchdog:
    """Verdicts over the health snapshots of every node of a run.

    ``plan``: the run's :class:`barlift.bus.engine.Plan` (producers of topics, tick);
    ``timeout``: wall seconds without progress before a node is declared hung, stalled or silent;
    ``lockstep``: apply the stall rule (in realtime nodes step on the clock, independently);
    ``first_step``: the bound for a node's first step instead of ``timeout`` (it may load or
    compile code that ``warmup`` did not; ``[deploy] start_timeout``)."""

    def __init__(self, plan, timeout: float, lockstep: bool = True, first_step: float | None = None):
        self.plan = plan
        self.timeout = float(timeout)
        self.first_step = max(self.timeout, float(first_step or 0.0))
        self.lockstep = lockstep
        self._progress = None
        self._since: float | None = None
        #: the nodes named by the last verdict
        self.culprits: list[str] = []

    def check(self, now: float, health: dict[str, dict], silent: dict[str, tuple[float, list[str], bool]] | None = None,
              held_until: float | None = None, waited: Callable[[str, float], float] | None = None) -> str | None:
        """A verdict (the reason the run must stop), or None while every node makes progress.

        ``now``: wall time (s, any clock, the one of ``silent`` and ``held_until``);
        ``health``: node -> snapshot (:meth:`ProcessEngine.health`; ``busy`` brought up to ``now``);
        ``silent``: process -> (seconds since its last heartbeat or since the start, its nodes,
        whether it was ever heard: if not, it may still be starting, and ``first_step`` applies); ``held_until``: the wall time until which pacing holds the
        slowest node back (no stall before it + timeout); ``waited(name, window)``: the run-queue
        wait (s) of the process of node or process ``name`` in the last ``window`` s (None: 0)."""
        tick = self.plan.tick
        live = {n: h for n, h in health.items() if not h.get("done")}

        def starved(name: str, window: float) -> float:
            # at most half the window is excused: a verdict comes within 2 x timeout of wall
            # time whatever the load (a thread that wakes often waits on the run queue at every
            # wake-up of a loaded machine, a sleeping loop too)
            return min(waited(name, window), 0.5 * window) if waited is not None and window > 0.0 else 0.0

        bound = {n: self.timeout if h.get("steps") else self.first_step for n, h in live.items()}
        wait = {n: starved(n, h.get("busy", 0.0)) for n, h in live.items() if h.get("busy", 0.0) > bound[n]}
        hung = sorted((n for n, w in wait.items() if live[n]["busy"] - w > bound[n]), key=lambda n: -live[n]["busy"])
        if hung:
            self.culprits = hung
            parts = [f"node {n} hung: its step from t = {live[n]['t'] * tick:.3f} s has not returned for "
                     f"{live[n]['busy']:.2f} s" + (f" ({wait[n]:.2f} s of it waiting for a CPU)" if wait[n] >= 0.01 else "")
                     for n in hung]
            waits = self._waits(live, only_from=set(hung))
            return "; ".join(parts) + (f" ({waits})" if waits else "")
        for proc, (age, nodes, heard) in sorted((silent or {}).items()):
            bound = self.timeout if heard else self.first_step
            if age > bound and age - (w := starved(proc, age)) > bound:
                self.culprits = list(nodes)
                return (f"node {', '.join(nodes)} silent: process {proc} sent no heartbeat for {age:.2f} s "
                        f"(alive but not running" + (f"; {w:.2f} s of it waiting for a CPU)" if w >= 0.01 else ")"))
        if not self.lockstep or not live or not all(h.get("waits") for h in live.values()):
            # a node inside its step is not stalled (the hung rule watches it), and a node that
            # could step but has not is slow (its thread is busy elsewhere), not stalled
            self._progress = None
            return None
        progress = tuple(sorted((n, h["steps"]) for n, h in health.items()))
        if progress != self._progress:
            self._progress, self._since = progress, now
            return None
        since = max(self._since, held_until) if held_until is not None else self._since
        if now - since <= self.timeout:
            return None
        lost = self._lost(live, health)
        if lost:
            self.culprits = sorted({n for n, *_ in lost})
            return "; ".join(
                f"node {n} waits for {tp} @ {s * tick:.3f} s, which {p} produced (it is at t = {tp_t * tick:.3f} s) "
                f"but never arrived: the sample was lost" for n, tp, s, p, tp_t in lost
            ) + f" (no step for {now - since:.2f} s)"
        waiting = sorted(n for n, h in live.items() if h.get("waits"))
        self.culprits = waiting or sorted(live)
        return f"run stalled: no step for {now - since:.2f} s; {self._waits(live) or 'no node waits for an input'}"

    def _waits(self, live: dict[str, dict], only_from: set[str] | None = None) -> str:
        """'A waits for topic @ t s from P, ...' for the waiting nodes (inputs from ``only_from``),
        and 'B is held: its process is inside P's step' for nodes sharing a hung node's thread."""
        tick = self.plan.tick
        out = []
        for n in sorted(live):
            for tp, s in live[n].get("waits") or ():
                p = self.plan.producers.get(tp, ("?",))[0]
                if only_from is None or p in only_from:
                    out.append(f"{n} waits for {tp} @ {s * tick:.3f} s from {p}")
            held = live[n].get("held_by")
            if held and not live[n].get("waits") and (only_from is None or held in only_from):
                out.append(f"{n} is held: its process is inside {held}'s step")
        return ", ".join(out)

    def _lost(self, live: dict[str, dict], health: dict[str, dict]) -> list[tuple]:
        """(node, topic, stamp, producer, producer's stamp) for every input a node waits for
        whose producer already published that stamp."""
        out = []
        for n in sorted(live):
            for tp, s in live[n].get("waits") or ():
                p = self.plan.producers.get(tp, (None,))[0]
                hp = health.get(p)
                if hp is not None and hp["t"] >= s:
                    out.append((n, tp, s, p, hp["t"]))
        return out
