"""``barlift`` command line (DESIGN §6).

    barlift run [SCENARIO] [--mode lockstep|realtime] [--inproc] [--record RUN.mcap]
                [--duration S] [--rt-factor X] [--set KEY=VALUE]...
    barlift report RUN.mcap [--out DIR] [--json]
    barlift replay RUN.mcap [--speed X]
    barlift node NAME [SCENARIO] --run-id ID [--connect EP] [--zenoh-config F] [--tls-ca F --tls-cert F --tls-key F]
    barlift check SCENARIO
    barlift router [--listen EP]... [--lease S] [--tls-ca F --tls-cert F --tls-key F] [--acl-publish TABLE]
    barlift certs DIR --host NAME[=ADDR,...]...
    barlift watch --run-id ID --connect EP [--foxglove [HOST:]PORT]
    barlift command --run-id ID --connect EP land|hold|resume
    barlift campaign CAMPAIGN --out DIR [--address ADDR] [--num-cpus N] [--record none|failed|all] [--samples N]
                     [--resume] [--max-retries N]
    barlift campaign report DIR [--out OUT] [--json]

``--foxglove [HOST:]PORT`` (run, replay, watch): a live Foxglove WebSocket server, by default
on 127.0.0.1:8765 (loopback unless a host is given); see :mod:`barlift.bridges.live`.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import tempfile
from pathlib import Path

from . import scenario as scn
from .outcome import EXIT_CODES, EXIT_REFUSED


def _load(args) -> tuple[scn.Scenario, str]:
    overrides = list(args.set or [])
    if getattr(args, "duration", None) is not None:
        overrides.append(f"run.duration={args.duration}")
    if getattr(args, "mode", None):
        overrides.append(f'run.mode="{args.mode}"')
    return scn.load(args.scenario, overrides)


def cmd_check(args) -> int:
    sc, _ = _load(args)
    from .build import make_plan

    plan, nodes, periods = make_plan(sc)
    from .topics import topic_warnings

    for w in topic_warnings(plan):
        print(f"warning: {w}", file=sys.stderr)
    print(f"{args.scenario or 'paper'}: valid; {len(nodes)} nodes, {sc.run.duration} s {sc.run.mode}")
    for name, n in nodes.items():
        print(f"  {name:12s} {type(n).__name__:22s} {periods[name] * 1000:7.1f} ms  in: {', '.join(n.inputs) or '-'}")
    from .build import LAUNCHER, process_map

    procs = {p: ns for p, ns in process_map(sc, list(nodes), False).items() if ns or p != LAUNCHER}
    print(f"  processes ({len(procs)} + the launcher's recorder): "
          + "; ".join(p if ns == [p] else f"{p} = {', '.join(ns)}" for p, ns in procs.items()))
    return 0


def cmd_run(args) -> int:
    sc, text = _load(args)
    from .launcher import Launcher

    record = args.record
    tmp = None
    if not record:
        tmp = tempfile.TemporaryDirectory(prefix="barlift-run-")
        record = str(Path(tmp.name) / "run.mcap")
    try:  # the launcher refuses, e.g., external nodes that are not nodes of the scenario
        la = Launcher(sc, text, record=record, inproc=args.inproc, rt_factor=args.rt_factor or 0.0, quiet=args.quiet,
                      external=args.external, foxglove=args.foxglove)
    except scn.ScenarioError:
        raise  # reported by main() as a refused scenario
    except ValueError as e:
        print(f"barlift: {e}", file=sys.stderr)
        return EXIT_REFUSED
    from barlift.bridges.live import LiveError

    try:
        res = la.run()
    except LiveError as e:  # e.g. --foxglove on a port in use: nothing was run
        print(f"barlift: {e}", file=sys.stderr)
        return EXIT_REFUSED
    loop = (f"; from t = 0 to the end {res.loop_time:.2f} s, {res.sim_time / res.loop_time:.2f}x"
            if res.loop_time > 0 else "")
    print(f"\nrun {res.run_id}: {res.outcome}: sim {res.sim_time:.2f} s in "
          f"{res.wall_time:.2f} s wall ({res.rtf:.2f}x real time{loop})", file=sys.stderr)
    if res.outcome_reason:
        print(f"{'error' if res.outcome == 'failed' else 'reason'}: {res.outcome_reason}", file=sys.stderr)
    if args.record:
        print(f"recording: {args.record}", file=sys.stderr)
    if res.metrics:
        from barlift.bridges import report

        print(report.format_table({"recording": Path(record).name, **res.metrics}))
    if tmp:
        tmp.cleanup()
    global _RAN
    _RAN = True
    return EXIT_CODES[res.outcome]


def cmd_report(args) -> int:
    from barlift.bridges import report

    argv = ([args.recording] + (["--out", args.out] if args.out else []) + (["--json"] if args.json else [])
            + (["--no-figures"] if args.no_figures else []))
    return report.main(argv)


def cmd_replay(args) -> int:
    from barlift.bridges import replay

    argv = [args.recording, "--speed", str(args.speed)]
    for opt in ("connect", "listen", "run_id", "foxglove"):
        if getattr(args, opt):
            argv += [f"--{opt.replace('_', '-')}", getattr(args, opt)]
    return replay.main(argv)


def cmd_node(args) -> int:
    """One node of a running multi-process run, started by hand (another host, a debugger): it
    asks the launcher for the run's scenario and process map (``_ctl/plan``), then runs as a
    worker process named ``external-NAME`` (start barrier, lockstep, liveliness, done)."""
    import json
    import time

    import zenoh

    from barlift.bus.session import TlsParams, key, make_config

    from .worker import run_worker

    try:  # this host's certificate (the scenario's [deploy.tls] is the launcher host's)
        tls = TlsParams(ca=args.tls_ca or "", cert=args.tls_cert or "", key=args.tls_key or "")
        cfg = make_config(connect=[args.connect] if args.connect else None, config_file=args.zenoh_config or None,
                          tls=tls)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    doc = None
    deadline = time.monotonic() + args.timeout
    with zenoh.open(cfg) as session:
        while doc is None and time.monotonic() < deadline:
            for reply in session.get(key(args.run_id, "_ctl/plan"), timeout=1.0):
                if reply.ok is not None:
                    doc = json.loads(reply.ok.payload.to_bytes())
                    break
            else:
                time.sleep(0.2)
    if doc is None:
        print(f"error: no launcher of run {args.run_id!r} answered within {args.timeout:g} s"
              + (f" at {args.connect}" if args.connect else ""), file=sys.stderr)
        return 2
    proc = f"external-{args.name}"
    if proc not in doc["processes"]:
        ext = sorted(p[len("external-"):] for p in doc["processes"] if p.startswith("external-"))
        print(f"error: run {args.run_id!r} does not wait for an external node {args.name!r} (it waits for {ext})",
              file=sys.stderr)
        return 2
    if args.scenario:  # a scenario given here must be the run's
        _, text = _load(args)
        if scn.load(text=text)[0] != scn.load(text=doc["scenario"])[0]:
            print(f"error: scenario {args.scenario!r} differs from the one run {args.run_id!r} runs", file=sys.stderr)
            return 2
    doc.update(run_id=args.run_id, connect=[args.connect] if args.connect else None, listen=None,
               zenoh_config=args.zenoh_config, tls={"ca": tls.ca, "cert": tls.cert, "key": tls.key} if tls.enabled else None)
    return run_worker(doc, proc)


def cmd_watch(args) -> int:
    from barlift.bridges import watch

    return watch.main_watch(args)


def cmd_command(args) -> int:
    from barlift.bridges import watch

    return watch.main_command(args)


def _foxglove_option(p) -> None:
    from barlift.bridges.live import DEFAULT_HOST, DEFAULT_PORT

    p.add_argument("--foxglove", nargs="?", const=f"{DEFAULT_HOST}:{DEFAULT_PORT}", metavar="[HOST:]PORT",
                   help=f"serve a live Foxglove WebSocket (default {DEFAULT_HOST}:{DEFAULT_PORT}; loopback unless a host is given)")


def cmd_campaign(args) -> int:
    """``barlift campaign CAMPAIGN --out DIR ...`` or ``barlift campaign report DIR``."""
    if args.campaign == "report":
        from barlift.bridges import campaign_report

        if not args.dir:
            print("barlift campaign report: error: give the campaign's --out directory", file=sys.stderr)
            return EXIT_REFUSED
        return campaign_report.main([args.dir] + (["--out", args.out] if args.out else [])
                                    + (["--json"] if args.json else []))
    from . import campaign, campaign_run

    if not args.out:
        print("barlift campaign: error: --out DIR is required", file=sys.stderr)
        return EXIT_REFUSED
    try:
        camp = campaign.load(args.campaign, samples=args.samples)  # checked and resolved before Ray starts
        res = campaign_run.run(camp, args.out, address=args.address, num_cpus=args.num_cpus, record=args.record,
                               resume=args.resume, max_retries=args.max_retries)
    except campaign.CampaignError as e:
        print(f"barlift: campaign refused: {e}", file=sys.stderr)
        return EXIT_REFUSED
    return 130 if res.interrupted else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="barlift", description="Co-simulation of cooperative aerial transport.")
    sub = ap.add_subparsers(dest="cmd", required=True)

    def common(p, scenario_optional=True):
        p.add_argument("scenario", nargs="?" if scenario_optional else None, default=None,
                       help="scenario file or bundled name (default: paper)")
        p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")

    p = sub.add_parser("run", help="run a scenario")
    common(p)
    p.add_argument("--mode", choices=["lockstep", "realtime"])
    p.add_argument("--inproc", action="store_true", help="all nodes in one process")
    p.add_argument("--record", metavar="RUN.mcap")
    p.add_argument("--duration", type=float)
    p.add_argument("--rt-factor", type=float, default=0.0, help="pace lockstep to X times real time")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--external", action="append", metavar="NODE",
                   help="do not start this node: wait for it to be started by hand (barlift node NODE ...)")
    _foxglove_option(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("check", help="validate a scenario")
    common(p)
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("report", help="metrics and figures from a recording")
    p.add_argument("recording")
    p.add_argument("--out")
    p.add_argument("--json", action="store_true", help="metrics (and the run's outcome) as JSON")
    p.add_argument("--no-figures", action="store_true", help="compute the metrics only")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("replay", help="republish a recording on the bus")
    p.add_argument("recording")
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--connect", help="Zenoh endpoint to connect to")
    p.add_argument("--listen", help="Zenoh listen endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--run-id", help="publish under this run id (default: the recording's)")
    _foxglove_option(p)
    p.set_defaults(func=cmd_replay)

    for name, hlp, func in (("watch", "serve a running co-simulation (Zenoh) to Foxglove", cmd_watch),
                            ("command", "send land / hold / resume to a realtime run's controller", cmd_command)):
        p = sub.add_parser(name, help=hlp)
        p.add_argument("--run-id", required=True)
        p.add_argument("--connect", help="a Zenoh endpoint of the run, e.g. the launcher's tcp/127.0.0.1:PORT")
        p.add_argument("--zenoh-config")
        p.add_argument("--timeout", type=float, default=10.0, help="how long to wait for the run, s")
        if name == "watch":
            _foxglove_option(p)
            p.add_argument("--rate", type=float, default=0.0, help="max messages per second of sim time per topic (0 = all)")
        else:
            p.add_argument("what", choices=["land", "hold", "resume"])
        p.set_defaults(func=func)

    p = sub.add_parser("node", help="run one node of a scenario (multi-host)")
    p.add_argument("name")
    common(p)
    p.add_argument("--run-id", required=True)
    p.add_argument("--connect", help="launcher endpoint, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--zenoh-config")
    p.add_argument("--timeout", type=float, default=60.0, help="how long to look for the launcher, s")
    p.add_argument("--tls-ca", help="mutual TLS: the run's CA certificate (PEM)")
    p.add_argument("--tls-cert", help="mutual TLS: this host's certificate (PEM)")
    p.add_argument("--tls-key", help="mutual TLS: this host's private key (PEM)")
    p.set_defaults(func=cmd_node)

    p = sub.add_parser("campaign", help="run a campaign on Ray (or: campaign report DIR)")
    p.add_argument("campaign", help="campaign file or bundled name (smoke, paper-seeds), or 'report'")
    p.add_argument("dir", nargs="?", help="with 'report': the campaign's --out directory")
    p.add_argument("--out", metavar="DIR", help="results directory (report: figures directory, default DIR/report)")
    p.add_argument("--address", help="an existing Ray cluster (ray start --head ...); default: embedded Ray")
    p.add_argument("--num-cpus", type=int, help="embedded Ray: CPUs (default: the machine's cores)")
    p.add_argument("--record", choices=["none", "failed", "all"], default="failed",
                   help="keep the recordings of no / unsuccessful / all variants (default failed)")
    p.add_argument("--resume", action="store_true", help="run only the variants without a row in DIR")
    p.add_argument("--max-retries", type=int, default=2, help="retries of a task whose worker or node was lost")
    p.add_argument("--samples", type=int, metavar="N",
                   help="override the file's samples (the first N draws: the same variants as the file's first N)")
    p.add_argument("--json", action="store_true", help="report: print the summary as JSON")
    p.set_defaults(func=cmd_campaign)

    # commands with their own parsers (barlift.deploy.router, barlift.deploy.certs)
    own = {"router": "run a Zenoh router (multi-host runs in client mode)",
           "certs": "make a test CA and host certificates for mutual TLS"}
    for name, text in own.items():
        sub.add_parser(name, help=text)
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in own:
        return importlib.import_module(f"barlift.deploy.{argv[0]}").main(argv[1:])

    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except scn.ScenarioError as e:
        print(f"barlift: scenario refused: {e}", file=sys.stderr)
        return EXIT_REFUSED
    except KeyboardInterrupt:
        return 130


def console_main() -> int:
    """The ``barlift`` command: :func:`main`; after ``barlift run`` the process then ends at once
    (``os._exit``, once its output is flushed) instead of tearing the interpreter down: with a
    run's modules and compiled kernels loaded that takes ~0.5 s of CPU, and nothing is left that
    needs it — the recording is finished and every process of the run has been waited for."""
    global _RAN
    _RAN = False
    rc = main()
    if _RAN:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc


#: set by :func:`cmd_run` once a run has ended and been reported (see :func:`console_main`)
_RAN = False


if __name__ == "__main__":
    sys.exit(console_main())
