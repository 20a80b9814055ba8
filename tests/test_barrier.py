"""The start barrier (bus/zenoh_transport.py ``Barrier``) over real Zenoh sessions on loopback.

- Four sessions complete a barrier of four: each hears every other.
- While a fifth process is missing, each waiting process repeats its hello at most once per
  ``Barrier.PERIOD`` plus once per change of the set it has heard from: before, every hello
  received was answered at once, and the waiting processes kept each other busy (about 30 % of
  a core each on a 10-process paper run), which slowed the start they waited for. The bound is
  an upper bound, so a loaded machine (fewer loop turns) only lowers the count.
- The missing process is named in the timeout error.
"""

from __future__ import annotations

import threading
import time

import pytest
import zenoh

from barlift.bus.session import free_port, key, make_config
from barlift.bus.zenoh_transport import Barrier


def _sessions(n: int):
    ep = f"tcp/127.0.0.1:{free_port()}"
    first = zenoh.open(make_config(listen=[ep]))
    return [first] + [zenoh.open(make_config(connect=[ep])) for _ in range(n - 1)]


def _wait_all(barriers, timeout):
    errors: list = [None] * len(barriers)

    def one(i):
        try:
            barriers[i].wait(timeout)
        except Exception as e:  # noqa: BLE001 - handed to the test
            errors[i] = e

    threads = [threading.Thread(target=one, args=(i,)) for i in range(len(barriers))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout + 30)
    return errors


def test_four_sessions_complete_a_barrier_of_four():
    sessions = _sessions(4)
    try:
        names = [f"p{i}" for i in range(4)]
        barriers = [Barrier(s, "bt1", n, names) for s, n in zip(sessions, names, strict=True)]
        assert _wait_all(barriers, 60.0) == [None] * 4
        assert all(b.complete() for b in barriers)
    finally:
        for s in sessions:
            s.close()


def test_waiting_processes_repeat_their_hello_once_per_period():
    sessions = _sessions(4)
    counts: dict[str, int] = {}
    lock = threading.Lock()

    def count(sample):
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        with lock:
            counts[who] = counts.get(who, 0) + 1

    spy = sessions[0].declare_subscriber(key("bt2", "_ctl/hello/*"), count)
    try:
        names = [f"p{i}" for i in range(4)] + ["missing"]
        barriers = [Barrier(s, "bt2", n, names) for s, n in zip(sessions, names[:4], strict=True)]
        t0 = time.monotonic()
        errors = _wait_all(barriers, 2.0)
        elapsed = time.monotonic() - t0
        assert all(isinstance(e, TimeoutError) and "missing" in str(e) for e in errors), errors
        # once per PERIOD, once per growth of the heard set (at most 4 others), the first hello
        bound = elapsed / Barrier.PERIOD + 4 + 2
        assert set(counts) == {"p0", "p1", "p2", "p3"}
        for who, n in counts.items():
            assert n <= bound, f"{who} sent {n} hellos in {elapsed:.2f} s (bound {bound:.0f})"
    finally:
        spy.undeclare()
        for s in sessions:
            s.close()


if __name__ == "__main__":
    pytest.main([__file__, "-q"])
