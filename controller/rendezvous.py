"""Rendezvous with the robots and the terrain floor of the references (issue 14, item 2).

Pure models (no bus, no clock): the formation controller
(:class:`barlift.controller.formation.FormationController`) drives them.

**Why.** The paper's navigation reference ξ_ℓ*(t) is a function of time only: the switch to
landing (d_r < ``landing.switch_distance``, V = 0) comes only if the robots happen to pass
under it. With a robots' path that the bar trajectory never crosses the switch never comes,
and the paper's eight, whose height 14 − 8t/90 m goes on descending, reaches the ground at
157.5 s and drags the bar along it.

**Trajectory end → rendezvous stage.** The navigation trajectory ends at
``controller.trajectory.end`` (s; unset: after one full cycle of a periodic kind — eight 2T,
circle T, lissajous T for integer frequencies — and never for ``line`` / ``expr``), at
``controller.rendezvous.mission_time`` (s, unset = none), or when a reference that moves
downward reaches the floor below (the end of a descending, non-periodic reference). From then
on the supervisor is in the ``rendezvous`` stage: the robots go on along their own path (they
are not asked to come to the formation: their path is the mission's, they carry no knowledge of
where the bar is and are the slower party), and the bar reference ξ_r flies to a point at the
safe height ``rendezvous.height`` above the platforms over the robots' midpoint ξ_m with the
robots' velocity fed forward. The navigation law (19) tracks ξ_r exactly as it tracks ξ_ℓ*: all
its tasks (avoidance, d band, weight share, bar yaw along the reference's heading) stay on. The
paper's switch condition (d_r < 10 m, V = 0) is tested in ``rendezvous`` as in ``navigation``
and starts the landing.

**The rendezvous reference** (:class:`RendezvousReference`) is a point mass with bounded
velocity and acceleration that pursues the moving goal g(t) = [ξ_m(t); h_r + H]:

    v_des,xy = ξ̇_m + sat_{v_h}(k (g_xy − ξ_r,xy)),    v_des,z = sat_{v_z}(k (g_z − ξ_r,z))
    ξ̈_r = sat_{a}((v_des − ξ̇_r)/τ),                    τ = 1/(4k)

(sat_c: the vector scaled down to norm c). Linearised about a goal moving at constant velocity,
e = g − ξ_r obeys τ ë + ė + k e = 0: critically damped for τ = 1/(4k) (double pole at −2k), so
the reference reaches the goal without overshoot and then follows the robots with zero steady
error (the robots' velocity fed forward). It starts from the navigation reference's last
position and velocity (no step in the reference, nor in the bar heading γ2* = atan2(ẏ_r, ẋ_r)
that the law derives from its velocity). Its rows [ξ_r, ξ̇_r, ξ̈_r, 0] are the D (4, 3) the
navigation law takes (the jerk is 0: the UAV yaw-rate feedforward ψ̇_i* is that of the
accelerating reference). Without robot measurements the goal is the reference itself (it
stops, at its acceleration bound).

**Floor** (:func:`floor_clip`). No navigation or rendezvous reference takes the bar centre below
``controller.floor.bar`` (default 1 m above the ground z = 0) or a UAV g.c. below
``controller.floor.uav`` (default 2 m: the rotor discs of both vehicles, 0.775 m X-Cell main
rotor, 0.5 m + 0.23 m quad arm and propeller, clear of the ground with the skids/legs and a
margin). A UAV hangs h + attachment offset above the bar (h the cables' vertical extent at the
nominal d, eqs. (4)–(5)), so the bar reference's height is clipped from below at
z_min = max(floor.bar, floor.uav − h − attach_offset) and its vertical rate, acceleration and
jerk are zeroed while clipped. The controller records the first clip as a
``reference_clipped`` event (once per run). The landing stages (funnel, touchdown) bring the
bar below ``floor.bar`` on purpose and keep their own bounds.

Switches: ``controller.rendezvous.enabled = false`` (no end, no rendezvous: the paper's
reference forever), ``controller.trajectory.end = inf`` (the trajectory never ends by time),
``controller.floor.bar = 0`` / ``floor.uav = 0`` (no clip above the ground).
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec
import numpy as np
from msgspec import Meta


class RendezvousParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``[controller.rendezvous]``: the rendezvous stage after the trajectory's end (see module)."""

    enabled: Annotated[bool, Meta(description="end the trajectory and fly to the robots (false: the paper's reference forever)")] = True
    mission_time: Annotated[float, Meta(gt=0.0, description="navigation ends at this time at the latest, s (unset: none)")] | None = None
    height: Annotated[float, Meta(gt=0.0, description="H: bar centre height above the platforms h_r during the rendezvous, m")] = 4.0
    speed: Annotated[float, Meta(gt=0.0, description="v_h: horizontal approach speed relative to the robots, m/s")] = 1.0
    climb_rate: Annotated[float, Meta(gt=0.0, description="v_z: vertical speed bound, m/s")] = 0.5
    accel: Annotated[float, Meta(gt=0.0, description="a: acceleration bound of the reference, m/s^2")] = 0.3
    gain: Annotated[float, Meta(gt=0.0, description="k: position gain of the approach, 1/s (τ = 1/(4k))")] = 0.25


class FloorParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``[controller.floor]``: terrain clearance of the navigation and rendezvous references."""

    bar: Annotated[float, Meta(ge=0.0, description="lowest bar-centre reference height above the ground (z = 0), m")] = 1.0
    uav: Annotated[float, Meta(ge=0.0, description="lowest UAV g.c. reference height above the ground, m")] = 2.0


def trajectory_end(params) -> float:
    """End time (s) of the navigation trajectory ``params`` (a
    :class:`barlift.sims.paths.BarTrajectoryParams`): ``end`` if set, else one full cycle of a
    periodic kind (eight: 2T — x has period 2T, y period T; circle: T; lissajous: T when all
    frequencies of the moving axes are integers), else inf (``line``, ``expr``)."""
    if params.end is not None:
        return float(params.end)
    T = float(params.period)
    if params.kind == "eight":
        return 2.0 * T
    if params.kind == "circle":
        return T
    if params.kind == "lissajous":
        f = [params.frequency[k] for k in range(3) if params.amplitude[k] != 0.0]
        if f and all(float(x).is_integer() for x in f):
            return T
    return math.inf


def floor_height(floor: FloorParams, hang: float) -> float:
    """z_min (m) of the bar-centre reference: max(floor.bar, floor.uav − hang), hang (m) = the
    UAV g.c.'s height above the bar centre (h + attachment offset)."""
    return max(float(floor.bar), float(floor.uav) - float(hang))


def floor_clip(D: np.ndarray, z_min: float) -> bool:
    """Clip the reference D (4, 3) [ξ, ξ̇, ξ̈, ξ⃛] in place so that ξ_z ≥ z_min (m); while
    clipped the vertical rate, acceleration and jerk are 0. Returns whether it clipped."""
    if D[0, 2] >= z_min:
        return False
    D[0, 2] = z_min
    D[1:, 2] = 0.0
    return True


def _sat(x: np.ndarray, c: float) -> np.ndarray:
    n = float(np.linalg.norm(x))
    return x if n <= c else x * (c / n)


class RendezvousReference:
    """The rendezvous reference ξ_r(t) (module docstring): ``start(D)`` with the last navigation
    reference D (4, 3), then ``update(dt, goal_xy, goal_xy_dot, h_goal)`` once per step → D (4, 3)
    at the step's time (the first call returns the start point).

    Inputs: dt (s) the step; goal_xy (2,) m and goal_xy_dot (2,) m/s the robots' midpoint and its
    velocity (None: no robots, the goal is the reference itself); h_goal (m) the goal height
    (h_r + H). Exact integration of the constant acceleration over the step."""

    def __init__(self, params: RendezvousParams | None = None):
        self.p = params or RendezvousParams()
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.acc = np.zeros(3)

    def start(self, D: np.ndarray) -> None:
        self.pos = np.array(D[0], float)
        self.vel = np.array(D[1], float)
        self.acc = np.zeros(3)

    def desired_velocity(self, goal_xy, goal_xy_dot, h_goal: float) -> np.ndarray:
        """v_des (3,) m/s: ξ̇_m + sat_{v_h}(k e_xy) horizontally, sat_{v_z}(k e_z) vertically."""
        p = self.p
        v = np.zeros(3)
        if goal_xy is not None:
            e = np.asarray(goal_xy, float) - self.pos[:2]
            v[:2] = np.asarray(goal_xy_dot, float) + _sat(p.gain * e, p.speed)
        v[2] = max(-p.climb_rate, min(p.climb_rate, p.gain * (h_goal - self.pos[2])))
        return v

    def update(self, dt: float, goal_xy, goal_xy_dot, h_goal: float) -> np.ndarray:
        """D (4, 3) = [ξ_r, ξ̇_r, ξ̈_r, 0] now (the goal measured now); then the state is
        advanced by dt for the next call (constant acceleration over the step)."""
        p = self.p
        tau = 0.25 / p.gain
        a = _sat((self.desired_velocity(goal_xy, goal_xy_dot, h_goal) - self.vel) / tau, p.accel)
        D = np.zeros((4, 3))
        D[0], D[1], D[2] = self.pos, self.vel, a
        if dt > 0.0:
            self.pos = self.pos + self.vel * dt + 0.5 * a * dt * dt
            self.vel = self.vel + a * dt
        self.acc = a
        return D


__all__ = ["RendezvousParams", "FloorParams", "RendezvousReference", "trajectory_end", "floor_height",
           "floor_clip"]
