"""The garbage collector during a run's loop (one rule for every process of a run).

A run's processes hold a large, long-lived heap before t = 0: numpy, scipy, numba and their
compiled code, the nodes and their tables (a worker or the recorder process inherits the
launcher's or the zygote's whole heap by fork). The loop then allocates a message object per
sample and step. CPython's cyclic collector, at its default thresholds, collects the youngest
generation every 700 allocations and from time to time runs a full pass over every tracked
object, the inherited heap included: measured on the paper run's recorder, ~20 % of its CPU
time. :func:`freeze_heap` moves every object alive at the loop's start to the permanent
generation (``gc.freeze``: never scanned again, and no page of a forked child is written to
by a scan), so that the collector only looks at what the loop allocates. The worker zygote
freezes its heap after its preload, before it forks the first worker, for the same reason:
what every worker inherits is then neither scanned nor copied by the workers' start-up. Reference cycles
made during the loop are still collected. A process that outlives its run (a campaign's Ray
worker runs one variant after another in-process) calls :func:`thaw_heap` at the run's end:
frozen objects are still freed by their reference counts, but frozen cycles (the engine and
its runners refer to each other) would never be collected. ``BARLIFT_GC_FREEZE=0`` leaves the
collector as it is.
"""

from __future__ import annotations

import gc
import os


def freeze_heap() -> None:
    """Freeze what is alive (see the module docstring); call it just before a run's loop
    (in-process engine, worker, the launcher's recorder, recorder process). No collection
    first: a full pass over the heap costs more at the start than the little garbage frozen
    with it costs in memory."""
    if os.environ.get("BARLIFT_GC_FREEZE", "1") == "0":
        return
    gc.freeze()


def thaw_heap() -> None:
    """Undo :func:`freeze_heap` (``gc.unfreeze``: the frozen objects back in the oldest
    generation, collectable again); call it when the run's loop is over."""
    if os.environ.get("BARLIFT_GC_FREEZE", "1") == "0":
        return
    gc.unfreeze()
