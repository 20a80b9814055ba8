"""The robots' block of the landing law (20) on the robot models, no bus (issue 14).

Two Pioneers on the paper's circle (R = 9 m, 0.46 m/s, control points ℓB = 2 m apart in
tandem) run the robots' rows of the landing law at the controller's 50 Hz (the formation
controller's own gains, ``FormationController._robot_cmd``'s law) and the ugv model at 100 Hz
(``point_velocity_to_unicycle`` as the ugvs node converts). At t = 5 s the line-angle reference
steps by Δγ, as at a landing switch (γ_m is then told to follow the bar's yaw).

The robots' spacing must come back and stay: after 20 s |ℓB − d_m| below the touchdown x-y
tolerance (0.1 m — the bar rests across the two platforms, so a spacing error is an end's
offset on its platform). With the identified dynamics and the yaw-rate limit, the unbounded
rotation rate (k_γm,1 = 1 rad/s) falls into a limit cycle — the reason for
``landing.robot_turn_bound`` (LandingParams docstring) — which the last test shows.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from barlift.controller import nullspace as ns
from barlift.controller import tasks as tk
from barlift.controller.formation import FormationController, LandingParams, _robot_law
from barlift.sims.ground import UgvParams, make_robot, point_velocity_to_unicycle

R, SPEED, LB = 9.0, 0.46, 2.0
TOL = LandingParams().touchdown_xy


def _spacing_error(model: str, step: float, turn_bound: bool, duration: float = 60.0) -> float:
    """max |ℓB − d_m| (m) from 20 s to the end, robots' line reference stepped by ``step`` rad at 5 s."""
    p = UgvParams(model=model)
    ctl = FormationController(landing=LandingParams(robot_turn_bound=turn_bound),
                              robot_turn=(p.a, p.limits.max_yaw_rate))
    L = ctl.L
    a1, a2 = LB / (2 * R), -LB / (2 * R)  # robot 1 ahead on the counter-clockwise circle
    robots = [make_robot(p, [R * math.cos(a), R * math.sin(a), a + math.pi / 2]) for a in (a1, a2)]
    cmd = [np.zeros(2), np.zeros(2)]
    worst = 0.0
    for k in range(int(duration / 0.01)):
        t = k * 0.01
        if k % 2 == 0:  # the controller's period, 20 ms
            qm = np.array([robots[0].x, robots[0].y, robots[1].x, robots[1].y])
            qd = np.concatenate([r.point_velocity() for r in robots])
            rb, _ = tk.robots_with_rate(qm, qd)
            ang = math.atan2(rb.xi_m[1], rb.xi_m[0])
            xi_star = R * np.array([math.cos(ang), math.sin(ang)])
            theta = ang + math.pi / 2
            v_star = SPEED * np.array([math.cos(theta), math.sin(theta)])
            gamma_ref = theta + math.pi + (step if t > 5.0 else 0.0)
            th = ns.robot_tanh(L.K_m2, xi_star, rb.xi_m)
            o = _robot_law(rb.J_dm, rb.J_gamma_m, v_star, th, rb.dm, LB, gamma_ref, SPEED / R, rb.gamma_m, L.K_m1,
                           *ctl._k_dm, *ctl._k_gm, L.keep_order)
            cmd = [o[0:2], o[2:4]]
            if t > 20.0:
                worst = max(worst, abs(LB - rb.dm))
        for r, v in zip(robots, cmd):
            r.step(0.01, *point_velocity_to_unicycle(v, r.psi, r.a))
    return worst


def test_the_bound_is_the_turn_the_robots_can_make():
    p = UgvParams()
    ctl = FormationController(robot_turn=(p.a, p.limits.max_yaw_rate))
    assert ctl._k_gm[0] == pytest.approx(2.0 * p.a * p.limits.max_yaw_rate / LB)  # 0.261 rad/s
    assert FormationController()._k_gm[0] == LandingParams().k_gammam[0]  # unlimited robots: as given
    off = FormationController(landing=LandingParams(robot_turn_bound=False), robot_turn=(p.a, p.limits.max_yaw_rate))
    assert off._k_gm[0] == LandingParams().k_gammam[0]


@pytest.mark.parametrize("model", ["mobilesim", "identified"])
@pytest.mark.parametrize("step", [0.3, 1.0, 2.5])
def test_robots_keep_their_spacing_through_a_line_angle_step(model, step):
    err = _spacing_error(model, step, turn_bound=True)
    assert err < TOL, f"{model}, Δγ = {step} rad: spacing off by {err:.3f} m after 20 s (> {TOL} m)"


def test_unbounded_rotation_rate_puts_the_identified_robots_into_a_limit_cycle():
    err = _spacing_error("identified", 0.3, turn_bound=False)
    assert err > 2 * TOL, f"spacing error {err:.3f} m: the unbounded law no longer oscillates (the bound's reason)"
