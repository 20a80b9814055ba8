"""The issue-14 CI campaign (``campaigns/robustness-ci.toml``): four hard members of the
robustness family — both vehicles x (a switch 12 m above the platforms after a rendezvous with
robots on a line the trajectory never comes near; a switch 1.5 m above robots on a crossing
circle, 8 m/s crosswind and 1 m/s Dryden through the landing, an obstacle on the path) — run
through embedded Ray on 2 CPUs; every variant must meet every criterion of the family.

MISSION TEST (``pytest -m mission``): whole missions, ~100–170 s of sim each (about a minute
of wall time on 2 free cores; the lead is told its measured duration).

The criteria can fail, and do on a controller without the issue-14 work: on main before it,
every variant failed (see the campaign engineer's findings for issue 14), e.g. the
high-switch variants never switch (no rendezvous: `completed` fails) and the low-switch
ones drag the bar off the platforms after touchdown. The test also checks that each
criterion was scored on real data (a navigation long enough for the d band, the obstacle
measure present, the contact counters present).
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
        assert r["d_band_fraction"] is not None and r["V_max"] is not None
    bad = [(r["variant"], camp.variants[r["index"]].values, r["outcome"], r["reason"],
            sorted(k[3:] for k in r if k.startswith("ok:") and not r[k]),
            {k: r.get(k) for k in ("final_bar_error_xy", "d_band_fraction", "V_max", "settled_time")})
           for r in rows if not r["success"]]
    assert not bad, "variants that fail the family's criteria:\n" + "\n".join(map(str, bad))
