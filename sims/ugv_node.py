"""``ugvs`` node: the ground robots of ``[ugv]`` (DESIGN §2; models/ground_robot.md).

Inputs ``ugv/{j}/cmd_vel`` (world control-point velocity; None = stop), outputs
``ugv/{j}/state`` for j = 1..len(ugv.initial_poses). Each step the commanded control-point
velocity is turned into (u_ref, ω_ref) with the robot's current heading and offset ``a``
(:func:`~barlift.sims.ground.point_velocity_to_unicycle`) and the selected model advances.
Robot–robot body overlap is flagged in the state and raises a ``ugv_overlap`` event once per
onset (per pair).
"""

from __future__ import annotations

import math

from barlift.bus.messages import UgvCmdVel, UgvState
from barlift.bus.node import Node
from barlift.sims.ground import GroundRobot, make_robot, point_velocity_to_unicycle, robots_overlap


class UgvsNode(Node):
    kind = "ugvs"
    default_period = 0.01

    def __init__(self, name, scenario, params=None):
        super().__init__(name, scenario, params)
        self.cfg = scenario.ugv
        self.n = len(self.cfg.initial_poses)
        self.inputs = {f"ugv/{j}/cmd_vel": UgvCmdVel for j in range(1, self.n + 1)}
        self.outputs = {f"ugv/{j}/state": UgvState for j in range(1, self.n + 1)}
        self._cmd_topics = list(self.inputs)
        self._state_topics = list(self.outputs)
        self.robots: list[GroundRobot] = []
        self._pairs_over: dict[tuple[int, int], bool] = {}
        self._bad_cmd: set[int] = set()

    def _build(self) -> None:
        if not self.robots:
            self.robots = [make_robot(self.cfg, p) for p in self.cfg.initial_poses]

    def _overlaps(self) -> tuple[list[bool], list[tuple[int, int]]]:
        flags = [False] * self.n
        onsets = []
        for a in range(self.n):
            for b in range(a + 1, self.n):
                over = robots_overlap(self.robots[a], self.robots[b])
                if over:
                    flags[a] = flags[b] = True
                    if not self._pairs_over.get((a, b), False):
                        onsets.append((a, b))
                self._pairs_over[(a, b)] = over
        return flags, onsets

    def _states(self, flags: list[bool]) -> dict:
        out = {}
        t, k = self.t_out, self.k_out
        h = float(self.cfg.platform_height)
        for topic, r, over in zip(self._state_topics, self.robots, flags):
            u, w = r.velocities()
            out[topic] = UgvState(
                t=t,
                k=k,
                position=[float(r.x), float(r.y)],
                heading=float(r.psi),
                speed=float(u),
                yaw_rate=float(w),
                platform_height=h,
                velocity=r.point_velocity_list(),
                overlap=over,
            )
        return out

    def initial(self):
        self._build()
        self._pairs_over = {}
        flags, _ = self._overlaps()
        self._pairs_over = {}  # an overlap present at t = 0 is reported at the first step
        return self._states(flags)

    def step(self, t, dt, inputs):
        self._build()
        for j, (topic, r) in enumerate(zip(self._cmd_topics, self.robots), start=1):
            cmd = inputs.get(topic)
            if cmd is None:
                u_ref = w_ref = 0.0
            else:
                v = cmd.velocity
                if not all(map(math.isfinite, v)):
                    if j not in self._bad_cmd:
                        self.event("ugv_bad_command", f"ugv {j}: non-finite cmd_vel {v}; stopping")
                        self._bad_cmd.add(j)
                    u_ref = w_ref = 0.0
                else:
                    self._bad_cmd.discard(j)
                    u_ref, w_ref = point_velocity_to_unicycle(v, r.psi, r.a)
            r.step(dt, u_ref, w_ref)
        flags, onsets = self._overlaps()
        for a, b in onsets:
            pa, pb = self.robots[a].pose(), self.robots[b].pose()
            self.event(
                "ugv_overlap",
                f"ugv {a + 1} and ugv {b + 1} overlap at t = {t + dt:.3f} s "
                f"(control points ({pa[0]:.3f}, {pa[1]:.3f}) and ({pb[0]:.3f}, {pb[1]:.3f}))",
            )
        return self._states(flags)

    def status(self):
        return {"overlap": any(self._pairs_over.values())}
