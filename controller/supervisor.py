"""Stage supervisor of the formation controller (paper Section 4.2 and 6, NOTES §4).

Stages and transitions:

- ``navigation`` → ``rendezvous`` when the navigation trajectory has ended (its end, the mission
  time or the floor; decided by the controller, :meth:`Supervisor.enter_rendezvous`,
  :mod:`barlift.controller.rendezvous`): the formation flies to the robots.
- ``navigation`` or ``rendezvous`` → ``landing`` when the robots are present, the bar g.c. is closer than
  ``landing.switch_distance`` (10 m) to the landing point, d_r = ‖ξ_ℓ − [ξ_m; h_r]‖ < 10 m, and no
  obstacle is near (V = 0) — the paper's condition (switch at 134.1 s).
- ``landing`` → ``touchdown`` when the measured bar centre is less than
  ``touchdown_height`` (10 cm) above h_r and less than ``touchdown_xy`` (10 cm, x-y) from the
  robots' midpoint. From then on the altitude reference ramps down at ``ramp_rate``
  (0.05 m/s) from its value at the switch to h_r − ``ramp_depth`` (0.15 m): the bar is pressed
  onto the platforms and the cables unload (NOTES §4).
- ``touchdown`` (or ``landing``) → ``settled`` when both bar ends are in contact with their
  robots, each carrying at least ``settle_fraction`` (40 %) of the bar weight, for
  ``settle_time`` (1 s) without a break; the settled time is the start of that second. Then the
  robots go on along their path carrying the bar and the UAVs hold their height and follow
  the robots' midpoint in x-y and unload their cables (``landing.settled_mode``).
- ``settled``: the settle must hold to the end of the run. A contact below the share for
  ``settle_break_time`` (0.1 s) raises ``settle_lost`` (once); the stage stays ``settled`` and
  the run's outcome is ``incomplete`` (:func:`barlift.deploy.outcome.decide`).
- ``touchdown`` → ``landing`` on a go-around of the landing guard
  (:mod:`barlift.controller.landing`, :meth:`Supervisor.go_around`).
- any stage → ``failsafe`` (latched: hold position / hover, zero velocity commands) on stale
  inputs or a lost node (decided by the node, see :meth:`Supervisor.enter_failsafe`).

Every transition returns an event ``(kind, detail)``: ``stage_switch``, ``touchdown``,
``settled``, ``settle_lost``, ``failsafe``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

NAVIGATION = "navigation"
RENDEZVOUS = "rendezvous"
LANDING = "landing"
TOUCHDOWN = "touchdown"
SETTLED = "settled"
FAILSAFE = "failsafe"
IDLE = "idle"


@dataclass
class SupervisorInputs:
    """What the supervisor looks at, all measured (NOTES §3).

    t (s); V (collision measure); robots (robot states available); d_r (m) distance from the bar
    g.c. to [ξ_m; h_r]; bar_height (m) bar centre z minus h_r; bar_xy_error (m) x-y distance bar
    centre – robots' midpoint; contact (2,) bools and contact_force (2,) N (None: unknown).
    """

    t: float
    V: float
    robots: bool
    d_r: float = math.inf
    bar_height: float = math.inf
    bar_xy_error: float = math.inf
    contact: tuple[bool, bool] | None = None
    contact_force: tuple[float, float] | None = None


@dataclass
class Supervisor:
    """Stage machine. ``landing`` is a :class:`barlift.controller.formation.LandingParams`;
    ``bar_weight`` the bar's weight m_B g (N)."""

    landing: object
    bar_weight: float
    stage: str = NAVIGATION
    t_stage: float = 0.0
    t_switch: float | None = None
    t_touchdown: float | None = None
    t_settled: float | None = None
    t_failsafe: float | None = None
    contact_since: float | None = None
    broken_since: float | None = None
    t_settle_lost: float | None = None
    previous_stage: str = NAVIGATION
    history: list[tuple[float, str]] = field(default_factory=list)

    def _go(self, t: float, stage: str) -> None:
        self.previous_stage = self.stage
        self.stage = stage
        self.t_stage = t
        self.history.append((t, stage))

    def enter_failsafe(self, t: float, reason: str) -> list[tuple[str, str]]:
        """Latch the failsafe stage (hover / hold). Returns the event (once)."""
        if self.stage == FAILSAFE:
            return []
        prev = self.stage
        self._go(t, FAILSAFE)
        self.t_failsafe = t
        return [("failsafe", f"{reason} (from {prev} at t={t:.3f} s)")]

    def enter_rendezvous(self, t: float, reason: str) -> list[tuple[str, str]]:
        """navigation -> rendezvous now (the trajectory ended: ``reason``). Returns the event, or
        nothing when not in navigation."""
        if self.stage != NAVIGATION:
            return []
        self._go(t, RENDEZVOUS)
        return [("stage_switch", f"navigation -> rendezvous at t={t:.3f} s ({reason})")]

    def command_landing(self, t: float) -> list[tuple[str, str]]:
        """Switch navigation (or rendezvous) -> landing now, whatever d_r and V (a live ``land``
        command). Returns the event, or nothing when not in navigation or rendezvous."""
        if self.stage not in (NAVIGATION, RENDEZVOUS):
            return []
        prev = self.stage
        self._go(t, LANDING)
        self.t_switch = t
        return [("stage_switch", f"{prev} -> landing at t={t:.3f} s (commanded)")]

    def go_around(self, t: float) -> None:
        """Back from ``touchdown`` to ``landing`` (a go-around of the landing guard); no event
        here (the guard raises ``go_around``)."""
        if self.stage == TOUCHDOWN:
            self._go(t, LANDING)
        self.contact_since = None

    def _contact_ok(self, x: SupervisorInputs) -> bool:
        if x.contact is None or x.contact_force is None:
            return False
        need = self.landing.settle_fraction * self.bar_weight
        return bool(x.contact[0] and x.contact[1] and x.contact_force[0] >= need and x.contact_force[1] >= need)

    def update(self, x: SupervisorInputs) -> list[tuple[str, str]]:
        """Apply the transitions for the measurements ``x``. Returns the events raised."""
        L = self.landing
        ev: list[tuple[str, str]] = []
        t = x.t
        if self.stage in (NAVIGATION, RENDEZVOUS):
            if x.robots and x.d_r < L.switch_distance and (x.V == 0.0 or not L.require_clear):
                prev = self.stage
                self._go(t, LANDING)
                self.t_switch = t
                ev.append(("stage_switch", f"{prev} -> landing at t={t:.3f} s (d_r={x.d_r:.3f} m, V={x.V:.3g})"))
        if self.stage == LANDING:
            if x.bar_height < L.touchdown_height and x.bar_xy_error < L.touchdown_xy:
                self._go(t, TOUCHDOWN)
                self.t_touchdown = t
                ev.append(
                    (
                        "touchdown",
                        f"landing -> touchdown at t={t:.3f} s (bar {x.bar_height * 100:.1f} cm above h_r, "
                        f"{x.bar_xy_error * 100:.1f} cm from the robots' midpoint)",
                    )
                )
        if self.stage in (LANDING, TOUCHDOWN):
            if self._contact_ok(x):
                if self.contact_since is None:
                    self.contact_since = t
                if t - self.contact_since >= L.settle_time - 1e-9:
                    t0 = self.contact_since
                    self._go(t, SETTLED)
                    self.t_settled = t0
                    f = x.contact_force
                    ev.append(
                        (
                            "settled",
                            f"settled at t={t0:.3f} s (both bar ends in contact since then; "
                            f"contact forces {f[0]:.1f} N, {f[1]:.1f} N; bar weight {self.bar_weight:.1f} N)",
                        )
                    )
            else:
                self.contact_since = None
        elif self.stage == SETTLED and self.t_settle_lost is None:
            if self._contact_ok(x):
                self.broken_since = None
            else:
                if self.broken_since is None:
                    self.broken_since = t
                if t - self.broken_since >= getattr(L, "settle_break_time", 0.1) - 1e-9:
                    self.t_settle_lost = self.broken_since
                    f = x.contact_force or (math.nan, math.nan)
                    c = x.contact or (False, False)
                    ev.append(("settle_lost", f"the settle broke at t={self.broken_since:.3f} s (settled at "
                                              f"{self.t_settled:.3f} s): contact {c[0]}, {c[1]}, forces {f[0]:.1f} N, "
                                              f"{f[1]:.1f} N < {L.settle_fraction * self.bar_weight:.1f} N"))
        return ev
