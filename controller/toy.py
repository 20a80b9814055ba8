"""PD controller for the toy plant (``scenarios/toy.toml``).

Input ``toy/state`` (x m, v m/s); output ``toy/force`` f = −k_p (x − x_ref) − k_d v (N).
Params: ``kp`` (N/m), ``kd`` (N·s/m), ``x_ref`` (m), ``f0`` (N, the output stamped t = 0).
"""

from __future__ import annotations

from barlift.bus.messages import ToyForce, ToyState
from barlift.bus.node import Node


class ToyController(Node):
    kind = "toy-controller"
    default_period = 0.01

    def __init__(self, name, scenario, params):
        super().__init__(name, scenario, params)
        p = self.params
        self.kp, self.kd, self.x_ref = float(p.get("kp", 6.0)), float(p.get("kd", 2.0)), float(p.get("x_ref", 0.0))
        self.inputs = {"toy/state": ToyState}
        self.outputs = {"toy/force": ToyForce}
        self.x0 = None

    def law(self, x: float, v: float) -> float:
        return -self.kp * (x - self.x_ref) - self.kd * v

    def initial(self):
        return {"toy/force": self.msg(ToyForce, f=float(self.params.get("f0", 0.0)))}

    def step(self, t, dt, inputs):
        s = inputs["toy/state"]
        return {"toy/force": self.msg(ToyForce, f=self.law(s.x, s.v) if s else 0.0)}
