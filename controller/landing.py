"""Landing guard: the funnel, the descent-rate bound and the go-around of the landing stage.

A pure object (no bus, no clock): :class:`LandingGuard` takes, once per controller step, what
the controller measures of the bar and the robots (:class:`GuardInputs`) together with the
paper's landing height reference z_m (NOTES §2.5) and returns the bar-height reference that
the landing law (20) tracks instead of z_m (:class:`GuardOutput`), a phase, and events. The
formation controller (:mod:`barlift.controller.formation`) calls it in the ``landing`` and
``touchdown`` stages; its parameters are keys of ``[landing]``
(:class:`barlift.controller.formation.LandingParams`), each with an off switch.

Misalignment (all measured):

- x-y: e_xy = ‖xy_ℓ − ξ_m‖ (m), bar centre vs the robots' midpoint;
  — or, when larger, the larger distance e_end of a bar end from its robot's control point (the
  platform's centre) scaled by tol_xy/``touchdown_end`` (off by default, 0), which also sees
  the robots' spacing;
- yaw: e_γ = |γ_ℓ − γ_m| (rad; wrapped modulo 2π with ``keep_order``, else modulo π), bar yaw
  (end 1 → end 2) vs the robots' line (robot 1 → robot 2);
- swing: the amplitude A (m) of the bar's lateral pendulum, A = h·√(α_w² + (α̇/ω)²) with h the
  suspension height of the bar model, ω = √(g/h) its pendulum frequency and α_w the washed-out
  swing angle (high-pass, τ = ``swing_washout`` or 4 s: a steady lean in a turn or in the
  wind is no swing) — with ``swing_end_velocity`` also the bar ends' horizontal velocity
  relative to the robots' mean velocity v_rel (m/s) counted as the amplitude v_rel/ω of a swing
  with that peak velocity, the larger of the two. (Energy of a harmonic swing: A² = x² +
  (ẋ/ω)².) The end-velocity part is off by default: with the quadrotors (paper-quad) the bar
  surges along the robots' path at ≈ 3 rad/s, ±0.3–0.4 m/s, an oscillation of ≈ ±0.13 m that
  v/ω (ω = √(g/h) ≈ 1.6 rad/s) counts twice; α measures the lateral swing itself.

The funnel. The allowed bar-centre height above the platform tops (h_r) is

    h_allow = 0                                                    if aligned,
    h_allow = h_c + s·[(e_xy − tol_xy)⁺ + (ℓB/2)(e_γ − tol_γ)⁺ + (A − tol_A)⁺]   otherwise,

"aligned" meaning e_xy ≤ tol_xy (``touchdown_xy``), e_γ ≤ tol_γ (``touchdown_yaw``) and
A ≤ tol_A (``touchdown_swing``); h_c = ``clearance`` (0.5 m) and s = ``funnel_slope``: a cone
of slope s above the robots whose tip is cut at h_c. The yaw term is the lateral offset of a
bar end that the yaw error makes (ℓB/2·e_γ), so all three terms are metres of misplacement of
a bar end over its platform. The bar-height reference is

    z_ref = max(z_m, min(h_r + h_allow, max(z_ref, h_r + h_c)))   (moved toward at most
            ``max_descent_rate`` down and ``climb_rate`` up; ż_ref is the rate it moves at)

so the bar comes below h_r + h_c only when aligned within the touchdown tolerances, and a bar
that is higher than h_r + h_c but lower than the funnel (a switch 9 m away from the robots at
2 m) holds its height until the funnel comes down to it — the funnel bounds the descent, it
does not lift the bar (only a go-around does). Once below h_r + h_c (the final descent) the
floor is off and the go-around thresholds watch the alignment (a hysteresis band). The
reference is a state of the guard, not a function of the measured bar height: the paper's
z_m = max(h_r + (z_ℓ − h_r)/(1 + d_r), h_r, z_ℓ − 1) follows the measured z_ℓ (z_ℓ − 1 from a
high switch), and its filtered derivative fed forward makes a positive loop — the descent
accelerates beyond 1 m/s (issue 14). Rate-limited, the descent is at most
``max_descent_rate``; near the funnel floor the allowed descent speed shrinks with the
distance to it, v ≤ (z_ref − z_floor)/``funnel_tau`` (≥ ``final_descent_rate``) so that the
vehicles' velocity lag (≈ 0.8 s for the X-Cell) does not carry the bar through the floor; in the
final descent (with ``final_gate``) v ≤ (z_ref − h_r)/``final_tau`` toward the platform tops
(the bar touches them at ``final_descent_rate``, not at ``max_descent_rate``: at 0.3 m/s the
vehicles' lag carried it 7 cm down after its reference stopped, past the final gate).

The final gate (``final_gate``). Below h_r + h_c the reference descends only while the bar is
aligned (h_allow = 0) with e_xy ≤ tol_xy − ``final_gate_margin`` and holds its height
otherwise (with ``final_hover`` > 0 it climbs back to at least h_r + final_hover: a reference
frozen a few centimetres above the platforms is not a height the bar keeps, the vehicles' heave
tracking near them is ±5–10 cm), and the touchdown ramp waits likewise until a bar end touches
while the bar is aligned: the bar comes to rest where it first touches the platforms, so the
alignment that counts is the one at contact, not the one 0.5 m above. The margin (default 0, LandingParams) is for the drift the vehicles' lag
lets through: near the platforms the bar moved ≈ 5 cm/s relative to the robots in the
campaign's turbulence, and a reference that stops is followed ≈ 0.8 s later — bars let down at
9–10 cm came to rest at 10.4–11.5 cm.

The platform edge (``platform_edge``, with the platforms' size and the robots' headings).
For each bar end j its edge distance is e_j = min(ℓ_p/2 − |a_j|, w_p/2 − |c_j|) (m; negative:
beyond the edge), with (a_j, c_j) the end's offset from robot j's control point (the platform's
centre) along and across the robot's heading and ℓ_p × w_p the platform (``[ugv]
platform_size``). The final gate also needs e_j ≥ m (m = ``platform_margin``) for both ends
(a bar end nearer its edge is not let down onto it), and in the final descent an end with e_j <
m at or below the platform tops' level (resting on the platform by its edge, or beside it and
falling) aborts the landing; an end above the tops by the edge only closes the gate (the bar
lifts to the hover height and realigns, no go-around spent on a swing). Reason: the
centre's x-y error and the yaw error bound an end's place only together, and not against the
platform's width (0.4 m): in robustness-xcell v0165 and v0191 (Dryden σ 0.79 and 0.65 m/s) a
bar end that rested lightly on its platform at touchdown slid 0.2 m across it in 1.5 s while
the centre stayed under the 25 cm abort, went over the edge, and its UAV — unloading its
cable, which still carried the end — let it down into the robot's body. The margin is the
drift a detection one controller step late and the go-around's climb must absorb (the bar
moved ≤ 0.15 m/s across the platforms there; the end stays on its cable while it climbs).

The go-around. Once the bar is below h_r + h_c (the final descent, entered aligned) — in
``landing`` and in ``touchdown`` — it is aborted when e_xy > k·tol_xy, e_γ > k·tol_γ, A > k·tol_A (k =
``go_around_factor``: a hysteresis band over the funnel's entry condition; the swing only
while no bar end rests on its platform), when a bar end is at its platform's edge (above), or
when the platforms are lost (no robot state, or one older than ``platform_timeout``). The guard then raises a ``go_around`` event, the
reference climbs (``climb_rate``) to h_r + ``go_around_height`` and holds there while the x-y
and yaw rows realign the bar over the robots; once aligned for ``realign_time`` with the
platforms present the approach starts again. With ``realign`` (on) an abort for the
alignment (x-y, yaw, swing) while the bar is still ``touchdown_height`` or more above the
platform tops and no bar end touches is no go-around: the guard goes back to the approach (a
``realign`` event), where the funnel's floor lifts the reference to the clearance until the
bar is aligned again, and the final descent is entered only aligned. Reason: in
robustness-xcell's turbulence (σ ≥ 0.75 m/s) the bar's x-y wander of ± 0.2–0.3 m about the
robots' midpoint reached the 25 cm abort just below the clearance (0.26–0.50 m above the
tops, six of the fourteen go-arounds of the four landings that ended held, v0054, v0068,
v0114, v0165), where a misaligned bar endangers nothing; each spent one of the bounded
retries that the aborts near the platforms need. Lost platforms, an end at its platform's
edge and any abort below ``touchdown_height`` stay go-arounds. After ``max_go_arounds`` go-arounds the next
abort is final: a ``landing_hold`` event, the bar held at the go-around height over the robots
to the end of the run (no ``settled`` event: the run's outcome is ``incomplete``). While the
platforms are lost the x-y reference is their last known midpoint.

``funnel = false`` turns all of this off: z_ref = z_m, the paper's reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

APPROACH = "approach"
FINAL = "final"
GO_AROUND = "go_around"
HOLD = "hold"


def _wrap(a: float, period: float) -> float:
    h = 0.5 * period
    return h - math.fmod(math.fmod(h - a, period) + period, period)


@dataclass
class GuardInputs:
    """What the guard looks at, one controller step (world ENU, SI).

    t (s); bar_center (3,) m; bar_yaw rad; h_pend (m) suspension height of the bar model
    (pendulum length); alpha, alpha_dot (rad, rad/s) lateral swing; z_m (m) the paper's landing
    reference; robots_mid (2,) m, robots_yaw γ_m rad, robots_vel (4,) m/s [robot 1, robot 2]
    (None: platforms lost); bar_end_velocities (2, 3) m/s or None; contact: any bar end resting
    on its platform; robots_age (s) age of the oldest robot state; bar_ends (2, 3) m and robots
    (4,) m [control point 1, control point 2] (None: the end tests are off); robots_heading (2,)
    rad the robots' headings (None: the platform-edge test is off).
    """

    t: float
    bar_center: tuple[float, float, float]
    bar_yaw: float
    h_pend: float
    alpha: float
    alpha_dot: float
    z_m: float
    robots_mid: tuple[float, float] | None
    robots_yaw: float | None
    robots_vel: tuple[float, float, float, float] | None = None
    bar_end_velocities: object | None = None
    contact: bool = False
    robots_age: float = 0.0
    bar_ends: object | None = None
    robots: tuple[float, float, float, float] | None = None
    robots_heading: tuple[float, float] | None = None


@dataclass
class GuardOutput:
    """z_ref (m) and ż_ref (m/s) of the bar centre; phase (approach, final, go_around, hold);
    events [(kind, detail)]; misalignment {xy m, yaw rad, swing m, allowed m above h_r};
    platforms_lost (bool: use the last known robots' midpoint, command no robot)."""

    z_ref: float
    z_ref_dot: float
    phase: str
    events: list[tuple[str, str]] = field(default_factory=list)
    misalignment: dict = field(default_factory=dict)
    platforms_lost: bool = False


class LandingGuard:
    """The funnel / descent bound / go-around of the landing (module docstring).

    ``LandingGuard(landing, bar_length, g, platform)``: ``landing`` a
    :class:`~barlift.controller.formation.LandingParams`, bar_length ℓB (m), g (m/s²),
    platform (length along the heading, width) (m) of the robots' platforms or None (the
    platform-edge test off). :meth:`start` at the switch (with the bar height z_ℓ, m);
    :meth:`update` every step. Attributes: ``phase``, ``go_arounds`` (count), ``held`` (the
    final hold reached).
    """

    def __init__(self, landing, bar_length: float, g: float = 9.7917,
                 platform: tuple[float, float] | None = None):
        self.L = landing
        self.bar_length = float(bar_length)
        self.platform = None if platform is None else (float(platform[0]), float(platform[1]))
        self.g = float(g)
        self.phase = APPROACH
        self.go_arounds = 0
        self.held = False
        self.z_ref: float | None = None
        self._alpha_lp: float | None = None
        self._aligned_since: float | None = None
        self._t_prev: float | None = None

    def start(self, t: float, z_bar: float) -> None:
        """The landing starts at t (s) with the bar centre at height z_bar (m)."""
        self.phase = APPROACH
        self.z_ref = float(z_bar)
        self._t_prev = t
        self._aligned_since = None

    # ------------------------------------------------------------------------------------------
    def misalignment(self, x: GuardInputs, dt: float) -> tuple[float, float, float]:
        """(e_xy m, e_γ rad, A m) of the module docstring (updates the swing washout by dt s)."""
        L = self.L
        xl = x.bar_center
        if x.robots_mid is None:
            e_xy = e_yaw = math.inf
        else:
            e_xy = math.hypot(xl[0] - x.robots_mid[0], xl[1] - x.robots_mid[1])
            e_yaw = abs(_wrap(x.bar_yaw - x.robots_yaw, 2.0 * math.pi if L.keep_order else math.pi))
            if x.bar_ends is not None and x.robots is not None and L.touchdown_end > 0.0:
                # each bar end over its robot's control point (the platform's centre): beyond the
                # centre's x-y and the yaw this sees the robots' spacing; scaled to the x-y tolerance
                be, r = x.bar_ends, x.robots
                e_end = max(math.hypot(be[j][0] - r[2 * j], be[j][1] - r[2 * j + 1]) for j in (0, 1))
                e_xy = max(e_xy, e_end * L.touchdown_xy / L.touchdown_end)
        tau = L.swing_washout if L.swing_washout > 0.0 else 4.0
        a = float(x.alpha)
        if self._alpha_lp is None or dt <= 0.0:
            if self._alpha_lp is None:
                self._alpha_lp = a
        else:
            self._alpha_lp += (1.0 - math.exp(-dt / tau)) * (a - self._alpha_lp)
        h = max(float(x.h_pend), 0.1)
        w = math.sqrt(self.g / h)
        aw = a - self._alpha_lp
        amp = h * math.hypot(aw, float(x.alpha_dot) / w)
        if L.swing_end_velocity and x.bar_end_velocities is not None and x.robots_vel is not None:
            ev, rv = x.bar_end_velocities, x.robots_vel
            vm = (0.5 * (rv[0] + rv[2]), 0.5 * (rv[1] + rv[3]))
            for j in (0, 1):
                vr = math.hypot(ev[j][0] - vm[0], ev[j][1] - vm[1])
                amp = max(amp, vr / w)
        return e_xy, e_yaw, amp

    def edges(self, x: GuardInputs) -> list[tuple[float, float]] | None:
        """[(e_j m, height m of end j above h_r)] for the two bar ends (module docstring; e_j < 0
        beyond the edge), or None when the test is off or not measurable."""
        if (not self.L.platform_edge or self.platform is None or x.bar_ends is None or x.robots is None
                or x.robots_heading is None):
            return None
        hl, hw = 0.5 * self.platform[0], 0.5 * self.platform[1]
        out = []
        for j in (0, 1):
            c, s = math.cos(x.robots_heading[j]), math.sin(x.robots_heading[j])
            rx, ry = x.bar_ends[j][0] - x.robots[2 * j], x.bar_ends[j][1] - x.robots[2 * j + 1]
            out.append((min(hl - abs(c * rx + s * ry), hw - abs(c * ry - s * rx)), float(x.bar_ends[j][2]) - self.L.h_r))
        return out

    def allowed_height(self, e_xy: float, e_yaw: float, amp: float) -> float:
        """h_allow (m above h_r) of the funnel for the misalignment (e_xy m, e_γ rad, A m)."""
        L = self.L
        if e_xy <= L.touchdown_xy and e_yaw <= L.touchdown_yaw and amp <= L.touchdown_swing:
            return 0.0
        if not math.isfinite(e_xy):
            return L.go_around_height
        ex = (max(e_xy - L.touchdown_xy, 0.0) + 0.5 * self.bar_length * max(e_yaw - L.touchdown_yaw, 0.0)
              + max(amp - L.touchdown_swing, 0.0))
        return L.clearance + L.funnel_slope * ex

    def hover(self, z0: float) -> float:
        """Reference target (m) while the final gate is closed: z0 (m) held, or at least the
        hover height h_r + ``final_hover``."""
        L = self.L
        return max(z0, L.h_r + L.final_hover) if L.final_hover > 0.0 else z0

    def _abort(self, e_xy: float, e_yaw: float, amp: float, lost: bool, contact: bool,
               edges: list[tuple[float, float]] | None = None) -> tuple[str, bool] | None:
        """(why, alignment) of an abort of the final descent, or None: ``alignment`` is True for
        the x-y, yaw and swing thresholds (the ones ``realign`` may turn into a return to the
        approach), False for lost platforms and a bar end at its platform's edge."""
        L = self.L
        k = L.go_around_factor
        if lost:
            return "platforms lost", False
        for j, (e, h) in enumerate(edges or ()):
            if e < L.platform_margin and h < 0.0:
                where = "beyond" if e < 0.0 else "from"
                return (f"bar end {j + 1} at the platform tops' level {abs(e) * 100:.1f} cm {where} its "
                        f"platform's edge (margin {L.platform_margin * 100:.1f} cm)"), False
        if e_xy > k * L.touchdown_xy:
            return f"bar {e_xy * 100:.1f} cm from the robots' midpoint (> {k * L.touchdown_xy * 100:.1f} cm)", True
        if e_yaw > k * L.touchdown_yaw:
            return f"bar yaw {e_yaw:.3f} rad off the robots' line (> {k * L.touchdown_yaw:.3f} rad)", True
        if not contact and amp > k * L.touchdown_swing:
            return f"swing {amp * 100:.1f} cm (> {k * L.touchdown_swing * 100:.1f} cm)", True
        return None

    # ------------------------------------------------------------------------------------------
    def update(self, x: GuardInputs, dt: float) -> GuardOutput:
        """One step at x.t (s); dt (s) the step (the measured time difference when positive)."""
        L = self.L
        t = float(x.t)
        if self._t_prev is not None and t - self._t_prev > 0.0:
            dt = t - self._t_prev
        self._t_prev = t
        zl = float(x.bar_center[2])
        if self.z_ref is None:
            self.z_ref = zl
        lost = x.robots_mid is None or x.robots_age > L.platform_timeout
        e_xy, e_yaw, amp = self.misalignment(x, dt)
        h_allow = self.allowed_height(e_xy, e_yaw, amp)
        aligned = h_allow == 0.0 and not lost
        # the final gate: aligned, x-y within the tolerance less the drift margin, both bar
        # ends inside their platforms by the edge margin
        edges = self.edges(x)
        edge = math.nan if edges is None else min(e for e, _ in edges)
        gate = (aligned and e_xy <= L.touchdown_xy - L.final_gate_margin
                and (edges is None or edge >= L.platform_margin))
        mis = dict(xy=e_xy, yaw=e_yaw, swing=amp, allowed=h_allow, gate=gate, edge=edge)
        events: list[tuple[str, str]] = []
        if not L.funnel:
            return GuardOutput(float(x.z_m), math.nan, self.phase, events, mis, lost)
        hb = zl - L.h_r
        # phase transitions
        if self.phase in (APPROACH, FINAL):
            if hb < L.clearance and (aligned or self.phase == FINAL or not L.realign):
                self.phase = FINAL
            elif self.phase == FINAL and hb > L.clearance + 0.1:
                self.phase = APPROACH
            ab = self._abort(e_xy, e_yaw, amp, lost, x.contact, edges) if self.phase == FINAL else None
            if ab is None and lost:
                ab = ("platforms lost", False)
            why, alignment = ab if ab is not None else (None, False)
            if why is not None and L.realign and alignment and not x.contact and hb >= L.touchdown_height:
                # above the touchdown height, touching nothing: back to the approach (the funnel's
                # floor lifts the reference to the clearance), no go-around spent
                self.phase = APPROACH
                events.append(("realign", f"back to the approach at t={t:.3f} s: {why} (bar {hb:.2f} m above the "
                                          f"platforms; no go-around counted)"))
            elif why is not None:
                if self.go_arounds >= L.max_go_arounds:
                    self.phase = HOLD
                    self.held = True
                    events.append(("landing_hold", f"landing abandoned at t={t:.3f} s after {self.go_arounds} "
                                                   f"go-around(s): {why}; holding the bar {L.go_around_height:.2f} m "
                                                   f"above the platforms"))
                else:
                    self.go_arounds += 1
                    self.phase = GO_AROUND
                    self._aligned_since = None
                    events.append(("go_around", f"go-around {self.go_arounds}/{L.max_go_arounds} at t={t:.3f} s: "
                                                f"{why} (bar {hb:.2f} m above the platforms)"))
        elif self.phase == GO_AROUND:
            if aligned and zl - L.h_r > L.clearance:
                if self._aligned_since is None:
                    self._aligned_since = t
                if t - self._aligned_since >= L.realign_time:
                    self.phase = APPROACH
            else:
                self._aligned_since = None
        # the reference
        z0 = self.z_ref
        if self.phase in (GO_AROUND, HOLD):
            target = L.h_r + max(L.go_around_height, h_allow if math.isfinite(h_allow) else 0.0)
            floor = target
        elif self.phase == FINAL:  # aligned on entry; the abort thresholds watch it from here
            floor = -math.inf
            # final_gate: descend only while aligned, else hold, or climb to the hover height
            # (final_hover; a go-around beyond the thresholds)
            target = float(x.z_m) if gate or not L.final_gate else self.hover(z0)
        else:  # the funnel bounds the descent; it lifts a bar that is already higher no further
            floor = min(L.h_r + h_allow, max(z0, L.h_r + L.clearance))
            target = max(float(x.z_m), floor)
        if target < z0:
            v = L.max_descent_rate
            # toward the funnel floor, or in the final descent toward the platform tops
            if self.phase == FINAL and L.final_gate:
                v = min(v, max((z0 - L.h_r) / L.final_tau, L.final_descent_rate))
            elif floor < z0 and L.funnel_tau > 0.0:
                v = min(v, max((z0 - floor) / L.funnel_tau, L.final_descent_rate))
            z1 = max(target, z0 - v * dt)
        else:
            z1 = min(target, z0 + L.climb_rate * dt)
        self.z_ref = z1
        zd = (z1 - z0) / dt if dt > 0.0 else 0.0
        return GuardOutput(z1, zd, self.phase, events, mis, lost)
