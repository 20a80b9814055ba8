"""Paper scenario benchmark: wall time and real-time factor of the full run (issues 7 and 18).

    python bench/paper_rtf.py [--runs N] [--duration S] [--only mp|mp-grouped|inproc] [--set K=V]...
    python bench/paper_rtf.py --profile [--runs N] [--duration S] [--only ...]
    python bench/paper_rtf.py --exchange [--exchange-duration S] [--periods 1,2,4,5]

1. As a user runs it: ``barlift run paper [--inproc] --quiet --record F`` as a process of its
   own, the paper scenario (``scenarios/paper.toml``: 200 s, or settled + 10 s) in lockstep,
   multi-process (one OS process per node, the default deployment: 9 workers) and in-process
   (``--inproc``; ``--only mp-grouped``: each vehicle and its adaptation stage in one process,
   ``GROUPED``, 7 workers), recorded to MCAP. Per deployment, after one untimed 10 ms run that
   makes sure the compiled kernels are cached: ``--runs`` (default 3) 10 ms runs (what start-up
   and the closing part cost: a run of one controller period) and ``--runs`` full runs; medians
   of the whole process's wall time (start-up and closing included) and real-time factor, of
   the run's own real-time factor (from t = 0 to the end of the last step, as ``barlift run``
   prints it), of the time outside the loop (whole process minus the loop) and of the CPU time
   of the process and its children; the load average (``os.getloadavg``, 1 min) beside each run.
2. ``--profile``: in this process (the launcher's API), where the time goes, from the nodes' own ``node/NAME/status`` figures in each
   recording (``wall_per_step`` × ``steps`` = time inside ``Node.step``): physics (the uav and
   payload nodes), the adaptation stage (autopilot nodes), the controller, the other nodes (env,
   ugvs, viz); and, in-process, the recorder (time the nodes' process spends handing samples to
   it; the recorder process's own CPU time beside) and the bus/engine (the rest of the wall time). Multi-process, each node's step time is shown against the wall time:
   the rest of its process's time is waiting for inputs and the Zenoh hops.
3. ``--exchange``: convergence study of the UAV <-> payload exchange period (the ``period`` of
   nodes uav1, uav2 and payload), in-process lockstep (the same results as multi-process) over
   the first ``--exchange-duration`` s (default 60: the dynamic-obstacle encounter, the wind
   onset at 30 s and the static obstacle at ~45 s): max deviation of both UAV positions and of
   the bar centre from the 1 ms run (at the stamps both recordings hold), and the controller
   metrics of each run.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from barlift.bridges.mcapio import read_json
from barlift.deploy import scenario as scn
from barlift.deploy.launcher import Launcher

PHYSICS = ("uav", "payload")
GROUPS = (("physics", ("uav", "payload")), ("autopilot", ("autopilot",)), ("controller", ("controller",)),
          ("env/ugvs/viz", ("env", "ugvs", "viz")))


def _load(overrides: list[str]):
    return scn.load("paper", overrides)


#: (label, --only name, in-process?, scenario overrides)
GROUPED = 'deploy.processes={vehicle1=["uav1","autopilot1"], vehicle2=["uav2","autopilot2"]}'
DEPLOYMENTS = (("multi-process", "mp", False, []),
               ("mp, grouped", "mp-grouped", False, [GROUPED]),
               ("in-process", "inproc", True, []))


def run_once(overrides: list[str], inproc: bool, record: str, time_recorder: bool = False) -> dict:
    """One run of the paper scenario; returns wall, sim, rtf, ok and (optionally) recorder time."""
    sc, text = _load(overrides)
    la = Launcher(sc, text, record=record, inproc=inproc, quiet=True)
    rec_time = [0.0]
    if time_recorder:
        opened = la._open_recorder

        def open_timed():
            opened()
            r = la.recorder
            # the in-process bus hands the samples it found recorded to put_selected_many (a
            # batch at a time) or put_selected (put ends there too)
            for name in ("put_selected_many", "put_selected", "put"):
                if hasattr(r, name):
                    put = getattr(r, name)

                    def timed(*a, put=put):
                        t0 = time.perf_counter()
                        put(*a)
                        rec_time[0] += time.perf_counter() - t0

                    setattr(r, name, timed)
                    if name != "put_selected_many":
                        break

        la._open_recorder = open_timed
    if inproc:
        for n in la.nodes.values():  # numba compile / cache load outside the timed part
            n.warmup()
    t0 = time.perf_counter()
    res = la.run()
    wall = time.perf_counter() - t0
    return {"ok": res.ok, "reason": res.reason, "sim": res.sim_time, "wall": wall,
            "rtf": res.sim_time / wall if wall > 0 else 0.0, "recorder": rec_time[0], "path": record,
            "recorder_cpu": float(getattr(la.recorder, "cpu_time", 0.0))}


def node_times(path: str) -> dict[str, tuple[int, float]]:
    """node name -> (steps, total step wall time s) from the last node/NAME/status."""
    sc, _ = _load([])
    rec = read_json(path, [f"node/{n}/status" for n in sc.nodes])
    out = {}
    for tp, msgs in rec.items():
        if tp.startswith("node/") and tp.endswith("/status") and msgs:
            st = max(msgs, key=lambda m: m.get("steps", 0))
            out[st["node"]] = (int(st["steps"]), float(st["steps"]) * float(st["wall_per_step"]))
    return out


def _kind_of(name: str) -> str:
    return name.rstrip("0123456789")


def profile_table(label: str, run: dict, inproc: bool) -> str:
    nt = node_times(run["path"])
    wall = run["wall"]
    lines = [f"\n{label}: wall {wall:.2f} s for {run['sim']:.1f} s of sim ({run['rtf']:.2f}x real time)",
             f"  {'node':12s} {'steps':>8s} {'us/step':>9s} {'total s':>8s} {'% wall':>7s}"]
    for name, (steps, tot) in sorted(nt.items(), key=lambda kv: -kv[1][1]):
        lines.append(f"  {name:12s} {steps:8d} {tot / max(steps, 1) * 1e6:9.1f} {tot:8.2f} {100 * tot / wall:6.1f}%")
    lines.append(f"  {'group':12s} {'total s':>8s} {'% wall':>7s}")
    used = 0.0
    for g, kinds in GROUPS:
        tot = sum(v[1] for n, v in nt.items() if _kind_of(n) in kinds)
        used += tot
        lines.append(f"  {g:12s} {tot:8.2f} {100 * tot / wall:6.1f}%")
    if inproc:
        rec = run["recorder"]
        rest = wall - used - rec
        child = run.get("recorder_cpu", 0.0)
        what = ("filter + batches to the recorder process" if child else "Recorder.put: decode, JSON, MCAP")
        lines.append(f"  {'recorder':12s} {rec:8.2f} {100 * rec / wall:6.1f}%   ({what})")
        if child:
            lines.append(f"  {'(rec. proc.)':12s} {child:8.2f} {100 * child / wall:6.1f}%   (CPU of the recorder process, "
                         "on the other core: decode, JSON, MCAP)")
        lines.append(f"  {'bus/engine':12s} {rest:8.2f} {100 * rest / wall:6.1f}%   (the rest: encode, deliver, decode, "
                     "scheduling, start-up)")
    else:
        lines.append("  multi-process: nodes step in parallel (2 cores); the rest of each process's wall time is")
        lines.append("  waiting for its inputs (Zenoh hops, the other processes' steps); the recorder runs in the launcher")
    return "\n".join(lines)


_LOOP = re.compile(r"sim ([0-9.]+) s in ([0-9.]+) s wall \(([0-9.]+)x real time(?:; from t = 0 to the end ([0-9.]+) s)?")


def run_process(overrides: list[str], inproc: bool, record: str) -> dict:
    """``barlift run paper`` as a process of its own (``python -m barlift.deploy.cli``): the
    whole process's wall time (perf_counter around it) and CPU time (it and its children), the
    sim time and the loop time it prints, its exit status and the 1-min load average before."""
    cmd = [sys.executable, "-m", "barlift.deploy.cli", "run", "paper", "--quiet", "--record", record]
    cmd += ["--inproc"] if inproc else []
    for ov in overrides:
        cmd += ["--set", ov]
    load = os.getloadavg()[0]
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    m = _LOOP.search(p.stderr)
    sim = float(m.group(1)) if m else 0.0
    loop = float(m.group(4)) if m and m.group(4) else 0.0
    ok = p.returncode in (0, 3) and m is not None  # 3: a short run ends without settling (incomplete)
    return {"ok": ok, "rc": p.returncode, "wall": wall, "cpu": cpu, "sim": sim, "loop": loop, "load": load,
            "rtf": sim / wall if wall > 0 else 0.0, "loop_rtf": sim / loop if loop > 0 else 0.0,
            "outside": wall - loop, "reason": "" if ok else p.stderr[-600:]}


def bench_processes(args) -> None:
    """Item 1 of the module docstring: whole-process figures, medians of ``--runs``."""
    extra = list(args.set or [])
    full = ([f"run.duration={args.duration}"] if args.duration else []) + extra
    short = ["run.duration=0.01"] + extra
    modes = [m for m in DEPLOYMENTS if (m[1] == args.only if args.only else m[1] != "mp-grouped")]
    rows = []
    with tempfile.TemporaryDirectory(prefix="paper-rtf-") as tmp:
        for label, name, inproc, dep in modes:
            run_process(short + dep, inproc, str(Path(tmp) / f"{name}-warm.mcap"))  # kernels cached
            for kind, ov in (("10 ms run", short), ("full run", full)):
                rs = []
                for i in range(args.runs):
                    r = run_process(ov + dep, inproc, str(Path(tmp) / f"{name}-{i}.mcap"))
                    rs.append(r)
                    status = "ok" if r["ok"] else f"FAILED (exit {r['rc']}): {r['reason'][-300:]}"
                    print(f"{label:14s} {kind:9s} {i + 1}/{args.runs}: wall {r['wall']:7.2f} s  cpu {r['cpu']:7.2f} s  "
                          f"sim {r['sim']:7.2f} s  loop {r['loop']:7.2f} s  outside {r['outside']:5.2f} s  "
                          f"RTF {r['rtf']:6.2f}x (loop {r['loop_rtf']:6.2f}x)  load {r['load']:5.2f}  {status}",
                          file=sys.stderr, flush=True)
                rows.append((label, kind, rs))
    print(f"\npaper scenario, lockstep, `barlift run paper [--inproc] --quiet --record F` as a process; "
          f"medians of {args.runs} run(s); {os.cpu_count()} CPUs; load average (1 min) beside each")
    print(f"{'deployment':14s} {'run':9s} {'sim s':>7s} {'wall s':>7s} {'RTF':>7s} {'loop s':>7s} {'loop RTF':>8s} "
          f"{'outside s':>9s} {'CPU s':>7s}  load (each run)")
    for label, kind, rs in rows:
        med = {k: statistics.median(r[k] for r in rs) for k in ("sim", "wall", "rtf", "loop", "loop_rtf", "outside", "cpu")}
        loads = ", ".join(f"{r['load']:.1f}" for r in rs)
        print(f"{label:14s} {kind:9s} {med['sim']:7.2f} {med['wall']:7.2f} {med['rtf']:6.2f}x {med['loop']:7.2f} "
              f"{med['loop_rtf']:7.2f}x {med['outside']:9.2f} {med['cpu']:7.2f}  {loads}"
              + ("" if all(r["ok"] for r in rs) else "  (some runs FAILED)"))


def bench(args) -> None:
    overrides = [f"run.duration={args.duration}"] if args.duration else []
    modes = [m for m in DEPLOYMENTS if not args.only or m[1] == args.only]
    results: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory(prefix="paper-rtf-") as tmp:
        for label, short, inproc, dep in modes:
            results[label] = []
            for i in range(args.runs):
                path = str(Path(tmp) / f"{short}{i}.mcap")
                r = run_once(overrides + dep, inproc, path, time_recorder=args.profile and inproc)
                results[label].append(r)
                status = "ok" if r["ok"] else f"FAILED: {r['reason'][:200]}"
                print(f"{label:16s} run {i + 1}/{args.runs}: sim {r['sim']:7.2f} s  wall {r['wall']:7.2f} s  "
                      f"{r['rtf']:6.2f}x real time  {status}", file=sys.stderr, flush=True)
            if args.profile:
                med = sorted(results[label], key=lambda r: r["wall"])[len(results[label]) // 2]
                print(profile_table(f"profile ({label}, median run)", med, inproc))
    sc, _ = _load(overrides)
    per = {n: sc.nodes[n].period for n in ("uav1", "uav2", "payload")}
    print(f"\npaper scenario, lockstep, exchange period {per['payload'] * 1000:g} ms "
          f"(uav1/uav2/payload), medians of {args.runs} run(s)")
    print(f"{'deployment':16s} {'sim s':>8s} {'wall s':>8s} {'RTF':>7s}  {'runs (RTF)':s}")
    for label, rs in results.items():
        wall = statistics.median(r["wall"] for r in rs)
        sim = statistics.median(r["sim"] for r in rs)
        rtf = statistics.median(r["rtf"] for r in rs)
        each = ", ".join(f"{r['rtf']:.2f}" for r in rs)
        print(f"{label:16s} {sim:8.2f} {wall:8.2f} {rtf:6.2f}x  {each}"
              + ("" if all(r["ok"] for r in rs) else "  (some runs FAILED)"))


# --------------------------------------------------------------------------- exchange study
def _series(path: str) -> dict[str, dict[int, np.ndarray]]:
    rec = read_json(path, ["uav/1/state", "uav/2/state", "payload/state"])
    out = {}
    for name, tp, field in (("uav1", "uav/1/state", "position"), ("uav2", "uav/2/state", "position"),
                            ("bar", "payload/state", "bar_center")):
        out[name] = {int(round(m["t"] * 1e6)): np.asarray(m[field], dtype=float) for m in rec.get(tp, [])}
    return out


def _deviation(ref: dict[int, np.ndarray], other: dict[int, np.ndarray]) -> tuple[float, float, int, float, float]:
    """Distance (m) between two trajectories at their common stamps: max, RMS, how many stamps,
    the time of the max (s) and the first time it exceeds 1 cm (s; nan if never)."""
    common = sorted(set(ref) & set(other))
    if not common:
        return float("nan"), float("nan"), 0, float("nan"), float("nan")
    d = np.array([np.linalg.norm(ref[k] - other[k]) for k in common])
    over = np.nonzero(d > 0.01)[0]
    return (float(d.max()), float(np.sqrt(np.mean(d**2))), len(common), common[int(np.argmax(d))] * 1e-6,
            common[over[0]] * 1e-6 if over.size else float("nan"))


METRICS = ("stage_switch_time", "touchdown_time", "settled_time", "final_bar_error_xy", "V_max", "d_band_fraction",
           "d_nav_min", "d_nav_max", "bar_rms_outside", "bar_rms_inside", "bar_yaw_rms")


def exchange(args) -> None:
    from barlift.bridges import report

    periods = [float(p) for p in args.periods.split(",")]
    rows = []
    with tempfile.TemporaryDirectory(prefix="paper-exchange-") as tmp:
        series, mets = {}, {}
        for p_ms in periods:
            p = p_ms / 1000.0
            ov = [f"run.duration={args.exchange_duration}", f"nodes.uav1.period={p}", f"nodes.uav2.period={p}",
                  f"nodes.payload.period={p}"]
            path = str(Path(tmp) / f"ex{p_ms:g}.mcap")
            r = run_once(ov, True, path)
            print(f"exchange {p_ms:g} ms: sim {r['sim']:.1f} s, wall {r['wall']:.1f} s ({r['rtf']:.2f}x real time)"
                  + ("" if r["ok"] else f"  FAILED: {r['reason'][:200]}"), file=sys.stderr, flush=True)
            series[p_ms] = _series(path)
            try:
                mets[p_ms] = report.compute_metrics(path)
            except Exception as e:  # noqa: BLE001 - a short run may lack some metrics
                mets[p_ms] = {"error": str(e)}
            rows.append((p_ms, r))
    ref = series[periods[0]]
    print(f"\nexchange-period convergence study: first {args.exchange_duration:g} s of the paper scenario, "
          f"lockstep; deviation from the {periods[0]:g} ms run")
    print(f"{'period':>7s} {'RTF':>6s} {'uav1 max':>9s} {'uav2 max':>9s} {'bar max':>9s} {'bar rms':>9s} {'n':>6s} "
          f"{'max at':>8s} {'>1cm from':>9s}")
    for p_ms, r in rows:
        s = series[p_ms]
        devs = [_deviation(ref[k], s[k]) for k in ("uav1", "uav2", "bar")]
        (d1, _, _, t1, o1), (d2, _, _, t2, o2), (db, rb, n, tb, ob) = devs
        t_max = max(devs, key=lambda d: d[0])[3]
        firsts = [d[4] for d in devs if d[4] == d[4]]
        first = f"{min(firsts):8.2f}s" if firsts else "    never"
        print(f"{p_ms:5g}ms {r['rtf']:5.2f}x {d1 * 100:7.3f}cm {d2 * 100:7.3f}cm {db * 100:7.3f}cm {rb * 100:7.3f}cm {n:6d} "
              f"{t_max:7.2f}s {first}")
    print("\ncontroller metrics (barlift report) per exchange period")
    print(f"{'metric':18s} " + " ".join(f"{p:>10g}ms" for p in periods))
    for k in METRICS:
        vals = []
        for p in periods:
            v = mets[p].get(k)
            vals.append(f"{v:12.5f}" if isinstance(v, int | float) else f"{str(v):>12s}")
        print(f"{k:18s} " + " ".join(vals))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=3, help="runs per deployment (median reported)")
    ap.add_argument("--duration", type=float, help="shorten the run to this many s of sim time")
    ap.add_argument("--only", choices=[m[1] for m in DEPLOYMENTS], help="only one deployment")
    ap.add_argument("--profile", action="store_true",
                    help="in this process: where the time goes (node step times, recorder, bus)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="a scenario override for every run")
    ap.add_argument("--exchange", action="store_true", help="convergence study of the UAV <-> payload exchange period")
    ap.add_argument("--exchange-duration", type=float, default=60.0, help="sim time of each study run, s")
    ap.add_argument("--periods", default="1,2,4,5", help="exchange periods of the study, ms (the first is the reference)")
    args = ap.parse_args(argv)
    if args.exchange:
        exchange(args)
    elif args.profile:
        bench(args)
    else:
        bench_processes(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
