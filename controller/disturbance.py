"""Disturbance feed-forward of the UAV-distance task d (issue 14, item 3: navigation in wind).

Pure model (no bus, no clock); :class:`barlift.controller.formation.FormationController` drives
it with ``controller.d_observer_tau`` > 0 (0 = off, the paper's law).

**Why.** The d task of (19) commands ḋ = k_d1 tanh(k_d2 d̃), which is 0 while d is inside its
band: d is then held, not pulled to the band's centre. The vehicles do not fly their command
exactly: with the paper's kinematic plant (Section 4.3) q̇ = v_c − ṽ, d moves at
ḋ = J_d v_c − J_d ṽ. In steady wind the two UAVs carry different parts of the bar's drag and
weight and their velocity loops hold slightly different steady errors (≈ 0.02 m/s apart in an
8 m/s crosswind); Dryden turbulence adds errors of ≈ 0.2 m/s RMS each. The differential part
J_d ṽ integrates into d until the band law, at the band's edge, balances it: d sits at the
inner band edge and the gusts take it across the outer one (≈ 5 % of navigation outside
[3, 5] m in an 8 m/s crosswind with σ = 1 m/s, both vehicles).

**The estimate.** What the controller measures tells it J_d ṽ: the vehicles' velocities
(``uav/i/state``, q̇) give the actual rate ḋ_m = J_d q̇, and its own commands the rate the
vehicles were asked for. A vehicle follows a velocity command with a lag: the nominal
response is the first-order lag τ_v of the command (≈ the X-Cell's and the quadrotor's 0.8 s
reference model, ``controller.d_observer_lag``), so the disturbance of the d rate is

    δ = ḋ_m − ḋ_n,   ḋ_n = (1/(1 + τ_v s)) J_d v_c,

and the estimate its low-pass δ̂ = δ/(1 + τ s) (τ = ``controller.d_observer_tau``): a
disturbance observer with the nominal plant G_n = 1/(1 + τ_v s) and the Q filter
1/(1 + τ s). **The feed-forward** −δ̂ added to the d row's rate (both priorities it is in):
the law then commands J_d v_c = b_d − δ̂ and, the vehicle following G_n,
ḋ = G_n(b_d − δ̂) + δ; since ḋ_n = G_n(b_d − δ̂) the estimate sees δ exactly, and
ḋ = G_n b_d + (1 − G_n Q)δ ≈ G_n b_d + δ·τ s/(1 + τ s) for G_n ≈ 1 at the disturbance's
frequencies: the steady and slow (below 1/τ) part of the disturbance no longer moves d.
τ = 2 s (> τ_v: the observer does not react to the vehicles' own lag, which G_n models only
approximately) removes most of the turbulence's content (Dryden at 14 m, L_u ≈ 90 m, 5–8 m/s:
its spectrum falls off above V/L ≈ 0.06–0.09 rad/s).

**Centring.** The vehicles' transients (the start, the avoidance manoeuvres) are followed only
approximately by G_n, and what the estimate gets wrong there still moves d, which the flat band
law then holds wherever it is (in the paper run: d from 4.0 to 4.7 m in the first 10 s). A weak
pull k_c (d_ref − d) to the band's centre (``controller.d_centering`` = 0.05/s, 20 s: slow beside
the band law's 0.375/s) is added to the d row with −δ̂; it alone would leave a steady
disturbance δ̄ an offset δ̄/k_c (0.34 m for the 0.017 m/s of the 8 m/s crosswind), the observer
removes that.

Inputs of :meth:`DRateObserver.update`: dt (s), the measured rate ḋ_m (m/s) and the commanded
rate J_d v_c of the previous step (m/s). Output: δ̂ (m/s).
"""

from __future__ import annotations

import math


class DRateObserver:
    """δ̂ of the module docstring: ``update(dt, measured_rate, commanded_rate) -> δ̂`` (m/s);
    ``lag`` τ_v (s) the vehicles' nominal velocity lag, ``tau`` τ (s) the estimate's filter.
    Both filters are exact first-order discretisations; the first call starts them on the
    measured rate (δ̂ = 0)."""

    def __init__(self, lag: float, tau: float):
        self.lag = float(lag)
        self.tau = float(tau)
        self.nominal: float | None = None  # ḋ_n
        self.estimate = 0.0  # δ̂

    def update(self, dt: float, measured_rate: float, commanded_rate: float) -> float:
        if self.nominal is None or dt <= 0.0:
            if self.nominal is None:
                self.nominal = float(measured_rate)
            return self.estimate
        an = 1.0 - math.exp(-dt / self.lag) if self.lag > 0.0 else 1.0
        self.nominal += an * (float(commanded_rate) - self.nominal)
        ae = 1.0 - math.exp(-dt / self.tau)
        self.estimate += ae * ((float(measured_rate) - self.nominal) - self.estimate)
        return self.estimate

    def reset(self) -> None:
        self.nominal = None
        self.estimate = 0.0


__all__ = ["DRateObserver"]
