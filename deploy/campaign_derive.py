"""Derived values of a campaign variant (``[derive]``): set from the variant's own resolved
scenario after ``[set]`` and ``[vary]``, so that values that depend on drawn ones stay
consistent (DESIGN §8, :mod:`barlift.deploy.campaign`).

``[derive]`` maps a key path to a helper, by name (``"formation_start"``) or as a table with
its arguments (``{ mission_bound = { rendezvous_speed = 0.5 } }``). Each helper applies at one
key path only (refused elsewhere) and its arguments are typed (:class:`msgspec.Struct`,
unknown or ill-typed ones refused naming the field). Helpers run in file order, each on the
variant as the previous ones left it:

- ``"uav" = "formation_start"`` — every ``[uav.N]`` placed for the bar reference at t = 0:
  the bar centre at ξ_ℓ*(0), the bar along the reference's horizontal velocity there (heading
  ψ0 = atan2(ẏ*, ẋ*); ``controller.trajectory.heading`` if the reference starts at rest), the
  UAVs d0 = (d_min + d_max)/2 apart along it (UAV 1 ahead), each at the height of its
  splayed cable, h = √(l_C² − ((d0 − l_B)/2)²) + attach_offset, yaw ψ0 — the paper's initial
  state (NOTES §4) for any trajectory. Two UAVs.
- ``"ugv.initial_poses" = "path_start"`` (``{ path_start = { spacing = S } }``) — the robots'
  control points on the start of ``[ugv.path]`` (s = 0; an ``expr`` path: s = s_range[0]), S
  apart along its tangent (robot 1 ahead, default S = ``payload.bar_length``), heading along
  the tangent.
- ``"controller.trajectory.end" = { trajectory_end = { periods = P } }`` — the navigation
  trajectory ends after P of its periods (then the controller's rendezvous stage flies to the
  robots), whatever period was drawn.
- ``"run.duration" = { mission_bound = { ... } }`` — a duration bound for the whole mission:
  t_nav (the navigation's end: ``controller.trajectory.end`` where the scenario has it,
  else ``periods`` × ``controller.trajectory.period``) + the rendezvous (the horizontal
  distance from ξ_ℓ*(t_nav) to the robots' midpoint at t_nav, which moves along its path at
  ``ugv.path.speed`` from its start, over ``rendezvous_speed``) + the descent (from the
  reference height at t_nav to the platforms at ``descent_rate``) + ``landing`` (alignment,
  touchdown and the weight hand-over) + ``settled`` (the time the run goes on settled). With
  ``[run] stop_after_settled`` a run that settles stops sooner; one that does not is
  ``incomplete`` at the bound.
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec
import numpy as np
from msgspec import Meta

Pos = Annotated[float, Meta(gt=0.0)]
NonNeg = Annotated[float, Meta(ge=0.0)]


class DeriveError(ValueError):
    """A ``[derive]`` entry was refused (the message names the key path and what was expected)."""


class _Args(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    pass


class FormationStartArgs(_Args):
    """``formation_start``: no arguments."""


class PathStartArgs(_Args):
    """``path_start``: ``spacing`` (m) between the robots' control points; default
    ``payload.bar_length``."""

    spacing: Pos | None = None


class TrajectoryEndArgs(_Args):
    """``trajectory_end``: the navigation's length in trajectory periods."""

    periods: Pos = 1.0


class MissionBoundArgs(_Args):
    """``mission_bound``: the terms of the bound (s, m/s)."""

    #: navigation length in periods of the trajectory (when the scenario has no trajectory end)
    periods: Pos = 1.0
    #: closing speed of the rendezvous, m/s
    rendezvous_speed: Pos = 0.5
    #: bar descent rate of the landing, m/s
    descent_rate: Pos = 0.2
    #: alignment, touchdown and hand-over, s
    landing: NonNeg = 30.0
    #: how long the run goes on settled, s
    settled: NonNeg = 10.0


def _traj(doc):
    from barlift.sims.paths import BarTrajectory, BarTrajectoryParams

    return BarTrajectory(msgspec.convert(doc["controller"]["trajectory"], BarTrajectoryParams))


def _planar(doc):
    from barlift.sims.paths import PlanarPath, PlanarPathParams

    return PlanarPath(msgspec.convert(doc["ugv"]["path"], PlanarPathParams))


def _path_s0(path) -> float:
    return float(path.params.s_range[0]) if path.params.kind == "expr" else 0.0


def formation_start(doc, args: FormationStartArgs):
    """The ``uav`` table with ``position`` and ``yaw`` of each UAV set (see the module docstring)."""
    uav = {k: dict(v) for k, v in doc["uav"].items()}
    if sorted(uav) != ["1", "2"]:
        raise DeriveError(f"formation_start places two UAVs (uav.1, uav.2); the variant has {sorted(uav)}")
    D = _traj(doc).evaluate(0.0)
    p0, v0 = D[0], D[1]
    psi = (math.atan2(v0[1], v0[0]) if math.hypot(v0[0], v0[1]) > 1e-6
           else float(doc["controller"]["trajectory"]["heading"]))
    c = doc["controller"]
    d0 = 0.5 * (float(c["d_min"]) + float(c["d_max"]))
    lc, lb = float(doc["payload"]["cable_length"]), float(doc["payload"]["bar_length"])
    half = 0.5 * (d0 - lb)
    if abs(half) >= lc:
        raise DeriveError(f"formation_start: d0 = {d0} m cannot be reached with cables of {lc} m and a bar of {lb} m")
    h = math.sqrt(lc * lc - half * half)
    u = np.array([math.cos(psi), math.sin(psi)])
    for k, sign in (("1", 1.0), ("2", -1.0)):
        xy = p0[:2] + sign * 0.5 * d0 * u
        uav[k]["position"] = [float(xy[0]), float(xy[1]), float(p0[2] + h + float(uav[k]["attach_offset"]))]
        uav[k]["yaw"] = float(psi)
    return uav


def path_start(doc, args: PathStartArgs):
    """``ugv.initial_poses`` on the start of the robots' path (see the module docstring)."""
    n = len(doc["ugv"]["initial_poses"])
    if n != 2:
        raise DeriveError(f"path_start places two robots; the variant has {n} initial poses")
    path = _planar(doc)
    s0 = _path_s0(path)
    P, th = path.point(s0), path.tangent(s0)
    sp = args.spacing if args.spacing is not None else float(doc["payload"]["bar_length"])
    u = np.array([math.cos(th), math.sin(th)])
    return [[float(x) for x in (P + 0.5 * sp * u)] + [float(th)],
            [float(x) for x in (P - 0.5 * sp * u)] + [float(th)]]


def robots_midpoint_at(path, t: float, steps: int = 400) -> np.ndarray:
    """The point of ``path`` reached at time t (s) from its start at ``path.speed`` (m/s) along
    the arc (an ``expr`` path: ds/dt = v/‖ξ*'(s)‖, RK4 in ``steps`` steps)."""
    s0, v = _path_s0(path), path.speed
    if path.params.kind in ("circle", "line"):
        return path.point(s0 + v * t)
    f = lambda s: v / max(1e-9, float(np.linalg.norm(path.derivatives(s)[1])))  # noqa: E731
    s, h = s0, t / steps
    for _ in range(steps):
        k1 = f(s)
        k2 = f(s + 0.5 * h * k1)
        k3 = f(s + 0.5 * h * k2)
        k4 = f(s + h * k3)
        s += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
    return path.point(s)


def trajectory_end(doc, args: TrajectoryEndArgs) -> float:
    """``controller.trajectory.end`` = ``periods`` × ``controller.trajectory.period`` (s)."""
    return float(args.periods * float(doc["controller"]["trajectory"]["period"]))


def navigation_end(doc, periods: float) -> float:
    """The navigation's end (s): ``controller.trajectory.end`` if the scenario has it (set and
    finite), else ``periods`` trajectory periods."""
    end = doc["controller"]["trajectory"].get("end")
    if isinstance(end, int | float) and not isinstance(end, bool) and 0 < end < math.inf:
        return float(end)
    return periods * float(doc["controller"]["trajectory"]["period"])


def mission_bound(doc, args: MissionBoundArgs) -> float:
    """``run.duration``: the bound of the module docstring (s, rounded up to 1 s)."""
    t_nav = navigation_end(doc, args.periods)
    ref = _traj(doc).position(t_nav)
    mid = robots_midpoint_at(_planar(doc), t_nav)
    dist = float(math.hypot(ref[0] - mid[0], ref[1] - mid[1]))
    h_r = float(doc["ugv"]["platform_height"])
    t = (t_nav + dist / args.rendezvous_speed + max(0.0, float(ref[2]) - h_r) / args.descent_rate
         + args.landing + args.settled)
    return float(math.ceil(t))


#: helper name -> (the key path it applies at, its argument type, the function)
HELPERS = {
    "formation_start": ("uav", FormationStartArgs, formation_start),
    "path_start": ("ugv.initial_poses", PathStartArgs, path_start),
    "trajectory_end": ("controller.trajectory.end", TrajectoryEndArgs, trajectory_end),
    "mission_bound": ("run.duration", MissionBoundArgs, mission_bound),
}


def parse(path: str, spec):
    """A ``[derive]`` entry -> (helper name, typed arguments). Raises :class:`DeriveError`."""
    if isinstance(spec, str):
        name, raw = spec, {}
    elif isinstance(spec, dict) and len(spec) == 1 and isinstance(next(iter(spec.values())), dict):
        name, raw = next(iter(spec.items()))
    else:
        raise DeriveError(f"invalid derive entry for {path!r}: expected a helper name or {{ helper = {{ args }} }} "
                          f"with one of {sorted(HELPERS)}, got {spec!r}")
    if name not in HELPERS:
        raise DeriveError(f"invalid derive entry for {path!r}: unknown helper {name!r} (expected one of {sorted(HELPERS)})")
    target, typ, _ = HELPERS[name]
    if path != target:
        raise DeriveError(f"invalid derive entry for {path!r}: {name} sets {target!r}, not {path!r}")
    try:
        args = msgspec.convert(raw, typ)
    except msgspec.ValidationError as e:
        raise DeriveError(f"invalid derive entry for {path!r}: {name}: {e}") from None
    return name, args


def apply(name: str, args, doc):
    """The value of helper ``name`` with ``args`` on the variant ``doc`` (a resolved scenario dict)."""
    try:
        return HELPERS[name][2](doc, args)
    except DeriveError:
        raise
    except (ValueError, KeyError, msgspec.ValidationError) as e:
        raise DeriveError(f"{name}: {e}") from None
