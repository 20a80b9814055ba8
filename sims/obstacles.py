"""Static and moving point obstacles (paper Section 6; NOTES §2.4 and §5).

Each obstacle is a point whose position and velocity are analytic functions of time, so any
number of them can be declared in a scenario (``[[env.obstacles]]``) without code:

- ``static``: ξ_o(t) = position.
- ``circle``: a horizontal circle, ξ_o(t) = center + radius·[cos φ, sin φ, 0] with
  φ(t) = phase + direction·2π t/period; velocity radius·φ̇·[−sin φ, cos φ, 0].
  The paper's dynamic obstacle (NOTES §2.4), ξ_o2(t) = [2cos(16πt/T) + 10, 2sin(16πt/T) − 5, 14]
  with T = 90 s, is ``center = [10, -5, 14], radius = 2, period = 11.25`` (= T/8), phase 0,
  direction +1.
- ``linear``: ξ_o(t) = start + velocity·(t − t0).
- ``reference``: a static point on the bar's navigation reference, ξ_o(t) = ξ_ℓ*(time) + offset
  (``[controller.trajectory]``, :class:`barlift.sims.paths.BarTrajectory`): an obstacle that
  the reference path meets at ``time`` whatever trajectory a scenario (or a campaign variant)
  flies. The paper's static obstacle [0, 0, 10] is ``kind = "reference", time = 45`` of the
  paper's eight (ξ_ℓ*(T/2) = [0, 0, 10], T = 90 s).

Any entry may be switched off with ``enabled = false`` (it is then not published: e.g. a
campaign that adds an obstacle in only some of its variants).

The paper's two obstacles in TOML::

    [[env.obstacles]]
    kind = "static"
    position = [0.0, 0.0, 10.0]

    [[env.obstacles]]
    kind = "circle"
    center = [10.0, -5.0, 14.0]
    radius = 2.0
    period = 11.25
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec
import numpy as np
from msgspec import Meta

Vec3 = Annotated[list[float], Meta(min_length=3, max_length=3, description="3-vector, world ENU")]

_FIELDS = {
    "static": ("position",),
    "circle": ("center", "radius", "period"),
    "linear": ("start", "velocity"),
    "reference": ("time",),
}
_OPTIONAL = {"static": (), "circle": ("phase", "direction"), "linear": ("t0",), "reference": ("offset",)}
_ALL = ("position", "center", "radius", "period", "phase", "direction", "start", "velocity", "t0", "time", "offset")
_DEFAULTS = {"phase": 0.0, "direction": 1, "t0": 0.0, "offset": [0.0, 0.0, 0.0]}
_KINDS = ("static", "circle", "linear", "reference")


class ObstacleParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """One entry of ``[[env.obstacles]]``: a point obstacle, static or moving.

    Fields used per ``kind`` (the others must be left out):
    ``static``: ``position``; ``circle``: ``center``, ``radius``, ``period`` (and optionally
    ``phase``, ``direction``); ``linear``: ``start``, ``velocity`` (and optionally ``t0``);
    ``reference``: ``time`` (and optionally ``offset``).
    """

    kind: Literal["static", "circle", "linear", "reference"] = "static"
    name: str = ""
    #: false: the entry is ignored (not published)
    enabled: bool = True
    #: static: the obstacle point (m, world ENU)
    position: Vec3 | None = None
    #: circle: centre of the horizontal circle (m, world ENU)
    center: Vec3 | None = None
    radius: Annotated[float, Meta(gt=0.0, description="circle radius, m")] | None = None
    period: Annotated[float, Meta(gt=0.0, description="time for one revolution, s")] | None = None
    phase: Annotated[float, Meta(description="circle angle at t = 0, rad (from +x)")] | None = None
    direction: Annotated[Literal[1, -1], Meta(description="+1 counter-clockwise, -1 clockwise (seen from above)")] | None = None
    #: linear: position at t = t0 (m, world ENU)
    start: Vec3 | None = None
    #: linear: constant velocity (m/s, world ENU)
    velocity: Vec3 | None = None
    t0: Annotated[float, Meta(description="linear: time at which the obstacle is at start, s")] | None = None
    #: reference: the time at which the bar's reference ξ_ℓ*(t) passes the obstacle (s)
    time: Annotated[float, Meta(ge=0.0, description="reference: time on the bar reference, s")] | None = None
    #: reference: displacement of the obstacle from ξ_ℓ*(time) (m, world ENU)
    offset: Vec3 | None = None

    def __post_init__(self):
        need = _FIELDS[self.kind]
        allowed = set(need) | set(_OPTIONAL[self.kind])
        for f in need:
            if getattr(self, f) is None:
                raise ValueError(f"obstacle of kind '{self.kind}' needs '{f}' (expected fields {list(need)})")
        for f in _ALL:
            if f not in allowed and getattr(self, f) is not None:
                raise ValueError(
                    f"field '{f}' does not apply to an obstacle of kind '{self.kind}' "
                    f"(expected {list(need) + list(_OPTIONAL[self.kind])})"
                )
        for f in ("position", "center", "start", "velocity", "radius", "period", "phase", "t0", "time", "offset"):
            v = getattr(self, f)
            if v is None:
                continue
            vals = v if isinstance(v, list) else [v]
            if not all(math.isfinite(x) for x in vals):
                raise ValueError(f"obstacle field '{f}' must be finite, got {v}")

    def get(self, field: str):
        """Value of ``field``, with the documented default for the optional ones."""
        v = getattr(self, field)
        return _DEFAULTS.get(field) if v is None else v


class Obstacles:
    """Positions and velocities of a list of point obstacles (pure, analytic in time)."""

    def __init__(self, obstacles: list[ObstacleParams], reference=None):
        """obstacles: list of :class:`ObstacleParams` (may be empty; entries with ``enabled =
        false`` are left out); reference: the bar's navigation reference, a callable t (s) ->
        ξ_ℓ*(t) (3,) m world ENU (e.g. :meth:`barlift.sims.paths.BarTrajectory.position`),
        needed by obstacles of kind ``reference`` (which are static at ξ_ℓ*(time) + offset)."""
        self.params = [o for o in obstacles if o.enabled]
        n = len(self.params)
        self._kind = np.array([_KINDS.index(o.kind) for o in self.params], dtype=int)
        self._p0 = np.zeros((n, 3))  # static position / circle centre / linear start
        self._v = np.zeros((n, 3))  # linear velocity
        self._r = np.zeros(n)
        self._w = np.zeros(n)  # signed angular rate, rad/s
        self._ph = np.zeros(n)
        self._t0 = np.zeros(n)
        for k, o in enumerate(self.params):
            if o.kind == "static":
                self._p0[k] = o.position
            elif o.kind == "reference":
                if reference is None:
                    raise ValueError(f"obstacle {o.name or k!r} of kind 'reference' needs the bar reference "
                                     "(Obstacles(..., reference=BarTrajectory(...).position))")
                self._p0[k] = np.asarray(reference(o.time), float) + np.asarray(o.get("offset"), float)
            elif o.kind == "circle":
                self._p0[k] = o.center
                self._r[k] = o.radius
                self._w[k] = o.get("direction") * 2.0 * math.pi / o.period
                self._ph[k] = o.get("phase")
            else:
                self._p0[k] = o.start
                self._v[k] = o.velocity
                self._t0[k] = o.get("t0")

        self._circ = [int(k) for k in np.nonzero(self._kind == 1)[0]]
        self._lin = [int(k) for k in np.nonzero(self._kind == 2)[0]]
        # the same numbers as Python floats, for :meth:`state_lists`
        self._p0l, self._vl = self._p0.tolist(), self._v.tolist()
        self._circl = [(k, self._ph[k].item(), self._w[k].item(), self._r[k].item()) for k in self._circ]
        self._linl = [(k, self._t0[k].item()) for k in self._lin]

    def __len__(self) -> int:
        return len(self.params)

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Obstacle points at time t.

        Input: t — sim time, s.
        Returns: (positions (N, 3) m, velocities (N, 3) m/s), world ENU; N may be 0.
        """
        pos, vel = self.state_lists(t)
        n = len(pos)
        return np.array(pos, dtype=float).reshape(n, 3), np.array(vel, dtype=float).reshape(n, 3)

    def state_lists(self, t: float) -> tuple[list[list[float]], list[list[float]]]:
        """:meth:`state` as lists ``[[x, y, z], ...]`` of floats (the ``env/obstacles`` fields)."""
        pos = [p.copy() for p in self._p0l]
        vel = [[0.0, 0.0, 0.0] for _ in pos]
        for k, ph, w, r in self._circl:  # per obstacle: N is a handful
            phi = ph + w * t
            c, s = math.cos(phi), math.sin(phi)
            p = pos[k]
            p[0] += r * c
            p[1] += r * s
            vel[k] = [-r * w * s, r * w * c, 0.0]
        for k, t0 in self._linl:
            v = self._vl[k]
            dt = t - t0
            p = pos[k]
            pos[k] = [p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt]
            vel[k] = list(v)
        return pos, vel


def paper_obstacles(T: float = 90.0) -> list[ObstacleParams]:
    """The paper's two obstacles (Section 6, NOTES §2.4): static [0, 0, 10] and the circling one."""
    return [
        ObstacleParams(kind="static", name="static", position=[0.0, 0.0, 10.0]),
        ObstacleParams(kind="circle", name="dynamic", center=[10.0, -5.0, 14.0], radius=2.0, period=T / 8.0),
    ]
