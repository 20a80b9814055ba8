"""The outcome of a run and the exit status of ``barlift run`` (DESIGN §8).

Every run ends with one outcome, decided where the run's end is known (the launcher, through
:func:`conclude`, once) from what the run already holds — its error, its ``run/events`` — and
recorded on ``run/outcome`` (:class:`barlift.bus.messages.RunOutcome`) together with the time
settled and every report metric (computed by the recorder from what it wrote):

- ``failed``: a node error — a node raised, hung, its process exited or its liveliness was
  lost, or it reported a ``node_error`` event — or the run was stopped (SIGINT/SIGTERM,
  :meth:`~barlift.deploy.launcher.Launcher.stop`); the reason says which.
- ``failsafe``: the controller entered its failsafe stage (its ``failsafe`` event).
- ``incomplete``: the scenario has a mission (a formation controller whose supervisor reports
  ``settled``) and the run reached its duration without the ``settled`` event, or the settle
  broke before the end (a ``settle_lost`` event), or the landing was abandoned (a
  ``landing_hold`` event of the landing guard after its go-arounds).
- ``completed``: the mission settled (the supervisor's condition: both bar ends on their
  platforms, each carrying at least ``landing.settle_fraction`` of the bar's weight, for
  ``landing.settle_time`` without a break); for a scenario without a mission (``toy``,
  ``pendulum``, ...): the run reached its duration without error.

The exit status of ``barlift run`` is :data:`EXIT_CODES` of the outcome; 2 is a refused input
(scenario, campaign or command line), as for every ``barlift`` command.
"""

from __future__ import annotations

from barlift.bus.messages import RunOutcome

#: outcome -> exit status of ``barlift run`` (0 only for ``completed``)
EXIT_CODES: dict[str, int] = {"completed": 0, "failed": 1, "incomplete": 3, "failsafe": 4}
#: exit status of a refused scenario / campaign / command line
EXIT_REFUSED = 2


def has_mission(nodes) -> bool:
    """Whether any of ``nodes`` (name -> node) is the formation controller (whose supervisor
    decides ``settled``)."""
    from barlift.controller.controller_node import ControllerNode

    return any(isinstance(n, ControllerNode) for n in nodes.values())


def settled_time(events) -> float | None:
    """The time settled: the first ``settled`` event's ``at`` field (the start of the settle
    second), else its stamp; None if the run did not settle."""
    for ev in events:
        if ev.kind == "settled":
            return float(ev.at) if ev.at is not None else float(ev.t)
    return None


def decide(*, error: str, events, mission: bool, sim_time: float, failsafe: bool = False) -> tuple[str, str]:
    """(outcome, reason) of a run: ``error`` is the launcher's failure reason ('' if none),
    ``events`` its ``run/events`` (:class:`~barlift.bus.messages.RunEvent`), ``mission``
    whether the scenario has one (:func:`has_mission`), ``sim_time`` where it ended (s),
    ``failsafe`` whether the launcher saw a failsafe that has no event (a bridge's)."""
    if error:
        return "failed", error
    errors = [ev for ev in events if ev.kind == "node_error"]  # a node that could not do its job
    if errors:
        return "failed", "; ".join(f"node {ev.node}: {ev.detail}" for ev in errors)
    fs = [ev for ev in events if ev.kind == "failsafe"]
    if fs:
        return "failsafe", f"failsafe at t={fs[0].t:.3f} s: {fs[0].detail}"
    if failsafe:
        return "failsafe", "the run ended in failsafe"
    if mission:
        held = [ev for ev in events if ev.kind == "landing_hold"]
        if held:
            return "incomplete", f"landing held at t={held[0].t:.3f} s: {held[0].detail}"
        if settled_time(events) is None:
            return "incomplete", f"ran to its end (t={sim_time:.3f} s) without settling"
        lost = [ev for ev in events if ev.kind == "settle_lost"]
        if lost:
            return "incomplete", f"settled, but the settle did not hold: {lost[0].detail}"
    return "completed", ""


def conclude(la, res) -> None:
    """Decide the outcome of launcher ``la``'s run ``res`` (a
    :class:`~barlift.deploy.launcher.RunResult`; None if the run raised), record it on
    ``run/outcome`` with the metrics and close the recorder; fill ``res.outcome``,
    ``res.outcome_reason``, ``res.settled_time`` and ``res.metrics``."""
    rec = la.recorder
    if res is None:
        if rec is not None:
            rec.close()
        return
    events = list(la.events)
    res.outcome, res.outcome_reason = decide(error="" if res.ok else (res.reason or "run failed"), events=events,
                                             mission=has_mission(la.nodes), sim_time=res.sim_time,
                                             failsafe=res.failsafe)
    res.settled_time = settled_time(events)
    end = la.plan.end
    msg = RunOutcome(t=end * la.plan.tick, k=end, outcome=res.outcome, reason=res.outcome_reason,
                     settled_time=res.settled_time)
    if rec is not None:
        res.metrics = rec.close(msg) or {}
