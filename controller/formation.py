"""Null-space formation controller: parameters and the controller core (paper Sections 3–4, 6).

:class:`ControllerParams` is the scenario's ``[controller]`` section and :class:`LandingParams`
its ``[landing]`` section; the defaults are the paper's Section 6 values and the choices of
NOTES §2.6, §3, §4. :class:`FormationController` is the pure controller: a :class:`Measurement`
in, the velocity commands v_c (UAVs, 8) and v_m,c (robots, 4) and a status out. The bus node
(:mod:`barlift.controller.controller_node`) and the kinematic harness
(:mod:`barlift.controller.harness`) both drive it.

What it computes each step (NOTES §3, §5):

- task variables and Jacobians from the model (:mod:`barlift.controller.tasks`): the UAV
  segment's d, γ1, γ2 and the bar of eqs. (4)–(5) "as if γ1 = 0" from the attachment points
  with the measured α, α̇; V from ξ_c = (ξ1 + ξ2 + ξ_ℓ)/3 with that model bar;
- task errors from measured bar quantities: the bar centre (x̃_ℓ, ỹ_ℓ, z̃_ℓ), the bar yaw (γ̃2)
  and, in landing, the bar pitch (γ̃1); without ``payload/state`` the model bar stands in;
- weight distribution: f_i = ‖F_i‖ low-pass filtered (τ = ``force_tau``, 2 s),
  γ̃1 = k_γ1,1 tanh(k_γ1,2 (f̌1/ρ − f̌2/(1 − ρ))), ρ from ``rho_schedule`` (3/5 then 1/2 at 45 s),
  γ̇1* = 0 by default (NOTES §2.6);
- navigation references from the bar trajectory ξ_ℓ*(t): ξ_i* = ξ_ℓ* ± (d/2)v̂ (UAV 1 ahead,
  d = (d_min + d_max)/2), ψ_i* = atan2(ẏ_i*, ẋ_i*), γ2* = atan2(ẏ_ℓ*, ẋ_ℓ*), with analytic rates;
- navigation law (19), landing law (20) (:mod:`barlift.controller.nullspace`), the robots'
  path following on the closest point s(t) before and after the switch, and the stage
  supervisor (:mod:`barlift.controller.supervisor`).

Choices beyond NOTES (each a switch; defaults in brackets; ``controller.law = "paper"`` turns the
extra terms of the law off at once, README "Terms beyond the paper's law"):

- ``controller.d_band`` ["constraint"]: while d is outside [d_min, d_max] its row also joins
  priority 1, so the bar x-y task cannot leak through N1·N2 into d while V > 0 ("task" = (19)
  exactly: d reaches ≈ 5.5 m at the static obstacle in the kinematic harness). Identical to (19)
  while d is inside the band.
- ``landing.keep_order`` [true]: UAV 1, bar end 1 and robot 1 lead (NOTES §4: robot j carries
  bar end j). At the paper's switch the eight's tangent is ≈ 93° from the circle's, so the
  modulo-π line-angle errors of NOTES §1 would turn the bar the short way (UAV 2 ahead) and the
  robots would end up under the wrong ends; with keep_order the landing bar-yaw error is
  wrap_2π(θ* + π − bar yaw) and the robots' relative orientation tracks the bar yaw (θ* + π
  before the switch and once settled) modulo 2π.
- ``controller.a_l_gain`` [0; 1 = paper]: scale of the swing feedforward A_ℓ. With perfectly
  tracking (kinematic) UAVs and a measured α̇ it forms a loop of gain a_l_gain through the
  pendulum; 1 and 0.5 diverge within seconds against the lumped-mass payload, 0 does not.
- ``landing.swing_damping``, ``swing_lead``, ``swing_washout`` [0, 0, 0 = paper]: anti-sway
  term c·h·(sin α + τ_s cos α·α̇)·e⊥, washed out with τ_w, in the x-y rows of the landing law
  (landing and touchdown): the measured-bar x-y loop undamps the bar's lateral pendulum when the
  UAVs lag their commands.
- ``controller.sway_damping``, ``sway_lead``, ``sway_washout`` [[1, 1, 1, 0.5, 1], 0, 4 s; 0 = paper]: anti-sway of
  every bar row in navigation, landing and touchdown (until a bar end touches its platform):
  c_j·washout(s_j + τ_s ṡ_j) with s the measured bar's offset from its static hang under the
  suspension (:func:`barlift.controller.tasks.sway_offset`: lateral, longitudinal, vertical,
  yaw; pitch in the landing γ1 row). Feeding back the measured bar through UAVs that track their
  command takes k/2 (k the row's slope) of damping from each oscillation of the bar on its
  cables (lateral and longitudinal swing, torsion, bounce, pitching); the term gives ≈ (c − k)/2
  back. With kinematic UAVs and the real payload the paper's law alone lets these swings grow
  until the cables go slack (issue 6).
- ``landing.final_hover`` [0.15 m; 0 = hold], ``landing.robot_line`` ["path"; "bar" = paper],
  ``landing.xy_blend_tau`` / ``xy_blend_gain`` [the vehicles' own: 4 s for X-Cells, off
  otherwise (:func:`blend_default`); 0.5/s]: a misaligned bar lifted to a hover height in the
  final descent, the robots' line on θ* in landing, the landing x-y rows on a complementary
  bar estimate (LandingParams gives each one's reason and measurement).
- ``landing.platform_edge`` / ``platform_margin`` [true, 0.03 m], ``landing.carry_liftoff``
  [0.3 s], ``landing.realign`` [true] (all off with law = "paper"): the landing guard's test of
  each bar end against its platform's edges, the touchdown carry ended by a bar that bounced
  off, an alignment abort above the touchdown height sent back to the approach instead of a
  go-around (LandingParams; controller/landing.py).
- ``controller.gamma2_rate_max`` [0.6 rad/s; 0 = paper]: the navigation's bar-yaw reference
  γ2* turns at most this fast (near-stops of the trajectory turn its tangent at up to 3 rad/s;
  ControllerParams gives the derivation from the d margin and the vehicles' lag).
- ``controller.d_margin`` [0.25 m; 0 = paper]: the d task acts outside [d_min + margin,
  d_max − margin], so that vehicles lagging their commands keep the real d inside the band.
- ``controller.rendezvous``, ``controller.floor``, ``controller.trajectory.end``: the rendezvous
  stage and the references' terrain clearance (:mod:`barlift.controller.rendezvous`).
- ``controller.projector`` ["paper"], ``controller.jacobian`` ["exact"],
  ``controller.gamma1_dot_ff`` ["zero"], ``zm_dot_ff`` / ``gamma2_dot_ff`` ["filtered", τ =
  ``ff_tau``].
- Settled stage: the UAV rows are [d; γ1; z_mid; x_mid; y_mid; γ2; ψ1; ψ2] of the UAV midpoint:
  height and γ1 held at their values at settling, x-y on the robots' midpoint (feedforward its
  velocity), γ2 → γ_m, ψ_i → θ*(s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Literal

import msgspec
import numpy as np
from msgspec import Meta
from numba import njit

from barlift.controller import landing as lg
from barlift.controller import nullspace as ns
from barlift.controller import tasks as tk
from barlift.controller.disturbance import DRateObserver
from barlift.controller.rendezvous import (
    FloorParams,
    RendezvousParams,
    RendezvousReference,
    floor_clip,
    floor_height,
    trajectory_end,
)
from barlift.controller.scripted import ScriptedParams
from barlift.controller.supervisor import (
    FAILSAFE,
    IDLE,
    LANDING,
    NAVIGATION,
    RENDEZVOUS,
    SETTLED,
    TOUCHDOWN,
    Supervisor,
    SupervisorInputs,
)
from barlift.sims.paths import BarTrajectory, BarTrajectoryParams, PlanarPath, PlanarPathParams

Gain = Annotated[float, Meta(gt=0.0)]


def _rho_default() -> list[list[float]]:
    return [[0.0, 0.6], [45.0, 0.5]]


class ControllerParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``[controller]``: the formation controller (paper Section 6 gains, NOTES §2.6, §3).

    Gains come in pairs (k_1, k_2) of the saturated law k_1 tanh(k_2 e): ``k_d`` = (k_d,1, k_d,2)
    and so on. ``kind`` selects the controller node (``formation``, ``scripted`` or ``none``).
    """

    kind: Literal["formation", "scripted", "none"] = "formation"
    # task 1: collision avoidance, eq. (8)
    k_v: Annotated[float, Meta(gt=0.0, description="k_V, 1/s")] = 0.03
    n: Annotated[int, Meta(ge=2, multiple_of=2, description="potential exponent n (even)")] = 2
    a_x: Annotated[float, Meta(gt=0.0, description="a_x, m^n")] = 2.5
    a_y: Annotated[float, Meta(gt=0.0, description="a_y, m^n")] = 2.5
    a_z: Annotated[float, Meta(gt=0.0, description="a_z, m^n")] = 4.0
    varsigma: Annotated[float, Meta(gt=0.0, lt=1.0, description="ς: V_i < ς counts as 0")] = 0.001
    # task 2: distance band (13), weight distribution, bar altitude
    #: the band the d task acts on is [d_min + d_margin, d_max − d_margin]: with vehicles that
    #: lag their commands (helicopters, ≈ 0.8 s), a margin keeps the real d inside [d_min, d_max]
    #: (0 = the paper's band)
    d_margin: Annotated[float, Meta(ge=0.0, description="inner margin of the d band the controller enforces, m (0 = paper)")] = 0.25
    d_min: Annotated[float, Meta(gt=0.0, description="lower end of the UAV distance band, m")] = 3.0
    d_max: Annotated[float, Meta(gt=0.0, description="upper end of the UAV distance band, m")] = 5.0
    k_d: Annotated[list[Gain], Meta(min_length=2, max_length=2, description="(k_d,1 m/s, k_d,2 1/m)")] = (
        msgspec.field(default_factory=lambda: [0.5, 0.75])
    )
    k_gamma1: Annotated[list[Gain], Meta(min_length=2, max_length=2, description="(k_γ1,1 rad/s, k_γ1,2 1/N), navigation")] = (
        msgspec.field(default_factory=lambda: [0.02, 0.2])
    )
    rho_schedule: Annotated[
        list[Annotated[list[float], Meta(min_length=2, max_length=2)]],
        Meta(min_length=1, description="[[t_start s, ρ], ...]: UAV 1's weight share from t_start on"),
    ] = msgspec.field(default_factory=_rho_default)
    force_tau: Annotated[float, Meta(gt=0.0, description="cable-force low-pass time constant, s")] = 2.0
    k_lz: Annotated[list[Gain], Meta(min_length=2, max_length=2, description="(k_ℓz,1 m/s, k_ℓz,2 1/m)")] = (
        msgspec.field(default_factory=lambda: [0.5, 0.375])
    )
    # task 3: bar x-y and yaw
    k_lx: Annotated[list[Gain], Meta(min_length=2, max_length=2)] = msgspec.field(default_factory=lambda: [0.5, 0.375])
    k_ly: Annotated[list[Gain], Meta(min_length=2, max_length=2)] = msgspec.field(default_factory=lambda: [0.5, 0.375])
    k_gamma2: Annotated[list[Gain], Meta(min_length=2, max_length=2, description="(k_γ2,1 rad/s, k_γ2,2)")] = (
        msgspec.field(default_factory=lambda: [0.5, 0.75])
    )
    #: bound of the rate of the bar-yaw reference γ2* in navigation (rad/s; 0 = the paper's
    #: γ2* = atan2(ẏ_ℓ*, ẋ_ℓ*) with its rate as it is). Where the trajectory slows to a near-stop
    #: (the lissajous' turning points, 0.03–0.04 m/s) its tangent turns at up to 3.2 rad/s, and the
    #: γ2 row's feed-forward γ̇2* then commands the UAVs across the bar's line at (d/2)·γ̇2* ≈
    #: 3–4 m/s. Vehicles lagging their command by τ_v run straight on along the tangent while the
    #: reference turns, and drift outward by ≈ (r ω τ_v)²/(2r) at radius r = d/2: d rose to
    #: 6.5–7.4 m (robustness families' d-band failures). Keeping that drift inside the d band's
    #: margin δ (d_margin) bounds ω ≤ √(2δ/r)/τ_v = √(2·0.25/2)/0.8 ≈ 0.6 rad/s for the slowest
    #: vehicle lag (0.8 s); the paper's eight turns at most 0.20 rad/s, so it never meets it.
    #: The reference is then a rate-limited copy of γ2* (its rate clipped to the bound), which
    #: rejoins γ2* once the tangent turns slower again.
    gamma2_rate_max: Annotated[float, Meta(ge=0.0, description="bound of the bar-yaw reference's rate in navigation, rad/s (0 = paper)")] = 0.6
    # task 4: UAV yaws
    k_psi1: Annotated[list[Gain], Meta(min_length=2, max_length=2)] = msgspec.field(default_factory=lambda: [0.5, 0.75])
    k_psi2: Annotated[list[Gain], Meta(min_length=2, max_length=2)] = msgspec.field(default_factory=lambda: [0.5, 0.75])
    # model and law options
    jacobian: Literal["exact", "printed"] = "exact"
    #: "task": the d band is only part of task 2, exactly as in (19) — while V > 0 the bar x-y task
    #: leaks through N1·N2 and can push d out of the band (≈ 5.5 m at the static obstacle in the
    #: harness; the paper's Fig. 6 shows such excursions too); "constraint" (default): while d is
    #: outside [d_min, d_max] its row k_d1 tanh(k_d2 d̃) also joins priority 1 (with V), so no lower
    #: task can move d further out. Identical to (19) whenever d is inside the band.
    d_band: Literal["task", "constraint"] = "constraint"
    #: composition of (19): "paper" (N_i = I − J_i⁺J_i, NOTES §5), "augmented" (N̄_i of the stacked
    #: higher Jacobians) or "successive" (Siciliano–Slotine); see barlift.controller.nullspace
    projector: Literal["paper", "augmented", "successive"] = "paper"
    lam: Annotated[float, Meta(gt=0.0, lt=1.0, description="λ: ξ_ℓ = (1 − λ)ξ_ℓ1 + λξ_ℓ2")] = 0.5
    bar_length: Annotated[float, Meta(gt=0.0, description="ℓB for the model, m (unset: from [payload])")] | None = None
    cable_length: Annotated[float, Meta(gt=0.0, description="ℓC for the model, m (unset: from [payload])")] | None = None
    # feedforward switches (NOTES §2.6)
    gamma1_dot_ff: Literal["zero", "filtered"] = "zero"
    zm_dot_ff: Literal["filtered", "zero"] = "filtered"
    gamma2_dot_ff: Literal["filtered", "zero"] = "filtered"
    #: scale of the swing feedforward A_ℓ (and of α̇ in A_V), 1 = the paper. With UAVs that track
    #: their velocity command perfectly (``uav.N.model = "kinematic"``) and a measured α̇, the term
    #: closes a loop of gain a = a_l_gain through the pendulum (moving the suspension against the
    #: swing changes the measured swing rate itself): the lateral swing y then obeys
    #: (1 − a)ÿ − k(1 − a)ẏ + ω²y = −k²x_ℓ (k the x-y slope) — no damping for any a < 1 (the k/2
    #: growth of the measured-bar loop stays, at a frequency raised by 1/√(1 − a)) and an
    #: ill-posed loop for a = 1, which diverges within seconds with the sampled controller.
    #: Use 0 and the anti-sway term (``sway_damping``) instead.
    a_l_gain: Annotated[float, Meta(ge=0.0, le=1.0, description="scale of the swing feedforward A_ℓ; 1 = paper")] = 0.0
    ff_tau: Annotated[float, Meta(gt=0.0, description="low-pass time constant of the finite-difference feedforwards, s")] = 0.3
    #: anti-sway ("suspension damping"; 0 = the paper's law) in navigation, landing and touchdown
    #: until a bar end touches its platform (then the bar no longer hangs free; the term stays off).
    #: The bar rows (x, y, z, γ2; γ1 in landing) feed back the measured bar, which hangs on its
    #: cables and oscillates relative to the suspension: lateral pendulum (≈ 4 s), longitudinal
    #: swing, torsion about the vertical, vertical bounce and pitching on the elastic cables
    #: (≈ 3 Hz). With vehicles that track their velocity command (kinematic UAVs) that loop
    #: gives each such mode a negative damping of half its row's slope k = k_1 k_2 (suspension
    #: ẋ_u = −k x_b, bar ẍ_b = ω²(x_u − x_b): s³ + ω²s + kω² = 0, roots ≈ ±jω + k/2): the swings
    #: grow at ≈ 0.09/s (x, y, z), 0.19/s (yaw), ≈ 0.35/s (pitch, landing) from any disturbance.
    #: The term c_j·washout(s_j + τ_s ṡ_j) added to row j, with s the bar's offset from its static
    #: hang under the suspension (:func:`barlift.controller.tasks.sway_offset`), moves the
    #: suspension toward the displaced bar (ẋ_u = c·(x_b − x_u) − k x_b): each mode then decays
    #: at ≈ (c_j − k)/2 (c_j > k needed). Gains [c⊥, c∥, c_z, c_γ2, c_γ1] (lateral, longitudinal,
    #: vertical, yaw, pitch — the pitch term acts in the landing stages only, where γ̃1 is the
    #: measured bar pitch). The lead τ_s (≈ the UAVs' velocity lag) acts on the horizontal
    #: components (lateral, longitudinal, yaw): the vertical and pitch modes (≈ 3 Hz) are far
    #: beyond any UAV's bandwidth, and a lead there only adds a delayed stiffness. With UAVs that
    #: track their command the lead lowers the decay to ≈ (c/(1 + cτ_s) − k)/2 and passes the
    #: fast (bounce, pitching) content of the measured rates to the commands: keep it 0 there.
    #: The washout τ_w keeps steady offsets (lean in turns and wind, the cables' stretch) from
    #: moving the bar.
    sway_damping: Annotated[
        list[Annotated[float, Meta(ge=0.0)]],
        Meta(min_length=5, max_length=5, description="[c_lateral, c_longitudinal, c_vertical, c_yaw, c_pitch] 1/s (0 = paper)"),
    ] = msgspec.field(default_factory=lambda: [1.0, 1.0, 1.0, 0.5, 1.0])
    sway_lead: Annotated[float, Meta(ge=0.0, description="τ_s: lead of the horizontal anti-sway terms on the offset rate, s")] = 0.0
    sway_washout: Annotated[float, Meta(ge=0.0, description="τ_w: washout (high-pass) time constant of the anti-sway term, s (0 = none)")] = 4.0
    #: disturbance feed-forward of the d task in navigation and rendezvous
    #: (:mod:`barlift.controller.disturbance`): δ̂ = Q(ḋ_m − G_n J_d v_c), the part of the
    #: measured d rate (UAV velocities) the commands do not explain, with G_n = 1/(1 + τ_v s)
    #: the vehicles' nominal velocity lag and Q = 1/(1 + τ s); −δ̂ is added to the d row, so
    #: that steady wind and slow turbulence no longer walk d to its band's edge. 0 = off (paper)
    d_observer_tau: Annotated[float, Meta(ge=0.0, description="τ: filter of the d-rate disturbance estimate, s (0 = off, paper)")] = 2.0
    d_observer_lag: Annotated[float, Meta(ge=0.0, description="τ_v: the vehicles' nominal velocity lag in the d-rate observer, s")] = 0.8
    #: weak pull of d to the band's centre d_ref = (d_min + d_max)/2 in navigation and rendezvous,
    #: k_c (d_ref − d) added to the d row: the band law is flat inside the band, so what the
    #: observer does not cancel (the vehicles' transients, which its nominal lag models only
    #: approximately) would still walk d to an edge; 1/k_c = 20 s is slow beside the band law's
    #: slope (0.375/s) and the other tasks. 0 = off (paper)
    d_centering: Annotated[float, Meta(ge=0.0, description="k_c: pull of d to the band's centre, 1/s (0 = off, paper)")] = 0.05
    #: "family" (default): the typed defaults above, one set that serves every campaign family
    #: (README "Terms beyond the paper's law"); "paper": the paper's literal law (19)/(20) —
    #: every term beyond it off, whatever the fields say (:meth:`literal`)
    law: Annotated[Literal["family", "paper"], Meta(description="'family' (defaults with the extra terms) or 'paper' (the literal law)")] = "family"
    # failsafe
    stale_timeout: Annotated[float, Meta(gt=0.0, description="realtime: input older than this (s) -> failsafe")] = 0.25
    startup_grace: Annotated[float, Meta(ge=0.0, description="no stale-input failsafe before this sim time, s")] = 1.0
    #: pre-flight gate (controller/preflight.py): with vehicles flown through flight-controller
    #: links the mission starts once every link reports ready, within this bounded wait
    preflight_timeout: Annotated[float, Meta(gt=0.0, description="realtime: longest wait for every vehicle link to be ready, s")] = 300.0
    preflight: Annotated[Literal["auto", "off"], Meta(description="auto: gate the mission on the links' readiness; off: start at t = 0")] = "auto"
    trajectory: BarTrajectoryParams = msgspec.field(default_factory=BarTrajectoryParams)
    #: after the trajectory's end: fly to the robots (barlift.controller.rendezvous)
    rendezvous: RendezvousParams = msgspec.field(default_factory=RendezvousParams)
    #: terrain clearance of the navigation and rendezvous references (barlift.controller.rendezvous)
    floor: FloorParams = msgspec.field(default_factory=FloorParams)
    scripted: ScriptedParams = msgspec.field(default_factory=ScriptedParams)

    def __post_init__(self):
        if not self.d_max - self.d_margin > self.d_min + self.d_margin:
            raise ValueError(f"controller.d_margin ({self.d_margin}) leaves no band inside [d_min, d_max]")
        if not self.d_max > self.d_min:
            raise ValueError(f"controller.d_max ({self.d_max}) must be > controller.d_min ({self.d_min})")
        ts = [r[0] for r in self.rho_schedule]
        if ts != sorted(ts):
            raise ValueError(f"controller.rho_schedule: start times must increase, got {ts}")
        for t0, r in self.rho_schedule:
            if not 0.0 < r < 1.0:
                raise ValueError(f"controller.rho_schedule: ρ must be in (0, 1), got {r} at t={t0}")

    def literal(self) -> ControllerParams:
        """These parameters with every term beyond the paper's law (19) off (``law = "paper"``):
        d_margin 0, d_band "task", A_ℓ gain 1, no anti-sway (sway_damping, lead, washout 0), no
        wind/load feed-forward, no bound of the bar-yaw reference's rate. The gains, the
        trajectory, the rendezvous and the floor stay."""
        return msgspec.structs.replace(
            self, d_margin=0.0, d_band="task", a_l_gain=1.0, sway_damping=[0.0] * 5, sway_lead=0.0, sway_washout=0.0,
            d_observer_tau=0.0, d_centering=0.0, gamma2_rate_max=0.0)

    def rho(self, t: float) -> float:
        """UAV 1's weight share ρ at time t (s)."""
        r = self.rho_schedule[0][1]
        for t0, v in self.rho_schedule:
            if t >= t0:
                r = v
        return r


class LandingParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``[landing]``: landing stage (paper Sections 4.2, 6; NOTES §2.5, §4)."""

    h_r: Annotated[float, Meta(ge=0.0, description="landing altitude (platform tops), m")] = 0.4
    switch_distance: Annotated[float, Meta(gt=0.0, description="switch when d_r < this, m")] = 10.0
    require_clear: bool = True  # switch only when V = 0
    #: keep UAV 1, bar end 1 and robot 1 in the lead (NOTES §4: robot j carries bar end j): the
    #: bar yaw tracks θ*(s) + π and γ_m tracks the bar yaw (θ* + π before landing and after
    #: settling) with errors wrapped modulo 2π. False: the paper's modulo-π line-angle errors,
    #: with which the formation may turn either way at the switch.
    keep_order: bool = True
    k_gamma1: Annotated[list[Gain], Meta(min_length=2, max_length=2, description="(k_γ1,1, k_γ1,2) on the bar pitch")] = (
        msgspec.field(default_factory=lambda: [0.5, 0.75])
    )
    k_dm: Annotated[list[Gain], Meta(min_length=2, max_length=2)] = msgspec.field(default_factory=lambda: [1.0, 1.0])
    k_gammam: Annotated[list[Gain], Meta(min_length=2, max_length=2)] = msgspec.field(default_factory=lambda: [1.0, 1.0])
    #: bound the robots' formation-rotation rate k_γm,1 (rad/s, the saturation of the γ_m row)
    #: by what the robots can turn: a rotation of their line at γ̇ moves each control point
    #: across its heading at (ℓB/2)γ̇, which a unicycle makes by turning at ω = (ℓB/2)γ̇/a (a the
    #: control-point offset); kept within the robots' yaw-rate limit ω_max ([ugv.limits]) it is
    #: k_γm,1 ≤ 2aω_max/ℓB (0.26 rad/s for the Pioneers and the 2 m bar). Beyond it the robots'
    #: yaw-rate references saturate, and with the identified dynamics' lag (θ2/θ6 ≈ 0.23 s) the
    #: saturated loop falls into a limit cycle: d_m ± 0.4–0.6 m, headings ± 1 rad, period ≈ 4 s,
    #: after a step of γ_ref as small as 0.3 rad (robots-only closed loop; the campaign's robots
    #: on a circle with the identified model failed 7 of 8). False: the gain as given.
    robot_turn_bound: bool = True
    K_m1: Annotated[float, Meta(gt=0.0, description="K_m,1 = K_m1 I2, m/s")] = 0.5
    K_m2: Annotated[float, Meta(gt=0.0, description="K_m,2 = K_m2 I2, 1/m")] = 1.5
    touchdown_height: Annotated[float, Meta(gt=0.0, description="touchdown: bar centre less than this above h_r, m")] = 0.10
    touchdown_xy: Annotated[float, Meta(gt=0.0, description="touchdown: bar centre x-y error below this, m")] = 0.10
    ramp_rate: Annotated[float, Meta(gt=0.0, description="touchdown altitude-reference ramp, m/s")] = 0.05
    ramp_depth: Annotated[float, Meta(ge=0.0, description="ramp ends at h_r − ramp_depth, m")] = 0.15
    settle_fraction: Annotated[float, Meta(gt=0.0, le=0.5, description="each end carries at least this share of the bar weight")] = 0.4
    settle_time: Annotated[float, Meta(gt=0.0, description="contact held this long without a break, s")] = 1.0
    #: swing damping of the landing law (0 = the paper's law). The x-y rows feed back the
    #: measured bar centre, which swings on its cables (lateral pendulum α, period ≈ 4 s): with
    #: velocity-commanded UAVs that lag their commands (first order, τ) this position loop
    #: (slope k_ℓ = k_ℓ,1 k_ℓ,2 ≈ 0.19/s) undamps the swing: the characteristic polynomial
    #: (s² + ω0²)(s + k_ℓ) + (c − k_ℓ)s² = 0 (τ = 0) needs c > k_ℓ, and with τ = 0.8 s and c = 0
    #: the swing grows at ≈ 0.04/s (seen with the X-Cells: ±0.3 m swing at the platforms). The
    #: term c·h·(sin α + τ_s cos α·α̇)·e⊥ (e⊥ = [sγ2, −cγ2], the swing direction of eqs. (4)–(5),
    #: h sin α the bar's lateral offset under the suspension) added to the x-y rows moves the
    #: suspension toward the swinging bar (anti-sway); the lead τ_s ≈ τ offsets the UAVs' lag
    #: (c = 1/s, τ_s = τ = 0.8 s: swing decay ≈ 0.5/s, damping ratio ≈ 0.3). The term is
    #: washed out (high-pass τ_w s/(1 + τ_w s)): a steady α (the bar's outward lean in a turn,
    #: the attachment points' offset under tilted UAVs) would otherwise shift the bar by
    #: ≈ c·h·sin α / k_ℓ (≈ 8 cm for α = 0.004 rad); τ_w = 4 s keeps the swing decay ≈ 0.46/s.
    swing_damping: Annotated[float, Meta(ge=0.0, description="c: suspension velocity per metre of lateral bar swing h sin α in landing and touchdown, 1/s (0 = paper)")] = 0.0
    swing_lead: Annotated[float, Meta(ge=0.0, description="τ_s: lead of the swing-damping term on the swing rate (≈ the UAVs' velocity lag), s")] = 0.0
    swing_washout: Annotated[float, Meta(ge=0.0, description="τ_w: washout (high-pass) time constant of the swing-damping term, s (0 = none)")] = 0.0
    # -- landing guard (controller/landing.py, issue 14): funnel, descent bound, go-around ------
    #: the funnel, the descent-rate bound and the go-around of :mod:`barlift.controller.landing`
    #: (false: the bar-height reference is the paper's z_m, which a high switch drives down at
    #: more than 1 m/s)
    funnel: bool = True
    clearance: Annotated[float, Meta(gt=0.0, description="h_c: the bar comes below h_r + h_c only when aligned, m")] = 0.5
    touchdown_yaw: Annotated[float, Meta(gt=0.0, description="aligned: bar yaw within this of the robots' line, rad")] = 0.15
    touchdown_swing: Annotated[float, Meta(gt=0.0, description="aligned: swing amplitude below this, m")] = 0.2
    swing_end_velocity: bool = False  # landing guard: the swing also from the bar ends' velocity (controller/landing.py)
    #: off by default: the distance of a bar end from its robot's control point mixes the along-
    #: track play of the platform (0.25 m half-length) with the across-track one (0.2 m); with
    #: the quadrotors the robots' spacing drifts to ≈ 2.3 m (ends 0.15–0.19 m along-track from
    #: the control points, still on the platforms) and 0.15 m never let the bar down
    touchdown_end: Annotated[float, Meta(ge=0.0, description="aligned: each bar end within this of its robot's control point, m (0 = off)")] = 0.0
    #: the platform-edge test of the landing guard (controller/landing.py): the final gate needs
    #: both bar ends at least platform_margin inside their platforms ([ugv] platform_size, the
    #: robots' headings), and an end nearer its edge than that (or beyond it) at or below the
    #: tops' level aborts the final descent (go-around). Reason: robustness-xcell v0165 and v0191, a
    #: bar end slid 0.2 m across its platform during touchdown, over its edge, and its UAV let it
    #: down into the robot's body while the centre stayed within the 25 cm abort. False: off.
    platform_edge: bool = True
    platform_margin: Annotated[float, Meta(ge=0.0, description="platform-edge test: a bar end nearer its platform's edge than this, m")] = 0.03
    funnel_slope: Annotated[float, Meta(ge=0.0, description="s: funnel height per metre of misplacement of a bar end, m/m")] = 1.0
    max_descent_rate: Annotated[float, Meta(gt=0.0, description="the bar-height reference descends at most this fast, m/s")] = 0.3
    final_descent_rate: Annotated[float, Meta(gt=0.0, description="slowest descent toward the funnel floor, m/s")] = 0.05
    funnel_tau: Annotated[float, Meta(ge=0.0, description="descent speed ≤ (distance to the funnel floor)/τ, s (0 = off)")] = 2.0
    #: below the clearance (the final descent, and the touchdown ramp until a bar end touches),
    #: the reference descends only while the bar is aligned within the touchdown tolerances and
    #: holds its height otherwise (landing.py): the bar freezes on the platforms where it first
    #: touches them, and in the campaign the x-y error still changed by 4–6 cm over the last
    #: 10 cm of descent (a slow lateral oscillation of the formation over robots on a circle), so
    #: bars accepted 8–10 cm off came to rest 12–14 cm off. False: the descent goes on whatever
    #: the alignment below the clearance (only the go-around thresholds watch it).
    final_gate: bool = True
    #: final gate: below the clearance the descent speed is ≤ (height above the platform tops)/τ
    #: (≥ final_descent_rate): from 0.5 m the bar touches at 0.05 m/s ≈ 3 s later (at 0.3 m/s
    #: before, 1.7 s), and the paper's harness run still settles before 175 s with a 5 cm
    #: touchdown tolerance (it did not with funnel_tau's 2 s).
    final_tau: Annotated[float, Meta(gt=0.0, description="final gate: descent speed ≤ (height above the platforms)/τ, s")] = 1.0
    #: a margin inside touchdown_xy for the final gate (the drift the vehicles' ≈ 0.8 s lag lets
    #: through, ≈ 5 cm/s × 0.8 s near the platforms in the campaign's turbulence). 0 by default:
    #: 4 cm scored the same 20/25 as 0 over robustness-xcell's first 25 variants (fewer
    #: placement failures, more landings that ran out of time), and with a tight touchdown_xy
    #: (5 cm) it leaves 1 cm that the x-y rows' 0.19/s do not reach before the run's end.
    final_gate_margin: Annotated[float, Meta(ge=0.0, description="final gate: descend only within touchdown_xy less this, m")] = 0.0
    #: final gate: while the gate is closed (misaligned) and no carry has begun, the reference
    #: does not merely stop but climbs back (climb_rate) to at least h_r + final_hover above the
    #: platform tops, and a bar end that touches its platform while the bar is misaligned does not
    #: start the carry (touchdown_carry): the bar is lifted off again. Reason: a reference frozen a
    #: few centimetres above the platforms is not a height the bar keeps — the vehicles' heave
    #: tracking near the platforms is ±5–10 cm (X-Cell), so a bar held 6 cm up touched anyway and
    #: came to rest where it was (robustness-xcell v0002: gate closed at 10 cm off, reference
    #: 6 cm above the tops, contact 15 cm off, settled 17.7 cm off). 0.15 m is above that heave
    #: band and below touchdown_height + the tracking band (the bar stays in the touchdown stage
    #: and descends again, at final_tau's pace, once aligned). 0 = the reference holds its height
    #: (the earlier final gate).
    final_hover: Annotated[float, Meta(ge=0.0, description="final gate: a misaligned bar is lifted to at least this above the platforms, m (0 = hold)")] = 0.15
    climb_rate: Annotated[float, Meta(gt=0.0, description="the reference climbs (funnel, go-around) at most this fast, m/s")] = 0.3
    #: 2.5: with touchdown_xy = 0.1 m the final descent is aborted when the bar centre is 0.25 m
    #: off, the half-length of the robots' platforms (0.5 m along the robots' line, along which
    #: the bar lies): beyond it an end can leave its platform. 2.0 aborted the quadrotors'
    #: landing (paper-quad) on a 0.20 m surge at touchdown with both ends still on the platforms.
    go_around_factor: Annotated[float, Meta(ge=1.0, description="final descent aborted beyond this × the touchdown tolerances")] = 2.5
    go_around_height: Annotated[float, Meta(gt=0.0, description="go-around / hold height of the bar above h_r, m")] = 1.0
    #: landing guard: an alignment abort (x-y, yaw, swing) with the bar touchdown_height or more
    #: above the platform tops and no bar end touching goes back to the approach (the funnel's
    #: floor, a "realign" event) instead of a go-around, and the final descent is entered only
    #: aligned. Reason (controller/landing.py): in robustness-xcell's turbulence six of the
    #: fourteen go-arounds of the landings that ended held came 0.26–0.50 m above the tops, at
    #: the 25 cm abort of the bar's x-y wander, spending the bounded retries where a misaligned
    #: bar endangers nothing. False: every abort is a go-around.
    realign: bool = True
    realign_time: Annotated[float, Meta(ge=0.0, description="aligned this long after a go-around before a new approach, s")] = 1.0
    max_go_arounds: Annotated[int, Meta(ge=0, description="go-arounds before the landing is held (outcome incomplete)")] = 3
    platform_timeout: Annotated[float, Meta(gt=0.0, description="a robot state older than this is a lost platform, s")] = 0.5
    #: settled stage: "unload" — each UAV descends while its measured cable force exceeds
    #: ``unload_fraction`` of the bar weight and ``unload_depth`` further, and the UAV distance d
    #: and their midpoint's x-y offset from the robots' midpoint are held at their values at settling (or at the carry's start; the bar's weight stays on the platforms, see
    #: FormationController._unload), and the robots keep the distance and the offset of their
    #: line from the path angle that they settled with (the bar rests across both platforms:
    #: turning their line back to θ* + π or re-spacing them slid it on them); "hold" — the UAVs hold the height they had at settling
    #: (the earlier behaviour: the robots' motion reloads a taut cable).
    settled_mode: Literal["unload", "hold"] = "unload"
    #: touchdown: once a bar end touches its platform, the UAVs fly the settled stage's rigid
    #: formation (their midpoint's x-y offset from the robots' midpoint and d held as they were,
    #: each cable unloaded by its measured force, ``settled_mode = "unload"``: no motion relative
    #: to the robots that a still-loaded cable would drag the bar with — the x-y rows tracking
    #: the robots' midpoint slid a bar that was down but not yet unloaded 4 cm across its
    #: platforms) and the robots hold their spacing and line, instead of
    #: the landing law (20) pressing the bar's height reference down: the bar resting on the
    #: platforms does not follow that reference, the UAVs' descent then spread them (d 4.5 →
    #: 5.4 m), the d row stopped the descent and the cables kept ≈ 6 N each, the ends hovered at
    #: the 40 % threshold for 15 s and the robots' turning slid the bar off (campaign variant
    #: X-Cell v0007). The landing guard still watches the alignment (go-around). False: the
    #: landing law to settling (the earlier behaviour).
    touchdown_carry: bool = True
    #: touchdown: a carry ends when no bar end has touched its platform for this long — the bar
    #: bounced off before it rested — and the landing law takes the bar back (its x-y rows on
    #: the bar, the final gate), a new carry beginning at the next contact. Reason: at contact the
    #: cable load drops and the X-Cells climb on their excess thrust (≈ 8 N over a vertical
    #: velocity loop of ≈ 13 N per m/s) before their integrators and load observers take it; in
    #: robustness-xcell's turbulence the bar lifted off for 1.5–2 s and, with the UAVs held rigid
    #: over the robots, swung 0.1–0.2 m across the platforms before it came down again (v0133
    #: touched 4.5 cm off and rested 13 cm off; v0165 and v0191 went over the edge). 0.3 s is one
    #: period of the bounce of the stiff cables (≈ 20 rad/s) and ≈ 2–5 cm of that drift. 0 = a
    #: carry lasts to settling or a go-around.
    carry_liftoff: Annotated[float, Meta(ge=0.0, description="touchdown: a carry ends after no bar-end contact for this long, s (0 = off)")] = 0.3
    #: τ of a rate-disturbance observer on the x-y rows of the landing law (s, 0 = off): the
    #: part of the UAV midpoint's measured x-y velocity that the lagged commands do not explain
    #: (the d-rate observer's construction and its nominal lag controller.d_observer_lag,
    #: controller/disturbance.py, per axis), subtracted from the x-y rows' rates. The x-y rows'
    #: slope (≈ 0.19/s, bounded by the swing, see swing_damping) turns a rate error δ of the
    #: vehicles into an offset δ/0.19: in 8 m/s wind with σ = 1 m/s the bar wandered 0.5–1.6 m
    #: from the robots' midpoint (median 1.24 m over the landing; 0.56 m with the observer) and
    #: never came within the 10 cm the final gate needs. Off by default: over the first 25
    #: variants of robustness-xcell it scored 17 successes against 20 without it (placement
    #: 11–18 cm in four variants that landed within 10 cm without it), and it did not make the
    #: 8 m/s robustness-ci variants land (tests/test_landing_guard.py shows what it does take out).
    xy_observer_tau: Annotated[float, Meta(ge=0.0, description="τ: filter of the landing x-y rate disturbance estimate, s (0 = off)")] = 0.0
    #: the robots' line reference in landing and touchdown (until a carry begins): "bar" — the
    #: paper's law (20), γ_m tracks the bar's yaw (and its filtered rate); "path" — θ* (+π with
    #: keep_order) and θ̇*, the reference that the bar's yaw row of (20) already tracks. Reason:
    #: with "bar" two loops chase the same relative angle in series, the robots' line after the
    #: bar's yaw and the bar's yaw after θ*; with the identified robots (lag θ2/θ6 ≈ 0.23 s, the
    #: line's turn rate bounded by robot_turn_bound) they oscillated against each other:
    #: robustness-xcell v0000 after a go-around, robots' spacing 2.25–2.44 m, bar yaw − robots'
    #: line ± 0.17 rad, period ≈ 5 s, the bar's x-y error ± 0.2 m for the 57 s to the run's end;
    #: with "path" the same variant settled at 122 s, 1–6 cm off. Both references meet at
    #: θ* + π once aligned; the final gate still needs the bar's yaw within touchdown_yaw of the
    #: robots' actual line.
    robot_line: Literal["bar", "path"] = "path"
    #: τ_b (s, 0 = off: the paper's rows, on the measured bar centre) of the complementary
    #: estimate of the bar centre that the landing x-y rows feed back: x̂ = x_s − LP_τb(x_s − x_ℓ),
    #: x_s the UAVs' midpoint (the suspension), x_ℓ the measured bar centre — the bar's own
    #: position below 1/τ_b, the suspension's motion above it. Reason: the bar lags the
    #: suspension through its pendulum (ω0 = √(g/h) ≈ 1.6 rad/s), so rows on x_ℓ are bounded to
    #: a slope ≈ 0.19/s (see swing_damping), and a rate error δ of the vehicles becomes an offset
    #: ≈ δ/0.19 (near the platforms the X-Cells fly ± 0.1 m/s off their commands in turbulence:
    #: placements 10–18 cm off in robustness-xcell). Through x̂ the rows see the suspension
    #: directly, behind only the vehicles' own velocity lag τ_v (≈ 0.8 s, both vehicles'
    #: reference models): s(1 + τ_v s) + k has ζ = 1/(2√(k τ_v)) ≈ 0.8 at k = xy_blend_gain =
    #: 0.5/s; the bar's offset under the suspension (its drag in the wind, the formation's
    #: geometry) enters through the low-pass, where it is quasi-static, and the swing passes it
    #: attenuated by 1/√(1 + (ω0 τ_b)²) ≈ 0.16 at τ_b = 4 s (damped by swing_damping). In steady
    #: state x̂ = x_ℓ: the bar, not the suspension, ends over the robots. None (the default): the
    #: vehicles' own value (the controller node: :func:`blend_default`) — 4 s for X-Cells flown by
    #: barlift's adaptation stage, off for the quadrotors, the kinematic UAVs and vehicles flown
    #: by another autopilot (ArduPilot: its velocity loop is not the lag the slope is derived for). Measured on the quadrotors (robustness-quad's
    #: first 25 variants) it turned four successes into failures (placements 7.5, 7.5, 6.1 cm →
    #: 30, 10.1, 10.8 cm and a landing that did not settle): the rows on the quadrotors'
    #: suspension with its 0.5/s slope did not hold their bar as the X-Cells' (whose own
    #: response is the 0.8 s lag the slope is derived for); the mechanism is not identified yet.
    #: (Measured before the quads' horizontal load observer and measured cable moment, with
    #: which they follow their commands within ≈ 0.05 m/s; not re-measured on the family since.)
    xy_blend_tau: Annotated[float, Meta(ge=0.0, description="τ_b: low-pass of the bar's offset under the suspension in the landing x-y rows, s (0 = off; unset: the vehicles' own, 4 s X-Cell, 0 otherwise)")] | None = None
    xy_blend_gain: Annotated[float, Meta(gt=0.0, description="slope of the landing x-y rows on the complementary bar estimate, 1/s (saturation k_lx,1 / k_ly,1)")] = 0.5
    unload_fraction: Annotated[float, Meta(gt=0.0, lt=0.5, description="settled: cable force target, share of the bar weight")] = 0.05
    unload_depth: Annotated[float, Meta(ge=0.0, description="settled: the UAVs go on this far below where their cable went slack, m")] = 0.3
    unload_rate: Annotated[float, Meta(gt=0.0, description="settled: UAV descent rate while unloading, m/s")] = 0.1
    settle_break_time: Annotated[float, Meta(gt=0.0, description="settled: a contact below the share this long breaks the settle, s")] = 0.1


#: landing.xy_blend_tau (s) of each vehicle model when the scenario leaves it unset (LandingParams)
BLEND_TAU = {"xcell": 4.0, "quad": 0.0, "kinematic": 0.0}


def blend_default(L: LandingParams, models) -> LandingParams:
    """``L`` with ``xy_blend_tau`` set: as given, or (None) the vehicles' own (``BLEND_TAU``;
    0 unless every vehicle in ``models`` (UAV model names) has a non-zero one: the smallest)."""
    if L.xy_blend_tau is not None:
        return L
    taus = [BLEND_TAU.get(m, 0.0) for m in models] or [0.0]
    return msgspec.structs.replace(L, xy_blend_tau=min(taus))


def _law(p: ControllerParams, L: LandingParams) -> tuple[ControllerParams, LandingParams]:
    """The parameters in effect: as given (``controller.law = "family"``) or, for "paper", with
    every term beyond the paper's law off (:meth:`ControllerParams.literal`; landing: no swing
    damping, no landing guard, the UAVs holding their height once settled)."""
    if p.law != "paper":
        return p, L
    return p.literal(), msgspec.structs.replace(L, swing_damping=0.0, swing_lead=0.0, swing_washout=0.0,
                                                funnel=False, settled_mode="hold", robot_turn_bound=False,
                                                touchdown_carry=False, xy_observer_tau=0.0, final_hover=0.0,
                                                robot_line="bar", xy_blend_tau=0.0, platform_edge=False,
                                                carry_liftoff=0.0, realign=False)


# ----------------------------------------------------------------------------------------------
@dataclass
class Measurement:
    """One controller input sample (world ENU, SI). Optional parts may be None.

    t: s. q: (8,) [ξ1, ψ1, ξ2, ψ2] UAV g.c. positions (m) and yaws (rad).
    Bar (``payload/state``): bar_center (3,), bar_ends (2, 3) m, bar_yaw, bar_pitch rad, alpha,
    alpha_dot (rad, rad/s), forces (2,) ‖F_i‖ N, contact (2,) bool, contact_force (2,) N.
    bar_end_velocities (2, 3) m/s and q_dot (8,) [UAV velocities m/s, yaw rates rad/s]: the
    rate of the anti-sway offset (``controller.sway_lead``; without them the lead is off).
    Robots: qm (4,) control points m, qm_dot (4,) m/s, qm_age (s) age of the older robot
    state (the landing guard's lost-platform test), qm_heading (2,) rad their headings (the
    guard's platform-edge test). Obstacles: (N, 3) m, (N, 3) m/s.
    """

    t: float
    q: np.ndarray
    bar_center: np.ndarray | None = None
    bar_ends: np.ndarray | None = None
    bar_yaw: float | None = None
    bar_pitch: float | None = None
    alpha: float = 0.0
    alpha_dot: float = 0.0
    bar_end_velocities: np.ndarray | None = None
    q_dot: np.ndarray | None = None
    forces: np.ndarray | None = None
    contact: tuple[bool, bool] | None = None
    contact_force: tuple[float, float] | None = None
    qm: np.ndarray | None = None
    qm_dot: np.ndarray | None = None
    qm_age: float = 0.0
    qm_heading: np.ndarray | None = None
    obstacles: np.ndarray | None = None
    obstacle_velocities: np.ndarray | None = None


@dataclass
class Output:
    """Controller output: v_c (8,) [m/s, rad/s], v_mc (4,) m/s or None, status dict (fields of
    :class:`barlift.bus.messages.ControllerStatus` minus t, k), events [(kind, detail)], and
    diagnostics (Jacobians, contributions) for tests and the harness."""

    v_c: np.ndarray
    v_mc: np.ndarray | None
    status: dict
    events: list[tuple[str, str]] = field(default_factory=list)
    diag: dict = field(default_factory=dict)


class LowPass:
    """First-order low-pass y' = (x − y)/τ, exact discretisation; starts at the first sample.
    x: a float (y is then a float) or an array."""

    def __init__(self, tau: float):
        self.tau = tau
        self.y = None

    def update(self, x, dt: float):
        if not isinstance(x, float):
            x = np.asarray(x, float)
        if self.y is None or dt <= 0.0:
            if self.y is None:
                self.y = x if isinstance(x, float) else x.copy()
        else:
            step = _lowpass_step if isinstance(x, float) else _nb_lowpass_step
            self.y = step(self.y, x, 1.0 - math.exp(-dt / self.tau))
        return self.y

    def reset(self):
        self.y = None


class FilteredRate:
    """Low-pass-filtered finite difference of a scalar (angles: difference wrapped to (−π, π])."""

    def __init__(self, tau: float, angle: bool = False):
        self.lp = LowPass(tau)
        self.angle = angle
        self.prev = None
        self.value = 0.0

    def update(self, x: float, dt: float) -> float:
        if self.prev is not None and dt > 0.0:
            dx = x - self.prev
            if self.angle:
                dx = tk.wrap_2pi(dx)
            self.value = float(self.lp.update(float(dx / dt), dt))
        self.prev = x
        return self.value

    def reset(self):
        self.lp.reset()
        self.prev = None
        self.value = 0.0


def _errors(d=0.0, gamma1=0.0, z=0.0, x=0.0, y=0.0, gamma2=0.0, psi1=0.0, psi2=0.0) -> dict:
    return {"d": float(d), "gamma1": float(gamma1), "z": float(z), "x": float(x), "y": float(y),
            "gamma2": float(gamma2), "psi1": float(psi1), "psi2": float(psi2)}


def _lowpass_step(y, x, a):
    """y + a (x − y) (:class:`LowPass`): plain Python for floats, compiled for arrays."""
    return y + a * (x - y)


_nb_lowpass_step = njit(cache=True)(_lowpass_step)


@njit(cache=True)
def _stack_tasks(m1, J_V, J_d, J_g1, J_g2, J_b):
    """Task Jacobians stacked by priority (8 columns): m1 rows of task 1 — [J_V] (m1 = 1),
    [J_V; J_d] (m1 = 2, the d band as a constraint) or none (m1 = 0: landing, settled) — then
    [J_d; J_γ1; J_bz] (task 2), [J_bx; J_by; J_γ2] (task 3), [J_ψ1; J_ψ2] (task 4); J_b (3, 8)
    is the bar g.c. Jacobian J_ℓ (or that of the UAV midpoint, settled)."""
    J = np.zeros((m1 + 8, 8))
    if m1 >= 1:
        J[0] = J_V
    if m1 == 2:
        J[1] = J_d
    J[m1] = J_d
    J[m1 + 1] = J_g1
    J[m1 + 2] = J_b[2]
    J[m1 + 3] = J_b[0]
    J[m1 + 4] = J_b[1]
    J[m1 + 5] = J_g2
    J[m1 + 6, 3] = 1.0  # J_ψ1 = e4
    J[m1 + 7, 7] = 1.0  # J_ψ2 = e8
    return J


@njit(cache=True)
def _robot_law(J_dm, J_gm, v_star, th, dm, bar_length, gamma_ref, gamma_ref_dot, gamma_m, K_m1, k_dm1, k_dm2, k_gm1,
               k_gm2, wrap_2):
    """The robots' block of the landing law (20): v_m,c = [J_m; J_dm; J_γm]⁺ b_m with b_m of
    :func:`barlift.controller.nullspace.robot_rhs` (arguments as its compiled ``_robot_rhs``) and
    J_m = ½[I2 I2] (:data:`tasks.J_M`). Returns [v_m,c (4), wrapped γ_ref − γ_m] (5,)."""
    b, e = ns._robot_rhs(v_star, th, dm, bar_length, gamma_ref, gamma_ref_dot, gamma_m, K_m1, k_dm1, k_dm2, k_gm1,
                         k_gm2, wrap_2)
    J = np.empty((4, 4))
    J[0:2] = tk.J_M
    J[2] = J_dm
    J[3] = J_gm
    out = np.empty(5)
    out[0:4] = ns._solve_block(J, b)
    out[4] = e
    return out


@njit(cache=True)
def _sway_gain(q, e, lB, lC, attach_offset, lam, d, gamma2, J_d, J_gamma1, J_gamma2, rate, ev, qd, c, lead):
    """c_j (s_j + τ_s ṡ_j) of the anti-sway term (the lead on the lateral, longitudinal and yaw
    parts, when the rate is known), s the measured bar's offset from its static hang
    (:func:`barlift.controller.tasks.sway_offset`; same arguments), c (5,) the gains, lead τ_s.
    Returns [c·(s + τ_s ṡ) (5), e⊥ (3), e∥ (3)] (11,)."""
    s, s_dot, e_perp, e_par, _ = tk._sway_offset(q, e, lB, lC, attach_offset, lam, d, gamma2, J_d, J_gamma1,
                                                 J_gamma2, rate, ev, qd)
    x = s.copy()
    if rate and lead > 0.0:
        x[0] += lead * s_dot[0]
        x[1] += lead * s_dot[1]
        x[3] += lead * s_dot[3]
    out = np.empty(11)
    out[0:5] = c * x
    out[5:8] = e_perp
    out[8:11] = e_par
    return out


@njit(cache=True)
def _rate_bound(state, ref, ref_dot, dt, w_max):
    """A rate-limited copy of the line angle ``ref`` (rad, modulo π: the bar's line; its rate
    ``ref_dot`` rad/s): the value moves toward ``ref`` the short way modulo π by at most
    ``w_max``·``dt`` per call and is ``ref`` itself whenever within reach; ``state`` (1,) holds
    it between calls (NaN: none yet, start at ``ref``). A tangent that turns back through a
    near-stop (by ≈ π) is then a small turn of the line, as the γ2 row's error (modulo π) sees
    it. Returns (value rad, rate rad/s): ``ref_dot`` clipped to ±``w_max`` when the value is
    ``ref``, ±``w_max`` while it catches up. (controller.gamma2_rate_max)"""
    if math.isnan(state[0]):
        state[0] = ref
    step = tk.nb_wrap_pi(ref - state[0])
    if abs(step) <= w_max * dt:
        state[0] = ref
        return ref, min(max(ref_dot, -w_max), w_max)
    w = w_max if step > 0.0 else -w_max
    state[0] = tk.nb_wrap_2pi(state[0] + w * dt)
    return state[0], w


@njit(cache=True)
def _nav_core(D, sp, vhat, psi_prev, half, q, xl, bar_yaw, d, Jm, X, J_V, V, A_V, g1_t, g1_dot_star, sway, has_sway,
              K, band, solve, d_ff, g2_state, dt, g2_rate_max):
    """The navigation stage (paper Section 4.1, NOTES §5) in one call: the references of
    :func:`_uav_refs` (D, sp, vhat, psi_prev, half as there), the task errors d̃ (13), z̃_ℓ, x̃_ℓ,
    ỹ_ℓ (measured bar centre xl), γ̃2 (measured bar yaw, modulo π), ψ̃_i (modulo 2π) and γ̃1
    (given, with γ̇1*), the right-hand sides

        b1 = −k_V V − A_V                                                        (11)
        b2 = [k_d1 tanh(k_d2 d̃); γ̇1* + γ̃1; ż_ℓ* + k_ℓz1 tanh(k_ℓz2 z̃_ℓ) − A_ℓz]        (15)
        b3 = [ẋ_ℓ* + k_ℓx1 tanh(k_ℓx2 x̃_ℓ) − A_ℓx; ẏ_ℓ* + k_ℓy1 tanh(k_ℓy2 ỹ_ℓ) − A_ℓy;
              γ̇2* + k_γ2,1 tanh(k_γ2,2 γ̃2)]                                       (17)
        b4 = [ψ̇_i* + k_ψi,1 tanh(k_ψi,2 ψ̃_i)]_i                                     (18)

    with the d-rate disturbance feed-forward d_ff (m/s, :mod:`barlift.controller.disturbance`) added
    to the d row, the anti-sway term sway (5,) [x, y, z, γ2, γ1] added to the bar rows when has_sway
    (not to the γ1 row: that one distributes the weight), the d row also in priority 1 when
    band (``d_band = "constraint"``) and d̃ ≠ 0, the stacked Jacobian (:func:`_stack_tasks`) and,
    when solve, the law (19) with the paper's projectors (nullspace ``_paper``). Jm (12, 8) and
    X (4, 3) are the Jacobians and bar points of :func:`_model` (J_d, J_γ1, J_γ2, J_ℓ; A_ℓ = X[3]).
    K: [k_V, k_d (2), k_ℓz (2), k_ℓx (2), k_ℓy (2), k_γ2 (2), k_ψ1 (2), k_ψ2 (2), d band (2)].
    Returns (J (m, 8), b (m,), contributions (4, 8), task velocities (4, 8), out (29,)) with
    out = [v_c (8), d̃, γ̃1, z̃_ℓ, x̃_ℓ, ỹ_ℓ, γ̃2, ψ̃1, ψ̃2, the 12 values of :func:`_uav_refs`, m1]
    (m1 = rows of task 1; v_c, contributions and task velocities zero without solve).
    With g2_rate_max > 0 (rad/s) γ2* and γ̇2* are those of :func:`_rate_bound` (state g2_state
    (1,), step dt s), in the γ2 row and in out."""
    refs = _uav_refs(D, sp, vhat, psi_prev, half)
    if g2_rate_max > 0.0:
        refs[0], refs[1] = _rate_bound(g2_state, refs[0], refs[1], dt, g2_rate_max)
    g2s_dot = refs[1]
    d_t = ns.nb_d_band_error(d, K[15], K[16])
    ex, ey, ez = D[0, 0] - xl[0], D[0, 1] - xl[1], D[0, 2] - xl[2]
    g2_t = tk.nb_wrap_pi(refs[0] - bar_yaw)
    psi_t1 = tk.nb_wrap_2pi(refs[2] - q[3])
    psi_t2 = tk.nb_wrap_2pi(refs[3] - q[7])
    m1 = 2 if band and d_t != 0.0 else 1
    b = np.empty(m1 + 8)
    b[0] = ns.nb_rhs_avoidance(V, A_V, K[0])[0]
    r = m1
    b[r] = K[1] * math.tanh(K[2] * d_t) + d_ff
    if m1 == 2:  # the d row joins priority 1
        b[1] = b[r]
    b[r + 1] = g1_dot_star + g1_t
    b[r + 2] = D[1, 2] + K[3] * math.tanh(K[4] * ez) - X[3, 2]
    b[r + 3] = D[1, 0] + K[5] * math.tanh(K[6] * ex) - X[3, 0]
    b[r + 4] = D[1, 1] + K[7] * math.tanh(K[8] * ey) - X[3, 1]
    b[r + 5] = g2s_dot + K[9] * math.tanh(K[10] * g2_t)
    b[r + 6] = refs[4] + K[11] * math.tanh(K[12] * psi_t1)
    b[r + 7] = refs[5] + K[13] * math.tanh(K[14] * psi_t2)
    if has_sway:
        b[r + 2] += sway[2]
        b[r + 3] += sway[0]
        b[r + 4] += sway[1]
        b[r + 5] += sway[3]
    J = _stack_tasks(m1, J_V, Jm[0], Jm[1], Jm[2], Jm[9:12])
    out = np.zeros(29)
    if solve:
        contrib, vk, v = ns._paper(J, b, np.array([0, m1, m1 + 3, m1 + 6, m1 + 8]))
        out[0:8] = v
    else:
        contrib, vk = np.zeros((4, 8)), np.zeros((4, 8))
    out[8], out[9], out[10], out[11] = d_t, g1_t, ez, ex
    out[12], out[13], out[14], out[15] = ey, g2_t, psi_t1, psi_t2
    out[16:28] = refs
    out[28] = m1
    return J, b, contrib, vk, out


@njit(cache=True)
def _uav_refs(D, sp, vhat, psi_prev, half):
    """UAV and bar-yaw references of the navigation stage from the bar trajectory D (4, 3) (rows
    ξ_ℓ*, ξ̇_ℓ*, ξ̈_ℓ*, ξ⃛_ℓ*) with sp = ‖ẋy_ℓ*‖ and half = d/2: ξ_i* = ξ_ℓ* ± (d/2)v̂,
    ψ_i* = atan2(ẏ_i*, ẋ_i*), γ2* = atan2(ẏ_ℓ*, ẋ_ℓ*) and their rates. Below 1e-6 m/s the last
    heading v̂ (vhat (2,), updated in place) is held, and ψ_i* holds psi_prev[i] (NaN: none yet;
    updated in place). Returns [γ2*, γ̇2*, ψ1*, ψ2*, ψ̇1*, ψ̇2*, ξ1* (3), ξ2* (3)] (12,)."""
    vxy = np.array([D[1, 0], D[1, 1]])
    axy = np.array([D[2, 0], D[2, 1]])
    jxy = np.array([D[3, 0], D[3, 1]])
    if sp > 1e-6:
        u = vxy / sp
        ua = np.dot(u, axy)
        ud = (axy - u * ua) / sp
        udd = (jxy - ud * ua - u * (np.dot(ud, axy) + np.dot(u, jxy))) / sp - ud * ua / sp
        vhat[0], vhat[1] = u[0], u[1]
        g2s = math.atan2(vxy[1], vxy[0])
        g2s_dot = (vxy[0] * axy[1] - vxy[1] * axy[0]) / (sp * sp)
    else:
        u, ud, udd = vhat.copy(), np.zeros(2), np.zeros(2)
        g2s, g2s_dot = math.atan2(u[1], u[0]), 0.0
    out = np.empty(12)
    out[0], out[1] = g2s, g2s_dot
    for i in range(2):
        c = (1.0 if i == 0 else -1.0) * half
        out[6 + 3 * i] = D[0, 0] + c * u[0]
        out[7 + 3 * i] = D[0, 1] + c * u[1]
        out[8 + 3 * i] = D[0, 2]
        vi = vxy + c * ud
        ai = axy + c * udd
        n2 = np.dot(vi, vi)
        if n2 > 1e-12:
            ps = math.atan2(vi[1], vi[0])
            pd = (vi[0] * ai[1] - vi[1] * ai[0]) / n2
        else:
            ps = g2s if math.isnan(psi_prev[i]) else psi_prev[i]
            pd = 0.0
        psi_prev[i] = ps
        out[2 + i], out[4 + i] = ps, pd
    return out


@njit(cache=True)
def _model(q, alpha, alpha_dot, lB, lC, attach_offset, lam, exact, P, a, n, expo_far, xl, has_xl, qm, qm_dot, robots,
           rate_m, h_r, sway, e, ev, qd, rate, c, lead):
    """The task variables of one step in one call: the formation and the bar model of eqs.
    (4)–(7) (:func:`barlift.controller.tasks.formation_bar`; q, α, α̇, geometry, exact), the
    offsets of the potential (8) (tasks ``_potential_offsets``: obstacles P (N, 3), a, n, cut-off
    exponent), when robots the robots' formation with the midpoint velocity
    (:func:`barlift.controller.tasks.robots_with_rate`: qm, qm_dot, rate_m) and the switch
    distance d_r and touchdown x-y error (:func:`_landing_distance`, bar centre xl, the model's
    ξ_ℓ without has_xl, h_r), and when sway the anti-sway gain (:func:`_sway_gain`: e, ev, qd,
    rate, c, lead). Returns (J (12, 8) = [J_d; J_γ1; J_γ2; J_ℓ1; J_ℓ2; J_ℓ], X (4, 3) = [ξ_ℓ1;
    ξ_ℓ2; ξ_ℓ; A_ℓ], r (N, 3), exponents (N,), v (35,) = [d, γ1, γ2, h, far (0/1), ξ_c (3),
    robots (12: ξ_m, J_dm, J_γm, ξ̇_m), d_m, γ_m, d_r, x-y error, sway gain (11)])."""
    d, g1, g2, Jf, X, Jb, h = tk._formation_bar(q, alpha, alpha_dot, lB, lC, attach_offset, lam, exact)
    xi_c, r, expo, far = tk._potential_offsets(q, X[2], P, a, n, expo_far)
    J = np.empty((12, 8))
    J[0:3] = Jf
    J[3:6] = Jb[0]
    J[6:9] = Jb[1]
    J[9:12] = Jb[2]
    v = np.zeros(35)
    v[0], v[1], v[2], v[3], v[4] = d, g1, g2, h, 1.0 if far else 0.0
    v[5:8] = xi_c
    if robots:
        rob, dm, gm = tk._robots(qm, qm_dot, rate_m)
        v[8:20] = rob
        v[20], v[21] = dm, gm
        v[22], v[23] = _landing_distance(xl if has_xl else X[2], rob[0:2], h_r)
    if sway:
        v[24:35] = _sway_gain(q, e, lB, lC, attach_offset, lam, d, g2, Jf[0], Jf[1], Jf[2], rate, ev, qd, c, lead)
    return J, X, r, expo, v


@njit(cache=True)
def _landing_distance(xl, xi_m, h_r):
    """(‖ξ_ℓ − [ξ_m; h_r]‖, ‖xy_ℓ − ξ_m‖) (m): the switch distance d_r and the touchdown x-y error."""
    e = np.array([xl[0] - xi_m[0], xl[1] - xi_m[1], xl[2] - h_r])
    exy = np.array([xl[0] - xi_m[0], xl[1] - xi_m[1]])
    return math.sqrt(np.dot(e, e)), math.sqrt(np.dot(exy, exy))


class FormationController:
    """The null-space formation controller with its stage supervisor (pure: no bus, no clock).

    ``FormationController(params, landing, path, geometry, bar_weight, robot_turn, platform)``; then
    ``update(measurement, dt) -> Output`` once per period. ``path`` is the robots' planar path
    (``scenario.ugv.path``), ``geometry`` a :class:`barlift.controller.tasks.Geometry`,
    ``bar_weight`` = m_B g (N, for the settled test), ``robot_turn`` the robots' (a m, ω_max
    rad/s) for ``landing.robot_turn_bound`` (None: no bound), ``platform`` the robots' platform
    (length, width) m for ``landing.platform_edge`` (None: the test off).
    """

    def __init__(
        self,
        params: ControllerParams | None = None,
        landing: LandingParams | None = None,
        path: PlanarPathParams | None = None,
        geometry: tk.Geometry | None = None,
        bar_weight: float = 4.75 * 9.7917,
        robot_turn: tuple[float, float] | None = None,
        platform: tuple[float, float] | None = None,
    ):
        self.p, self.L = _law(params or ControllerParams(), landing or LandingParams())
        #: the robots' (control-point offset a m, yaw-rate limit ω_max rad/s), or None (unlimited)
        self.robot_turn = robot_turn
        self.geom = geometry or tk.Geometry(lam=self.p.lam)
        self.traj = BarTrajectory(self.p.trajectory)
        #: mission start (run time, s): the trajectory and the weight schedule run on t − t0
        #: (0; the pre-flight gate of vehicles flown through links sets it, controller/preflight.py)
        self.t0 = 0.0
        self.rdv = RendezvousReference(self.p.rendezvous)
        self._t_end = trajectory_end(self.p.trajectory)
        self._clipped = False  # a reference was clipped at the floor (the event is raised once)
        self.d_obs = DRateObserver(self.p.d_observer_lag, self.p.d_observer_tau or 1.0)
        self._v_prev: np.ndarray | None = None  # the last navigation command (for the d-rate observer)
        #: x-y rate observers of the landing rows (LandingParams.xy_observer_tau) and the last landing command
        self.xy_blend = LowPass(self.L.xy_blend_tau or 1.0)  # x_mid − x_bar, low-passed (xy_blend_tau)
        self.xy_obs = [DRateObserver(self.p.d_observer_lag, self.L.xy_observer_tau or 1.0) for _ in range(2)]
        self._v_land: np.ndarray | None = None
        self.path = PlanarPath(path or PlanarPathParams())
        self.sup = Supervisor(self.L, bar_weight)
        self.forces_lp = LowPass(self.p.force_tau)
        self.zm_rate = FilteredRate(self.p.ff_tau)
        self.bar_yaw_rate = FilteredRate(self.p.ff_tau, angle=True)
        self.g1_rate = FilteredRate(self.p.ff_tau)
        self.swing_lp = LowPass(self.L.swing_washout or 1.0)  # washout of the landing swing damping
        self.sway_lp = LowPass(self.p.sway_washout or 1.0)  # washout of the anti-sway term
        self._sway_free = True  # the bar hangs free (no contact yet): the anti-sway term acts
        self.t_prev: float | None = None
        self._vhat = np.array([math.cos(self.p.trajectory.heading), math.sin(self.p.trajectory.heading)])
        self._psi_prev = np.full(2, np.nan)  # last UAV yaw references (NaN: none yet)
        self._g2_ref = np.full(1, np.nan)  # the rate-bounded bar-yaw reference (gamma2_rate_max)
        self._z_td: float | None = None  # the touchdown ramp's reference (m)
        self._hold: dict | None = None
        self._gate_open = True  # the landing guard's final gate at the last step (LandingParams.final_hover)
        self.guard = lg.LandingGuard(self.L, self.geom.bar_length, platform=platform)
        self._rp_last: dict | None = None  # the robots' path state at the last step with robots
        self._guard_events: list[tuple[str, str]] = []
        self._zero8 = np.zeros(8)
        self._zero5 = np.zeros(5)
        self._zero4 = np.zeros(4)
        self._zero3 = np.zeros(3)
        self._zero23 = np.zeros((2, 3))
        g = self.geom
        self._geom_f = (float(g.bar_length), float(g.cable_length), float(g.attach_offset), float(g.lam))
        self._J_mid = 0.5 * tk.SUM_POS  # Jacobian of the UAV midpoint (settled)
        self._derive()

    def _derive(self) -> None:
        """The per-step constants of the gains and landing parameters (``self.p``, ``self.L``)."""
        p, L = self.p, self.L
        self.field = tk.FieldParams(n=p.n, a=(p.a_x, p.a_y, p.a_z), varsigma=p.varsigma)
        self.d_ref = 0.5 * (p.d_min + p.d_max)
        self._d_band = (p.d_min + p.d_margin, p.d_max - p.d_margin)
        self._sway_c = np.asarray(p.sway_damping, float)
        self._sway_on = any(p.sway_damping)
        self._field_a = tk._field_scales(self.field.a)
        self._expo_far = tk.potential_cutoff(self.field)
        # gains of the navigation law (_nav_core)
        g = self.geom  # the UAV g.c. hangs h + attachment offset above the bar (nominal d)
        hang = math.sqrt(max(g.cable_length**2 - 0.25 * (self.d_ref - g.bar_length) ** 2, 0.0)) + g.attach_offset
        self._z_floor = floor_height(p.floor, hang)
        self.rdv.p = p.rendezvous
        self._K = np.array([p.k_v, *p.k_d, *p.k_lz, *p.k_lx, *p.k_ly, *p.k_gamma2, *p.k_psi1, *p.k_psi2,
                            *self._d_band], dtype=np.float64)
        self._k_dm, self._k_gm = tuple(map(float, L.k_dm)), tuple(map(float, L.k_gammam))
        if L.robot_turn_bound and self.robot_turn is not None:  # LandingParams.robot_turn_bound
            a, w_max = self.robot_turn
            self._k_gm = (min(self._k_gm[0], 2.0 * a * w_max / float(self.geom.bar_length)), self._k_gm[1])

    def retune(self, params: ControllerParams, landing: LandingParams) -> None:
        """Use new gains and landing parameters from the next :meth:`update` on (live steering),
        keeping the state (stage, filters, references). The model geometry (``lam``, lengths),
        the trajectory and the potential exponent ``n`` are those of the start and must not
        change (the node only lets through fields that keep them)."""
        self.p, self.L = _law(params, landing)
        landing = self.L
        self.sup.landing = landing
        self.guard.L = landing
        self.forces_lp.tau = params.force_tau
        for r in (self.zm_rate, self.bar_yaw_rate, self.g1_rate):
            r.lp.tau = params.ff_tau
        self.swing_lp.tau = landing.swing_washout or 1.0
        self.sway_lp.tau = params.sway_washout or 1.0
        self.d_obs.lag, self.d_obs.tau = self.p.d_observer_lag, self.p.d_observer_tau or 1.0
        for obs in self.xy_obs:
            obs.lag, obs.tau = self.p.d_observer_lag, self.L.xy_observer_tau or 1.0
        self.xy_blend.tau = self.L.xy_blend_tau or 1.0
        self._derive()

    def command_landing(self, t: float) -> list[tuple[str, str]]:
        """Start the landing stage now (a live command), from navigation only; the same resets
        as the supervisor's own switch. Returns the events (none if not in navigation)."""
        ev = self.sup.command_landing(t)
        if ev:
            self.zm_rate.reset()
            self.swing_lp.reset()
        return ev

    @property
    def stage(self) -> str:
        return self.sup.stage

    # ------------------------------------------------------------------------------------------
    def failsafe(self, t: float, reason: str) -> list[tuple[str, str]]:
        """Enter the failsafe stage (latched). Returns the event list."""
        return self.sup.enter_failsafe(t, reason)

    def hold_output(self, t: float, stage: str, q: np.ndarray | None = None) -> Output:
        """Zero velocity commands (hover / hold) with a status for ``stage``."""
        d = g1 = g2 = 0.0
        if q is not None:
            f = tk.formation(q)
            d, g1, g2 = f.d, f.gamma1, f.gamma2
        f_raw = [0.0, 0.0]
        f_fil = [0.0, 0.0] if self.forces_lp.y is None else [float(x) for x in self.forces_lp.y]
        status = dict(
            stage=stage, V=0.0, errors=_errors(), d=d, gamma1=g1, gamma2=g2, rho=self.p.rho(t - self.t0),
            force_raw=f_raw, force_filtered=f_fil, reference=[0.0, 0.0, 0.0],
        )
        return Output(np.zeros(8), np.zeros(4), status)

    # ------------------------------------------------------------------------------------------
    def _nav_refs(self, t: float):
        """Navigation references at t (s): (D (4, 3) of ξ_ℓ*(t), [ξ1*, ξ2*] (lists, m), γ2*, γ̇2*,
        [ψ1*, ψ2*], [ψ̇1*, ψ̇2*]) (:func:`_uav_refs`)."""
        D = self.traj.evaluate(t - self.t0)
        o = _uav_refs(D, math.hypot(D[1, 0], D[1, 1]), self._vhat, self._psi_prev, 0.5 * self.d_ref).tolist()
        return D, [o[6:9], o[9:12]], o[0], o[1], o[2:4], o[4:6]

    def _measure(self, q: np.ndarray, meas: Measurement):
        """Task variables at q (:func:`_model`): (Formation, BarModel, Potential, Robots or None,
        ξ̇_m (2,) or None, (d_r, touchdown x-y error) or None, anti-sway gain (11,) or None — this
        one while the bar hangs free, with a measured bar, ``controller.sway_damping`` on — and
        (J, X) of :func:`_model`, of which the formation and bar model are views)."""
        p, L = self.p, self.L
        if p.jacobian not in ("exact", "printed"):
            raise ValueError(f"controller.jacobian: expected 'exact' or 'printed', got {p.jacobian!r}")
        has_xl, robots = meas.bar_center is not None, meas.qm is not None
        sway = self._sway_on and meas.bar_ends is not None and self._sway_free
        e, rate, ev, qd = (tk.sway_arrays(meas.bar_ends, meas.bar_end_velocities, meas.q_dot) if sway
                           else (self._zero23, False, self._zero23, self._zero8))
        rate_m = robots and meas.qm_dot is not None
        J, X, r, expo, v = _model(
            np.ascontiguousarray(q, dtype=np.float64), float(meas.alpha), float(p.a_l_gain * meas.alpha_dot),
            *self._geom_f, p.jacobian == "exact", tk.obstacle_points(meas.obstacles), self._field_a, p.n,
            self._expo_far, np.ascontiguousarray(meas.bar_center, dtype=np.float64) if has_xl else self._zero3,
            has_xl, np.ascontiguousarray(meas.qm, dtype=np.float64) if robots else self._zero4,
            np.ascontiguousarray(meas.qm_dot, dtype=np.float64) if rate_m else self._zero4, robots, rate_m, L.h_r,
            sway, e, ev, qd, rate, self._sway_c, float(p.sway_lead))
        vl = v.tolist()
        f = tk.Formation(vl[0], vl[1], vl[2], J[0], J[1], J[2])
        bar = tk.BarModel(X[0], X[1], X[2], J[3:6], J[6:9], J[9:12], X[3], vl[3])
        pot = tk.potential_field(v[5:8], r, expo, vl[4] != 0.0, meas.obstacle_velocities, bar, self.field)
        gain = v[24:35] if sway else None
        if not robots:
            return f, bar, pot, None, None, None, gain, (J, X)
        rb = tk.Robots(v[8:10], vl[20], vl[21], tk.J_M, v[10:14], v[14:18])
        return f, bar, pot, rb, v[18:20], (vl[22], vl[23]), gain, (J, X)

    def _robot_path(self, rb: tk.Robots, xi_m_dot: np.ndarray):
        """Closest point, tangent and references of the robots' path (Section 4.2) for the robots'
        formation rb and midpoint velocity ξ̇_m (2,) m/s."""
        xi_m = rb.xi_m
        s, s_dot, D, dtheta = self.path.track(xi_m, xi_m_dot)
        theta = math.atan2(D[1, 1], D[1, 0])
        theta_dot = dtheta * s_dot
        sp = self.path.speed
        v_star = np.array([sp * math.cos(theta), sp * math.sin(theta)])
        return dict(rb=rb, xi_m=xi_m, xi_m_dot=xi_m_dot, s=s, s_dot=s_dot, theta=theta, theta_dot=theta_dot,
                    v_star=v_star, xi_star=D[0])

    def _robot_cmd(self, rp: dict, gamma_ref: float, gamma_ref_dot: float, dm_ref: float | None = None):
        """Robots' commands (4,) m/s of (20) and their errors: midpoint toward the path's point
        ξ*(s), distance toward ``dm_ref`` (m, default ℓB), line angle toward gamma_ref (rad, its
        rate gamma_ref_dot rad/s)."""
        L = self.L
        rb = rp["rb"]
        dm_ref = self.geom.bar_length if dm_ref is None else dm_ref
        th = ns.robot_tanh(L.K_m2, rp["xi_star"], rp["xi_m"])
        o = _robot_law(rb.J_dm, rb.J_gamma_m, rp["v_star"], th, rb.dm, dm_ref, gamma_ref, gamma_ref_dot,
                       rb.gamma_m, L.K_m1, *self._k_dm, *self._k_gm, L.keep_order)
        (xs, ys), (xm, ym) = rp["xi_star"].tolist(), rp["xi_m"].tolist()
        err = dict(xm=xs - xm, ym=ys - ym, dm=dm_ref - rb.dm, gammam=float(o[4]))
        return o[0:4], err

    def _carrying(self, meas: Measurement) -> bool:
        """Touchdown with ``landing.touchdown_carry``: from the first step with a bar end on its
        platform (with ``final_gate`` and ``final_hover``: while the bar is aligned — a misaligned
        bar is lifted off again); a carry, once begun, lasts to settling or a go-around, or with
        ``carry_liftoff`` until no bar end has touched for that long."""
        L = self.L
        if not (L.touchdown_carry and L.settled_mode == "unload"):
            return False
        touching = meas.contact is not None and any(meas.contact)
        if self._hold is not None:
            if touching or L.carry_liftoff <= 0.0:
                self._hold.pop("free_since", None)
                return True
            free = self._hold.setdefault("free_since", float(meas.t))
            if float(meas.t) - free < L.carry_liftoff:
                return True
            self._hold = None  # the bar lifted off before it rested: the landing law again
            return False
        aligned = self._gate_open or not (L.final_gate and L.final_hover > 0.0)
        return aligned and touching

    def _robot_carry(self, rp: dict):
        """Robots' commands while they carry the bar: the distance and the line's offset from the
        path angle that they had when the carry began, held (the bar rests across the two
        platforms; a change of either slides it on them)."""
        rb = rp["rb"]
        if "robots" not in self._hold:
            self._hold["robots"] = (tk.wrap_2pi(rb.gamma_m - self._path_gamma(rp)), rb.dm)
        off, dm0 = self._hold["robots"]
        return self._robot_cmd(rp, self._path_gamma(rp) + off, rp["theta_dot"], dm0)

    def _path_gamma(self, rp: dict) -> float:
        """Robots' relative-orientation reference along the path: θ* (+π with keep_order: robot 1
        ahead, since γ_m points from robot 1 to robot 2)."""
        return rp["theta"] + (math.pi if self.L.keep_order else 0.0)

    # ------------------------------------------------------------------------------------------
    def update(self, meas: Measurement, dt: float) -> Output:
        """One control step at measurement time ``meas.t`` (s); dt (s) = nominal period (the
        filters use the measurement-time difference when it is positive)."""
        p, L = self.p, self.L
        t = float(meas.t)
        fdt = dt if self.t_prev is None or t - self.t_prev <= 0.0 else t - self.t_prev
        self.t_prev = t
        q = np.asarray(meas.q, float)
        if self.sup.stage == FAILSAFE:
            return self.hold_output(t, FAILSAFE, q)
        if meas.contact is not None and any(meas.contact):
            self._sway_free = False  # a bar end touched a platform: no free suspension any more
        f, bar, pot, rb, xi_m_dot, dist, sway_gain, model = self._measure(q, meas)
        # measured bar (NOTES §3); the model bar stands in without payload/state
        xl = bar.xi_l if meas.bar_center is None else np.asarray(meas.bar_center, float)
        bar_yaw = f.gamma2 if meas.bar_yaw is None else float(meas.bar_yaw)
        bar_pitch = f.gamma1 if meas.bar_pitch is None else float(meas.bar_pitch)
        # forces
        if meas.forces is not None:
            f_raw = np.asarray(meas.forces, float)
            f_fil = self.forces_lp.update(f_raw, fdt)
        else:
            f_raw = np.zeros(2)
            f_fil = None
        rho = p.rho(t - self.t0)
        robots = meas.qm is not None
        rp = self._robot_path(rb, xi_m_dot) if robots else None
        if rp is not None:
            self._rp_last = rp
        # supervisor
        events: list[tuple[str, str]] = []
        sx = SupervisorInputs(t=t, V=pot.V, robots=robots)
        if robots:
            rp["d_r"], sx.bar_xy_error = dist
            sx.d_r = rp["d_r"]
            sx.bar_height = float(xl[2] - L.h_r)
            sx.contact = meas.contact
            sx.contact_force = meas.contact_force
        prev_stage = self.sup.stage
        events += self.sup.update(sx)
        D = None
        if self.sup.stage == NAVIGATION:
            D = self.traj.evaluate(t - self.t0)
            why = self._trajectory_ended(t - self.t0, D)
            if why:
                events += self.sup.enter_rendezvous(t, why)
                self._clip(D, NAVIGATION, t, events)  # a descending reference ends at the floor
                self.rdv.start(D)
        stage = self.sup.stage
        bar_yaw_dot = self.bar_yaw_rate.update(bar_yaw, fdt)
        if stage in (LANDING, TOUCHDOWN) and (prev_stage == NAVIGATION or self.guard.z_ref is None):
            self.guard.start(t, float(xl[2]))
        if stage != prev_stage:
            self.zm_rate.reset()
            if stage == LANDING:
                self.swing_lp.reset()
                self.xy_blend.reset()
            if stage == TOUCHDOWN:
                self._z_td = None
        diag = dict(formation=f, bar=bar, potential=pot)
        sway = (self._sway(sway_gain, fdt) if stage in (NAVIGATION, RENDEZVOUS, LANDING, TOUCHDOWN)
                and sway_gain is not None else None)
        if sway is not None:
            diag["sway"] = sway
        vm = None
        rerr: dict = {}
        if stage in (NAVIGATION, RENDEZVOUS):
            D = self._reference(stage, D, rp, fdt, t, events)
            v, status, d2 = self._navigation(t, q, f, model, pot, xl, bar_yaw, f_fil, rho, fdt, sway, D, meas.q_dot)
            diag.update(d2)
            if robots:
                vm, rerr = self._robot_cmd(rp, self._path_gamma(rp), rp["theta_dot"])
        elif stage in (LANDING, TOUCHDOWN) and (rp is not None or self._rp_last is not None):
            lost = rp is None  # no robot states: the last known midpoint, held still (the guard goes around)
            rpl = rp if rp is not None else dict(self._rp_last, xi_m_dot=np.zeros(2), theta_dot=0.0, s_dot=0.0)
            v, status, d2 = self._landing(t, q, f, bar, xl, bar_yaw, bar_pitch, rpl, stage, fdt, meas, sway, lost)
            diag.update(d2)
            events += self._guard_events
            stage = self.sup.stage  # a go-around takes touchdown back to landing
            gdot = bar_yaw_dot if p.gamma2_dot_ff == "filtered" else 0.0
            if stage != TOUCHDOWN:
                self._hold = None  # a go-around ends a carry (LandingParams.touchdown_carry)
            if lost:
                vm, rerr = None, {}
            elif stage == TOUCHDOWN and self._carrying(meas):
                v, status, d2 = self._settled(t, q, f, meas, rp, fdt)
                diag.update(d2)
                vm, rerr = self._robot_carry(rp)
            elif L.robot_line == "path":
                vm, rerr = self._robot_cmd(rp, self._path_gamma(rp), rp["theta_dot"])
            else:
                vm, rerr = self._robot_cmd(rp, bar_yaw, gdot)
        elif stage == SETTLED and rp is not None:
            v, status, d2 = self._settled(t, q, f, meas, rp, fdt)
            diag.update(d2)
            if L.settled_mode == "unload":
                vm, rerr = self._robot_carry(rp)
            else:
                vm, rerr = self._robot_cmd(rp, self._path_gamma(rp), rp["theta_dot"])
        else:  # idle/failsafe handled above; a landing or settled stage that never saw the robots
            out = self.hold_output(t, stage, q)
            out.events = events
            return out
        status["errors"].update({k: float(x) for k, x in rerr.items()})
        status.update(
            stage=stage, V=pot.V, d=f.d, gamma1=f.gamma1, gamma2=f.gamma2, rho=rho,
            force_raw=f_raw.tolist(),
            force_filtered=[0.0, 0.0] if f_fil is None else [float(x) for x in f_fil],
        )
        if robots:
            status["robot_reference"] = rp["xi_star"].tolist()
        if not all(map(math.isfinite, v.tolist())) or (vm is not None and not all(map(math.isfinite, vm.tolist()))):
            events += self.failsafe(t, "non-finite velocity command")
            out = self.hold_output(t, FAILSAFE, q)
            out.events = events
            return out
        return Output(v, vm, status, events, diag)

    # ------------------------------------------------------------------------------------------
    def _sway(self, x: np.ndarray, dt: float) -> np.ndarray:
        """Anti-sway term (5,) [x, y, z m/s; γ2, γ1 rad/s] of the bar rows (``controller.sway_*``):
        c_j·washout(s_j + τ_s ṡ_j) with s the measured bar's offset from its static hang
        (:func:`barlift.controller.tasks.sway_offset`), the lateral and longitudinal parts along
        e⊥ and e∥; x (11,) the gain of :func:`_sway_gain` (dt (s): filter step)."""
        xs = x.tolist()
        if self.p.sway_washout > 0.0:  # high-pass: starts at 0 (the low-pass starts at the first sample)
            y = self.sway_lp.update(x[:5], dt).tolist()
            xs[:5] = [a - b for a, b in zip(xs[:5], y)]
        x0, x1, x2, x3, x4, ep0, ep1, _, ea0, ea1, _ = xs
        return np.array([x0 * ep0 + x1 * ea0, x0 * ep1 + x1 * ea1, x2, x3, x4])

    def _trajectory_ended(self, t: float, D: np.ndarray) -> str:
        """Why the navigation trajectory has ended at mission time t (s) with its reference D (4, 3) — its
        end, the mission time, or a descending reference at the floor — or "" (go on)."""
        r = self.p.rendezvous
        if not r.enabled:
            return ""
        if t >= self._t_end:
            return f"trajectory end {self._t_end:.3f} s"
        if r.mission_time is not None and t >= r.mission_time:
            return f"mission time {r.mission_time:.3f} s"
        if D[0, 2] < self._z_floor and D[1, 2] < 0.0:
            return f"the descending reference reached the floor z = {self._z_floor:.3f} m"
        return ""

    def _reference(self, stage: str, D, rp, dt: float, t: float, events: list) -> np.ndarray:
        """Bar reference D (4, 3) of the navigation law: the trajectory's (navigation, D given) or
        the rendezvous reference (goal: the robots' midpoint at h_r + H, their velocity fed
        forward), clipped at the floor (the first clip raises a ``reference_clipped`` event)."""
        if stage == RENDEZVOUS:
            goal, goal_dot = (rp["xi_m"], rp["xi_m_dot"]) if rp is not None else (None, None)
            D = self.rdv.update(dt, goal, goal_dot, self.L.h_r + self.p.rendezvous.height)
        elif D is None:
            D = self.traj.evaluate(t - self.t0)
        self._clip(D, stage, t, events)
        return D

    def _clip(self, D: np.ndarray, stage: str, t: float, events: list) -> None:
        """Clip the bar reference D (4, 3) at the floor in place; the first clip of the run
        appends a ``reference_clipped`` event to ``events``."""
        z = float(D[0, 2])
        if floor_clip(D, self._z_floor) and not self._clipped:
            self._clipped = True
            events.append(("reference_clipped", f"{stage} bar reference z = {z:.3f} m clipped at the floor "
                           f"{self._z_floor:.3f} m at t={t:.3f} s (controller.floor; reported once)"))

    def _d_feedforward(self, f, q_dot, dt: float) -> float:
        """k_c (d_ref − d) − δ̂ (m/s) added to the d row: the pull to the band's centre
        (``controller.d_centering``) and the disturbance feed-forward (``controller.d_observer_tau``,
        :mod:`barlift.controller.disturbance`) from the measured UAV velocities q_dot (8,) and
        the last navigation command (0 when off or without measured velocities)."""
        ff = self.p.d_centering * (self.d_ref - f.d)
        if self.p.d_observer_tau <= 0.0 or q_dot is None:
            return ff
        J_d = f.J_d
        cmd = float(J_d @ self._v_prev) if self._v_prev is not None else float(J_d @ q_dot)
        return ff - self.d_obs.update(dt, float(J_d @ np.asarray(q_dot, float)), cmd)

    def _navigation(self, t, q, f, model, pot, xl, bar_yaw, f_fil, rho, dt, sway=None, D=None, q_dot=None):
        """Navigation law (19) (:func:`_nav_core`) at t (s) with the measured bar centre xl and yaw,
        tracking the bar reference D (4, 3) (default: the trajectory at t); model = (J, X) of
        :func:`_model` (f and the bar model are views of them); q_dot (8,) the measured UAV
        velocities (the d-rate disturbance feed-forward, :meth:`_d_feedforward`)."""
        p = self.p
        if f_fil is not None:
            g1_t = ns.weight_error(float(f_fil[0]), float(f_fil[1]), rho, p.k_gamma1[0], p.k_gamma1[1])
        else:
            g1_t = 0.0
        g1_dot_star = self.g1_rate.update(f.gamma1 + g1_t, dt) if p.gamma1_dot_ff == "filtered" else 0.0
        if D is None:
            D = self.traj.evaluate(t - self.t0)
        paper = p.projector == "paper"
        d_ff = self._d_feedforward(f, q_dot, dt)
        J, b, contrib, vk, out = _nav_core(
            D, math.hypot(D[1, 0], D[1, 1]), self._vhat, self._psi_prev, 0.5 * self.d_ref, q, xl, bar_yaw, f.d,
            *model, pot.J_V, pot.V, pot.A_V, g1_t, g1_dot_star, self._zero5 if sway is None else sway,
            sway is not None, self._K, p.d_band == "constraint", paper, d_ff, self._g2_ref, dt, p.gamma2_rate_max)
        o = out.tolist()
        r1 = int(o[28])
        r2, r3 = r1 + 3, r1 + 6
        tasks = [(J[:r1], b[:r1]), (J[r1:r2], b[r1:r2]), (J[r2:r3], b[r2:r3]), (J[r3:], b[r3:])]
        if paper:
            res = ns.NavResult(out[0:8], contrib, [vk[0], vk[1], vk[2], vk[3]])
        else:
            res = ns.navigation_law(tasks, p.projector)
        status = dict(
            errors=_errors(*o[8:16]),
            reference=D[0].tolist(),
            reference_velocity=D[1].tolist(),
            uav_reference=[o[22:25], o[25:28]],
        )
        self._v_prev = np.array(res.v, float)
        return res.v, status, dict(tasks=tasks, nav=res, psi_ref=o[18:20], gamma2_ref=o[16], d_feedforward=d_ff)

    def _swing_damping(self, f, bar, meas: Measurement, dt: float) -> np.ndarray:
        """Anti-sway term (2,) m/s of the landing x-y rows: c·h·(sin α + τ_s cos α·α̇)·e⊥, with
        e⊥ = [sin γ2, −cos γ2] the horizontal swing direction of eqs. (4)–(5), washed out with
        τ_w (LandingParams ``swing_*``); dt (s) the filter step."""
        L = self.L
        if L.swing_damping == 0.0:
            return np.zeros(2)
        a, ad = float(meas.alpha), float(meas.alpha_dot)
        sw = L.swing_damping * bar.h * (math.sin(a) + L.swing_lead * math.cos(a) * ad)
        sw = np.array([sw * math.sin(f.gamma2), sw * -math.cos(f.gamma2)])
        if L.swing_washout > 0.0:  # high-pass: starts at 0 (the low-pass starts at the first sample)
            sw = sw - self.swing_lp.update(sw, dt)
        return sw

    def _guard(self, t, xl, bar_yaw, bar, meas, rp, z_m, lost, dt) -> lg.GuardOutput:
        """The landing guard's step (:mod:`barlift.controller.landing`) for the paper's z_m (m);
        its events go to ``self._guard_events``, a go-around takes touchdown back to landing."""
        rb = rp["rb"]
        x = lg.GuardInputs(
            t=t, bar_center=xl.tolist(), bar_yaw=bar_yaw, h_pend=bar.h, alpha=float(meas.alpha),
            alpha_dot=float(meas.alpha_dot), z_m=z_m, robots_mid=None if lost else rp["xi_m"].tolist(),
            robots_yaw=None if lost else rb.gamma_m, robots_vel=None if lost or meas.qm_dot is None else
            meas.qm_dot.tolist(), bar_end_velocities=None if meas.bar_end_velocities is None else
            meas.bar_end_velocities.tolist(), contact=bool(meas.contact is not None and any(meas.contact)),
            robots_age=float(meas.qm_age), bar_ends=None if meas.bar_ends is None else meas.bar_ends.tolist(),
            robots=None if lost or meas.qm is None else meas.qm.tolist(),
            robots_heading=None if lost or meas.qm_heading is None else meas.qm_heading.tolist())
        go = self.guard.update(x, dt)
        self._guard_events = go.events
        if go.phase in (lg.GO_AROUND, lg.HOLD) and self.sup.stage == TOUCHDOWN:
            self.sup.go_around(t)
            self._z_td = None
        return go

    def _xy_rows(self, q, e, xlx: float, xly: float, dt: float):
        """((e_x, (k1, k2)), (e_y, (k1, k2))): the errors (m) and tanh gains of the landing x-y
        rows — the paper's, on the measured bar centre (xlx, xly) m, or with
        ``landing.xy_blend_tau`` on the complementary bar estimate x̂ = x_s − LP(x_s − x_ℓ) at the
        slope ``xy_blend_gain`` (saturation k_lx,1, k_ly,1); q (8,) the UAV states, e the paper's
        errors (m), dt (s) the filter step."""
        p, L = self.p, self.L
        if not L.xy_blend_tau:
            return (e[0], p.k_lx), (e[1], p.k_ly)
        mx, my = 0.5 * (q[0] + q[4]), 0.5 * (q[1] + q[5])
        ox, oy = self.xy_blend.update(np.array([mx - xlx, my - xly]), dt).tolist()
        # x_m − x̂ = e + x_ℓ − x_s + LP(x_s − x_ℓ)
        ex, ey = e[0] + xlx - mx + ox, e[1] + xly - my + oy
        return ((ex, (p.k_lx[0], L.xy_blend_gain / p.k_lx[0])),
                (ey, (p.k_ly[0], L.xy_blend_gain / p.k_ly[0])))

    def _landing(self, t, q, f, bar, xl, bar_yaw, bar_pitch, rp, stage, dt, meas, sway=None, lost=False):
        p, L = self.p, self.L
        (xmx, xmy), (xmdx, xmdy) = rp["xi_m"].tolist(), rp["xi_m_dot"].tolist()
        d_r = rp["d_r"]
        xlx, xly, zl = xl.tolist()
        z_m = max(L.h_r + (zl - L.h_r) / (1.0 + d_r), L.h_r, zl - 1.0)
        self._guard_events = []
        go = None
        if L.funnel:  # the funnel's rate-bounded reference replaces z_m (and its derivative)
            go = self._guard(t, xl, bar_yaw, bar, meas, rp, z_m, lost, dt)
            self._gate_open = bool(go.misalignment.get("gate", True))
            stage = self.sup.stage
            z_m, z_m_dot = go.z_ref, go.z_ref_dot
        else:
            z_m_dot = self.zm_rate.update(z_m, dt) if p.zm_dot_ff == "filtered" else 0.0
        if stage == TOUCHDOWN:
            if self._z_td is None:
                self._z_td = z_m
            floor = L.h_r - L.ramp_depth
            # the ramp (ramp_rate down to the floor); with final_gate it waits while the bar is
            # misaligned and no carry has begun, climbing back to the hover height (final_hover)
            touch = meas.contact is not None and any(meas.contact)
            wait = (go is not None and L.final_gate and not self._gate_open
                    and not (self._carrying(meas) if L.final_hover > 0.0 else touch))
            if wait:
                z_ref = min(self.guard.hover(self._z_td), self._z_td + L.climb_rate * dt)
            else:
                z_ref = max(self._z_td - L.ramp_rate * dt, floor)
            z_ref_dot = (z_ref - self._z_td) / dt if dt > 0.0 else 0.0
            self._z_td = z_ref
            if go is not None:
                self.guard.z_ref = z_ref  # a go-around climbs from the pressed reference
        else:
            z_ref, z_ref_dot = z_m, z_m_dot
        theta, theta_dot = rp["theta"], rp["theta_dot"]
        d_t = ns.d_band_error(f.d, *self._d_band)
        e = [xmx - xlx, xmy - xly, z_ref - zl]
        (ex, kx), (ey, ky) = self._xy_rows(q, e, xlx, xly, dt)
        if L.keep_order:  # bar end 1 ahead: the bar yaw (end 1 -> end 2) points backward
            g2_t = tk.wrap_2pi(theta + math.pi - bar_yaw)
        else:
            g2_t = tk.wrap_pi(theta - bar_yaw)
        psi_t = [tk.wrap_2pi(theta - q[3]), tk.wrap_2pi(theta - q[7])]
        Ax, Ay, Az = bar.A_l.tolist()
        sw = self._swing_damping(f, bar, meas, dt)
        sw0, sw1 = sw.tolist()
        J = _stack_tasks(0, self._zero8, f.J_d, f.J_gamma1, f.J_gamma2, bar.J_l)
        b = [
            p.k_d[0] * math.tanh(p.k_d[1] * d_t),
            L.k_gamma1[0] * math.tanh(-L.k_gamma1[1] * bar_pitch),
            z_ref_dot + p.k_lz[0] * math.tanh(p.k_lz[1] * e[2]) - Az,
            xmdx + kx[0] * math.tanh(kx[1] * ex) - Ax + sw0,
            xmdy + ky[0] * math.tanh(ky[1] * ey) - Ay + sw1,
            theta_dot + p.k_gamma2[0] * math.tanh(p.k_gamma2[1] * g2_t),
            theta_dot + p.k_psi1[0] * math.tanh(p.k_psi1[1] * psi_t[0]),
            theta_dot + p.k_psi2[0] * math.tanh(p.k_psi2[1] * psi_t[1]),
        ]
        if sway is not None:  # [x, y, z, γ2, γ1] -> rows 3, 4, 2, 5, 1
            for row, s in zip((3, 4, 2, 5, 1), sway.tolist()):
                b[row] += s
        if L.xy_observer_tau > 0.0 and meas.q_dot is not None:
            qd = np.asarray(meas.q_dot, float)
            vc = self._v_land if self._v_land is not None else qd
            for i, row in ((0, 3), (1, 4)):  # UAV midpoint x, y: ½(q̇_i + q̇_{i+4})
                b[row] -= self.xy_obs[i].update(dt, 0.5 * (qd[i] + qd[i + 4]), 0.5 * (vc[i] + vc[i + 4]))
        b = np.array(b)
        v, _ = ns.landing_law(J, b, None, None)
        self._v_land = np.array(v, float)
        ref = [xmx, xmy, float(z_ref)]
        status = dict(
            errors=_errors(d=d_t, gamma1=-bar_pitch, z=e[2], x=e[0], y=e[1], gamma2=g2_t, psi1=psi_t[0], psi2=psi_t[1]),
            reference=ref,
            reference_velocity=[xmdx, xmdy, float(z_ref_dot)],
        )
        d2 = dict(J_landing=J, b_landing=b, z_m=z_m, d_r=d_r, swing_damping=sw)
        if go is not None:
            d2["guard"] = go
        return v, status, d2

    def _unload(self, q, f, meas, dt) -> tuple[float, float, float, float]:
        """Settled heights of ``landing.settled_mode = "unload"``: (z_mid*, γ1*, ż_mid*, γ̇1*).

        Each UAV's height reference z_i* starts at its height at settling and descends at
        ``unload_rate`` while the cable force ‖F_i‖ (low-passed, τ = 0.3 s: the ≈ 20 rad/s
        bounce of the stiff cable out) exceeds f_t = ``unload_fraction``·m_B g, and on to
        ``unload_depth`` below the height z_s,i where the cable last went below f_t; never below
        h_r + a + ℓC/2 (a the attachment offset). Derivation: a cable hanging from a UAV a
        horizontal distance δ from its bar end is taut when √(H² + δ²) ≥ ℓC (H the height above
        the end); near the hang (δ ≈ (d − ℓB)/2 = 1 m, H ≈ 3.87 m) 0.1 m more δ stretches it by
        2.6 cm, ≈ 26 N on the 1000 N/m cable (40 links of 40 kN/m): the few centimetres by which
        the robots' motion and the UAVs' tracking move the UAVs reload a cable that is just
        slack. Lowered by Δ, the cable stays slack for δ up to √(ℓC² − (H − Δ)²): 1.8 m for
        Δ = 0.3 m. Holding the height instead (``"hold"``) let bar end 2 fall to 15–17 N
        (< 40 % of the weight) within 3 s of settling in the paper run while its cable took
        ≈ 8 N back. z_mid* = (z1* + z2*)/2, γ1* = asin((z2* − z1*)/d)."""
        L = self.L
        h = self._hold
        if "z1" not in h:
            h.update(z1=float(q[2]), z2=float(q[6]), f=None, slack=[None, None])
        fm = np.zeros(2) if meas.forces is None else np.asarray(meas.forces, float)
        a = 1.0 - math.exp(-dt / 0.3) if dt > 0.0 else 1.0
        h["f"] = fm.copy() if h["f"] is None else h["f"] + a * (fm - h["f"])
        ft = L.unload_fraction * self.sup.bar_weight
        zmin = L.h_r + self.geom.attach_offset + 0.5 * self.geom.cable_length
        rates = []
        for i, key in ((0, "z1"), (1, "z2")):
            z_i = float(q[2 + 4 * i])
            if float(h["f"][i]) <= ft:
                zs = h["slack"][i]
                h["slack"][i] = z_i if zs is None else min(zs, z_i)
                down = h[key] > h["slack"][i] - L.unload_depth
            else:
                down = True
            z = max(h[key] - L.unload_rate * dt, min(zmin, h[key])) if down else h[key]
            rates.append((z - h[key]) / dt if dt > 0.0 else 0.0)
            h[key] = z
        d = max(f.d, 1e-6)
        zmid = 0.5 * (h["z1"] + h["z2"])
        g1 = math.asin(max(-1.0, min(1.0, (h["z2"] - h["z1"]) / d)))
        g1_dot = (rates[1] - rates[0]) / (d * max(math.cos(g1), 1e-6))
        return zmid, g1, 0.5 * (rates[0] + rates[1]), g1_dot

    def _settled(self, t, q, f, meas, rp, dt=0.0):
        """Settled: UAVs follow the robots' midpoint in x-y and unload their cables
        (:meth:`_unload`; ``settled_mode = "hold"``: hold their height at settling)."""
        p, L = self.p, self.L
        mid = 0.5 * (q[0:3] + q[4:7])
        if self._hold is None:
            self._hold = dict(z=float(mid[2]), gamma1=f.gamma1)
        zs, g1s, zs_dot, g1s_dot = self._hold["z"], self._hold["gamma1"], 0.0, 0.0
        if L.settled_mode == "unload":
            zs, g1s, zs_dot, g1s_dot = self._unload(q, f, meas, dt)
        rb = rp["rb"]
        xi_m, xi_m_dot = rp["xi_m"], rp["xi_m_dot"]
        theta, theta_dot = rp["theta"], rp["theta_dot"]
        gm_dot = float(rb.J_gamma_m @ meas.qm_dot) if meas.qm_dot is not None else 0.0
        d_t = ns.d_band_error(f.d, *self._d_band)
        off = (0.0, 0.0)
        if L.settled_mode == "unload":  # a rigid formation over the robots: d and x-y offset held
            d_t = self._hold.setdefault("d", f.d) - f.d
            off = self._hold.setdefault("xy", (float(mid[0] - xi_m[0]), float(mid[1] - xi_m[1])))
        e = np.array([xi_m[0] + off[0] - mid[0], xi_m[1] + off[1] - mid[1], zs - mid[2]])
        g_t = tk.wrap_2pi(rb.gamma_m - f.gamma2) if L.keep_order else tk.wrap_pi(rb.gamma_m - f.gamma2)
        psi_t = [tk.wrap_2pi(theta - q[3]), tk.wrap_2pi(theta - q[7])]
        J = _stack_tasks(0, self._zero8, f.J_d, f.J_gamma1, f.J_gamma2, self._J_mid)
        b = np.array([
            p.k_d[0] * math.tanh(p.k_d[1] * d_t),
            g1s_dot + L.k_gamma1[0] * math.tanh(L.k_gamma1[1] * (g1s - f.gamma1)),
            zs_dot + p.k_lz[0] * math.tanh(p.k_lz[1] * e[2]),
            xi_m_dot[0] + p.k_lx[0] * math.tanh(p.k_lx[1] * e[0]),
            xi_m_dot[1] + p.k_ly[0] * math.tanh(p.k_ly[1] * e[1]),
            gm_dot + p.k_gamma2[0] * math.tanh(p.k_gamma2[1] * g_t),
            theta_dot + p.k_psi1[0] * math.tanh(p.k_psi1[1] * psi_t[0]),
            theta_dot + p.k_psi2[0] * math.tanh(p.k_psi2[1] * psi_t[1]),
        ])
        v = ns.solve_block(J, b)
        xl = meas.bar_center if meas.bar_center is not None else None
        ez = 0.0 if xl is None else L.h_r - float(xl[2])
        ex = ey = 0.0
        if xl is not None:
            ex, ey = xi_m[0] - xl[0], xi_m[1] - xl[1]
        status = dict(
            errors=_errors(d=d_t, gamma1=0.0, z=ez, x=ex, y=ey, gamma2=g_t, psi1=psi_t[0], psi2=psi_t[1]),
            reference=[float(xi_m[0]), float(xi_m[1]), float(L.h_r)],
            reference_velocity=[float(xi_m_dot[0]), float(xi_m_dot[1]), 0.0],
        )
        return v, status, dict(J_settled=J, b_settled=b)


__all__ = [
    "ControllerParams", "LandingParams", "FormationController", "Measurement", "Output", "IDLE",
]
