"""Run-queue wait of local processes: how long their threads were runnable but had no CPU.

The watchdog (:mod:`barlift.bus.watchdog`) judges hung and silent nodes by wall time. On a
loaded machine (a campaign on every core, a test suite beside other work) a process can be
starved of CPU for seconds: its heartbeat thread or its node's step is then late although
nothing is wrong. Linux counts, per thread, the time it spent waiting on a run queue
(``/proc/<pid>/task/<tid>/schedstat``, second field, ns; schedstat is in every kernel with
``CONFIG_SCHED_INFO``, which the usual distribution kernels have). A thread that is stuck in
a deadlock, blocked on a lost sample, or stopped (SIGSTOP) does not wait on a run queue; a
busy loop runs. So the wall time a verdict rests on can be reduced by the longest run-queue
wait any thread of the process had in that window: what is left is the time the process could
have used. A real hang is still detected — at ``timeout`` of *available* time, i.e. later by the
factor of the overload — and a starved process is not declared dead.

:class:`RunQueueWait` samples processes (by pid) at most every ``period`` seconds and answers
``waited(key, window, now)``: the largest growth of one thread's run-queue wait over the last
``window`` seconds (0 where schedstat cannot be read: a remote host, another OS).
"""

from __future__ import annotations

import os
from collections import deque


def thread_waits(pid: int) -> dict[int, int] | None:
    """Run-queue wait (ns) of every thread of process ``pid``: {tid: ns}; None if unreadable."""
    base = f"/proc/{pid}/task"
    try:
        tids = os.listdir(base)
    except OSError:
        return None
    out: dict[int, int] = {}
    for t in tids:
        try:
            with open(f"{base}/{t}/schedstat", "rb") as f:
                out[int(t)] = int(f.read().split()[1])
        except (OSError, ValueError, IndexError):
            continue
    return out or None


class RunQueueWait:
    """Run-queue wait history of local processes.

    ``period``: least time between two samples of one process (s); ``keep``: how far back the
    history goes (s; windows longer than that use the oldest sample)."""

    def __init__(self, period: float = 0.2, keep: float = 600.0):
        self.period = float(period)
        self.keep = float(keep)
        self._hist: dict[str, deque[tuple[float, dict[int, int]]]] = {}

    def sample(self, key: str, pid: int | None, now: float) -> None:
        """Record process ``pid``'s threads under ``key`` at time ``now`` (s, monotonic) unless
        the last sample is younger than ``period``."""
        if pid is None:
            return
        h = self._hist.setdefault(key, deque())
        if h and now - h[-1][0] < self.period:
            return
        w = thread_waits(pid)
        if w is None:
            return
        h.append((now, w))
        while len(h) > 2 and now - h[1][0] > self.keep:
            h.popleft()

    def waited(self, key: str, window: float, now: float) -> float:
        """The longest run-queue wait (s) one thread of ``key`` had in the last ``window`` s
        before ``now``, as far as the samples tell (0 without two samples)."""
        h = self._hist.get(key)
        if not h or len(h) < 2:
            return 0.0
        start = now - window
        old = h[0]
        for s in h:
            if s[0] <= start:
                old = s
            else:
                break
        new = h[-1]
        if new is old:
            return 0.0
        best = max((ns - old[1].get(tid, 0) for tid, ns in new[1].items()), default=0)
        # a sample taken before the window starts counts waits up to the window's length
        return min(max(best, 0) / 1e9, window)
