"""Quadrotor adaptation stage: world velocity command → rotor-speed commands (issue 4 item 4).

The same interface as :class:`barlift.controller.adaptation_xcell.XCellAdaptation` (see
:mod:`barlift.controller.adaptation`): the kinematic controller's command
[vx, vy, vz, ψ̇] (world ENU) goes through

1. **heading frame**: velocity error e = v_c − v rotated by −ψ (yaw only), proportional gains
   per heading axis (forward, lateral, up), rotated back. The integrators stay in the world
   frame, where the disturbances they cancel (wind, load) live, so yawing does not rotate them.
2. **velocity loops → thrust vector**: a_d = R_z(ψ)(k_v ∘ R_z(ψ)ᵀ e) + I_v,
   F_d = m (a_d + g ẑ) − D̂(v_c) — trim feed-forward: hover thrust m g plus the drag of the
   commanded velocity (calm-air airspeed estimate; the integrators take the wind). The tilt of
   F_d is limited to ``max_tilt``, its magnitude to [``thrust_min``, ``thrust_max``]·4 T_max;
   integrators are clamped and frozen while they push further into a saturation
   (conditional integration anti-windup).
3. **attitude target** (``uav/i/attitude_target``): body z along F_d, heading ψ_r (integrated
   ψ̇_c with a bounded lead over ψ), thrust |F_d| (N along body +z), yaw rate ψ̇_c.
4. **attitude loop**: ω_d = k_att ∘ θ_e + ψ̇_c Rᵀẑ with θ_e the rotation vector of
   q⁻¹ ⊗ q_d (body FLU), rate-limited; **rate loop**: α = k_rate ∘ (ω_d − ω) + I_ω,
   τ = J α + ω × J ω.
5. **mixer**: [T, τ] → rotor thrusts by the inverse allocation matrix
   (:func:`barlift.sims.quad.allocation_matrix`), yaw torque scaled down first when a rotor
   would leave [k_T Ω_min², k_T Ω_max²], then clipped; Ω_c = √(T_i/k_T).

Gains are chosen by bandwidth separation: rate loop ≈ 12 rad/s crossover with the 50 ms
motor lag (≈ 55° phase margin), attitude ≈ 6 rad/s, velocity PI ≈ 1.4 rad/s (ζ ≈ 0.8). The
velocity error fed to the integrators is clamped to ``i_band`` so a large command step winds
them up little (less overshoot), while they still remove a steady load or wind.

Options for a slung load set down on stiff cables, all on by default (issue 14: one set of
defaults per vehicle for every campaign family; the values and why: README "Terms beyond the
paper's law"; tests/test_quad.py measures them; ``load_observer_tau = 0``,
``moment_feedforward = false``, ``ref_tau_h = 0``, ``load_hint = "world"`` give the plain
cascade above):

- ``load_observer_tau`` > 0: external-force observer. The residual of the translational
  dynamics m a − T R ẑ_b + m g ẑ (measured acceleration, thrust 4 k_T Ω̄² from the measured mean
  rotor speed; plus the modelled drag of the measured velocity when the drag is fed forward) is
  the force at the attachment point; low-passed with τ it replaces the constant hint ``f_ext``
  on ``load_observer_axes``. Vertically the thrust takes a weight change — the bar set down —
  within τ instead of the integrator's seconds; it also damps the ≈ 23 rad/s mode of the vehicle
  mass on the stiff cable, c ≈ k/(τ ω²). "all" (the default) cancels the horizontal external
  force as well — the cable's pull and the gusts' drag on the vehicle — so the quad follows its
  velocity command, whatever pulls it, behind only τ + τ_m + Δt (a high-pass of the force:
  ≈ 0.12 of a pull at an 8 s period reaches the velocity loop, against the PI's
  |s/(s² + k_v s + k_vi)| alone). It then behaves as the kinematic UAVs that the controller's
  anti-sway (``controller.sway_damping``) is derived for: the bar's swing is damped by that
  term, not by the vehicle's compliance. Reason (issue 14): with "vertical" the velocity PI left
  ≈ 0.045 m/s of tracking error at periods beyond 4 s in Dryden σ ≈ 1 m/s, which the landing
  x-y rows (slope ≈ 0.19/s on the measured bar) turned into ± 0.2 m of bar wander over the
  platforms. "vertical" leaves the horizontal hint to the integrators.
- ``moment_feedforward``: the moment r × f of that force (r the attachment point from the g.c.)
  is fed forward in the rate loop. Without it a side pull at the attachment point 0.25 m below
  the g.c. is held by the attitude loop on an attitude error that tilts the thrust against the
  pull: the vehicle is ≈ 6× stiffer against a cable than the X-Cell (1.6 rad/s: 10 vs 80 mm/s
  per N) and damps the bar's swing and torsion (≈ 1.6 rad/s) far less. With it and the observer
  on "vertical" the horizontal admittance is the velocity loop's (≈ 60 mm/s/N at 1.6 rad/s); on
  "all" the observed pull itself is fed forward, and the moment with it. ``moment_force``
  chooses the force whose moment is fed forward: "measured" (the default) takes the cable force
  at the attachment point (``cable_force`` in the state: ``payload/attach/i``, a load cell at
  the hook) when the state has it, "observed" the observer's estimate. The observer's residual
  is the cable force plus the part of the drag the calm-air model misses (the wind's), and the
  drag acts at the g.c., not at the hook: fed forward as a moment at the hook it is a torque of
  0.25 m × ≈ 30 N ≈ 7.5 N m in an 8 m/s wind with 1 m/s gusts, beyond the rate integrators'
  J·rate_i_max ≈ 1.6 N m, and the attitude then sat 0.24 rad short of its target (robustness-ci's
  quad in crosswind: the vehicle tilted 0.35 rad for a target at the 0.6 rad limit and fell
  1 m/s behind its command during the landing).
- ``ref_tau_h`` > 0: 2-DOF velocity PI as in the X-Cell stage — the proportional term acts on
  (command − velocity), the integrators on (reference model − velocity), the reference a
  first-order lag of the command filtered in the heading frame (no steady lag on a command
  turning with the vehicle), so a command step winds up no integral.
- ``load_hint = "heading"``: the horizontal part of the hint turns with the vehicle's yaw.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec
import numpy as np
from msgspec import Meta

from barlift.sims.frames import euler_to_quat, quat_mul, quat_to_matrix, wrap_pi, yaw_of_quaternion
from barlift.sims.quad import QuadParams, allocation_matrix, rotor_constants

Vec3Pos = Annotated[list[Annotated[float, Meta(gt=0.0)]], Meta(min_length=3, max_length=3)]
Vec3NonNeg = Annotated[list[Annotated[float, Meta(ge=0.0)]], Meta(min_length=3, max_length=3)]


def _v3(default):
    return msgspec.field(default_factory=lambda: list(default))


class QuadCascadeParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``[uav.N.quad_cascade]``: gains and limits of the quadrotor adaptation stage."""

    k_v: Annotated[Vec3Pos, Meta(description="velocity P gains (forward, lateral, up), 1/s")] = _v3([2.2, 2.2, 3.0])
    k_vi: Annotated[Vec3NonNeg, Meta(description="velocity I gains (world x, y, z), 1/s^2")] = _v3([2.0, 2.0, 3.0])
    #: 6 m/s² horizontally (was 4): in an 8 m/s wind the quad's own drag (2·8 + ½·1.151·0.25·8²
    #: ≈ 25 N) and the cable's share of the bar's drag need ≈ 4 m/s² of the 8 kg vehicle, and the
    #: x-y integrators sat on a 4 m/s² bound (0.34 m/s steady shortfall, the bar 7 m RMS off its
    #: eight); 6 m/s² ≈ g·tan 0.55 rad stays inside the 0.6 rad tilt limit
    i_max: Annotated[Vec3NonNeg, Meta(description="velocity integrator limits (world), m/s^2")] = _v3([6.0, 6.0, 6.0])
    i_band: Annotated[Vec3Pos, Meta(description="velocity error clamp of the integrators (world), m/s")] = _v3(
        [0.5, 0.5, 0.5]
    )
    max_tilt: Annotated[float, Meta(gt=0.0, lt=1.4, description="tilt limit of the thrust vector, rad")] = 0.6
    thrust_min: Annotated[float, Meta(ge=0.0, lt=1.0, description="min thrust, fraction of 4 T_max")] = 0.08
    thrust_max: Annotated[float, Meta(gt=0.0, le=1.0, description="max thrust, fraction of 4 T_max")] = 0.95
    k_att: Annotated[Vec3Pos, Meta(description="attitude P gains (roll, pitch, yaw), 1/s")] = _v3([6.0, 6.0, 3.0])
    max_rate: Annotated[Vec3Pos, Meta(description="body-rate command limits, rad/s")] = _v3([3.0, 3.0, 1.5])
    k_rate: Annotated[Vec3Pos, Meta(description="rate P gains (p, q, r), 1/s")] = _v3([14.0, 14.0, 6.0])
    k_rate_i: Annotated[Vec3NonNeg, Meta(description="rate I gains, 1/s^2")] = _v3([5.0, 5.0, 2.0])
    rate_i_max: Annotated[Vec3NonNeg, Meta(description="rate integrator limits, rad/s^2")] = _v3([6.0, 6.0, 2.0])
    max_yaw_lead: Annotated[float, Meta(gt=0.0, description="max heading reference lead over yaw, rad")] = 0.5
    drag_feedforward: Annotated[bool, Meta(description="feed forward the drag of the commanded velocity")] = True
    load_observer_tau: Annotated[
        float, Meta(ge=0.0, description="time constant of the external-force observer, s (0 = off: the f_ext hint as given)")
    ] = 0.1
    load_observer_axes: Annotated[
        Literal["vertical", "all"],
        Meta(description="axes the observer replaces the f_ext hint on: 'vertical' (z) or 'all' (x, y, z)"),
    ] = "all"
    load_observer_max: Annotated[
        float, Meta(gt=0.0, description="bound of each observed external-force component, N")
    ] = 100.0
    load_hint: Annotated[
        Literal["world", "heading"],
        Meta(description="horizontal part of the f_ext hint: 'world' (as given) or 'heading' (turns with the yaw)"),
    ] = "heading"
    moment_feedforward: Annotated[
        bool, Meta(description="feed the moment of the external force about the g.c. forward into the rate loop")
    ] = True
    moment_force: Annotated[
        Literal["measured", "observed"],
        Meta(description="force whose moment is fed forward: 'measured' (the cable force at the attachment point, "
                         "state key cable_force, when given; else the observed one) or 'observed' (the observer's)"),
    ] = "measured"
    ref_tau_h: Annotated[
        float, Meta(ge=0.0, description="time constant of the horizontal reference model seen by the integrators, s (0 = raw command)")
    ] = 0.8

    def __post_init__(self):
        if self.thrust_min >= self.thrust_max:
            raise ValueError(f"thrust_min ({self.thrust_min}) must be below thrust_max ({self.thrust_max})")


def _rz(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


class QuadAdaptation:
    """Velocity command → rotor-speed commands for :class:`barlift.sims.quad.Quad`.

    Constructor: ``cascade_params`` (:class:`QuadCascadeParams`), ``vehicle_params``
    (:class:`barlift.sims.quad.QuadParams`, the mass, inertia and rotor data it feeds forward),
    ``rho`` (kg/m³), ``g`` (m/s²).
    """

    def __init__(self, cascade_params: QuadCascadeParams, vehicle_params: QuadParams, *, rho: float, g: float):
        c, p = cascade_params, vehicle_params
        self.c, self.p = c, p
        self.g = float(g)
        self.rho = float(rho)
        self.m = p.mass
        self.J = np.array(p.inertia, dtype=float)
        self.kt, self.kq = rotor_constants(p, rho)
        self.t_rotor_min = self.kt * p.rotor_speed_min**2
        self.t_rotor_max = self.kt * p.rotor_speed_max**2
        self.T_min = c.thrust_min * 4.0 * self.t_rotor_max
        self.T_max = c.thrust_max * 4.0 * self.t_rotor_max
        self.A_inv = np.linalg.inv(allocation_matrix(p, rho))
        self.k_v = np.array(c.k_v)
        self.k_vi = np.array(c.k_vi)
        self.i_max = np.array(c.i_max)
        self.i_band = np.array(c.i_band)
        self.k_att = np.array(c.k_att)
        self.max_rate = np.array(c.max_rate)
        self.k_rate = np.array(c.k_rate)
        self.k_rate_i = np.array(c.k_rate_i)
        self.rate_i_max = np.array(c.rate_i_max)
        self.d_lin = np.array(p.drag_linear)
        self.d_quad = 0.5 * self.rho * np.array(p.drag_area)
        self.reset()

    def reset(self) -> None:
        """Zero the integrators; the heading reference is re-taken from the next state."""
        self.i_v = np.zeros(3)
        self.i_w = np.zeros(3)
        self.psi_ref: float | None = None
        self.f_obs: np.ndarray | None = None  # observed external force (world ENU, N)
        self.T_prev: float | None = None  # previous total rotor-thrust command (N)
        self.psi_hint: float | None = None  # yaw at the first update ("heading" hint)
        self.ref_h: np.ndarray | None = None  # horizontal reference model, heading frame (m/s)

    def hover_rotor_speed(self) -> float:
        """Unloaded hover rotor speed (rad/s)."""
        return math.sqrt(self.m * self.g / (4.0 * self.kt))

    def _drag(self, v_world: np.ndarray, Rz: np.ndarray) -> np.ndarray:
        """Modelled calm-air drag magnitude of a world velocity (heading-frame axes ≈ level body
        axes), world ENU N: the vehicle feels −this."""
        vh = Rz.T @ v_world
        return Rz @ (self.d_lin * vh + self.d_quad * np.abs(vh) * vh)

    def _observe(self, dt: float, state: dict, f_ext, v: np.ndarray, R: np.ndarray, Rz: np.ndarray) -> np.ndarray:
        """External-force observer: the residual m a − T R ẑ_b + m g ẑ (+ the modelled drag of
        the measured velocity when the drag is fed forward, so that it is not counted twice) of
        the translational dynamics, low-passed with ``load_observer_tau``. T is the measured
        thrust 4 k_T Ω̄² (``rotor_speed``, the mean rotor speed) or, without it, the previous
        thrust command. Starts at the hint ``f_ext`` (zero if None). Returns the force to feed
        forward (world ENU, N): the observed one on ``load_observer_axes``, the hint elsewhere."""
        c = self.c
        hint = np.zeros(3) if f_ext is None else np.asarray(f_ext, dtype=float).reshape(3)
        if self.f_obs is None:
            self.f_obs = np.clip(hint, -c.load_observer_max, c.load_observer_max)
        elif dt > 0.0:
            acc = state.get("acceleration")
            rs = state.get("rotor_speed")
            thrust = 4.0 * self.kt * float(rs) ** 2 if rs is not None else self.T_prev
            if acc is not None and thrust is not None:
                resid = self.m * np.asarray(acc, dtype=float) - thrust * R[:, 2]
                resid[2] += self.m * self.g
                if c.drag_feedforward:
                    resid += self._drag(v, Rz)
                self.f_obs += (1.0 - math.exp(-dt / c.load_observer_tau)) * (resid - self.f_obs)
                np.clip(self.f_obs, -c.load_observer_max, c.load_observer_max, out=self.f_obs)
        if c.load_observer_axes == "all":
            return self.f_obs.copy()
        out = hint.copy()
        out[2] = self.f_obs[2]
        return out

    def update(self, dt: float, cmd, state: dict, *, f_ext=None, wind=None) -> tuple[dict, dict]:
        """One cascade step.

        Inputs:
        - ``dt``: time since the previous call (s, >= 0; 0 = evaluate without integrating).
        - ``cmd``: (4,) [vx, vy, vz (world ENU, m/s), ψ̇ (rad/s)].
        - ``state``: vehicle state dict (``position``, ``velocity`` world ENU; ``quaternion``
          [w, x, y, z] body FLU→world ENU; ``angular_velocity`` body FLU; ``yaw``; optional
          ``acceleration`` world ENU m/s², ``rotor_speed`` rad/s (the observer),
          ``attach_point`` world ENU m, ``cable_force`` (3,) world ENU N, the cable's force on
          the vehicle at the attachment point (the moment feed-forward)); other keys are not
          used.
        - ``f_ext``: optional (3,) world ENU force (N) expected at the attachment point (a known
          static load): its opposite is added to the thrust vector (feed-forward).
        - ``wind``: accepted for interface symmetry with the X-Cell stage; not used.

        Returns ``(actuators, attitude_target)``: ``{"rotor_speeds": [Ω_c,1..4] rad/s}`` and
        ``{"quaternion": [w, x, y, z] body→world, "yaw_rate": rad/s, "thrust": N along body +z}``.
        """
        if dt < 0:
            raise ValueError(f"dt must be >= 0 s, got {dt}")
        cmd = np.asarray(cmd, dtype=float).reshape(-1)
        if cmd.shape != (4,) or not np.all(np.isfinite(cmd)):
            raise ValueError(f"cmd: expected [vx, vy, vz, yaw_rate] (4 finite floats), got {cmd!r}")
        v_c, r_c = cmd[:3], float(cmd[3])
        v = np.asarray(state["velocity"], dtype=float)
        q = np.asarray(state["quaternion"], dtype=float)
        q = q / np.linalg.norm(q)
        w = np.asarray(state["angular_velocity"], dtype=float)
        psi = float(state.get("yaw", yaw_of_quaternion(q)))
        R = quat_to_matrix(q)
        m, g = self.m, self.g

        # --- heading reference -------------------------------------------------------
        if self.psi_ref is None:
            self.psi_ref = psi
        lead = wrap_pi(self.psi_ref + r_c * dt - psi)
        lead = min(max(lead, -self.c.max_yaw_lead), self.c.max_yaw_lead)
        self.psi_ref = wrap_pi(psi + lead)

        Rz = _rz(psi)
        c = self.c
        # --- force hint: horizontal part turned with the heading ------------------------
        if f_ext is not None and c.load_hint == "heading":
            if self.psi_hint is None:
                self.psi_hint = psi
            f_ext = np.asarray(f_ext, dtype=float).reshape(3).copy()
            f_ext[:2] = _rz(psi - self.psi_hint)[:2, :2] @ f_ext[:2]
        # --- external-force observer (replaces the f_ext hint on its axes) ----------------
        f_moment = f_ext
        if c.load_observer_tau > 0.0:
            f_ext = self._observe(dt, state, f_ext, v, R, Rz)
            f_moment = self.f_obs
        if c.moment_force == "measured" and state.get("cable_force") is not None:
            f_moment = state["cable_force"]

        # --- velocity loops (heading frame P, world-frame I) ---------------------------
        e = v_c - v
        e_i = e
        if c.ref_tau_h > 0.0:  # 2-DOF PI: the integrators see a lagged (heading-frame) command
            vh_c = Rz.T @ v_c
            if self.ref_h is None:
                self.ref_h = (Rz.T @ v)[:2].copy()
            if dt > 0.0:
                self.ref_h += (1.0 - math.exp(-dt / c.ref_tau_h)) * (vh_c[:2] - self.ref_h)
            e_i = e.copy()
            e_i[:2] = Rz[:2, :2] @ self.ref_h - v[:2]
        a_d = Rz @ (self.k_v * (Rz.T @ e)) + self.i_v
        F = m * (a_d + np.array([0.0, 0.0, g]))
        if f_ext is not None:
            F = F - np.asarray(f_ext, dtype=float)
        if self.c.drag_feedforward:
            F = F + self._drag(v_c, Rz)
        # tilt limit
        fz = max(F[2], self.T_min * math.cos(self.c.max_tilt))
        fh = F[:2]
        fh_max = fz * math.tan(self.c.max_tilt)
        nh = float(np.hypot(fh[0], fh[1]))
        tilt_sat = nh > fh_max
        if tilt_sat:
            fh = fh * (fh_max / nh)
        F = np.array([fh[0], fh[1], fz])
        Fn = float(np.linalg.norm(F))
        T_cmd = min(max(Fn, self.T_min), self.T_max)
        thrust_sat_hi = Fn >= self.T_max
        thrust_sat_lo = Fn <= self.T_min
        if thrust_sat_hi:  # keep the vertical component first: shrink the horizontal part
            fh_ok = math.sqrt(max(self.T_max**2 - F[2] ** 2, 0.0))
            nh = float(np.hypot(F[0], F[1]))
            if nh > fh_ok and nh > 0:
                F[:2] *= fh_ok / nh
                tilt_sat = True
            F *= min(1.0, self.T_max / float(np.linalg.norm(F)))

        # anti-windup: integrate unless pushing further into a saturation
        if dt > 0:
            di = self.k_vi * np.clip(e_i, -self.i_band, self.i_band) * dt
            if tilt_sat or thrust_sat_hi:
                for k in (0, 1):
                    if di[k] * F[k] > 0:
                        di[k] = 0.0
            if (thrust_sat_hi and di[2] > 0) or (thrust_sat_lo and di[2] < 0):
                di[2] = 0.0
            self.i_v = np.clip(self.i_v + di, -self.i_max, self.i_max)

        # --- attitude target --------------------------------------------------------
        zb = F / float(np.linalg.norm(F))
        dh = _rz(self.psi_ref).T @ zb
        roll_d = math.atan2(-dh[1], math.hypot(dh[0], dh[2]))
        pitch_d = math.atan2(dh[0], dh[2])
        q_d = euler_to_quat(roll_d, pitch_d, self.psi_ref)
        target = {"quaternion": q_d.tolist(), "yaw_rate": r_c, "thrust": T_cmd}

        # --- attitude loop --------------------------------------------------------------
        qe = quat_mul(_conj(q), q_d)
        if qe[0] < 0:
            qe = -qe
        sv = float(np.linalg.norm(qe[1:]))
        rotvec = (2.0 * math.atan2(sv, qe[0]) / sv) * qe[1:] if sv > 1e-12 else 2.0 * qe[1:]
        w_d = self.k_att * rotvec + r_c * R.T[:, 2]
        w_d = np.clip(w_d, -self.max_rate, self.max_rate)

        # --- rate loop --------------------------------------------------------------
        ew = w_d - w
        alpha = self.k_rate * ew + self.i_w
        tau = self.J * alpha + np.cross(w, self.J * w)
        if c.moment_feedforward and f_moment is not None and state.get("attach_point") is not None:
            r_b = R.T @ (np.asarray(state["attach_point"], dtype=float) - np.asarray(state["position"], dtype=float))
            tau = tau - np.cross(r_b, R.T @ np.asarray(f_moment, dtype=float))

        # --- mixer ------------------------------------------------------------------
        T_mix = min(max(float(F @ R[:, 2]), self.T_min), self.T_max)
        t_base = self.A_inv @ np.array([T_mix, tau[0], tau[1], 0.0])
        t_yaw = self.A_inv @ np.array([0.0, 0.0, 0.0, tau[2]])
        s = 1.0
        lo, hi = self.t_rotor_min, self.t_rotor_max
        for i in range(4):
            if t_yaw[i] > 0 and t_base[i] + t_yaw[i] > hi:
                s = min(s, max(0.0, (hi - t_base[i]) / t_yaw[i]))
            elif t_yaw[i] < 0 and t_base[i] + t_yaw[i] < lo:
                s = min(s, max(0.0, (lo - t_base[i]) / t_yaw[i]))
        t_rot = t_base + s * t_yaw
        mix_sat = s < 1.0 or bool(np.any(t_rot > hi) or np.any(t_rot < lo))
        t_rot = np.clip(t_rot, lo, hi)
        if dt > 0 and not mix_sat:
            self.i_w = np.clip(self.i_w + self.k_rate_i * ew * dt, -self.rate_i_max, self.rate_i_max)
        self.T_prev = float(t_rot.sum())
        rotor_speeds = np.sqrt(t_rot / self.kt)
        return {"rotor_speeds": rotor_speeds.tolist()}, target
