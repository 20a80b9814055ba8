"""Pre-flight gate: the mission starts once every vehicle link reports ready (issue 19).

A vehicle flown by an external autopilot through the flight-controller link
(:mod:`barlift.bridges.mavlink_fc`) is not under the controller's commands from t = 0: the
autopilot boots, gets a position estimate, is put in GUIDED, armed and takes off first — tens of
seconds (ArduPilot SITL: armable ≈ 42 s after connect, a helicopter's rotor run-up 10 s more).
The link reports its handshake on ``uav/N/link`` (:class:`barlift.bus.messages.UavLink`,
``ready`` once stage ``active``: armed, GUIDED/OFFBOARD, take-off climb done).

:class:`PreflightGate` (pure: reports in, decision out) holds the controller in stage
``preflight`` until every gated vehicle's link is ready in the same step; that run time is the
mission start ``t_start`` (mission time ``τ = t − t_start`` drives the trajectory, the weight
schedule, the supervisor, and the environment's wind and obstacle schedules through
``run/mission``). No stale-input failsafe applies before it (the states are not flowing yet).
If not every link is ready ``preflight_timeout`` s after the first step, the gate fails with a
reason naming each vehicle that is not ready, its link stage and what its autopilot last said.

Inputs of :meth:`PreflightGate.update`: run time t (s) and {index: UavLink | None}. Output:
``"waiting"``, ``"started"`` or ``"failed"``, and the events to raise (``preflight``,
``mission_start``, ``preflight_timeout``).
"""

from __future__ import annotations


class PreflightGate:
    """Hold the mission until the links of ``vehicles`` (UAV indices) are all ready; give up
    after ``timeout`` s (module docstring). Attributes: ``state``, ``t_start`` (run time, s),
    ``reason`` (why it failed), ``ready_at`` {index: first run time seen ready}."""

    def __init__(self, vehicles, timeout: float):
        self.vehicles = sorted(int(i) for i in vehicles)
        self.timeout = float(timeout)
        self.state = "waiting" if self.vehicles else "started"
        self.t_start: float | None = None if self.vehicles else 0.0
        self.t_first: float | None = None
        self.reason = ""
        self.ready_at: dict[int, float] = {}
        self._last: dict[int, object] = {}

    def update(self, t: float, reports: dict) -> tuple[str, list[tuple[str, str]]]:
        """One controller step at run time ``t`` (s) with the latest ``uav/N/link`` of each gated
        vehicle (None: nothing received). Returns (state, events)."""
        if self.state != "waiting":
            return self.state, []
        ev: list[tuple[str, str]] = []
        if self.t_first is None:
            self.t_first = t
            ev.append(("preflight", f"mission waits for the links of uav {', '.join(map(str, self.vehicles))} "
                                    f"to be ready (armed, GUIDED, take-off done), at most {self.timeout:g} s"))
        for i in self.vehicles:
            r = reports.get(i)
            if r is not None:
                self._last[i] = r
            if r is not None and r.ready and i not in self.ready_at:
                self.ready_at[i] = t
        if all(reports.get(i) is not None and reports[i].ready for i in self.vehicles):
            self.state, self.t_start = "started", t
            waited = ", ".join(f"uav {i} ready at {self.ready_at[i]:.2f} s" for i in self.vehicles)
            ev.append(("mission_start", f"every vehicle link ready: mission starts at t={t:.3f} s ({waited})"))
        elif t - self.t_first >= self.timeout - 1e-9:
            self.state = "failed"
            self.reason = (f"pre-flight: not every vehicle link was ready within controller.preflight_timeout = "
                           f"{self.timeout:g} s: " + "; ".join(self._why(i, reports.get(i)) for i in self.vehicles
                                                               if not (reports.get(i) is not None and reports[i].ready)))
            ev.append(("preflight_timeout", self.reason))
        return self.state, ev

    def _why(self, i: int, r) -> str:
        last = r if r is not None else self._last.get(i)
        if last is None:
            return f"uav {i}: no link status received (uav/{i}/link)"
        what = f"uav {i}: link stage '{last.stage}'" + (f" ({last.detail})" if last.detail else "")
        return what + ("" if r is not None else " [status no longer received]")

    @property
    def waiting(self) -> bool:
        return self.state == "waiting"

