"""Vehicle factory: ``[uav.N] model`` → a pure vehicle model (issue 4 item 5).

Every vehicle model has the same interface::

    Model(params, *, rho, g, position, velocity, yaw, attach_offset)   # ENU, hovering at trim
    model.step(dt, actuators: dict, f_ext (3,) world N at the attachment point, wind (3,) m/s)
    model.state() -> dict  # position, velocity, quaternion, angular_velocity, yaw,
                           # acceleration, rotor_speed, attach_point, attach_velocity
    model.step_state(dt, actuators, f_ext, wind) -> list  # optional: step, then the state
                           # as one flat list of floats laid out as
                           # barlift.sims.vehicle_state.STATE_VECTOR

(``f_ext`` and ``wind`` array-likes; the vector entries of ``state()`` lists of floats.)

- ``"xcell"``: :class:`barlift.sims.xcell.XCell` with ``[uav.N.xcell]``;
- ``"quad"``: :class:`barlift.sims.quad.Quad` with ``[uav.N.quad]``;
- ``"kinematic"``: :class:`barlift.sims.kinematic.Kinematic` (actuators = the velocity command
  ``{"velocity": [3], "yaw_rate"}``).
"""

from __future__ import annotations

from typing import Any


def node_index(name: str, scenario, params: dict, allowed: set[str]) -> int:
    """Validated 1-based UAV index from the ``params`` of node ``name`` (the uav and autopilot
    nodes both take one; ``allowed`` = every param key the node accepts)."""
    unknown = set(params) - allowed
    if unknown:
        raise ValueError(f"nodes.{name}.params: unknown key(s) {sorted(unknown)}; expected {sorted(allowed)}")
    idx = params.get("index")
    if isinstance(idx, bool) or not isinstance(idx, int) or idx < 1:
        raise ValueError(f"nodes.{name}.params.index: expected a UAV index (int >= 1), got {idx!r}")
    if str(idx) not in scenario.uav:
        raise ValueError(f"nodes.{name}.params.index = {idx}: no [uav.{idx}] section (have {sorted(scenario.uav)})")
    return idx


def make_vehicle(uav_section: Any, env_section: Any, f_ext=None):
    """Vehicle model for ``[uav.N]`` (a :class:`barlift.deploy.scenario.UavSection`), with air
    density and gravity from ``[env]`` (``air_density``, ``gravity``), initialised at the hover
    trim that carries ``f_ext`` ((3,) world ENU force at the attachment point, N; None = no load)."""
    model = uav_section.model
    kw = dict(
        rho=env_section.air_density,
        g=env_section.gravity,
        position=list(uav_section.position),
        velocity=list(uav_section.velocity),
        yaw=float(uav_section.yaw),
        attach_offset=float(uav_section.attach_offset),
    )
    if model == "xcell":
        from barlift.sims.xcell import XCell

        return XCell(uav_section.xcell, f_ext=None if f_ext is None else list(map(float, f_ext)), **kw)
    if model == "quad":
        from barlift.sims.quad import Quad

        return Quad(uav_section.quad, f_ext=f_ext, **kw)
    if model == "kinematic":
        from barlift.sims.kinematic import Kinematic

        return Kinematic(None, **kw)
    raise ValueError(f"uav model {model!r}: expected 'xcell', 'quad' or 'kinematic'")


#: node kinds that fly a UAV through an external autopilot (the flight-controller link)
LINK_KINDS = ("mavlink-autopilot",)


def link_vehicles(scenario) -> list[int]:
    """UAV indices flown through a flight-controller link: the ``params.index`` of every enabled
    node of a kind in :data:`LINK_KINDS` (sorted). Their mission waits for the links' readiness
    (the controller's pre-flight gate, :mod:`barlift.controller.preflight`)."""
    out = set()
    for decl in (getattr(scenario, "nodes", None) or {}).values():
        if decl.enabled and decl.kind in LINK_KINDS and isinstance(decl.params.get("index"), int):
            out.add(int(decl.params["index"]))
    return sorted(out)


def mission_gated(scenario) -> list[int]:
    """The vehicles whose links gate the mission start (:func:`link_vehicles`) when the
    scenario's controller is the formation controller (an enabled node of kind ``formation``,
    or ``controller`` with ``[controller] kind = "formation"``), which holds the gate; none
    with ``[controller] preflight = "off"`` or another controller (the mission starts at t = 0)."""
    cp = getattr(scenario, "controller", None)
    ckind = getattr(cp, "kind", "formation")
    if getattr(cp, "preflight", "auto") == "off":
        return []
    nodes = (getattr(scenario, "nodes", None) or {}).values()
    if not any(d.enabled and (d.kind == "formation" or (d.kind == "controller" and ckind == "formation")) for d in nodes):
        return []
    return link_vehicles(scenario)
