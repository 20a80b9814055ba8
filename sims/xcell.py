"""MIT X-Cell .60 miniature helicopter: nonlinear 6-DoF model of Gavrilets, Mettler & Feron.

Specification: ``models/xcell.md`` (Gavrilets, Mettler, Feron, *Nonlinear model for a small-size
acrobatic helicopter*, AIAA-2001-4333; Gavrilets, Handbook of UAVs 2015). Every term of §3:

- §3.1 main-rotor thrust, C_T and uniform inflow λ0 solved together by a damped Newton iteration
  (warm-started), thrust clipped to ±C_T,max;
- §3.2 main-rotor torque/power (acts on the rotor-speed state, not on the fuselage);
- §3.3 first-order tip-path-plane flapping with the stabiliser bar (τ_e = 16/(γ_fb Ω)), cyclic gains
  ∝ Ω², flap-back speed derivatives;
- §3.4 hub spring + thrust lever arm;
- §3.5 tail rotor with fin blockage, Gavrilets' linear form or the nonlinear momentum variant;
- §3.6 fuselage drag in the main-rotor downwash; §3.7 vertical fin; §3.8 horizontal stabiliser
  and main-rotor wake on the tail (K_λ);
- §3.9 engine + PI governor (anti-windup) + rotor-speed state, or constant rotor speed;
- §2 wind through the air-relative velocity;
- §3.10 rigid body with a unit quaternion; plus an external force (the cable) applied at a point
  ``attach_offset`` below the g.c. on the body z axis, with its moment.

Internally the model works in NED (world) / FRD (body), as in the spec. The public interface
(:class:`XCell`) is ENU/FLU; every conversion goes through :mod:`barlift.sims.frames`.

Internal state vector (17): position NED (3), velocity body FRD (3), quaternion FRD→NED
[w, x, y, z] (4), body rates p, q, r (3), TPP flapping a1 (aft +), b1 (right +) (2), rotor
speed Ω (1), governor integrator ω_i (1).

Integration: classical RK4 in one ``numba.njit`` call per :meth:`XCell.step`; the inner step is
``dt / ceil(dt / params.step)`` (default ``step`` 5 ms, so at the 1 ms exchange the inner step is
1 ms). Measured on a 0.01 rad lateral-cyclic doublet from hover (roll rate over 1 s, max error
relative to the peak, against RK4 at 0.1 ms): 3e-9 at 1 ms, 5e-8 at 2 ms, 2e-6 at 5 ms, 3e-5 at
10 ms, 6e-4 at 20 ms, 9e-3 at 40 ms; the free response stays stable up to 0.1 s steps (the
fastest eigenvalues are the rotor–body modes, |λ| ≈ 20 rad/s, RK4 limit |hλ| ≈ 2.8). Nothing is
stiff (static inflow, first-order TPP).

Design tools: :func:`trim` (airspeed, side speed, climb rate, wind, external force) and
:func:`linearize` (central finite differences on the 13-state Euler-angle model
u v w p q r φ θ ψ a1 b1 Ω ω_i, inputs collective lon lat pedal).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec
import numpy as np
from msgspec import Meta
from numba import njit

from barlift.sims import frames
from barlift.sims.diskmemo import disk_memo
from barlift.sims.vehicle_state import STATE_VECTOR, STATE_VECTOR_SIZE

# ----------------------------------------------------------------------------------------
# parameters


def _pos(desc: str):
    return Annotated[float, Meta(gt=0.0, description=desc)]


def _nonneg(desc: str):
    return Annotated[float, Meta(ge=0.0, description=desc)]


class XCellParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``[uav.N.xcell]``: X-Cell .60 parameters (models/xcell.md §4) and model options.

    Air density and gravity are not here: they come from ``[env]`` (constructor args)."""

    # rigid body
    mass: _pos("m, kg") = 8.2
    i_xx: _pos("roll inertia, kg m^2") = 0.18
    i_yy: _pos("pitch inertia, kg m^2") = 0.34
    i_zz: _pos("yaw inertia, kg m^2") = 0.28
    # main rotor
    k_beta: _nonneg("effective hub torsional stiffness K_beta, N m/rad") = 54.0
    gamma_fb: _pos("stabiliser-bar Lock number gamma_fb") = 0.8
    b_lat_nom: _pos("lateral cyclic -> b1 gain at Omega_nom, rad/rad") = 4.2
    a_lon_nom: _pos("longitudinal cyclic -> a1 gain at Omega_nom, rad/rad") = 4.2
    k_mu: _nonneg("scaling of flap response to speed K_mu") = 0.2
    omega_nom: _pos("nominal main-rotor speed (governor set-point), rad/s") = 167.0
    r_mr: _pos("main-rotor radius, m") = 0.775
    c_mr: _pos("main-rotor chord, m") = 0.058
    a_mr: _pos("main blade lift-curve slope, 1/rad") = 5.5
    cd0_mr: _nonneg("main blade profile drag coefficient") = 0.024
    ct_max_mr: _pos("main-rotor max thrust coefficient") = 0.0055
    i_beta_mr: _pos("main blade flapping inertia (per blade), kg m^2") = 0.038
    blades_mr: Annotated[int, Meta(ge=1, description="number of main-rotor blades")] = 2
    eta_w: _pos("wake/inflow correction eta_w") = 0.9
    # tail rotor
    r_tr: _pos("tail-rotor radius, m") = 0.13
    c_tr: _pos("tail-rotor chord, m") = 0.029
    a_tr: _pos("tail blade lift-curve slope, 1/rad") = 5.0
    cd0_tr: _nonneg("tail blade profile drag coefficient") = 0.024
    ct_max_tr: _pos("tail max thrust coefficient") = 0.05
    blades_tr: Annotated[int, Meta(ge=1, description="number of tail-rotor blades")] = 2
    n_tr: _pos("tail/main gear ratio") = 4.66
    n_es: _pos("engine/main gear ratio (only with an rpm-dependent power curve)") = 9.0
    delta_r_trim: Annotated[float, Meta(description="tail pitch trim offset, rad: tail pitch = pedal + this")] = 0.1
    tail_rotor: Literal["linear", "nonlinear"] = "linear"
    tail_hover_inflow: _pos("hover tail inflow ratio lambda_tr of the linear tail form") = 0.089
    # fin and stabiliser
    s_vf: _nonneg("effective vertical-fin area, m^2") = 0.012
    cla_vf: _nonneg("fin lift-curve slope, 1/rad") = 2.0
    eps_vf_tr: _nonneg("fin fraction in the tail-rotor wake") = 0.2
    s_ht: _nonneg("horizontal-stabiliser area, m^2") = 0.01
    cla_ht: _nonneg("stabiliser lift-curve slope, 1/rad") = 3.0
    wake_factor_max: _nonneg("main-rotor wake factor K_lambda when fully on the tail") = 1.5
    # engine, governor, drive train
    p_max: _pos("max engine power, W") = 2000.0
    p_idle: _nonneg("idle engine power, W") = 0.0
    k_p_gov: _nonneg("governor proportional gain, s/rad") = 0.01
    k_i_gov: _nonneg("governor integral gain, 1/rad") = 0.02
    i_rot: _pos("drive-train inertia referred to the main shaft, kg m^2 (~2.5 I_beta)") = 0.095
    constant_rotor_speed: Annotated[bool, Meta(description="hold Omega = omega_nom (drop the rotor-speed and governor states)")] = False
    governor: Annotated[bool, Meta(description="true: the PI governor sets the throttle; false: actuators['throttle'] (0..1) does")] = True
    # fuselage and geometry
    s_x: _nonneg("frontal fuselage drag area, m^2") = 0.1
    s_y: _nonneg("side fuselage drag area, m^2") = 0.22
    s_z: _nonneg("vertical fuselage drag area, m^2") = 0.15
    h_mr: Annotated[float, Meta(description="main-rotor hub height above the CG, m")] = 0.235
    l_tr: _pos("tail-rotor hub behind the CG, m") = 0.91
    h_tr: Annotated[float, Meta(description="tail-rotor hub above the CG, m")] = 0.08
    l_ht: _nonneg("stabiliser behind the CG, m") = 0.71
    # numerics
    inflow_damping: Annotated[float, Meta(gt=0.0, le=1.0, description="Newton damping f of the inflow solve")] = 0.6
    step: Annotated[float, Meta(gt=0.0, le=0.05, description="max RK4 inner step, s")] = 0.005


# ----------------------------------------------------------------------------------------
# packed parameter vector (index constants are compile-time globals for numba)

(
    _M, _IXX, _IYY, _IZZ, _KB, _GFB, _BLAT, _ALON, _KMU, _OMN, _RMR, _AMR, _CD0, _CTMAX, _SIG,
    _ETA, _RTR, _ATR, _CD0T, _CTMAXT, _SIGT, _NTR, _DRT, _TLIN, _LAMT, _SVF, _CLVF, _EVF, _SHT,
    _CLHT, _KLMAX, _PMAX, _PIDLE, _KPG, _KIG, _IROT, _CONST, _GOV, _SX, _SY, _SZ, _HMR, _LTR,
    _HTR, _LHT, _FDAMP, _RHO, _G, _DATT, _FT, _GI, _GF, _GSET, _NPAR,
) = range(54)

# auxiliary outputs of the derivative
(
    _A_T, _A_CT, _A_LAM, _A_VI, _A_QMR, _A_TTR, _A_QTR, _A_QE, _A_THR, _A_KL, _A_LAMT, _A_PE,
    _A_ZFUS, _A_ZHT, _A_YVF, _A_MHT, _NAUX,
) = range(17)

NX = 17
#: names of the internal (NED/FRD) state vector entries
STATE_NAMES = (
    "x_n", "y_e", "z_d", "u", "v", "w", "q0", "q1", "q2", "q3", "p", "q", "r", "a1", "b1", "omega", "omega_i",
)
#: states of the linearised model (:func:`linearize`)
LIN_STATES = ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "a1", "b1", "omega", "omega_i")
LIN_INPUTS = ("collective", "lon", "lat", "pedal")


def pack_params(params: XCellParams, rho: float, g: float, attach_offset: float = 0.25) -> np.ndarray:
    """Parameter vector used by the compiled derivative (derived quantities included)."""
    if not (rho > 0.0 and math.isfinite(rho)):
        raise ValueError(f"rho: expected a positive air density (kg/m^3), got {rho!r}")
    if not (g > 0.0 and math.isfinite(g)):
        raise ValueError(f"g: expected a positive gravity (m/s^2), got {g!r}")
    if not (attach_offset >= 0.0 and math.isfinite(attach_offset)):
        raise ValueError(f"attach_offset: expected a distance >= 0 (m), got {attach_offset!r}")
    p = params
    P = np.zeros(_NPAR)
    P[_M], P[_IXX], P[_IYY], P[_IZZ] = p.mass, p.i_xx, p.i_yy, p.i_zz
    P[_KB], P[_GFB], P[_BLAT], P[_ALON], P[_KMU] = p.k_beta, p.gamma_fb, p.b_lat_nom, p.a_lon_nom, p.k_mu
    P[_OMN], P[_RMR], P[_AMR], P[_CD0], P[_CTMAX] = p.omega_nom, p.r_mr, p.a_mr, p.cd0_mr, p.ct_max_mr
    P[_SIG] = p.blades_mr * p.c_mr / (math.pi * p.r_mr)
    P[_ETA] = p.eta_w
    P[_RTR], P[_ATR], P[_CD0T], P[_CTMAXT] = p.r_tr, p.a_tr, p.cd0_tr, p.ct_max_tr
    P[_SIGT] = p.blades_tr * p.c_tr / (math.pi * p.r_tr)
    P[_NTR], P[_DRT] = p.n_tr, p.delta_r_trim
    P[_TLIN] = 1.0 if p.tail_rotor == "linear" else 0.0
    P[_LAMT] = p.tail_hover_inflow
    P[_SVF], P[_CLVF], P[_EVF], P[_SHT], P[_CLHT] = p.s_vf, p.cla_vf, p.eps_vf_tr, p.s_ht, p.cla_ht
    P[_KLMAX] = p.wake_factor_max
    P[_PMAX], P[_PIDLE], P[_KPG], P[_KIG], P[_IROT] = p.p_max, p.p_idle, p.k_p_gov, p.k_i_gov, p.i_rot
    if p.p_idle > p.p_max:
        raise ValueError(f"p_idle: expected <= p_max = {p.p_max} W, got {p.p_idle}")
    P[_CONST] = 1.0 if p.constant_rotor_speed else 0.0
    P[_GOV] = 1.0 if p.governor else 0.0
    P[_GSET] = p.omega_nom  # governor set-point (XCell.set_governor_setpoint changes it)
    P[_SX], P[_SY], P[_SZ] = p.s_x, p.s_y, p.s_z
    P[_HMR], P[_LTR], P[_HTR], P[_LHT] = p.h_mr, p.l_tr, p.h_tr, p.l_ht
    P[_FDAMP] = p.inflow_damping
    P[_RHO], P[_G], P[_DATT] = rho, g, attach_offset
    # fin blockage (Heffley & Mnich): f_t = 1 - 3 S_vf / (4 pi R_tr^2)
    P[_FT] = 1.0 - 3.0 * p.s_vf / (4.0 * math.pi * p.r_tr**2)
    if P[_FT] <= 0.0:
        raise ValueError("s_vf: fin blockage 1 - 3 s_vf/(4 pi r_tr^2) must stay > 0")
    if p.h_tr <= 0.0:
        raise ValueError(f"h_tr: expected > 0 m (tail above the CG, wake geometry §3.8), got {p.h_tr}")
    P[_GI] = (p.l_tr - p.r_mr - p.r_tr) / p.h_tr
    P[_GF] = (p.l_tr - p.r_mr + p.r_tr) / p.h_tr
    return P


# ----------------------------------------------------------------------------------------
# compiled model


@njit(cache=True)
def _solve_inflow(theta0, mu, muz, a_sigma, eta, lam0, fdamp):
    """C_T and λ0 of xcell.md §3.1 (blade element + momentum), damped Newton, warm start lam0.

    Returns (C_T, λ0). Converges to |Δλ| < 1e-13; the damping f is used while |Δλ| > 1e-3."""
    lam = lam0
    if not (abs(lam) > 1e-6 and abs(lam) < 1.0):
        lam = 0.05
    ct0 = 0.5 * a_sigma * (theta0 * (1.0 / 3.0 + 0.5 * mu * mu) + 0.5 * muz)
    for _ in range(80):
        ct = ct0 - 0.25 * a_sigma * lam
        d = lam - muz
        lsq = mu * mu + d * d
        if lsq < 1e-14:
            lsq = 1e-14
        sq = math.sqrt(lsq)
        f = 2.0 * eta * lam * sq - ct
        fp = 2.0 * eta * (sq + lam * d / sq) + 0.25 * a_sigma
        if abs(fp) < 1e-9:
            fp = 1e-9 if fp >= 0.0 else -1e-9
        h = -f / fp
        if abs(h) > 1e-3:
            h *= fdamp
        lam += h
        if abs(h) < 1e-13:
            break
    return ct0 - 0.25 * a_sigma * lam, lam


@njit(cache=True)
def _inflow_given_ct(ct, mu, muz, eta, lam0):
    """λ of momentum theory for a given C_T: 2η λ √(μ² + (λ − μ_z)²) = C_T (Newton)."""
    lam = lam0
    if not (abs(lam) > 1e-6 and abs(lam) < 1.0):
        lam = 0.05 if ct >= 0.0 else -0.05
    for _ in range(60):
        d = lam - muz
        lsq = mu * mu + d * d
        if lsq < 1e-14:
            lsq = 1e-14
        sq = math.sqrt(lsq)
        f = 2.0 * eta * lam * sq - ct
        fp = 2.0 * eta * (sq + lam * d / sq)
        if abs(fp) < 1e-9:
            fp = 1e-9 if fp >= 0.0 else -1e-9
        h = -f / fp
        if abs(h) > 1e-3:
            h *= 0.6
        lam += h
        if abs(h) < 1e-13:
            break
    return lam


@njit(cache=True)
def _rot(q):
    """Rotation matrix body→world of a unit quaternion [w, x, y, z]."""
    return frames.nb_unit_quat_to_matrix(q[0], q[1], q[2], q[3])


@njit(cache=True)
def _deriv(x, ctrl, fext, wind, P, lam, aux):
    """State derivative (NED/FRD), xcell.md §2–§3.

    x (17,) state (see module doc); ctrl (5,) = collective, lon, lat, pedal (rad), throttle (0..1,
    used only when the governor is off); fext (3,) world NED force (N) at the attachment point;
    wind (3,) world NED air-mass velocity (m/s); P packed parameters; lam (2,) inflow warm starts
    (main, tail), updated in place; aux (_NAUX,) internals, written. Returns ẋ (17,)."""
    xd = np.zeros(NX)
    m = P[_M]
    rho = P[_RHO]
    g = P[_G]
    u, v, w = x[3], x[4], x[5]
    qn = math.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
    q0, q1, q2, q3 = x[6] / qn, x[7] / qn, x[8] / qn, x[9] / qn
    p, q, r = x[10], x[11], x[12]
    a1, b1 = x[13], x[14]
    const = P[_CONST] > 0.5
    om = P[_OMN] if const else x[15]
    if om < 1.0:
        om = 1.0
    wi = x[16]
    col, lon, lat, ped = ctrl[0], ctrl[1], ctrl[2], ctrl[3]

    qv = np.empty(4)
    qv[0], qv[1], qv[2], qv[3] = q0, q1, q2, q3
    R = _rot(qv)
    # §2 air-relative velocity (body)
    uw = R[0, 0] * wind[0] + R[1, 0] * wind[1] + R[2, 0] * wind[2]
    vw = R[0, 1] * wind[0] + R[1, 1] * wind[1] + R[2, 1] * wind[2]
    ww = R[0, 2] * wind[0] + R[1, 2] * wind[1] + R[2, 2] * wind[2]
    ua, va, wa = u - uw, v - vw, w - ww

    # §3.1 main rotor thrust and inflow
    Rm = P[_RMR]
    omr = om * Rm
    ad = math.pi * Rm * Rm
    sig = P[_SIG]
    asig = P[_AMR] * sig
    mu = math.sqrt(ua * ua + va * va) / omr
    muz = wa / omr
    ct, lam0 = _solve_inflow(col, mu, muz, asig, P[_ETA], lam[0], P[_FDAMP])
    lam[0] = lam0
    ctm = P[_CTMAX]
    ctc = min(max(ct, -ctm), ctm)
    qdyn = rho * omr * omr * ad
    T = ctc * qdyn
    vimr = lam0 * omr
    # §3.2 torque
    cq = ctc * (lam0 - muz) + P[_CD0] * sig / 8.0 * (1.0 + 7.0 / 3.0 * mu * mu)
    qmr = cq * qdyn * Rm

    # §3.3 flapping with stabiliser bar
    ratio = om / P[_OMN]
    tau = 16.0 / (P[_GFB] * om)
    bl = P[_BLAT] * ratio * ratio
    al = P[_ALON] * ratio * ratio
    kmu = P[_KMU]
    da1dmu = 2.0 * kmu * (4.0 * col / 3.0 - lam0)
    db1dmuv = -da1dmu
    sgn_u = 1.0 if ua > 0.0 else (-1.0 if ua < 0.0 else 0.0)
    da1dmuz = kmu * 16.0 * mu * mu / ((1.0 - 0.5 * mu * mu) * (8.0 * abs(mu) + asig)) * sgn_u
    xd[13] = -q - a1 / tau + (da1dmu * ua / omr + da1dmuz * wa / omr) / tau + al / tau * lon
    xd[14] = -p - b1 / tau + db1dmuv * va / omr / tau + bl / tau * lat

    # §3.4 main-rotor forces and moments
    xmr = -T * a1
    ymr = T * b1
    zmr = -T
    kk = P[_KB] + T * P[_HMR]
    lmr = kk * b1
    mmr = kk * a1

    # §3.8 wake factor
    kl = 0.0
    if vimr > wa:
        rr = ua / (vimr - wa)
        if rr <= P[_GI]:
            kl = 0.0
        elif rr >= P[_GF]:
            kl = P[_KLMAX]
        else:
            kl = P[_KLMAX] * (rr - P[_GI]) / (P[_GF] - P[_GI])

    # §3.5 tail rotor
    ltr, htr = P[_LTR], P[_HTR]
    rt = P[_RTR]
    omt = P[_NTR] * om * rt
    adt = math.pi * rt * rt
    qdt = rho * omt * omt * adt
    sigt = P[_SIGT]
    asigt = P[_ATR] * sigt
    ft = P[_FT]
    vtr = va - ltr * r + htr * p
    wtr = wa + ltr * q - kl * vimr
    muzt = vtr / omt
    mut = math.sqrt(ua * ua + wtr * wtr) / omt
    thtr = ped + P[_DRT]
    ctmt = P[_CTMAXT]
    if P[_TLIN] > 0.5:
        lh = P[_LAMT]
        cth = 8.0 / 3.0 * asigt * lh / (16.0 * lh + asigt)
        ctz = 2.0 * asigt * lh / (16.0 * lh + asigt)
        ctt = cth * thtr + ctz * muzt
        ctt = min(max(ctt, -ctmt), ctmt)
        lamt = _inflow_given_ct(ctt, mut, muzt, P[_ETA], lam[1])
    else:
        ctt, lamt = _solve_inflow(thtr, mut, muzt, asigt, P[_ETA], lam[1], P[_FDAMP])
        ctt = min(max(ctt, -ctmt), ctmt)
    lam[1] = lamt
    ttr = ft * ctt * qdt
    vitr = lamt * omt
    cqt = ctt * (lamt - muzt) + P[_CD0T] * sigt / 8.0 * (1.0 + 7.0 / 3.0 * mut * mut)
    qtr = cqt * qdt * rt
    ytr = -ttr
    ltrm = ytr * htr
    ntrm = -ytr * ltr

    # §3.6 fuselage in the downwash
    wd = wa - vimr
    vinf = math.sqrt(ua * ua + va * va + wd * wd)
    xfus = -0.5 * rho * P[_SX] * ua * vinf
    yfus = -0.5 * rho * P[_SY] * va * vinf
    zfus = -0.5 * rho * P[_SZ] * wd * vinf

    # §3.7 vertical fin
    vvf = va - P[_EVF] * vitr - ltr * r
    vinft = math.sqrt(ua * ua + wtr * wtr)
    yvf = -0.5 * rho * P[_SVF] * (P[_CLVF] * vinft + abs(vvf)) * vvf
    yvmax = 0.5 * rho * P[_SVF] * (vvf * vvf + vinft * vinft)
    yvf = min(max(yvf, -yvmax), yvmax)
    lvf = yvf * htr
    nvf = -yvf * ltr

    # §3.8 horizontal stabiliser
    wht = wa + P[_LHT] * q - kl * vimr
    zht = -0.5 * rho * P[_SHT] * (P[_CLHT] * abs(ua) * wht + abs(wht) * wht)
    zmax = 0.5 * rho * P[_SHT] * (ua * ua + wht * wht)
    zht = min(max(zht, -zmax), zmax)
    mht = zht * P[_LHT]

    # §3.9 engine, governor
    if const:
        qe = qmr + P[_NTR] * qtr
        thr = (qe * om - P[_PIDLE]) / (P[_PMAX] - P[_PIDLE]) if P[_PMAX] > P[_PIDLE] else 0.0
        pe = qe * om
    else:
        err = P[_GSET] - om
        if P[_GOV] > 0.5:
            raw = P[_KPG] * err + P[_KIG] * wi
            thr = min(max(raw, 0.0), 1.0)
            if (raw > 1.0 and err > 0.0) or (raw < 0.0 and err < 0.0):
                xd[16] = 0.0  # anti-windup: freeze the integrator while saturated
            else:
                xd[16] = err
        else:
            thr = min(max(ctrl[4], 0.0), 1.0)
            xd[16] = 0.0
        pe = P[_PIDLE] + (P[_PMAX] - P[_PIDLE]) * thr
        qe = pe / om

    # external force at the attachment point (0, 0, d) FRD
    fx = R[0, 0] * fext[0] + R[1, 0] * fext[1] + R[2, 0] * fext[2]
    fy = R[0, 1] * fext[0] + R[1, 1] * fext[1] + R[2, 1] * fext[2]
    fz = R[0, 2] * fext[0] + R[1, 2] * fext[1] + R[2, 2] * fext[2]
    d = P[_DATT]
    lext = -d * fy
    mext = d * fx

    # §3.10 rigid body
    gx, gy, gz = R[2, 0] * g, R[2, 1] * g, R[2, 2] * g
    xd[3] = v * r - w * q + gx + (xmr + xfus + fx) / m
    xd[4] = w * p - u * r + gy + (ymr + yfus + ytr + yvf + fy) / m
    xd[5] = u * q - v * p + gz + (zmr + zfus + zht + fz) / m
    ixx, iyy, izz = P[_IXX], P[_IYY], P[_IZZ]
    xd[10] = (q * r * (iyy - izz) + lmr + lvf + ltrm + lext) / ixx
    xd[11] = (p * r * (izz - ixx) + mmr + mht + mext) / iyy
    xd[12] = (p * q * (ixx - iyy) + nvf + ntrm - qe) / izz
    if not const:
        xd[15] = (qe - qmr - P[_NTR] * qtr) / P[_IROT] - xd[12]
    # kinematics
    xd[0] = R[0, 0] * u + R[0, 1] * v + R[0, 2] * w
    xd[1] = R[1, 0] * u + R[1, 1] * v + R[1, 2] * w
    xd[2] = R[2, 0] * u + R[2, 1] * v + R[2, 2] * w
    xd[6] = 0.5 * (-q1 * p - q2 * q - q3 * r)
    xd[7] = 0.5 * (q0 * p + q2 * r - q3 * q)
    xd[8] = 0.5 * (q0 * q - q1 * r + q3 * p)
    xd[9] = 0.5 * (q0 * r + q1 * q - q2 * p)

    aux[_A_T], aux[_A_CT], aux[_A_LAM], aux[_A_VI], aux[_A_QMR] = T, ctc, lam0, vimr, qmr
    aux[_A_TTR], aux[_A_QTR], aux[_A_QE], aux[_A_THR], aux[_A_KL] = ttr, qtr, qe, thr, kl
    aux[_A_LAMT], aux[_A_PE], aux[_A_ZFUS], aux[_A_ZHT], aux[_A_YVF], aux[_A_MHT] = lamt, pe, zfus, zht, yvf, mht
    return xd


@njit(cache=True)
def _advance(x, ctrl, fext, wind, P, lam, aux, dt, n, out):
    """n classical RK4 steps of dt/n. Returns the new state; out (12,) = world NED acceleration
    (3), attach point NED (3), attach velocity NED (3), thrust T (N), Ω (rad/s), throttle."""
    h = dt / n
    const = P[_CONST] > 0.5
    for _ in range(n):
        k1 = _deriv(x, ctrl, fext, wind, P, lam, aux)
        k2 = _deriv(x + 0.5 * h * k1, ctrl, fext, wind, P, lam, aux)
        k3 = _deriv(x + 0.5 * h * k2, ctrl, fext, wind, P, lam, aux)
        k4 = _deriv(x + h * k3, ctrl, fext, wind, P, lam, aux)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        qn = math.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
        for i in range(6, 10):
            x[i] /= qn
        if const:
            x[15] = P[_OMN]
    xd = _deriv(x, ctrl, fext, wind, P, lam, aux)
    R = _rot(x[6:10])
    # world acceleration = R (v̇_b + ω × v_b)
    ab0 = xd[3] + x[11] * x[5] - x[12] * x[4]
    ab1 = xd[4] + x[12] * x[3] - x[10] * x[5]
    ab2 = xd[5] + x[10] * x[4] - x[11] * x[3]
    d = P[_DATT]
    # attachment point r = (0, 0, d): velocity v + ω × r = (u + q d, v − p d, w)
    rv0 = x[3] + x[11] * d
    rv1 = x[4] - x[10] * d
    rv2 = x[5]
    for i in range(3):
        out[i] = R[i, 0] * ab0 + R[i, 1] * ab1 + R[i, 2] * ab2
        out[3 + i] = x[i] + R[i, 2] * d
        out[6 + i] = R[i, 0] * rv0 + R[i, 1] * rv1 + R[i, 2] * rv2
    out[9] = aux[_A_T]
    out[10] = x[15]
    out[11] = aux[_A_THR]
    return x


@njit(cache=True)
def _step_enu(x, ctrl, fw, P, lam, aux, dt, n, out, s):
    """:meth:`XCell.step` in one call: the ENU inputs fw (6,) = f_ext (3, world ENU N), wind (3,
    world ENU m/s) turned to NED (``barlift.sims.frames.nb_world_vec``), then :func:`_advance`
    (the state x (17,) updated in place, out (12,) as there), then :func:`_enu_state` into s (24,)."""
    fe = np.empty(3)
    wn = np.empty(3)
    fe[0], fe[1], fe[2] = frames.nb_world_vec(fw[0], fw[1], fw[2])
    wn[0], wn[1], wn[2] = frames.nb_world_vec(fw[3], fw[4], fw[5])
    x[:] = _advance(x, ctrl, fe, wn, P, lam, aux, dt, n, out)
    _enu_state(x, out, s)


@njit(cache=True)
def _enu_state(x, out, s):
    """Output path of :meth:`XCell.state` in one call: s (24,) <- position (3, ENU m), velocity
    (3, ENU m/s), quaternion (4, FLU→ENU), angular_velocity (3, FLU rad/s), yaw (ENU rad),
    acceleration (3, ENU m/s²), rotor_speed (rad/s), attach_point (3, ENU m), attach_velocity
    (3, ENU m/s), from the NED/FRD state x (17,) and the :func:`_advance` outputs out (12,).
    Every conversion is a ``barlift.sims.frames.nb_*`` function (the numba versions of the
    frames definitions)."""
    s[0], s[1], s[2] = frames.nb_world_vec(x[0], x[1], x[2])
    R = frames.nb_quat_to_matrix(x[6], x[7], x[8], x[9])
    vb = frames.nb_matvec3(R, x[3], x[4], x[5])
    s[3], s[4], s[5] = frames.nb_world_vec(vb[0], vb[1], vb[2])
    s[6], s[7], s[8], s[9] = frames.nb_attitude(x[6], x[7], x[8], x[9])
    s[10], s[11], s[12] = frames.nb_body_vec(x[10], x[11], x[12])
    s[13] = frames.nb_yaw(frames.nb_yaw_of_quaternion(x[6], x[7], x[8], x[9]))
    s[14], s[15], s[16] = frames.nb_world_vec(out[0], out[1], out[2])
    s[17] = x[15]
    s[18], s[19], s[20] = frames.nb_world_vec(out[3], out[4], out[5])
    s[21], s[22], s[23] = frames.nb_world_vec(out[6], out[7], out[8])


# ----------------------------------------------------------------------------------------
# Python helpers: states from Euler angles, derivative wrapper


def _state_from(pos_ned, vel_body, euler, rates, a1, b1, omega, omega_i) -> np.ndarray:
    x = np.zeros(NX)
    x[0:3] = pos_ned
    x[3:6] = vel_body
    x[6:10] = frames.euler_to_quat(*euler)
    x[10:13] = rates
    x[13], x[14], x[15], x[16] = a1, b1, omega, omega_i
    return x


def _euler_rates(phi, theta, p, q, r):
    sp, cp = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return p + (q * sp + r * cp) * tt, q * cp - r * sp, (q * sp + r * cp) / ct


def derivative(x, ctrl, P, *, fext_ned=None, wind_ned=None, lam=None):
    """ẋ (17,) and the internals dict at state x (NED/FRD) for controls ctrl (collective, lon, lat,
    pedal[, throttle]) (rad, 0..1). For tests and design tools."""
    c = np.zeros(5)
    c[: len(ctrl)] = ctrl
    fe = np.zeros(3) if fext_ned is None else np.asarray(fext_ned, float)
    wn = np.zeros(3) if wind_ned is None else np.asarray(wind_ned, float)
    lm = np.array([0.03, 0.09]) if lam is None else np.array(lam, float)
    aux = np.zeros(_NAUX)
    xd = _deriv(np.asarray(x, float), c, fe, wn, P, lm, aux)
    return xd, _aux_dict(aux)


def _aux_dict(aux) -> dict:
    return {
        "thrust": aux[_A_T], "ct": aux[_A_CT], "lambda0": aux[_A_LAM], "v_induced": aux[_A_VI],
        "main_torque": aux[_A_QMR], "tail_thrust": aux[_A_TTR], "tail_torque": aux[_A_QTR],
        "engine_torque": aux[_A_QE], "throttle": aux[_A_THR], "wake_factor": aux[_A_KL],
        "lambda_tail": aux[_A_LAMT], "engine_power": aux[_A_PE], "z_fuselage": aux[_A_ZFUS],
        "z_stabiliser": aux[_A_ZHT], "y_fin": aux[_A_YVF], "m_stabiliser": aux[_A_MHT],
    }


# ----------------------------------------------------------------------------------------
# trim


@disk_memo("xcell-trim", code=(__file__, frames.__file__), modules=("numpy", "scipy", "numba"), errors=(RuntimeError,))
def trim(
    params: XCellParams,
    *,
    rho: float,
    g: float,
    airspeed: float = 0.0,
    climb_rate: float = 0.0,
    side_speed: float = 0.0,
    f_ext_ned=None,
    wind_ned=None,
    yaw: float = 0.0,
    attach_offset: float = 0.25,
    guess: dict | None = None,
    tol: float = 1e-11,
) -> dict:
    """Steady straight flight trim (xcell.md §6.2).

    Inputs: ``airspeed`` (m/s, air-relative, along the heading, horizontal), ``side_speed`` (m/s,
    air-relative, to the right of the heading), ``climb_rate`` (m/s, up), ``yaw`` (rad, NED heading
    ψ), ``wind_ned`` (3,) air-mass velocity NED (m/s), ``f_ext_ned`` (3,) world NED force (N) at
    the attachment point ``attach_offset`` m below the g.c.; ``rho`` kg/m³, ``g`` m/s².
    Unknowns: collective, lon, lat, pedal, roll φ, pitch θ, a1, b1 (+ governor integrator ω_i with
    the rotor-speed state); p = q = r = 0, Ω = Ω_nom.

    Returns a dict: ``collective, lon, lat, pedal, tail_pitch`` (rad), ``roll, pitch, yaw`` (rad, FRD
    → NED z-y-x Euler), ``a1, b1`` (rad), ``rotor_speed`` (rad/s), ``governor_integrator`` (rad),
    ``throttle``, ``engine_power`` (W), ``thrust, tail_thrust`` (N), ``ct, lambda0``,
    ``main_torque`` (N m), ``state`` (17,) internal NED/FRD state, ``lam`` inflow warm starts,
    ``velocity_ned`` (ground, m/s), ``residual`` (max |ẋ|), the conditions (``rho, g, f_ext_ned,
    wind_ned, attach_offset``) for :func:`linearize`, and the internals of :func:`derivative`.
    Raises RuntimeError if the solve does not converge."""
    from scipy.optimize import fsolve  # here: scipy.optimize takes ~0.3 s to import, and only a trim needs it

    P = pack_params(params, rho, g, attach_offset)
    const = params.constant_rotor_speed
    fe = np.zeros(3) if f_ext_ned is None else np.asarray(f_ext_ned, float).reshape(3)
    wn = np.zeros(3) if wind_ned is None else np.asarray(wind_ned, float).reshape(3)
    cy, sy = math.cos(yaw), math.sin(yaw)
    v_air_ned = np.array([cy * airspeed - sy * side_speed, sy * airspeed + cy * side_speed, -climb_rate])
    v_ned = v_air_ned + wn
    om = params.omega_nom
    nz = 8 if const else 9
    lam = np.array([0.034, 0.089])
    aux = np.zeros(_NAUX)
    ctrl = np.zeros(5)

    def build(z):
        q = frames.euler_to_quat(z[4], z[5], yaw)
        Rm = frames.quat_to_matrix(q)
        x = np.zeros(NX)
        x[3:6] = Rm.T @ v_ned
        x[6:10] = q
        x[13], x[14], x[15] = z[6], z[7], om
        x[16] = 0.0 if const else z[8]
        ctrl[0:4] = z[0:4]
        return x

    def resid(z):
        x = build(z)
        xd = _deriv(x, ctrl, fe, wn, P, lam, aux)
        r = [xd[3], xd[4], xd[5], xd[10], xd[11], xd[12], xd[13], xd[14]]
        if not const:
            r.append(xd[15])
        return np.array(r)

    def solve(z0):
        z, info, ier, msg = fsolve(resid, z0, full_output=True, xtol=1e-13, maxfev=4000)
        return z, float(np.max(np.abs(resid(z))))

    if guess is not None:
        z0 = np.array([guess[k] for k in ("collective", "lon", "lat", "pedal", "roll", "pitch", "a1", "b1")]
                      + ([] if const else [guess.get("governor_integrator", 30.0)]))
        z, res = solve(z0)
    else:
        z0 = np.array([0.1, 0.0, 0.002, 0.15, 0.09, 0.0, 0.0, 0.008, 30.0][:nz])
        z, res = solve(z0)
        if res > tol:
            # continuation from hover along the air velocity
            speed = max(abs(airspeed), abs(side_speed), abs(climb_rate), 1.0)
            n = int(math.ceil(speed / 2.0))
            zc = z0.copy()
            for k in range(1, n + 1):
                s = k / n
                zk = trim(params, rho=rho, g=g, airspeed=s * airspeed, climb_rate=s * climb_rate,
                          side_speed=s * side_speed, f_ext_ned=s * fe, wind_ned=wn, yaw=yaw,
                          attach_offset=attach_offset, guess=_guess_of(zc, const), tol=np.inf)
                zc = np.array([zk[k_] for k_ in ("collective", "lon", "lat", "pedal", "roll", "pitch", "a1", "b1")]
                              + ([] if const else [zk["governor_integrator"]]))
            z, res = solve(zc)
    if not (res <= tol) and math.isfinite(tol):
        raise RuntimeError(f"xcell trim did not converge (max residual {res:.3g}) at airspeed={airspeed}, "
                           f"climb_rate={climb_rate}, side_speed={side_speed}")
    x = build(z)
    _deriv(x, ctrl, fe, wn, P, lam, aux)
    out = {k: float(v) for k, v in _aux_dict(aux).items()}
    z = [float(v) for v in z]
    out.update(
        collective=z[0], lon=z[1], lat=z[2], pedal=z[3], tail_pitch=z[3] + params.delta_r_trim,
        roll=z[4], pitch=z[5], yaw=yaw, a1=z[6], b1=z[7], rotor_speed=om,
        governor_integrator=0.0 if const else z[8], state=x, lam=lam.copy(), velocity_ned=v_ned,
        residual=res, airspeed=airspeed, climb_rate=climb_rate, side_speed=side_speed,
        rho=rho, g=g, f_ext_ned=fe, wind_ned=wn, attach_offset=attach_offset,
        constant_rotor_speed=const,
    )
    return out


def _guess_of(z, const):
    keys = ("collective", "lon", "lat", "pedal", "roll", "pitch", "a1", "b1")
    d = {k: z[i] for i, k in enumerate(keys)}
    if not const:
        d["governor_integrator"] = z[8]
    return d


# ----------------------------------------------------------------------------------------
# linearisation


def _x13_to_full(x13, pos_ned):
    return _state_from(pos_ned, x13[0:3], (x13[6], x13[7], x13[8]), x13[3:6], x13[9], x13[10], x13[11], x13[12])


def linearize(params: XCellParams, trim_point: dict, *, eps: float = 1e-6, rho=None, g=None) -> tuple:
    """Numerical linearisation (central differences) about a :func:`trim` point.

    States :data:`LIN_STATES` = u v w (body FRD, m/s), p q r (rad/s), φ θ ψ (rad, z-y-x Euler
    FRD→NED), a1 b1 (rad), Ω (rad/s), ω_i (rad); with ``constant_rotor_speed`` the last two are
    dropped (11 states). Inputs :data:`LIN_INPUTS` = collective, lon, lat, pedal (rad).
    Conditions (ρ, g, wind, external force, attachment offset) are those stored in the trim point
    unless ``rho``/``g`` are given. Returns (A, B); eigenvalues: ``np.linalg.eigvals(A)``."""
    rho = trim_point["rho"] if rho is None else rho
    g = trim_point["g"] if g is None else g
    P = pack_params(params, rho, g, trim_point.get("attach_offset", 0.25))
    fe = np.asarray(trim_point.get("f_ext_ned", np.zeros(3)), float)
    wn = np.asarray(trim_point.get("wind_ned", np.zeros(3)), float)
    xs = np.asarray(trim_point["state"], float)
    phi, theta, psi = frames.quat_to_euler(xs[6:10])
    x0 = np.concatenate([xs[3:6], xs[10:13], [phi, theta, psi], xs[13:17]])
    u0 = np.array([trim_point["collective"], trim_point["lon"], trim_point["lat"], trim_point["pedal"], 0.0])
    lam0 = np.asarray(trim_point.get("lam", [0.034, 0.089]), float)
    aux = np.zeros(_NAUX)
    const = params.constant_rotor_speed
    n = 11 if const else 13

    def f(x13, uu):
        xf = _x13_to_full(x13, xs[0:3])
        lam = lam0.copy()
        xd = _deriv(xf, uu, fe, wn, P, lam, aux)
        er = _euler_rates(x13[6], x13[7], x13[3], x13[4], x13[5])
        return np.concatenate([xd[3:6], xd[10:13], er, xd[13:17]])

    A = np.zeros((13, 13))
    B = np.zeros((13, 4))
    for i in range(13):
        dx = np.zeros(13)
        h = eps * max(1.0, abs(x0[i]))
        dx[i] = h
        A[:, i] = (f(x0 + dx, u0) - f(x0 - dx, u0)) / (2 * h)
    for j in range(4):
        du = np.zeros(5)
        du[j] = eps
        B[:, j] = (f(x0, u0 + du) - f(x0, u0 - du)) / (2 * eps)
    A, B = A[:n, :n], B[:n]
    return A, B


# ----------------------------------------------------------------------------------------
# the model object


class XCell:
    """X-Cell .60 helicopter (xcell.md), ENU/FLU interface, NED/FRD inside.

    Constructor: ``params`` (:class:`XCellParams`), ``rho`` (kg/m³), ``g`` (m/s²), ``position``
    (3,) ENU m, ``velocity`` (3,) ENU m/s, ``yaw`` rad (ENU, from east counter-clockwise),
    ``attach_offset`` m (cable attachment below the g.c. along body −z FLU). The state is
    initialised at the trim for the air-relative initial velocity (hover trim at rest); optional
    ``f_ext`` (3,) world ENU N and ``wind`` (3,) ENU m/s are included in that initial trim."""

    def __init__(self, params: XCellParams, *, rho: float, g: float, position, velocity, yaw: float,
                 attach_offset: float, f_ext=None, wind=None):
        if not isinstance(params, XCellParams):
            raise TypeError(f"params: expected XCellParams, got {type(params).__name__}")
        self.params = params
        self.rho, self.g, self.attach_offset = float(rho), float(g), float(attach_offset)
        self.P = pack_params(params, self.rho, self.g, self.attach_offset)
        pos = _vec3("position", position)
        vel = _vec3("velocity", velocity)
        fe = np.zeros(3) if f_ext is None else frames.world_vec(_vec3("f_ext", f_ext))
        wn = np.zeros(3) if wind is None else frames.world_vec(_vec3("wind", wind))
        psi = frames.yaw(float(yaw))
        v_ned = frames.world_vec(vel)
        va = v_ned - wn
        c, s = math.cos(psi), math.sin(psi)
        tp = trim(params, rho=self.rho, g=self.g, airspeed=c * va[0] + s * va[1],
                  side_speed=-s * va[0] + c * va[1], climb_rate=-va[2], f_ext_ned=fe, wind_ned=wn,
                  yaw=psi, attach_offset=self.attach_offset)
        self.trim_point = tp
        self.x = tp["state"].copy()
        self.x[0:3] = frames.world_vec(pos)
        self.lam = tp["lam"].copy()
        self.aux = np.zeros(_NAUX)
        self.out = np.zeros(12)
        self._enu = np.zeros(STATE_VECTOR_SIZE)  # state() output buffer (see _enu_state)
        self.ctrl = np.array([tp["collective"], tp["lon"], tp["lat"], tp["pedal"], tp["throttle"]])
        self._fe = fe
        self._wn = wn
        self._fw = np.zeros(6)  # step() input buffer: f_ext, wind (ENU; see _step_enu)
        self._n_dt, self._n = None, 1
        self.t = 0.0
        # fill acceleration/attachment outputs for the initial state
        self.x = _advance(self.x, self.ctrl, fe, wn, self.P, self.lam, self.aux, 0.0, 1, self.out)

    def step(self, dt: float, actuators: dict, f_ext: np.ndarray, wind: np.ndarray) -> None:
        """Advance ``dt`` s (RK4, inner step ≤ ``params.step``), inputs held constant.

        ``actuators``: ``collective`` (main-rotor collective pitch θ0, rad), ``lon`` (longitudinal
        cyclic, rad, + = aft stick / nose up), ``lat`` (lateral cyclic, rad, + = right roll),
        ``pedal`` (tail pitch above ``delta_r_trim``, rad, + = nose right), optional ``throttle``
        (0..1; used only when ``params.governor`` is false, otherwise the governor sets it).
        ``f_ext`` (3,) world ENU force (N) acting at the attachment point; ``wind`` (3,) ENU air-mass
        velocity (m/s); arrays or sequences of numbers."""
        if not dt > 0.0:
            raise ValueError(f"dt: expected > 0 s, got {dt!r}")
        c = self.ctrl
        try:
            c[0] = actuators["collective"]
            c[1] = actuators["lon"]
            c[2] = actuators["lat"]
            c[3] = actuators["pedal"]
        except KeyError as e:
            raise KeyError(f"actuators: missing key {e.args[0]!r} (expected collective, lon, lat, pedal)") from None
        c[4] = actuators.get("throttle", c[4]) if not self.params.governor else 0.0
        if len(f_ext) != 3 or len(wind) != 3:
            raise ValueError(f"f_ext, wind: expected 3-vectors (world ENU), got {f_ext!r}, {wind!r}")
        fw = self._fw
        fw[0], fw[1], fw[2] = f_ext
        fw[3], fw[4], fw[5] = wind
        if dt != self._n_dt:  # inner steps for this dt (cached: dt is the node period)
            self._n_dt, self._n = dt, max(1, int(math.ceil(dt / self.params.step - 1e-9)))
        _step_enu(self.x, c, fw, self.P, self.lam, self.aux, float(dt), self._n, self.out, self._enu)
        self.t += dt

    def set_governor_setpoint(self, omega: float) -> None:
        """Rotor-speed set-point of the engine governor (rad/s; ``omega_nom`` at construction).
        An external rotor-speed controller (ArduPilot's RSC in set-point mode) drives it."""
        if not (omega >= 0.0 and math.isfinite(omega)):
            raise ValueError(f"governor set-point: expected a rotor speed >= 0 rad/s, got {omega!r}")
        self.P[_GSET] = float(omega)

    def set_rigid_state(self, position, velocity, quaternion, angular_velocity) -> None:
        """Overwrite the rigid-body state (ENU/FLU: position m, velocity m/s, quaternion
        [w, x, y, z] FLU→ENU, body rates rad/s), keeping the rotor states (flapping, rotor
        speed, governor). For a ground contact outside the model (it has none)."""
        q_ned = frames.attitude(np.asarray(quaternion, dtype=float))
        R = frames.quat_to_matrix(q_ned)
        self.x[0:3] = frames.world_vec(_vec3("position", position))
        self.x[3:6] = R.T @ frames.world_vec(_vec3("velocity", velocity))
        self.x[6:10] = q_ned
        self.x[10:13] = frames.body_vec(_vec3("angular_velocity", angular_velocity))
        z = np.zeros(3)  # refresh the attachment outputs (a zero-length step), held: no acceleration
        self.x = _advance(self.x, self.ctrl, z, z, self.P, self.lam, self.aux, 0.0, 1, self.out)
        self.out[0:3] = 0.0
        _enu_state(self.x, self.out, self._enu)

    def step_state(self, dt: float, actuators: dict, f_ext, wind) -> list[float]:
        """:meth:`step`, then the new :meth:`state` as one flat list of floats laid out as
        :data:`barlift.sims.vehicle_state.STATE_VECTOR` (the same numbers, without the dict)."""
        self.step(dt, actuators, f_ext, wind)
        return self._enu.tolist()

    def state(self) -> dict:
        """ENU/FLU state: ``position`` (3, m), ``velocity`` (3, m/s), ``quaternion`` [w, x, y, z]
        body FLU → world ENU, ``angular_velocity`` (3, body FLU, rad/s), ``yaw`` (rad, ENU),
        ``acceleration`` (3, world ENU m/s², kinematic), ``rotor_speed`` (rad/s), ``attach_point``
        (3, world ENU m), ``attach_velocity`` (3, world ENU m/s). Lists of floats."""
        _enu_state(self.x, self.out, self._enu)
        s = self._enu.tolist()
        return {k: s[i] for k, i in STATE_VECTOR.items()}

    def internals(self) -> dict:
        """Diagnostics (NED/FRD): flapping a1, b1 (rad), Euler roll/pitch/yaw (rad), governor
        integrator, and the rotor internals of the last derivative evaluation (thrust, ct,
        lambda0, tail_thrust, throttle, engine_power, ...)."""
        d = _aux_dict(self.aux)
        phi, theta, psi = frames.quat_to_euler(self.x[6:10])
        d.update(a1=float(self.x[13]), b1=float(self.x[14]), roll=phi, pitch=theta, yaw_ned=psi,
                 governor_integrator=float(self.x[16]), state_ned=self.x.copy())
        return d


def _vec3(name, v) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected 3 finite numbers, got {v!r}")
    return a
