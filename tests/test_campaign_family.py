"""Campaign families (issue 14): cases (a choice among whole sub-tables), [derive] helpers,
``extends``, the ``samples`` override, and the robustness campaigns' draws against their
stated bounds. No Ray, no simulation: every check is on the resolved variants."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from barlift.deploy import campaign as cp
from barlift.deploy import campaign_derive as cd
from barlift.sims.paths import BarTrajectory, BarTrajectoryParams, PlanarPath, PlanarPathParams

TRAJ_CASES = {
    "cases": {
        "eight": {"controller.trajectory.kind": "eight",
                  "controller.trajectory.period": {"uniform": [70.0, 100.0]}},
        "circle": {"controller.trajectory.kind": "circle",
                   "controller.trajectory.amplitude[0]": {"uniform": [5.0, 9.0]},
                   "controller.trajectory.direction": {"choice": [1, -1]}},
    },
}


def _docs(c):
    return [tomllib.loads(v.text) for v in c.variants]


def test_cases_draw_whole_sub_tables_with_their_own_parameters():
    c = cp.from_dict({"base": "paper", "samples": 40, "seed": 5, "vary": {"trajectory": TRAJ_CASES}})
    seen = set()
    for v, d in zip(c.variants, _docs(c)):
        tr, case = d["controller"]["trajectory"], v.values["trajectory"]
        seen.add(case)
        assert tr["kind"] == case
        if case == "eight":
            assert 70.0 <= tr["period"] <= 100.0 and tr["period"] == v.values["controller.trajectory.period"]
            assert "controller.trajectory.amplitude[0]" not in v.values
        else:
            assert tr["period"] == 90.0  # the base's: this case does not draw it
            assert 5.0 <= tr["amplitude"][0] <= 9.0 and tr["direction"] in (1, -1)
    assert seen == {"eight", "circle"}
    # weights: a case of weight 0 is never drawn
    w = cp.from_dict({"base": "paper", "samples": 20, "seed": 5,
                      "vary": {"trajectory": {**TRAJ_CASES, "weights": {"eight": 0, "circle": 1}}}})
    assert {v.values["trajectory"] for v in w.variants} == {"circle"}
    # a case that sets a whole table and then draws inside it
    t = cp.from_dict({"base": "paper", "samples": 3, "seed": 1, "vary": {"robots": {"cases": {"line": {
        "ugv.path": {"kind": "line", "start": [1.0, 2.0], "heading": 0.5},
        "ugv.path.speed": {"uniform": [0.3, 0.6]}}}}}})
    for d in _docs(t):
        p = d["ugv"]["path"]
        assert p["kind"] == "line" and p["start"] == [1.0, 2.0] and 0.3 <= p["speed"] <= 0.6
        assert p["radius"] == 9.0  # the replaced table got its defaults back


def test_grid_cases_enumerate_every_case_with_the_other_grids():
    c = cp.from_dict({"base": "paper", "samples": 2, "seed": 2, "vary": {
        "trajectory": {**TRAJ_CASES, "grid": True}, "run.seed": {"grid": [1, 2, 3]}}})
    combos = sorted((v.values["trajectory"], v.values["run.seed"]) for v in c.variants)
    assert combos == sorted([(k, s) for k in ("eight", "circle") for s in (1, 2, 3)] * 2)
    with pytest.raises(cp.CampaignError, match="grid expects true or false"):
        cp.from_dict({"base": "paper", "vary": {"g": {**TRAJ_CASES, "grid": True, "weights": {"eight": 1, "circle": 1}}}})


@pytest.mark.parametrize("group, msg", [
    ({"cases": {"a": {"controller.k_vv": 1.0}}}, "cases 'g', case 'a': unknown key path 'controller.k_vv'"),
    ({"cases": {"a": {"controller.k_v": 0.03}, "b": {"controller.nope": 1.0}}}, "case 'b': unknown key path"),
    ({"cases": {"a": {"controller.k_v": {"grid": [0.02, 0.03]}}}}, "not a grid"),
    ({"cases": {"a": {"controller.k_v": {"uniform": [0.04, 0.02]}}}}, "uniform expects [low, high]"),
    ({"cases": {"a": {"x": {"cases": {}}}}}, "cases do not nest"),
    ({"cases": {"a": {"controller.k_v": 0.03}}, "weights": {"b": 1}}, "weights expects { CASE = w } for each of ['a']"),
    ({"cases": {"a": {"controller.k_v": 0.03}}, "weight": {"a": 1}}, "unknown key(s) ['weight'] beside 'cases'"),
    ({"cases": []}, "cases expects a table of named cases"),
    ({"cases": {"a": {"controller.k_v": -1.0}}}, "refused: invalid value for 'controller.k_v'"),
])
def test_malformed_cases_are_refused_naming_the_case(group, msg):
    with pytest.raises(cp.CampaignError) as e:
        cp.from_dict({"base": "paper", "samples": 2, "vary": {"g": group}})
    assert msg in str(e.value)


def test_a_cases_label_is_not_a_key_path():
    with pytest.raises(cp.CampaignError, match="its key is a label"):
        cp.from_dict({"base": "paper", "vary": {"controller.trajectory": TRAJ_CASES}})


def test_formation_start_is_the_paper_initial_state_for_the_paper_eight():
    """NOTES §4: bar centre at ξ_ℓ*(0) = (12, 0, 14) along y, d = 4 m, h = √15 m, attachment
    0.25 m below each g.c., UAV 1 leading toward −y: exactly paper.toml's [uav.N] values."""
    d = _docs(cp.from_dict({"base": "paper", "derive": {"uav": "formation_start"}}))[0]
    paper = _docs(cp.from_dict({"base": "paper"}))[0]
    for k in ("1", "2"):
        assert d["uav"][k]["position"] == pytest.approx(paper["uav"][k]["position"], abs=1e-12)
        assert d["uav"][k]["yaw"] == pytest.approx(paper["uav"][k]["yaw"], abs=1e-15)
    assert d["uav"]["1"]["position"] == pytest.approx([12.0, -2.0, 14.0 + math.sqrt(15.0) + 0.25], abs=1e-12)
    assert d["uav"]["2"]["position"] == pytest.approx([12.0, 2.0, 14.0 + math.sqrt(15.0) + 0.25], abs=1e-12)
    assert d["uav"]["1"]["yaw"] == pytest.approx(-math.pi / 2, abs=1e-15)


def test_formation_start_hangs_the_bar_at_any_trajectory_start():
    """Each cable (length l_C) spans from its attachment to its bar end: ‖a_i − e_i‖ = l_C with the
    bar (l_B) centred at ξ_ℓ*(0) along ξ̇_ℓ*(0); UAV 1 ahead; yaw along the velocity."""
    c = cp.from_dict({"base": "paper", "samples": 12, "seed": 3, "vary": {"trajectory": TRAJ_CASES,
                      "controller.trajectory.center[*]": {"uniform": [-4.0, 4.0]},
                      "controller.trajectory.phase[0]": {"uniform": [-3.0, 3.0]}},
                      "derive": {"uav": "formation_start"}})
    for d in _docs(c):
        tr = BarTrajectory(BarTrajectoryParams(**d["controller"]["trajectory"]))
        p0, v0 = tr.evaluate(0.0)[:2]
        u = np.array([*(v0[:2] / np.linalg.norm(v0[:2])), 0.0])
        lc, lb = d["payload"]["cable_length"], d["payload"]["bar_length"]
        for k, sign in (("1", 1.0), ("2", -1.0)):
            a = np.array(d["uav"][k]["position"]) - [0.0, 0.0, d["uav"][k]["attach_offset"]]
            e = p0 + sign * 0.5 * lb * u
            assert np.linalg.norm(a - e) == pytest.approx(lc, abs=1e-9)
            assert (a - p0) @ u == pytest.approx(sign * 2.0, abs=1e-9)  # d = 4 m, mid-band [3, 5]
            assert d["uav"][k]["yaw"] == pytest.approx(math.atan2(v0[1], v0[0]), abs=1e-12)


def test_path_start_puts_the_robots_on_their_path():
    """The paper's circle: robots at (9, ±1) heading +y (paper.toml); a line and a curve: both
    control points on the path's tangent at its start, l_B apart, robot 1 ahead."""
    c = cp.from_dict({"base": "paper", "derive": {"ugv.initial_poses": "path_start"}})
    assert c.variants[0].text == cp.from_dict({"base": "paper"}).variants[0].text
    for path in ({"kind": "line", "start": [3.0, -2.0], "heading": 2.0},
                 {"kind": "expr", "x": "s", "y": "3*sin(s/5)", "s_range": [-4.0, 40.0]},
                 {"kind": "circle", "radius": 11.0, "start_angle": 1.0, "direction": "cw"}):
        d = _docs(cp.from_dict({"base": "paper", "set": {"ugv.path": path},
                                "derive": {"ugv.initial_poses": {"path_start": {"spacing": 2.5}}}}))[0]
        pp = PlanarPath(PlanarPathParams(**d["ugv"]["path"]))
        s0 = path.get("s_range", [0.0])[0]
        P, th = pp.point(s0), pp.tangent(s0)
        (x1, y1, h1), (x2, y2, h2) = d["ugv"]["initial_poses"]
        assert h1 == h2 == pytest.approx(th)
        assert math.dist((x1, y1), (x2, y2)) == pytest.approx(2.5)
        assert np.allclose([(x1 + x2) / 2, (y1 + y2) / 2], P)
        assert (x1 - x2) * math.cos(th) + (y1 - y2) * math.sin(th) == pytest.approx(2.5)  # 1 ahead


def test_mission_bound_adds_navigation_rendezvous_descent_landing_and_settling():
    args = {"periods": 1.0, "rendezvous_speed": 0.5, "descent_rate": 0.25, "landing": 30.0, "settled": 10.0}
    c = cp.from_dict({"base": "paper", "set": {"controller.trajectory.period": 80.0,
                                               "ugv.path": {"kind": "line", "start": [0.0, 0.0], "heading": 0.0,
                                                            "speed": 0.5}},
                      "derive": {"run.duration": {"mission_bound": args}}})
    d = _docs(c)[0]
    ref = BarTrajectory(BarTrajectoryParams(**d["controller"]["trajectory"])).position(80.0)
    mid = np.array([40.0, 0.0])  # 80 s at 0.5 m/s along +x
    want = 80.0 + math.hypot(*(ref[:2] - mid)) / 0.5 + (ref[2] - 0.4) / 0.25 + 30.0 + 10.0
    assert d["run"]["duration"] == math.ceil(want) and c.variants[0].values["run.duration"] == math.ceil(want)
    # an expr path is followed along its arc: the unit-speed line written as an expression
    # in a parameter running at 1/3 of the arc length gives the same robots' position
    e = cd.robots_midpoint_at(PlanarPath(PlanarPathParams(kind="expr", x="3*s", y="0*s", speed=0.5,
                                                          s_range=[0.0, 100.0])), 80.0)
    assert e == pytest.approx([40.0, 0.0], abs=1e-9)


def test_trajectory_end_is_a_number_of_the_drawn_periods():
    c = cp.from_dict({"base": "paper", "samples": 5, "seed": 1,
                      "vary": {"controller.trajectory.period": {"uniform": [60.0, 100.0]}},
                      "derive": {"controller.trajectory.end": {"trajectory_end": {"periods": 1.5}}}})
    for v, d in zip(c.variants, _docs(c)):
        tr = d["controller"]["trajectory"]
        assert tr["end"] == pytest.approx(1.5 * tr["period"], rel=1e-15)
        assert v.values["controller.trajectory.end"] == tr["end"]


@pytest.mark.parametrize("derive, msg", [
    ({"uav.1.position": "formation_start"}, "formation_start sets 'uav', not 'uav.1.position'"),
    ({"run.duration": "nosuch"}, "unknown helper 'nosuch'"),
    ({"run.duration": {"mission_bound": {"descent": 0.2}}}, "mission_bound: Object contains unknown field `descent`"),
    ({"run.duration": {"mission_bound": {"descent_rate": -0.2}}}, "Expected `float` > 0.0"),
    ({"run.duration": 3}, "expected a helper name"),
])
def test_malformed_derive_entries_are_refused(derive, msg):
    with pytest.raises(cp.CampaignError) as e:
        cp.from_dict({"base": "paper", "derive": derive})
    assert msg in str(e.value)


def test_extends_and_the_samples_override(tmp_path):
    (tmp_path / "parent.toml").write_text('base = "paper"\nsamples = 10\nseed = 4\n[vary]\n'
                                          '"controller.k_v" = { uniform = [0.02, 0.04] }\n')
    (tmp_path / "child.toml").write_text('extends = "parent"\nbase = "paper-quad"\n')
    parent, child = cp.load(str(tmp_path / "parent.toml")), cp.load(str(tmp_path / "child.toml"))
    assert [v.values for v in parent.variants] == [v.values for v in child.variants]
    assert {tomllib.loads(v.text)["uav"]["1"]["model"] for v in child.variants} == {"quad"}
    first = cp.load(str(tmp_path / "parent.toml"), samples=3)
    assert [v.hash for v in first.variants] == [v.hash for v in parent.variants[:3]]
    with pytest.raises(cp.CampaignError, match="'samples': expected an integer >= 1"):
        cp.load(str(tmp_path / "parent.toml"), samples=0)


@pytest.fixture(scope="module")
def robustness():
    return {k: cp.load(f"robustness-{k}") for k in ("xcell", "quad")}


def test_robustness_campaigns_draw_the_issue_14_family(robustness):
    """200 variants each, every draw inside the family's stated bounds (issue 14 item 5); the quad
    campaign draws the same family as the X-Cell one."""
    x, q = robustness["xcell"], robustness["quad"]
    assert len(x.variants) == len(q.variants) == 200
    assert [v.values for v in x.variants] == [v.values for v in q.variants]
    kinds, paths, third = set(), set(), []
    for v in x.variants:
        d = tomllib.loads(v.text)
        seg = d["env"]["wind"]["segments"][0]
        assert 0.0 <= np.linalg.norm(seg["velocity"]) <= 8.0 and seg["start"] < seg["end"]
        assert d["env"]["turbulence"]["enabled"] and all(0.0 <= s <= 1.0 for s in d["env"]["turbulence"]["sigma"])
        tr = d["controller"]["trajectory"]
        kinds.add(tr["kind"])
        ref = BarTrajectory(BarTrajectoryParams(**tr))
        T = tr["period"]
        z_end = ref.position(T)[2] - d["ugv"]["platform_height"]
        assert 1.0 <= z_end <= 12.0  # the navigation ends 1-12 m above the platforms
        assert ref.position(0.0)[2] - d["ugv"]["platform_height"] > 10.0  # no switch at t = 0
        speed = max(np.linalg.norm(ref.evaluate(t)[1][:2]) for t in np.linspace(0.0, T, 200))
        assert speed < 1.15  # peak speed of the reference, m/s (the paper eight: 0.93)
        p = d["ugv"]["path"]
        paths.add(p["kind"])
        assert 0.3 <= p["speed"] <= 0.6 and d["ugv"]["model"] in ("mobilesim", "identified")
        if p["kind"] == "circle":
            assert 7.0 <= p["radius"] <= 12.0
        rho = d["controller"]["rho_schedule"]
        assert all(0.4 <= r <= 0.7 for _, r in rho)
        obs = d["env"]["obstacles"]
        assert len(obs) == 3 and obs[2]["kind"] == "reference" and 0.0 < obs[2]["time"] < T
        third.append(obs[2]["enabled"])
        assert tr["end"] == T  # one period of navigation, then the rendezvous
        assert d["run"]["duration"] > T + 40.0 and d["run"]["stop_after_settled"] == 10.0
    assert kinds == {"eight", "circle", "lissajous"} and paths == {"circle", "line", "expr"}
    assert 0.4 < np.mean(third) < 0.6  # a third obstacle in half of the variants


def test_report_reads_the_rows_of_a_campaign_still_running(tmp_path):
    """`barlift campaign report DIR` of a running (or killed) campaign: the rows appended to
    rows.jsonl so far (a torn last line ignored, rows of other variants left out), in order."""
    import json

    from barlift.bridges import campaign_report as crep

    meta = {"name": "c", "variants": [{"name": "a", "hash": "h1", "index": 0}, {"name": "b", "hash": "h2", "index": 1}],
            "success": {"ok": "completed"}, "columns": []}
    (tmp_path / "campaign.json").write_text(json.dumps(meta))
    rows = [{"variant": "b", "hash": "h2", "index": 1, "outcome": "completed", "success": True, "ok:ok": True},
            {"variant": "x", "hash": "other", "index": 5, "outcome": "completed", "success": True},
            {"variant": "a", "hash": "h1", "index": 0, "outcome": "incomplete", "success": False, "ok:ok": False}]
    (tmp_path / "rows.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows) + '{"variant": "tor')
    m, got = crep.load(tmp_path)
    assert [r["variant"] for r in got] == ["a", "b"]
    s = crep.summarize(m, got)
    assert s["success"]["k"] == 1 and s["success"]["n"] == 2
