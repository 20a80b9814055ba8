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

Options for a slung load carried through turns and set down, all three on by default (issue 14:
one set of defaults per vehicle for every campaign family; README "Terms beyond the paper's
law"; ``ref_frame = "world"``, ``load_hint = "world"``, ``load_observer_tau = 0`` give the plain
cascade above; tests/test_xcell_closed_loop.py measures them):
``ref_frame = "heading"`` filters the integrators' reference in the heading frame (no steady
lag ref_tau_h·ω·v on a command turning with the vehicle); ``load_hint = "heading"`` turns the
horizontal part of the force hint with the vehicle (a world-fixed hint is a disturbance rotating
at the yaw rate, followed with an error (H/T)/|k_u + k_ui/(jω)|); ``load_observer_tau`` > 0 adds
a vertical external-force observer from the measured acceleration, which takes a load change
(the bar set down on stiff cables) that the collective integrator alone absorbs only slowly.

One update is one compiled call (:func:`_cascade`, numba; ≈ 7 µs instead of ≈ 53 µs in Python,
outputs and integrator states equal bit for bit to the former Python implementation on random
inputs when it was compiled), with the frame maps of :mod:`barlift.sims.frames` (``nb_*``).
"""

from __future__ import annotations

import math
from math import isfinite
from typing import Annotated, Literal

import msgspec
import numpy as np
from msgspec import Meta
from numba import njit

from barlift.sims.frames import (
    nb_attitude,
    nb_body_vec,
    nb_euler_to_quat,
    nb_quat_to_euler,
    nb_world_vec,
    nb_wrap_pi,
)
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
    ] = "heading"
    #: how the horizontal part of the force hint ``f_ext`` is held. "world": as given (world
    #: ENU). "heading": it turns with the vehicle — rotated by the heading change since the
    #: first update — for a load whose pull is fixed relative to the heading (a slung load
    #: carried in a formation whose line the vehicle heads along): a world-fixed hint then
    #: becomes, in the loops' frame, a disturbance rotating at the yaw rate that the integrators
    #: follow only with a lag (≈ hint tilt·ω/k_ui). "vertical": only the vertical component.
    load_hint: Annotated[
        Literal["world", "heading", "vertical"],
        Meta(description="horizontal part of the f_ext hint: 'world' (as given), 'heading' (turns with the yaw) or 'vertical' (dropped)"),
    ] = "heading"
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
    load_observer_tau: Annotated[float, Meta(ge=0.0, description="time constant of the vertical external-force observer, s (0 = off)")] = 0.3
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


_ZERO3 = (0.0, 0.0, 0.0)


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


@njit(cache=True)
def _clamp(x, lo, hi):
    return lo if x < lo else (hi if x > hi else x)


@njit(cache=True)
def _integrate(i, e, dt, k, authority):
    """Integrator step with its bound: authority / k (the most the term k·i may contribute)."""
    i += e * dt
    if k > 0.0:
        lim = authority / k
        i = _clamp(i, -lim, lim)
    return i


#: the cascade's numeric parameters, in the order of the kernel's parameter vector
#: (``ref_heading`` 0/1 and ``hint_mode`` 0 world / 1 heading / 2 vertical encode the options)
_P_FIELDS = (
    "k_u", "k_ui", "k_v", "k_vi", "tilt_max", "tilt_int_max", "ref_tau_h", "ref_heading", "hint_mode",
    "k_w", "k_wi", "k_ff_climb", "ref_tau_v", "k_acc_ff", "acc_ff_tau", "acc_ff_max", "col_int_max",
    "load_observer_tau", "load_observer_max", "collective_min", "collective_max", "k_phi", "k_p", "k_theta",
    "k_q", "k_att_i", "cyclic_max", "k_r", "k_psi", "k_psi_i", "psi_err_max", "psi_int_max", "yaw_rate_max",
    "ped_col_cross", "pedal_min", "pedal_max", "mass", "g",
)
_HINT_MODES = ("world", "heading", "vertical")
#: the cascade's state vector (NaN = not set yet): integrators, heading reference, reference
#: model (3), heading at the first update, previous command (3), command-acceleration filter (3),
#: observed vertical force, thrust estimate of the previous collective
_S_FIELDS = ("i_u", "i_v", "i_w", "i_phi", "i_theta", "i_psi", "psi_ref", "ref_0", "ref_1", "ref_2", "psi_hint",
             "vc_prev_0", "vc_prev_1", "vc_prev_2", "acc_ff_0", "acc_ff_1", "acc_ff_2", "f_obs", "thrust_prev")
_IU, _IV, _IW, _IPHI, _ITH, _IPSI, _PSIREF, _REF, _PSIHINT, _VCP, _ACC, _FOBS, _TP = (
    0, 1, 2, 3, 4, 5, 6, 7, 10, 11, 14, 17, 18)


@njit(cache=True)
def _cascade(P, tbl, S, dt, cmd, vel, quat, omega, acc, has_acc, fext, has_f, wind, has_wind, out):
    """One cascade step (:meth:`XCellAdaptation.update`), compiled. P: parameters
    (:data:`_P_FIELDS`); tbl (10, n): airspeed, then the trim rows of :data:`_TRIM_KEYS`; S:
    state (:data:`_S_FIELDS`, updated in place); cmd (4,) ENU + yaw rate; vel (3,) ENU; quat (4,)
    FLU→ENU; omega (3,) FLU; acc (3,) ENU; fext (3,) ENU N; wind (3,) ENU. out (11,): collective,
    lon, lat, pedal, throttle (rad, 0..1), target quaternion FLU→ENU (4), yaw rate ENU, thrust N."""
    k_u, k_ui, k_v, k_vi, tm, tilt_int_max = P[0], P[1], P[2], P[3], P[4], P[5]
    ref_tau_h, heading_ref, hint_mode = P[6], P[7] > 0.5, int(P[8])
    k_w, k_wi, k_ff_climb, ref_tau_v = P[9], P[10], P[11], P[12]
    k_acc_ff, acc_ff_tau, acc_ff_max, col_int_max = P[13], P[14], P[15], P[16]
    obs_tau, obs_max, col_min, col_max = P[17], P[18], P[19], P[20]
    k_phi, k_p, k_theta, k_q, k_att_i, cyc = P[21], P[22], P[23], P[24], P[25], P[26]
    k_r, k_psi, k_psi_i, psi_err_max, psi_int_max, yr_max = P[27], P[28], P[29], P[30], P[31], P[32]
    ped_cross, ped_min, ped_max, mass, g = P[33], P[34], P[35], P[36], P[37]
    # --- measured state, NED/FRD ------------------------------------------------------
    vn0, vn1, vn2 = nb_world_vec(vel[0], vel[1], vel[2])
    qw, qx, qy, qz = nb_attitude(quat[0], quat[1], quat[2], quat[3])
    phi, theta, psi = nb_quat_to_euler(qw, qx, qy, qz)
    p, q, r = nb_body_vec(omega[0], omega[1], omega[2])
    # --- command, NED ---------------------------------------------------------------------
    vc0, vc1, vc2 = nb_world_vec(cmd[0], cmd[1], cmd[2])
    psidot_c = nb_world_vec(0.0, 0.0, cmd[3])[2]
    # --- heading frame --------------------------------------------------------------------
    cy, sy = math.cos(psi), math.sin(psi)
    u_h = cy * vn0 + sy * vn1
    v_h = -sy * vn0 + cy * vn1
    w_d = vn2
    uc = cy * vc0 + sy * vc1
    vcl = -sy * vc0 + cy * vc1
    wc = vc2
    if has_wind:
        wn0, wn1, _ = nb_world_vec(wind[0], wind[1], wind[2])
        u_air = cy * (vn0 - wn0) + sy * (vn1 - wn1)
    else:
        u_air = u_h
    xp = tbl[0]
    col_trim = np.interp(u_air, xp, tbl[1])
    col0 = col_trim
    lon0, lat0, ped0 = np.interp(u_air, xp, tbl[2]), np.interp(u_air, xp, tbl[3]), np.interp(u_air, xp, tbl[4])
    phi0, theta0 = np.interp(u_air, xp, tbl[5]), np.interp(u_air, xp, tbl[6])
    throttle0, thrust0, dtdc = np.interp(u_air, xp, tbl[7]), np.interp(u_air, xp, tbl[8]), np.interp(u_air, xp, tbl[9])
    mg = mass * g
    observe = obs_tau > 0.0
    f0, f1, f2 = fext[0], fext[1], fext[2]
    use_f = has_f
    if observe:
        if math.isnan(S[_FOBS]):
            S[_FOBS] = f2 if has_f else 0.0
        elif not math.isnan(S[_TP]) and has_acc:
            resid = mass * acc[2] - S[_TP] * math.cos(phi) * math.cos(theta) + mg
            S[_FOBS] += (1.0 - math.exp(-dt / obs_tau)) * (resid - S[_FOBS])
            S[_FOBS] = _clamp(S[_FOBS], -obs_max, obs_max)
        if not has_f:
            f0 = f1 = f2 = 0.0
            use_f = True
    if use_f:
        fn0, fn1, fn2 = nb_world_vec(f0, f1, f2)
        if observe:
            fn2 = -S[_FOBS]  # NED: down +
        if hint_mode == 2:
            fn0 = fn1 = 0.0
        elif hint_mode == 1:  # horizontal part turns with the vehicle
            if math.isnan(S[_PSIHINT]):
                S[_PSIHINT] = psi
            dpsi = psi - S[_PSIHINT]
            ch, sh = math.cos(dpsi), math.sin(dpsi)
            fn0, fn1 = ch * fn0 - sh * fn1, sh * fn0 + ch * fn1
        f_fwd = cy * fn0 + sy * fn1
        f_right = -sy * fn0 + cy * fn1
        theta0 += math.atan2(f_fwd, mg + fn2)
        phi0 -= math.atan2(f_right, mg + fn2)
        col0 += fn2 / dtdc
    # --- reference model seen by the integrators (2-DOF PI: no integrator wind-up on steps)
    if math.isnan(S[_REF]):
        if heading_ref:
            S[_REF], S[_REF + 1], S[_REF + 2] = u_h, v_h, w_d
        else:
            S[_REF], S[_REF + 1], S[_REF + 2] = vn0, vn1, vn2
    ah = 1.0 - math.exp(-dt / ref_tau_h) if ref_tau_h > 0.0 else 1.0
    av = 1.0 - math.exp(-dt / ref_tau_v) if ref_tau_v > 0.0 else 1.0
    if heading_ref:
        S[_REF] += ah * (uc - S[_REF])
        S[_REF + 1] += ah * (vcl - S[_REF + 1])
    else:
        S[_REF] += ah * (vc0 - S[_REF])
        S[_REF + 1] += ah * (vc1 - S[_REF + 1])
    S[_REF + 2] += av * (vc2 - S[_REF + 2])
    # --- command acceleration feed-forward (filtered derivative of the command, NED) ---------
    if k_acc_ff > 0.0:
        vc = (vc0, vc1, vc2)
        if math.isnan(S[_VCP]):
            for k in range(3):
                S[_VCP + k] = vc[k]
        # clip the raw rate first: a command step contributes almost nothing, a smooth
        # command (a turn at constant speed) its full acceleration
        bf = 1.0 - math.exp(-dt / acc_ff_tau)
        for k in range(3):
            a_raw = _clamp((vc[k] - S[_VCP + k]) / dt, -acc_ff_max, acc_ff_max)
            S[_VCP + k] = vc[k]
            S[_ACC + k] += bf * (a_raw - S[_ACC + k])
        a0, a1 = S[_ACC] * k_acc_ff, S[_ACC + 1] * k_acc_ff
        a_fwd = cy * a0 + sy * a1
        a_right = -sy * a0 + cy * a1
        theta0 -= math.atan2(a_fwd, g)
        phi0 += math.atan2(a_right, g)
    # --- velocity loops -> attitude targets -----------------------------------------------
    e_u = uc - u_h
    e_v = vcl - v_h
    if heading_ref:
        ei_u = S[_REF] - u_h
        ei_v = S[_REF + 1] - v_h
    else:
        ei_u = cy * S[_REF] + sy * S[_REF + 1] - u_h
        ei_v = -sy * S[_REF] + cy * S[_REF + 1] - v_h
    th_raw = theta0 - k_u * e_u - k_ui * S[_IU]
    th_cmd = _clamp(th_raw, -tm, tm)
    if th_raw == th_cmd or (th_raw > tm and ei_u > 0) or (th_raw < -tm and ei_u < 0):
        S[_IU] = _integrate(S[_IU], ei_u, dt, k_ui, tilt_int_max)
    ph_raw = phi0 + k_v * e_v + k_vi * S[_IV]
    ph_cmd = _clamp(ph_raw, -tm, tm)
    if ph_raw == ph_cmd or (ph_raw > tm and ei_v < 0) or (ph_raw < -tm and ei_v > 0):
        S[_IV] = _integrate(S[_IV], ei_v, dt, k_vi, tilt_int_max)
    # --- vertical channel -> collective ---------------------------------------------------
    e_w = w_d - wc
    ei_w = w_d - S[_REF + 2]
    tilt = max(math.cos(phi) * math.cos(theta), 0.5)
    tilt0 = math.cos(phi0) * math.cos(theta0)
    col_raw = col0 * tilt0 / tilt + k_ff_climb * (-wc) + k_w * e_w + k_wi * S[_IW]
    col = _clamp(col_raw, col_min, col_max)
    if col_raw == col or (col_raw > col and ei_w < 0) or (col_raw < col and ei_w > 0):
        S[_IW] = _integrate(S[_IW], ei_w, dt, k_wi, col_int_max)
    # --- heading -> yaw-rate target -------------------------------------------------------
    if math.isnan(S[_PSIREF]):
        S[_PSIREF] = psi
    S[_PSIREF] = nb_wrap_pi(S[_PSIREF] + psidot_c * dt)
    e_psi = nb_wrap_pi(S[_PSIREF] - psi)
    if abs(e_psi) > psi_err_max:  # drag the reference: no wind-up of the heading error
        e_psi = math.copysign(psi_err_max, e_psi)
        S[_PSIREF] = nb_wrap_pi(psi + e_psi)
    r_raw = psidot_c + k_psi * e_psi + k_psi_i * S[_IPSI]
    r_cmd = _clamp(r_raw, -yr_max, yr_max)
    if r_raw == r_cmd:
        S[_IPSI] = _integrate(S[_IPSI], e_psi, dt, k_psi_i, psi_int_max)
    # --- attitude loops -> cyclic, yaw-rate loop -> pedal -----------------------------------
    e_phi = ph_cmd - phi
    e_th = th_cmd - theta
    lat_raw = lat0 + k_phi * e_phi - k_p * p + k_att_i * S[_IPHI]
    lon_raw = lon0 + k_theta * e_th - k_q * q + k_att_i * S[_ITH]
    lat = _clamp(lat_raw, -cyc, cyc)
    lon = _clamp(lon_raw, -cyc, cyc)
    if k_att_i > 0.0:
        if lat == lat_raw:
            S[_IPHI] = _integrate(S[_IPHI], e_phi, dt, k_att_i, cyc)
        if lon == lon_raw:
            S[_ITH] = _integrate(S[_ITH], e_th, dt, k_att_i, cyc)
    ped = _clamp(ped0 + k_r * (r_cmd - r) + ped_cross * (col - col0), ped_min, ped_max)
    # --- outputs ------------------------------------------------------------------------------
    ew, ex, ey, ez = nb_euler_to_quat(ph_cmd, th_cmd, S[_PSIREF])
    tw, tx, ty, tz = nb_attitude(ew, ex, ey, ez)
    # the observer's T̂: thrust of this collective linearised about the unloaded trim, less
    # the collective the climb's inflow takes (the climb feed-forward, at the measured rate)
    S[_TP] = thrust0 + dtdc * (col - col_trim - k_ff_climb * (-w_d))
    out[0], out[1], out[2], out[3], out[4] = col, lon, lat, ped, throttle0
    out[5], out[6], out[7], out[8] = tw, tx, ty, tz
    out[9] = nb_world_vec(0.0, 0.0, r_cmd)[2]
    out[10] = thrust0 + dtdc * (col - col0)


@njit(cache=True)
def _cascade_packed(P, tbl, S, dt, inp, has_acc, has_f, has_wind, out):
    """:func:`_cascade` with its vector inputs packed in inp (23,) = cmd (4), velocity (3),
    quaternion (4), angular velocity (3), acceleration (3), f_ext (3), wind (3) (frames and
    units as in :func:`_cascade`): one argument instead of seven for the Python caller."""
    _cascade(P, tbl, S, dt, inp[0:4], inp[4:7], inp[7:11], inp[11:14], inp[14:17], has_acc, inp[17:20], has_f,
             inp[20:23], has_wind, out)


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
        self._tbl = np.ascontiguousarray([self.table["airspeed"], *(self.table[k] for k in _TRIM_KEYS)])
        opts = {"ref_heading": float(c.ref_frame == "heading"), "hint_mode": float(_HINT_MODES.index(c.load_hint)),
                "mass": self.mass, "g": self.g}
        self._P = np.array([opts[k] if k in opts else float(getattr(c, k)) for k in _P_FIELDS])
        self._out = np.empty(11)
        self._in = np.zeros(23)  # update() inputs, packed (see _cascade_packed)
        self.reset()

    def reset(self) -> None:
        """Zero the integrators; the heading reference is taken from the next state."""
        #: cascade state (:data:`_S_FIELDS`; NaN = taken from the next update)
        self.S = np.full(len(_S_FIELDS), math.nan)
        self.S[[_IU, _IV, _IW, _IPHI, _ITH, _IPSI]] = 0.0
        self.S[_ACC:_ACC + 3] = 0.0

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
        col, lon, lat, ped, thr, qw, qx, qy, qz, yr, thrust = self.update_vector(
            dt, cmd, state["velocity"], state["quaternion"], state["angular_velocity"], state.get("acceleration"),
            f_ext, wind)
        actuators = {"collective": col, "lon": lon, "lat": lat, "pedal": ped, "throttle": thr}
        return actuators, {"quaternion": [qw, qx, qy, qz], "yaw_rate": yr, "thrust": thrust}

    #: actuator fields of :meth:`update_vector`'s output, in order (then the attitude target)
    vector_fields = ("collective", "lon", "lat", "pedal", "throttle")

    def update_vector(self, dt: float, cmd, velocity, quaternion, angular_velocity, acceleration=None,
                      f_ext=None, wind=None) -> list[float]:
        """:meth:`update` with the state's fields as arguments (``acceleration`` world ENU m/s²,
        optional) and a flat result (11,): ``collective, lon, lat, pedal, throttle``
        (:attr:`vector_fields`), the target quaternion (4), yaw rate, thrust — the same numbers as
        :meth:`update`'s dicts."""
        if not dt > 0.0:
            raise ValueError(f"dt: expected > 0 s, got {dt!r}")
        b = self._in
        try:
            c0, c1, c2, c3 = cmd
            ok = isfinite(c0) and isfinite(c1) and isfinite(c2) and isfinite(c3)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"cmd: expected 4 finite numbers [vx, vy, vz, yaw_rate], got {cmd!r}")
        b[0], b[1], b[2], b[3] = c0, c1, c2, c3
        b[4], b[5], b[6] = velocity
        b[7], b[8], b[9], b[10] = quaternion
        b[11], b[12], b[13] = angular_velocity
        b[14], b[15], b[16] = _ZERO3 if acceleration is None else acceleration
        b[17], b[18], b[19] = _ZERO3 if f_ext is None else f_ext
        b[20], b[21], b[22] = _ZERO3 if wind is None else wind
        o = self._out
        _cascade_packed(self._P, self._tbl, self.S, float(dt), b, acceleration is not None, f_ext is not None,
                        wind is not None, o)
        return o.tolist()
