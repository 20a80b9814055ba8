"""The shipped Foxglove layout (deploy/foxglove/barlift-layout.json): a well-formed layout
file (mosaic tree over configured panels of Foxglove's panel types), a 3D panel on viz/scene
in frame world, and every plotted message path names a topic of the paper run and a field of
that topic's schema (the recording's), so that the layout cannot drift from the messages."""

from __future__ import annotations

import json
import re
from importlib import resources

import pytest

from barlift.bridges.live import SERVICES
from barlift.bridges.recorder import schema_for
from barlift.deploy import scenario as scn
from barlift.deploy.build import make_plan

PANEL_TYPES = {"3D", "Plot", "StateTransitions", "RawMessages", "Parameters", "CallService"}
SCRIPT_TOPIC = "/studio_script/weight_share"


@pytest.fixture(scope="module")
def layout():
    f = resources.files("barlift.deploy").joinpath("foxglove/barlift-layout.json")
    return json.loads(f.read_text(encoding="utf-8"))


def _leaves(node):
    if isinstance(node, str):
        return [node]
    assert set(node) >= {"direction", "first", "second"} and node["direction"] in ("row", "column")
    assert 0 < node.get("splitPercentage", 50) < 100
    return _leaves(node["first"]) + _leaves(node["second"])


def _walk(schema: dict, path: str, root: dict) -> None:
    """Follow ``a.b[0].c`` through a JSON Schema (properties, items, $ref into $defs, anyOf)."""
    for part in re.findall(r"\.?([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]", path):
        while "$ref" in schema or "anyOf" in schema:
            if "$ref" in schema:
                schema = root["$defs"][schema["$ref"].split("/")[-1]]
            else:
                schema = next(s for s in schema["anyOf"] if s.get("type") != "null")
        name, idx = part
        if name:
            assert name in schema.get("properties", {}), f"no field {name!r} in {path!r}"
            schema = schema["properties"][name]
        else:
            assert schema.get("type") == "array", f"{path!r}: [{idx}] of a non-array"
            assert int(idx) < schema.get("maxItems", int(idx) + 1), f"{path!r}: index {idx} out of range"
            schema = schema["items"]


def test_layout_is_well_formed(layout):
    assert set(layout) >= {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"}
    leaves = _leaves(layout["layout"])
    assert sorted(leaves) == sorted(layout["configById"]) and len(set(leaves)) == len(leaves)
    assert {k.split("!")[0] for k in leaves} <= PANEL_TYPES
    three = [v for k, v in layout["configById"].items() if k.startswith("3D!")]
    assert len(three) == 1 and three[0]["followTf"] == "world" and three[0]["topics"]["viz/scene"]["visible"]
    calls = {v["serviceName"] for k, v in layout["configById"].items() if k.startswith("CallService!")}
    assert calls == set(SERVICES)


@pytest.mark.parametrize("name", ["paper", "paper-ardupilot"])
def test_every_message_path_is_a_field_of_the_runs_messages(layout, name):
    """The layout serves the paper run and its ArduPilot SITL variant (whose uav/N/state comes
    from the flight-controller links) alike."""
    plan, _, _ = make_plan(scn.load(name)[0])
    topics = set(plan.producers) | {"run/events"}
    script = next(iter(layout["userNodes"].values()))["sourceCode"]
    assert 'inputs = ["controller/status"]' in script and f'output = "{SCRIPT_TOPIC}"' in script
    paths = []
    for k, v in layout["configById"].items():
        if k.startswith(("Plot!", "StateTransitions!")):
            paths += [p["value"] for p in v["paths"]]
        elif k.startswith("RawMessages!"):
            paths.append(v["topicPath"])
    assert len(paths) > 20
    figs = " ".join(v.get("title", "") for v in layout["configById"].values())
    assert all(f"Fig. {n}" in figs for n in (5, 6, 7))
    for p in paths:
        m = re.fullmatch(r'"([^"]+)"(.*)', p)
        assert m, f"{p!r}: expected a quoted topic name"
        topic, rest = m[1], m[2]
        if topic == SCRIPT_TOPIC:
            assert rest == ".share"
            continue
        assert topic in topics, f"{p!r}: {topic} is not a topic of the paper run"
        _, schema = schema_for(topic)
        _walk(schema, rest, schema)
