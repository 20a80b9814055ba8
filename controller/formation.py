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

Choices beyond NOTES (each a switch; defaults in brackets):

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
- ``controller.a_l_gain`` [1 = paper]: scale of the swing feedforward A_ℓ. With perfectly
  tracking (kinematic) UAVs and a measured α̇ it forms a loop of gain a_l_gain through the
  pendulum; 1 and 0.5 diverge within seconds against the lumped-mass payload, 0 does not.
- ``landing.swing_damping``, ``swing_lead``, ``swing_washout`` [0, 0, 0 = paper]: anti-sway
  term c·h·(sin α + τ_s cos α·α̇)·e⊥, washed out with τ_w, in the x-y rows of the landing law
  (landing and touchdown): the measured-bar x-y loop undamps the bar's lateral pendulum when the
  UAVs lag their commands.
- ``controller.sway_damping``, ``sway_lead``, ``sway_washout`` [0, 0, 0 = paper]: anti-sway of
  every bar row in navigation, landing and touchdown (until a bar end touches its platform):
  c_j·washout(s_j + τ_s ṡ_j) with s the measured bar's offset from its static hang under the
  suspension (:func:`barlift.controller.tasks.sway_offset`: lateral, longitudinal, vertical,
  yaw; pitch in the landing γ1 row). Feeding back the measured bar through UAVs that track their
  command takes k/2 (k the row's slope) of damping from each oscillation of the bar on its
  cables (lateral and longitudinal swing, torsion, bounce, pitching); the term gives ≈ (c − k)/2
  back. With kinematic UAVs and the real payload the paper's law alone lets these swings grow
  until the cables go slack (issue 6).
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

from barlift.controller import nullspace as ns
from barlift.controller import tasks as tk
from barlift.controller.paths import BarTrajectory, BarTrajectoryParams, PlanarPath, PlanarPathParams
from barlift.controller.scripted import ScriptedParams
from barlift.controller.supervisor import (
    FAILSAFE,
    IDLE,
    LANDING,
    NAVIGATION,
    SETTLED,
    TOUCHDOWN,
    Supervisor,
    SupervisorInputs,
)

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
    #: lag their commands (helicopters), a margin keeps the real d inside [d_min, d_max]
    d_margin: Annotated[float, Meta(ge=0.0, description="inner margin of the d band the controller enforces, m")] = 0.0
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
    a_l_gain: Annotated[float, Meta(ge=0.0, le=1.0, description="scale of the swing feedforward A_ℓ; 1 = paper")] = 1.0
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
    ] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0, 0.0])
    sway_lead: Annotated[float, Meta(ge=0.0, description="τ_s: lead of the horizontal anti-sway terms on the offset rate, s")] = 0.0
    sway_washout: Annotated[float, Meta(ge=0.0, description="τ_w: washout (high-pass) time constant of the anti-sway term, s (0 = none)")] = 0.0
    # failsafe
    stale_timeout: Annotated[float, Meta(gt=0.0, description="realtime: input older than this (s) -> failsafe")] = 0.25
    startup_grace: Annotated[float, Meta(ge=0.0, description="no stale-input failsafe before this sim time, s")] = 1.0
    trajectory: BarTrajectoryParams = msgspec.field(default_factory=BarTrajectoryParams)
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


# ----------------------------------------------------------------------------------------------
@dataclass
class Measurement:
    """One controller input sample (world ENU, SI). Optional parts may be None.

    t: s. q: (8,) [ξ1, ψ1, ξ2, ψ2] UAV g.c. positions (m) and yaws (rad).
    Bar (``payload/state``): bar_center (3,), bar_ends (2, 3) m, bar_yaw, bar_pitch rad, alpha,
    alpha_dot (rad, rad/s), forces (2,) ‖F_i‖ N, contact (2,) bool, contact_force (2,) N.
    bar_end_velocities (2, 3) m/s and q_dot (8,) [UAV velocities m/s, yaw rates rad/s]: the
    rate of the anti-sway offset (``controller.sway_lead``; without them the lead is off).
    Robots: qm (4,) control points m, qm_dot (4,) m/s. Obstacles: (N, 3) m, (N, 3) m/s.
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
    """First-order low-pass y' = (x − y)/τ, exact discretisation; starts at the first sample."""

    def __init__(self, tau: float):
        self.tau = tau
        self.y = None

    def update(self, x, dt: float):
        x = np.asarray(x, float)
        if self.y is None or dt <= 0.0:
            self.y = x.copy() if self.y is None else self.y
        else:
            self.y = self.y + (1.0 - math.exp(-dt / self.tau)) * (x - self.y)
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
            self.value = float(self.lp.update(dx / dt, dt))
        self.prev = x
        return self.value

    def reset(self):
        self.lp.reset()
        self.prev = None
        self.value = 0.0


def _errors(**kw) -> dict:
    base = {k: 0.0 for k in ("d", "gamma1", "z", "x", "y", "gamma2", "psi1", "psi2")}
    base.update({k: float(v) for k, v in kw.items() if v is not None})
    return base


class FormationController:
    """The null-space formation controller with its stage supervisor (pure: no bus, no clock).

    ``FormationController(params, landing, path, geometry, bar_weight)``; then
    ``update(measurement, dt) -> Output`` once per period. ``path`` is the robots' planar path
    (``scenario.ugv.path``), ``geometry`` a :class:`barlift.controller.tasks.Geometry`,
    ``bar_weight`` = m_B g (N, for the settled test).
    """

    def __init__(
        self,
        params: ControllerParams | None = None,
        landing: LandingParams | None = None,
        path: PlanarPathParams | None = None,
        geometry: tk.Geometry | None = None,
        bar_weight: float = 4.75 * 9.7917,
    ):
        self.p = params or ControllerParams()
        self.L = landing or LandingParams()
        self.geom = geometry or tk.Geometry(lam=self.p.lam)
        self.traj = BarTrajectory(self.p.trajectory)
        self.path = PlanarPath(path or PlanarPathParams())
        self.field = tk.FieldParams(n=self.p.n, a=(self.p.a_x, self.p.a_y, self.p.a_z), varsigma=self.p.varsigma)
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
        self._psi_prev = [None, None]
        self._z_td0: float | None = None
        self._hold: dict | None = None
        self.d_ref = 0.5 * (self.p.d_min + self.p.d_max)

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
            stage=stage, V=0.0, errors=_errors(), d=d, gamma1=g1, gamma2=g2, rho=self.p.rho(t),
            force_raw=f_raw, force_filtered=f_fil, reference=[0.0, 0.0, 0.0],
        )
        return Output(np.zeros(8), np.zeros(4), status)

    # ------------------------------------------------------------------------------------------
    def _nav_refs(self, t: float):
        D = self.traj.evaluate(t)
        p, v, a, j = D
        vxy, axy, jxy = v[:2], a[:2], j[:2]
        sp = math.hypot(vxy[0], vxy[1])
        if sp > 1e-6:
            u = vxy / sp
            ud = (axy - u * (u @ axy)) / sp
            spd = u @ axy
            udd = (jxy - ud * (u @ axy) - u * (ud @ axy + u @ jxy)) / sp - ud * spd / sp
            self._vhat = u
            g2s = math.atan2(vxy[1], vxy[0])
            g2s_dot = (vxy[0] * axy[1] - vxy[1] * axy[0]) / (sp * sp)
        else:
            u, ud, udd = self._vhat, np.zeros(2), np.zeros(2)
            g2s, g2s_dot = math.atan2(u[1], u[0]), 0.0
        half = 0.5 * self.d_ref
        refs_uav, psi, psi_dot = [], [], []
        for i, sgn in enumerate((1.0, -1.0)):
            xi = p.copy()
            xi[:2] += sgn * half * u
            refs_uav.append(xi)
            vi = vxy + sgn * half * ud
            ai = axy + sgn * half * udd
            n2 = vi @ vi
            if n2 > 1e-12:
                ps = math.atan2(vi[1], vi[0])
                pd = (vi[0] * ai[1] - vi[1] * ai[0]) / n2
            else:
                ps = self._psi_prev[i] if self._psi_prev[i] is not None else g2s
                pd = 0.0
            self._psi_prev[i] = ps
            psi.append(ps)
            psi_dot.append(pd)
        return D, refs_uav, g2s, g2s_dot, psi, psi_dot

    def _robot_path(self, meas: Measurement):
        """Closest point, tangent and references of the robots' path (Section 4.2)."""
        rb = tk.robots(meas.qm)
        xi_m = rb.xi_m
        xi_m_dot = np.zeros(2) if meas.qm_dot is None else tk.J_M @ meas.qm_dot
        s = self.path.closest(xi_m)
        s_dot = self.path.s_rate(s, xi_m, xi_m_dot)
        D = self.path.derivatives(s)
        theta = math.atan2(D[1][1], D[1][0])
        theta_dot = self.path.dtheta_ds(s) * s_dot
        v_star = self.path.speed * np.array([math.cos(theta), math.sin(theta)])
        return dict(rb=rb, xi_m=xi_m, xi_m_dot=xi_m_dot, s=s, s_dot=s_dot, theta=theta, theta_dot=theta_dot,
                    v_star=v_star, xi_star=D[0])

    def _robot_cmd(self, rp: dict, gamma_ref: float, gamma_ref_dot: float):
        L = self.L
        rb = rp["rb"]
        wrap = "2pi" if L.keep_order else "pi"
        b = ns.robot_rhs(rp["v_star"], rp["xi_star"], rp["xi_m"], rb.dm, self.geom.bar_length, gamma_ref,
                         gamma_ref_dot, rb.gamma_m, L.K_m1, L.K_m2, tuple(L.k_dm), tuple(L.k_gammam), wrap)
        J = np.vstack([rb.J_m, rb.J_dm, rb.J_gamma_m])
        vm = ns.solve_block(J, b)
        eg = tk.wrap_2pi(gamma_ref - rb.gamma_m) if L.keep_order else tk.wrap_pi(gamma_ref - rb.gamma_m)
        err = dict(xm=rp["xi_star"][0] - rp["xi_m"][0], ym=rp["xi_star"][1] - rp["xi_m"][1],
                   dm=self.geom.bar_length - rb.dm, gammam=eg)
        return vm, err

    def _path_gamma(self, rp: dict) -> float:
        """Robots' relative-orientation reference along the path: θ* (+π with keep_order: robot 1
        ahead, since γ_m points from robot 1 to robot 2)."""
        return rp["theta"] + (math.pi if self.L.keep_order else 0.0)

    # ------------------------------------------------------------------------------------------
    def update(self, meas: Measurement, dt: float) -> Output:
        """One control step at measurement time ``meas.t`` (s); dt (s) = nominal period (the
        filters use the measurement-time difference when it is positive)."""
        p, L, geom = self.p, self.L, self.geom
        t = float(meas.t)
        fdt = dt if self.t_prev is None or t - self.t_prev <= 0.0 else t - self.t_prev
        self.t_prev = t
        q = np.asarray(meas.q, float)
        if self.sup.stage == FAILSAFE:
            return self.hold_output(t, FAILSAFE, q)
        f = tk.formation(q)
        bar = tk.bar_model(q, meas.alpha, p.a_l_gain * meas.alpha_dot, geom, p.jacobian, f)
        pot = tk.potential(q, bar, meas.obstacles, meas.obstacle_velocities, self.field)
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
        rho = p.rho(t)
        robots = meas.qm is not None
        rp = self._robot_path(meas) if robots else None
        # supervisor
        events: list[tuple[str, str]] = []
        sx = SupervisorInputs(t=t, V=pot.V, robots=robots)
        if robots:
            lp = np.array([rp["xi_m"][0], rp["xi_m"][1], L.h_r])
            sx.d_r = float(np.linalg.norm(xl - lp))
            sx.bar_height = float(xl[2] - L.h_r)
            sx.bar_xy_error = float(np.linalg.norm(xl[:2] - rp["xi_m"]))
            sx.contact = meas.contact
            sx.contact_force = meas.contact_force
        prev_stage = self.sup.stage
        events += self.sup.update(sx)
        stage = self.sup.stage
        bar_yaw_dot = self.bar_yaw_rate.update(bar_yaw, fdt)
        if stage != prev_stage:
            self.zm_rate.reset()
            if stage == LANDING:
                self.swing_lp.reset()
            if stage == TOUCHDOWN:
                self._z_td0 = None
        diag = dict(formation=f, bar=bar, potential=pot)
        if meas.contact is not None and any(meas.contact):
            self._sway_free = False  # a bar end touched a platform: no free suspension any more
        sway = self._sway(q, f, meas, fdt) if stage in (NAVIGATION, LANDING, TOUCHDOWN) and self._sway_free else None
        if sway is not None:
            diag["sway"] = sway
        vm = None
        rerr: dict = {}
        if stage == NAVIGATION:
            v, status, d2 = self._navigation(t, q, f, bar, pot, xl, bar_yaw, f_fil, rho, fdt, sway)
            diag.update(d2)
            if robots:
                vm, rerr = self._robot_cmd(rp, self._path_gamma(rp), rp["theta_dot"])
        elif stage in (LANDING, TOUCHDOWN):
            v, status, d2 = self._landing(t, q, f, bar, xl, bar_yaw, bar_pitch, rp, stage, fdt, meas, sway)
            diag.update(d2)
            gdot = bar_yaw_dot if p.gamma2_dot_ff == "filtered" else 0.0
            vm, rerr = self._robot_cmd(rp, bar_yaw, gdot)
        elif stage == SETTLED:
            v, status, d2 = self._settled(t, q, f, meas, rp)
            diag.update(d2)
            vm, rerr = self._robot_cmd(rp, self._path_gamma(rp), rp["theta_dot"])
        else:  # pragma: no cover - idle/failsafe handled above
            return self.hold_output(t, stage, q)
        status["errors"].update({k: float(x) for k, x in rerr.items()})
        status.update(
            stage=stage, V=pot.V, d=f.d, gamma1=f.gamma1, gamma2=f.gamma2, rho=rho,
            force_raw=[float(x) for x in f_raw],
            force_filtered=[0.0, 0.0] if f_fil is None else [float(x) for x in f_fil],
        )
        if robots:
            status["robot_reference"] = [float(x) for x in rp["xi_star"]]
        if not np.all(np.isfinite(v)) or (vm is not None and not np.all(np.isfinite(vm))):
            events += self.failsafe(t, "non-finite velocity command")
            out = self.hold_output(t, FAILSAFE, q)
            out.events = events
            return out
        return Output(v, vm, status, events, diag)

    # ------------------------------------------------------------------------------------------
    def _sway(self, q, f, meas: Measurement, dt: float) -> np.ndarray | None:
        """Anti-sway term (5,) [x, y, z m/s; γ2, γ1 rad/s] of the bar rows (``controller.sway_*``):
        c_j·washout(s_j + τ_s ṡ_j) with s the measured bar's offset from its static hang
        (:func:`barlift.controller.tasks.sway_offset`), the lateral and longitudinal parts along
        e⊥ and e∥; None when off or without a measured bar (dt (s): filter step)."""
        p = self.p
        if not any(p.sway_damping) or meas.bar_ends is None:
            return None
        so = tk.sway_offset(q, meas.bar_ends, self.geom, f, meas.bar_end_velocities, meas.q_dot)
        x = so.s.copy()
        if so.s_dot is not None and p.sway_lead > 0.0:
            x[[0, 1, 3]] += p.sway_lead * so.s_dot[[0, 1, 3]]
        x = np.asarray(p.sway_damping, float) * x
        if p.sway_washout > 0.0:  # high-pass: starts at 0 (the low-pass starts at the first sample)
            x = x - self.sway_lp.update(x, dt)
        u = x[0] * so.e_perp + x[1] * so.e_par
        return np.array([u[0], u[1], x[2], x[3], x[4]])

    def _navigation(self, t, q, f, bar, pot, xl, bar_yaw, f_fil, rho, dt, sway=None):
        p = self.p
        D, refs_uav, g2s, g2s_dot, psi_s, psi_s_dot = self._nav_refs(t)
        ref, ref_v = D[0], D[1]
        d_t = ns.d_band_error(f.d, p.d_min + p.d_margin, p.d_max - p.d_margin)
        if f_fil is not None:
            g1_t = ns.weight_error(float(f_fil[0]), float(f_fil[1]), rho, p.k_gamma1[0], p.k_gamma1[1])
        else:
            g1_t = 0.0
        g1_dot_star = self.g1_rate.update(f.gamma1 + g1_t, dt) if p.gamma1_dot_ff == "filtered" else 0.0
        e = ref - xl
        g2_t = tk.wrap_pi(g2s - bar_yaw)
        psi_t = [tk.wrap_2pi(psi_s[0] - q[3]), tk.wrap_2pi(psi_s[1] - q[7])]
        A = bar.A_l
        b1 = ns.rhs_avoidance(pot.V, pot.A_V, p.k_v)
        J2 = np.vstack([f.J_d, f.J_gamma1, bar.J_l[2]])
        b2 = np.array([
            p.k_d[0] * math.tanh(p.k_d[1] * d_t),
            g1_dot_star + g1_t,
            ref_v[2] + p.k_lz[0] * math.tanh(p.k_lz[1] * e[2]) - A[2],
        ])
        J3 = np.vstack([bar.J_l[0], bar.J_l[1], f.J_gamma2])
        b3 = np.array([
            ref_v[0] + p.k_lx[0] * math.tanh(p.k_lx[1] * e[0]) - A[0],
            ref_v[1] + p.k_ly[0] * math.tanh(p.k_ly[1] * e[1]) - A[1],
            g2s_dot + p.k_gamma2[0] * math.tanh(p.k_gamma2[1] * g2_t),
        ])
        b4 = np.array([
            psi_s_dot[0] + p.k_psi1[0] * math.tanh(p.k_psi1[1] * psi_t[0]),
            psi_s_dot[1] + p.k_psi2[0] * math.tanh(p.k_psi2[1] * psi_t[1]),
        ])
        J1 = pot.J_V[None, :]
        if p.d_band == "constraint" and d_t != 0.0:
            J1 = np.vstack([J1, f.J_d])
            b1 = np.array([b1[0], b2[0]])
        if sway is not None:  # the γ1 row (weight distribution) does not feed back the bar pitch
            b2[2] += sway[2]
            b3 += sway[[0, 1, 3]]
        tasks = [(J1, b1), (J2, b2), (J3, b3), (tk.J4, b4)]
        res = ns.navigation_law(tasks, p.projector)
        status = dict(
            errors=_errors(d=d_t, gamma1=g1_t, z=e[2], x=e[0], y=e[1], gamma2=g2_t, psi1=psi_t[0], psi2=psi_t[1]),
            reference=[float(x) for x in ref],
            reference_velocity=[float(x) for x in ref_v],
            uav_reference=[[float(x) for x in r] for r in refs_uav],
        )
        return res.v, status, dict(tasks=tasks, nav=res, psi_ref=psi_s, gamma2_ref=g2s)

    def _swing_damping(self, f, bar, meas: Measurement, dt: float) -> np.ndarray:
        """Anti-sway term (2,) m/s of the landing x-y rows: c·h·(sin α + τ_s cos α·α̇)·e⊥, with
        e⊥ = [sin γ2, −cos γ2] the horizontal swing direction of eqs. (4)–(5), washed out with
        τ_w (LandingParams ``swing_*``); dt (s) the filter step."""
        L = self.L
        if L.swing_damping == 0.0:
            return np.zeros(2)
        a, ad = float(meas.alpha), float(meas.alpha_dot)
        sw = L.swing_damping * bar.h * (math.sin(a) + L.swing_lead * math.cos(a) * ad)
        sw = sw * np.array([math.sin(f.gamma2), -math.cos(f.gamma2)])
        if L.swing_washout > 0.0:  # high-pass: starts at 0 (the low-pass starts at the first sample)
            sw = sw - self.swing_lp.update(sw, dt)
        return sw

    def _landing(self, t, q, f, bar, xl, bar_yaw, bar_pitch, rp, stage, dt, meas, sway=None):
        p, L = self.p, self.L
        xi_m, xi_m_dot = rp["xi_m"], rp["xi_m_dot"]
        d_r = float(np.linalg.norm(xl - np.array([xi_m[0], xi_m[1], L.h_r])))
        zl = float(xl[2])
        z_m = max(L.h_r + (zl - L.h_r) / (1.0 + d_r), L.h_r, zl - 1.0)
        z_m_dot = self.zm_rate.update(z_m, dt) if p.zm_dot_ff == "filtered" else 0.0
        if stage == TOUCHDOWN:
            if self._z_td0 is None:
                self._z_td0 = z_m
            t_td = self.sup.t_touchdown if self.sup.t_touchdown is not None else t
            floor = L.h_r - L.ramp_depth
            z_ref = self._z_td0 - L.ramp_rate * (t - t_td)
            if z_ref > floor:
                z_ref_dot = -L.ramp_rate
            else:
                z_ref, z_ref_dot = floor, 0.0
        else:
            z_ref, z_ref_dot = z_m, z_m_dot
        theta, theta_dot = rp["theta"], rp["theta_dot"]
        d_t = ns.d_band_error(f.d, p.d_min + p.d_margin, p.d_max - p.d_margin)
        e = np.array([xi_m[0] - xl[0], xi_m[1] - xl[1], z_ref - zl])
        if L.keep_order:  # bar end 1 ahead: the bar yaw (end 1 -> end 2) points backward
            g2_t = tk.wrap_2pi(theta + math.pi - bar_yaw)
        else:
            g2_t = tk.wrap_pi(theta - bar_yaw)
        psi_t = [tk.wrap_2pi(theta - q[3]), tk.wrap_2pi(theta - q[7])]
        A = bar.A_l
        sw = self._swing_damping(f, bar, meas, dt)
        J = np.vstack([f.J_d, f.J_gamma1, bar.J_l[2], bar.J_l[0], bar.J_l[1], f.J_gamma2, tk.J_PSI1, tk.J_PSI2])
        b = np.array([
            p.k_d[0] * math.tanh(p.k_d[1] * d_t),
            L.k_gamma1[0] * math.tanh(-L.k_gamma1[1] * bar_pitch),
            z_ref_dot + p.k_lz[0] * math.tanh(p.k_lz[1] * e[2]) - A[2],
            xi_m_dot[0] + p.k_lx[0] * math.tanh(p.k_lx[1] * e[0]) - A[0] + sw[0],
            xi_m_dot[1] + p.k_ly[0] * math.tanh(p.k_ly[1] * e[1]) - A[1] + sw[1],
            theta_dot + p.k_gamma2[0] * math.tanh(p.k_gamma2[1] * g2_t),
            theta_dot + p.k_psi1[0] * math.tanh(p.k_psi1[1] * psi_t[0]),
            theta_dot + p.k_psi2[0] * math.tanh(p.k_psi2[1] * psi_t[1]),
        ])
        if sway is not None:
            b[[3, 4, 2, 5, 1]] += sway
        v, _ = ns.landing_law(J, b, None, None)
        ref = [float(xi_m[0]), float(xi_m[1]), float(z_ref)]
        status = dict(
            errors=_errors(d=d_t, gamma1=-bar_pitch, z=e[2], x=e[0], y=e[1], gamma2=g2_t, psi1=psi_t[0], psi2=psi_t[1]),
            reference=ref,
            reference_velocity=[float(xi_m_dot[0]), float(xi_m_dot[1]), float(z_ref_dot)],
        )
        return v, status, dict(J_landing=J, b_landing=b, z_m=z_m, d_r=d_r, swing_damping=sw)

    def _settled(self, t, q, f, meas, rp):
        """Settled: UAVs hold their height and follow the robots' midpoint in x-y (slack cables)."""
        p, L = self.p, self.L
        mid = 0.5 * (q[0:3] + q[4:7])
        if self._hold is None:
            self._hold = dict(z=float(mid[2]), gamma1=f.gamma1)
        rb = rp["rb"]
        xi_m, xi_m_dot = rp["xi_m"], rp["xi_m_dot"]
        theta, theta_dot = rp["theta"], rp["theta_dot"]
        gm_dot = float(rb.J_gamma_m @ meas.qm_dot) if meas.qm_dot is not None else 0.0
        d_t = ns.d_band_error(f.d, p.d_min + p.d_margin, p.d_max - p.d_margin)
        e = np.array([xi_m[0] - mid[0], xi_m[1] - mid[1], self._hold["z"] - mid[2]])
        g_t = tk.wrap_2pi(rb.gamma_m - f.gamma2) if L.keep_order else tk.wrap_pi(rb.gamma_m - f.gamma2)
        psi_t = [tk.wrap_2pi(theta - q[3]), tk.wrap_2pi(theta - q[7])]
        Jm = 0.5 * tk.SUM_POS
        J = np.vstack([f.J_d, f.J_gamma1, Jm[2], Jm[0], Jm[1], f.J_gamma2, tk.J_PSI1, tk.J_PSI2])
        b = np.array([
            p.k_d[0] * math.tanh(p.k_d[1] * d_t),
            L.k_gamma1[0] * math.tanh(L.k_gamma1[1] * (self._hold["gamma1"] - f.gamma1)),
            p.k_lz[0] * math.tanh(p.k_lz[1] * e[2]),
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
