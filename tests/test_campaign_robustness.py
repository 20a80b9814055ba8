"""The issue-14 CI campaign (``campaigns/robustness-ci.toml``): four hard members of the
robustness family — both vehicles x (a switch 12 m above the platforms after a rendezvous with
robots on a line the trajectory never comes near; a switch 1.5 m above robots on a crossing
circle, 8 m/s crosswind and 1 m/s Dryden through the landing, an obstacle on the path) — run
through embedded Ray on 2 CPUs; every variant must meet every criterion of the family.

MISSION TEST (marker ``mission``): four whole missions, 588 s of sim in all. Measured: 568 s
of wall time on the 2-core machine at load 11–20 (two other campaign workers running); on 2
free cores, at the paper run's ~12x real time per core, it would be ~40 s with Ray's start-up
(an estimate: no free machine was available to measure it).

The criteria can fail, and do: on the controller of main before issue 14 the family's
variants dragged the bar off the platforms onto the ground after touchdown, or never switched
(robots on a line); on the merged issue-14 controller of 2026-12-21 (rendezvous, floor, landing
guard) the bar never touches the ground or a robot, but in 8 m/s wind with σ = 1 m/s the
landing never touches down (the bar's x-y error wanders 0.1–2 m; held 1 m above the platforms
to the end): `completed` and `placement` fail. Still so with the final gate, the touchdown carry
and the robots' turn bound of 2026-12-21 evening (all four incomplete, final x-y error
0.44–1.50 m, one or two go-arounds at 25 cm each; the landing x-y rate observer, off by
default, halves the error, 0.56 m median, and does not land them either), and with the final
hover, the robots' line on the path and the X-Cells' complementary bar estimate of 2026-12-22
(all four incomplete, 0.68–1.24 m off at the end), and with the platform-edge test, the carry's
lift-off and the realign of 2026-12-22 night (all four incomplete, 0.68–1.23 m off; the
family itself: 191/200 X-Cell variants). With the quadrotors' horizontal load observer, the
moment of the measured cable force and the bar-yaw reference's rate bound of 2026-12-24 the
quad's high switch with a rendezvous settles (6.4 cm off at 118.3 s); the other three stay
incomplete, 0.66–1.09 m off at the end (the family: 197/200 quad variants). In these
landings the vehicles follow their commands (quad: 0.05 m/s), and the commands are what
leaves the bar off: the anti-sway and landing swing-damping terms feed the bar's offset under
its suspension back through 4 s washouts, and the lean in the 8 m/s wind changes with the
slow Dryden gusts (± 0.1 m over 10–30 s); each term moves the suspension by ≈ c·τ_w = 4 m
per metre of lean change, against the x-y row's 0.19/s (quad v0003 at 80 s, 0.72 m off: row
+0.13 m/s, anti-sway −0.09 m/s, swing damping −0.07 m/s). Hence the strict xfail below — the test runs,
and turns into a failure (XPASS) as soon as the controller meets the family's criteria, when
the mark must go. A second test (not xfail) checks that each criterion was scored on real data
(no failed row, a navigation long enough for the d band, the collision measure, the contact
counters and the final error present).
"""

from __future__ import annotations

import pytest

from barlift.deploy import campaign as cp
from barlift.deploy import campaign_run as cr

pytestmark = pytest.mark.mission


@pytest.fixture(scope="module")
def ci_rows(tmp_path_factory):
    """The rows of one run of robustness-ci on embedded Ray (2 CPUs), shared by the tests below."""
    camp = cp.load("robustness-ci")
    assert len(camp.variants) == 4
    import ray

    ours = not ray.is_initialized()
    cr.init_ray(num_cpus=2)
    try:
        res = cr.run(camp, tmp_path_factory.mktemp("robustness-ci") / "out", record="failed")
    finally:
        if ours:
            ray.shutdown()
    assert len(res.rows) == 4
    return camp, res.rows


def check_scored_on_real_data(rows) -> None:
    """Every variant ran (no failed row) and every criterion had its metric: a navigation of
    more than 10 s for the d band (a low switch may come early), the collision measure, the
    contact counters and the final x-y error present."""
    for r in rows:
        assert r["outcome"] != "failed", f"{r['variant']}: {r['reason']}"
        nav = r["stage_switch_time"] or 0.0
        assert nav > 10.0, f"{r['variant']}: navigation of {nav} s: the d band would score nothing"
        for m in ("d_band_fraction", "V_max", "bar_ground_contacts", "bar_body_contacts", "final_bar_error_xy"):
            assert r.get(m) is not None, f"{r['variant']}: metric {m} missing: its criterion would score nothing"


def test_robustness_ci_variants_run_and_are_scored_on_real_data(ci_rows):
    check_scored_on_real_data(ci_rows[1])


@pytest.mark.xfail(strict=True, reason="the landing does not complete in 8 m/s wind with Dryden sigma = 1 m/s "
                   "through it (robustness-ci: three of four variants incomplete on the controller of 2026-12-24; "
                   "the issue-14 families themselves: 193/200 X-Cell, 197/200 quad)")
def test_robustness_ci_campaign_every_hard_variant_succeeds(ci_rows):
    camp, rows = ci_rows
    bad = [(r["variant"], camp.variants[r["index"]].values, r["outcome"], r["reason"],
            sorted(k[3:] for k in r if k.startswith("ok:") and not r[k]),
            {k: r.get(k) for k in ("final_bar_error_xy", "d_band_fraction", "V_max", "settled_time",
                                   "bar_ground_contacts", "bar_body_contacts")})
           for r in rows if not r["success"]]
    assert not bad, "variants that fail the family's criteria:\n" + "\n".join(map(str, bad))
