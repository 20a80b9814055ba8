"""Adaptation stage: the common interface of the per-vehicle cascades, and their factory
(issue 4 item 4, DESIGN §2 ``autopilot`` node).

An adaptation stage turns the kinematic controller's world-frame velocity command
[vx, vy, vz, ψ̇] into one vehicle's actuator inputs, through a named intermediate output, the
attitude/thrust target (``uav/i/attitude_target``) — what a flight-controller link would hand to
a real autopilot. One class per vehicle type, same constructor and ``update``:

- :class:`barlift.controller.adaptation_xcell.XCellAdaptation` (X-Cell .60 helicopter,
  actuators ``collective``, ``lon``, ``lat``, ``pedal`` rad, ``throttle`` 0..1);
- :class:`barlift.controller.adaptation_quad.QuadAdaptation` (quadrotor, ``rotor_speeds``).

The kinematic UAV (``model = "kinematic"``) needs none: it integrates the command itself.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class Adaptation(Protocol):
    """Interface of every adaptation stage.

    ``__init__(cascade_params, vehicle_params, *, rho, g)``: gains/limits struct of the
    ``[uav.N.<model>_cascade]`` section, the vehicle's ``[uav.N.<model>]`` parameters (trim
    feed-forward), air density (kg/m³) and gravity (m/s²) from ``[env]``.
    """

    def update(self, dt: float, cmd: np.ndarray, state: dict) -> tuple[dict, dict]:
        """Advance the cascade by ``dt`` (s, >= 0).

        ``cmd``: (4,) [vx, vy, vz (world ENU, m/s), ψ̇ (rad/s)]. ``state``: vehicle state dict
        (``position``, ``velocity``, ``quaternion`` [w, x, y, z] body FLU→world ENU,
        ``angular_velocity`` body FLU, ``yaw``, ``acceleration``, ``rotor_speed``,
        ``attach_point``, ``attach_velocity``; ``cable_force`` when :func:`cable_force_used`).
        Returns ``(actuators, attitude_target)``:
        actuator dict with fields of :class:`barlift.bus.messages.UavActuators`, and
        ``{"quaternion": [w, x, y, z], "yaw_rate": rad/s, "thrust": N along body +z}``.

        Optional fast path (the ``autopilot`` node uses it when present): ``vector_fields``, a
        tuple of scalar actuator field names, and ``update_vector(dt, cmd, velocity,
        quaternion, angular_velocity, acceleration=None, f_ext=None, wind=None) -> list`` — the
        same step with the state's fields as arguments, returning those actuator values, then the
        target quaternion (4), yaw rate and thrust in one flat list.
        """
        ...


def make_adaptation(uav_section: Any, env_section: Any) -> Adaptation | None:
    """Adaptation stage for ``[uav.N]`` (a :class:`barlift.deploy.scenario.UavSection`) with
    ``rho``/``g`` from ``[env]``; None for ``model = "kinematic"``."""
    model = uav_section.model
    rho, g = env_section.air_density, env_section.gravity
    if model == "xcell":
        from barlift.controller.adaptation_xcell import XCellAdaptation

        return XCellAdaptation(uav_section.xcell_cascade, uav_section.xcell, rho=rho, g=g)
    if model == "quad":
        from barlift.controller.adaptation_quad import QuadAdaptation

        return QuadAdaptation(uav_section.quad_cascade, uav_section.quad, rho=rho, g=g)
    if model == "kinematic":
        return None
    raise ValueError(f"uav model {model!r}: expected 'xcell', 'quad' or 'kinematic'")


def cable_force_used(uav_section: Any) -> bool:
    """Does the stage of ``[uav.N]`` read the measured cable force (state key ``cable_force``,
    from ``payload/attach/N``)? The quadrotor's does when it feeds the moment of that force
    forward (``quad_cascade.moment_feedforward`` with ``moment_force = "measured"``); the
    X-Cell's never does."""
    if uav_section.model != "quad":
        return False
    c = uav_section.quad_cascade
    return c.moment_feedforward and c.moment_force == "measured"
