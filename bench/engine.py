"""In-process engine overhead (issue 18, item 4): what the engine itself costs per 10 s of sim.

    python bench/engine.py [--runs N] [--duration S] [--no-record] [--profile] [--set K=V]...

The paper scenario in lockstep, in-process (the engine of ``barlift run paper --inproc``, with
its recording to MCAP by the recorder process unless ``--no-record``), ``--runs`` times (default
5) over the first ``--duration`` s of sim (default 40). Per run, in the engine's thread:

- ``engine CPU``: the thread's CPU time (``time.thread_time``) from the first step to the last
  (:meth:`barlift.bus.engine.ProcessEngine._run_lockstep`);
- ``nodes``: the sum of the nodes' own step times (each ``Runner``'s ``wall_total``: the time
  inside ``Node.step``, the figure ``node/NAME/status`` reports);
- ``overhead`` = engine CPU − nodes: encoding, delivery, decoding, scheduling, pruning, the
  hand-off to the recorder, and the garbage collector's passes over what the loop allocates;

each also per 10 s of sim, with the minimum and median over the runs (the minimum is the
figure least disturbed by other work on a shared machine). ``--profile``: cProfile of the
engine thread in one more run, the functions with the largest own time (profiling inflates
every Python call; read it for where the time goes, not for its total).

``BARLIFT_GC_FREEZE=0`` measures without :func:`barlift.bus.gcpolicy.freeze_heap` (where that
module exists). The script uses only the launcher's and the engine's long-standing interfaces,
so it also measures an older checkout put first on ``PYTHONPATH``.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path

from barlift.bus import engine as eng_mod
from barlift.deploy import scenario as scn
from barlift.deploy.launcher import Launcher


def one_run(overrides: list[str], record: str | None, profile: bool = False) -> dict:
    """One in-process run; the engine thread's CPU time and the nodes' step time (s)."""
    sc, text = scn.load("paper", overrides)
    la = Launcher(sc, text, record=record, inproc=True, quiet=True)
    out: dict = {}
    orig = eng_mod.ProcessEngine._run_lockstep
    prof = cProfile.Profile() if profile else None

    def measured(self, on_progress):
        if prof is not None:
            prof.enable()
        c0 = time.thread_time()
        try:
            return orig(self, on_progress)
        finally:
            out["cpu"] = time.thread_time() - c0
            if prof is not None:
                prof.disable()
            out["nodes"] = sum(r.wall_total for r in self.runners)
            out["steps"] = sum(r.steps for r in self.runners)

    eng_mod.ProcessEngine._run_lockstep = measured
    try:
        res = la.run()
    finally:
        eng_mod.ProcessEngine._run_lockstep = orig
    if not res.ok:
        raise SystemExit(f"the run failed: {res.reason}")
    out["sim"] = res.sim_time
    out["overhead"] = out["cpu"] - out["nodes"]
    if prof is not None:
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(25)
        out["profile"] = s.getvalue()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--duration", type=float, default=40.0, help="s of sim per run")
    ap.add_argument("--no-record", action="store_true", help="no recording (the engine without the recorder hand-off)")
    ap.add_argument("--profile", action="store_true", help="cProfile of the engine thread in one more run")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a scenario override")
    args = ap.parse_args(argv)
    overrides = [f"run.duration={args.duration}", *args.set]
    with tempfile.TemporaryDirectory(prefix="barlift-bench-engine-") as tmp:
        record = None if args.no_record else str(Path(tmp) / "run.mcap")
        one_run(overrides, record)  # compiled kernels cached, files warm
        rows = []
        for i in range(args.runs):
            r = one_run(overrides, record)
            rows.append(r)
            per = 10.0 / r["sim"]
            print(f"run {i + 1}/{args.runs}: sim {r['sim']:.2f} s  engine CPU {r['cpu']:.3f} s  nodes {r['nodes']:.3f} s  "
                  f"overhead {r['overhead']:.3f} s = {r['overhead'] * per:.3f} s per 10 s of sim, "
                  f"{r['overhead'] / r['steps'] * 1e6:.1f} us per node step ({r['steps']} steps)", flush=True)
        print(f"\nengine overhead per 10 s of sim ({'no recording' if record is None else 'recorded'}, "
              f"{args.runs} runs of {args.duration:g} s): min {min(r['overhead'] * 10 / r['sim'] for r in rows):.3f} s, "
              f"median {statistics.median(r['overhead'] * 10 / r['sim'] for r in rows):.3f} s; engine thread CPU "
              f"median {statistics.median(r['cpu'] * 10 / r['sim'] for r in rows):.3f} s, nodes median "
              f"{statistics.median(r['nodes'] * 10 / r['sim'] for r in rows):.3f} s")
        if args.profile:
            print("\nprofile of the engine thread (own time):")
            print(one_run(overrides, record, profile=True)["profile"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
