"""``env`` node: wind and obstacles (DESIGN §2–3).

Input: ``run/mission`` (:class:`MissionClock`) only when the mission waits for flight-controller
links (:func:`barlift.sims.vehicles.mission_gated`): the schedules then run on mission time
``t − t_start`` and stand at their t = 0 values before the start (the controller's pre-flight
gate, :mod:`barlift.controller.preflight`); otherwise none, and mission time is run time.
Outputs ``env/wind`` (spatially uniform wind, world ENU, m/s: ``[env.wind]``
segments and gusts plus ``[env.turbulence]`` Dryden turbulence seeded by ``run.seed``) and
``env/obstacles`` (positions and velocities of the enabled ``[[env.obstacles]]``, possibly empty
lists; a ``reference`` obstacle is placed on ``[controller.trajectory]``), both
at the stamp being produced.
"""

from __future__ import annotations

from barlift.bus.messages import EnvObstacles, EnvWind, MissionClock
from barlift.bus.node import Node
from barlift.sims.obstacles import Obstacles
from barlift.sims.paths import BarTrajectory
from barlift.sims.vehicles import mission_gated
from barlift.sims.wind import DrydenTurbulence, TurbulenceParams, Wind


class EnvNode(Node):
    kind = "env"
    default_period = 0.01

    def __init__(self, name, scenario, params=None):
        super().__init__(name, scenario, params)
        self.outputs = {"env/wind": EnvWind, "env/obstacles": EnvObstacles}
        self.gated = bool(mission_gated(scenario))
        if self.gated:
            self.inputs = {"run/mission": MissionClock}
        self.wind: Wind | None = None
        self.obstacles: Obstacles | None = None

    def _build(self) -> None:
        if self.wind is None:
            env = self.scenario.env
            self.wind = Wind(env.wind, env.turbulence, seed=self.scenario.run.seed)
            # obstacles of kind 'reference' sit on the bar's navigation reference
            self.obstacles = Obstacles(env.obstacles, reference=BarTrajectory(self.scenario.controller.trajectory).position)

    def _out(self, t: float, wind: list[float]) -> dict:
        pos, vel = self.obstacles.state_lists(t)
        to, k = self.t_out, self.k_out
        return {
            "env/wind": EnvWind(t=to, k=k, velocity=wind),
            "env/obstacles": EnvObstacles(t=to, k=k, positions=pos, velocities=vel),
        }

    def warmup(self):
        if self.scenario.env.turbulence.enabled:
            DrydenTurbulence(TurbulenceParams(enabled=True)).generate(2, 0.01)  # numba compile

    def initial(self):
        self.wind = None
        self._build()
        return self._out(0.0, self.wind.initial().tolist())

    def step(self, t, dt, inputs):
        self._build()
        if self.gated:
            c = inputs.get("run/mission")
            if c is None or not c.started or c.t_start is None:
                return self._out(0.0, self.wind.step_list(0.0, dt))  # before the mission: t = 0
            t = max(t - c.t_start, 0.0)
        return self._out(t + dt, self.wind.step_list(t, dt))
