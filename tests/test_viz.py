"""Foxglove builders and the viz node: every message validates against the official JSON
Schemas vendored in barlift/bridges/schemas (npm @foxglove/schemas 2.1.0), and the geometry
is what was asked for (poses, sizes, orientations)."""

from __future__ import annotations

import json
import math

import jsonschema
import numpy as np
import pytest

from barlift.bridges import viz
from barlift.bus import messages as M
from barlift.sims.frames import euler_to_quat, quat_to_matrix

SCENE = jsonschema.Draft202012Validator(M.foxglove_schema("foxglove.SceneUpdate"))
TF = jsonschema.Draft202012Validator(M.foxglove_schema("foxglove.FrameTransform"))


def _valid_scene(msg):
    SCENE.validate(msg)
    json.dumps(msg, allow_nan=False)  # plain JSON, no NaN/inf
    return {e["id"]: e for e in msg["entities"]}


def _valid_tfs(tfs):
    assert isinstance(tfs, list) and tfs
    for f in tfs:
        TF.validate(f)
        json.dumps(f, allow_nan=False)
    return {f["child_frame_id"]: f for f in tfs}


def _R(q):  # Foxglove {x, y, z, w} -> rotation matrix
    return quat_to_matrix(np.array([q["w"], q["x"], q["y"], q["z"]]))


def _v(d):
    return np.array([d["x"], d["y"], d["z"]])


def test_schemas_are_the_vendored_official_ones():
    assert M.FOXGLOVE_TOPICS == {"viz/scene": "foxglove.SceneUpdate", "viz/tf": "foxglove.FrameTransform"}
    for topic, name in M.FOXGLOVE_TOPICS.items():
        s = M.foxglove_schema(name)
        assert s["title"] == name, topic
        assert "$ref" not in json.dumps(s)  # self-contained
    with pytest.raises(KeyError, match="foxglove.Nope"):
        M.foxglove_schema("foxglove.Nope")


def test_schema_requires_every_field():
    bad = {"deletions": [], "entities": [{"id": "x", "frame_id": "world"}]}
    with pytest.raises(jsonschema.ValidationError):
        SCENE.validate(bad)


def test_timestamp_matches_recorder_stamp():
    assert viz.timestamp(1.5) == {"sec": 1, "nsec": 500_000_000}
    for t in (0.0, 0.1 * 3, 134.1, 199.99):
        ts = viz.timestamp(t)
        assert ts["sec"] * 10**9 + ts["nsec"] == round(t * 1e9)


def test_scene_update_geometry():
    q1 = euler_to_quat(0.1, -0.2, 0.7).tolist()
    e1, e2 = [11.0, -1.0, 14.0], [12.0, 0.5, 14.5]
    cables = [[[12.0, -2.0, 17.8], [11.5, -1.5, 16.0], e1], [[12.0, 2.0, 17.8], e2]]
    msg = viz.scene_update(3.25, [([12.0, -2.0, 18.0], q1), ([12.0, 2.0, 18.0], [1.0, 0.0, 0.0, 0.0])], cables,
                           (e1, e2), {1: ([9.0, 1.0], 0.5, 0.4), 2: ([9.0, -1.0], 0.5, 0.4)},
                           [[0.0, 0.0, 10.0], [12.0, -5.0, 14.0]], [[12, 0, 14], [11.9, -1.0, 13.9], [11.6, -2, 13.8]],
                           status="navigation", trail=[[12, 0, 14], [11.9, -1, 14]])
    ents = _valid_scene(msg)
    assert set(ents) == {"uav1", "uav2", "cables", "bar", "ugv1", "ugv2", "obstacles", "reference", "trail", "status"}
    for e in ents.values():
        assert e["timestamp"] == {"sec": 3, "nsec": 250_000_000} and e["frame_id"] == "world"
    # UAV 1: cube at its position with its attitude ([w,x,y,z] -> {x,y,z,w})
    c = ents["uav1"]["cubes"][0]
    assert np.allclose(_v(c["pose"]["position"]), [12.0, -2.0, 18.0])
    o = c["pose"]["orientation"]
    assert np.allclose([o["w"], o["x"], o["y"], o["z"]], q1)
    # rotor disc above the body along the body z axis
    rotor = ents["uav1"]["cylinders"][0]
    up = _v(rotor["pose"]["position"]) - [12.0, -2.0, 18.0]
    # positions are rounded to 0.1 mm: direction of a 0.25 m offset good to ~1e-3
    assert np.allclose(up / np.linalg.norm(up), quat_to_matrix(np.array(q1))[:, 2], atol=1e-3)
    # cables: one strip per polyline, same points
    lines = ents["cables"]["lines"]
    assert [ln["type"] for ln in lines] == [0, 0]
    assert np.allclose([_v(p) for p in lines[0]["points"]], cables[0])
    # bar: a cylinder centred between the ends, local z along end1 -> end2, height = length
    cyl = ents["bar"]["cylinders"][0]
    d = np.subtract(e2, e1)
    assert np.allclose(_v(cyl["pose"]["position"]), np.add(e1, e2) / 2)
    assert cyl["size"]["z"] == pytest.approx(np.linalg.norm(d), abs=1e-4)
    assert np.allclose(_R(cyl["pose"]["orientation"])[:, 2], d / np.linalg.norm(d))
    # robots: platform top at the platform height, turned by the heading
    body, plat = ents["ugv1"]["cubes"]
    assert _v(plat["pose"]["position"])[2] + plat["size"]["z"] / 2 == pytest.approx(0.4)
    assert body["pose"]["position"]["z"] - body["size"]["z"] / 2 == pytest.approx(0.0)
    assert np.allclose(_R(plat["pose"]["orientation"])[:, 0], [math.cos(0.5), math.sin(0.5), 0.0])
    assert len(ents["obstacles"]["spheres"]) == 2
    assert len(ents["reference"]["lines"][0]["points"]) == 3


def test_scene_update_empty_and_nonfinite():
    ents = _valid_scene(viz.scene_update(0.0))
    assert ents["cables"]["lines"] == [] and ents["reference"]["lines"] == []
    ents = _valid_scene(viz.scene_update(1.0, [([float("nan"), 0.0, 1.0], [0.0, 0.0, 0.0, 0.0])]))
    o = ents["uav1"]["cubes"][0]["pose"]["orientation"]
    assert (o["x"], o["y"], o["z"], o["w"]) == (0.0, 0.0, 0.0, 1.0)


def test_frame_transforms():
    q = euler_to_quat(0.0, 0.3, -1.2).tolist()
    e1, e2 = [1.0, 0.0, 5.0], [1.0, 2.0, 5.5]
    tfs = _valid_tfs(viz.frame_transforms(2.0, {1: ([1, 2, 3], q), 2: ([4, 5, 6], [1, 0, 0, 0])}, (e1, e2),
                                          [([9.0, 0.0], 1.0, 0.4)]))
    assert list(tfs) == ["uav1", "uav2", "bar", "ugv1"]
    assert all(f["parent_frame_id"] == "world" for f in tfs.values())
    r = tfs["uav1"]["rotation"]
    assert np.allclose([r["w"], r["x"], r["y"], r["z"]], q)
    assert np.allclose(_v(tfs["uav1"]["translation"]), [1, 2, 3])
    d = np.subtract(e2, e1)
    assert np.allclose(_R(tfs["bar"]["rotation"])[:, 0], d / np.linalg.norm(d))
    assert np.allclose(_v(tfs["bar"]["translation"]), np.add(e1, e2) / 2)
    assert np.allclose(_v(tfs["ugv1"]["translation"]), [9.0, 0.0, 0.4])
    assert np.allclose(_R(tfs["ugv1"]["rotation"])[:, 0], [math.cos(1.0), math.sin(1.0), 0.0])


# ---------------------------------------------------------------------------------------------
def _inputs(t, k):
    def uav(i, y):
        return M.UavState(t=t, k=k, position=[12.0 - 0.1 * t, y, 18.0], velocity=[-0.1, 0.0, 0.0],
                          quaternion=euler_to_quat(0.0, 0.0, 0.3).tolist(), angular_velocity=[0.0, 0.0, 0.0], yaw=0.3)

    ends = [[12.0 - 0.1 * t, -1.0, 14.0], [12.0 - 0.1 * t, 1.0, 14.0]]
    err = M.ControllerErrors(d=0.0, gamma1=0.0, z=0.0, x=0.0, y=0.0, gamma2=0.0, psi1=0.0, psi2=0.0)
    return {
        "uav/1/state": uav(1, -2.0),
        "uav/2/state": uav(2, 2.0),
        "payload/state": M.PayloadState(t=t, k=k, bar_ends=ends, bar_end_velocities=[[0.0] * 3] * 2,
                                        bar_center=[12.0 - 0.1 * t, 0.0, 14.0], bar_yaw=math.pi / 2, bar_pitch=0.0,
                                        alpha=0.0, alpha_dot=0.0, cable_force=[[0.0] * 3] * 2,
                                        contact_force=[0.0, 0.0], in_contact=[False, False]),
        "payload/cables": M.PayloadCables(t=t, k=k, points=[[[12.0, -2.0, 17.75], ends[0]], [[12.0, 2.0, 17.75], ends[1]]]),
        "ugv/1/state": M.UgvState(t=t, k=k, position=[9.0, 1.0], heading=math.pi / 2, speed=0.5, yaw_rate=0.0,
                                  platform_height=0.4),
        "ugv/2/state": M.UgvState(t=t, k=k, position=[9.0, -1.0], heading=math.pi / 2, speed=0.5, yaw_rate=0.0,
                                  platform_height=0.4),
        "env/obstacles": M.EnvObstacles(t=t, k=k, positions=[[0.0, 0.0, 10.0], [12.0, -5.0, 14.0]],
                                        velocities=[[0.0] * 3, [0.0] * 3]),
        "controller/status": M.ControllerStatus(t=t, k=k, stage="navigation", V=0.0, errors=err, d=4.0, gamma1=0.0,
                                                gamma2=math.pi / 2, rho=0.6, force_raw=[10.0, 10.0],
                                                force_filtered=[10.0, 10.0], reference=[12.0 - 0.1 * t, 0.0, 14.0]),
    }


def test_viz_node_ports():
    n = viz.VizNode("viz", None, {})
    assert n.kind == "viz" and n.default_period == 0.1
    assert n.outputs == {"viz/scene": dict, "viz/tf": dict}
    assert set(n.inputs) == {"uav/1/state", "uav/2/state", "payload/state", "payload/cables", "ugv/1/state",
                             "ugv/2/state", "env/obstacles", "controller/status"}
    with pytest.raises(ValueError, match="trail_period"):
        viz.VizNode("viz", None, {"trail_period": 0})


def test_viz_node_initial_from_scenario():
    from barlift.deploy.scenario import from_dict

    sc = from_dict({"uav": {"1": {"position": [12.0, -2.0, 18.1], "yaw": 1.0}, "2": {"position": [12.0, 2.0, 18.1]}}})
    n = viz.VizNode("viz", sc, {})
    out = n.initial()
    ents = _valid_scene(out["viz/scene"])
    assert np.allclose(_v(ents["uav1"]["cubes"][0]["pose"]["position"]), [12.0, -2.0, 18.1])
    assert set(_valid_tfs(out["viz/tf"])) == {"uav1", "uav2"}
    # without a scenario: an empty but valid scene
    out = viz.VizNode("viz", None, {}).initial()
    SCENE.validate(out["viz/scene"])
    assert out["viz/tf"] == []


def test_viz_node_steps():
    n = viz.VizNode("viz", None, {"trail_period": 0.5})
    n.t_out, n.k_out = 0.0, 0
    n.initial()
    # nothing has arrived yet: every input None
    n.t_out, n.k_out = 0.1, 1
    out = n.step(0.0, 0.1, dict.fromkeys(n.inputs))
    _valid_scene(out["viz/scene"])
    assert out["viz/tf"] == []
    for k in range(2, 22):
        t = k * 0.1
        n.t_out, n.k_out = t, k
        out = n.step(t - 0.1, 0.1, _inputs(round(t - 0.1, 9), k - 1))
        ents = _valid_scene(out["viz/scene"])
        tfs = _valid_tfs(out["viz/tf"])
        assert ents["uav1"]["timestamp"] == viz.timestamp(t)
        assert set(tfs) == {"uav1", "uav2", "bar", "ugv1", "ugv2"}
        assert np.allclose(_v(tfs["uav1"]["translation"]), [12.0 - 0.1 * (t - 0.1), -2.0, 18.0])
        assert len(ents["cables"]["lines"]) == 2
        assert len(ents["obstacles"]["spheres"]) == 2
        assert "navigation" in ents["status"]["texts"][0]["text"]
    # reference trail: one point per 0.5 s from the first step (0.1 s, all inputs None, nothing
    # stored) -> stored at 0.6, 1.1, 1.6, 2.1 s
    # plus the current reference
    assert len(ents["reference"]["lines"][0]["points"]) == 4 + 1
    assert len(ents["trail"]["lines"][0]["points"]) == 4


def test_viz_node_trail_is_bounded():
    n = viz.VizNode("viz", None, {"trail_period": 0.1, "trail_max": 5})
    for k in range(1, 30):
        n.t_out, n.k_out = k * 0.1, k
        out = n.step((k - 1) * 0.1, 0.1, _inputs((k - 1) * 0.1, k - 1))
    ents = _valid_scene(out["viz/scene"])
    assert len(ents["trail"]["lines"][0]["points"]) == 5
    assert len(ents["reference"]["lines"][0]["points"]) == 6


def test_fast_paths_equal_their_definitions():
    """The builders' float paths give the numbers of the numpy definitions: the rotor offset
    (``quat_to_matrix(q) @ v``, through the ``nb_*`` frame functions: bit for bit on x86-64
    OpenBLAS, to rounding elsewhere), the yaw/bar quaternions (``euler_to_quat``, bit for bit),
    the point conversions (numeric polylines rounded as ``np.round``, points given as dicts
    kept, others as ``_vec3``) and the None filter (no ``==``: points may be arrays)."""
    rng = np.random.default_rng(5)
    eps = np.finfo(float).eps
    for _ in range(2000):
        q = rng.normal(size=4) * rng.uniform(0.1, 3.0)
        v = rng.normal(size=3) * rng.uniform(0.01, 5.0)
        ref = quat_to_matrix(viz._unit_q(q)) @ v
        np.testing.assert_allclose(viz._rotate(q, v), ref, rtol=0, atol=8 * eps * np.abs(v).sum())
        e = rng.uniform(-3.0, 3.0, size=3)
        assert viz._euler_quat(*e) == euler_to_quat(*e).tolist()
        assert viz._yaw_quat(e[2]) == euler_to_quat(0.0, 0.0, e[2]).tolist()
    pts = rng.normal(size=(7, 3)) * 10.0
    pts[2, 1] = np.nan
    want = [{"x": x, "y": y, "z": z} for x, y, z in np.round(np.where(np.isfinite(pts), pts, 0.0), 4).tolist()]
    assert viz._points(pts.tolist()) == want and viz._points(pts) == want
    kept = [viz._vec3(p) for p in pts]
    assert viz._points(kept) == kept and all(a is b for a, b in zip(viz._points(kept), kept))
    assert viz._points(kept[:3] + [pts[4].tolist()]) == kept[:3] + [viz._vec3(pts[4])]
    assert viz._points([pts[4].tolist()] + kept[:2]) == [viz._vec3(pts[4])] + kept[:2]
    rows = list(pts)
    got = viz._present([rows[0], None, rows[1]])
    assert len(got) == 2 and got[0] is rows[0] and got[1] is rows[1]
    assert viz._present(None) == [] and viz._present(kept) == kept
    # named colours follow COLORS, also when it is changed
    assert viz._color("bar") == dict(zip("rgba", viz.COLORS["bar"]))
    old = viz.COLORS["bar"]
    try:
        viz.COLORS["bar"] = (0.5, 0.25, 0.125, 1.0)
        assert viz._color("bar") == {"r": 0.5, "g": 0.25, "b": 0.125, "a": 1.0}
    finally:
        viz.COLORS["bar"] = old
    assert viz._color("bar") == dict(zip("rgba", old))
