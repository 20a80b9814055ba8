"""The d-rate disturbance feed-forward (controller/disturbance.py, issue 14 item 3).

Kinematic harness (Section 4.3 plant q̇ = v_c − ṽ): the UAVs' velocity tracking error ṽ stands
for what wind and turbulence do to two vehicles that carry different parts of the bar's drag
and weight — a steady differential error along the UAV line plus a slow (0.1 rad/s, the Dryden
spectrum's range at 14 m) oscillating one. The band law alone (ḋ = 0 inside the band, 0.5
tanh(0.75 d̃) outside) lets the steady part walk d to the band's edge and beyond (its balance:
0.5 tanh(0.75 d̃) = 0.15 m/s, d̃ ≈ 0.41 m past 4.75 m: d ≈ 5.16 m); with the feed-forward the
steady part is cancelled and the slow part cut by 1 − Q (and pulled back by the weak centring
k_c (d_ref − d)): d stays in [3, 5] m.
"""

from __future__ import annotations

import math

import numpy as np

from barlift.controller.disturbance import DRateObserver
from barlift.controller.formation import ControllerParams
from barlift.controller.harness import run_harness
from barlift.sims.paths import BarTrajectoryParams

HOVER = BarTrajectoryParams(kind="line", center=[12.0, 0.0, 14.0], drift=[0.0, 0.0, 0.0], heading=-0.5 * math.pi)
A0, A1, W = 0.075, 0.05, 0.1  # m/s per UAV: steady and oscillating parts; rad/s


def _vtilde(t: float, q: np.ndarray) -> np.ndarray:
    """ṽ (8,): UAV 1 and UAV 2 fall short of their commands in opposite directions along the
    line 1 → 2 (ḋ disturbance 2(A0 + A1 sin ωt), d grows)."""
    u = (q[4:7] - q[0:3]) / np.linalg.norm(q[4:7] - q[0:3])
    a = A0 + A1 * math.sin(W * t)
    return np.concatenate([a * u, [0.0], -a * u, [0.0]])


def _run(tau: float, kc: float) -> dict:
    # the harness plant follows its command without lag: the observer's nominal lag is 0
    p = ControllerParams(trajectory=HOVER, d_observer_tau=tau, d_centering=kc, d_observer_lag=0.0)
    return run_harness(p, duration=40.0, obstacles=None, wind=None, robots=False, velocity_error=_vtilde)


def test_observer_estimates_a_steady_rate_disturbance():
    """A constant δ on top of a lagged command: δ̂ → δ (first order, τ); a command the vehicle
    follows with the nominal lag is no disturbance."""
    ob, dt, lag, tau = DRateObserver(0.8, 2.0), 0.02, 0.8, 2.0
    actual = 0.0
    for k in range(int(20 / dt)):
        cmd = 0.3 * math.sin(0.2 * k * dt)
        est = ob.update(dt, actual + 0.1, cmd)
        actual += (1.0 - math.exp(-dt / lag)) * (cmd - actual)  # the vehicle: the nominal lag
    # residual: 0.1 e^(−t/τ) plus the command's one-step sampling offset (≈ 0.3·0.2·0.02 ≈ 1e-3)
    assert abs(est - 0.1) < 0.1 * math.exp(-20 / tau) + 2e-3


def test_d_feedforward_keeps_d_in_band_under_a_differential_tracking_error():
    off, on = _run(0.0, 0.0), _run(2.0, ControllerParams().d_centering)
    assert off["d"].max() > 5.05  # the band law alone: d pushed out (≈ 5.16 m)
    assert 3.0 <= on["d"].min() and on["d"].max() <= 5.0
    # the steady part is gone: d settles where the start left it, within the oscillating part's
    # residual 2·A1·(τω/√(1 + τ²ω²))/ω ≈ 0.2 m of the start
    assert abs(on["d"][-1] - 4.0) < 0.25
