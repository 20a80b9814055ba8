"""X-Cell adaptation stage: world velocity command → helicopter inputs (models/xcell.md §8).

The paper's kinematic controller outputs a world-frame velocity command per UAV; this stage turns
it into the X-Cell's blade-pitch inputs through a frame change and a PID cascade:

1. world ENU command [vx, vy, vz, ψ̇] → NED (via :mod:`barlift.sims.frames`) → heading frame
   (rotation by the measured yaw only, §8.1);
2. velocity loops (PI, §8.5) → pitch/roll attitude targets around the trim attitude; vertical
   velocity loop (PI + climb feed-forward, §8.3) → collective around the trim collective;
   heading hold with integral action (§8.6) → yaw-rate target;
3. attitude loops (P on attitude, D on rate, §8.4) → cyclic; yaw-rate loop (the gyro, §8.6) +
   collective→pedal cross-feed → pedal.

Trim feed-forward (collective, cyclics, pedal, roll, pitch) comes from the model's own trim
solver, tabulated on airspeed along the heading and interpolated on the estimated airspeed
(ground velocity minus an optional wind estimate; without one, ground velocity). Every
integrator has a bound and conditional anti-windup (it stops integrating while its output is
saturated in the direction of its error); every output is saturated. A steady external load
(e.g. the cable, ~25 N down at the attachment point) is absorbed by the integrators; an optional
force hint ``f_ext`` adds its static feed-forward (collective and tilt).

Gains: the worked example of xcell.md §8.7 except the integral gains, raised from
K_vi = 0.02, k_wi = 0.012 to 0.05 and 0.03 so that a 5.5 m/s wind onset is absorbed within
~6 s (drift < 0.1 m/s). To keep step overshoot low with the larger integrators the velocity
loops are 2-DOF PI: the proportional term acts on (command − measured), the integrators on
(reference model − measured), the reference model being a first-order lag of the command
(``ref_tau_h`` = 0.8 s, ``ref_tau_v`` = 0.3 s, close to the closed-loop responses), so a
command step winds up no integral. Measured (tests/test_xcell_closed_loop.py, model at 1 ms,
controller at 5 ms): 2 m/s north step 90 % in 1.83 s, 2 % overshoot; east 1.66 s, 11 %;
1 m/s climb 0.91 s, 9 %; with a 25 N load 1.58 s/−1 %, 1.45 s/7 %, 1.04 s/9 %.

Options for a slung load carried through turns and set down (defaults = the behaviour above;
``scenarios/paper.toml`` turns all three on, tests/test_xcell_closed_loop.py measures them):
``ref_frame = "heading"`` filters the integrators' reference in the heading frame (no steady
lag ref_tau_h·ω·v on a command turning with the vehicle); ``load_hint = "heading"`` turns the
horizontal part of the force hint with the vehicle (a world-fixed hint is a disturbance rotating
at the yaw rate, followed with an error (H/T)/|k_u + k_ui/(jω)|); ``load_observer_tau`` > 0 adds
a vertical external-force observer from the measured acceleration, which takes a load change
(the bar set down on stiff cables) that the collective integrator alone absorbs only slowly.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec
import numpy as np
from msgspec import Meta

from barlift.sims import frames
from barlift.sims.xcell import XCellParams, trim


class XCellCascadeParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``[uav.N.xcell_cascade]``: X-Cell adaptation-stage gains and limits (xcell.md §8.7)."""

    period: Annotated[float, Meta(gt=0.0, le=0.1, description="update period, s")] = 0.005
    # velocity loops (heading frame) -> attitude targets
    k_u: Annotated[float, Meta(ge=0.0, description="forward velocity -> pitch, rad/(m/s)")] = 0.1
    k_ui: Annotated[float, Meta(ge=0.0, description="forward velocity integral -> pitch, rad/m")] = 0.05
    k_v: Annotated[float, Meta(ge=0.0, description="lateral velocity -> roll, rad/(m/s)")] = 0.1
    k_vi: Annotated[float, Meta(ge=0.0, description="lateral velocity integral -> roll, rad/m")] = 0.05
    tilt_max: Annotated[float, Meta(gt=0.0, le=1.0, description="roll/pitch target limit, rad")] = 0.4363
    tilt_int_max: Annotated[float, Meta(ge=0.0, description="authority of each velocity integrator, rad")] = 0.2
    ref_tau_h: Annotated[float, Meta(ge=0.0, description="time constant of the horizontal reference model seen by the integrators, s (0 = raw command)")] = 0.8
    #: frame in which the horizontal reference model filters the command. "world": the NED
    #: command is filtered, so a command that turns with the vehicle (a coordinated turn at
    #: rate ω, speed v) is followed with a steady lag of ≈ ref_tau_h·ω·v toward the turn's
    #: centre — the integrators converge on the lagging reference. "heading": the command is
    #: filtered in the heading frame the loops act in (the reference turns with the measured
    #: yaw), so a command constant in that frame has no steady lag; steps are filtered as before.
    ref_frame: Annotated[
        Literal["world", "heading"],
        Meta(description="frame of the horizontal reference model: 'world' (NED) or 'heading' (turns with the yaw)"),
    ] = "world"
    #: how the horizontal part of the force hint ``f_ext`` is held. "world": as given (world
    #: ENU). "heading": it turns with the vehicle — rotated by the heading change since the
    #: first update — for a load whose pull is fixed relative to the heading (a slung load
    #: carried in a formation whose line the vehicle heads along): a world-fixed hint then
    #: becomes, in the loops' frame, a disturbance rotating at the yaw rate that the integrators
    #: follow only with a lag (≈ hint tilt·ω/k_ui). "vertical": only the vertical component.
    load_hint: Annotated[
        Literal["world", "heading", "vertical"],
        Meta(description="horizontal part of the f_ext hint: 'world' (as given), 'heading' (turns with the yaw) or 'vertical' (dropped)"),
    ] = "world"
    # vertical channel -> collective
    k_w: Annotated[float, Meta(ge=0.0, description="vertical velocity -> collective, rad/(m/s)")] = 0.012
    k_wi: Annotated[float, Meta(ge=0.0, description="vertical velocity integral -> collective, rad/m")] = 0.03
    k_ff_climb: Annotated[float, Meta(ge=0.0, description="climb-rate feed-forward, rad/(m/s) (0.35 deg)")] = 0.0061087
    ref_tau_v: Annotated[float, Meta(ge=0.0, description="time constant of the vertical reference model seen by the integrator, s (0 = raw command)")] = 0.3
    # acceleration feed-forward: the filtered rate of change of the velocity command, turned
    # into tilt (a/g) — removes the velocity loops' lag on smoothly varying commands (turns)
    k_acc_ff: Annotated[float, Meta(ge=0.0, le=2.0, description="gain of the command-acceleration feed-forward (0 = off)")] = 0.0
    acc_ff_tau: Annotated[float, Meta(gt=0.0, description="low-pass time constant of the command derivative, s")] = 0.3
    acc_ff_max: Annotated[float, Meta(ge=0.0, description="bound of the feed-forward acceleration, m/s^2")] = 1.5
    col_int_max: Annotated[float, Meta(ge=0.0, description="authority of the collective integrator, rad")] = 0.1
    #: vertical load observer: the external vertical force is estimated from the measured
    #: (kinematic) acceleration, m·a_z − (T̂·cos φ cos θ − m g), T̂ the thrust estimate of the
    #: previous collective, low-pass filtered with this time constant, and replaces the vertical
    #: part of the force hint (it starts at the hint). Without it a load change — a slung load
    #: set down — is absorbed only by the collective integrator: against a cable of stiffness
    #: k_c the vehicle then descends at ≈ v_c·I/(I + k_c), I = k_wi·∂T/∂col ≈ 33 N/m, i.e. it
    #: hardly moves while the cable unloads. The horizontal part of the hint is left as
    #: ``load_hint`` makes it. Needs ``state["acceleration"]`` (world ENU, kinematic). 0 = off.
    load_observer_tau: Annotated[float, Meta(ge=0.0, description="time constant of the vertical external-force observer, s (0 = off)")] = 0.0
    load_observer_max: Annotated[float, Meta(gt=0.0, description="bound of the observed vertical external force, N")] = 80.0
    collective_min: Annotated[float, Meta(description="collective limit, rad")] = -0.1
    collective_max: Annotated[float, Meta(description="collective limit, rad")] = 0.3
    # attitude loops -> cyclic
    k_phi: Annotated[float, Meta(ge=0.0, description="roll error -> lateral cyclic, rad/rad")] = 0.14
    k_p: Annotated[float, Meta(ge=0.0, description="roll rate -> lateral cyclic, rad/(rad/s)")] = 0.01
    k_theta: Annotated[float, Meta(ge=0.0, description="pitch error -> longitudinal cyclic, rad/rad")] = 0.10
    k_q: Annotated[float, Meta(ge=0.0, description="pitch rate -> longitudinal cyclic, rad/(rad/s)")] = 0.01
    k_att_i: Annotated[float, Meta(ge=0.0, description="attitude error integral -> cyclic, rad/(rad s)")] = 0.0
    cyclic_max: Annotated[float, Meta(gt=0.0, description="cyclic limit (each axis), rad")] = 0.15
    # yaw
    k_r: Annotated[float, Meta(ge=0.0, description="yaw-rate error -> pedal, rad/(rad/s)")] = 0.07
    k_psi: Annotated[float, Meta(ge=0.0, description="heading error -> yaw-rate target, 1/s")] = 2.0
    k_psi_i: Annotated[float, Meta(ge=0.0, description="heading error integral -> yaw-rate target, 1/s^2")] = 0.5
    psi_err_max: Annotated[float, Meta(gt=0.0, description="heading error limit (reference is dragged), rad")] = 0.5
    psi_int_max: Annotated[float, Meta(ge=0.0, description="authority of the heading integrator, rad/s")] = 0.5
    yaw_rate_max: Annotated[float, Meta(gt=0.0, description="yaw-rate target limit, rad/s")] = 2.0
    ped_col_cross: Annotated[float, Meta(ge=0.0, description="collective -> pedal cross-feed, rad/rad")] = 1.4
    pedal_min: Annotated[float, Meta(description="pedal limit, rad")] = -0.35
    pedal_max: Annotated[float, Meta(description="pedal limit, rad")] = 0.35
    # trim schedule
    trim_airspeeds: list[float] = msgspec.field(
        default_factory=lambda: [-6.0, -3.0, 0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 20.0]
    )


_TRIM_KEYS = ("collective", "lon", "lat", "pedal", "roll", "pitch", "throttle", "thrust", "dT_dcol")


def trim_table(params: XCellParams, airspeeds, *, rho: float, g: float) -> dict:
    """Trims at the given forward airspeeds (m/s, sorted). Returns {key: array} for
    :data:`_TRIM_KEYS` plus ``airspeed``; ``dT_dcol`` (N/rad) is the closed-form thrust
    sensitivity ρ(ΩR)²A·(8/3)·aσλ0/(16λ0 + aσ) (xcell.md §6.3)."""
    vs = sorted(float(v) for v in airspeeds)
    if not vs:
        raise ValueError("trim_airspeeds: expected at least one airspeed")
    res: dict = {k: [] for k in _TRIM_KEYS}
    sig = params.blades_mr * params.c_mr / (math.pi * params.r_mr)
    asig = params.a_mr * sig
    qd = rho * (params.omega_nom * params.r_mr) ** 2 * math.pi * params.r_mr**2
    # continuation outward from hover
    order = sorted(range(len(vs)), key=lambda i: abs(vs[i]))
    tps: dict = {}
    prev_pos = prev_neg = None
    for i in order:
        v = vs[i]
        guess = prev_pos if v >= 0 else prev_neg
        try:
            tp = trim(params, rho=rho, g=g, airspeed=v, guess=guess)
        except RuntimeError:
            tp = trim(params, rho=rho, g=g, airspeed=v)
        tps[i] = tp
        if v >= 0:
            prev_pos = tp
        if v <= 0:
            prev_neg = tp
    for i in range(len(vs)):
        tp = tps[i]
        lam = tp["lambda0"]
        tp = dict(tp, dT_dcol=qd * 8.0 / 3.0 * asig * lam / (16.0 * lam + asig))
        for k in _TRIM_KEYS:
            res[k].append(float(tp[k]))
    out = {k: np.array(v) for k, v in res.items()}
    out["airspeed"] = np.array(vs)
    return out


def _clamp(x, lo, hi):
    return lo if x < lo else (hi if x > hi else x)


class XCellAdaptation:
    """Frame change + PID cascade for the X-Cell (xcell.md §8).

    Constructor: ``cascade`` (:class:`XCellCascadeParams`), ``params`` (:class:`XCellParams` of the
    flown model, used for its trim table), ``rho`` (kg/m³), ``g`` (m/s²). Builds the trim table
    (a few tens of ms)."""

    def __init__(self, cascade: XCellCascadeParams, params: XCellParams, *, rho: float, g: float):
        if not isinstance(cascade, XCellCascadeParams):
            raise TypeError(f"cascade: expected XCellCascadeParams, got {type(cascade).__name__}")
        if not isinstance(params, XCellParams):
            raise TypeError(f"params: expected XCellParams, got {type(params).__name__}")
        c = cascade
        if c.collective_min >= c.collective_max:
            raise ValueError("collective_min: expected < collective_max")
        if c.pedal_min >= c.pedal_max:
            raise ValueError("pedal_min: expected < pedal_max")
        self.c = cascade
        self.params = params
        self.rho, self.g = float(rho), float(g)
        self.mass = params.mass
        self.table = trim_table(params, c.trim_airspeeds, rho=self.rho, g=self.g)
        self.reset()

    def reset(self) -> None:
        """Zero the integrators; the heading reference is taken from the next state."""
        self.i_u = self.i_v = self.i_w = 0.0
        self.i_phi = self.i_theta = 0.0
        self.i_psi = 0.0
        self.psi_ref: float | None = None
        #: reference-model state: NED (ref_frame "world") or heading-frame u, v and w down ("heading")
        self.ref: np.ndarray | None = None
        self.psi_hint: float | None = None  # heading at the first update (load_hint "heading")
        self.vc_prev: np.ndarray | None = None  # previous command (NED) and its filtered rate
        self.acc_ff = np.zeros(3)
        self.f_obs: float | None = None  # observed vertical external force, ENU (up +), N
        self.thrust_prev: float | None = None  # thrust estimate of the previous collective, N

    def feedforward(self, airspeed: float) -> dict:
        """Trim values (rad, N) interpolated at a forward airspeed (m/s), clamped to the table."""
        t = self.table
        return {k: float(np.interp(airspeed, t["airspeed"], t[k])) for k in _TRIM_KEYS}

    def update(self, dt: float, cmd, state: dict, *, f_ext=None, wind=None) -> tuple[dict, dict]:
        """One controller step.

        Inputs: ``dt`` (s, time since the previous update, normally ``cascade.period``); ``cmd``
        (4,) = [vx, vy, vz] world ENU velocity command (m/s) and the yaw-rate command (rad/s, ENU,
        counter-clockwise seen from above); ``state``: the :meth:`barlift.sims.xcell.XCell.state`
        dict (``velocity`` ENU m/s, ``quaternion`` [w, x, y, z] FLU→ENU, ``angular_velocity`` body
        FLU rad/s; others unused); optional ``f_ext`` (3,) world ENU force (N) expected at the
        attachment point (feed-forward hint); optional ``wind`` (3,) ENU m/s estimate (airspeed
        for the trim schedule).

        Returns (actuators, attitude_target): actuators ``collective, lon, lat, pedal`` (rad) and
        ``throttle`` (0..1, the trim throttle: informational, the model's governor sets the real
        one); attitude_target ``quaternion`` [w, x, y, z] body FLU → world ENU (roll/pitch targets
        and the heading reference), ``yaw_rate`` (rad/s, ENU z), ``thrust`` (N along body +z,
        estimated from the collective)."""
        c = self.c
        if not dt > 0.0:
            raise ValueError(f"dt: expected > 0 s, got {dt!r}")
        cmd = np.asarray(cmd, dtype=float)
        if cmd.shape != (4,) or not np.all(np.isfinite(cmd)):
            raise ValueError(f"cmd: expected 4 finite numbers [vx, vy, vz, yaw_rate], got {cmd!r}")
        # --- measured state, NED/FRD ------------------------------------------------------
        v_ned = frames.world_vec(state["velocity"])
        q_ned = frames.attitude(state["quaternion"])
        phi, theta, psi = frames.quat_to_euler(q_ned)
        p, q, r = frames.body_vec(state["angular_velocity"])
        # --- command, NED ---------------------------------------------------------------------
        vc = frames.world_vec(cmd[:3])
        psidot_c = float(frames.world_vec([0.0, 0.0, cmd[3]])[2])
        # --- heading frame --------------------------------------------------------------------
        cy, sy = math.cos(psi), math.sin(psi)
        u_h = cy * v_ned[0] + sy * v_ned[1]
        v_h = -sy * v_ned[0] + cy * v_ned[1]
        w_d = v_ned[2]
        uc = cy * vc[0] + sy * vc[1]
        vcl = -sy * vc[0] + cy * vc[1]
        wc = vc[2]
        if wind is not None:
            wn = frames.world_vec(wind)
            u_air = cy * (v_ned[0] - wn[0]) + sy * (v_ned[1] - wn[1])
        else:
            u_air = u_h
        ff = self.feedforward(u_air)
        col0, lon0, lat0, ped0 = ff["collective"], ff["lon"], ff["lat"], ff["pedal"]
        phi0, theta0 = ff["roll"], ff["pitch"]
        dtdc = ff["dT_dcol"]
        mg = self.mass * self.g
        observe = c.load_observer_tau > 0.0
        if observe:
            acc = state.get("acceleration")
            if self.f_obs is None:
                self.f_obs = 0.0 if f_ext is None else float(f_ext[2])
            elif self.thrust_prev is not None and acc is not None:
                resid = self.mass * float(acc[2]) - self.thrust_prev * math.cos(phi) * math.cos(theta) + mg
                self.f_obs += (1.0 - math.exp(-dt / c.load_observer_tau)) * (resid - self.f_obs)
                self.f_obs = _clamp(self.f_obs, -c.load_observer_max, c.load_observer_max)
            if f_ext is None:
                f_ext = np.zeros(3)
        if f_ext is not None:
            fn = np.array(frames.world_vec(f_ext), dtype=float)
            if observe:
                fn[2] = -self.f_obs  # NED: down +
            if c.load_hint == "vertical":
                fn[0] = fn[1] = 0.0
            elif c.load_hint == "heading":  # horizontal part turns with the vehicle
                if self.psi_hint is None:
                    self.psi_hint = psi
                dpsi = psi - self.psi_hint
                ch, sh = math.cos(dpsi), math.sin(dpsi)
                fn[0], fn[1] = ch * fn[0] - sh * fn[1], sh * fn[0] + ch * fn[1]
            f_fwd = cy * fn[0] + sy * fn[1]
            f_right = -sy * fn[0] + cy * fn[1]
            theta0 += math.atan2(f_fwd, mg + fn[2])
            phi0 -= math.atan2(f_right, mg + fn[2])
            col0 += fn[2] / dtdc
        # --- reference model seen by the integrators (2-DOF PI: no integrator wind-up on steps)
        heading_ref = c.ref_frame == "heading"
        if self.ref is None:
            self.ref = np.array([u_h, v_h, w_d] if heading_ref else v_ned, dtype=float)
        ref = self.ref
        ah = 1.0 - math.exp(-dt / c.ref_tau_h) if c.ref_tau_h > 0.0 else 1.0
        av = 1.0 - math.exp(-dt / c.ref_tau_v) if c.ref_tau_v > 0.0 else 1.0
        if heading_ref:
            ref[0] += ah * (uc - ref[0])
            ref[1] += ah * (vcl - ref[1])
        else:
            ref[0] += ah * (vc[0] - ref[0])
            ref[1] += ah * (vc[1] - ref[1])
        ref[2] += av * (vc[2] - ref[2])
        # --- command acceleration feed-forward (filtered derivative of the command, NED) ---------
        if c.k_acc_ff > 0.0:
            if self.vc_prev is None:
                self.vc_prev = np.array(vc, dtype=float)
            # clip the raw rate first: a command step contributes almost nothing, a smooth
            # command (a turn at constant speed) its full acceleration
            a_raw = np.clip((np.asarray(vc) - self.vc_prev) / dt, -c.acc_ff_max, c.acc_ff_max)
            self.vc_prev = np.array(vc, dtype=float)
            self.acc_ff += (1.0 - math.exp(-dt / c.acc_ff_tau)) * (a_raw - self.acc_ff)
            a = self.acc_ff * c.k_acc_ff
            a_fwd = cy * a[0] + sy * a[1]
            a_right = -sy * a[0] + cy * a[1]
            theta0 -= math.atan2(a_fwd, self.g)
            phi0 += math.atan2(a_right, self.g)
        # --- velocity loops -> attitude targets -----------------------------------------------
        e_u = uc - u_h
        e_v = vcl - v_h
        if heading_ref:
            ei_u = ref[0] - u_h
            ei_v = ref[1] - v_h
        else:
            ei_u = cy * ref[0] + sy * ref[1] - u_h
            ei_v = -sy * ref[0] + cy * ref[1] - v_h
        tm = c.tilt_max
        th_raw = theta0 - c.k_u * e_u - c.k_ui * self.i_u
        th_cmd = _clamp(th_raw, -tm, tm)
        if th_raw == th_cmd or (th_raw > tm and ei_u > 0) or (th_raw < -tm and ei_u < 0):
            self.i_u = self._int(self.i_u, ei_u, dt, c.k_ui, c.tilt_int_max)
        ph_raw = phi0 + c.k_v * e_v + c.k_vi * self.i_v
        ph_cmd = _clamp(ph_raw, -tm, tm)
        if ph_raw == ph_cmd or (ph_raw > tm and ei_v < 0) or (ph_raw < -tm and ei_v > 0):
            self.i_v = self._int(self.i_v, ei_v, dt, c.k_vi, c.tilt_int_max)
        # --- vertical channel -> collective ---------------------------------------------------
        e_w = w_d - wc
        ei_w = w_d - ref[2]
        tilt = max(math.cos(phi) * math.cos(theta), 0.5)
        tilt0 = math.cos(phi0) * math.cos(theta0)
        col_raw = col0 * tilt0 / tilt + c.k_ff_climb * (-wc) + c.k_w * e_w + c.k_wi * self.i_w
        col = _clamp(col_raw, c.collective_min, c.collective_max)
        if col_raw == col or (col_raw > col and ei_w < 0) or (col_raw < col and ei_w > 0):
            self.i_w = self._int(self.i_w, ei_w, dt, c.k_wi, c.col_int_max)
        # --- heading -> yaw-rate target -------------------------------------------------------
        if self.psi_ref is None:
            self.psi_ref = psi
        self.psi_ref = frames.wrap_pi(self.psi_ref + psidot_c * dt)
        e_psi = frames.wrap_pi(self.psi_ref - psi)
        if abs(e_psi) > c.psi_err_max:  # drag the reference: no wind-up of the heading error
            e_psi = math.copysign(c.psi_err_max, e_psi)
            self.psi_ref = frames.wrap_pi(psi + e_psi)
        r_raw = psidot_c + c.k_psi * e_psi + c.k_psi_i * self.i_psi
        r_cmd = _clamp(r_raw, -c.yaw_rate_max, c.yaw_rate_max)
        if r_raw == r_cmd:
            self.i_psi = self._int(self.i_psi, e_psi, dt, c.k_psi_i, c.psi_int_max)
        # --- attitude loops -> cyclic, yaw-rate loop -> pedal -----------------------------------
        e_phi = ph_cmd - phi
        e_th = th_cmd - theta
        lat_raw = lat0 + c.k_phi * e_phi - c.k_p * p + c.k_att_i * self.i_phi
        lon_raw = lon0 + c.k_theta * e_th - c.k_q * q + c.k_att_i * self.i_theta
        lat = _clamp(lat_raw, -c.cyclic_max, c.cyclic_max)
        lon = _clamp(lon_raw, -c.cyclic_max, c.cyclic_max)
        if c.k_att_i > 0.0:
            if lat == lat_raw:
                self.i_phi = self._int(self.i_phi, e_phi, dt, c.k_att_i, c.cyclic_max)
            if lon == lon_raw:
                self.i_theta = self._int(self.i_theta, e_th, dt, c.k_att_i, c.cyclic_max)
        ped = _clamp(ped0 + c.k_r * (r_cmd - r) + c.ped_col_cross * (col - col0), c.pedal_min, c.pedal_max)
        # --- outputs ------------------------------------------------------------------------------
        actuators = {"collective": col, "lon": lon, "lat": lat, "pedal": ped, "throttle": ff["throttle"]}
        q_t = frames.attitude(frames.euler_to_quat(ph_cmd, th_cmd, self.psi_ref))
        thrust = ff["thrust"] + dtdc * (col - col0)
        # the observer's T̂: thrust of this collective linearised about the unloaded trim, less
        # the collective the climb's inflow takes (the climb feed-forward, at the measured rate)
        self.thrust_prev = ff["thrust"] + dtdc * (col - ff["collective"] - c.k_ff_climb * (-w_d))
        target = {
            "quaternion": q_t.tolist(),
            "yaw_rate": float(frames.world_vec([0.0, 0.0, r_cmd])[2]),
            "thrust": float(thrust),
        }
        return actuators, target

    @staticmethod
    def _int(i, e, dt, k, authority):
        i += e * dt
        if k > 0.0:
            lim = authority / k
            i = _clamp(i, -lim, lim)
        return i
