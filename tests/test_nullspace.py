"""Null-space composition (19) and landing law (20): priority structure and task fulfilment."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from barlift.controller import nullspace as ns
from barlift.controller import tasks as tk
from barlift.controller.formation import ControllerParams, FormationController, Measurement

GEOM = tk.Geometry()
FIELD = tk.FieldParams()


@st.composite
def scene(draw, obstacle: bool):
    p1 = np.array([draw(st.floats(-10, 10)), draw(st.floats(-10, 10)), draw(st.floats(8, 20))])
    d = draw(st.floats(3.0, 5.0))
    g1 = draw(st.floats(-0.5, 0.5))
    g2 = draw(st.floats(-math.pi, math.pi))
    p2 = p1 + d * np.array([math.cos(g1) * math.cos(g2), math.cos(g1) * math.sin(g2), math.sin(g1)])
    q = np.array([*p1, draw(st.floats(-3, 3)), *p2, draw(st.floats(-3, 3))])
    alpha, alpha_dot = draw(st.floats(-0.5, 0.5)), draw(st.floats(-0.5, 0.5))
    f = tk.formation(q)
    bar = tk.bar_model(q, alpha, alpha_dot, GEOM, "exact", f)
    if obstacle:
        xi_c = (q[0:3] + q[4:7] + bar.xi_l) / 3
        off = np.array([draw(st.floats(0.3, 1.5)) * draw(st.sampled_from([-1, 1])) for _ in range(3)])
        P = np.array([xi_c + off])
        Vo = np.array([[draw(st.floats(-1, 1)) for _ in range(3)]])
    else:
        P, Vo = None, None
    pot = tk.potential(q, bar, P, Vo, FIELD)
    bs = [np.array([draw(st.floats(-1, 1)) for _ in range(m)]) for m in (1, 3, 3, 2)]
    J2 = np.vstack([f.J_d, f.J_gamma1, bar.J_l[2]])
    J3 = np.vstack([bar.J_l[0], bar.J_l[1], f.J_gamma2])
    return [(pot.J_V[None, :], bs[0]), (J2, bs[1]), (J3, bs[2]), (tk.J4, bs[3])]


@settings(max_examples=50, deadline=None)
@given(scene(obstacle=True))
def test_J1_N1_is_zero_and_task1_is_protected(tasks):
    J1 = tasks[0][0]
    assert np.abs(J1).max() > 0
    N1 = ns.null_projector(J1)
    assert np.abs(J1 @ N1).max() < 1e-12 * max(1.0, np.abs(J1).max())
    for proj in ("paper", "augmented", "successive"):
        res = ns.navigation_law(tasks, proj)
        # task 1 met exactly, and no lower task's contribution changes J1·v
        assert abs(J1 @ res.v - tasks[0][1]).max() < 1e-9
        for k in (1, 2, 3):
            assert np.abs(J1 @ res.contributions[k]).max() < 1e-9
        # the yaw task (4) is orthogonal to every other Jacobian: invisible to all of them
        for j in (0, 1, 2):
            assert np.abs(tasks[j][0] @ res.contributions[3]).max() < 1e-12


@settings(max_examples=50, deadline=None)
@given(scene(obstacle=True))
def test_strictly_hierarchical_projectors(tasks):
    """Augmented and successive forms: every lower task's contribution leaves every higher
    task's velocity unchanged, even with an obstacle near (conflicting tasks)."""
    for proj in ("augmented", "successive"):
        res = ns.navigation_law(tasks, proj)
        for k in range(1, 4):
            for j in range(k):
                Jj = tasks[j][0]
                assert np.abs(Jj @ res.contributions[k]).max() < 1e-8 * max(1.0, np.abs(res.contributions[k]).max())


@settings(max_examples=50, deadline=None)
@given(scene(obstacle=False))
def test_obstacle_free_structure(tasks):
    """V = 0: J1 = 0 and N1 = I, so for (19) J2 N2 = 0 protects task 2 from tasks 3–4 and
    J3 N3 = 0 protects task 3 from task 4 — every lower contribution leaves every higher task's
    velocity unchanged. Task 3 itself then misses its command by exactly
    J3 J2⁺ (b2 − J2 J3⁺ b3), which vanishes when the tasks are non-conflictive (J3 J2⁺ = 0, the
    paper's premise); the successive form meets all compatible tasks exactly."""
    assert not tasks[0][0].any()
    (J2, b2), (J3, b3), (J4, b4) = tasks[1:]
    res = ns.navigation_law(tasks, "paper")
    for k in range(2, 4):
        for j in range(1, k):
            assert np.abs(tasks[j][0] @ res.contributions[k]).max() < 1e-8
    assert np.abs(J2 @ res.v - b2).max() < 1e-9
    assert np.abs(J4 @ res.v - b4).max() < 1e-9
    miss = J3 @ ns.pinv(J2) @ (b2 - J2 @ ns.pinv(J3) @ b3)
    assert np.abs(J3 @ res.v - b3 - miss).max() < 1e-9
    res = ns.navigation_law(tasks, "successive")
    for J, b in tasks[1:]:
        assert np.abs(J @ res.v - b).max() < 1e-8


@settings(max_examples=40, deadline=None)
@given(st.floats(-10, 10), st.floats(-10, 10), st.floats(8, 20), st.floats(3, 5), st.floats(-3.1, 3.1),
       st.lists(st.floats(-1, 1), min_size=8, max_size=8))
def test_obstacle_free_level_formation_all_tasks_met(x, y, z, d, g2, bs):
    """The paper's premise holds with the UAVs level and α = 0 (J_j J_k⁺ = 0 between tasks 2, 3,
    4): all navigation tasks are met simultaneously by (19)."""
    q = np.array([x, y, z, 0.0, x + d * math.cos(g2), y + d * math.sin(g2), z, 0.0])
    f = tk.formation(q)
    bar = tk.bar_model(q, 0.0, 0.0, GEOM, "exact", f)
    J2 = np.vstack([f.J_d, f.J_gamma1, bar.J_l[2]])
    J3 = np.vstack([bar.J_l[0], bar.J_l[1], f.J_gamma2])
    assert np.abs(J3 @ ns.pinv(J2)).max() < 1e-12
    tasks = [(np.zeros((1, 8)), np.zeros(1)), (J2, np.array(bs[0:3])), (J3, np.array(bs[3:6])), (tk.J4, np.array(bs[6:8]))]
    res = ns.navigation_law(tasks, "paper")
    for J, b in tasks[1:]:
        assert np.abs(J @ res.v - b).max() < 1e-9


def test_paper_projectors_are_not_strictly_hierarchical_with_an_obstacle():
    """Documents the property of (19): with V > 0, N1 N2 ≠ N2 N1, so task 3's contribution can
    change task 2's velocity (the d-band leak that ``controller.d_band = "constraint"`` blocks)."""
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(20):
        q = np.array([0, 0, 15, 0, 4, 0.5, 15.3, 0], float) + rng.normal(0, 0.3, 8)
        f = tk.formation(q)
        bar = tk.bar_model(q, 0.1, 0.0, GEOM, "exact", f)
        xi_c = (q[0:3] + q[4:7] + bar.xi_l) / 3
        pot = tk.potential(q, bar, np.array([xi_c + [0.8, -0.5, 0.6]]), None, FIELD)
        J2 = np.vstack([f.J_d, f.J_gamma1, bar.J_l[2]])
        J3 = np.vstack([bar.J_l[0], bar.J_l[1], f.J_gamma2])
        tasks = [(pot.J_V[None, :], np.zeros(1)), (J2, np.zeros(3)), (J3, np.ones(3)), (tk.J4, np.zeros(2))]
        res = ns.navigation_law(tasks, "paper")
        worst = max(worst, np.abs(J2 @ res.contributions[2]).max())
    assert worst > 1e-3


@settings(max_examples=40, deadline=None)
@given(scene(obstacle=False), st.lists(st.floats(-20, 20), min_size=4, max_size=4))
def test_landing_law_meets_all_rows(tasks, qm):
    J_uav = np.vstack([tasks[1][0], tasks[2][0], tasks[3][0]])
    b_uav = np.concatenate([tasks[1][1], tasks[2][1], tasks[3][1]])
    qm = np.array(qm)
    if np.hypot(qm[0] - qm[2], qm[1] - qm[3]) < 0.5:
        qm[2] += 2.0
    r = tk.robots(qm)
    J_rob = np.vstack([r.J_m, r.J_dm, r.J_gamma_m])
    b_rob = np.array([0.3, -0.2, 0.1, 0.05])
    v, vm = ns.landing_law(J_uav, b_uav, J_rob, b_rob)
    assert np.abs(J_uav @ v - b_uav).max() < 1e-8
    assert np.abs(J_rob @ vm - b_rob).max() < 1e-8


def test_landing_law_bounded_at_singular_configuration():
    # UAVs stacked vertically (|γ1| = π/2): J_γ1, J_γ2 blow up; the guarded solve stays finite
    q = np.array([0, 0, 10, 0, 0, 0, 14, 0], float)
    f = tk.formation(q)
    bar = tk.bar_model(q, 0.0, 0.0, GEOM, "exact", f)
    J = np.vstack([f.J_d, f.J_gamma1, bar.J_l[2], bar.J_l[0], bar.J_l[1], f.J_gamma2, tk.J_PSI1, tk.J_PSI2])
    v, _ = ns.landing_law(J, np.ones(8) * 0.1, None, None)
    assert np.all(np.isfinite(v))


def test_scalar_laws():
    assert ns.d_band_error(2.5, 3, 5) == 0.5 and ns.d_band_error(4, 3, 5) == 0 and ns.d_band_error(5.5, 3, 5) == -0.5
    # UAV 1 carries too much (f1/ρ > f2/(1−ρ)) -> γ1 grows (UAV 2 climbs, takes more weight)
    assert ns.weight_error(30, 20, 0.5, 0.02, 0.2) > 0
    assert ns.weight_error(30, 20, 0.6, 0.02, 0.2) == pytest.approx(0.0)
    b = ns.robot_rhs([0.5, 0], [0, 0], [0, 0], 2.0, 2.0, math.pi - 0.1, 0.0, 0.0, 0.5, 1.5, (1, 1), (1, 1), "pi")
    assert b[3] == pytest.approx(math.tanh(-0.1))  # line angle: wrapped modulo π
    b = ns.robot_rhs([0.5, 0], [0, 0], [0, 0], 2.0, 2.0, math.pi - 0.1, 0.0, 0.0, 0.5, 1.5, (1, 1), (1, 1), "2pi")
    assert b[3] == pytest.approx(math.tanh(math.pi - 0.1))


@pytest.mark.parametrize("projector", ["paper", "successive"])
def test_controller_navigation_step_meets_tasks_when_clear(projector):
    """Through the controller, no obstacle near: the composed v_c realises the right-hand sides
    of (15), (17), (18) (task-space velocities = commanded) — exactly with the successive form,
    and for (19) up to its known miss J3 J2⁺ (b2 − J2 J3⁺ b3) on task 3."""
    rng = np.random.default_rng(0)
    for _ in range(10):
        c = FormationController(ControllerParams(projector=projector))
        h = math.sqrt(16 - 1)
        q = np.array([12, -2, 14 + h + 0.25, -1.5, 12, 2, 14 + h + 0.25, -1.6]) + rng.normal(0, 0.3, 8)
        out = c.update(Measurement(t=float(rng.uniform(0, 20)), q=q, alpha=0.05, alpha_dot=0.02,
                                   forces=np.array([25.0, 24.0])), 0.02)
        tasks = out.diag["tasks"]
        assert not tasks[0][0].any()
        (J2, b2), (J3, b3), (J4, b4) = tasks[1:]
        miss = np.zeros(3)
        if projector == "paper":
            miss = J3 @ ns.pinv(J2) @ (b2 - J2 @ ns.pinv(J3) @ b3)
        assert np.abs(J2 @ out.v_c - b2).max() < 1e-9
        assert np.abs(J3 @ out.v_c - b3 - miss).max() < 1e-9
        assert np.abs(J4 @ out.v_c - b4).max() < 1e-9
