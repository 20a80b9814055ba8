"""Running a campaign on Ray: one variant per Ray task, a results table (DESIGN §8).

``barlift campaign CAMPAIGN --out DIR [--address ADDR] [--num-cpus N] [--record none|failed|all]
[--resume] [--max-retries N]``

- Before Ray starts: the campaign is checked and resolved (:mod:`barlift.deploy.campaign`),
  ``DIR/variants/NAME.toml`` holds each resolved scenario (``barlift run`` of it reproduces its
  row bit for bit: lockstep determinism) and ``DIR/campaign.json`` the campaign's columns and
  criteria.
- Ray: embedded by default (``ray.init`` in this process with ``num_cpus`` = the machine's
  cores, no dashboard, a 100 MB object store); ``--address`` joins an existing cluster
  (``ray start --head`` / ``ray start --address ...``). The embedded instance listens on
  loopback only: Ray's single-node mode (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, which makes
  the node's address 127.0.0.1 and every GCS, raylet, object-manager and worker gRPC server
  bind to it) — without it Ray 2.6x binds them on all interfaces, even with
  ``_node_ip_address="127.0.0.1"`` (``tests/test_campaign.py`` checks the listening sockets).
- Each task (``num_cpus=1``) runs its variant in-process in its Ray worker
  (:class:`~barlift.deploy.launcher.Launcher`, ``inproc``, the recorder in the same process
  so that a task uses one core), records it (always: the metrics come from the recorder),
  scores the criteria and returns its row. A variant that raises is a ``failed`` row with the
  error; one whose node hangs inside its step is stopped by the launcher's watchdog (after
  ``[deploy] loss_timeout``) and is a failed row naming the node; one that exceeds the
  campaign's ``wall_time_limit`` is stopped (:meth:`Launcher.stop`; the driver cancels the
  task 30 s later if it still runs) and is a failed row; one whose worker process dies (a
  crash) is retried ``--max-retries`` times by Ray (a lost worker or node), then is a failed
  row naming the error. The campaign goes on.
- Rows are appended to ``DIR/rows.jsonl`` as they finish; ``DIR/results.parquet`` and
  ``DIR/results.csv`` are written from them at the end and on Ctrl-C (finished rows kept,
  running tasks cancelled). ``--resume`` runs only the variants (by the SHA-256 of their
  resolved scenario) without a row.
- ``--record``: keep the recording of every variant (``all``), of those that did not succeed
  (``failed``, the default: outcome ``failed`` or a criterion not met, or — without
  criteria — an outcome other than ``completed``) or none, in ``DIR/recordings/NAME.mcap``.
  On a cluster DIR must be the same shared directory on every node.

Columns: ``variant``, ``hash``, ``index``, one per varied value (``KEY``; ``KEY:scale`` for a
scale factor; ``KEY:speed`` / ``KEY:direction`` / ``KEY:vertical`` for a wind), ``outcome``,
``reason``, ``success`` and ``ok:NAME`` per criterion, ``wall_time`` (s, the variant's run),
``sim_time``, ``recording``, ``node_id`` / ``node_ip`` (the Ray node that ran it), then every
report metric (lists as JSON text).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .campaign import Campaign, CampaignError

#: driver-side grace after the wall-time limit before a task still running is cancelled (s)
CANCEL_GRACE = 30.0
#: embedded Ray's object store (bytes): rows are small
OBJECT_STORE = 100 * 1024 * 1024
LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


# ---------------------------------------------------------------------------------------------
# Ray
def init_ray(address: str | None = None, num_cpus: int | None = None):
    """Start embedded Ray on loopback (or join ``address``) unless Ray is already up in this
    process. Returns the ``ray`` module."""
    import ray

    if ray.is_initialized():
        return ray
    import logging

    if address is None:
        from ray._private import ray_constants

        before = os.environ.get(LOOPBACK_ENV)
        os.environ[LOOPBACK_ENV] = "0"  # inherited by the raylet and, through it, the workers
        ray_constants.ENABLE_RAY_CLUSTER = False  # this process: read when the node's address is chosen
        try:
            # address "local": a new instance even where a `ray start` cluster runs on this machine
            ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 1, include_dashboard=False,
                     object_store_memory=OBJECT_STORE, _node_ip_address="127.0.0.1", log_to_driver=False,
                     logging_level=logging.WARNING)
        finally:  # not for the processes this one starts later (e.g. `ray start --address`)
            if before is None:
                os.environ.pop(LOOPBACK_ENV, None)
            else:
                os.environ[LOOPBACK_ENV] = before
    else:
        ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    return ray


# ---------------------------------------------------------------------------------------------
# one variant (runs in a Ray worker)
def run_variant(name: str, text: str, criteria, wall_time_limit: float, record: str, rec_dir: str) -> dict:
    """Run one resolved scenario in this process and return its row (see the module
    docstring). Never raises for a failure of the variant itself."""
    from . import scenario as scn
    from .launcher import Launcher

    env_rec = os.environ.get("BARLIFT_RECORDER_PROCESS")
    os.environ["BARLIFT_RECORDER_PROCESS"] = "0"  # the recorder in this process: one core per task
    row: dict = {"variant": name}
    row["node_id"] = row["node_ip"] = ""
    try:
        import ray

        # outside Ray (a direct call: a bench, a one-variant script) get_runtime_context() would
        # start a local Ray instance with its default, non-loopback sockets: ask first
        if ray.is_initialized():
            row["node_id"] = ray.get_runtime_context().get_node_id()
            row["node_ip"] = ray.util.get_node_ip_address()
    except Exception:  # noqa: BLE001 - no Ray here: the row names no node
        pass
    tmp = tempfile.TemporaryDirectory(prefix="barlift-variant-")
    keep_dir = Path(rec_dir) if record != "none" else Path(tmp.name)
    keep_dir.mkdir(parents=True, exist_ok=True)
    rec_path = keep_dir / f"{name}.mcap"
    t0 = time.time()
    timer = None
    try:
        sc, text = scn.load(text=text)
        la = Launcher(sc, text, record=str(rec_path), inproc=True, quiet=True)
        # the wall-time limit: the run is stopped (a node hung inside its step is named sooner
        # by the launcher's watchdog, after [deploy] loss_timeout)
        timer = threading.Timer(max(0.0, wall_time_limit - (time.time() - t0)), la.stop,
                                args=(f"wall-time limit of {wall_time_limit:g} s exceeded",))
        timer.daemon = True
        timer.start()
        res = la.run()
        row.update(outcome=res.outcome, reason=res.outcome_reason, sim_time=res.sim_time, metrics=res.metrics,
                   interrupted=res.reason.startswith(("interrupted", "terminated")))
    except Exception as e:  # noqa: BLE001 - the variant failed; the campaign goes on
        row.update(outcome="failed", reason=f"{type(e).__name__}: {e}", sim_time=None, metrics={})
    finally:
        if timer is not None:
            timer.cancel()
        if env_rec is None:
            os.environ.pop("BARLIFT_RECORDER_PROCESS", None)
        else:
            os.environ["BARLIFT_RECORDER_PROCESS"] = env_rec
    row["wall_time"] = time.time() - t0
    score(row, criteria)
    keep = record == "all" or (record == "failed" and not row["success"])
    if keep and rec_path.exists():
        row["recording"] = str(rec_path)
    else:
        row["recording"] = ""
        rec_path.unlink(missing_ok=True)
    tmp.cleanup()
    return row


def score(row: dict, criteria) -> None:
    """``ok:NAME`` per criterion and ``success`` (all met; without criteria: outcome
    ``completed``) into ``row``."""
    m, out = row.get("metrics") or {}, row.get("outcome", "failed")
    for c in criteria:
        row[f"ok:{c.name}"] = out != "failed" and c.evaluate(m, out)
    row["success"] = all(row[f"ok:{c.name}"] for c in criteria) if criteria else out == "completed"


# ---------------------------------------------------------------------------------------------
# the table
def _flat(row: dict, columns: list[str], values: dict, hash_: str, index: int) -> dict:
    out = {"variant": row["variant"], "hash": hash_, "index": index}
    for c in columns:
        v = values.get(c)
        out[c] = json.dumps(v) if isinstance(v, list | dict) else v
    for k in ("outcome", "reason", "success"):
        out[k] = row.get(k)
    out.update({k: v for k, v in row.items() if k.startswith("ok:")})
    for k in ("wall_time", "sim_time", "recording", "node_id", "node_ip"):
        out[k] = row.get(k)
    for k, v in (row.get("metrics") or {}).items():
        out[k] = json.dumps(v) if isinstance(v, list | dict) else v
    return out


def write_table(out: Path, rows: list[dict]) -> None:
    """``results.parquet`` and ``results.csv`` from flat rows (every column in every row;
    a column of mixed types is written as text)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    keys = list(dict.fromkeys(k for r in rows for k in r))
    cols = {}
    for k in keys:
        vals = [r.get(k) for r in rows]
        kinds = {type(v) for v in vals if v is not None}
        if kinds == {int, float}:
            vals = [None if v is None else float(v) for v in vals]
        elif len(kinds) > 1:
            vals = [None if v is None else str(v) for v in vals]
        cols[k] = pa.array(vals) if kinds else pa.array(vals, type=pa.null())
    table = pa.table(cols) if rows else pa.table({})
    pq.write_table(table, out / "results.parquet")
    pacsv.write_csv(table, out / "results.csv")


def read_rows(out: Path) -> list[dict]:
    """The rows written so far (``rows.jsonl``; a torn last line is ignored)."""
    p = out / "rows.jsonl"
    rows = []
    if p.exists():
        for line in p.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                pass
    return rows


# ---------------------------------------------------------------------------------------------
# the campaign
@dataclass
class CampaignResult:
    rows: list[dict] = field(default_factory=list)
    #: names of the variants run this time
    ran: list[str] = field(default_factory=list)
    interrupted: bool = False
    ray_start: float = 0.0
    wall_time: float = 0.0


def _fmt_s(s: float) -> str:
    s = max(0.0, s)
    return f"{int(s // 3600)}h{int(s % 3600 // 60):02d}m" if s >= 3600 else f"{int(s // 60)}m{int(s % 60):02d}s"


def prepare(camp: Campaign, out: Path, resume: bool) -> list:
    """Write DIR/campaign.json and DIR/variants/*.toml; return the variants still to run."""
    out.mkdir(parents=True, exist_ok=True)
    done = {r["hash"] for r in read_rows(out)}
    if done and not resume:
        raise CampaignError(f"{str(out)!r} already holds campaign results: pass --resume to run only what is "
                            "missing, or choose another --out")
    vdir = out / "variants"
    vdir.mkdir(exist_ok=True)
    for v in camp.variants:
        (vdir / f"{v.name}.toml").write_text(v.text)
    (out / "campaign.json").write_text(json.dumps({
        "name": camp.name, "base": camp.base, "samples": camp.samples, "seed": camp.seed,
        "description": camp.description, "wall_time_limit": camp.wall_time_limit,
        "columns": camp.columns, "vary": {k: d.spec for k, d in camp.vary.items()}, "set": camp.fixed,
        "success": {c.name: c.text for c in camp.success},
        "variants": [{"name": v.name, "hash": v.hash, "index": v.index} for v in camp.variants],
    }, indent=2, default=str) + "\n")
    return [v for v in camp.variants if v.hash not in done]


def run(camp: Campaign, out: str | Path, *, address: str | None = None, num_cpus: int | None = None,
        record: str = "failed", resume: bool = False, max_retries: int = 2, stream=None) -> CampaignResult:
    """Run the campaign's variants still missing from ``out`` on Ray; write the table."""
    if record not in ("none", "failed", "all"):
        raise CampaignError(f"invalid --record {record!r}: expected none, failed or all")
    stream = stream or sys.stderr
    out = Path(out)
    todo = prepare(camp, out, resume)
    res = CampaignResult()
    t0 = time.time()
    by_hash = {v.hash: v for v in camp.variants}
    flat_old = [r for r in read_rows(out) if r["hash"] in by_hash]
    n_total = len(camp.variants)
    print(f"campaign {camp.name}: {n_total} variants, {n_total - len(todo)} already in {out}, {len(todo)} to run",
          file=stream, flush=True)
    if todo:
        try:
            ray = init_ray(address, num_cpus)
        except Exception as e:  # noqa: BLE001 - e.g. no cluster at --address
            raise CampaignError(f"cannot {'join the Ray cluster at ' + repr(address) if address else 'start Ray'}: "
                                f"{type(e).__name__}: {e}") from None
        res.ray_start = time.time() - t0
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        task = ray.remote(num_cpus=1, max_retries=max_retries)(run_variant)
        rec_dir = str((out / "recordings").resolve())
        pending: dict = {}
        queue = list(todo)
        done = failed = 0
        t_run = time.time()
        rows_f = open(out / "rows.jsonl", "a")  # noqa: SIM115 - closed below
        try:
            while queue or pending:
                while queue and len(pending) < cpus:  # one task per CPU: submitted = started
                    v = queue.pop(0)
                    ref = task.remote(v.name, v.text, camp.success, camp.wall_time_limit, record, rec_dir)
                    pending[ref] = (v, time.time())
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                now = time.time()
                for ref, (_v, ts) in list(pending.items()):
                    if ref not in ready and now - ts > camp.wall_time_limit + CANCEL_GRACE:
                        ray.cancel(ref, force=True)
                for ref in ready:
                    v, ts = pending.pop(ref)
                    try:
                        row = ray.get(ref)
                    except ray.exceptions.TaskCancelledError:
                        row = {"variant": v.name, "outcome": "failed",
                               "reason": f"wall-time limit of {camp.wall_time_limit:g} s exceeded (task cancelled)",
                               "wall_time": now - ts, "metrics": {}}
                        score(row, camp.success)
                    except ray.exceptions.RayError as e:  # a worker or node lost beyond the retries, ...
                        msg = str(e).strip().splitlines()
                        row = {"variant": v.name, "outcome": "failed",
                               "reason": f"{type(e).__name__} after {max_retries} retries: "
                                         + " ".join(msg[:3])[:500], "wall_time": now - ts, "metrics": {}}
                        score(row, camp.success)
                    if row.get("interrupted"):
                        continue  # a Ctrl-C that reached the worker first: not a result
                    flat = _flat(row, camp.columns, v.values, v.hash, v.index)
                    rows_f.write(json.dumps(flat) + "\n")
                    rows_f.flush()
                    flat_old.append(flat)
                    res.ran.append(v.name)
                    done += 1
                    failed += row["outcome"] == "failed"
                    el = time.time() - t_run
                    eta = el / done * (len(todo) - done)
                    print(f"[{done:4d}/{len(todo)} done, {failed} failed]   elapsed {_fmt_s(el)}   "
                          f"ETA {_fmt_s(eta)}   {v.name}: {row['outcome']}"
                          + ("" if row.get("success") else " (not a success)")
                          + (f" — {row['reason'][:120]}" if row["outcome"] == "failed" else ""),
                          file=stream, flush=True)
        except KeyboardInterrupt:
            res.interrupted = True
            for ref in pending:
                ray.cancel(ref, force=True)
            print(f"\ninterrupted: {done} finished rows kept in {out}; run again with --resume for the rest",
                  file=stream, flush=True)
        finally:
            rows_f.close()
    order = {v.hash: v.index for v in camp.variants}
    flat_old.sort(key=lambda r: order[r["hash"]])
    res.rows = flat_old
    write_table(out, flat_old)
    res.wall_time = time.time() - t0
    ok = sum(bool(r.get("success")) for r in flat_old)
    print(f"campaign {camp.name}: {len(flat_old)}/{n_total} rows, {ok} successes; table: "
          f"{out / 'results.parquet'}, {out / 'results.csv'}", file=stream, flush=True)
    return res
