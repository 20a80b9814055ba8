"""Run-queue wait of local processes (bus/runqueue.py), read from the kernel's schedstat.

Two busy processes pinned to one CPU, one at nice 19: the niced one is runnable nearly all the
time but gets ~1.5 % of the CPU (CFS weights 15 against 1024), so its run-queue wait over a
window is most of that window. A process that sleeps waits on no run queue. Both are facts of
the scheduler, not of how fast this machine is: a loaded machine only adds to the first.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from barlift.bus.runqueue import RunQueueWait, thread_waits

BUSY = "import time\nwhile True: pass\n"
SLEEP = "import time\nprint('asleep', flush=True)\ntime.sleep(120)\n"


def _spawn(code: str, cpu: int, nice: int) -> subprocess.Popen:
    def pre():
        os.sched_setaffinity(0, {cpu})
        os.nice(nice)

    return subprocess.Popen([sys.executable, "-c", code], preexec_fn=pre, stdout=subprocess.PIPE, text=True)


@pytest.fixture
def procs():
    ps: list[subprocess.Popen] = []
    yield ps
    for p in ps:
        p.kill()
        p.wait()


@pytest.mark.skipif(not os.path.exists(f"/proc/{os.getpid()}/task/{os.getpid()}/schedstat"),
                    reason="this kernel has no schedstat (CONFIG_SCHED_INFO): the starvation rule is off (NOT RUN)")
def test_a_starved_process_waits_and_a_sleeping_one_does_not(procs):
    cpu = sorted(os.sched_getaffinity(0))[0]
    procs += [_spawn(BUSY, cpu, 0), _spawn(BUSY, cpu, 19), _spawn(SLEEP, cpu, 0)]
    hog, starved, sleeper = procs
    assert sleeper.stdout.readline().strip() == "asleep"  # started: from now on it only sleeps
    rq = RunQueueWait(period=0.0)
    t0 = time.monotonic()
    for name, p in (("starved", starved), ("sleeper", sleeper)):
        rq.sample(name, p.pid, t0)
    time.sleep(2.0)
    t1 = time.monotonic()
    for name, p in (("starved", starved), ("sleeper", sleeper)):
        rq.sample(name, p.pid, t1)
    window = t1 - t0
    # the niced process had at most a few per cent of the CPU it could use
    assert rq.waited("starved", window, t1) >= 0.8 * window
    # a sleeping process is never runnable: no wait (its start-up, before the first sample, is not in the window)
    assert rq.waited("sleeper", window, t1) <= 0.05
    # a window before any sample, an unknown key, a process that is gone: nothing to excuse
    assert rq.waited("nobody", 1.0, t1) == 0.0
    hog.kill()
    hog.wait()
    assert thread_waits(hog.pid) is None
