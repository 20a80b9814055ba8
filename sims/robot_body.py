"""Bar contact with the ground and with the robots' bodies (issue 14): what the payload's
contact model does not resist, seen.

The payload model (:mod:`barlift.sims.payload`) resists the bar ends on the platform tops and
on the ground (penalty contact); a robot's body below its platform is no surface there. This
module tells, from the bar's end points, whether any point of the bar (the segment between its
ends, sampled every ≤ 0.1 m; the bar's radius is neglected as in the payload model) is

- on or below the ground (z ≤ 0), or
- inside a robot's body: the box of ``[ugv] body_size`` (length along the heading × width;
  Pioneer 3-DX 0.511 × 0.40 m, models/ground_robot.md) centred ``body_offset`` (−0.045 m) ahead
  of the wheel axle — the axle is ``[ugv] a`` behind the control point that carries the
  platform — from the ground up to ``contact_depth`` below the platform top (a bar end within
  ``contact_depth`` of the top is on the platform, the payload's own contact).

The payload node counts the exchange periods with each kind of contact and publishes the
counts on ``payload/state`` (``ground_contacts``, ``body_contacts``), so that a run's report
(``bar_ground_contacts``, ``bar_body_contacts``) and a campaign's success criterion can check
that there was none.

Inputs: ends (2, 3) m world ENU; platforms (P, 7) rows [x, y (control point, m), top height h_r
(m), heading (rad), vx, vy, yaw rate] as the payload's platform rows (a row with h_r below
−1e8 is no robot); a (m), body (length, width) (m), body_offset (m), depth (m).
"""

from __future__ import annotations

import math

import numpy as np


def bar_points(ends, spacing: float = 0.1) -> np.ndarray:
    """Points (n, 3) along the bar from end 1 to end 2, at most ``spacing`` (m) apart."""
    e = np.asarray(ends, dtype=float)
    n = max(2, int(math.ceil(float(np.linalg.norm(e[1] - e[0])) / spacing)) + 1)
    s = np.linspace(0.0, 1.0, n)[:, None]
    return e[0] + s * (e[1] - e[0])


def bar_contacts(ends, platforms, a: float, body: tuple[float, float], body_offset: float,
                 depth: float) -> tuple[bool, list[bool]]:
    """(ground, [in body of robot j for each platform row]) for the bar between ``ends``
    (module docstring)."""
    pts = bar_points(ends)
    ground = bool(np.any(pts[:, 2] <= 0.0))
    hits = []
    hl, hw = 0.5 * float(body[0]), 0.5 * float(body[1])
    for row in np.asarray(platforms, dtype=float):
        if row[2] < -1e8:
            hits.append(False)
            continue
        c, s = math.cos(row[3]), math.sin(row[3])
        back = a - body_offset  # body centre behind the control point along the heading
        cx, cy = row[0] - back * c, row[1] - back * s
        rx, ry = pts[:, 0] - cx, pts[:, 1] - cy
        along, across = c * rx + s * ry, -s * rx + c * ry
        inside = (np.abs(along) <= hl) & (np.abs(across) <= hw) & (pts[:, 2] < row[2] - depth)
        hits.append(bool(np.any(inside)))
    return ground, hits
