"""Kinematic closed-loop harness of the formation controller (pure Python, no bus).

Integrates the paper's kinematic plant q̇ = v_c − ṽ, q̇_m = v_m,c − ṽ_m (Section 4.3: ṽ is the
velocity tracking error, zero by default = perfect tracking) at the controller period, with a
simple hanging-bar model for the quantities the controller measures (NOTES §3):

- **Bar geometry, quasi-static**: in the vertical plane through the two attachment points
  (0.25 m below each UAV g.c.), the rigid bar (ℓB) hangs from two inextensible cables (ℓC) at
  the configuration of least potential energy. For a bar angle β the points
  q1 = p1 + (ℓB/2)b, q2 = p2 − (ℓB/2)b (b = [cos β, sin β]) are both at ℓC from the bar centre,
  so c = M + H n with M the midpoint of p1 p2, w = q2 − q1, H = √(ℓC² − ‖w‖²/4), n the downward
  unit normal of w; β minimises c_z (1-D Newton, warm-started). The cable tensions T1, T2 then
  balance the bar weight (2×2 solve; the moment balance holds at the minimum). A raised UAV
  carries more of the weight, which is what the weight-distribution task exploits.
- **Lateral swing α**: the bar is rotated about the line p1 p2 by α (the convention of eqs.
  (4)–(5): the bar centre moves along sα·e⊥, e⊥ = [sγ2, −cγ2, 0]); α follows a damped
  pendulum of length L (axis-to-centre distance) driven by the lateral wind drag on the bar and,
  with ``swing="coupled"``, by the lateral acceleration a⊥ of the suspension:
  α̈ = (−g sin α − a⊥ cos α + F_w⊥ cos α / m_B)/L − 2ζ√(g/L) α̇.
  The default ``swing="exogenous"`` leaves a⊥ out: with perfect velocity tracking the
  controller's −A_ℓ feedforward moves the suspension against the measured swing, which in a
  coupled pendulum is a loop of gain 1 (L α̈ (1 − cos α) ≈ −g sin α: ill-posed) — the harness
  studies the controller with the swing as a disturbance (see ``controller.a_l_gain``).
- **Forces on the UAVs**: F_i = T_i (cos α + Lα̇²/g) ê_i + m_cable g (−ẑ), ê_i from UAV i's
  attachment point toward bar end i.
- **Platforms and contact**: robot j carries bar end j on a platform of top height h_r and
  radius ``platform_radius`` around its control point. A hanging end that would be below h_r
  over its platform rests at h_r; the platform takes min(T_z,i, k_c δ_i) of that end's load
  (δ_i = h_r − hanging height, k_c the series stiffness of the 40-link cable, 1000 N/m), the
  cable the rest. With both ends down the bar moves with the robots (no sliding).
- **Obstacles and wind**: the paper's (NOTES §2.4: static [0, 0, 10]; a 2 m circle around
  (10, −5) at 14 m, period T/8) and its wind (5.5 m/s toward +x, 30–90 s) by default.

``run_harness(...)`` returns a dict of numpy arrays (one row per controller step) plus the
event times; see its docstring.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from barlift.controller import tasks as tk
from barlift.controller.formation import ControllerParams, FormationController, LandingParams, Measurement
from barlift.sims.paths import BarTrajectory, PlanarPathParams


@dataclass
class HangingBarParams:
    """Parameters of the harness's bar model (Table 1, NOTES §4 values)."""

    bar_length: float = 2.0
    cable_length: float = 4.0
    attach_offset: float = 0.25
    bar_mass: float = 4.75
    cable_mass: float = 39 * 0.0033
    g: float = 9.7917
    zeta: float = 0.1
    bar_diameter: float = 0.035
    bar_cd: float = 0.82
    air_density: float = 1.151
    cable_stiffness: float = 1000.0
    h_r: float = 0.4
    platform_radius: float = 0.3
    #: "exogenous": the swing is excited by the wind (and α(0)) only; "coupled": also by the
    #: lateral acceleration of the suspension (the UAVs' actual motion)
    swing: str = "exogenous"


def _rotate(v: np.ndarray, k: np.ndarray, ang: float) -> np.ndarray:
    """Rodrigues rotation of v about unit axis k by ang (rad)."""
    c, s = math.cos(ang), math.sin(ang)
    kxv = np.array([k[1] * v[2] - k[2] * v[1], k[2] * v[0] - k[0] * v[2], k[0] * v[1] - k[1] * v[0]])
    return v * c + kxv * s + k * (k @ v) * (1.0 - c)


class HangingBar:
    """Quasi-static bar in the UAVs' vertical plane + damped lateral pendulum + platform contact."""

    def __init__(self, p: HangingBarParams | None = None, alpha0: float = 0.0):
        self.p = p or HangingBarParams()
        self.alpha = alpha0
        self.alpha_dot = 0.0
        self.beta = 0.0
        self.v_mid_prev: np.ndarray | None = None
        self.pinned: np.ndarray | None = None  # (2, 2) bar-end x-y offsets from the robots

    def _zc(self, beta: float, D: float, dz: float) -> tuple[float, float, float, float]:
        lB, lC = self.p.bar_length, self.p.cable_length
        ws = D - lB * math.cos(beta)
        wz = dz - lB * math.sin(beta)
        wn2 = ws * ws + wz * wz
        H = math.sqrt(max(lC * lC - 0.25 * wn2, 1e-12))
        wn = math.sqrt(max(wn2, 1e-24))
        return 0.5 * dz - H * ws / wn, H, ws / wn, wz / wn

    def equilibrium(self, p1: np.ndarray, p2: np.ndarray):
        """Hanging ends (2, 3) and tensions (2,) N for attachment points p1, p2 (α = 0)."""
        lB, lC = self.p.bar_length, self.p.cable_length
        r = p2 - p1
        D = math.hypot(r[0], r[1])
        uh = np.array([r[0], r[1], 0.0]) / D if D > 1e-9 else np.array([1.0, 0.0, 0.0])
        dz = float(r[2])
        b = self.beta
        for _ in range(8):  # Newton on dz_c/dβ = 0
            h = 1e-4
            z0 = self._zc(b, D, dz)[0]
            zp = self._zc(b + h, D, dz)[0]
            zm = self._zc(b - h, D, dz)[0]
            g1 = (zp - zm) / (2 * h)
            g2 = (zp - 2 * z0 + zm) / (h * h)
            if g2 <= 0.0:
                break
            step = max(-0.2, min(0.2, -g1 / g2))
            b += step
            if abs(step) < 1e-9:
                break
        self.beta = b
        _, H, ns_, nz_ = self._zc(b, D, dz)
        # c = M + H n, n = (w_z, −w_s)/|w| in (s, z)
        cs, cz = 0.5 * D + H * nz_, 0.5 * dz - H * ns_
        bs, bz = math.cos(b), math.sin(b)
        e = np.array([[cs - 0.5 * lB * bs, cz - 0.5 * lB * bz], [cs + 0.5 * lB * bs, cz + 0.5 * lB * bz]])
        P = np.array([[0.0, 0.0], [D, dz]])
        U = (P - e) / lC  # unit cable directions end -> attachment point
        W = self.p.bar_mass * self.p.g
        M = np.array([[U[0, 0], U[1, 0]], [U[0, 1], U[1, 1]]])
        try:
            T = np.linalg.solve(M, np.array([0.0, W]))
        except np.linalg.LinAlgError:
            T = np.array([0.5 * W, 0.5 * W])
        ends = np.array([p1 + e[k, 0] * uh + np.array([0.0, 0.0, e[k, 1]]) for k in range(2)])
        return ends, np.maximum(T, 0.0)

    def step(self, q: np.ndarray, qdot: np.ndarray, dt: float, wind: np.ndarray, qm: np.ndarray | None) -> dict:
        """Advance the swing by dt (s) and return the measured bar state.

        Inputs: q (8,) UAV configuration; qdot (8,) actual UAV velocities; wind (3,) m/s;
        qm (4,) robot control points or None. Returns dict with bar_ends (2, 3), bar_center (3,),
        bar_yaw, bar_pitch, alpha, alpha_dot, cable_force (2, 3), forces (2,), contact (2,),
        contact_force (2,).
        """
        p = self.p
        off = np.array([0.0, 0.0, p.attach_offset])
        p1, p2 = q[0:3] - off, q[4:7] - off
        ends0, T = self.equilibrium(p1, p2)
        axis = (p2 - p1) / max(np.linalg.norm(p2 - p1), 1e-9)
        g2 = math.atan2(q[5] - q[1], q[4] - q[0])
        eperp = np.array([math.sin(g2), -math.cos(g2), 0.0])
        c0 = ends0.mean(axis=0)
        rel = c0 - p1
        L = max(float(np.linalg.norm(rel - axis * (axis @ rel))), 0.1)
        v_mid = 0.5 * (qdot[0:3] + qdot[4:7])
        a_mid = np.zeros(3) if self.v_mid_prev is None or dt <= 0 else (v_mid - self.v_mid_prev) / dt
        self.v_mid_prev = v_mid
        wperp = float(wind @ eperp)
        F_w = 0.5 * p.air_density * p.bar_cd * p.bar_length * p.bar_diameter * abs(wperp) * wperp
        if self.pinned is None and dt > 0:
            a_perp = float(a_mid @ eperp) if p.swing == "coupled" else 0.0
            w0 = math.sqrt(p.g / L)
            nsub = 2
            h = dt / nsub
            for _ in range(nsub):
                acc = (-p.g * math.sin(self.alpha) + (F_w / p.bar_mass - a_perp) * math.cos(self.alpha)) / L
                acc -= 2.0 * p.zeta * w0 * self.alpha_dot
                self.alpha_dot += h * acc
                self.alpha += h * self.alpha_dot
        elif self.pinned is not None:
            self.alpha = self.alpha_dot = 0.0
        ends = np.array([p1 + _rotate(ends0[0] - p1, axis, -self.alpha), p1 + _rotate(ends0[1] - p1, axis, -self.alpha)])
        tf = max(math.cos(self.alpha) + L * self.alpha_dot**2 / p.g, 0.0)
        T = T * tf
        # contact with the platforms (robot j under bar end j)
        contact = [False, False]
        cforce = np.zeros(2)
        Tz = np.zeros(2)
        for i, pa in enumerate((p1, p2)):
            u = (pa - ends[i]) / p.cable_length
            Tz[i] = T[i] * max(u[2], 0.0)
        if qm is not None:
            for i in range(2):
                on = np.hypot(*(ends[i][:2] - qm[2 * i : 2 * i + 2])) < p.platform_radius or self.pinned is not None
                delta = p.h_r - ends[i][2]
                if on and delta > 0.0:
                    contact[i] = True
                    cforce[i] = min(Tz[i], p.cable_stiffness * delta)
            gm = math.atan2(qm[3] - qm[1], qm[2] - qm[0])
            cg, sg = math.cos(gm), math.sin(gm)
            if contact[0] and contact[1]:
                if self.pinned is None:  # offsets of the ends from their robots, robot-pair frame
                    rel = np.array([ends[0][:2] - qm[0:2], ends[1][:2] - qm[2:4]])
                    self.pinned = np.column_stack([cg * rel[:, 0] + sg * rel[:, 1], -sg * rel[:, 0] + cg * rel[:, 1]])
            else:
                self.pinned = None
            if self.pinned is not None:
                ends = ends.copy()
                for i in range(2):
                    o = self.pinned[i]
                    ends[i][:2] = qm[2 * i : 2 * i + 2] + [cg * o[0] - sg * o[1], sg * o[0] + cg * o[1]]
            for i in range(2):
                if contact[i]:
                    ends[i][2] = p.h_r
        forces = np.zeros((2, 3))
        for i, pa in enumerate((p1, p2)):
            share = 1.0 - (cforce[i] / Tz[i] if Tz[i] > 1e-9 else 0.0)
            e = ends[i] - pa
            e /= max(np.linalg.norm(e), 1e-9)
            forces[i] = T[i] * share * e - np.array([0.0, 0.0, p.cable_mass * p.g])
        yaw, pitch = tk.bar_yaw_pitch(ends[0], ends[1])
        return dict(
            bar_ends=ends, bar_center=ends.mean(axis=0), bar_yaw=yaw, bar_pitch=pitch, alpha=self.alpha,
            alpha_dot=self.alpha_dot, cable_force=forces, forces=np.linalg.norm(forces, axis=1),
            contact=(bool(contact[0]), bool(contact[1])), contact_force=(float(cforce[0]), float(cforce[1])),
        )


def paper_obstacle_states(T: float = 90.0):
    """ξ_o(t), ξ̇_o(t) of the paper's obstacles (NOTES §2.4): returns f(t) -> (P (2, 3), V (2, 3))."""
    w = 16.0 * math.pi / T

    def f(t: float):
        c, s = math.cos(w * t), math.sin(w * t)
        P = np.array([[0.0, 0.0, 10.0], [2.0 * c + 10.0, 2.0 * s - 5.0, 14.0]])
        V = np.array([[0.0, 0.0, 0.0], [-2.0 * w * s, 2.0 * w * c, 0.0]])
        return P, V

    return f


def paper_wind(t: float) -> np.ndarray:
    """NOTES §4: 5.5 m/s toward +x for 30 s ≤ t ≤ 90 s."""
    return np.array([5.5, 0.0, 0.0]) if 30.0 <= t <= 90.0 else np.zeros(3)


def paper_initial_state(params: ControllerParams | None = None, bar: HangingBarParams | None = None,
                        path: PlanarPathParams | None = None):
    """Initial q (8,), q_m (4,) of NOTES §4: bar centre at ξ_ℓ*(0), UAVs at d = (d_min + d_max)/2
    along the reference heading (UAV 1 ahead), hovering h + 0.25 m above the bar ends; yaws
    along the UAV references; robots at rest on the path's start, ℓB apart, robot 1 leading."""
    p = params or ControllerParams()
    b = bar or HangingBarParams()
    D = BarTrajectory(p.trajectory).evaluate(0.0)
    d = 0.5 * (p.d_min + p.d_max)
    h = math.sqrt(b.cable_length**2 - 0.25 * (d - b.bar_length) ** 2)
    v = D[1][:2]
    u = v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-9 else np.array([1.0, 0.0])
    z = D[0][2] + h + b.attach_offset
    ctl = FormationController(p)
    _, _, _, _, psi, _ = ctl._nav_refs(0.0)
    x1 = D[0][:2] + 0.5 * d * u
    x2 = D[0][:2] - 0.5 * d * u
    q = np.array([x1[0], x1[1], z, psi[0], x2[0], x2[1], z, psi[1]])
    from barlift.sims.paths import PlanarPath

    pp = PlanarPath(path)
    Dp = pp.derivatives(0.0)
    tan = Dp[1] / np.linalg.norm(Dp[1])
    m1 = Dp[0] + 0.5 * b.bar_length * tan
    m2 = Dp[0] - 0.5 * b.bar_length * tan
    return q, np.array([m1[0], m1[1], m2[0], m2[1]])


_STAGE_CODE = {"navigation": 0, "landing": 1, "touchdown": 2, "settled": 3, "failsafe": 4, "idle": 5, "rendezvous": 6}


def run_harness(
    params: ControllerParams | None = None,
    landing: LandingParams | None = None,
    path: PlanarPathParams | None = None,
    duration: float = 175.0,
    dt: float = 0.02,
    velocity_error: Callable[[float, np.ndarray], np.ndarray] | np.ndarray | None = None,
    robot_velocity_error: Callable[[float, np.ndarray], np.ndarray] | np.ndarray | None = None,
    bar: HangingBarParams | None = None,
    obstacles: Callable[[float], tuple[np.ndarray, np.ndarray]] | None | str = "paper",
    wind: Callable[[float], np.ndarray] | None | str = "paper",
    robots: bool = True,
    initial: tuple[np.ndarray, np.ndarray] | None = None,
    payload_measured: bool = True,
    stop_after_settled: float | None = None,
    command_landing_at: float | None = None,
    expose: dict | None = None,
    robot_displacement: Callable[[float], np.ndarray | None] | None = None,
) -> dict:
    """Run the controller in closed loop with the kinematic plant and the hanging-bar model.

    Inputs: params, landing, path (the robots' path; default the paper's circle); duration,
    dt (s); velocity_error ṽ(t, q) (8,) or a constant (8,) — the plant moves with
    q̇ = v_c − ṽ; robot_velocity_error likewise (4,); bar: :class:`HangingBarParams`;
    obstacles: f(t) -> (P (N, 3), V (N, 3)), ``"paper"`` or None; wind: f(t) -> (3,) m/s,
    ``"paper"`` or None; robots: include the robots; initial: (q, q_m) (default
    :func:`paper_initial_state`); payload_measured: False = the controller gets no bar
    measurement (model bar, no forces); stop_after_settled: stop this long after settling (s);
    command_landing_at: start the landing at this time (s) whatever the switch condition (a
    live ``land`` command); expose: a dict that receives ``"controller"`` (the
    :class:`FormationController`, e.g. for a disturbance that depends on its landing phase);
    robot_displacement: f(t) -> (4,) m or None, added to the robots' positions after step t
    (a push: a displacement the robots' measured velocity does not show).

    Returns a dict of arrays, one row per step k (time t_k = k·dt, state before the command):
    ``t``, ``q`` (K, 8), ``qm`` (K, 4), ``v_c`` (K, 8), ``v_mc`` (K, 4), ``qdot`` (K, 8) actual,
    ``V``, ``d``, ``gamma1``, ``gamma2``, ``rho``, ``stage`` (K,) str, ``stage_code`` (K,) int,
    ``bar_center`` (K, 3), ``bar_yaw``, ``bar_pitch``, ``alpha``, ``force_raw`` (K, 2),
    ``force_filtered`` (K, 2), ``contact_force`` (K, 2), ``reference`` (K, 3), ``robot_mid`` (K, 2),
    ``errors`` {name: (K,)}, ``Jd_vt`` and ``J1_vt`` (|J_d ṽ|, |J_1 ṽ| per step), plus scalars
    ``switch_time``, ``touchdown_time``, ``settled_time`` (None if not reached), ``events``,
    ``landing_phase`` (K,) str (the landing guard's phase, :mod:`barlift.controller.landing`).
    """
    p = params or ControllerParams()
    L = landing or LandingParams()
    bp = bar or HangingBarParams(h_r=L.h_r)
    geom = tk.Geometry(bp.bar_length, bp.cable_length, bp.attach_offset, p.lam)
    ctl = FormationController(p, L, path, geom, bar_weight=bp.bar_mass * bp.g)
    if expose is not None:
        expose["controller"] = ctl
    obst = paper_obstacle_states(p.trajectory.period) if obstacles == "paper" else obstacles
    windf = paper_wind if wind == "paper" else wind
    q, qm = initial if initial is not None else paper_initial_state(p, bp, path)
    q, qm = np.array(q, float), np.array(qm, float)
    if not robots:
        qm = None
    model = HangingBar(bp)
    n = int(round(duration / dt)) + 1
    rec: dict[str, list] = {k: [] for k in (
        "t", "q", "qm", "v_c", "v_mc", "qdot", "V", "d", "gamma1", "gamma2", "rho", "stage", "bar_center",
        "bar_yaw", "bar_pitch", "alpha", "force_raw", "force_filtered", "contact_force", "reference",
        "robot_mid", "Jd_vt", "J1_vt", "landing_phase")}
    errs: dict[str, list] = {}
    events: list[tuple[float, str, str]] = []
    qdot = np.zeros(8)
    qm_dot = np.zeros(4)
    settled_at = None
    for k in range(n):
        t = k * dt
        wvec = windf(t) if windf is not None else np.zeros(3)
        bs = model.step(q, qdot, dt if k else 0.0, wvec, qm)
        P, Vo = obst(t) if obst is not None else (None, None)
        meas = Measurement(t=t, q=q.copy(), q_dot=qdot.copy(), qm=None if qm is None else qm.copy(),
                           qm_dot=None if qm is None else qm_dot.copy(), obstacles=P, obstacle_velocities=Vo)
        if payload_measured:
            meas.bar_center = bs["bar_center"]
            meas.bar_ends = bs["bar_ends"]
            meas.bar_yaw, meas.bar_pitch = bs["bar_yaw"], bs["bar_pitch"]
            meas.alpha, meas.alpha_dot = bs["alpha"], bs["alpha_dot"]
            meas.forces = bs["forces"]
            meas.contact, meas.contact_force = bs["contact"], bs["contact_force"]
        else:
            meas.alpha, meas.alpha_dot = bs["alpha"], bs["alpha_dot"]
        if command_landing_at is not None and t >= command_landing_at - 1e-9:
            for kind, detail in ctl.command_landing(t):
                events.append((t, kind, detail))
        out = ctl.update(meas, dt)
        for kind, detail in out.events:
            events.append((t, kind, detail))
            if kind == "settled":
                settled_at = t
        v = out.v_c
        vt = np.zeros(8)
        if velocity_error is not None:
            vt = np.asarray(velocity_error(t, q) if callable(velocity_error) else velocity_error, float)
        qdot = v - vt
        vm = out.v_mc if out.v_mc is not None else np.zeros(4)
        vmt = np.zeros(4)
        if robot_velocity_error is not None:
            vmt = np.asarray(robot_velocity_error(t, qm) if callable(robot_velocity_error) else robot_velocity_error, float)
        qm_dot = vm - vmt
        st = out.status
        f = out.diag.get("formation") or tk.formation(q)
        pot = out.diag.get("potential")
        rec["t"].append(t)
        rec["q"].append(q.copy())
        rec["qm"].append(np.full(4, np.nan) if qm is None else qm.copy())
        rec["v_c"].append(v.copy())
        rec["v_mc"].append(vm.copy())
        rec["qdot"].append(qdot.copy())
        rec["V"].append(st["V"])
        rec["d"].append(f.d)
        rec["gamma1"].append(f.gamma1)
        rec["gamma2"].append(f.gamma2)
        rec["rho"].append(st["rho"])
        rec["stage"].append(st["stage"])
        rec["bar_center"].append(bs["bar_center"].copy())
        rec["bar_yaw"].append(bs["bar_yaw"])
        rec["bar_pitch"].append(bs["bar_pitch"])
        rec["alpha"].append(bs["alpha"])
        rec["force_raw"].append(np.array(bs["forces"]))
        rec["force_filtered"].append(np.array(st["force_filtered"]))
        rec["contact_force"].append(np.array(bs["contact_force"]))
        rec["reference"].append(np.array(st["reference"]))
        rec["robot_mid"].append(np.full(2, np.nan) if qm is None else 0.5 * (qm[0:2] + qm[2:4]))
        rec["Jd_vt"].append(abs(float(f.J_d @ vt)))
        rec["J1_vt"].append(abs(float(pot.J_V @ vt)) if pot is not None else 0.0)
        rec["landing_phase"].append(ctl.guard.phase if ctl.stage != "navigation" else "")
        for name, val in st["errors"].items():
            errs.setdefault(name, [np.nan] * k).append(np.nan if val is None else val)
        for name in errs:
            if len(errs[name]) < k + 1:
                errs[name].append(np.nan)
        # integrate
        q = q + dt * qdot
        if qm is not None:
            qm = qm + dt * qm_dot
            kick = robot_displacement(t) if robot_displacement is not None else None
            if kick is not None:
                qm = qm + np.asarray(kick, float)
        if settled_at is not None and stop_after_settled is not None and t >= settled_at + stop_after_settled:
            break
    out_d = {k: np.array(v) for k, v in rec.items()}
    out_d["stage_code"] = np.array([_STAGE_CODE[s] for s in rec["stage"]])
    out_d["errors"] = {k: np.array(v) for k, v in errs.items()}
    out_d["events"] = events
    out_d["switch_time"] = ctl.sup.t_switch
    out_d["touchdown_time"] = ctl.sup.t_touchdown
    out_d["settled_time"] = ctl.sup.t_settled
    return out_d


def summary(res: dict) -> dict:
    """Headline figures of a harness run: switch/touchdown/settle times, V max, d range, final
    bar errors (x-y to the robots' midpoint, height above h_r)."""
    t = res["t"]
    last = -1
    bc = res["bar_center"][last]
    mid = res["robot_mid"][last]
    return dict(
        switch_time=res["switch_time"],
        touchdown_time=res["touchdown_time"],
        settled_time=res["settled_time"],
        V_max=float(np.max(res["V"])),
        d_min=float(np.min(res["d"])),
        d_max=float(np.max(res["d"])),
        final_t=float(t[last]),
        final_xy_error=float(np.hypot(*(bc[:2] - mid))) if np.all(np.isfinite(mid)) else math.nan,
        final_bar_z=float(bc[2]),
    )
