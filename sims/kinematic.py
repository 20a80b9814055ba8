"""Kinematic UAV: perfect velocity tracking, the assumption of the paper's Section 4.1
(issue 3 item 5, DESIGN §5 ``uav.N.model = "kinematic"``).

The position integrates the commanded world velocity exactly, q̇ = v_c (and ψ̇ = ψ̇_c); without
a command the vehicle holds still. External forces and wind have no effect. Attitude is level
at the current heading, so the attachment point sits ``attach_offset`` straight below the g.c.
"""

from __future__ import annotations

import math

import numpy as np

from barlift.sims.frames import wrap_pi


class Kinematic:
    """Kinematic UAV (pure).

    Constructor: ``params`` (ignored, kept for the common vehicle interface; may be None),
    ``rho``, ``g`` (ignored), ``position`` (3, world ENU, m), ``velocity`` (3, world ENU, m/s:
    reported until the first step, then the command), ``yaw`` (rad, ENU), ``attach_offset``
    (m below the g.c.).
    """

    model_name = "kinematic"

    def __init__(self, params=None, *, rho: float = 1.225, g: float = 9.81, position, velocity, yaw: float,
                 attach_offset: float):
        if attach_offset < 0:
            raise ValueError(f"attach_offset must be >= 0 m, got {attach_offset}")
        self.p = np.asarray(position, dtype=float).reshape(3).copy()
        self.v = np.asarray(velocity, dtype=float).reshape(3).copy()
        self.psi = wrap_pi(float(yaw))
        self.r = 0.0
        self.attach_offset = float(attach_offset)

    def trim_actuators(self) -> dict:
        """Hold: zero velocity command."""
        return {"velocity": [0.0, 0.0, 0.0], "yaw_rate": 0.0}

    def step(self, dt: float, actuators: dict | None, f_ext=None, wind=None) -> None:
        """Advance by ``dt`` (s): p += v_c dt, ψ += ψ̇_c dt (exact for a command held over dt).

        Inputs: ``actuators`` = ``{"velocity": [vx, vy, vz] (world ENU, m/s), "yaw_rate": ψ̇_c
        (rad/s)}`` or None/empty (hold still); ``f_ext`` and ``wind`` are ignored.
        """
        if dt <= 0:
            raise ValueError(f"dt must be > 0 s, got {dt}")
        a = actuators or {}
        v = a.get("velocity")
        if v is None:
            self.v = np.zeros(3)
        else:
            v = np.asarray(v, dtype=float).reshape(-1)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"velocity command: expected 3 finite floats (m/s), got {a.get('velocity')!r}")
            self.v = v.copy()
        self.r = float(a.get("yaw_rate", 0.0) or 0.0)
        self.p = self.p + self.v * dt
        self.psi = wrap_pi(self.psi + self.r * dt)

    def state(self) -> dict:
        """Same keys as the dynamic models: ``position``, ``velocity`` (= command), level
        ``quaternion`` at heading ``yaw``, ``angular_velocity`` = (0, 0, ψ̇_c) (body FLU),
        ``acceleration`` 0, ``rotor_speed`` 0, ``attach_point`` = position − offset·ẑ,
        ``attach_velocity`` = velocity."""
        h = 0.5 * self.psi
        return {
            "position": self.p.tolist(),
            "velocity": self.v.tolist(),
            "quaternion": [math.cos(h), 0.0, 0.0, math.sin(h)],
            "angular_velocity": [0.0, 0.0, self.r],
            "yaw": self.psi,
            "acceleration": [0.0, 0.0, 0.0],
            "rotor_speed": 0.0,
            "attach_point": [float(self.p[0]), float(self.p[1]), float(self.p[2] - self.attach_offset)],
            "attach_velocity": self.v.tolist(),
        }
