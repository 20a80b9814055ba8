"""The step order of a closed lockstep process, computed before its first step (DESIGN §4).

A process is *closed* when every input of its nodes that has a producer in the run is produced
by one of its own nodes (an in-process run, ``barlift run --inproc``). Then nothing arrives from
outside and the lockstep engine's choice — of the nodes whose inputs are all there, the one
with the smallest stamp, the first in node order on a tie (:meth:`barlift.bus.engine.
ProcessEngine._run_lockstep`) — depends on the stamps alone: a node i at stamp t_i can step when,
for each input of producer j and topic period pp, ⌊t_i / pp⌋·pp <= t_j (the sample it takes,
:func:`barlift.bus.engine.stamp_for`, was produced: the producer published every stamp up to
its own t_j that anyone uses, and a stamp some step takes is used by definition).

:func:`build_schedule` plays that choice on the stamps, without running a node, until the state — the
stamps relative to the smallest and the smallest one's phase in the hyperperiod H (the lcm of
every period) — repeats: from then on the order repeats with every stamp shifted by a multiple of
H. The result is the order (``prefix`` then ``cycle`` over and over) and, per topic, how many of
its samples a consumer can be behind the producer (``depth``): the engine then keeps each topic's
samples in a ring of that many slots instead of a buffer per consumer, and needs no readiness
count, no pruning and no search for the next node (:meth:`barlift.bus.engine.ProcessEngine.
_run_closed`). The order does not change a result (each step's inputs are fixed by the lockstep
rule whatever the order); it only saves the engine the bookkeeping that finds it.

An end that moves earlier during the run (``stop_after_settled``) leaves the order valid: the
steps of a node past the end are skipped, and a step within the end only takes samples stamped
no later than itself, which their producers make at steps within the end too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Schedule:
    """``prefix``: node indices in step order from the start; ``cycle``: the order after it,
    repeated until every node is done (empty: the prefix already reaches the end); ``depth``:
    topic -> ring size, the largest ⌊t_j / pp⌋ - ⌊t_i / pp⌋ + 1 of a read (producer j at t_j
    when consumer i at t_i reads its sample, topic period pp), >= 1."""

    prefix: tuple[int, ...]
    cycle: tuple[int, ...]
    depth: dict[str, int] = field(default_factory=dict)


def build_schedule(periods: list[int], inputs: list[list[tuple[int, int, str]]], end: int,
          max_steps: int = 50_000) -> Schedule | None:
    """The lockstep engine's step order of a closed process (module docstring).

    Inputs: ``periods[i]``: node i's period (ticks, >= 1); ``inputs[i]``: (producer's node index,
    topic period in ticks — a multiple of the producer's period —, topic) of each of node i's
    inputs that has a producer; ``end``: the run's end (ticks): a node at t is done when
    t + P > end. Every node starts at t = 0 with its outputs stamped 0 published.

    Returns: the :class:`Schedule`, or None when the order does not settle into a cycle within
    ``max_steps`` steps or some node could never step (a cycle of inputs without a start) — the
    engine then finds each step at run time, and reports a stall as it always does.
    """
    n = len(periods)
    if n == 0:
        return Schedule((), ())
    H = math.lcm(*periods, *(pp for ins in inputs for _, pp, _ in ins))
    t = [0] * n
    done = [p > end for p in periods]
    seq: list[int] = []
    seen: dict[tuple, int] = {}
    depth: dict[str, int] = {tp: 1 for ins in inputs for _, _, tp in ins}
    while len(seq) < max_steps:
        if not any(done):  # the state, while no node is past the end
            t0 = min(t)
            key = (t0 % H, *(x - t0 for x in t))
            k0 = seen.get(key)
            if k0 is not None:
                return Schedule(tuple(seq[:k0]), tuple(seq[k0:]), depth)
            seen[key] = len(seq)
        best = -1
        bt = 0
        for i in range(n):
            if done[i] or (best >= 0 and t[i] >= bt):
                continue
            ti = t[i]
            if all((ti // pp) * pp <= t[j] for j, pp, _ in inputs[i]):
                best, bt = i, ti
        if best < 0:
            return Schedule(tuple(seq), (), depth) if all(done) else None
        for j, pp, tp in inputs[best]:
            lag = t[j] // pp - bt // pp + 1
            if lag > depth[tp]:
                depth[tp] = lag
        seq.append(best)
        t[best] = bt + periods[best]
        if t[best] + periods[best] > end:
            done[best] = True
    return None
