"""Foxglove 3D scene of a run: ``viz/scene`` (``foxglove.SceneUpdate``) and ``viz/tf``
(``foxglove.FrameTransform``), as JSON dicts that validate against the official JSON Schemas
vendored in ``barlift/bridges/schemas`` (npm ``@foxglove/schemas`` 2.1.0; see
``barlift.bus.messages.foxglove_schema``). Middleware notes §2: the schemas mark every field
required, so every field is emitted (empty lists where unused); enums are integers; colours are
0–1; Foxglove quaternions are ``{x, y, z, w}`` while barlift's are ``[w, x, y, z]``.

Builders (pure functions of plain data, world frame ENU, SI units):

- :func:`scene_update` — UAVs (body cube + rotor disc + label), cables (line strips), bar
  (cylinder between the bar ends), robots (body cube + landing platform), obstacles (spheres),
  reference path (line strip), optional status text.
- :func:`frame_transforms` — ``world`` → ``uav<i>``, ``bar``, ``ugv<j>``.

:class:`VizNode` (kind ``viz``, period 0.1 s) turns the bus state into both, every step.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from functools import lru_cache
from itertools import chain, repeat
from math import isfinite
from operator import is_
from typing import Any

import numpy as np

from barlift.bus.messages import (
    ControllerStatus,
    EnvObstacles,
    PayloadCables,
    PayloadState,
    UavState,
    UgvState,
)
from barlift.bus.node import Node
from barlift.sims.frames import nb_euler_to_quat, nb_matvec3, nb_quat_to_matrix

WORLD = "world"

#: RGBA colours (0–1)
COLORS: dict[str, tuple[float, float, float, float]] = {
    "uav1": (0.12, 0.47, 0.71, 1.0),
    "uav2": (1.0, 0.50, 0.05, 1.0),
    "uav": (0.5, 0.5, 0.5, 1.0),
    "rotor": (0.2, 0.2, 0.2, 0.35),
    "cable": (0.1, 0.1, 0.1, 1.0),
    "bar": (0.35, 0.25, 0.15, 1.0),
    "robot": (0.17, 0.63, 0.17, 1.0),
    "platform": (0.75, 0.75, 0.75, 1.0),
    "obstacle": (0.84, 0.15, 0.16, 0.6),
    "reference": (0.8, 0.0, 0.8, 0.8),
    "trail": (0.35, 0.25, 0.15, 0.6),
    "text": (1.0, 1.0, 1.0, 1.0),
}


# ---------------------------------------------------------------------------------------------
# small JSON pieces
def _f(x: Any) -> float:
    """A finite float (non-finite values, which JSON cannot carry, become 0)."""
    x = float(x)
    return x if math.isfinite(x) else 0.0


def timestamp(t: float) -> dict:
    """Foxglove ``time`` of sim time ``t`` (s): the same nanosecond stamp the recorder uses
    (``round(t·1e9)``)."""
    ns = max(0, int(round(float(t) * 1e9)))
    sec, nsec = divmod(ns, 1_000_000_000)
    return {"sec": int(sec), "nsec": int(nsec)}


#: positions and sizes are rounded to 0.1 mm: smaller JSON, better zstd ratio in recordings
DIGITS = 4


def _vec3(v: Sequence[float]) -> dict:
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    if not (isfinite(x) and isfinite(y) and isfinite(z)):
        x, y, z = _f(x), _f(y), _f(z)
    return {"x": round(x, DIGITS), "y": round(y, DIGITS), "z": round(z, DIGITS)}


def _size3(v: Sequence[float]) -> dict:
    """:func:`_vec3` of a size: the first sizes seen as tuples (the constant ones) are converted
    once and kept (a copy is handed out)."""
    if type(v) is tuple:
        try:
            d = _SIZES.get(v)
        except TypeError:  # unhashable entries
            return _vec3(v)
        if d is None:
            d = _vec3(v)
            if len(_SIZES) < 64:
                _SIZES[v] = d
        return dict(d)
    return _vec3(v)


_SIZES: dict[tuple, dict] = {}


def _unit_wxyz(q_wxyz: Sequence[float]) -> tuple[float, float, float, float]:
    """Normalised ``[w, x, y, z]`` as a tuple of floats (identity when zero or non-finite)."""
    w, x, y, z = q_wxyz
    w, x, y, z = float(w), float(x), float(y), float(z)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (isfinite(n) and n > 1e-12):
        return (1.0, 0.0, 0.0, 0.0)
    return (w / n, x / n, y / n, z / n)


def _unit_q(q_wxyz: Sequence[float]) -> np.ndarray:
    """Normalised ``[w, x, y, z]`` (identity when zero or non-finite)."""
    return np.array(_unit_wxyz(q_wxyz))


_IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)


def _quat(q_wxyz: Sequence[float]) -> dict:
    """barlift ``[w, x, y, z]`` -> Foxglove ``{x, y, z, w}`` (normalised; identity if zero)."""
    if q_wxyz is _IDENTITY_Q:  # the default orientation: already a unit quaternion
        return {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    w, x, y, z = _unit_wxyz(q_wxyz)
    return {"x": x, "y": y, "z": z, "w": w}


def _color(name_or_rgba: str | Sequence[float]) -> dict:
    if isinstance(name_or_rgba, str):
        c = COLORS.get(name_or_rgba, COLORS["uav"])
        hit = _NAMED.get(name_or_rgba)
        if hit is not None and hit[0] == c:  # converted before (and COLORS still holds that colour)
            return dict(hit[1])
        key = tuple(c)
        d = _color_of(key)
        _NAMED[name_or_rgba] = (key, d)
        return dict(d)
    return dict(_color_of(tuple(name_or_rgba)))


#: colour name -> (the COLORS entry it was converted from, as a tuple; its ``foxglove.Color``)
_NAMED: dict[str, tuple[Any, dict]] = {}


@lru_cache(maxsize=64)
def _color_of(c: tuple) -> dict:
    """``foxglove.Color`` of an RGBA tuple (cached: copy before handing it out)."""
    return {"r": _f(c[0]), "g": _f(c[1]), "b": _f(c[2]), "a": _f(c[3])}


def _pose(position: Sequence[float], q_wxyz: Sequence[float] = _IDENTITY_Q) -> dict:
    return {"position": _vec3(position), "orientation": _quat(q_wxyz)}


IDENTITY_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _yaw_quat(yaw: float) -> list[float]:
    return _euler_quat(0.0, 0.0, float(yaw))


def _euler_quat(roll: float, pitch: float, yaw: float) -> list[float]:
    """:func:`barlift.sims.frames.euler_to_quat` as a list (its scalar version ``nb_euler_to_quat``,
    the same numbers: tests/test_perf_paths.py)."""
    return list(nb_euler_to_quat(roll, pitch, yaw))


def cube(position, size, color, q_wxyz=_IDENTITY_Q) -> dict:
    """``foxglove.CubePrimitive`` centred at ``position`` (m), ``size`` [x, y, z] (m)."""
    return {"pose": _pose(position, q_wxyz), "size": _size3(size), "color": _color(color)}


def sphere(position, size, color) -> dict:
    """``foxglove.SpherePrimitive`` (``size`` = diameters along x, y, z, m)."""
    if isinstance(size, float) or np.isscalar(size):
        size = (size, size, size)
    return {"pose": _pose(position), "size": _size3(size), "color": _color(color)}


def cylinder(position, size, color, q_wxyz=_IDENTITY_Q) -> dict:
    """``foxglove.CylinderPrimitive`` (axis = local z, ``size`` = [dx, dy, height])."""
    return {"pose": _pose(position, q_wxyz), "size": _size3(size), "bottom_scale": 1.0, "top_scale": 1.0,
            "color": _color(color)}


def line_strip(points, color, thickness: float = 0.03) -> dict:
    """``foxglove.LinePrimitive`` of type LINE_STRIP (0) through ``points`` (world, m; a point may
    also be given as its ``foxglove.Point3`` dict, e.g. one converted once and kept)."""
    return {"type": 0, "pose": IDENTITY_POSE, "thickness": float(thickness), "scale_invariant": False,
            "points": _points(points), "color": _color(color), "colors": [], "indices": []}


_DICT_ONLY = {dict}
_LEN3 = {3}


class _Point3List(list):
    """A list of ``foxglove.Point3`` dicts (no None): taken as it is by the builders (a kept
    history, converted point by point when it was appended)."""


def _points(points) -> list[dict]:
    """``foxglove.Point3`` dicts of points[3] (as :func:`_vec3`, rounded to :data:`DIGITS`;
    non-finite -> 0), converted in one array operation; points given as dicts are kept."""
    if type(points) is _Point3List:
        return list(points)
    if len(points) and (isinstance(points[0], dict) or isinstance(points[-1], dict)):
        if set(map(type, points)) == _DICT_ONLY:  # all converted already (a kept history)
            return list(points)
        return [p if isinstance(p, dict) else _vec3(p) for p in points]
    a = None
    if type(points) is list and points and set(map(len, points)) == _LEN3:
        try:  # a list of 3-vectors: flattened in one pass (the same floats as np.asarray)
            a = np.fromiter(chain.from_iterable(points), float, 3 * len(points))
        except (TypeError, ValueError):
            a = None
    if a is None:
        try:
            a = np.asarray(points, dtype=float)
        except (TypeError, ValueError):
            if any(isinstance(p, dict) for p in points):
                return [p if isinstance(p, dict) else _vec3(p) for p in points]
            raise
    a = a.reshape(-1, 3)
    a = np.round(a if np.isfinite(a).all() else np.where(np.isfinite(a), a, 0.0), DIGITS)
    return [{"x": x, "y": y, "z": z} for x, y, z in a.tolist()]


def text(position, label: str, color="text", font_size: float = 0.4) -> dict:
    """``foxglove.TextPrimitive`` (billboard, world-sized)."""
    return {"pose": _pose(position), "billboard": True, "font_size": float(font_size), "scale_invariant": False,
            "color": _color(color), "text": str(label)}


def entity(t: float, eid: str, *, frame_id: str = WORLD, cubes=(), spheres=(), cylinders=(), lines=(),
           texts=(), metadata: Mapping[str, Any] | None = None) -> dict:
    """``foxglove.SceneEntity`` with every field present (lifetime 0 = until replaced)."""
    return _entity(timestamp(t), eid, frame_id=frame_id, cubes=cubes, spheres=spheres, cylinders=cylinders,
                   lines=lines, texts=texts, metadata=metadata)


def _entity(stamp: dict, eid: str, *, frame_id: str = WORLD, cubes=(), spheres=(), cylinders=(), lines=(),
            texts=(), metadata: Mapping[str, Any] | None = None) -> dict:
    """:func:`entity` with its ``timestamp`` given (a :func:`timestamp` dict, copied)."""
    return {
        "timestamp": dict(stamp),
        "frame_id": frame_id,
        "id": eid,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [{"key": str(k), "value": str(v)} for k, v in metadata.items()] if metadata else [],
        "arrows": [],
        "cubes": list(cubes),
        "spheres": list(spheres),
        "cylinders": list(cylinders),
        "lines": list(lines),
        "triangles": [],
        "texts": list(texts),
        "models": [],
    }


def _indexed(items) -> list[tuple[int, Any]]:
    """(index, item) pairs from a mapping {index: item} or a sequence (indices from 1); None
    items are skipped."""
    if items is None:
        return []
    pairs = sorted(items.items()) if isinstance(items, Mapping) else list(enumerate(items, start=1))
    return [(int(i), x) for i, x in pairs if x is not None]


def _bar_quat_z(p1, p2) -> list[float]:
    """Quaternion turning local z onto the direction p1 -> p2 (z-y-x Euler: yaw, then pitch)."""
    d0, d1, d2 = _diff3(p2, p1)
    return _euler_quat(0.0, math.atan2(math.hypot(d0, d1), d2), math.atan2(d1, d0))


def _bar_quat_x(p1, p2) -> list[float]:
    """Quaternion turning local x onto the direction p1 -> p2 (bar frame: x along the bar)."""
    d0, d1, d2 = _diff3(p2, p1)
    return _euler_quat(0.0, -math.atan2(d2, math.hypot(d0, d1)), math.atan2(d1, d0))


def _floats3(v) -> tuple[float, float, float]:
    a, b, c = v
    return float(a), float(b), float(c)


def _mid3(a, b) -> tuple[float, float, float]:
    """0.5·(a + b) of two 3-vectors of floats."""
    return 0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), 0.5 * (a[2] + b[2])


def _diff3(a, b) -> tuple[float, float, float]:
    """a − b of two 3-vectors, as floats."""
    a0, a1, a2 = _floats3(a)
    b0, b1, b2 = _floats3(b)
    return a0 - b0, a1 - b1, a2 - b2


# ---------------------------------------------------------------------------------------------
# builders
def scene_update(
    t: float,
    uavs=(),
    cables=(),
    bar_ends=None,
    robots=(),
    obstacles=(),
    reference_path=(),
    *,
    status: str = "",
    trail=(),
    uav_size: Sequence[float] = (1.2, 0.3, 0.4),
    rotor_diameter: float = 1.8,
    bar_diameter: float = 0.05,
    robot_size: Sequence[float] = (0.51, 0.40, 0.25),
    platform_size: Sequence[float] = (0.5, 0.4, 0.02),
    obstacle_size: float = 0.6,
) -> dict:
    """One ``foxglove.SceneUpdate`` (every field present, frame ``world``).

    Inputs (world ENU, m; quaternions ``[w, x, y, z]`` body→world; angles rad):
      t: sim time of the scene, s.
      uavs: ``{i: (position[3], quaternion[4])}`` or a sequence of such pairs (i from 1) — entity
        ``uav<i>``: body cube ``uav_size`` + rotor disc (flat cylinder, ``rotor_diameter``) + label.
      cables: sequence of polylines ``[[x, y, z], ...]`` — entity ``cables``, one line strip each.
      bar_ends: ``(end1[3], end2[3])`` or None — entity ``bar``: a cylinder of ``bar_diameter``.
      robots: ``{j: (position[2 or 3], heading, platform_height)}`` or a sequence — entity
        ``ugv<j>``: a body cube ``robot_size`` on the ground and the platform ``platform_size``
        whose top is at ``platform_height``, both centred on the control point and turned by
        ``heading``.
      obstacles: sequence of positions[3] — entity ``obstacles``: spheres of ``obstacle_size`` (m).
      reference_path: sequence of points[3] — entity ``reference``: a line strip (omitted if < 2).
      status: optional text shown above the bar (entity ``status``).
      trail: optional sequence of points[3] (e.g. the bar-centre history) — entity ``trail``.
    Returns: the SceneUpdate dict (``deletions`` empty, ``entities`` as listed).
    """
    ents: list[dict] = []
    ts = timestamp(t)
    for i, (pos, q) in _indexed(uavs):
        key = f"uav{i}"
        col = key if key in COLORS else "uav"
        up = x, y, z = _floats3(pos)
        r0, r1, r2 = _rotate3(q, (0.0, 0.0, 0.5 * uav_size[2] + 0.05))
        ents.append(_entity(
            ts, key,
            cubes=[cube(up, uav_size, col, q)],
            cylinders=[cylinder((x + r0, y + r1, z + r2), (rotor_diameter, rotor_diameter, 0.02), "rotor", q)],
            texts=[text((x + 0.0, y + 0.0, z + 1.0), key, col)],
        ))
    cab = [line_strip(c, "cable", 0.02) for c in (cables or []) if c is not None and len(c) >= 2]
    ents.append(_entity(ts, "cables", lines=cab))
    if bar_ends is not None:
        e1, e2 = _floats3(bar_ends[0]), _floats3(bar_ends[1])
        length = float(np.linalg.norm(np.array(_diff3(e2, e1))))
        ents.append(_entity(
            ts, "bar",
            cylinders=[cylinder(_mid3(e1, e2), (bar_diameter, bar_diameter, length), "bar", _bar_quat_z(e1, e2))],
            spheres=[sphere(e1, 2 * bar_diameter, "bar"), sphere(e2, 2 * bar_diameter, "bar")],
        ))
    for j, (pos, heading, h) in _indexed(robots):
        q = _yaw_quat(heading)
        x, y = float(pos[0]), float(pos[1])
        body_h = min(float(robot_size[2]), max(float(h) - float(platform_size[2]), 0.05))
        ents.append(_entity(
            ts, f"ugv{j}",
            cubes=[cube((x, y, 0.5 * body_h), (robot_size[0], robot_size[1], body_h), "robot", q),
                   cube((x, y, float(h) - 0.5 * float(platform_size[2])), platform_size, "platform", q)],
            texts=[text((x, y, float(h) + 0.6), f"ugv{j}", "robot", 0.3)],
        ))
    ents.append(_entity(ts, "obstacles", spheres=[sphere(p, obstacle_size, "obstacle") for p in (obstacles or [])]))
    ref = _present(reference_path)
    ents.append(_entity(ts, "reference", lines=[line_strip(ref, "reference", 0.04)] if len(ref) >= 2 else []))
    tr = _present(trail)
    if len(tr) >= 2:
        ents.append(_entity(ts, "trail", lines=[line_strip(tr, "trail", 0.03)]))
    if status:
        if bar_ends is not None:
            c0, c1, c2 = _mid3(_floats3(bar_ends[0]), _floats3(bar_ends[1]))
            anchor = (c0 + 0.0, c1 + 0.0, c2 + 1.5)
        else:
            anchor = (0.0, 0.0, 2.0)
        ents.append(_entity(ts, "status", texts=[text(anchor, status, "text", 0.35)], metadata={"status": status}))
    return {"deletions": [], "entities": ents}


def _present(points) -> list:
    """The points that are not None, as a new list."""
    if points is None or len(points) == 0:
        return []
    if type(points) is _Point3List:
        return _Point3List(points)
    if isinstance(points, list) and not any(map(is_, points, repeat(None))):  # no ==: points may be arrays
        return list(points)
    return [p for p in points if p is not None]


def _rotate(q_wxyz, v) -> np.ndarray:
    """Body vector ``v`` turned to world by ``q_wxyz`` (normalised)."""
    return np.array(_rotate3(q_wxyz, v))


def _rotate3(q_wxyz, v) -> tuple[float, float, float]:
    """:func:`_rotate` as a tuple: ``quat_to_matrix(q) @ v`` through the scalar versions of
    :mod:`barlift.sims.frames` (``nb_quat_to_matrix``, ``nb_matvec3``: the same numbers)."""
    a, b, c = _floats3(v)
    return nb_matvec3(nb_quat_to_matrix(*_unit_wxyz(q_wxyz)), a, b, c)


def frame_transform(t: float, parent: str, child: str, translation, q_wxyz) -> dict:
    """One ``foxglove.FrameTransform`` (every field present)."""
    return _frame_transform(timestamp(t), parent, child, translation, q_wxyz)


def _frame_transform(stamp: dict, parent: str, child: str, translation, q_wxyz) -> dict:
    """:func:`frame_transform` with its ``timestamp`` given (a :func:`timestamp` dict, copied)."""
    return {"timestamp": dict(stamp), "parent_frame_id": parent, "child_frame_id": child,
            "translation": _vec3(translation), "rotation": _quat(q_wxyz)}


def frame_transforms(t: float, uavs=(), bar_ends=None, robots=()) -> list[dict]:
    """``foxglove.FrameTransform`` messages ``world`` → ``uav<i>``, ``bar``, ``ugv<j>``.

    Inputs: as :func:`scene_update` — ``uavs`` ``{i: (position[3], quaternion[4] wxyz)}`` (or a
    sequence), ``bar_ends`` ``(end1[3], end2[3])`` (frame ``bar``: origin at the centre, x along
    end1 → end2), ``robots`` ``{j: (position[2|3], heading, platform_height)}`` (frame ``ugv<j>``:
    origin on the platform top above the control point, x along the heading).
    Returns: a list of FrameTransform dicts, UAVs first.
    """
    ts = timestamp(t)
    out = [_frame_transform(ts, WORLD, f"uav{i}", pos, q) for i, (pos, q) in _indexed(uavs)]
    if bar_ends is not None:
        e1, e2 = _floats3(bar_ends[0]), _floats3(bar_ends[1])
        out.append(_frame_transform(ts, WORLD, "bar", _mid3(e1, e2), _bar_quat_x(e1, e2)))
    for j, (pos, heading, h) in _indexed(robots):
        out.append(_frame_transform(ts, WORLD, f"ugv{j}", (pos[0], pos[1], h), _yaw_quat(heading)))
    return out


# ---------------------------------------------------------------------------------------------
class VizNode(Node):
    """Foxglove scene of the bus state (kind ``viz``, default period 0.1 s).

    Inputs (any may be None): ``uav/<i>/state`` (UavState), ``payload/state`` (PayloadState),
    ``payload/cables`` (PayloadCables, decimated to 0.1 s), ``ugv/<j>/state`` (UgvState),
    ``env/obstacles`` (EnvObstacles), ``controller/status`` (ControllerStatus).
    Outputs: ``viz/scene`` (one ``foxglove.SceneUpdate`` dict) and ``viz/tf`` (a list of
    ``foxglove.FrameTransform`` dicts), both stamped with the step's output time.

    Params (``[nodes.viz] params``): ``uavs`` (indices, default [1, 2]), ``ugvs`` (default
    [1, 2]), ``trail_period`` (s between stored reference / bar-centre points, default 1.0),
    ``trail_max`` (points kept, default 300), ``obstacle_size`` (sphere diameter, m, default 0.6).
    """

    kind = "viz"
    default_period = 0.1

    def __init__(self, name, scenario, params=None):
        super().__init__(name, scenario, params)
        p = self.params
        self.uav_ids = [int(i) for i in p.get("uavs", [1, 2])]
        self.ugv_ids = [int(j) for j in p.get("ugvs", [1, 2])]
        self.trail_period = float(p.get("trail_period", 1.0))
        self.trail_max = int(p.get("trail_max", 300))
        self.obstacle_size = float(p.get("obstacle_size", 0.6))
        if self.trail_period <= 0 or self.trail_max < 2 or self.obstacle_size <= 0:
            raise ValueError("viz params: expected trail_period > 0 s, trail_max >= 2, obstacle_size > 0 m, "
                             f"got {self.trail_period}, {self.trail_max}, {self.obstacle_size}")
        self.inputs = {f"uav/{i}/state": UavState for i in self.uav_ids}
        self.inputs.update({"payload/state": PayloadState, "payload/cables": PayloadCables})
        self.inputs.update({f"ugv/{j}/state": UgvState for j in self.ugv_ids})
        self.inputs.update({"env/obstacles": EnvObstacles, "controller/status": ControllerStatus})
        self.outputs = {"viz/scene": dict, "viz/tf": dict}
        self._ref = _Point3List()  # reference / bar-centre history, as Point3 dicts
        self._trail = _Point3List()
        self._next_trail = 0.0

    def warmup(self) -> None:
        """Load the compiled frame helpers (numba cache) before t = 0."""
        _rotate3((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
        _yaw_quat(0.0)

    def _initial_uavs(self) -> dict:
        out = {}
        for i in self.uav_ids:
            try:
                cfg = self.scenario.uav_cfg(i)
                out[i] = (list(cfg.position), _yaw_quat(cfg.yaw))
            except Exception:  # no scenario, or no [uav.i] section: nothing to show yet
                continue
        return out

    def initial(self):
        t = self.t_out
        uavs = self._initial_uavs()
        return {"viz/scene": scene_update(t, uavs), "viz/tf": frame_transforms(t, uavs)}

    def step(self, t, dt, inputs):
        to = self.t_out
        uavs = {}
        for i in self.uav_ids:
            s = inputs.get(f"uav/{i}/state")
            if s is not None:
                uavs[i] = (s.position, s.quaternion)
        robots = {}
        for j in self.ugv_ids:
            g = inputs.get(f"ugv/{j}/state")
            if g is not None:
                robots[j] = (g.position, g.heading, g.platform_height)
        ps = inputs.get("payload/state")
        bar_ends = ps.bar_ends if ps is not None else None
        cab = inputs.get("payload/cables")
        cables = cab.points if cab is not None else []
        obs = inputs.get("env/obstacles")
        obstacles = obs.positions if obs is not None else []
        st = inputs.get("controller/status")
        status = ""
        if st is not None:
            status = f"t={st.t:.1f} s  {st.stage}  V={st.V:.3f}  d={st.d:.2f} m  rho={st.rho:.2f}"
        if to + 1e-9 >= self._next_trail:
            self._next_trail = to + self.trail_period
            # kept as their Point3 dicts: converted once, not at every step
            if st is not None:
                self._ref.append(_vec3(st.reference))
            if ps is not None:
                self._trail.append(_vec3(ps.bar_center))
            del self._ref[: max(0, len(self._ref) - self.trail_max)]
            del self._trail[: max(0, len(self._trail) - self.trail_max)]
        ref = _Point3List(self._ref)
        if st is not None:
            ref.append(_vec3(st.reference))  # what the line strip makes of it
        scene = scene_update(to, uavs, cables, bar_ends, robots, obstacles, ref, status=status, trail=self._trail,
                             obstacle_size=self.obstacle_size)
        return {"viz/scene": scene, "viz/tf": frame_transforms(to, uavs, bar_ends, robots)}
