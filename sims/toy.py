"""Toy plant for the smallest barlift co-simulation (``scenarios/toy.toml``) and bus tests.

:class:`ToyPlant`: a mass–spring–damper m ẍ + c ẋ + k x = f, integrated exactly over each
period with the force held constant (zero-order hold: x_{n+1} = Φ x_n + Γ f, Φ = e^{AΔ},
Γ = ∫₀^Δ e^{As} ds B, from one matrix exponential of the augmented system), so a test can compare
a run with the analytic discrete solution of the lockstep rule. :class:`ToyRelay` copies its
input to its output (chains for bus benchmarks).
"""

from __future__ import annotations

import numpy as np

from barlift.bus.messages import ToyForce, ToyState
from barlift.bus.messages import ToyProbe as ProbeMsg
from barlift.bus.node import Node


def zoh(m: float, c: float, k: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation (Φ (2,2), Γ (2,)) of m ẍ + c ẋ + k x = f over dt (s), f held."""
    a = np.array([[0.0, 1.0, 0.0], [-k / m, -c / m, 1.0 / m], [0.0, 0.0, 0.0]])
    from scipy.linalg import expm  # here: only the toy plant needs it (0.1–0.2 s to import)

    e = expm(a * dt)
    return e[:2, :2], e[:2, 2]


class ToyPlant(Node):
    """Mass–spring–damper. Params: ``m`` (kg), ``c`` (N·s/m), ``k`` (N/m), ``x0`` (m), ``v0`` (m/s).

    Input ``toy/force`` (ToyForce, N; none → 0). Output ``toy/state`` (ToyState: x m, v m/s).
    """

    kind = "toy-plant"
    default_period = 0.002

    def __init__(self, name, scenario, params):
        super().__init__(name, scenario, params)
        p = self.params
        self.m, self.c, self.k = float(p.get("m", 1.0)), float(p.get("c", 0.4)), float(p.get("k", 4.0))
        if self.m <= 0 or self.k < 0 or self.c < 0:
            raise ValueError("toy-plant params: expected m > 0, c >= 0, k >= 0")
        self.state = np.array([float(p.get("x0", 1.0)), float(p.get("v0", 0.0))])
        self.inputs = {"toy/force": ToyForce}
        self.outputs = {"toy/state": ToyState}
        self._zoh: dict[float, tuple] = {}

    def _out(self):
        return {"toy/state": self.msg(ToyState, x=float(self.state[0]), v=float(self.state[1]))}

    def initial(self):
        return self._out()

    def step(self, t, dt, inputs):
        f = inputs["toy/force"].f if inputs["toy/force"] is not None else 0.0
        if dt not in self._zoh:
            self._zoh[dt] = zoh(self.m, self.c, self.k, dt)
        phi, gam = self._zoh[dt]
        self.state = phi @ self.state + gam * f
        return self._out()


class ToyRelay(Node):
    """Copies ``toy/chain/{index-1}`` (or ``toy/state`` for index 1) to ``toy/chain/{index}``."""

    kind = "toy-relay"
    default_period = 0.001

    def __init__(self, name, scenario, params):
        super().__init__(name, scenario, params)
        i = int(self.params.get("index", 1))
        self.src = "toy/state" if i == 1 else f"toy/chain/{i - 1}"
        self.dst = f"toy/chain/{i}"
        self.inputs = {self.src: ToyState}
        self.outputs = {self.dst: ToyState}

    def initial(self):
        return {self.dst: self.msg(ToyState, x=0.0, v=0.0)}

    def step(self, t, dt, inputs):
        m = inputs[self.src]
        return {self.dst: self.msg(ToyState, x=m.x if m else 0.0, v=m.v if m else 0.0)}


class ToyProbe(Node):
    """Records which sample of each input a step used: output ``toy/probe/NAME`` carries, for
    the step from t to t + P, the stamp of every input sample it received (scenario tests of
    the lockstep rule). Params: ``inputs`` (list of ``toy/probe/OTHER`` topics)."""

    kind = "toy-probe"
    default_period = 0.001

    def __init__(self, name, scenario, params):
        super().__init__(name, scenario, params)
        self.topic = f"toy/probe/{name}"
        self.inputs = {tp: ProbeMsg for tp in self.params.get("inputs", [])}
        self.outputs = {self.topic: ProbeMsg}

    def initial(self):
        return {self.topic: self.msg(ProbeMsg, used={}, step_start=-1.0)}

    def step(self, t, dt, inputs):
        used = {tp: m.t for tp, m in inputs.items() if m is not None}
        return {self.topic: self.msg(ProbeMsg, used=used, step_start=t)}
