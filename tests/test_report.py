"""Report metrics, table, figures and CLI on a synthetic recording with known answers.

The helper :func:`write_synthetic_recording` writes an MCAP file exactly as the recorder does
(mcap writer, zstd chunks, one channel per topic, json / jsonschema ``barlift.<Type>`` from
``json_schema``, data = JSON of ``msgspec.to_builtins(msg)``, log_time = publish_time =
round(t·1e9)) from analytic signals chosen so that every metric has a closed-form value:

- a rigid formation moving on a straight line, c(t) = C0 + VEL·t (bar centre), UAV i at
  c(t) + OFF[i]; the UAVs' state velocity is VEL at the 20 ms stamps where cmd_vel exists and
  VEL + (1, 1, 1) at the 10 ms stamps in between (only matching stamps may be compared); the
  command is VEL + CMD_BIAS[i], so the velocity RMS is |CMD_BIAS[i]|;
- a static obstacle 3 m from the bar's line, abeam at t = 30 s, and one moving with the
  formation at offset (3 + sin(2πt/8), 0, 1): point-line and closed-form minimum distances;
- d(t) = 4 + 1.5 sin(2πt/10) in navigation: fraction in [3, 5] = (2/π)·asin(2/3);
- V bumps sin² on (7, 12) s (peak 0.05) and (41, 49) s (peak 0.08 at 45 s);
- errors (x, y) = 0.01 (sin, cos)(2πt/3), z = 0.3 where V > 0 (RMS 0.01 outside,
  √(1e-4 + 0.09) inside); γ̃2 = 0.02 sin(2πt/7) (10 full periods in navigation: RMS 0.02/√2),
  with π added on every 5th sample (must be wrapped away); large errors after the switch
  (must not count);
- weight share s(t) = 0.5 + 0.08 t/45 before 45 s, 0.5 + 0.08 exp(−(t − 45)/5) after;
- stage switch at 70 s, touchdown 85 s, settled 88 s (event and stage 1 s later, the event's
  ``at`` field says 88 s as the supervisor's does), end 95 s with the bar 2 cm above the
  platforms and 5 cm (x-y) from the robots' midpoint.
"""

from __future__ import annotations

import json
import math
import struct

import msgspec
import numpy as np
import pytest
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from barlift.bridges import report
from barlift.bus import messages as M

DT = 0.02
T_END = 95.0
T_SWITCH, T_TOUCH, T_SETTLED = 70.0, 85.0, 88.0
H_R = 0.4
C0 = np.array([12.0, 0.0, 14.0])
VEL = np.array([-0.1, 0.05, (H_R + 0.02 - 14.0) / T_END])
OFF = {1: np.array([0.0, -2.0, 4.12]), 2: np.array([0.0, 2.0, 4.12])}
CMD_BIAS = {1: np.array([0.03, 0.04, 0.0]), 2: np.array([0.0, 0.0, 0.02])}
MID_OFFSET = np.array([0.03, 0.04])
W_HAT = np.array([0.05, 0.1, 0.0]) / np.hypot(0.05, 0.1)  # ⊥ VEL
P_STATIC = C0 + VEL * 30.0 + 3.0 * W_HAT
DYN_OFFSET = np.array([3.0, 0.0, 1.0])
V_BUMPS = ((7.0, 12.0, 0.05), (41.0, 49.0, 0.08))


def bar_center(t):
    return C0 + VEL * t


def V_of(t):
    for a, b, amp in V_BUMPS:
        if a < t < b:
            return amp * math.sin(math.pi * (t - a) / (b - a)) ** 2
    return 0.0


def share_of(t):
    return 0.5 + 0.08 * t / 45.0 if t < 45.0 else 0.5 + 0.08 * math.exp(-(t - 45.0) / 5.0)


def stage_of(t):
    if t < T_SWITCH:
        return "navigation"
    if t < T_TOUCH:
        return "landing"
    if t < T_SETTLED + 1.0:  # the supervisor detects "settled" after 1 s of contact
        return "touchdown"
    return "settled"


class _Rec:
    """The recorder's format, for the test (one channel per topic, schemas by type)."""

    def __init__(self, f):
        self.w = Writer(f, compression=CompressionType.ZSTD)
        self.w.start(profile="", library="barlift-test")
        self.schemas: dict[type, int] = {}
        self.channels: dict[str, int] = {}
        self.seq = 0

    def put(self, topic, msg, t=None):
        typ = type(msg)
        if typ not in self.schemas:
            self.schemas[typ] = self.w.register_schema(
                M.schema_name(typ), SchemaEncoding.JSONSchema, json.dumps(M.json_schema(typ)).encode())
        if topic not in self.channels:
            self.channels[topic] = self.w.register_channel(topic, MessageEncoding.JSON, self.schemas[typ])
        ns = round((getattr(msg, "t", 0.0) if t is None else t) * 1e9)  # run/meta: at t = 0
        self.seq += 1
        self.w.add_message(self.channels[topic], log_time=ns, publish_time=ns,
                           data=json.dumps(msgspec.to_builtins(msg)).encode(), sequence=self.seq)


def write_synthetic_recording(path, t_end=T_END, skip_topics=()):
    meta = dict(scenario="[controller]\nd_min = 3.0\nd_max = 5.0\n", seed=7, version="test", mode="lockstep",
                started="2026-01-01T00:00:00")
    with open(path, "wb") as f:
        r = _Rec(f)

        def put(topic, msg):
            if topic not in skip_topics:
                r.put(topic, msg)

        put("run/meta", M.RunMeta(**meta))
        r.w.add_metadata("run", {k: str(v) for k, v in meta.items()})
        n20 = int(round(t_end / DT))
        for k in range(2 * n20 + 1):  # UAV states every 10 ms
            t = k / 100.0
            c = bar_center(t)
            for i in (1, 2):
                vel = VEL if k % 2 == 0 else VEL + 1.0
                put(f"uav/{i}/state", M.UavState(t=t, k=k, position=(c + OFF[i]).tolist(), velocity=vel.tolist(),
                                                 quaternion=[1.0, 0.0, 0.0, 0.0], angular_velocity=[0.0, 0.0, 0.0],
                                                 yaw=0.0))
            if k % 2:
                continue
            kk = k // 2
            t = kk / 50.0
            for i in (1, 2):
                put(f"uav/{i}/cmd_vel", M.UavCmdVel(t=t, k=kk, velocity=(VEL + CMD_BIAS[i]).tolist(), yaw_rate=0.0))
            ends = [(c - [0, 1, 0]).tolist(), (c + [0, 1, 0]).tolist()]
            put("payload/state", M.PayloadState(
                t=t, k=kk, bar_ends=ends, bar_end_velocities=[VEL.tolist(), VEL.tolist()], bar_center=c.tolist(),
                bar_yaw=math.pi / 2, bar_pitch=0.0, alpha=0.0, alpha_dot=0.0,
                cable_force=[[0.0, 0.0, -20.0], [0.0, 0.0, -20.0]], contact_force=[0.0, 0.0],
                in_contact=[t >= T_SETTLED, t >= T_SETTLED]))
            if kk % 5 == 0:
                pts = [[(c + OFF[i] * s).tolist() for s in np.linspace(0.0, 1.0, 5)] for i in (1, 2)]
                put("payload/cables", M.PayloadCables(t=t, k=kk, points=pts))
            mid = c[:2] - MID_OFFSET
            for j, sgn in ((1, 1.0), (2, -1.0)):
                put(f"ugv/{j}/state", M.UgvState(t=t, k=kk, position=[float(mid[0]), float(mid[1] + sgn)], heading=0.0, speed=0.0,
                                                 yaw_rate=0.0, platform_height=H_R))
            dyn = c + DYN_OFFSET + [math.sin(2 * math.pi * t / 8.0), 0.0, 0.0]
            put("env/obstacles", M.EnvObstacles(t=t, k=kk, positions=[P_STATIC.tolist(), dyn.tolist()],
                                                velocities=[[0.0, 0.0, 0.0], VEL.tolist()]))
            put("env/wind", M.EnvWind(t=t, k=kk, velocity=[5.5 if 30.0 <= t <= 90.0 else 0.0, 0.0, 0.0]))
            st = stage_of(t)
            V = V_of(t)
            if st == "navigation":
                g2 = 0.02 * math.sin(2 * math.pi * t / 7.0) + (math.pi if kk % 5 == 0 else 0.0)
                err = M.ControllerErrors(d=0.0, gamma1=0.0, z=0.3 if V > 0 else 0.0,
                                         x=0.01 * math.sin(2 * math.pi * t / 3.0),
                                         y=0.01 * math.cos(2 * math.pi * t / 3.0), gamma2=g2, psi1=0.0, psi2=0.0)
                d = 4.0 + 1.5 * math.sin(2 * math.pi * t / 10.0)
            else:
                err = M.ControllerErrors(d=0.0, gamma1=0.0, z=1.0, x=1.0, y=1.0, gamma2=0.5, psi1=0.0, psi2=0.0,
                                         xm=0.01, ym=0.01, dm=0.0, gammam=0.0)
                d = 4.0
            s = share_of(t)
            ff = [20.0 * s, 20.0 * (1.0 - s)]
            fr = [x + 0.5 * math.sin(2 * math.pi * t / 0.5) for x in ff]
            put("controller/status", M.ControllerStatus(
                t=t, k=kk, stage=st, V=V, errors=err, d=d, gamma1=0.0, gamma2=math.pi / 2,
                rho=0.6 if t < 45.0 else 0.5, force_raw=fr, force_filtered=ff, reference=c.tolist()))
            if kk % 50 == 0:
                put("node/controller/status", M.NodeStatus(t=t, k=kk, node="controller", dropped=0))
        # settled: stamped one settle second after the time it reports in its `at` field
        events = ((T_SWITCH, "stage_switch", f"navigation -> landing at t={T_SWITCH:.3f} s (d_r=9.9 m, V=0)", None),
                  (T_TOUCH, "touchdown", "", None),
                  (T_SETTLED + 1.0, "settled", "both bar ends in contact", T_SETTLED),
                  (t_end, "stop", "", None))
        for t, kind, detail, at in events:
            if t <= t_end:
                put("run/events", M.RunEvent(t=t, k=int(round(t / DT)), kind=kind, detail=detail, node="controller",
                                             at=at))
        r.w.finish()
    return path


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    return write_synthetic_recording(tmp_path_factory.mktemp("rec") / "synth.mcap")


@pytest.fixture(scope="module")
def mets(synth):
    return report.compute_metrics(synth)


def test_event_times(mets):
    assert mets["stage_switch_time"] == pytest.approx(T_SWITCH, abs=1e-9)
    assert mets["touchdown_time"] == pytest.approx(T_TOUCH, abs=1e-9)
    assert mets["settled_time"] == pytest.approx(T_SETTLED, abs=1e-9)
    assert mets["rho_change_time"] == pytest.approx(45.0, abs=1e-9)
    # V > 0 strictly inside (7, 12): first sample one step after 7 s
    assert mets["first_avoidance_time"] == pytest.approx(7.0 + DT, abs=1e-9)
    assert mets["final_stage"] == "settled"
    assert mets["duration"] == pytest.approx(T_END)


def test_final_bar_error(mets):
    assert mets["final_bar_error_xy"] == pytest.approx(float(np.hypot(*MID_OFFSET)), abs=1e-9)
    assert mets["final_bar_error_z"] == pytest.approx(0.02, abs=1e-9)
    assert mets["landing_height"] == pytest.approx(H_R)


def test_distance_band(mets):
    # |1.5 sin φ| <= 1 for a fraction (2/π)·asin(2/3) of each period; 7 periods, 4 band crossings
    # each, a crossing misattributes at most one 20 ms sample out of 3500
    expected = 2.0 / math.pi * math.asin(2.0 / 3.0)
    assert mets["d_band"] == [3.0, 5.0]
    assert mets["d_band_fraction"] == pytest.approx(expected, abs=28 * DT / T_SWITCH)
    assert mets["d_nav_min"] == pytest.approx(2.5, abs=1e-6)
    assert mets["d_nav_max"] == pytest.approx(5.5, abs=1e-6)


def test_collision_measure_and_windows(mets):
    assert mets["V_max"] == pytest.approx(0.08, abs=1e-12)
    assert mets["V_max_time"] == pytest.approx(45.0, abs=1e-9)
    win = mets["avoidance_windows"]
    assert len(win) == 2
    for (a, b), (a0, b0, _) in zip(win, V_BUMPS):
        assert a == pytest.approx(a0, abs=DT + 1e-9) and b == pytest.approx(b0, abs=DT + 1e-9)


def test_tracking_rms(mets):
    assert mets["bar_rms_outside"] == pytest.approx(0.01, abs=1e-12)
    assert mets["bar_rms_inside"] == pytest.approx(math.sqrt(1e-4 + 0.09), abs=1e-12)
    # 10 full periods of 350 samples: Σ sin² = N/2 exactly; the +π samples wrap back
    assert mets["bar_yaw_rms"] == pytest.approx(0.02 / math.sqrt(2.0), abs=1e-12)


def test_weight_share(mets):
    # linear before 45 s: the mean of symmetric samples is the midpoint value
    assert mets["weight_share_40_45"] == pytest.approx(0.5 + 0.08 * 42.5 / 45.0, abs=1e-12)
    # exponential: the sample mean differs from the integral mean by <= max|f|·dt/L ≈ 1.5e-7
    integral = 0.5 + 0.08 * (5.0 / 10.0) * (math.exp(-7.0) - math.exp(-9.0))
    assert mets["weight_share_80_90"] == pytest.approx(integral, abs=1e-6)
    assert mets["rho_80_90"] == pytest.approx(0.5)


def test_velocity_tracking_at_matching_stamps(mets):
    # only the 20 ms stamps are compared (the 10 ms ones in between carry a 1 m/s trap)
    for i in (1, 2):
        assert mets[f"vel_rms_uav{i}"] == pytest.approx(float(np.linalg.norm(CMD_BIAS[i])), abs=1e-12)
        assert mets[f"vel_rms_uav{i}_samples"] == int(round(T_END / DT)) + 1


def _point_line(p, q0):
    r = p - q0
    ts = r @ VEL / (VEL @ VEL)
    assert 0.0 < ts < T_END
    return float(np.linalg.norm(r - ts * VEL)), ts


def test_min_distances(mets):
    assert mets["obstacles"] == 2
    # static obstacle: point-line distance, closest approach between samples adds <= (|v|·dt/2)²/(2d)
    assert mets["min_dist_bar_obs1"] == pytest.approx(3.0, abs=1e-6)
    assert mets["min_dist_bar_obs1_t"] == pytest.approx(30.0, abs=1e-9)
    for i in (1, 2):
        dist, ts = _point_line(P_STATIC, C0 + OFF[i])
        assert mets[f"min_dist_uav{i}_obs1"] == pytest.approx(dist, abs=1e-5)
        assert mets[f"min_dist_uav{i}_obs1_t"] == pytest.approx(ts, abs=DT)
    # moving obstacle at c + (3 + sin, 0, 1): nearest when sin = −1 (sampled exactly at 6 + 8n s)
    assert mets["min_dist_bar_obs2"] == pytest.approx(math.sqrt(5.0), abs=1e-9)
    for i in (1, 2):
        rel = DYN_OFFSET - OFF[i]
        assert mets[f"min_dist_uav{i}_obs2"] == pytest.approx(math.sqrt(2.0**2 + rel[1] ** 2 + rel[2] ** 2), abs=1e-9)


def test_wind_window(mets):
    assert mets["wind_window"] == pytest.approx([30.0, 90.0])


def test_table_lists_every_metric_next_to_paper(mets):
    txt = report.format_table(mets)
    lines = txt.splitlines()
    assert lines[1].split("|")[0].strip() == "metric"
    for needle in ("134.1 s", "167.2 s", "switch to landing", "70.0", "88.0", "UAV 1", "UAV 2",
                   "bar – obstacle 2", "uav1 – obstacle 1", "7.02–11.98"):
        assert needle in txt, needle
    # every data row has three columns
    assert all(line.count(" | ") == 2 for line in lines[3:])


def test_cli_json_and_figures(synth, mets, tmp_path, capsys):
    out = tmp_path / "rep"
    assert report.main([str(synth), "--json", "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(json.dumps(mets))
    files = sorted(out.glob("fig*.png"))
    assert [f.name for f in files] == ["fig4_trajectories.png", "fig5_forces.png", "fig6_task_errors.png",
                                       "fig7_velocities.png"]
    for f in files:
        data = f.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        w, h = struct.unpack(">II", data[16:24])
        assert 600 <= w <= 3000 and 400 <= h <= 3000, (f.name, w, h)
        assert len(data) > 20_000, f.name
    assert json.loads((out / "metrics.json").read_text()) == printed
    assert "134.1 s" in (out / "metrics.txt").read_text()


def test_cli_table(synth, capsys):
    assert report.main([str(synth), "--no-figures"]) == 0
    assert "switch to landing" in capsys.readouterr().out


def test_has_mission(synth, tmp_path):
    assert report.has_mission(synth)
    p = write_synthetic_recording(tmp_path / "partial.mcap", t_end=0.5, skip_topics=("payload/state",))
    assert not report.has_mission(p)
    assert not report.has_mission(tmp_path / "missing.mcap")
    (tmp_path / "text.mcap").write_text("no")
    assert not report.has_mission(tmp_path / "text.mcap")


def test_missing_file(tmp_path, capsys):
    with pytest.raises(report.ReportError, match="not found"):
        report.compute_metrics(tmp_path / "nope.mcap")
    assert report.main([str(tmp_path / "nope.mcap"), "--no-figures"]) == 2
    assert "not found" in capsys.readouterr().err


def test_not_mcap(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_text("hello, not an mcap file\n")
    with pytest.raises(report.ReportError, match="not an MCAP file"):
        report.compute_metrics(p)


def test_truncated_mcap(synth, tmp_path):
    data = synth.read_bytes()
    # killed run: no summary; every complete chunk is still reported
    p = tmp_path / "half.mcap"
    p.write_bytes(data[: len(data) // 2])
    m = report.compute_metrics(p)
    assert m["truncated"] is True
    assert 12.0 < m["duration"] < T_END
    assert m["first_avoidance_time"] == pytest.approx(7.0 + DT, abs=1e-9)
    assert m["vel_rms_uav1"] == pytest.approx(0.05, abs=1e-12)
    # nothing complete: a clear error
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[:3000])
    with pytest.raises(report.ReportError, match="cannot read|lacks topics"):
        report.compute_metrics(p)


def test_missing_topics_are_named(tmp_path):
    p = write_synthetic_recording(tmp_path / "short.mcap", t_end=1.0,
                                  skip_topics=("env/obstacles", "uav/2/cmd_vel"))
    with pytest.raises(report.ReportError) as e:
        report.compute_metrics(p)
    assert "env/obstacles" in str(e.value) and "uav/2/cmd_vel" in str(e.value)
    assert "payload/state" not in str(e.value).split("(required")[0]


def test_short_run_reports_not_reached(tmp_path):
    p = write_synthetic_recording(tmp_path / "short.mcap", t_end=20.0)
    m = report.compute_metrics(p)
    assert m["stage_switch_time"] is None and m["settled_time"] is None
    assert m["weight_share_40_45"] is None
    assert "not reached" in report.format_table(m)
    assert m["avoidance_windows"] == [pytest.approx([7.0 + DT, 12.0 - DT])]


def _collect(path, chunk):
    """A Collector fed from the file in file order, as the recorder feeds its own."""
    from mcap.reader import make_reader

    col = report.Collector(path, chunk=chunk)
    with open(path, "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
        col.topics |= topics
        f.seek(0)
        for _schema, channel, message in make_reader(f).iter_messages(topics=sorted(t for t in topics if col.wants(t))):
            col.take(channel.topic, message.log_time, message.data)
    return col.recording()


def _same(x, y, where=""):
    if isinstance(x, dict):
        assert set(x) == set(y), where
        for k in x:
            _same(x[k], y[k], f"{where}.{k}")
    elif isinstance(x, np.ndarray):
        assert x.dtype == y.dtype and x.shape == y.shape, where
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), where
    else:
        assert x == y, where


@pytest.mark.parametrize("chunk", [1, 7, 1000])
def test_collector_in_chunks_gives_the_whole_series(synth, chunk):
    """The recorder's collector converts each series every ``chunk`` messages during the run;
    joined, the pieces are the arrays (values, dtypes, shapes) and metrics of the whole series."""
    whole, pieces = _collect(synth, None), _collect(synth, chunk)
    for attr in ("uav", "cmd", "ugv", "payload", "status", "obstacles", "wind", "events", "meta", "outcome", "topics"):
        _same(getattr(whole, attr), getattr(pieces, attr), attr)
    assert report.outcome_metrics(report.metrics_of(pieces)) == report.outcome_metrics(report.metrics_of(whole))
