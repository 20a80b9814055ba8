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
from barlift.sims.frames import euler_to_quat, quat_to_matrix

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
    return {"x": round(_f(v[0]), DIGITS), "y": round(_f(v[1]), DIGITS), "z": round(_f(v[2]), DIGITS)}


def _unit_q(q_wxyz: Sequence[float]) -> np.ndarray:
    """Normalised ``[w, x, y, z]`` (identity when zero or non-finite)."""
    w, x, y, z = (float(c) for c in q_wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (math.isfinite(n) and n > 1e-12):
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.array([w / n, x / n, y / n, z / n])


def _quat(q_wxyz: Sequence[float]) -> dict:
    """barlift ``[w, x, y, z]`` -> Foxglove ``{x, y, z, w}`` (normalised; identity if zero)."""
    q = _unit_q(q_wxyz)
    return {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])}


def _color(name_or_rgba: str | Sequence[float]) -> dict:
    c = COLORS.get(name_or_rgba, COLORS["uav"]) if isinstance(name_or_rgba, str) else name_or_rgba
    return {"r": _f(c[0]), "g": _f(c[1]), "b": _f(c[2]), "a": _f(c[3])}


def _pose(position: Sequence[float], q_wxyz: Sequence[float] = (1.0, 0.0, 0.0, 0.0)) -> dict:
    return {"position": _vec3(position), "orientation": _quat(q_wxyz)}


IDENTITY_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _yaw_quat(yaw: float) -> list[float]:
    return euler_to_quat(0.0, 0.0, float(yaw)).tolist()


def cube(position, size, color, q_wxyz=(1.0, 0.0, 0.0, 0.0)) -> dict:
    """``foxglove.CubePrimitive`` centred at ``position`` (m), ``size`` [x, y, z] (m)."""
    return {"pose": _pose(position, q_wxyz), "size": _vec3(size), "color": _color(color)}


def sphere(position, size, color) -> dict:
    """``foxglove.SpherePrimitive`` (``size`` = diameters along x, y, z, m)."""
    if np.isscalar(size):
        size = (size, size, size)
    return {"pose": _pose(position), "size": _vec3(size), "color": _color(color)}


def cylinder(position, size, color, q_wxyz=(1.0, 0.0, 0.0, 0.0)) -> dict:
    """``foxglove.CylinderPrimitive`` (axis = local z, ``size`` = [dx, dy, height])."""
    return {"pose": _pose(position, q_wxyz), "size": _vec3(size), "bottom_scale": 1.0, "top_scale": 1.0,
            "color": _color(color)}


def line_strip(points, color, thickness: float = 0.03) -> dict:
    """``foxglove.LinePrimitive`` of type LINE_STRIP (0) through ``points`` (world, m; a point may
    also be given as its ``foxglove.Point3`` dict, e.g. one converted once and kept)."""
    return {"type": 0, "pose": IDENTITY_POSE, "thickness": float(thickness), "scale_invariant": False,
            "points": _points(points), "color": _color(color), "colors": [], "indices": []}


def _points(points) -> list[dict]:
    """``foxglove.Point3`` dicts of points[3] (as :func:`_vec3`, rounded to :data:`DIGITS`;
    non-finite -> 0), converted in one array operation; points given as dicts are kept."""
    if any(isinstance(p, dict) for p in points):
        return [p if isinstance(p, dict) else _vec3(p) for p in points]
    a = np.asarray(points, dtype=float).reshape(-1, 3)
    a = np.round(np.where(np.isfinite(a), a, 0.0), DIGITS)
    return [{"x": x, "y": y, "z": z} for x, y, z in a.tolist()]


def text(position, label: str, color="text", font_size: float = 0.4) -> dict:
    """``foxglove.TextPrimitive`` (billboard, world-sized)."""
    return {"pose": _pose(position), "billboard": True, "font_size": float(font_size), "scale_invariant": False,
            "color": _color(color), "text": str(label)}


def entity(t: float, eid: str, *, frame_id: str = WORLD, cubes=(), spheres=(), cylinders=(), lines=(),
           texts=(), metadata: Mapping[str, Any] | None = None) -> dict:
    """``foxglove.SceneEntity`` with every field present (lifetime 0 = until replaced)."""
    return {
        "timestamp": timestamp(t),
        "frame_id": frame_id,
        "id": eid,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [{"key": str(k), "value": str(v)} for k, v in (metadata or {}).items()],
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
    d = np.asarray(p2, float) - np.asarray(p1, float)
    return euler_to_quat(0.0, math.atan2(math.hypot(d[0], d[1]), d[2]), math.atan2(d[1], d[0])).tolist()


def _bar_quat_x(p1, p2) -> list[float]:
    """Quaternion turning local x onto the direction p1 -> p2 (bar frame: x along the bar)."""
    d = np.asarray(p2, float) - np.asarray(p1, float)
    return euler_to_quat(0.0, -math.atan2(d[2], math.hypot(d[0], d[1])), math.atan2(d[1], d[0])).tolist()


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
    for i, (pos, q) in _indexed(uavs):
        key = f"uav{i}"
        col = key if key in COLORS else "uav"
        up = np.asarray(pos, float)
        qq = np.asarray(q, float)
        ents.append(entity(
            t, key,
            cubes=[cube(up, uav_size, col, qq)],
            cylinders=[cylinder(up + _rotate(qq, [0.0, 0.0, 0.5 * uav_size[2] + 0.05]),
                                (rotor_diameter, rotor_diameter, 0.02), "rotor", qq)],
            texts=[text(up + np.array([0.0, 0.0, 1.0]), key, col)],
        ))
    cab = [line_strip(c, "cable", 0.02) for c in (cables or []) if c is not None and len(c) >= 2]
    ents.append(entity(t, "cables", lines=cab))
    if bar_ends is not None:
        e1, e2 = np.asarray(bar_ends[0], float), np.asarray(bar_ends[1], float)
        length = float(np.linalg.norm(e2 - e1))
        ents.append(entity(
            t, "bar",
            cylinders=[cylinder(0.5 * (e1 + e2), (bar_diameter, bar_diameter, length), "bar", _bar_quat_z(e1, e2))],
            spheres=[sphere(e1, 2 * bar_diameter, "bar"), sphere(e2, 2 * bar_diameter, "bar")],
        ))
    for j, (pos, heading, h) in _indexed(robots):
        q = _yaw_quat(heading)
        x, y = float(pos[0]), float(pos[1])
        body_h = min(float(robot_size[2]), max(float(h) - float(platform_size[2]), 0.05))
        ents.append(entity(
            t, f"ugv{j}",
            cubes=[cube((x, y, 0.5 * body_h), (robot_size[0], robot_size[1], body_h), "robot", q),
                   cube((x, y, float(h) - 0.5 * float(platform_size[2])), platform_size, "platform", q)],
            texts=[text((x, y, float(h) + 0.6), f"ugv{j}", "robot", 0.3)],
        ))
    ents.append(entity(t, "obstacles", spheres=[sphere(p, obstacle_size, "obstacle") for p in (obstacles or [])]))
    ref = [p for p in (reference_path or []) if p is not None]
    ents.append(entity(t, "reference", lines=[line_strip(ref, "reference", 0.04)] if len(ref) >= 2 else []))
    tr = [p for p in (trail or []) if p is not None]
    if len(tr) >= 2:
        ents.append(entity(t, "trail", lines=[line_strip(tr, "trail", 0.03)]))
    if status:
        anchor = (0.5 * (np.asarray(bar_ends[0], float) + np.asarray(bar_ends[1], float)) + [0.0, 0.0, 1.5]
                  if bar_ends is not None else (0.0, 0.0, 2.0))
        ents.append(entity(t, "status", texts=[text(anchor, status, "text", 0.35)], metadata={"status": status}))
    return {"deletions": [], "entities": ents}


def _rotate(q_wxyz, v) -> np.ndarray:
    """Body vector ``v`` turned to world by ``q_wxyz`` (normalised)."""
    return quat_to_matrix(_unit_q(q_wxyz)) @ np.asarray(v, float)


def frame_transform(t: float, parent: str, child: str, translation, q_wxyz) -> dict:
    """One ``foxglove.FrameTransform`` (every field present)."""
    return {"timestamp": timestamp(t), "parent_frame_id": parent, "child_frame_id": child,
            "translation": _vec3(translation), "rotation": _quat(q_wxyz)}


def frame_transforms(t: float, uavs=(), bar_ends=None, robots=()) -> list[dict]:
    """``foxglove.FrameTransform`` messages ``world`` → ``uav<i>``, ``bar``, ``ugv<j>``.

    Inputs: as :func:`scene_update` — ``uavs`` ``{i: (position[3], quaternion[4] wxyz)}`` (or a
    sequence), ``bar_ends`` ``(end1[3], end2[3])`` (frame ``bar``: origin at the centre, x along
    end1 → end2), ``robots`` ``{j: (position[2|3], heading, platform_height)}`` (frame ``ugv<j>``:
    origin on the platform top above the control point, x along the heading).
    Returns: a list of FrameTransform dicts, UAVs first.
    """
    out = [frame_transform(t, WORLD, f"uav{i}", pos, q) for i, (pos, q) in _indexed(uavs)]
    if bar_ends is not None:
        e1, e2 = np.asarray(bar_ends[0], float), np.asarray(bar_ends[1], float)
        out.append(frame_transform(t, WORLD, "bar", 0.5 * (e1 + e2), _bar_quat_x(e1, e2)))
    for j, (pos, heading, h) in _indexed(robots):
        out.append(frame_transform(t, WORLD, f"ugv{j}", (pos[0], pos[1], h), _yaw_quat(heading)))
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
        self._ref: list[dict] = []  # reference / bar-centre history, as Point3 dicts
        self._trail: list[dict] = []
        self._next_trail = 0.0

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
        ref = list(self._ref)
        if st is not None:
            ref.append(list(st.reference))
        scene = scene_update(to, uavs, cables, bar_ends, robots, obstacles, ref, status=status, trail=self._trail,
                             obstacle_size=self.obstacle_size)
        return {"viz/scene": scene, "viz/tf": frame_transforms(to, uavs, bar_ends, robots)}
