"""The issue-14 CI campaign (``campaigns/robustness-ci.toml``): four hard members of the
robustness family — both vehicles x (a switch 12 m above the platforms after a rendezvous with
robots on a line the trajectory never comes near; a switch 1.5 m above robots on a crossing
circle, 8 m/s crosswind and 1 m/s Dryden through the landing, an obstacle on the path) — run
through embedded Ray on 2 CPUs; every variant must meet every criterion of the family.

MISSION TEST (``pytest -m mission``): whole missions, ~100–170 s of sim each (about a minute
of wall time on 2 free cores; the lead is told its measured duration).

The criteria can fail, and do: on the controller of main before issue 14 the family's
variants dragged the bar off the platforms onto the ground after touchdown, or never switched
(robots on a line); on the merged issue-14 controller of 2026-12-21 (rendezvous, floor, landing
guard) the bar never touches the ground or a robot, but in 8 m/s wind with σ = 1 m/s the
landing never touches down (the bar's x-y error wanders 0.1–2 m; held 1 m above the platforms
to the end): `completed` and `placement` fail. Hence the strict xfail below — the test runs,
and turns into a failure (XPASS) as soon as the controller meets the family's criteria, when
the mark must go. The test also checks that each criterion was scored on real data (a
navigation long enough for the d band, the collision measure and the contact counters present).
"""

from __future__ import annotations

import pytest

from barlift.deploy import campaign as cp
from barlift.deploy import campaign_run as cr

pytestmark = pytest.mark.mission


@pytest.fixture(scope="module")
def ray2():
    ray = cr.init_ray(num_cpus=2)
    yield ray
    ray.shutdown()


@pytest.mark.xfail(strict=True, reason="issue 14 open: the landing does not complete in 8 m/s wind with Dryden "
                   "sigma = 1 m/s (robustness-ci: every variant incomplete on the merged controller of 2026-12-21)")
def test_robustness_ci_campaign_every_hard_variant_succeeds(ray2, tmp_path):
    camp = cp.load("robustness-ci")
    assert len(camp.variants) == 4
    res = cr.run(camp, tmp_path / "out", record="failed")
    rows = res.rows
    assert len(rows) == 4
    for r in rows:
        assert r["outcome"] != "failed", f"{r['variant']}: {r['reason']}"
        nav = (r["stage_switch_time"] or 0.0)
        assert nav > 30.0, f"{r['variant']}: navigation of {nav} s: the d band would score nothing"
        for m in ("d_band_fraction", "V_max", "bar_ground_contacts", "bar_body_contacts", "final_bar_error_xy"):
            assert r.get(m) is not None, f"{r['variant']}: metric {m} missing: its criterion would score nothing"
    bad = [(r["variant"], camp.variants[r["index"]].values, r["outcome"], r["reason"],
            sorted(k[3:] for k in r if k.startswith("ok:") and not r[k]),
            {k: r.get(k) for k in ("final_bar_error_xy", "d_band_fraction", "V_max", "settled_time")})
           for r in rows if not r["success"]]
    assert not bad, "variants that fail the family's criteria:\n" + "\n".join(map(str, bad))
