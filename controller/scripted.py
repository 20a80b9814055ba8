"""Scripted velocity-command source: fly the vehicles without the formation controller
(issue 4 item 6). ``[controller] kind = "scripted"`` runs :class:`ScriptedNode` as the
``controller`` node; its schedules live in ``[controller.scripted]``::

    [[controller.scripted.uav]]
    index = 1
    segments = [
      { kind = "step", t = 5.0, velocity = [0.0, 2.0, 0.0] },
      { kind = "ramp", t = 12.0, duration = 3.0, velocity = [0.0, 0.0, 0.0], yaw_rate = 0.2 },
    ]

Each UAV's command [vx, vy, vz (world ENU, m/s), ψ̇ (rad/s)] starts at zero (hold). A segment
changes it from its value at the segment start to the segment's ``velocity`` / ``yaw_rate``:
``step`` at once at ``t``, ``ramp`` linearly over ``[t, t + duration]``. Segments are in time
order and do not overlap. A UAV of ``[uav]`` without a schedule gets zero commands.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from barlift.bus.messages import UavCmdVel
from barlift.bus.node import Node

Vec3 = Annotated[list[float], Meta(min_length=3, max_length=3)]


class ScriptSegment(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """One change of the command: ``step`` (at ``t``) or ``ramp`` (over ``duration`` from ``t``)."""

    kind: Annotated[Literal["step", "ramp"], Meta(description="step | ramp")] = "step"
    t: Annotated[float, Meta(ge=0.0, description="start time, s")]
    duration: Annotated[float, Meta(ge=0.0, description="ramp duration, s (0 for steps)")] = 0.0
    velocity: Annotated[Vec3, Meta(description="velocity command reached (world ENU), m/s")] = msgspec.field(
        default_factory=lambda: [0.0, 0.0, 0.0]
    )
    yaw_rate: Annotated[float, Meta(description="yaw-rate command reached, rad/s")] = 0.0

    def __post_init__(self):
        if self.kind == "ramp" and self.duration <= 0.0:
            raise ValueError(f"a ramp needs duration > 0 s, got {self.duration}")
        if self.kind == "step" and self.duration != 0.0:
            raise ValueError(f"duration is for ramps only; a step at t = {self.t} has duration = {self.duration}")


class UavScript(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``[[controller.scripted.uav]]``: the schedule of UAV ``index``."""

    index: Annotated[int, Meta(ge=1, description="UAV index (1-based)")]
    segments: list[ScriptSegment] = []

    def __post_init__(self):
        end = 0.0
        for n, s in enumerate(self.segments):
            if s.t < end - 1e-12:
                raise ValueError(
                    f"segments[{n}] starts at t = {s.t} s, before the previous segment ends ({end} s): "
                    "expected segments in time order, not overlapping"
                )
            end = s.t + s.duration


class ScriptedParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``[controller.scripted]``: per-UAV velocity-command schedules."""

    uav: list[UavScript] = []

    def __post_init__(self):
        seen = [u.index for u in self.uav]
        dup = sorted({i for i in seen if seen.count(i) > 1})
        if dup:
            raise ValueError(f"uav: index {dup} scheduled twice; expected one entry per UAV")

    def schedule(self, index: int) -> list[ScriptSegment]:
        for u in self.uav:
            if u.index == index:
                return u.segments
        return []


def command_at(segments: list[ScriptSegment], t: float) -> tuple[list[float], float]:
    """Command ([vx, vy, vz] m/s world ENU, ψ̇ rad/s) of a schedule at time ``t`` (s)."""
    v = [0.0, 0.0, 0.0]
    r = 0.0
    for s in segments:
        if t < s.t:
            break
        if s.kind == "step" or t >= s.t + s.duration:
            v, r = list(s.velocity), s.yaw_rate
        else:
            f = (t - s.t) / s.duration
            v = [a + f * (b - a) for a, b in zip(v, s.velocity)]
            r = r + f * (s.yaw_rate - r)
            break
    return [float(x) for x in v], float(r)


class ScriptedNode(Node):
    """Publishes ``uav/{i}/cmd_vel`` for every UAV of ``scenario.uav`` from
    ``scenario.controller.scripted`` (:class:`ScriptedParams`).

    Params: ``topic`` (template, default ``uav/{i}/cmd_vel``). No inputs.
    """

    kind = "scripted"
    default_period = 0.02
    #: stamps within this of a segment start count as at/after it (float stamps k·P)
    EPS = 1e-9

    def __init__(self, name, scenario, params=None):
        super().__init__(name, scenario, params)
        unknown = set(self.params) - {"topic"}
        if unknown:
            raise ValueError(f"nodes.{name}.params: unknown key(s) {sorted(unknown)}; expected ['topic']")
        template = str(self.params.get("topic", "uav/{i}/cmd_vel"))
        if "{i}" not in template:
            raise ValueError(f"nodes.{name}.params.topic: expected a template with '{{i}}', got {template!r}")
        sp = getattr(scenario.controller, "scripted", None)
        if sp is None:
            sp = ScriptedParams()
        elif isinstance(sp, dict):
            sp = msgspec.convert(sp, ScriptedParams)
        indices = sorted(int(k) for k in scenario.uav)
        for u in sp.uav:
            if u.index not in indices:
                raise ValueError(f"controller.scripted.uav: index {u.index} has no [uav.{u.index}] section (have {indices})")
        self.schedules = {i: sp.schedule(i) for i in indices}
        self.topics = {i: template.replace("{i}", str(i)) for i in indices}
        self.outputs = {tp: UavCmdVel for tp in self.topics.values()}

    def _out(self, t: float) -> dict:
        out = {}
        for i, segs in self.schedules.items():
            v, r = command_at(segs, t + self.EPS)
            out[self.topics[i]] = self.msg(UavCmdVel, velocity=v, yaw_rate=r, source="scripted")
        return out

    def initial(self):
        return self._out(0.0)

    def step(self, t, dt, inputs):
        return self._out(t + dt)
