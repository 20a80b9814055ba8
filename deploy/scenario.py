"""Scenario schema, loading, ``--set`` overrides and validation (DESIGN §5).

A scenario is a TOML file validated against :class:`Scenario` before anything starts: unknown
keys and out-of-range values are refused with :class:`ScenarioError`, naming the key and what
was expected. Each section's typed defaults live next to the model that uses them (one
definition: e.g. :class:`barlift.sims.payload.PayloadParams` is both the ``[payload]`` schema
and the model's parameter set); this module only composes them.
"""

from __future__ import annotations

import copy
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import tomli_w
from msgspec import Meta

from barlift.bridges.live import VizSection
from barlift.bridges.mavlink_config import MavlinkSection
from barlift.bus.session import AclParams, TlsParams
from barlift.controller.adaptation_quad import QuadCascadeParams
from barlift.controller.adaptation_xcell import XCellCascadeParams
from barlift.controller.formation import ControllerParams, LandingParams
from barlift.sims.ground import UgvParams
from barlift.sims.obstacles import ObstacleParams
from barlift.sims.payload import PayloadParams
from barlift.sims.quad import QuadParams
from barlift.sims.wind import TurbulenceParams, WindParams
from barlift.sims.xcell import XCellParams

Vec3 = Annotated[list[float], Meta(min_length=3, max_length=3)]
PosSeconds = Annotated[float, Meta(gt=0.0)]


class _S(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    pass


class RunSection(_S):
    """``[run]``: timing mode, duration (s), seed, base tick (s)."""

    mode: Literal["lockstep", "realtime"] = "lockstep"
    duration: PosSeconds = 20.0
    seed: Annotated[int, Meta(ge=0)] = 0
    tick: Annotated[float, Meta(gt=0.0, le=1.0)] = 0.001
    #: optional end condition: stop this long after the ``settled`` event (s); 0 = off
    stop_after_settled: Annotated[float, Meta(ge=0.0)] = 0.0
    #: Zenoh key prefix element; empty = generated per run
    run_id: Annotated[str, Meta(pattern=r"^[A-Za-z0-9_\-]*$")] = ""
    #: realtime mode: input older than this many of its producer periods counts as stale
    stale_periods: Annotated[float, Meta(gt=0.0)] = 5.0


class NodeDecl(_S):
    """``[nodes.NAME]``: a node — registered ``kind`` or import path ``pkg.mod:Class``."""

    kind: Annotated[str, Meta(min_length=1)]
    period: PosSeconds | None = None
    params: dict = {}
    enabled: bool = True


class UavSection(_S):
    """``[uav.N]``: vehicle model, initial state (ENU), attachment offset below the g.c."""

    model: Literal["xcell", "quad", "kinematic"] = "xcell"
    position: Vec3 = msgspec.field(default_factory=lambda: [0.0, 0.0, 10.0])
    velocity: Vec3 = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    yaw: float = 0.0
    attach_offset: Annotated[float, Meta(ge=0.0, le=2.0)] = 0.25
    xcell: XCellParams = msgspec.field(default_factory=XCellParams)
    quad: QuadParams = msgspec.field(default_factory=QuadParams)
    xcell_cascade: XCellCascadeParams = msgspec.field(default_factory=XCellCascadeParams)
    quad_cascade: QuadCascadeParams = msgspec.field(default_factory=QuadCascadeParams)


class EnvSection(_S):
    """``[env]``: air density and gravity used by every model, wind, turbulence, obstacles."""

    air_density: Annotated[float, Meta(gt=0.0, le=2.0)] = 1.151
    gravity: Annotated[float, Meta(gt=0.0, le=30.0)] = 9.7917
    wind: WindParams = msgspec.field(default_factory=WindParams)
    turbulence: TurbulenceParams = msgspec.field(default_factory=TurbulenceParams)
    obstacles: list[ObstacleParams] = []


class RecordSection(_S):
    """``[record]``: MCAP recorder. ``period`` limits every topic's recorded rate (s between
    samples, 0 = every sample); ``periods`` overrides it per topic glob (``"payload/cables" = 0.1``)."""

    path: str = ""
    period: Annotated[float, Meta(ge=0.0)] = 0.01
    periods: dict[str, Annotated[float, Meta(ge=0.0)]] = {}
    exclude: list[str] = []
    viz: bool = True


class DeploySection(_S):
    """``[deploy]``: nodes -> processes. Default: one process per node. ``processes`` maps a
    process name to the nodes it hosts; ``inproc`` puts every node in the launcher's process."""

    shm: bool = False
    #: the lockstep data path between the processes the launcher starts on this host: "auto" =
    #: shared-memory mailboxes (barlift.bus.shm_transport; Linux x86-64), "zenoh" = every sample
    #: on Zenoh. Either way the same results bit for bit; Zenoh carries everything else.
    bus: Literal["auto", "zenoh"] = "auto"
    inproc: bool = False
    processes: dict[str, list[str]] = {}
    zenoh_config: str = ""
    #: time for every process to start, compile its models (numba, cold cache on a new machine:
    #: minutes on 2 cores) and pass the start barrier
    start_timeout: PosSeconds = 600.0
    #: a node whose liveliness is lost, or whose process exits, stops the run within this time
    #: (lockstep; realtime: the failsafe); so does a node that stops stepping (hung, silent)
    #: — and the Zenoh link lease (twice it): a silent remote host is dropped within that.
    #: 2 s: a multi-process run puts ten processes on a 2-core machine, and a worker's heartbeat
    #: thread was seen starved for just over 1 s under load (a false 'silent'); a process that
    #: exits or closes its session is still seen at once (its token goes)
    loss_timeout: PosSeconds = 2.0
    #: realtime: after a node loss the run goes on in failsafe this long (the remaining
    #: vehicles hold), then ends with the failsafe outcome
    failsafe_grace: PosSeconds = 2.0
    #: multi-host security (barlift.bus.session): mutual TLS, and who may publish what
    tls: TlsParams = msgspec.field(default_factory=TlsParams)
    acl: AclParams = msgspec.field(default_factory=AclParams)

    def __post_init__(self):
        if self.acl.enabled and not self.tls.enabled:
            raise ValueError("acl names peers by their TLS certificates: it needs [deploy.tls]")


class Scenario(_S):
    """A whole scenario (DESIGN §5)."""

    run: RunSection = msgspec.field(default_factory=RunSection)
    nodes: dict[str, NodeDecl] = {}
    uav: dict[str, UavSection] = {}
    payload: PayloadParams = msgspec.field(default_factory=PayloadParams)
    ugv: UgvParams = msgspec.field(default_factory=UgvParams)
    env: EnvSection = msgspec.field(default_factory=EnvSection)
    controller: ControllerParams = msgspec.field(default_factory=ControllerParams)
    landing: LandingParams = msgspec.field(default_factory=LandingParams)
    record: RecordSection = msgspec.field(default_factory=RecordSection)
    deploy: DeploySection = msgspec.field(default_factory=DeploySection)
    mavlink: dict[str, MavlinkSection] = {}
    #: the live Foxglove server (barlift.bridges.live.VizSection)
    viz: VizSection = msgspec.field(default_factory=VizSection)
    #: free-form description
    description: str = ""

    # ------------------------------------------------------------------
    def uav_indices(self) -> list[int]:
        return sorted(int(k) for k in self.uav)

    def uav_cfg(self, i: int) -> UavSection:
        return self.uav[str(i)]


class ScenarioError(ValueError):
    """A scenario was refused. The message names the key and what was expected."""


_NODE_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]*$")


def _format_validation(err: msgspec.ValidationError, prefix: str = "") -> str:
    text = str(err)
    m = re.match(r"(.*?)(?: - at `\$(.*)`)?$", text, re.S)
    msg, path = (m.group(1), m.group(2) or "") if m else (text, "")
    key = prefix + re.sub(r"\[(\d+)\]", r"[\1]", path.lstrip(".")).replace("['", ".").replace("']", "")
    key = key.strip(".")
    uk = re.match(r"Object contains unknown field `(.+)`", msg)
    if uk:
        full = f"{key}.{uk.group(1)}" if key else uk.group(1)
        return f"unknown key '{full}'"
    return f"invalid value for '{key or '<root>'}': {msg}"


def _semantic_checks(sc: Scenario) -> None:
    for k in sc.uav:
        if not k.isdigit() or int(k) < 1:
            raise ScenarioError(f"invalid key 'uav.{k}': UAV sections are numbered uav.1, uav.2, ...")
    for k in sc.mavlink:
        if k not in sc.uav:
            raise ScenarioError(f"invalid key 'mavlink.{k}': no [uav.{k}] section")
    tick = sc.run.tick
    for name, nd in sc.nodes.items():
        if not _NODE_NAME.match(name):
            raise ScenarioError(f"invalid node name 'nodes.{name}': expected letters, digits, '_' or '-'")
        if nd.period is not None:
            n = nd.period / tick
            if abs(n - round(n)) > 1e-9 * max(1.0, n) or round(n) < 1:
                raise ScenarioError(
                    f"invalid value for 'nodes.{name}.period': {nd.period} s is not a positive integer "
                    f"multiple of run.tick = {tick} s"
                )
    listed = [n for names in sc.deploy.processes.values() for n in names]
    for n in listed:
        if n not in sc.nodes and n != "recorder":
            raise ScenarioError(f"invalid value in 'deploy.processes': unknown node '{n}'")
    if len(listed) != len(set(listed)):
        raise ScenarioError("invalid value in 'deploy.processes': a node is listed in two processes")


def parse_override(item: str) -> tuple[list[str], object]:
    """Parse ``KEY=VALUE`` (``--set``). VALUE is read as a TOML value, else as a string."""
    if "=" not in item:
        raise ScenarioError(f"invalid override {item!r}: expected KEY=VALUE, e.g. controller.k_v=0.05")
    key, _, value = item.partition("=")
    key = key.strip()
    if not key or any(not p for p in key.split(".")):
        raise ScenarioError(f"invalid override key {key!r}")
    try:
        val = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        val = value.strip()
    return key.split("."), val


def apply_overrides(raw: dict, overrides: list[str]) -> dict:
    raw = copy.deepcopy(raw)
    for item in overrides:
        path, val = parse_override(item)
        d = raw
        for p in path[:-1]:
            nxt = d.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ScenarioError(f"invalid override '{'.'.join(path)}': '{p}' is not a table")
            d = nxt
        d[path[-1]] = val
    return raw


def bundled_scenarios() -> dict[str, Path]:
    """Scenario files shipped with the package, by stem (``paper``, ``toy``, ...)."""
    root = resources.files("barlift.scenarios")
    return {Path(p.name).stem: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}


def resolve_path(spec: str | None) -> Path:
    """A path to an existing file, or the name of a bundled scenario (default ``paper``)."""
    spec = spec or "paper"
    p = Path(spec)
    if p.is_file():
        return p
    bundled = bundled_scenarios()
    stem = p.stem if p.suffix == ".toml" else spec
    if stem in bundled and (p.parent == Path(".") or not p.exists()):
        return bundled[stem]
    raise ScenarioError(f"scenario {spec!r} not found: not a file, and not one of the bundled {sorted(bundled)}")


def from_dict(raw: dict) -> Scenario:
    """Validate a raw scenario dict. Raises :class:`ScenarioError` naming the offending key."""
    for section, typ in (("uav", UavSection), ("nodes", NodeDecl), ("mavlink", MavlinkSection)):
        entries = raw.get(section, {})
        if not isinstance(entries, dict):
            raise ScenarioError(f"invalid value for '{section}': expected a table")
        for key, entry in entries.items():
            try:
                msgspec.convert(entry, typ)
            except msgspec.ValidationError as e:
                raise ScenarioError(_format_validation(e, f"{section}.{key}.")) from None
    try:
        sc = msgspec.convert(raw, Scenario)
    except msgspec.ValidationError as e:
        raise ScenarioError(_format_validation(e)) from None
    _semantic_checks(sc)
    return sc


def load(spec: str | None = None, overrides: list[str] | None = None, text: str | None = None) -> tuple[Scenario, str]:
    """Load, override and validate a scenario. Returns (scenario, resolved TOML text)."""
    base_dir = None
    if text is None:
        path = resolve_path(spec)
        text = path.read_text()
        base_dir = path.parent
    raw = _read_with_base(text, base_dir, depth=0)
    raw = apply_overrides(raw, overrides or [])
    sc = from_dict(raw)
    return sc, to_toml(sc)


def merge(base: dict, top: dict) -> dict:
    """Deep merge of scenario tables: ``top`` wins; arrays (e.g. ``env.obstacles``) are replaced."""
    out = copy.deepcopy(base)
    for k, v in top.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _read_with_base(text: str, base_dir: Path | None, depth: int) -> dict:
    """Parse TOML; a top-level ``base = "NAME"`` (bundled name, or a path relative to the file)
    is loaded first and this file's tables are merged on top of it."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"scenario is not valid TOML: {e}") from None
    base = raw.pop("base", None)
    if base is None:
        return raw
    if not isinstance(base, str) or not base:
        raise ScenarioError("invalid value for 'base': expected the name or path of another scenario")
    if depth > 8:
        raise ScenarioError("invalid value for 'base': scenarios extend each other in a loop")
    cand = (base_dir / base) if base_dir is not None else Path(base)
    path = cand if cand.is_file() else (cand.with_suffix(".toml") if cand.with_suffix(".toml").is_file() else None)
    if path is None:
        try:
            path = resolve_path(base)
        except ScenarioError as e:
            raise ScenarioError(f"invalid value for 'base': {e}") from None
    return merge(_read_with_base(path.read_text(), path.parent, depth + 1), raw)


def to_toml(sc: Scenario) -> str:
    """Resolved scenario (every default filled in) as TOML text."""
    def strip(v):
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items() if x is not None}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v

    return tomli_w.dumps(strip(msgspec.to_builtins(sc)))
