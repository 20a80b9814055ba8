"""Metrics and figures of a run, read ONLY from its MCAP recording (issue 7, NOTES §6).

``barlift report RUN.mcap [--out DIR] [--json] [--no-figures]``

The recording format (DESIGN §3, the recorder's contract): one channel per bus topic, message
encoding ``json``, data = the JSON of the message (``t`` sim time s, ``k`` step index),
``log_time = round(t·1e9)`` ns. This module decodes only the fields it needs, so it keeps
working when messages gain optional fields.

Metrics (each shown next to what the paper reports, NOTES §6). All statistics are over the
recorded samples (the recorder samples every topic uniformly):

- ``first_avoidance_time``: first ``controller/status`` sample with V > 0 (paper ≈ 7 s).
- ``rho_change_time``: first sample whose ρ differs from the initial one (paper ≈ 45 s).
- ``stage_switch_time``: first ``controller/status`` sample in stage ``landing`` (fallback: the
  first ``run/events`` ``stage_switch`` to landing) (paper 134.1 s).
- ``settled_time``: the ``run/events`` ``settled`` event — its structured ``at`` field (the
  start of the settle second, NOTES §4), else its stamp (fallback: first status sample in
  stage ``settled``) (paper 167.2 s). ``touchdown_time`` likewise.
- ``final_bar_error_xy`` / ``final_bar_error_z``: last ``payload/state`` bar centre vs the
  robots' midpoint (last ``ugv/j/state``) in x-y, and its z minus the landing height (the
  robots' mean ``platform_height``).
- ``bar_ground_contacts`` / ``bar_body_contacts``: payload exchange periods that ended with a
  bar point on the ground / inside a robot's body (the counters of the last ``payload/state``,
  :mod:`barlift.sims.robot_body`); 0 for a clean landing. ``settled_slip_xy``: largest x-y
  displacement of the bar centre relative to the robots' midpoint after settling, in the frame
  of the robots' line (m; the bar dragged on its platforms shows here).
- ``d_band_fraction``: fraction of the navigation-stage samples with d in [d_min, d_max]
  (``controller/status`` d; band from ``run/meta``'s scenario ``controller.d_min/d_max`` if
  given, else [3, 5] m); ``d_nav_min``/``d_nav_max``. "Navigation" here and below includes the
  ``rendezvous`` stage (after the trajectory's end, the same law (19) flies the formation to
  the robots with the same d band).
- ``V_max``, ``V_max_time``; ``avoidance_windows``: runs of consecutive samples with V > 0,
  as [first, last] sample times.
- ``bar_rms_outside`` / ``bar_rms_inside``: RMS of ‖(x̃, ỹ, z̃)‖ (``controller/status`` errors)
  over navigation samples with V = 0 / V > 0. ``bar_yaw_rms``: RMS of γ̃2 (wrapped modulo π)
  over the navigation stage.
- ``weight_share_40_45`` / ``weight_share_80_90``: mean of f̌1/(f̌1 + f̌2) (filtered forces) over
  the samples with 40 ≤ t ≤ 45 s / 80 ≤ t ≤ 90 s; ``rho_40_45`` / ``rho_80_90`` the commanded ρ.
- ``vel_rms_uav<i>``: RMS of ‖v_c,i − v_i‖ over the stamps (ns) where both ``uav/i/cmd_vel``
  and ``uav/i/state`` have a sample.
- ``min_dist_<obj>_obs<n>`` (+ ``..._t``): minimum distance from ``uav<i>`` / ``bar`` (centre)
  to obstacle n of ``env/obstacles``, object positions linearly interpolated to the obstacle
  stamps.
- ``wind_window``: [first, last] time with nonzero ``env/wind``.
- ``outcome`` / ``outcome_reason``: from the recording's ``run/outcome`` message (written by
  the launcher at the run's end, see :mod:`barlift.bridges.outcome`), when it has one.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import tomllib
import unicodedata
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np

MCAP_MAGIC = b"\x89MCAP0\r\n"

#: topics without which the report cannot be computed
REQUIRED_TOPICS = (
    "controller/status",
    "payload/state",
    "uav/1/state",
    "uav/2/state",
    "uav/1/cmd_vel",
    "uav/2/cmd_vel",
    "ugv/1/state",
    "ugv/2/state",
    "env/obstacles",
)
#: used when present
OPTIONAL_TOPICS = ("run/events", "run/meta", "env/wind", "run/outcome")

ERROR_NAMES = ("d", "gamma1", "z", "x", "y", "gamma2", "psi1", "psi2", "xm", "ym", "dm", "gammam")
#: task errors grouped by priority of the navigation law (NOTES §5: J1 = J_V, J2 = [d, γ1, z],
#: J3 = [x, y, γ2], J4 = [ψ1, ψ2]; landing adds the robots' task [xm, ym, dm, γm])
PRIORITY_GROUPS = (
    ("priority 2: d, γ1, z", ("d", "gamma1", "z")),
    ("priority 3: x, y, γ2", ("x", "y", "gamma2")),
    ("priority 4: ψ1, ψ2", ("psi1", "psi2")),
    ("robots (landing): xm, ym, dm, γm", ("xm", "ym", "dm", "gammam")),
)
ANGLE_ERRORS_PI = ("gamma1", "gamma2", "gammam")  # line angles: wrap modulo π
ANGLE_ERRORS_2PI = ("psi1", "psi2")

WEIGHT_WINDOWS = ((40.0, 45.0), (80.0, 90.0))
DEFAULT_BAND = (3.0, 5.0)


class ReportError(Exception):
    """The recording cannot be reported on (missing, not MCAP, unreadable, topics missing)."""


# ---------------------------------------------------------------------------------------------
# decoding (only the fields used; unknown fields are ignored)
class _Uav(msgspec.Struct):
    t: float
    position: list[float]
    velocity: list[float]


class _Cmd(msgspec.Struct):
    t: float
    velocity: list[float]


class _Payload(msgspec.Struct):
    t: float
    bar_center: list[float]
    bar_ends: list[list[float]]
    ground_contacts: int = 0
    body_contacts: int = 0


class _Ugv(msgspec.Struct):
    t: float
    position: list[float]
    platform_height: float = 0.0


class _Wind(msgspec.Struct):
    t: float
    velocity: list[float]


class _Obs(msgspec.Struct):
    t: float
    positions: list[list[float]]


class _Errors(msgspec.Struct):
    d: float | None = None
    gamma1: float | None = None
    z: float | None = None
    x: float | None = None
    y: float | None = None
    gamma2: float | None = None
    psi1: float | None = None
    psi2: float | None = None
    xm: float | None = None
    ym: float | None = None
    dm: float | None = None
    gammam: float | None = None


class _Status(msgspec.Struct):
    t: float
    stage: str
    V: float
    errors: _Errors
    d: float
    rho: float
    force_raw: list[float]
    force_filtered: list[float]
    reference: list[float]


class _Event(msgspec.Struct):
    t: float
    kind: str
    detail: str = ""
    node: str = ""
    at: float | None = None


class _Outcome(msgspec.Struct):
    outcome: str
    reason: str = ""


class _Meta(msgspec.Struct):
    scenario: str = ""
    seed: int = 0
    version: str = ""
    mode: str = ""
    started: str = ""
    run_id: str = ""


_TOPIC_RE = [
    (re.compile(r"^uav/([0-9]+)/state$"), "uav", _Uav),
    (re.compile(r"^uav/([0-9]+)/cmd_vel$"), "cmd", _Cmd),
    (re.compile(r"^ugv/([0-9]+)/state$"), "ugv", _Ugv),
    (re.compile(r"^payload/state$"), "payload", _Payload),
    (re.compile(r"^controller/status$"), "status", _Status),
    (re.compile(r"^env/obstacles$"), "obstacles", _Obs),
    (re.compile(r"^env/wind$"), "wind", _Wind),
    (re.compile(r"^run/events$"), "events", _Event),
    (re.compile(r"^run/meta$"), "meta", _Meta),
    (re.compile(r"^run/outcome$"), "outcome", _Outcome),
]


def _classify(topic: str):
    for pat, kind, typ in _TOPIC_RE:
        m = pat.match(topic)
        if m:
            return kind, (int(m.group(1)) if m.groups() else None), typ
    return None


@dataclass
class Recording:
    """The series of a recording that the report uses (numpy arrays, time-ordered)."""

    path: Path
    uav: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)   # ns, t, pos (N,3), vel (N,3)
    cmd: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)   # ns, t, vel (N,3)
    ugv: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)   # t, pos (N,2), h (N,)
    payload: dict[str, np.ndarray] = field(default_factory=dict)          # t, center (N,3), ends (N,2,3)
    status: dict[str, np.ndarray] = field(default_factory=dict)           # t, stage, V, d, rho, f_raw, f_filt, ref, e_<name>
    obstacles: dict[str, np.ndarray] = field(default_factory=dict)        # t, pos (N,M,3)
    wind: dict[str, np.ndarray] = field(default_factory=dict)             # t, vel (N,3)
    events: list[tuple[float, str, str, float | None]] = field(default_factory=list)  # (t, kind, detail, at)
    meta: dict | None = None
    outcome: dict | None = None                                           # run/outcome: outcome, reason
    topics: set[str] = field(default_factory=set)
    #: the file had no summary (run killed before the recorder finished): complete chunks only
    truncated: bool = False


def _check_file(path: Path) -> None:
    if not path.exists():
        raise ReportError(f"recording {str(path)!r} not found")
    if not path.is_file():
        raise ReportError(f"recording {str(path)!r} is not a file")
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise ReportError(f"{str(path)!r} is not an MCAP file (expected the MCAP magic {MCAP_MAGIC!r}, got {head!r})")


def has_mission(path: str | Path) -> bool:
    """Whether the MCAP file at ``path`` carries every topic of :data:`REQUIRED_TOPICS` (a run
    of the transport mission, not e.g. a toy scenario), from its summary. A file without a
    summary is read linearly. False for a missing or non-MCAP file."""
    from mcap.reader import NonSeekingReader, make_reader

    try:
        _check_file(Path(path))
        with open(path, "rb") as f:
            try:
                summary = make_reader(f).get_summary()
            except Exception:
                summary = None
            if summary is not None and summary.channels:
                topics = {c.topic for c in summary.channels.values()}
            else:
                f.seek(0)
                topics = set()
                try:
                    for rec in NonSeekingReader(f).iter_messages(log_time_order=False):
                        topics.add(rec[1].topic)
                except Exception:
                    pass
    except (ReportError, OSError):
        return False
    return all(t in topics for t in REQUIRED_TOPICS)


class Collector:
    """Builds a :class:`Recording` from recorded messages given one by one in file order:
    ``take(topic, log_time_ns, json_bytes)``, then :meth:`recording`. :func:`load` feeds it
    from an MCAP file; the recorder feeds it the messages it writes, so that the launcher has
    the run's metrics at its end without reading the file back (the same values: the same
    bytes decoded the same way)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.raw: dict[tuple[str, int | None], list] = {}
        self.ns: dict[tuple[str, int | None], list[int]] = {}
        self.topics: set[str] = set()
        self._kinds: dict[str, tuple | None] = {}
        self._decoders: dict[type, msgspec.json.Decoder] = {}

    def wants(self, topic: str) -> bool:
        """Whether the report reads this topic."""
        c = self._kinds.get(topic, False)
        if c is False:
            c = self._kinds[topic] = _classify(topic)
        return c is not None

    def take(self, topic: str, log_time: int, data: bytes) -> None:
        """One message (JSON bytes). Raises :class:`ReportError` if it does not decode."""
        self.topics.add(topic)
        if not self.wants(topic):
            return
        kind, idx, typ = self._kinds[topic]
        dec = self._decoders.get(typ) or self._decoders.setdefault(typ, msgspec.json.Decoder(typ))
        try:
            m = dec.decode(data)
        except (msgspec.DecodeError, msgspec.ValidationError) as e:
            raise ReportError(
                f"{str(self.path)!r}: message on topic {topic!r} at log_time {log_time} ns does not decode: {e}"
            ) from None
        self.raw.setdefault((kind, idx), []).append(m)
        self.ns.setdefault((kind, idx), []).append(int(log_time))

    def complete(self) -> bool:
        """Whether every topic of :data:`REQUIRED_TOPICS` has a message (a mission run)."""
        return all(self.raw.get(_kind_of(t)) for t in REQUIRED_TOPICS)

    def recording(self, truncated: bool = False) -> Recording:
        """The :class:`Recording`; raises :class:`ReportError` naming missing or empty topics."""
        nonempty = {_topic_of(kind, idx) for (kind, idx), msgs in self.raw.items() if msgs}
        _require(self.path, self.topics, nonempty, check_empty=True)
        rec = Recording(path=self.path, topics=set(self.topics), truncated=truncated)
        _fill(rec, self.raw, self.ns)
        return rec


def _kind_of(topic: str) -> tuple[str, int | None]:
    kind, idx, _ = _classify(topic)
    return kind, idx


def load(path: str | Path) -> Recording:
    """Read the series the report needs from the MCAP file at ``path``.

    A file without a summary (the run was killed before the recorder finished it) is read
    linearly and every complete chunk is kept (``Recording.truncated`` is then True).
    Raises :class:`ReportError` if the file is missing, is not MCAP, cannot be read, or lacks a
    topic of :data:`REQUIRED_TOPICS` (all missing topics are named).
    """
    from mcap.reader import NonSeekingReader, make_reader

    path = Path(path)
    _check_file(path)
    col = Collector(path)
    truncated = False
    try:
        with open(path, "rb") as f:
            try:
                summary = make_reader(f).get_summary()
            except Exception:
                summary = None
            if summary is not None and summary.channels:
                topics = {c.topic for c in summary.channels.values()}
                _require(path, topics, set())
                col.topics |= topics
                wanted = sorted(t for t in topics if col.wants(t))
                f.seek(0)
                for _schema, channel, message in make_reader(f).iter_messages(topics=wanted):
                    col.take(channel.topic, message.log_time, message.data)
            else:  # no summary: linear read, keep what precedes the damage
                f.seek(0)
                try:
                    for _schema, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                        col.take(channel.topic, message.log_time, message.data)
                except ReportError:
                    raise
                except Exception as e:
                    truncated = True
                    if not col.raw:
                        raise ReportError(f"{str(path)!r}: cannot read the MCAP recording (no complete chunk): "
                                          f"{type(e).__name__}: {e}") from None
    except ReportError:
        raise
    except Exception as e:  # corrupt file, bad compression, ...
        raise ReportError(f"{str(path)!r}: cannot read the MCAP recording: {type(e).__name__}: {e}") from None
    return col.recording(truncated)


def _topic_of(kind: str, idx: int | None) -> str:
    return {"uav": f"uav/{idx}/state", "cmd": f"uav/{idx}/cmd_vel", "ugv": f"ugv/{idx}/state",
            "payload": "payload/state", "status": "controller/status", "obstacles": "env/obstacles",
            "wind": "env/wind", "events": "run/events", "meta": "run/meta", "outcome": "run/outcome"}[kind]


def _require(path: Path, topics: set[str], nonempty: set[str], check_empty: bool = False) -> None:
    missing = [t for t in REQUIRED_TOPICS if t not in topics]
    empty = [t for t in REQUIRED_TOPICS if t in topics and t not in nonempty] if check_empty else []
    if missing or empty:
        parts = []
        if missing:
            parts.append("missing topics " + ", ".join(missing))
        if empty:
            parts.append("topics without messages " + ", ".join(empty))
        raise ReportError(f"{str(path)!r} lacks topics the report needs: {'; '.join(parts)} "
                          f"(required: {', '.join(REQUIRED_TOPICS)})")


def _arr(rows, width=None) -> np.ndarray:
    a = np.asarray(rows, dtype=float)
    if width is not None and a.size == 0:
        a = a.reshape(0, width)
    return a


def _fill(rec: Recording, raw: dict, ns: dict) -> None:
    for (kind, idx), msgs in raw.items():
        stamps = np.asarray(ns[(kind, idx)], dtype=np.int64)
        order = np.argsort(stamps, kind="stable")
        if np.any(np.diff(order) != 1):
            stamps, msgs = stamps[order], [msgs[k] for k in order]
        t = np.array([m.t for m in msgs]) if kind not in ("meta", "outcome") else None
        if kind == "uav":
            rec.uav[idx] = {"ns": stamps, "t": t, "pos": _arr([m.position for m in msgs], 3),
                            "vel": _arr([m.velocity for m in msgs], 3)}
        elif kind == "cmd":
            rec.cmd[idx] = {"ns": stamps, "t": t, "vel": _arr([m.velocity for m in msgs], 3)}
        elif kind == "ugv":
            rec.ugv[idx] = {"t": t, "pos": _arr([m.position[:2] for m in msgs], 2),
                            "h": np.array([m.platform_height for m in msgs], dtype=float)}
        elif kind == "payload":
            rec.payload = {"t": t, "center": _arr([m.bar_center for m in msgs], 3),
                           "ends": np.asarray([m.bar_ends for m in msgs], dtype=float),
                           "contacts": (msgs[-1].ground_contacts, msgs[-1].body_contacts) if msgs else (0, 0)}
        elif kind == "status":
            st = {"t": t, "stage": np.array([m.stage for m in msgs]), "V": np.array([m.V for m in msgs]),
                  "d": np.array([m.d for m in msgs]), "rho": np.array([m.rho for m in msgs]),
                  "f_raw": _arr([m.force_raw for m in msgs], 2), "f_filt": _arr([m.force_filtered for m in msgs], 2),
                  "ref": _arr([m.reference for m in msgs], 3)}
            for name in ERROR_NAMES:
                v = np.array([getattr(m.errors, name) for m in msgs], dtype=object)
                st["e_" + name] = np.array([np.nan if x is None else float(x) for x in v], dtype=float)
            for name in ANGLE_ERRORS_PI:
                st["e_" + name] = _wrap(st["e_" + name], math.pi)
            for name in ANGLE_ERRORS_2PI:
                st["e_" + name] = _wrap(st["e_" + name], 2 * math.pi)
            rec.status = st
        elif kind == "obstacles":
            m_max = max((len(m.positions) for m in msgs), default=0)
            pos = np.full((len(msgs), m_max, 3), np.nan)
            for k, m in enumerate(msgs):
                if m.positions:
                    pos[k, : len(m.positions)] = m.positions
            rec.obstacles = {"t": t, "pos": pos}
        elif kind == "wind":
            rec.wind = {"t": t, "vel": _arr([m.velocity for m in msgs], 3)}
        elif kind == "events":
            rec.events = [(m.t, m.kind, m.detail, m.at) for m in msgs]
        elif kind == "meta":
            rec.meta = msgspec.to_builtins(msgs[0])
        elif kind == "outcome":
            rec.outcome = msgspec.to_builtins(msgs[-1])


def _wrap(a: np.ndarray, period: float) -> np.ndarray:
    """Wrap to (−period/2, period/2]."""
    h = period / 2
    return h - np.mod(h - a, period)


# ---------------------------------------------------------------------------------------------
# metrics
def _f(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _rms(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else None


def _runs(mask: np.ndarray, t: np.ndarray) -> list[list[float]]:
    """[first, last] times of the runs of consecutive True samples."""
    out = []
    if not mask.any():
        return out
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    starts = np.flatnonzero(np.diff(m) == 1)
    ends = np.flatnonzero(np.diff(m) == -1) - 1
    for s, e in zip(starts, ends):
        out.append([float(t[s]), float(t[e])])
    return out


def _first(t: np.ndarray, mask: np.ndarray) -> float | None:
    k = np.flatnonzero(mask)
    return float(t[k[0]]) if k.size else None


def _band(rec: Recording) -> tuple[float, float]:
    if rec.meta and rec.meta.get("scenario"):
        try:
            c = tomllib.loads(rec.meta["scenario"]).get("controller", {})
            lo, hi = float(c.get("d_min", DEFAULT_BAND[0])), float(c.get("d_max", DEFAULT_BAND[1]))
            if lo < hi:
                return lo, hi
        except (tomllib.TOMLDecodeError, TypeError, ValueError, AttributeError):
            pass
    return DEFAULT_BAND


def _event_time(rec: Recording, kind: str, contains: str = "") -> float | None:
    """Time of the first ``run/events`` event of ``kind`` (whose detail contains ``contains``):
    its ``at`` field if set (the supervisor emits ``settled`` one settle period after the
    instant it reports), else the event's stamp."""
    for t, k, detail, at in rec.events:
        if k == kind and contains in detail:
            return float(at) if at is not None else float(t)
    return None


def event_times(rec: Recording) -> dict[str, float | None]:
    """Times of the marked events: first V > 0, ρ change, stage switch, touchdown, settled."""
    st = rec.status
    t = st["t"]
    switch = _first(t, st["stage"] == "landing")
    if switch is None:
        switch = _event_time(rec, "stage_switch", "-> landing")  # not "navigation -> rendezvous"
    touchdown = _event_time(rec, "touchdown")
    if touchdown is None:
        touchdown = _first(t, st["stage"] == "touchdown")
    settled = _event_time(rec, "settled")
    if settled is None:
        settled = _first(t, st["stage"] == "settled")
    rho_change = _first(t, np.abs(st["rho"] - st["rho"][0]) > 1e-9) if t.size else None
    return {"first_avoidance": _first(t, st["V"] > 0), "rho_change": rho_change, "stage_switch": switch,
            "touchdown": touchdown, "settled": settled}


def _interp(t_src: np.ndarray, x: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t_dst, t_src, x[:, a]) for a in range(x.shape[1])], axis=1)


def _settled_slip(rec: Recording, t_settled: float | None) -> float | None:
    """Largest x-y displacement (m) of the bar centre relative to the robots' midpoint, in the
    frame of the robots' line, from the settled time to the end (None if not settled): 0 for a
    bar carried without slipping."""
    if t_settled is None or not rec.ugv:
        return None
    tp, c = rec.payload["t"], rec.payload["center"]
    k = tp >= t_settled
    if not k.any():
        return None
    ids = sorted(rec.ugv)
    pos = [_interp(rec.ugv[j]["t"], rec.ugv[j]["pos"], tp[k]) for j in ids]
    mid = np.mean(pos, axis=0)
    rel = c[k, :2] - mid
    if len(pos) >= 2:  # in the frame of the robots' line (robot 1 -> robot 2): they turn on their path
        line = pos[1] - pos[0]
        g = np.arctan2(line[:, 1], line[:, 0])
        cg, sg = np.cos(g), np.sin(g)
        rel = np.stack([cg * rel[:, 0] + sg * rel[:, 1], -sg * rel[:, 0] + cg * rel[:, 1]], axis=1)
    return _f(np.max(np.linalg.norm(rel - rel[0], axis=1)))


def metrics_of(rec: Recording) -> dict:
    """Metrics of a loaded :class:`Recording` (see the module docstring); JSON-ready."""
    st = rec.status
    t = st["t"]
    ev = event_times(rec)
    m: dict = {"recording": rec.path.name, "truncated": rec.truncated}
    m["duration"] = _f(max(float(t[-1]) if t.size else 0.0, float(rec.payload["t"][-1])))
    m["final_stage"] = str(st["stage"][-1]) if t.size else None
    m["first_avoidance_time"] = _f(ev["first_avoidance"])
    m["rho_change_time"] = _f(ev["rho_change"])
    m["stage_switch_time"] = _f(ev["stage_switch"])
    m["touchdown_time"] = _f(ev["touchdown"])
    m["settled_time"] = _f(ev["settled"])

    # final bar-centre error to the robots' midpoint (last samples)
    c = rec.payload["center"][-1]
    ids = sorted(rec.ugv)
    mid = np.mean([rec.ugv[j]["pos"][-1] for j in ids], axis=0)
    h_r = float(np.mean([rec.ugv[j]["h"][-1] for j in ids]))
    m["final_bar_error_xy"] = _f(np.hypot(c[0] - mid[0], c[1] - mid[1]))
    m["final_bar_error_z"] = _f(c[2] - h_r)
    m["landing_height"] = _f(h_r)

    # bar contacts the payload does not resist (sims/robot_body.py) and slip once settled
    g_n, b_n = rec.payload.get("contacts", (0, 0))
    m["bar_ground_contacts"] = int(g_n)
    m["bar_body_contacts"] = int(b_n)
    m["settled_slip_xy"] = _settled_slip(rec, m["settled_time"])

    # UAV distance band over the navigation stage
    lo, hi = _band(rec)
    nav = np.isin(st["stage"], ("navigation", "rendezvous"))  # the law (19) in both
    d = st["d"]
    m["d_band"] = [lo, hi]
    m["d_band_fraction"] = _f(np.mean((d[nav] >= lo) & (d[nav] <= hi))) if nav.any() else None
    m["d_nav_min"] = _f(d[nav].min()) if nav.any() else None
    m["d_nav_max"] = _f(d[nav].max()) if nav.any() else None

    # collision measure and avoidance windows
    V = st["V"]
    k = int(np.argmax(V)) if V.size else 0
    m["V_max"] = _f(V[k]) if V.size else None
    m["V_max_time"] = _f(t[k]) if V.size else None
    active = V > 0
    m["avoidance_windows"] = _runs(active, t)

    # bar tracking (navigation stage), inside / outside the avoidance windows
    e_bar = np.sqrt(st["e_x"] ** 2 + st["e_y"] ** 2 + st["e_z"] ** 2)
    m["bar_rms_outside"] = _rms(e_bar[nav & ~active])
    m["bar_rms_inside"] = _rms(e_bar[nav & active])
    m["bar_yaw_rms"] = _rms(st["e_gamma2"][nav])

    # weight share from the filtered forces
    ff = st["f_filt"]
    tot = ff[:, 0] + ff[:, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(tot > 0, ff[:, 0] / tot, np.nan)
    for a, b in WEIGHT_WINDOWS:
        w = (t >= a - 1e-9) & (t <= b + 1e-9) & np.isfinite(share)
        key = f"{int(a)}_{int(b)}"
        m[f"weight_share_{key}"] = _f(np.mean(share[w])) if w.any() else None
        m[f"rho_{key}"] = _f(np.mean(st["rho"][w])) if w.any() else None

    # velocity tracking at matching stamps
    for i in sorted(rec.uav):
        if i not in rec.cmd:
            m[f"vel_rms_uav{i}"] = None
            continue
        u, cm = rec.uav[i], rec.cmd[i]
        _, iu, ic = np.intersect1d(u["ns"], cm["ns"], assume_unique=False, return_indices=True)
        err = np.linalg.norm(cm["vel"][ic] - u["vel"][iu], axis=1)
        m[f"vel_rms_uav{i}"] = _rms(err)
        m[f"vel_rms_uav{i}_samples"] = int(err.size)

    # min distance from each UAV and the bar centre to each obstacle
    ob = rec.obstacles
    objects = {f"uav{i}": (rec.uav[i]["t"], rec.uav[i]["pos"]) for i in sorted(rec.uav)}
    objects["bar"] = (rec.payload["t"], rec.payload["center"])
    n_obs = ob["pos"].shape[1] if ob["pos"].ndim == 3 else 0
    m["obstacles"] = n_obs
    for name, (ts, xs) in objects.items():
        inside = (ob["t"] >= ts[0]) & (ob["t"] <= ts[-1])
        tt = ob["t"][inside]
        p = _interp(ts, xs, tt) if tt.size else np.zeros((0, 3))
        for n in range(n_obs):
            dist = np.linalg.norm(ob["pos"][inside, n] - p, axis=1)
            ok = np.isfinite(dist)
            if ok.any():
                kk = int(np.flatnonzero(ok)[np.argmin(dist[ok])])
                m[f"min_dist_{name}_obs{n + 1}"] = _f(dist[kk])
                m[f"min_dist_{name}_obs{n + 1}_t"] = _f(tt[kk])
            else:
                m[f"min_dist_{name}_obs{n + 1}"] = None
                m[f"min_dist_{name}_obs{n + 1}_t"] = None

    # wind window (informational, for the figures)
    if rec.wind:
        on = np.linalg.norm(rec.wind["vel"], axis=1) > 1e-9
        k_on = np.flatnonzero(on)
        m["wind_window"] = [float(rec.wind["t"][k_on[0]]), float(rec.wind["t"][k_on[-1]])] if k_on.size else None
    else:
        m["wind_window"] = None
    m["paper"] = {k: v[1] for k, v in PAPER.items()}
    if rec.outcome is not None:
        m["outcome"] = rec.outcome.get("outcome")
        m["outcome_reason"] = rec.outcome.get("reason", "")
    return m


#: names of the metrics of :func:`metrics_of` (with :data:`METRIC_PATTERNS` for the indexed ones)
METRIC_NAMES = frozenset((
    "truncated", "duration", "final_stage", "first_avoidance_time", "rho_change_time", "stage_switch_time",
    "touchdown_time", "settled_time", "final_bar_error_xy", "final_bar_error_z", "landing_height", "d_band",
    "bar_ground_contacts", "bar_body_contacts", "settled_slip_xy",
    "d_band_fraction", "d_nav_min", "d_nav_max", "V_max", "V_max_time", "avoidance_windows", "bar_rms_outside",
    "bar_rms_inside", "bar_yaw_rms", "obstacles", "wind_window",
))
METRIC_PATTERNS = (re.compile(r"vel_rms_uav[0-9]+(_samples)?"), re.compile(r"min_dist_(uav[0-9]+|bar)_obs[0-9]+(_t)?"),
                   re.compile(r"(weight_share|rho)_[0-9]+_[0-9]+"))


#: short names of report metrics (campaign criteria: ``final_xy_error < 0.10``)
METRIC_ALIASES = {"final_xy_error": "final_bar_error_xy", "final_z_error": "final_bar_error_z",
                  "d_in_band": "d_band_fraction"}


def is_metric_name(name: str) -> bool:
    """Whether ``name`` is a metric of :func:`metrics_of` (e.g. ``V_max``, ``vel_rms_uav1``)."""
    return name in METRIC_NAMES or any(p.fullmatch(name) for p in METRIC_PATTERNS)


def outcome_metrics(m: dict) -> dict:
    """The metrics that ``run/outcome`` carries: those of :func:`metrics_of` but the paper's
    reference texts (``paper``), the file's name (``recording``: not a property of the run, and
    a lockstep run's topics are the same bit for bit wherever it is recorded) and the outcome."""
    return {k: v for k, v in m.items() if k not in ("paper", "recording", "outcome", "outcome_reason")}


def compute_metrics(path) -> dict:
    """Metrics of the recording at ``path`` (or of a loaded :class:`Recording`), each keyed as
    in the module docstring; ``m["paper"]`` holds what the paper reports for the same keys.
    Values are floats (None when not reached / not available), lists, ints or strings."""
    rec = path if isinstance(path, Recording) else load(path)
    return metrics_of(rec)


# ---------------------------------------------------------------------------------------------
# the table
#: key -> (label, what the paper reports (NOTES §6), unit)
PAPER: dict[str, tuple[str, str, str]] = {
    "first_avoidance_time": ("first avoidance (V > 0)", "≈ 7 s (dynamic obstacle detected)", "s"),
    "rho_change_time": ("weight-share reference ρ change", "≈ 45 s", "s"),
    "stage_switch_time": ("switch to landing", "134.1 s", "s"),
    "touchdown_time": ("touchdown", "— (not in the paper; NOTES §4 touchdown rule)", "s"),
    "settled_time": ("bar settled on the robots", "167.2 s", "s"),
    "final_bar_error_xy": ("final bar-centre error to robots' midpoint, x-y", "bar settled on the robots (issue: < 0.10 m)", "m"),
    "final_bar_error_z": ("final bar-centre height above landing height", "settled on the platforms (≈ 0)", "m"),
    "d_band_fraction": ("navigation time with d in band", "within [3, 5] m except brief excursions (issue: ≥ 0.95)", ""),
    "d_nav_min": ("min d (navigation)", "≥ 3 m except brief excursions", "m"),
    "d_nav_max": ("max d (navigation)", "≤ 5 m except brief excursions", "m"),
    "V_max": ("max collision measure V", "well below 1 (issue: < 0.1)", ""),
    "V_max_time": ("time of max V", "in an avoidance window", "s"),
    "avoidance_windows": ("avoidance windows (V > 0)", "≈ 7–12 s, ≈ 41–49 s", "s"),
    "bar_rms_outside": ("bar tracking RMS ‖(x̃,ỹ,z̃)‖, outside windows", "very good", "m"),
    "bar_rms_inside": ("bar tracking RMS ‖(x̃,ỹ,z̃)‖, inside windows", "degraded during avoidance", "m"),
    "bar_yaw_rms": ("bar-yaw error RMS γ̃2 (navigation)", "small throughout, barely affected by wind", "rad"),
    "weight_share_40_45": ("weight share f̌1/(f̌1+f̌2), 40–45 s", "toward 3/5, not reached before 45 s (< 0.6)", ""),
    "weight_share_80_90": ("weight share f̌1/(f̌1+f̌2), 80–90 s", "toward 1/2", ""),
    "vel_rms_uav": ("velocity-tracking RMS ‖v_c − v‖", "commanded and actual close throughout (Fig. 7)", "m/s"),
    "min_dist": ("min distance to obstacle", "obstacles avoided (V well below 1)", "m"),
}


def _fmt(v, unit: str = "") -> str:
    """A value for the table: times to 0.01 s, other floats to 4 significant decimals."""
    if v is None:
        return "— (not reached)"
    suffix = f" {unit}" if unit else ""
    if isinstance(v, list):
        if not v:
            return "none"
        if isinstance(v[0], list):
            return ", ".join(f"{a:.2f}–{b:.2f}" for a, b in v) + suffix
        return "[" + ", ".join(f"{x:.3g}" for x in v) + "]" + suffix
    if isinstance(v, float):
        a = abs(v)
        if unit == "s" or a >= 100:
            return f"{v:.2f}{suffix}"
        if a != 0 and a < 1e-3:
            return f"{v:.3e}{suffix}"
        return f"{v:.4f}{suffix}"
    return str(v)


def _width(s: str) -> int:
    """Display width (combining accents take no column)."""
    return sum(0 if unicodedata.combining(ch) else 1 for ch in s)


def _pad(s: str, w: int) -> str:
    return s + " " * (w - _width(s))


def format_table(metrics: dict) -> str:
    """Plain-text table ``metric | this run | paper``."""
    rows: list[tuple[str, str, str]] = []
    for key, (label, paper, unit) in PAPER.items():
        if key == "vel_rms_uav":
            for k in sorted(x for x in metrics if re.fullmatch(r"vel_rms_uav[0-9]+", x)):
                rows.append((f"{label}, UAV {k[len('vel_rms_uav'):]}", _fmt(metrics[k], unit), paper))
        elif key == "min_dist":
            for k in sorted(x for x in metrics if re.fullmatch(r"min_dist_[a-z0-9]+_obs[0-9]+", x)):
                _, _, obj, obs = k.split("_")
                v, tk = metrics[k], metrics.get(k + "_t")
                val = _fmt(v, unit) + (f" at {tk:.2f} s" if v is not None and tk is not None else "")
                rows.append((f"{label}: {obj} – obstacle {obs[3:]}", val, paper))
        elif key in metrics:
            rows.append((label, _fmt(metrics[key], unit), paper))
    head = ("metric", "this run", "paper")
    w = [max(_width(r[c]) for r in [*rows, head]) for c in range(3)]
    line = "-+-".join("-" * x for x in w)
    out = [f"recording: {metrics.get('recording', '?')}   duration: {_fmt(metrics.get('duration'), 's')}   "
           f"final stage: {metrics.get('final_stage')}",
           " | ".join(_pad(h, x) for h, x in zip(head, w)).rstrip(), line]
    out += [" | ".join(_pad(c, x) for c, x in zip(r, w)).rstrip() for r in rows]
    return "\n".join(out)


# ---------------------------------------------------------------------------------------------
# figures (paper Figs. 4–7)
def _decimate(n: int, target: int = 5000) -> slice:
    return slice(None, None, max(1, n // target))


def _at(t: np.ndarray, x: np.ndarray, when: float):
    k = int(np.clip(np.searchsorted(t, when), 0, len(t) - 1))
    return x[k]


def _mark_events(ax, ev: dict, wind, windows, *, legend: bool = False) -> None:
    if wind:
        ax.axvspan(wind[0], wind[1], color="tab:blue", alpha=0.08, label="wind on" if legend else None)
    for n, (a, b) in enumerate(windows):
        ax.axvspan(a, b, color="tab:red", alpha=0.12, label="V > 0" if legend and n == 0 else None)
    styles = {"rho_change": ("tab:green", "--", "ρ change"), "stage_switch": ("k", "-", "stage switch"),
              "touchdown": ("tab:purple", ":", "touchdown"), "settled": ("tab:gray", "-.", "settled")}
    for key, (col, ls, lab) in styles.items():
        if ev.get(key) is not None:
            ax.axvline(ev[key], color=col, ls=ls, lw=1.0, label=lab if legend else None)


def make_figures(path, out_dir) -> list[Path]:
    """PNG figures reproducing the paper's Figs. 4–7 from the recording at ``path`` (or a
    loaded :class:`Recording`) into ``out_dir`` (created). Returns the files written:
    ``fig4_trajectories.png`` (XY, XZ, YZ, 3D), ``fig5_forces.png``, ``fig6_task_errors.png``,
    ``fig7_velocities.png``."""
    # Agg through the object-oriented API (Figure.savefig to .png), no pyplot global state
    import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3d projection)
    from matplotlib.figure import Figure

    rec = path if isinstance(path, Recording) else load(path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ev = event_times(rec)
    mets = metrics_of(rec)
    windows, wind = mets["avoidance_windows"], mets["wind_window"]
    files: list[Path] = []
    st = rec.status
    t = st["t"]
    uav_ids = sorted(rec.uav)
    colors = {1: "tab:blue", 2: "tab:orange", 3: "tab:green", 4: "tab:red"}

    # ---- Fig. 4: trajectories --------------------------------------------------------------
    fig = Figure(figsize=(13, 11), dpi=100)
    views = [("x", "y", 0, 1), ("x", "z", 0, 2), ("y", "z", 1, 2)]
    axes = [fig.add_subplot(2, 2, n + 1) for n in range(3)] + [fig.add_subplot(2, 2, 4, projection="3d")]
    pc, pt = rec.payload["center"], rec.payload["t"]
    series = []
    for i in uav_ids:
        s = _decimate(len(rec.uav[i]["t"]))
        series.append((f"UAV {i}", rec.uav[i]["pos"][s], dict(color=colors.get(i, "k"), lw=1.0)))
    s = _decimate(len(pt))
    series.append(("bar centre", pc[s], dict(color="saddlebrown", lw=1.5)))
    s = _decimate(len(t))
    series.append(("bar reference", st["ref"][s], dict(color="m", lw=1.0, ls="--")))
    for j in sorted(rec.ugv):
        g = rec.ugv[j]
        s = _decimate(len(g["t"]))
        p3 = np.column_stack([g["pos"][s], g["h"][s]])
        series.append((f"robot {j}", p3, dict(color="tab:green", lw=1.0, ls=":" if j % 2 else "-.")))
    ob = rec.obstacles
    for n in range(ob["pos"].shape[1]):
        po = ob["pos"][:, n]
        po = po[np.isfinite(po).all(axis=1)]
        if not len(po):
            continue
        moving = np.ptp(po, axis=0).max() > 1e-6
        s = _decimate(len(po))
        series.append((f"obstacle {n + 1}", po[s] if moving else po[:1],
                       dict(color="tab:red", lw=0.8, alpha=0.6) if moving else dict(color="tab:red", marker="o", ms=9, ls="")))
    snaps = [(k, v) for k, v in ev.items() if v is not None] + [("start", float(pt[0])), ("end", float(pt[-1]))]
    for ax, (a, b, ia, ib) in zip(axes[:3], views):
        for lab, p, kw in series:
            ax.plot(p[:, ia], p[:, ib], label=lab, **kw)
        ax.set_xlabel(f"{a} [m]")
        ax.set_ylabel(f"{b} [m]")
        ax.set_title(f"{a.upper()}{b.upper()} view")
        if (a, b) == ("x", "y"):
            ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    ax3 = axes[3]
    for lab, p, kw in series:
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], label=lab, **kw)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.set_title("3D")
    # formation snapshots at the event times: UAVs, cables (straight proxy), bar
    for name, when in snaps:
        ends = _at(pt, rec.payload["ends"], when)
        ups = {i: _at(rec.uav[i]["t"], rec.uav[i]["pos"], when) for i in uav_ids}
        cen = _at(pt, pc, when)
        for ax, (_, _, ia, ib) in zip(axes[:3], views):
            ax.plot(ends[:, ia], ends[:, ib], color="k", lw=2.5)
            for n, i in enumerate(uav_ids[:2]):
                ax.plot([ups[i][ia], ends[n][ia]], [ups[i][ib], ends[n][ib]], color="gray", lw=0.8)
                ax.plot(ups[i][ia], ups[i][ib], "^", color=colors.get(i, "k"), ms=6)
            ax.annotate(f"{name.replace('_', ' ')} {when:.1f} s", (cen[ia], cen[ib]), fontsize=7,
                        xytext=(4, 4), textcoords="offset points")
        ax3.plot(ends[:, 0], ends[:, 1], ends[:, 2], color="k", lw=2.5)
        for n, i in enumerate(uav_ids[:2]):
            ax3.plot([ups[i][0], ends[n][0]], [ups[i][1], ends[n][1]], [ups[i][2], ends[n][2]], color="gray", lw=0.8)
        ax3.text(cen[0], cen[1], cen[2], f"{when:.1f} s", fontsize=7)
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle("Fig. 4 — trajectories of the UAVs, bar centre, robots, reference and obstacles (events marked)")
    fig.tight_layout()
    files.append(out / "fig4_trajectories.png")
    fig.savefig(files[-1])

    # ---- Fig. 5: forces --------------------------------------------------------------------
    fig = Figure(figsize=(12, 9), dpi=100)
    s = _decimate(len(t))
    n_u = st["f_raw"].shape[1]
    axs = [fig.add_subplot(n_u + 1, 1, n + 1) for n in range(n_u + 1)]
    for n in range(n_u):
        ax = axs[n]
        ax.plot(t[s], st["f_raw"][s, n], color="0.6", lw=0.6, label=f"f{n + 1} raw")
        ax.plot(t[s], st["f_filt"][s, n], color=colors.get(n + 1, "k"), lw=1.5, label=f"f{n + 1} filtered")
        _mark_events(ax, ev, None, [], legend=(n == 0))
        ax.set_ylabel(f"UAV {n + 1} force [N]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    tot = st["f_filt"].sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(tot > 0, st["f_filt"][:, 0] / tot, np.nan)
    ax = axs[-1]
    ax.plot(t[s], share[s], color="tab:blue", label="f̌1/(f̌1+f̌2)")
    ax.plot(t[s], st["rho"][s], color="k", ls="--", label="ρ (reference)")
    for a, b in WEIGHT_WINDOWS:
        ax.axvspan(a, b, color="tab:olive", alpha=0.12)
    _mark_events(ax, ev, None, [])
    ax.set_ylabel("weight share")
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    fig.suptitle("Fig. 5 — UAV cable forces, raw and filtered; weight share vs ρ")
    fig.tight_layout()
    files.append(out / "fig5_forces.png")
    fig.savefig(files[-1])

    # ---- Fig. 6: task errors by priority ----------------------------------------------------
    groups = [g for g in PRIORITY_GROUPS if any(np.isfinite(st["e_" + n]).any() for n in g[1])]
    fig = Figure(figsize=(12, 2.4 * (len(groups) + 1) + 1), dpi=100)
    axs = [fig.add_subplot(len(groups) + 1, 1, n + 1) for n in range(len(groups) + 1)]
    axs[0].plot(t[s], st["V"][s], color="tab:red", label="V")
    axs[0].set_ylabel("priority 1: V")
    _mark_events(axs[0], ev, wind, windows, legend=True)
    axs[0].legend(fontsize=7, loc="upper right", ncol=3)
    axs[0].grid(True, alpha=0.3)
    units = {"d": "m", "z": "m", "x": "m", "y": "m", "xm": "m", "ym": "m", "dm": "m"}
    for ax, (title, names) in zip(axs[1:], groups):
        for n in names:
            e = st["e_" + n]
            if np.isfinite(e).any():
                ax.plot(t[s], e[s], lw=1.0, label=f"{n} [{units.get(n, 'rad')}]")
        _mark_events(ax, ev, wind, windows)
        ax.set_ylabel(title, fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=4)
    axs[-1].set_xlabel("t [s]")
    fig.suptitle("Fig. 6 — task errors by priority (wind window blue, V > 0 red, ρ change and stage switch marked)")
    fig.tight_layout()
    files.append(out / "fig6_task_errors.png")
    fig.savefig(files[-1])

    # ---- Fig. 7: commanded vs actual velocities ---------------------------------------------
    fig = Figure(figsize=(13, 8), dpi=100)
    ncol = max(1, len(uav_ids))
    for c, i in enumerate(uav_ids):
        u = rec.uav[i]
        su = _decimate(len(u["t"]))
        cm = rec.cmd.get(i)
        for r, comp in enumerate("xyz"):
            ax = fig.add_subplot(3, ncol, r * ncol + c + 1)
            ax.plot(u["t"][su], u["vel"][su, r], color=colors.get(i, "k"), lw=1.0, label="actual")
            if cm is not None:
                sc = _decimate(len(cm["t"]))
                ax.plot(cm["t"][sc], cm["vel"][sc, r], color="k", lw=0.8, ls="--", label="commanded")
            _mark_events(ax, ev, None, [])
            ax.set_ylabel(f"v{comp} [m/s]")
            ax.grid(True, alpha=0.3)
            if r == 0:
                ax.set_title(f"UAV {i}")
                ax.legend(fontsize=7, loc="upper right")
            if r == 2:
                ax.set_xlabel("t [s]")
    fig.suptitle("Fig. 7 — commanded (v_c) vs actual UAV velocities (world)")
    fig.tight_layout()
    files.append(out / "fig7_velocities.png")
    fig.savefig(files[-1])
    return files


# ---------------------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="barlift report",
                                description="Metrics (vs the paper) and Figs. 4–7 of a recorded run; reads only the MCAP file.")
    p.add_argument("recording", metavar="RUN.mcap", help="MCAP recording of a run")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="directory for the figures and metrics.json/metrics.txt (default: RUN_report next to the file)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON instead of the table")
    p.add_argument("--no-figures", action="store_true", help="compute the metrics only")
    return p


def main(argv: list[str] | None = None) -> int:
    """``barlift report RUN.mcap [--out DIR] [--json] [--no-figures]``. Returns the exit code
    (0 ok, 2 bad recording)."""
    args = _parser().parse_args(argv)
    path = Path(args.recording)
    try:
        rec = load(path)
        mets = metrics_of(rec)
    except ReportError as e:
        print(f"barlift report: error: {e}", file=sys.stderr)
        return 2
    if rec.truncated:
        print(f"barlift report: warning: {path} has no MCAP summary (run interrupted?): reporting the complete "
              "chunks only", file=sys.stderr)
    if args.json:
        print(json.dumps(mets, indent=2, ensure_ascii=False))
    else:
        print(format_table(mets))
    if not args.no_figures:
        out = Path(args.out) if args.out else path.with_name(path.stem + "_report")
        files = make_figures(rec, out)
        (out / "metrics.json").write_text(json.dumps(mets, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
        (out / "metrics.txt").write_text(format_table(mets) + "\n", encoding="utf-8")
        print("figures: " + ", ".join(str(f) for f in files), file=sys.stderr if args.json else sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
