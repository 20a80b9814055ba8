"""Lumped-mass cables and bar: two Kelvin–Voigt chains ending in the two ends of a stiff bar.

Specification: ``models/cable_bar.md``; parameters: paper Table 1 and ``paper/NOTES.md`` §3–§4.
Owned by issue 3.

Model
-----
Each cable c ∈ {0, 1} (UAV c+1) is a chain of ``cable_masses`` point masses of ``cable_mass``
plus the bar-end mass (``bar_mass`` / 2), joined by ``cable_masses + 1`` Kelvin–Voigt links of
rest length ℓ0 = ``cable_length`` / (``cable_masses`` + 1) (Table 1: 39 masses, 40 links of
0.1 m, ℓC = 4.0 m). Link 0 joins the UAV's attachment point (kinematic: it moves with the UAV's
reported velocity during the inner steps) to the first cable mass. The two bar ends are joined
by one stiff Kelvin–Voigt link of rest length ℓB (the bar).

Forces on every mass (world ENU, N):

- gravity −m g ẑ;
- links: f = k (ℓ − ℓ0) + c (Δv·ê) along the unit link vector ê. ``tension_only`` (default on)
  makes cable links slack: f = max(f, 0) and f = 0 when ℓ < ℓ0 (a slack cable pushes nothing,
  the damper of a slack link carries nothing either). The bar link always acts both ways;
- drag, per link segment: F = −½ ρ C_d (D ℓ) |v_n| v_n, with v the air-relative velocity of the
  segment midpoint and v_n its component normal to the segment. Axial flow is neglected (skin
  friction is left to the linear air friction). Half of the segment's drag goes to each end;
  the attachment-side half of link 0 is a force on the UAV and is added to the reported cable
  force. The bar (C_d 0.82, D = ``bar_diameter``, ℓB) is split in two halves, one per end, each
  with its own end velocity (so bar rotation is damped too);
- linear air friction −b (v − w) on every mass, air-relative like the drag (option
  ``air_friction_relative_to_air = false``: −b v, a pure damping that wind does not load);
- ground z = 0, cable masses (Table 1): normal = max(0, k_g·pen − c_abs·v_z) (repulsion
  10 N/m, absorption 0.2 N·s/m), tangential viscous friction −c_f v_xy (0.02 N·s/m);
- bar ends on the ground and on the robot platforms: stiff penalty contact
  N = max(0, k_s pen − c_s v_rel,z) (2e5 N/m, 2e3 N·s/m) with regularised Coulomb friction
  F_t = −μ N v_t / √(|v_t|² + ε²) (μ = 0.5, ε = 0.01 m/s), v_t relative to the surface. A
  platform is the rectangle ``platform_length`` × ``platform_width`` (along × across the
  heading) centred on the robot's control point at its height h_r; it moves with the robot's
  velocity and yaw rate during the inner steps. A bar end is on a platform when it is inside
  the rectangle and 0 < h_r − z < ``contact_depth``. Only the bar ends touch platforms (the
  bar's radius is neglected: the end point is the contact point); cable masses touch the
  ground only.

Bar link (the spec's choice to document): a Kelvin–Voigt link of ``bar_stiffness`` = 1e6 N/m
with damping c = 2 ζ √(k μ), μ = m_end/2 the reduced mass of the two ends, ζ = 1
(``bar_damping_ratio``). Its axial mode (≈920 rad/s) is 7× below the cable chain's top mode, so
it does not limit the step. In the static hang the splayed cables pull the ends apart with
≈6.1 N: the bar stretches by ≈6 µm.

Integration
-----------
Two schemes, chosen by ``integrator`` (both first order, both compiled; each call of
:meth:`Payload.step` runs n = ⌈dt_exchange / inner_dt⌉ inner steps of h = dt_exchange / n in one
compiled (numba) call and returns period averages).

``integrator = "explicit"``: semi-implicit (symplectic) Euler, v += a h; x += v h, with forces evaluated at (x_n, v_n) and the
attachment points / platforms at their position at t_n.

Stability: the stiffest mode is the cable chain's top mode (neighbouring masses in
antiphase), ω = 2√(k/m) ≈ 6.96e3 rad/s, with ζ = cω/2k ≈ 0.087 from the link damping. For
x'' + 2ζωx' + ω²x = 0 the semi-implicit Euler map is stable for ωh < 2(√(ζ²+1) − ζ), i.e.
h < 263 µs (:func:`stability_limit`; the bar link, ≈920 rad/s, and the bar-end contact,
≈290 rad/s, allow far more). The constructor refuses an ``inner_dt`` above 0.9 × that limit.

Measured (``bench/payload.py --sweep``: Table 1 parameters, paper initial pose, static hang
swung to α0 = 0.05 rad, 10 s; errors relative to h = 25 µs; "driven" = RMS error of UAV 1's
10 ms force series over its RMS fluctuation while UAV 1 moves with 0.5 sin(2πt) m/s):

=======  ========  ===========  ===========  ====================  ============
h (µs)   stable    period err   mean F_z     energy drift, no      driven force
                                err          dissipation (10 s)    error
=======  ========  ===========  ===========  ====================  ============
300      no (blows up)
280      no (blows up)
270      marginal  −1.3e-4      −8.1e-5      2.2e-4                9.8e-4
250      yes       −7.5e-7      −7.2e-10     2.0e-4                9.2e-4
200      yes       −5.8e-7      −5.4e-10     1.6e-4                7.2e-4
125      yes       −3.3e-7      −2.8e-10     1.0e-4                4.1e-4
**100**  yes       −2.5e-7      −2.1e-10     8.0e-5                3.1e-4
50       yes       −8.3e-8      −6.5e-11     4.0e-5                1.0e-4
=======  ========  ===========  ===========  ====================  ============

Energy and force errors are first order in h, as expected. ``inner_dt`` = 100 µs (10 inner
steps per 1 ms exchange) is the explicit scheme's step (the default scheme is the implicit one,
below): 2.6× below the stability limit, so a stiffer choice
(bar, contact, more or lighter cable masses) keeps a margin, with every figure above converged
to < 1e-3. The kernel integrates in a structure-of-arrays work buffer (one row per coordinate,
the attachment point as slot 0 of each chain) so that its link and mass loops vectorise; it runs
the full model at ≈1.3e6 inner steps/s on one core (``bench/payload.py``; 6.7e5 with the former
(N, 3) layout).

Linearly implicit integration (``integrator = "implicit"``)
----------------------------------------------------------
The explicit step is bounded by the axial modes of the stiff links, which carry no information
the co-simulation needs (the cable chain's top modes are at ≈1.1 kHz; the exchange period is
1 ms). The implicit scheme treats the stiff terms — the axial Kelvin–Voigt law of every cable
link and of the bar link, and the bar-end contacts — by one Newton step of backward Euler from
(x_n, v_n), and everything else explicitly as before (gravity, drag, air friction, the cable
masses' soft ground, the settling damping, and the part of each link force that comes from the
link's rotation, f ∂ê/∂x: the transverse and pendulum motion keep the symplectic scheme's
energy behaviour). With F* the forces at (x_n, v_n), the stiff laws evaluated at the explicit
prediction x_n + h v_n,

    M Δv = h F* − G λ,   v_{n+1} = v_n + Δv,   x_{n+1} = x_n + h v_{n+1},

where each link l contributes the rank-one Jacobian of its axial law: with ê its unit vector at
x_n (fixed over the step) its axial force at the end of the step is

    f_l = k (ℓ_n − ℓ0) + (c + h k) ℓ̇_{n+1} = f*_l + (c + h k) ê·(Δv_b − Δv_a),

f*_l = k (ℓ_n − ℓ0) + (c + h k) ℓ̇_n (the bar link the same with k_B, c_B). Writing g_l ∈ R^{3N}
for the link's direction vector (+n_l on its first mass along the path below, −n_l on its
second, n_l = ±ê) and β_l = h (c + h k), the correction impulses λ_l = β_l g_lᵀ Δv solve

    (M + Σ_l β_l g_l g_lᵀ) Δv = h F*   ⇔   (I + B Gᵀ M⁻¹ G) λ = B Gᵀ M⁻¹ h F*,  Δv = M⁻¹ (h F* − G λ)

(Woodbury; B = diag β_l, G = [g_l]). The links form one path — attachment 1 → chain 1 → bar →
chain 2 (bar end up) → attachment 2, 2 (M + 1) + 1 links — and neighbouring links share one
mass, so S = Gᵀ M⁻¹ G is tridiagonal: S_ll = n_lᵀ (M_a⁻¹ + M_b⁻¹) n_l,
S_l,l+1 = −n_lᵀ M_shared⁻¹ n_l+1 (an attachment point has M⁻¹ = 0). One scalar Thomas sweep over
the 81 links solves it, O(n) and exactly: I + B S = B (B⁻¹ + S) with B⁻¹ + S symmetric positive
definite, so no pivoting is needed (a slack link's row reads λ = 0). A bar end in contact
replaces m I by m I + h (c_s + h k_s) ẑẑᵀ + h (μN/s)(I − v_t v_tᵀ/s²) (normal law at the
predicted height, s = √(|v_t|² + ε²); the friction's velocity Jacobian at fixed N), a 3 × 3
inverse per end; the stiff contact is then implicit too.

Tension-only links: a link takes part in a step iff its end-of-step length ℓ_n + h ℓ̇_{n+1} ≥ ℓ0
and its force f_l ≥ 0 (the explicit rule at the end of the step). ℓ̇_{n+1} is first predicted
as ℓ̇_n; after the solve the rule is checked with the solved velocities and the system solved
again while the set changes (at most ``_NIT`` = 8 solves; nearly always one). Without the check
a link going taut within a step at 1 ms would act explicitly for that step (h²k/m ≈ 12).

Outputs: the attach force is the link-0 force the step applied, f*ê − λ n/h, plus its drag half;
a contact force is N* − (c_s + h k_s) Δv_z. At rest Δv = 0 iff F = 0: the scheme's equilibria —
static hang, tensions, wind deflection, resting on platforms — are the model's own whatever h.

Properties (W-method theory: one Newton step with any Jacobian is first-order consistent):
first order, like the explicit scheme, and it is the explicit scheme for h → 0. Backward Euler
is unconditionally stable on the linear spring–dampers, and it damps: a link gets an
effective damping h k on top of c (40 N·s/m at 1 ms against the physical 1), i.e. a mode of
angular frequency ω an extra ζ ≈ ω h / 2. The chain's kHz axial modes are wiped out (as
intended); the bar's bounce on the cables (≈20 rad/s) gets ζ ≈ 0.01 at 1 ms against the
physical 2.6e-4 — see the measured table. The terms left explicit bound the step: the cables'
transverse modes ω⊥ = 2√(T/(m ℓ0)) (symplectic: ω⊥ h < 2) and the cable masses' ground contact.
:func:`stability_limit` takes T = 2 × the suspended weight (one cable carrying the whole
payload at 2 g, ω⊥ ≈ 1.1e3 rad/s; the paper run's largest top force is 36.5 N), so
h < 1.8 ms and ``inner_dt`` ≤ 0.9 × that (the exchange period, 1 ms, caps it in a run).

Measured (``bench/payload.py --study [--paper DIR]``; the model-level rows as in the explicit
table — paper pose, static hang swung to α0 = 0.05 rad, 10 s — but against the explicit scheme
at 100 µs; "bounce ζ": damping ratio of the bar's ≈20 rad/s bounce, released from the static
hang at 0.05 m/s; the paper run: in-process, the largest UAV or bar-centre distance from the
explicit 100 µs run at the same stamps, up to 0.1 s before touchdown and over the whole run):

==============  ==========  ===========  ====================  ========  ============
scheme, h       period err  mean F_z     energy drift, no      bounce ζ  driven force
                            err          dissipation (10 s)              error
==============  ==========  ===========  ====================  ========  ============
explicit 0.1    —           —            8.0e-5                8.7e-4    —
implicit 0.1    2.9e-8      −9.9e-7      8.2e-5                1.8e-3    3.4e-3
implicit 0.25   −4.3e-7     −2.2e-6      2.0e-4                3.3e-3    8.4e-3
**implicit 0.5** −1.2e-6    −3.5e-6      4.0e-4                5.6e-3    1.6e-2
implicit 1      −2.9e-6     −5.0e-6      8.0e-4                1.0e-2    3.0e-2
implicit 2      −6.4e-6     −5.8e-6      1.6e-3                2.0e-2    5.1e-2
==============  ==========  ===========  ====================  ========  ============

==============  ==========  ==========  ==========  =========  ==========  ============
paper run,      max dev     max dev     max dev     bar dev    touchdown,  final bar
scheme, h       UAV 1 (mm)  UAV 2 (mm)  bar (mm)    to touch-  settled     x-y err (m)
                                                    down (mm)  (s)
==============  ==========  ==========  ==========  =========  ==========  ============
explicit 0.1    —           —           —           —          162.76,     0.02526
                                                               166.16
explicit 0.05   0.017       0.012       0.023       0.022      same        0.02528
implicit 0.1    0.10        0.17        0.18        0.17       166.18      0.02523
implicit 0.25   4.7         4.4         0.62        0.24       same        0.02520
**implicit      4.6         4.6         1.0         0.34       same        0.02505
0.5**
implicit 1      14          13          2.1         0.52       166.14      0.02493
==============  ==========  ==========  ==========  =========  ==========  ============

(h in ms; ``python bench/payload.py --study --paper DIR``, 2026-12-22, the paper scenario with
the landing of that day; the switch is at 134.18 s and touchdown at 162.76 s in every run.)
Period and mean force are exact to < 1e-5 at every step (the equilibria are the model's). The
bounce damping is ζ_phys + ln(1 + ω²h²)/(2ωh) ≈ 8.7e-4 + ωh/2, as backward Euler predicts
(``tests/test_payload.py``). "max dev" is the largest distance from the explicit 0.1 ms run at
the same stamps over the whole run, "bar dev to touchdown" the bar centre's up to 0.1 s before
touchdown. Up to touchdown every step keeps the bar within 0.6 mm; the UAVs' larger whole-run
figures come after it, while they unload their cables (a force-driven descent). At 0.1 and
1 ms ``settled`` (each end ≥ 40 % of the weight for 1 s) is declared one 20 ms controller sample
later or earlier; at 0.25 and 0.5 ms every stage time is the reference's. The default is
``integrator = "implicit"``, ``inner_dt`` = 0.5 ms: the paper run's stage times unchanged and
every trajectory within 5 mm of the explicit 100 µs reference, for ≈ 2.3× less wall time of the
whole in-process paper run than the explicit scheme (12.8 s against 28.7 s for the loop, the
study's runs side by side on one loaded machine); the explicit scheme stays selectable
(``integrator = "explicit"``, ``inner_dt`` ≤ 0.9 × 263 µs).

Units SI, world frame ENU (z up). Cables are indexed c = 0, 1 in arrays (UAV 1, UAV 2); robot
platforms j = 0, 1 (robot 1, robot 2). Bar end c is the last mass of cable c.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Literal

import msgspec
import numba
import numpy as np
from msgspec import Meta

# --------------------------------------------------------------------------- parameters


class PayloadParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``[payload]``: cables, bar, contacts and integration (paper Table 1; NOTES §3–§4).

    Air density and gravity are not here: they come from ``[env]``.
    """

    enabled: bool = True
    initial_alpha: Annotated[
        float, Meta(ge=-1.2, le=1.2, description="initial lateral swing α about the UAV segment line, rad")
    ] = 0.0
    initial_shape: Annotated[
        Literal["static", "straight"],
        Meta(
            description="'static': bar at rest in the static hang under the initial attachment points "
            "(cables stretched by the load); 'straight': cables straight and unstretched from the "
            "attachment points to the bar ends (NOTES §4 literally; the bar then bounces)"
        ),
    ] = "static"
    cable_masses: Annotated[int, Meta(ge=1, le=400, description="cable point masses per cable (Table 1: 39)")] = 39
    cable_mass: Annotated[float, Meta(gt=0.0, description="mass of each cable point mass, kg")] = 0.0033
    cable_length: Annotated[
        float, Meta(gt=0.0, description="cable length ℓC, m; link rest length = ℓC/(cable_masses+1)")
    ] = 4.0
    cable_diameter: Annotated[float, Meta(ge=0.0, description="cable diameter, m")] = 0.004
    cable_drag_coefficient: Annotated[float, Meta(ge=0.0, description="cable drag coefficient")] = 1.0
    spring_rate: Annotated[float, Meta(gt=0.0, description="cable link spring rate, N/m")] = 40000.0
    spring_damping: Annotated[float, Meta(ge=0.0, description="cable link damping (Table 1 'spring friction'), N·s/m")] = 1.0
    tension_only: Annotated[bool, Meta(description="cable links carry tension only (slack cables push nothing)")] = True
    bar_mass: Annotated[float, Meta(gt=0.0, description="bar mass, kg (split equally between the two ends)")] = 4.75
    bar_length: Annotated[float, Meta(gt=0.0, description="bar length ℓB, m (Table 1 prints 0.2; NOTES §4: 2.0)")] = 2.0
    bar_diameter: Annotated[float, Meta(ge=0.0, description="bar diameter, m (not in the paper)")] = 0.035
    bar_drag_coefficient: Annotated[float, Meta(ge=0.0, description="bar drag coefficient")] = 0.82
    bar_stiffness: Annotated[float, Meta(gt=0.0, description="stiffness of the bar link, N/m")] = 1.0e6
    bar_damping_ratio: Annotated[float, Meta(ge=0.0, description="damping ratio of the bar link's axial mode")] = 1.0
    air_friction: Annotated[float, Meta(ge=0.0, description="linear air friction on every mass, N·s/m")] = 0.002
    air_friction_relative_to_air: Annotated[
        bool, Meta(description="linear air friction acts on the air-relative velocity (else on the ground-relative one)")
    ] = True
    ground_repulsion: Annotated[float, Meta(ge=0.0, description="ground stiffness for cable masses, N/m")] = 10.0
    ground_absorption: Annotated[float, Meta(ge=0.0, description="ground normal damping for cable masses, N·s/m")] = 0.2
    ground_friction: Annotated[float, Meta(ge=0.0, description="ground viscous friction for cable masses, N·s/m")] = 0.02
    contact_stiffness: Annotated[float, Meta(ge=0.0, description="bar-end contact stiffness (ground, platforms), N/m")] = 2.0e5
    contact_damping: Annotated[float, Meta(ge=0.0, description="bar-end contact damping, N·s/m")] = 2.0e3
    contact_friction: Annotated[float, Meta(ge=0.0, description="bar-end Coulomb friction coefficient μ")] = 0.5
    contact_slip_velocity: Annotated[
        float, Meta(gt=0.0, description="regularisation ε of the Coulomb friction, m/s")
    ] = 0.01
    contact_depth: Annotated[
        float, Meta(gt=0.0, description="a bar end deeper than this below a platform top is not on it, m")
    ] = 0.1
    platform_length: Annotated[float, Meta(gt=0.0, description="robot platform size along its heading, m")] = 0.5
    platform_width: Annotated[float, Meta(gt=0.0, description="robot platform size across its heading, m")] = 0.4
    integrator: Annotated[
        Literal["explicit", "implicit"],
        Meta(
            description="inner integrator: 'explicit' semi-implicit (symplectic) Euler, limited by the cable "
            "chain's top mode (inner_dt <= 0.9 x 263 us); 'implicit' linearly implicit Euler on the stiff "
            "axial link and contact terms, limited by the cables' transverse modes (see sims/payload.py)"
        ),
    ] = "implicit"
    inner_dt: Annotated[
        float, Meta(gt=0.0, le=0.001, description="inner integration step, s (see sims/payload.py docstring)")
    ] = 5.0e-4
    cables_period: Annotated[
        float, Meta(gt=0.0, description="period of the decimated payload/cables output, s")
    ] = 0.1


# --------------------------------------------------------------------------- compiled kernel

# indices into the packed parameter vector
_K, _C, _L0, _KB, _CB, _LB, _G, _KDC, _KDB, _AIR = range(10)
_KG, _CGA, _CGF, _KS, _CS, _MU, _EPS, _DEPTH, _PHL, _PHW, _BETA, _TONLY, _AIRW, _IMPL = range(10, 24)
_NPRM = 24
_G_REF = 9.81  # gravity for the parameter-only stability estimate (the model's g comes from [env]), m/s²

# Rows of the structure-of-arrays work buffer the kernel integrates in (``Payload._work``,
# shape (_NROWS, 2 (M + 2) + 1)). Chain c owns the slots o = c (M + 2) .. o + M + 1: slot o is
# its attachment point (kinematic; mass 0), slots o + 1 .. o + M + 1 its masses from the top (the
# last is bar end c); the last slot of the buffer is a zero pad. Link rows at slot e hold the
# link into slot e from slot e − 1: f ê (the Kelvin–Voigt force on the upper end, ê pointing
# down the chain) and the half of its segment drag each end receives. The link and force rows of
# the attachment slots and of the pad stay 0, so every mass takes "incoming link, outgoing link"
# from the same two formulas and each loop runs over contiguous slots (vectorised).
_RX, _RY, _RZ, _RU, _RV, _RW = range(6)  # position, velocity (m, m/s)
_RFX, _RFY, _RFZ, _RGX, _RGY, _RGZ = range(6, 12)  # link force f ê, drag half (N)
_RTX, _RTY, _RTZ = range(12, 15)  # total force on the slot (N)
_RM, _RMI = 15, 16  # mass (kg) and its inverse (0 for the attachment slots and the pad)
# written by every force evaluation, read by the implicit solve only: the unit vector ê of the
# link into the slot (the bar link's, from bar end 1 to bar end 2, in the pad slot), 1 if that
# link carries force, and at the bar ends −∂F/∂v of their contacts (z: c_s + h k_s; x-y: the
# friction's 2 × 2 block), the link's unclamped force and length
_REX, _REY, _REZ, _RACT = 17, 18, 19, 20
_RCZ, _RFXX, _RFXY, _RFYY = 21, 22, 23, 24
_RFS, _RLL = 25, 26  # the link's predicted force f* before the tension-only clamp (N), its length ℓ (m)
_NROWS = 27

# Contract (FMA), reassociate, reciprocal and approximate-function flags; not nnan/ninf: the
# divergence test after each call must still see NaN and inf. Compiled code is the same on
# every call, so runs stay reproducible bit for bit.
_FAST = True


def work_buffer(mass: np.ndarray) -> np.ndarray:
    """A fresh work buffer (see ``_RX`` …) for the chain masses ``mass`` (2 (M + 1),)."""
    nc = mass.shape[0] // 2
    ne = nc + 1
    w = np.zeros((_NROWS, 2 * ne + 1))
    for c in range(2):
        w[_RM, c * ne + 1 : (c + 1) * ne] = mass[c * nc : (c + 1) * nc]
        w[_RMI, c * ne + 1 : (c + 1) * ne] = 1.0 / mass[c * nc : (c + 1) * nc]
    return w


@numba.njit(cache=True, error_model="numpy", fastmath=_FAST)
def _load(pos, vel, attv, W):
    """State (N,3) arrays and attachment velocities -> work buffer rows."""
    nc = pos.shape[0] // 2
    ne = nc + 1
    for c in range(2):
        for j in range(nc):
            i = c * nc + j
            e = c * ne + j + 1
            W[_RX, e] = pos[i, 0]
            W[_RY, e] = pos[i, 1]
            W[_RZ, e] = pos[i, 2]
            W[_RU, e] = vel[i, 0]
            W[_RV, e] = vel[i, 1]
            W[_RW, e] = vel[i, 2]
        W[_RU, c * ne] = attv[c, 0]
        W[_RV, c * ne] = attv[c, 1]
        W[_RW, c * ne] = attv[c, 2]


@numba.njit(cache=True, error_model="numpy", fastmath=_FAST)
def _store(W, pos, vel):
    """Work buffer -> state (N,3) arrays."""
    nc = pos.shape[0] // 2
    ne = nc + 1
    for c in range(2):
        for j in range(nc):
            i = c * nc + j
            e = c * ne + j + 1
            pos[i, 0] = W[_RX, e]
            pos[i, 1] = W[_RY, e]
            pos[i, 2] = W[_RZ, e]
            vel[i, 0] = W[_RU, e]
            vel[i, 1] = W[_RV, e]
            vel[i, 2] = W[_RW, e]


@numba.njit(cache=True, error_model="numpy", fastmath=_FAST)
def _kv_axial(dx, dy, dz, dvx, dvy, dvz, k, c, l0):
    """Kelvin–Voigt link along (dx, dy, dz) (end b − end a, m) with relative velocity (dvx,
    dvy, dvz) (m/s): its length ℓ, unit vector ê and axial force f = k (ℓ − ℓ0) + c Δv·ê (N,
    positive in tension; f ê acts on end a). Shared by the cable links and the bar link."""
    ll = math.sqrt(dx * dx + dy * dy + dz * dz)
    il = 1.0 / ll
    ex = dx * il
    ey = dy * il
    ez = dz * il
    return ll, ex, ey, ez, k * (ll - l0) + c * (dvx * ex + dvy * ey + dvz * ez)


@numba.njit(cache=True, error_model="numpy", fastmath=_FAST)
def _forces(W, nc, tau, hp, att, attv, plat, wind, prm, f_tmp, cn_tmp):
    """Forces on every slot of the work buffer W at inner time τ (s): the attachment slots
    are put at att + attv·τ, the platforms moved by τ; fills the link rows, the total-force
    rows, f_tmp (2,3) (force of each cable on its UAV: link 0 plus the UAV's drag half) and
    cn_tmp (2, P+1) (normal contact force on each bar end per surface, last column ground).

    hp (s) is the prediction horizon of the stiff terms: 0 for the explicit scheme (the force
    laws of the module docstring at (x_n, v_n)); the step h for the linearly implicit one, which
    evaluates the stiff laws at the explicit predictor (f* and N* of the module docstring: the
    cable links as k (ℓ − ℓ0) + (c + h k) ℓ̇, slack when the predicted length ℓ + h ℓ̇ < ℓ0 or
    f* < 0; the bar link with c_B + h k_B; the bar-end contacts at the predicted height
    z + h ż). It also leaves the data of the implicit solve in W: the unit vector of each link
    (``_REX``…; the bar link in the pad slot), whether the link carries force (``_RACT``) and
    each bar end's contact Jacobian (``_RCZ``, ``_RFXX``…)."""
    ne = nc + 1
    X = W[_RX]
    Y = W[_RY]
    Z = W[_RZ]
    U = W[_RU]
    V = W[_RV]
    Wz = W[_RW]
    FX = W[_RFX]
    FY = W[_RFY]
    FZ = W[_RFZ]
    GX = W[_RGX]
    GY = W[_RGY]
    GZ = W[_RGZ]
    TX = W[_RTX]
    TY = W[_RTY]
    TZ = W[_RTZ]
    M = W[_RM]
    EX = W[_REX]
    EY = W[_REY]
    EZ = W[_REZ]
    ACT = W[_RACT]
    g = prm[_G]
    air = prm[_AIR]
    beta = prm[_BETA]
    wx = wind[0]
    wy = wind[1]
    wz = wind[2]
    fw = prm[_AIRW]
    k = prm[_K]
    c = prm[_C] + hp * prm[_K]
    l0 = prm[_L0]
    kd = prm[_KDC]
    tonly = prm[_TONLY] > 0.5
    kb = prm[_KB]
    lb = prm[_LB]
    cbar = prm[_CB] + hp * prm[_KB]
    kdb = prm[_KDB]
    kg = prm[_KG]
    cga = prm[_CGA]
    cgf = prm[_CGF]
    ks = prm[_KS]
    cs = prm[_CS]
    mu = prm[_MU]
    eps2 = prm[_EPS] * prm[_EPS]
    npl = plat.shape[0]
    depth = prm[_DEPTH]
    phl = prm[_PHL]
    phw = prm[_PHW]
    ea = ne - 1  # bar end 1 (last slot of chain 0)
    eb = 2 * ne - 1  # bar end 2
    for cb in range(2):
        o = cb * ne
        X[o] = att[cb, 0] + attv[cb, 0] * tau
        Y[o] = att[cb, 1] + attv[cb, 1] * tau
        Z[o] = att[cb, 2] + attv[cb, 2] * tau
    # Kelvin–Voigt links with their segment drag (normal component, at the midpoint)
    for cb in range(2):
        o = cb * ne
        for j in range(nc):
            a = o + j
            b = a + 1
            ll, ex, ey, ez, f = _kv_axial(X[b] - X[a], Y[b] - Y[a], Z[b] - Z[a],
                                          U[b] - U[a], V[b] - V[a], Wz[b] - Wz[a], k, c, l0)
            act = 1.0
            W[_RFS, b] = f
            W[_RLL, b] = ll
            if tonly and (ll + hp * ((U[b] - U[a]) * ex + (V[b] - V[a]) * ey + (Wz[b] - Wz[a]) * ez) < l0
                          or f < 0.0):
                f = 0.0
                act = 0.0
            FX[b] = f * ex
            FY[b] = f * ey
            FZ[b] = f * ez
            EX[b] = ex
            EY[b] = ey
            EZ[b] = ez
            ACT[b] = act
            mx = 0.5 * (U[a] + U[b]) - wx
            my = 0.5 * (V[a] + V[b]) - wy
            mz = 0.5 * (Wz[a] + Wz[b]) - wz
            va = mx * ex + my * ey + mz * ez
            nx = mx - va * ex
            ny = my - va * ey
            nz = mz - va * ez
            sd = -0.5 * kd * ll * math.sqrt(nx * nx + ny * ny + nz * nz)
            GX[b] = sd * nx
            GY[b] = sd * ny
            GZ[b] = sd * nz
    # per mass: air friction, gravity, incoming link (−f ê + drag half), outgoing link
    # (+f ê + drag half; the slot after a bar end is an attachment slot or the pad: 0)
    for cb in range(2):
        o = cb * ne
        f_tmp[cb, 0] = FX[o + 1] + GX[o + 1]
        f_tmp[cb, 1] = FY[o + 1] + GY[o + 1]
        f_tmp[cb, 2] = FZ[o + 1] + GZ[o + 1]
        for j in range(nc):
            e = o + 1 + j
            m = M[e]
            TX[e] = -air * (U[e] - fw * wx) - beta * m * U[e] + GX[e] - FX[e] + FX[e + 1] + GX[e + 1]
            TY[e] = -air * (V[e] - fw * wy) - beta * m * V[e] + GY[e] - FY[e] + FY[e + 1] + GY[e + 1]
            TZ[e] = -air * (Wz[e] - fw * wz) - beta * m * Wz[e] - m * g + GZ[e] - FZ[e] + FZ[e + 1] + GZ[e + 1]
    # bar link (both ways) and bar drag, one half per end with its own velocity
    ll, ex, ey, ez, f = _kv_axial(X[eb] - X[ea], Y[eb] - Y[ea], Z[eb] - Z[ea],
                                  U[eb] - U[ea], V[eb] - V[ea], Wz[eb] - Wz[ea], kb, cbar, lb)
    TX[ea] += f * ex
    TY[ea] += f * ey
    TZ[ea] += f * ez
    TX[eb] -= f * ex
    TY[eb] -= f * ey
    TZ[eb] -= f * ez
    EX[eb + 1] = ex
    EY[eb + 1] = ey
    EZ[eb + 1] = ez
    if kdb > 0.0:
        for e in (ea, eb):
            mx = U[e] - wx
            my = V[e] - wy
            mz = Wz[e] - wz
            va = mx * ex + my * ey + mz * ez
            nx = mx - va * ex
            ny = my - va * ey
            nz = mz - va * ez
            sd = -kdb * math.sqrt(nx * nx + ny * ny + nz * nz)
            TX[e] += sd * nx
            TY[e] += sd * ny
            TZ[e] += sd * nz
    # ground contact of cable masses (Table 1 values)
    for cb in range(2):
        o = cb * ne
        for j in range(nc - 1):
            e = o + 1 + j
            if Z[e] < 0.0:
                nrm = -kg * Z[e] - cga * Wz[e]
                if nrm > 0.0:
                    TZ[e] += nrm
                TX[e] -= cgf * U[e]
                TY[e] -= cgf * V[e]
    # bar ends on the ground (column npl) and on the platforms: stiff penalty contact with
    # a horizontal surface at height sz moving with (svx, svy), regularised Coulomb friction
    for cb in range(2):
        e = ea if cb == 0 else eb
        W[_RCZ, e] = 0.0
        W[_RFXX, e] = 0.0
        W[_RFXY, e] = 0.0
        W[_RFYY, e] = 0.0
        for j in range(npl + 1):
            cn_tmp[cb, j] = 0.0
        ez_ = Z[e] + hp * Wz[e]
        for j in range(npl + 1):
            if j == npl:
                if not ez_ < 0.0:
                    continue
                sz = 0.0
                svx = 0.0
                svy = 0.0
            else:
                sz = plat[j, 2]
                if not (ez_ < sz and ez_ > sz - depth):
                    continue
                th = plat[j, 3] + plat[j, 6] * tau
                om = plat[j, 6]
                rx = X[e] - (plat[j, 0] + plat[j, 4] * tau)
                ry = Y[e] - (plat[j, 1] + plat[j, 5] * tau)
                ct = math.cos(th)
                st = math.sin(th)
                if not (abs(ct * rx + st * ry) <= phl and abs(-st * rx + ct * ry) <= phw):
                    continue
                svx = plat[j, 4] - om * ry
                svy = plat[j, 5] + om * rx
            nrm = ks * (sz - ez_) - cs * Wz[e]
            if nrm <= 0.0:
                continue
            vtx = U[e] - svx
            vty = V[e] - svy
            sf = -mu * nrm / math.sqrt(vtx * vtx + vty * vty + eps2)
            TX[e] += sf * vtx
            TY[e] += sf * vty
            TZ[e] += nrm
            cn_tmp[cb, j] = nrm
            if hp > 0.0:
                # −∂F/∂v of this contact: normal c_s + h k_s (the normal law at the predicted
                # height), friction (μN/s)(I − u uᵀ) at fixed N, u = v_t / s (1/s = −sf/(μN));
                # written apart from the force so that the explicit scheme's arithmetic is untouched
                r = -sf / (mu * nrm)
                ux = vtx * r
                uy = vty * r
                W[_RCZ, e] += cs + hp * ks
                W[_RFXX, e] -= sf * (1.0 - ux * ux)
                W[_RFXY, e] += sf * ux * uy
                W[_RFYY, e] -= sf * (1.0 - uy * uy)


@numba.njit(cache=True, error_model="numpy", fastmath=_FAST)
def _sums(f_sum, cn_sum, f_tmp, cn_tmp, add):
    """add = 1: f_sum += f_tmp, cn_sum += cn_tmp (one inner step's forces into the period's
    sums); add = 0: zero the sums."""
    for cc in range(2):
        for d in range(3):
            f_sum[cc, d] = f_sum[cc, d] + f_tmp[cc, d] if add > 0.5 else 0.0
        for j in range(cn_sum.shape[1]):
            cn_sum[cc, j] = cn_sum[cc, j] + cn_tmp[cc, j] if add > 0.5 else 0.0


@numba.njit(cache=True, error_model="numpy", fastmath=_FAST)
def _integrate(pos, vel, nsteps, h, att, attv, plat, wind, prm, f_sum, cn_sum, cn_last, f_tmp, cn_tmp, W):
    """nsteps semi-implicit Euler steps of h (s) of the state pos, vel (N,3), run in the work
    buffer W, with the attachment points at att + attv·τ and the platforms moved by τ at inner
    time τ. Accumulates f_sum (2,3) (force of each cable on its UAV) and cn_sum (2, P+1)
    (normal contact force on bar end c from platform j, last column: ground); f_tmp, cn_tmp and
    cn_last hold those of the last evaluated step. nsteps = 0 evaluates the forces
    of the current state once (τ = 0) and does not step."""
    nc = pos.shape[0] // 2
    ne = nc + 1
    _load(pos, vel, attv, W)
    X = W[_RX]
    Y = W[_RY]
    Z = W[_RZ]
    U = W[_RU]
    V = W[_RV]
    Wz = W[_RW]
    TX = W[_RTX]
    TY = W[_RTY]
    TZ = W[_RTZ]
    MI = W[_RMI]
    _sums(f_sum, cn_sum, f_tmp, cn_tmp, 0.0)
    for s in range(max(nsteps, 1)):
        _forces(W, nc, s * h, 0.0, att, attv, plat, wind, prm, f_tmp, cn_tmp)
        _sums(f_sum, cn_sum, f_tmp, cn_tmp, 1.0)
        if nsteps == 0:
            break
        for cb in range(2):
            o = cb * ne
            for j in range(nc):
                e = o + 1 + j
                mi = MI[e] * h
                vx = U[e] + TX[e] * mi
                vy = V[e] + TY[e] * mi
                vz = Wz[e] + TZ[e] * mi
                U[e] = vx
                V[e] = vy
                Wz[e] = vz
                X[e] += vx * h
                Y[e] += vy * h
                Z[e] += vz * h
    cn_last[:, :] = cn_tmp
    _store(W, pos, vel)


# rows of the implicit solve's scratch buffer (``Payload._scratch``, shape (_NSROWS, 2 (M + 2) + 1)):
# per slot, M_e⁻¹ h F_e (then Δv) and the symmetric effective inverse mass (xx, xy, yy, zz);
# per link in path order, its direction n_l, β_l and the tridiagonal system's rows
_SQX, _SQY, _SQZ, _SIXX, _SIXY, _SIYY, _SIZZ = range(7)
_SNX, _SNY, _SNZ, _SBT, _SA, _SB, _SC, _SD, _SCP, _SDP, _SLM = range(7, 18)
_SDX, _SDY, _SDZ = range(18, 21)  # Δv per slot
_NSROWS = 21
_NIT = 8  # most solves per step while the cable links' slack/taut set changes


@numba.njit(cache=True, error_model="numpy", fastmath=_FAST)
def _path_slot(p, nc):
    """Work-buffer slot of mass p in path order (chain 1 from the top, then chain 2 from its
    bar end up); p = −1 and p = 2 (M + 1) give the two attachment slots."""
    return p + 1 if p < nc else 2 * (nc + 1) - 1 - p + nc


@numba.njit(cache=True, error_model="numpy", fastmath=_FAST)
def _solve_links(W, S, nc, h, bc, bbar):
    """Δv (rows ``_SDX`` … of S) of one linearly implicit step from the forces in W's total-force
    rows, the links' unit vectors and slack/taut flags and the effective inverse masses in S:
    (I + B S) λ = B Gᵀ M⁻¹ h F along the path attachment 1 → chain 1 → bar → chain 2 →
    attachment 2 (Thomas algorithm; the matrix is B (B⁻¹ + S) with B⁻¹ + S symmetric positive
    definite, so no pivoting is needed; a row with β = 0 reads λ = 0), then
    Δv = M⁻¹ (h F − G λ). bc, bbar: β of a taut cable link and of the bar link (s)."""
    ne = nc + 1
    nl = 2 * nc + 1
    eb = 2 * ne - 1
    TX = W[_RTX]
    TY = W[_RTY]
    TZ = W[_RTZ]
    EX = W[_REX]
    EY = W[_REY]
    EZ = W[_REZ]
    ACT = W[_RACT]
    QX = S[_SQX]
    QY = S[_SQY]
    QZ = S[_SQZ]
    IXX = S[_SIXX]
    IXY = S[_SIXY]
    IYY = S[_SIYY]
    IZZ = S[_SIZZ]
    NX = S[_SNX]
    NY = S[_SNY]
    NZ = S[_SNZ]
    BT = S[_SBT]
    AA = S[_SA]
    BB = S[_SB]
    CC = S[_SC]
    DD = S[_SD]
    CP = S[_SCP]
    DP = S[_SDP]
    LM = S[_SLM]
    DX = S[_SDX]
    DY = S[_SDY]
    DZ = S[_SDZ]
    # q = M⁻¹ h F (0 in the attachment slots and the pad, whose inverse mass is 0)
    for e in range(2 * ne):
        fx = h * TX[e]
        fy = h * TY[e]
        QX[e] = IXX[e] * fx + IXY[e] * fy
        QY[e] = IXY[e] * fx + IYY[e] * fy
        QZ[e] = IZZ[e] * h * TZ[e]
    # link directions n_l (+n on the link's first mass in path order, −n on its second) and β_l
    for ll in range(nl):
        if ll < nc:
            e = ll + 1
            sg = 1.0
            bt = bc * ACT[e]
        elif ll == nc:
            e = eb + 1
            sg = 1.0
            bt = bbar
        else:
            e = 2 * ne + nc - ll
            sg = -1.0
            bt = bc * ACT[e]
        NX[ll] = sg * EX[e]
        NY[ll] = sg * EY[e]
        NZ[ll] = sg * EZ[e]
        BT[ll] = bt
    # rows of (I + B S) λ = B ρ: S = Gᵀ M⁻¹ G, ρ = Gᵀ q
    for ll in range(nl):
        e1 = _path_slot(ll - 1, nc)
        e2 = _path_slot(ll, nc)
        nx = NX[ll]
        ny = NY[ll]
        nz = NZ[ll]
        bt = BT[ll]
        s11 = (nx * (IXX[e1] + IXX[e2]) * nx + 2.0 * nx * (IXY[e1] + IXY[e2]) * ny
               + ny * (IYY[e1] + IYY[e2]) * ny + nz * (IZZ[e1] + IZZ[e2]) * nz)
        BB[ll] = 1.0 + bt * s11
        DD[ll] = bt * (nx * (QX[e1] - QX[e2]) + ny * (QY[e1] - QY[e2]) + nz * (QZ[e1] - QZ[e2]))
        if ll + 1 < nl:  # shared mass e2: S_{l,l+1} = −n_lᵀ M⁻¹ n_{l+1}
            mx = NX[ll + 1]
            my = NY[ll + 1]
            mz = NZ[ll + 1]
            s12 = -(nx * (IXX[e2] * mx + IXY[e2] * my) + ny * (IXY[e2] * mx + IYY[e2] * my) + nz * IZZ[e2] * mz)
            CC[ll] = bt * s12
            AA[ll + 1] = BT[ll + 1] * s12
    CP[0] = CC[0] / BB[0]
    DP[0] = DD[0] / BB[0]
    for ll in range(1, nl):
        den = 1.0 / (BB[ll] - AA[ll] * CP[ll - 1])
        CP[ll] = CC[ll] * den if ll + 1 < nl else 0.0
        DP[ll] = (DD[ll] - AA[ll] * DP[ll - 1]) * den
    LM[nl - 1] = DP[nl - 1]
    for ll in range(nl - 2, -1, -1):
        LM[ll] = DP[ll] - CP[ll] * LM[ll + 1]
    # Δv_p = q_p + M⁻¹ (n_p λ_p − n_{p+1} λ_{p+1})
    for p in range(2 * nc):
        e = _path_slot(p, nc)
        jx = NX[p] * LM[p] - NX[p + 1] * LM[p + 1]
        jy = NY[p] * LM[p] - NY[p + 1] * LM[p + 1]
        jz = NZ[p] * LM[p] - NZ[p + 1] * LM[p + 1]
        DX[e] = QX[e] + IXX[e] * jx + IXY[e] * jy
        DY[e] = QY[e] + IXY[e] * jx + IYY[e] * jy
        DZ[e] = QZ[e] + IZZ[e] * jz


@numba.njit(cache=True, error_model="numpy", fastmath=_FAST)
def _integrate_implicit(pos, vel, nsteps, h, att, attv, plat, wind, prm, f_sum, cn_sum, cn_last, f_tmp, cn_tmp,
                        W, S):
    """nsteps (≥ 1) linearly implicit Euler steps of h (s) (module docstring, "Integration"),
    with the same inputs, accumulators and work buffer W as :func:`_integrate`; S is the
    scratch buffer of the solve (``_SQX`` …). Per step: the forces at (x_n, v_n) with the stiff
    laws predicted (:func:`_forces` with hp = h); Δv from :func:`_solve_links`, solved again
    while the slack/taut set of the cable links it implies changes (at most ``_NIT`` solves);
    then v += Δv, x += h v."""
    nc = pos.shape[0] // 2
    ne = nc + 1
    nl = 2 * nc + 1  # links in path order: 0 = attachment 1, nc = bar, 2 nc = attachment 2
    ea = ne - 1
    eb = 2 * ne - 1
    _load(pos, vel, attv, W)
    X = W[_RX]
    Y = W[_RY]
    Z = W[_RZ]
    U = W[_RU]
    V = W[_RV]
    Wz = W[_RW]
    TX = W[_RTX]
    TY = W[_RTY]
    TZ = W[_RTZ]
    M = W[_RM]
    MI = W[_RMI]
    EX = W[_REX]
    EY = W[_REY]
    EZ = W[_REZ]
    ACT = W[_RACT]
    IXX = S[_SIXX]
    IXY = S[_SIXY]
    IYY = S[_SIYY]
    IZZ = S[_SIZZ]
    NX = S[_SNX]
    NY = S[_SNY]
    NZ = S[_SNZ]
    LM = S[_SLM]
    DX = S[_SDX]
    DY = S[_SDY]
    DZ = S[_SDZ]
    k = prm[_K]
    c = prm[_C]
    l0 = prm[_L0]
    tonly = prm[_TONLY] > 0.5
    bc = h * (prm[_C] + h * prm[_K])  # β of a taut cable link
    bbar = h * (prm[_CB] + h * prm[_KB])  # β of the bar link
    czk = prm[_CS] + h * prm[_KS]
    npl = plat.shape[0]
    for e in range(S.shape[1]):  # scalar inverse masses (the bar ends are redone per step); Δv 0
        IXX[e] = MI[e]
        IXY[e] = 0.0
        IYY[e] = MI[e]
        IZZ[e] = MI[e]
        DX[e] = 0.0
        DY[e] = 0.0
        DZ[e] = 0.0
    _sums(f_sum, cn_sum, f_tmp, cn_tmp, 0.0)
    for s in range(nsteps):
        _forces(W, nc, s * h, h, att, attv, plat, wind, prm, f_tmp, cn_tmp)
        # bar ends: (m I + h J_contact)⁻¹, J_contact = [[fxx, fxy, 0], [fxy, fyy, 0], [0, 0, cz]]
        for e in (ea, eb):
            a11 = M[e] + h * W[_RFXX, e]
            a12 = h * W[_RFXY, e]
            a22 = M[e] + h * W[_RFYY, e]
            idet = 1.0 / (a11 * a22 - a12 * a12)
            IXX[e] = a22 * idet
            IXY[e] = -a12 * idet
            IYY[e] = a11 * idet
            IZZ[e] = 1.0 / (M[e] + h * W[_RCZ, e])
        for _it in range(_NIT):
            _solve_links(W, S, nc, h, bc, bbar)
            if not tonly:
                break
            # the slack/taut set the solution implies (the rule of :func:`_forces` at the new
            # velocities); where it differs from the one solved with, switch the link's force
            # f* ê in or out and solve again
            changed = False
            for cb in range(2):
                o = cb * ne
                for j in range(nc):
                    b = o + 1 + j
                    a = b - 1
                    ex = EX[b]
                    ey = EY[b]
                    ez = EZ[b]
                    ld = ((U[b] + DX[b] - U[a] - DX[a]) * ex + (V[b] + DY[b] - V[a] - DY[a]) * ey
                          + (Wz[b] + DZ[b] - Wz[a] - DZ[a]) * ez)
                    ln = W[_RLL, b] + h * ld
                    act = 0.0 if (ln < l0 or k * (ln - l0) + c * ld < 0.0) else 1.0
                    if act != ACT[b]:
                        changed = True
                        ACT[b] = act
                        fs = W[_RFS, b] * (2.0 * act - 1.0)  # + f* on switching in, − f* out
                        TX[a] += fs * ex
                        TY[a] += fs * ey
                        TZ[a] += fs * ez
                        TX[b] -= fs * ex
                        TY[b] -= fs * ey
                        TZ[b] -= fs * ez
                        W[_RFX, b] = act * W[_RFS, b] * ex
                        W[_RFY, b] = act * W[_RFS, b] * ey
                        W[_RFZ, b] = act * W[_RFS, b] * ez
            if not changed:
                break
        # v += Δv; x += h v
        for e in range(2 * ne):
            vx = U[e] + DX[e]
            vy = V[e] + DY[e]
            vz = Wz[e] + DZ[e]
            U[e] = vx
            V[e] = vy
            Wz[e] = vz
            X[e] += vx * h
            Y[e] += vy * h
            Z[e] += vz * h
        # the forces the step applied: link 0 corrected by −G λ / h at the attachment, the
        # contact normals by −(c_s + h k_s) Δv_z
        ih = 1.0 / h
        for cb in range(2):
            o = cb * ne
            lk = 0 if cb == 0 else nl - 1
            sg = -ih if cb == 0 else ih
            f_tmp[cb, 0] = W[_RFX, o + 1] + W[_RGX, o + 1] + sg * NX[lk] * LM[lk]
            f_tmp[cb, 1] = W[_RFY, o + 1] + W[_RGY, o + 1] + sg * NY[lk] * LM[lk]
            f_tmp[cb, 2] = W[_RFZ, o + 1] + W[_RGZ, o + 1] + sg * NZ[lk] * LM[lk]
            e = ea if cb == 0 else eb
            for j in range(npl + 1):
                if cn_tmp[cb, j] > 0.0:
                    cn_tmp[cb, j] -= czk * DZ[e]
        _sums(f_sum, cn_sum, f_tmp, cn_tmp, 1.0)
    cn_last[:, :] = cn_tmp
    _store(W, pos, vel)


@numba.njit(cache=True, error_model="numpy")
def _swing(mx, my, mz, mvx, mvy, mvz, dx, dy, ddx, ddy, cx, cy, cz, cvx, cvy, cvz):
    """α, α̇ (NOTES §3): m (velocity mv) the attachment midpoint, (dx, dy) the UAV x-y segment
    (rate ddx, ddy) giving γ2, c (velocity cv) the bar centre."""
    rx = cx - mx
    ry = cy - my
    rz = cz - mz
    rdx = cvx - mvx
    rdy = cvy - mvy
    rdz = cvz - mvz
    q = dx * dx + dy * dy
    g2 = math.atan2(dy, dx)
    g2d = (dx * ddy - dy * ddx) / q if q > 1e-12 else 0.0
    s = math.sin(g2)
    c = math.cos(g2)
    a = rx * s - ry * c
    b = -rz
    ad = rdx * s - rdy * c + g2d * (rx * c + ry * s)
    bd = -rdz
    den = a * a + b * b
    alpha = math.atan2(a, b)
    alpha_dot = (ad * b - a * bd) / den if den > 1e-12 else 0.0
    return alpha, alpha_dot


@numba.njit(cache=True, error_model="numpy")
def _summary(pos, vel, att, attv, ref_pos, ref_vel, out):
    """out[0:6] bar ends, [6:12] their velocities, [12:15] centre, [15] yaw, [16] pitch,
    [17] α, [18] α̇ (m = attachment midpoint, γ2 from the ref (UAV) x-y segment)."""
    n = pos.shape[0]
    a = n // 2 - 1
    b = n - 1
    for d in range(3):
        out[d] = pos[a, d]
        out[3 + d] = pos[b, d]
        out[6 + d] = vel[a, d]
        out[9 + d] = vel[b, d]
        out[12 + d] = 0.5 * (pos[a, d] + pos[b, d])
    dx = pos[b, 0] - pos[a, 0]
    dy = pos[b, 1] - pos[a, 1]
    dz = pos[b, 2] - pos[a, 2]
    ll = math.sqrt(dx * dx + dy * dy + dz * dz)
    out[15] = math.atan2(dy, dx)
    out[16] = math.asin(max(-1.0, min(1.0, dz / ll)))
    al, ald = _swing(
        0.5 * (att[0, 0] + att[1, 0]), 0.5 * (att[0, 1] + att[1, 1]), 0.5 * (att[0, 2] + att[1, 2]),
        0.5 * (attv[0, 0] + attv[1, 0]), 0.5 * (attv[0, 1] + attv[1, 1]), 0.5 * (attv[0, 2] + attv[1, 2]),
        ref_pos[1, 0] - ref_pos[0, 0], ref_pos[1, 1] - ref_pos[0, 1],
        ref_vel[1, 0] - ref_vel[0, 0], ref_vel[1, 1] - ref_vel[0, 1],
        out[12], out[13], out[14],
        0.5 * (vel[a, 0] + vel[b, 0]), 0.5 * (vel[a, 1] + vel[b, 1]), 0.5 * (vel[a, 2] + vel[b, 2]),
    )
    out[17] = al
    out[18] = ald


@numba.njit(cache=True, error_model="numpy")
def _pack(pos, vel, att, attv, ref_pos, ref_vel, f_sum, cn_sum, cn_last, inv_n, b):
    """Fill the output buffer b (layout in :meth:`Payload._outputs`)."""
    for c in range(2):
        for d in range(3):
            b[3 * c + d] = f_sum[c, d] * inv_n
            b[6 + 3 * c + d] = att[c, d]
    _summary(pos, vel, att, attv, ref_pos, ref_vel, b[12:31])
    npl = cn_sum.shape[1] - 1
    o = 31
    for c in range(2):
        for j in range(npl):
            b[o + c * npl + j] = cn_sum[c, j] * inv_n
    o += 2 * npl
    b[o] = cn_sum[0, npl] * inv_n
    b[o + 1] = cn_sum[1, npl] * inv_n
    o += 2
    for c in range(2):
        for j in range(npl):
            b[o + c * npl + j] = cn_last[c, j]
    o += 2 * npl
    n = pos.shape[0]
    nc = n // 2
    for c in range(2):
        base = o + c * (nc + 1) * 3
        for d in range(3):
            b[base + d] = att[c, d]
        for j in range(nc):
            for d in range(3):
                b[base + 3 * (j + 1) + d] = pos[c * nc + j, d]


# --------------------------------------------------------------------------- model


@dataclass
class PayloadOutputs:
    """Outputs of one exchange period (world ENU, SI). The arrays are views into one fresh
    buffer per call (never aliased with the model state).

    attach_force: (2,3) N, force of cable c on UAV c+1, averaged over the period (link 0 force
        plus the attachment-side half of link 0's drag), acting at ``attach_point``.
    attach_point: (2,3) m, attachment points at the end of the period.
    bar_ends, bar_end_velocities: (2,3) m, m/s (bar end c = end of cable c).
    bar_center: (3,) m. bar_yaw = atan2(Δy, Δx), bar_pitch = asin(Δz/|Δ|), Δ = end 2 − end 1 (rad).
    alpha, alpha_dot: lateral pendular angle (rad) and rate (rad/s), NOTES §3 (see :func:`swing_angle`).
    contact_force: (2, P) N, period-averaged normal force of platform j on bar end c.
    in_contact: (2, P) bool, bar end c on platform j at the last inner step.
    ground_force: (2,) N, period-averaged ground normal force on each bar end.
    cables: (2, M+1, 3) m, each cable's attachment point then its masses (last = bar end).
    """

    attach_force: np.ndarray
    attach_point: np.ndarray
    bar_ends: np.ndarray
    bar_end_velocities: np.ndarray
    bar_center: np.ndarray
    bar_yaw: float
    bar_pitch: float
    alpha: float
    alpha_dot: float
    contact_force: np.ndarray
    in_contact: np.ndarray
    ground_force: np.ndarray
    cables: np.ndarray


def _limit(omega: float, zeta: float) -> float:
    """Largest stable h of semi-implicit Euler on x'' + 2ζω x' + ω² x = 0 (explicit damping):
    the Jury conditions give ωh < 2(√(ζ² + 1) − ζ) and 2ζωh < 2."""
    lim = 2.0 * (math.sqrt(zeta * zeta + 1.0) - zeta) / omega
    return min(lim, 1.0 / (zeta * omega)) if zeta > 0.0 else lim


def stability_limit(p: PayloadParams) -> tuple[float, str]:
    """Stability limit of the inner step (s) for ``p.integrator`` and the mode that sets it.

    Explicit: the cable chain's top mode ω = 2√(k/m) (neighbouring masses in antiphase;
    ζ = c ω / 2k), the bar link ω = √(k_B/μ), the bar-end contact ω = √(k_s/m_end).
    Implicit: the terms left explicit — the cables' top transverse mode ω⊥ = 2√(T/(m ℓ0)) under
    the reference tension T = 2 × the suspended weight (one cable carrying the whole payload at
    2 g: the paper run's largest top tension is well below it, see the module docstring) and
    the cable masses' ground contact ω = √(k_g/m) with its absorption."""
    m_end = 0.5 * p.bar_mass
    if p.integrator == "implicit":
        l0 = p.cable_length / (p.cable_masses + 1)
        tension = 2.0 * (p.bar_mass + 2 * p.cable_masses * p.cable_mass) * _G_REF
        modes = [(_limit(2.0 * math.sqrt(tension / (p.cable_mass * l0)), 0.0), "the cables' top transverse mode")]
        if p.ground_repulsion > 0.0:
            w_g = math.sqrt(p.ground_repulsion / p.cable_mass)
            modes.append((_limit(w_g, p.ground_absorption / (2.0 * math.sqrt(p.ground_repulsion * p.cable_mass))),
                          "the cable masses' ground contact"))
        return min(modes)
    w_c = 2.0 * math.sqrt(p.spring_rate / p.cable_mass)
    mu = 0.5 * m_end
    w_b = math.sqrt(p.bar_stiffness / mu)
    modes = [(_limit(w_c, p.spring_damping * w_c / (2.0 * p.spring_rate)), "the cable chain's top mode"),
             (_limit(w_b, p.bar_damping_ratio), "the bar link")]
    if p.contact_stiffness > 0.0:
        w_s = math.sqrt(p.contact_stiffness / m_end)
        modes.append((_limit(w_s, p.contact_damping / (2.0 * math.sqrt(p.contact_stiffness * m_end))),
                      "the bar-end contact"))
    return min(modes)


def check_inner_dt(p: PayloadParams) -> None:
    """Refuse an ``inner_dt`` above 0.9 × :func:`stability_limit` with an error naming the field."""
    h_max, what = stability_limit(p)
    if p.inner_dt > 0.9 * h_max:
        raise ValueError(
            f"payload.inner_dt: {p.inner_dt:g} s is above 0.9 x the {p.integrator} integrator's stability "
            f"limit {h_max:.3g} s set by {what}; expected <= {0.9 * h_max:.3g} s"
        )


def _as(name: str, x, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"{name}: expected an array of shape {shape}, got {a.shape}")
    if not math.isfinite(float(a.sum())):
        raise ValueError(f"{name}: expected finite values, got {a.tolist()}")
    return a


#: offsets in the flat input vector of :meth:`Payload.advance`: attach_pos (2,3), attach_vel
#: (2,3), ref_pos (2,3), ref_vel (2,3), wind (3,), then platforms (P,7)
U_ATT, U_ATTV, U_REF, U_REFV, U_WIND, U_PLAT = 0, 6, 12, 18, 24, 27


def input_size(npl: int) -> int:
    """Length of the flat input vector of :meth:`Payload.advance` for npl platforms."""
    return U_PLAT + 7 * npl


@numba.njit(cache=True, error_model="numpy")
def _advance(pos, vel, W, S, prm, u, nsteps, h, dt, ref_dt, advance_attach, attach, attach_vel,
             f_sum, cn_sum, cn_last, f_tmp, cn_tmp, b):
    """One exchange period dt (s) in one call: validate the flat inputs u (:data:`U_ATT` …),
    run :func:`_integrate` or, when ``prm[_IMPL]`` is set, :func:`_integrate_implicit` (scratch
    buffer S) (nsteps of h), move the attachment points to the end of the period
    (``attach`` = att + attv·dt, or att when not advance_attach; ``attach_vel`` = attv) and
    fill the output buffer b (:func:`_pack`) with the reference points ref_pos + ref_vel·ref_dt.
    Returns 0, 1 (a non-finite input: nothing is changed) or 2 (the integration diverged)."""
    s = 0.0
    for i in range(u.shape[0]):
        s += u[i] * 0.0
    if s != 0.0:
        return 1
    npl = (u.shape[0] - U_PLAT) // 7
    att = u[U_ATT:U_ATTV].reshape((2, 3))
    attv = u[U_ATTV:U_REF].reshape((2, 3))
    wind = u[U_WIND:U_PLAT]
    plat = u[U_PLAT:].reshape((npl, 7))
    if prm[_IMPL] > 0.5:
        _integrate_implicit(pos, vel, nsteps, h, att, attv, plat, wind, prm, f_sum, cn_sum, cn_last, f_tmp, cn_tmp,
                            W, S)
    else:
        _integrate(pos, vel, nsteps, h, att, attv, plat, wind, prm, f_sum, cn_sum, cn_last, f_tmp, cn_tmp, W)
    if not math.isfinite(pos[0, 0] + pos[-1, 2]):
        return 2
    ref = np.empty((2, 3))
    refv = np.empty((2, 3))
    for c in range(2):
        for d in range(3):
            attach[c, d] = att[c, d] + attv[c, d] * dt if advance_attach else att[c, d]
            attach_vel[c, d] = attv[c, d]
            refv[c, d] = u[U_REFV + 3 * c + d]
            ref[c, d] = u[U_REF + 3 * c + d] + refv[c, d] * ref_dt
    _pack(pos, vel, attach, attach_vel, ref, refv, f_sum, cn_sum, cn_last, 1.0 / nsteps, b)
    return 0


def swing_angle(attach, attach_vel, bar_ends, bar_vel, ref_pos=None, ref_vel=None) -> tuple[float, float]:
    """α and α̇ of NOTES §3: m = midpoint of the attachment points (the joint-point model of
    eqs. (4)–(5) hangs the bar from them), c = bar centre, r = c − m, γ2 = atan2 of the UAV x-y
    segment (``ref_pos``; default the attachment points), e⊥ = [sγ2, −cγ2, 0],
    α = atan2(r·e⊥, −r·ẑ); α̇ is its exact derivative (from ṙ and γ̇2).
    Inputs (2,3) each: positions (m) and velocities (m/s). Returns (rad, rad/s)."""
    a = np.asarray(attach, dtype=float)
    av = np.asarray(attach_vel, dtype=float)
    p = a if ref_pos is None else np.asarray(ref_pos, dtype=float)
    v = av if ref_vel is None else np.asarray(ref_vel, dtype=float)
    m, mv = a.mean(axis=0), av.mean(axis=0)
    c = np.asarray(bar_ends, dtype=float).mean(axis=0)
    cv = np.asarray(bar_vel, dtype=float).mean(axis=0)
    d, dd = p[1] - p[0], v[1] - v[0]
    return _swing(*m, *mv, d[0], d[1], dd[0], dd[1], *c, *cv)


def _rotate(p: np.ndarray, origin: np.ndarray, u: np.ndarray, th: float) -> np.ndarray:
    """Rodrigues rotation of points p (N,3) by th about the line origin + s·u (u unit)."""
    r = p - origin
    c, s = math.cos(th), math.sin(th)
    return origin + r * c + np.cross(u, r) * s + np.outer(r @ u, u) * (1.0 - c)


#: :meth:`Payload.settle` results (positions) by :meth:`Payload._settle_key`: the static hang is
#: computed once per process (the vehicles' initial load and the payload node's initial state
#: are the same relaxation), and the worker zygote's is inherited by every worker it forks
_SETTLED: dict[bytes, np.ndarray] = {}


class Payload:
    """Two lumped-mass cables and a bar (see module docstring).

    ``Payload(params, *, rho, g)``: params a :class:`PayloadParams`; rho air density (kg/m³) and
    g gravity (m/s²) from ``[env]``. Call :meth:`reset` before :meth:`step`.

    State: ``pos``, ``vel`` (N,3) with N = 2 (M + 1), M = ``cable_masses``; rows
    c (M+1) .. c (M+1) + M are cable c's masses from the top, the last being bar end c.
    """

    def __init__(self, params: PayloadParams | None = None, *, rho: float, g: float, check_stability: bool = True):
        p = params if params is not None else PayloadParams()
        if not (rho > 0.0 and g > 0.0):
            raise ValueError(f"rho and g: expected positive values, got rho={rho}, g={g}")
        if check_stability:
            check_inner_dt(p)
        self.params = p
        self.rho = float(rho)
        self.g = float(g)
        self.nc = p.cable_masses + 1  # masses per chain (cable masses + bar end)
        self.n = 2 * self.nc
        self.l0 = p.cable_length / self.nc
        m_end = 0.5 * p.bar_mass
        mass = np.full(self.n, p.cable_mass)
        mass[self.nc - 1] = m_end
        mass[self.n - 1] = m_end
        self.mass = mass
        mu = 0.5 * m_end
        prm = np.zeros(_NPRM)
        prm[_K] = p.spring_rate
        prm[_C] = p.spring_damping
        prm[_L0] = self.l0
        prm[_KB] = p.bar_stiffness
        prm[_CB] = 2.0 * p.bar_damping_ratio * math.sqrt(p.bar_stiffness * mu)
        prm[_LB] = p.bar_length
        prm[_G] = self.g
        prm[_KDC] = 0.5 * self.rho * p.cable_drag_coefficient * p.cable_diameter
        prm[_KDB] = 0.5 * self.rho * p.bar_drag_coefficient * p.bar_diameter * 0.5 * p.bar_length
        prm[_AIR] = p.air_friction
        prm[_KG] = p.ground_repulsion
        prm[_CGA] = p.ground_absorption
        prm[_CGF] = p.ground_friction
        prm[_KS] = p.contact_stiffness
        prm[_CS] = p.contact_damping
        prm[_MU] = p.contact_friction
        prm[_EPS] = p.contact_slip_velocity
        prm[_DEPTH] = p.contact_depth
        prm[_PHL] = 0.5 * p.platform_length
        prm[_PHW] = 0.5 * p.platform_width
        prm[_BETA] = 0.0
        prm[_TONLY] = 1.0 if p.tension_only else 0.0
        prm[_AIRW] = 1.0 if p.air_friction_relative_to_air else 0.0
        prm[_IMPL] = 1.0 if p.integrator == "implicit" else 0.0
        self.prm = prm
        self.pos = np.zeros((self.n, 3))
        self.vel = np.zeros((self.n, 3))
        self.attach = np.zeros((2, 3))
        self.attach_vel = np.zeros((2, 3))
        self.t = 0.0
        # preallocated work arrays
        self._f_sum = np.zeros((2, 3))
        self._f_tmp = np.zeros((2, 3))
        self._work = work_buffer(mass)
        self._scratch = np.zeros((_NSROWS, self._work.shape[1]))
        self._no_plat = np.zeros((0, 7))
        self._zero3 = np.zeros(3)
        self._cn = {}
        self._inner: dict[float, tuple[int, float]] = {}  # dt -> inner_steps(dt)
        self._bsize: dict[int, int] = {}  # platforms -> output buffer size

    # ---------------------------------------------------------------- set-up
    def warmup(self) -> None:
        """Compile the kernel (cached on disk by numba)."""
        saved = (self.pos.copy(), self.vel.copy(), self.attach.copy(), self.attach_vel.copy(), self.t)
        self.reset(np.array([[0.0, -2.0, 10.0], [0.0, 2.0, 10.0]]), shape="straight")
        self.step(1e-3, self.attach, np.zeros((2, 3)), np.zeros((1, 7)), np.zeros(3))
        self.outputs()
        swing_angle(self.attach, self.attach_vel, self.pos[:2], self.vel[:2])
        self.pos[:], self.vel[:], self.attach, self.attach_vel, self.t = saved

    def _cn_bufs(self, npl: int):
        b = self._cn.get(npl)
        if b is None:
            b = (np.zeros((2, npl + 1)), np.zeros((2, npl + 1)), np.zeros((2, npl + 1)))
            self._cn[npl] = b
        return b

    def default_bar_ends(self, attach) -> np.ndarray:
        """Bar ends (2,3) for straight unstretched cables: the bar horizontal, centred below the
        attachment midpoint, along the attachment segment's x-y direction, at the depth where the
        shorter cable is exactly ℓC (h = √(ℓC² − (d−ℓB)²/4) for equal heights, NOTES §4)."""
        att = _as("attach", attach, (2, 3))
        p = self.params
        dxy = att[1, :2] - att[0, :2]
        d = float(np.hypot(*dxy))
        u = dxy / d if d > 1e-9 else np.array([0.0, 1.0])
        off = 0.5 * abs(d - p.bar_length)
        if off >= p.cable_length:
            raise ValueError(
                f"attach: UAV attachment points {d:.3f} m apart cannot hold a bar of {p.bar_length} m "
                f"on cables of {p.cable_length} m"
            )
        h = math.sqrt(p.cable_length**2 - off**2)
        mxy = 0.5 * (att[0, :2] + att[1, :2])
        zc = min(att[0, 2], att[1, 2]) - h
        ends = np.zeros((2, 3))
        ends[0, :2] = mxy - 0.5 * p.bar_length * u
        ends[1, :2] = mxy + 0.5 * p.bar_length * u
        ends[:, 2] = zc
        return ends

    def reset(
        self,
        attach,
        bar_ends=None,
        *,
        shape: str | None = None,
        alpha: float = 0.0,
        velocity=None,
        wind=None,
        settle_time: float = 10.0,
        settle_rate: float | None = None,
    ) -> None:
        """Set the initial state.

        attach: (2,3) m, attachment points (world ENU), held still while building the shape.
        bar_ends: (2,3) m, bar ends for the straight shape (default :meth:`default_bar_ends`).
        shape: ``"straight"`` — cable masses evenly spaced on straight lines from the
            attachment points to the bar ends, at rest; ``"static"`` — then relaxed to the
            static hang (:meth:`settle`, under ``wind`` (3,) m/s if given); None — the
            ``initial_shape`` parameter.
        alpha: rad, then the whole shape is rotated about the attachment line so that the bar
            swings sideways by α (NOTES §3 sign: positive towards e⊥ = [sγ2, −cγ2, 0]).
        velocity: (3,) m/s, uniform initial velocity of every mass (default zero).
        settle_time (s), settle_rate (1/s): relaxation for ``"static"`` (see :meth:`settle`).
        """
        att = _as("attach", attach, (2, 3))
        ends = self.default_bar_ends(att) if bar_ends is None else _as("bar_ends", bar_ends, (2, 3))
        shape = self.params.initial_shape if shape is None else shape
        if shape not in ("straight", "static"):
            raise ValueError(f"shape: expected 'straight' or 'static', got {shape!r}")
        self.attach = att.copy()
        self.attach_vel = np.zeros((2, 3))
        nc = self.nc
        s = (np.arange(nc) + 1.0) / nc
        for c in range(2):
            self.pos[c * nc : (c + 1) * nc] = att[c] + s[:, None] * (ends[c] - att[c])
        self.vel[:] = 0.0
        self.t = 0.0
        if shape == "static":
            self.settle(settle_time, rate=settle_rate, wind=wind)
        if alpha != 0.0:
            u = att[1] - att[0]
            nu = np.linalg.norm(u)
            if nu < 1e-9:
                raise ValueError("attach: the two attachment points coincide; alpha needs a segment line")
            u = u / nu
            # rotating by +θ about u moves −ẑ towards u × (−ẑ) = −e⊥ (for a horizontal u)
            self.pos[:] = _rotate(self.pos, att[0], u, -float(alpha))
        if velocity is not None:
            self.vel[:] = _as("velocity", velocity, (3,))

    def settle(self, duration: float = 10.0, *, rate: float | None = None, wind=None, platforms=None) -> None:
        """Relax to static equilibrium under the current (fixed) attachment points by dynamic
        relaxation: the normal dynamics plus a mass-proportional damping −β m v (β = ``rate``,
        default 2·√(g/ℓC), critical for the slowest pendulum mode) for ``duration`` s; then the
        velocities are zeroed. The equilibrium is the model's own (β vanishes at rest)."""
        beta = 2.0 * math.sqrt(self.g / self.params.cable_length) if rate is None else float(rate)
        self.prm[_BETA] = beta
        key = self._settle_key(duration, wind, platforms)
        done = _SETTLED.get(key)
        try:
            if done is not None:  # the same relaxation from the same state: its result
                self.pos[:] = done
            else:
                att_v = np.zeros((2, 3))
                n = max(1, int(round(duration / 0.01)))
                for _ in range(n):
                    self.step(0.01, self.attach, att_v, platforms, wind, advance_attach=False)
                if len(_SETTLED) >= 16:
                    _SETTLED.clear()
                _SETTLED[key] = self.pos.copy()
        finally:
            self.prm[_BETA] = 0.0
        self.vel[:] = 0.0
        self.t = 0.0
        self.attach_vel[:] = 0.0

    def _settle_key(self, duration, wind, platforms) -> bytes:
        """Everything :meth:`settle` depends on: the state, the attachment points, the packed
        parameters (with β), the masses, the inner step and the relaxation's inputs."""
        import msgspec

        arrs = [np.ascontiguousarray(a, dtype=np.float64).tobytes() for a in
                (self.pos, self.vel, self.attach, self.prm, self.mass,
                 np.zeros(0) if wind is None else wind, np.zeros(0) if platforms is None else platforms)]
        return msgspec.msgpack.encode((self.params, float(duration), wind is None, platforms is None, arrs))

    # ---------------------------------------------------------------- stepping
    def inner_steps(self, dt: float) -> tuple[int, float]:
        """Number of inner steps and their length for an exchange period dt (s)."""
        n = max(1, math.ceil(dt / self.params.inner_dt - 1e-9))
        return n, dt / n

    def step(
        self,
        dt: float,
        attach_pos,
        attach_vel,
        platforms=None,
        wind=None,
        *,
        ref_pos=None,
        ref_vel=None,
        advance_attach: bool = True,
    ) -> PayloadOutputs:
        """Advance by one exchange period dt (s).

        attach_pos: (2,3) m, attachment points at the start of the period (world ENU).
        attach_vel: (2,3) m/s, their velocity, held constant through the inner steps.
        platforms: (P,7) or None — per robot j: top centre x, y (m), top height h_r (m),
            heading (rad, ENU from +x), velocity x, y (m/s), yaw rate (rad/s); held constant
            through the period.
        wind: (3,) m/s, uniform wind (world ENU), or None for still air.
        ref_pos, ref_vel: (2,3) the UAV positions and velocities at the end of the period,
            whose x-y segment gives γ2 for α (NOTES §3); default the attachment points.
        Returns :class:`PayloadOutputs` (period averages, and the state at t + dt).
        """
        if not dt > 0.0:
            raise ValueError(f"dt: expected a positive exchange period in s, got {dt}")
        att = _as("attach_pos", attach_pos, (2, 3))
        attv = _as("attach_vel", attach_vel, (2, 3))
        if platforms is None:
            plat = self._no_plat
        else:
            plat = np.ascontiguousarray(platforms, dtype=np.float64)
            if plat.ndim != 2 or plat.shape[1] != 7:
                raise ValueError(f"platforms: expected shape (P, 7), got {plat.shape}")
        w = self._zero3 if wind is None else _as("wind", wind, (3,))
        npl = plat.shape[0]
        u = np.empty(input_size(npl))
        u[U_ATT:U_ATTV] = att.ravel()
        u[U_ATTV:U_REF] = attv.ravel()
        if ref_pos is None:  # the attachment points at the end of the period
            u[U_REF:U_REFV] = att.ravel()
            u[U_REFV:U_WIND] = attv.ravel()
            ref_dt = dt if advance_attach else 0.0
        else:
            u[U_REF:U_REFV] = _as("ref_pos", ref_pos, (2, 3)).ravel()
            u[U_REFV:U_WIND] = attv.ravel() if ref_vel is None else _as("ref_vel", ref_vel, (2, 3)).ravel()
            ref_dt = 0.0
        u[U_WIND:U_PLAT] = w
        u[U_PLAT:] = plat.ravel()
        return self._wrap(self._run(dt, u, ref_dt, advance_attach), npl)

    def advance(self, dt: float, u: np.ndarray) -> np.ndarray:
        """:meth:`step` for callers that hold their inputs in one flat array already (the payload
        node): the same integration and outputs in one compiled call, without building
        :class:`PayloadOutputs`.

        u: C-contiguous float64 (:func:`input_size` (P),), laid out as :data:`U_ATT` … gives:
        attach_pos, attach_vel (2,3) at the start of the period; ref_pos, ref_vel (2,3) the
        UAV positions and velocities at the start of the period (the outputs use ref_pos +
        ref_vel·dt, the end of the period); wind (3,); platforms (P,7) as in :meth:`step`.
        Non-finite inputs raise ValueError naming the input, as in :meth:`step`. Returns the
        fresh flat output buffer, laid out as :meth:`output_layout` gives."""
        if not dt > 0.0:
            raise ValueError(f"dt: expected a positive exchange period in s, got {dt}")
        return self._run(dt, u, dt, True)

    def _run(self, dt: float, u: np.ndarray, ref_dt: float, advance_attach: bool) -> np.ndarray:
        n, h = self._inner.get(dt) or self._inner_cache(dt)
        npl = (u.shape[0] - U_PLAT) // 7
        cn_sum, cn_last, cn_tmp = self._cn_bufs(npl)
        size = self._bsize.get(npl)
        if size is None:
            size = self._bsize[npl] = self.output_layout(self.nc, npl)["size"]
        b = np.empty(size)  # one fresh buffer per call
        r = _advance(self.pos, self.vel, self._work, self._scratch, self.prm, u, n, h, dt, ref_dt, advance_attach,
                     self.attach, self.attach_vel, self._f_sum, cn_sum, cn_last, self._f_tmp, cn_tmp, b)
        if r == 1:
            for name, lo, hi in (("attach_pos", U_ATT, U_ATTV), ("attach_vel", U_ATTV, U_REF), ("ref_pos", U_REF, U_REFV),
                                 ("ref_vel", U_REFV, U_WIND), ("wind", U_WIND, U_PLAT), ("platforms", U_PLAT, len(u))):
                if not np.all(np.isfinite(u[lo:hi])):
                    raise ValueError(f"{name}: expected finite values, got {u[lo:hi].tolist()}")
        if r == 2:
            raise FloatingPointError(
                f"payload integration diverged at t={self.t:.4f} s (inner_dt={h:g} s): reduce inner_dt"
            )
        self.t += dt
        return b

    def _inner_cache(self, dt: float) -> tuple[int, float]:
        nh = self._inner[dt] = self.inner_steps(dt)
        return nh

    @staticmethod
    def output_layout(nc: int, npl: int) -> dict[str, int]:
        """Offsets in the flat output buffer (:meth:`advance`) for nc masses per chain and npl
        platforms: [0:6] attach_force (2,3), [6:12] attach_point, [12:18] bar_ends,
        [18:24] bar_end_velocities, [24:27] bar_center, [27] bar_yaw, [28] bar_pitch, [29] alpha,
        [30] alpha_dot, then contact_force (2,npl) at ``cn``, ground_force (2,) at ``gr``,
        in_contact (2,npl, > 0 = true) at ``ic``, cables (2,nc+1,3) at ``cb``, total ``size``."""
        o_cn = 31
        o_gr = o_cn + 2 * npl
        o_ic = o_gr + 2
        o_cb = o_ic + 2 * npl
        return {"cn": o_cn, "gr": o_gr, "ic": o_ic, "cb": o_cb, "size": o_cb + 2 * (nc + 1) * 3}

    def _pack_buffer(self, f_sum, cn_sum, cn_last, inv_n, ref_pos, ref_vel) -> np.ndarray:
        npl = cn_sum.shape[1] - 1
        size = self._bsize.get(npl)
        if size is None:
            size = self._bsize[npl] = self.output_layout(self.nc, npl)["size"]
        b = np.empty(size)  # one fresh buffer per call
        _pack(self.pos, self.vel, self.attach, self.attach_vel, ref_pos, ref_vel, f_sum, cn_sum, cn_last, inv_n, b)
        return b

    def _wrap(self, b: np.ndarray, npl: int) -> PayloadOutputs:
        nc = self.nc
        lay = self.output_layout(nc, npl)
        o_cn, o_gr, o_ic, o_cb = lay["cn"], lay["gr"], lay["ic"], lay["cb"]
        return PayloadOutputs(
            attach_force=b[0:6].reshape(2, 3),
            attach_point=b[6:12].reshape(2, 3),
            bar_ends=b[12:18].reshape(2, 3),
            bar_end_velocities=b[18:24].reshape(2, 3),
            bar_center=b[24:27],
            bar_yaw=float(b[27]),
            bar_pitch=float(b[28]),
            alpha=float(b[29]),
            alpha_dot=float(b[30]),
            contact_force=b[o_cn:o_gr].reshape(2, npl),
            in_contact=b[o_ic:o_cb].reshape(2, npl) > 0.0,
            ground_force=b[o_gr:o_ic],
            cables=b[o_cb:].reshape(2, nc + 1, 3),
        )

    def outputs(self, platforms=None, wind=None, *, ref_pos=None, ref_vel=None) -> PayloadOutputs:
        """Outputs of the current state without stepping (instantaneous forces)."""
        plat = self._no_plat if platforms is None else np.ascontiguousarray(platforms, dtype=np.float64)
        w = self._zero3 if wind is None else _as("wind", wind, (3,))
        cn_sum, cn_last, cn_tmp = self._cn_bufs(plat.shape[0])
        _integrate(self.pos, self.vel, 0, 0.0, self.attach, self.attach_vel, plat, w, self.prm,
                   self._f_sum, cn_sum, cn_last, self._f_tmp, cn_tmp, self._work)
        rp = self.attach if ref_pos is None else _as("ref_pos", ref_pos, (2, 3))
        rv = self.attach_vel if ref_vel is None else _as("ref_vel", ref_vel, (2, 3))
        return self._wrap(self._pack_buffer(self._f_tmp, cn_tmp, cn_tmp, 1.0, rp, rv), plat.shape[0])

    # ---------------------------------------------------------------- diagnostics
    def link_lengths(self) -> np.ndarray:
        """(2, M+1) m: lengths of each cable's links, from the attachment down."""
        nc = self.nc
        out = np.empty((2, nc))
        for c in range(2):
            pts = np.vstack([self.attach[c], self.pos[c * nc : (c + 1) * nc]])
            out[c] = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        return out

    def energy(self) -> float:
        """Total mechanical energy, J: kinetic + gravitational (z = 0 datum) + elastic energy of
        the cable links (tension-only: only stretched links store energy) and of the bar link.
        Contact penalty energy is not included (use it away from contacts)."""
        p = self.params
        ke = 0.5 * float(np.sum(self.mass * np.sum(self.vel**2, axis=1)))
        pe = self.g * float(np.sum(self.mass * self.pos[:, 2]))
        st = self.link_lengths() - self.l0
        if p.tension_only:
            st = np.maximum(st, 0.0)
        ee = 0.5 * p.spring_rate * float(np.sum(st**2))
        lb = float(np.linalg.norm(self.pos[-1] - self.pos[self.nc - 1]))
        ee += 0.5 * p.bar_stiffness * (lb - p.bar_length) ** 2
        return ke + pe + ee

    def bar_compression(self) -> float:
        """Spring force of the bar link, N (positive = compressed)."""
        lb = float(np.linalg.norm(self.pos[-1] - self.pos[self.nc - 1]))
        return self.params.bar_stiffness * (self.params.bar_length - lb)

    @property
    def suspended_mass(self) -> float:
        """Bar plus all cable masses, kg."""
        return float(np.sum(self.mass))


def implicit_step_reference(model: Payload, h: float, attach_vel, platforms=None, wind=None):
    """One step of h (s) of the linearly implicit scheme in its readable dense form — the
    reference the compiled :func:`_integrate_implicit` is tested against (it does not change
    ``model``). The forces come from the same compiled force law (:func:`_forces`); the system
    (M + Σ_l β_l g_l g_lᵀ) Δv = h F* of the module docstring is assembled as a dense
    3N × 3N matrix and solved with numpy, the tension-only set re-checked as in the kernel.

    attach_vel: (2,3) m/s; platforms: (P,7) or None; wind: (3,) m/s or None. Returns the
    positions and velocities (N,3) after the step and the force of each cable on its UAV (2,3),
    N."""
    nc, n = model.nc, model.n
    ne = nc + 1
    prm = model.prm
    attv = _as("attach_vel", attach_vel, (2, 3))
    plat = model._no_plat if platforms is None else np.asarray(platforms, dtype=np.float64)
    w = model._zero3 if wind is None else _as("wind", wind, (3,))
    W = model._work.copy()
    f_tmp = np.zeros((2, 3))
    cn_tmp = np.zeros((2, plat.shape[0] + 1))
    _load(model.pos, model.vel, attv, W)
    _forces(W, nc, 0.0, h, model.attach, attv, plat, w, prm, f_tmp, cn_tmp)
    slot = [c * ne + 1 + j for c in range(2) for j in range(nc)]  # row i of pos <-> work slot
    row = {e: i for i, e in enumerate(slot)}
    mat = np.zeros((3 * n, 3 * n))
    for i, e in enumerate(slot):
        mat[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = W[_RM, e] * np.eye(3)
        if e in (ne - 1, 2 * ne - 1):  # bar end: + h × (−∂F_contact/∂v)
            mat[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] += h * np.array(
                [[W[_RFXX, e], W[_RFXY, e], 0.0], [W[_RFXY, e], W[_RFYY, e], 0.0], [0.0, 0.0, W[_RCZ, e]]])
    force = np.stack([W[_RTX, slot], W[_RTY, slot], W[_RTZ, slot]], axis=1).ravel()

    def g_of(a: int, b: int, e: np.ndarray) -> np.ndarray:
        g = np.zeros(3 * n)
        if a in row:
            g[3 * row[a] : 3 * row[a] + 3] = e
        g[3 * row[b] : 3 * row[b] + 3] = -e
        return g

    cable = [(c * ne + j, c * ne + j + 1) for c in range(2) for j in range(nc)]  # (upper, lower) slots
    e_of = {b: W[[_REX, _REY, _REZ], b] for _, b in cable}
    beta = h * (prm[_C] + h * prm[_K])
    bar = h * (prm[_CB] + h * prm[_KB]), g_of(ne - 1, 2 * ne - 1, W[[_REX, _REY, _REZ], 2 * ne])
    for _ in range(_NIT):
        a_mat = mat + bar[0] * np.outer(bar[1], bar[1])
        for a, b in cable:
            if W[_RACT, b] > 0.5:
                g = g_of(a, b, e_of[b])
                a_mat += beta * np.outer(g, g)
        dv = np.linalg.solve(a_mat, h * force)
        vel = model.vel.ravel() + dv
        changed = False
        for a, b in cable:
            va = vel[3 * row[a] : 3 * row[a] + 3] if a in row else attv[a // ne]
            ld = float(e_of[b] @ (vel[3 * row[b] : 3 * row[b] + 3] - va))
            ln = W[_RLL, b] + h * ld
            act = 0.0 if (ln < prm[_L0] or prm[_K] * (ln - prm[_L0]) + prm[_C] * ld < 0.0) else 1.0
            if prm[_TONLY] > 0.5 and act != W[_RACT, b]:
                changed = True
                W[_RACT, b] = act
                force += (2.0 * act - 1.0) * W[_RFS, b] * g_of(a, b, e_of[b])  # ± f* on the link's two ends
        if not changed:
            break
    vel = vel.reshape(n, 3)
    att_force = np.zeros((2, 3))
    for c in range(2):
        b = c * ne + 1
        e = e_of[b]
        act = W[_RACT, b]
        lam = act * beta * float(e @ (-dv[3 * row[b] : 3 * row[b] + 3]))  # λ = β gᵀ Δv of link 0
        att_force[c] = act * W[_RFS, b] * e + W[[_RGX, _RGY, _RGZ], b] - e * lam / h
    return model.pos + h * vel, vel, att_force
