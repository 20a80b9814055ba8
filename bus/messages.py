"""Typed messages of every bus topic (DESIGN §3), each defined once.

Each message type is a ``msgspec.Struct``; its JSON Schema (embedded in MCAP recordings) is
generated from the same definition by :func:`json_schema`, and the codec in
:mod:`barlift.bus.codec` validates on decode against the same definition. Units SI, world frame
ENU (z up), body frame FLU, quaternions ``[w, x, y, z]`` body→world, angles in radians.

Every message carries ``t`` (sim time of the sample, s) and ``k`` (the producer's step index).
Topic names are templates with ``{i}`` (UAV index, 1-based), ``{j}`` (ground-robot index,
1-based) or ``{name}`` (node name); :func:`message_type` maps a concrete topic to its type.
"""

from __future__ import annotations

import re
from typing import Annotated, Literal

import msgspec
from msgspec import Meta

Vec2 = Annotated[list[float], Meta(min_length=2, max_length=2, description="2-vector")]
Vec3 = Annotated[list[float], Meta(min_length=3, max_length=3, description="3-vector")]
Quat = Annotated[list[float], Meta(min_length=4, max_length=4, description="quaternion [w, x, y, z]")]
Pair3 = Annotated[list[Vec3], Meta(min_length=2, max_length=2, description="one 3-vector per cable/bar end")]
Pair = Annotated[list[float], Meta(min_length=2, max_length=2)]
PairBool = Annotated[list[bool], Meta(min_length=2, max_length=2)]


class Msg(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Base of every bus message."""

    t: Annotated[float, Meta(description="sim time of the sample, s")]
    k: Annotated[int, Meta(ge=0, description="producer's step index")]


class UavState(Msg):
    """``uav/{i}/state``: rigid-body state of UAV i (g.c.), ENU/FLU."""

    position: Vec3
    velocity: Vec3
    quaternion: Quat
    angular_velocity: Annotated[list[float], Meta(min_length=3, max_length=3, description="body FLU, rad/s")]
    yaw: float
    acceleration: Vec3 | None = None
    rotor_speed: float | None = None
    attach_point: Vec3 | None = None
    attach_velocity: Vec3 | None = None
    model: str = ""


class UavCmdVel(Msg):
    """``uav/{i}/cmd_vel``: velocity command v_c,i of the formation controller (world ENU)."""

    velocity: Vec3
    yaw_rate: float
    source: str = "controller"


class UavActuators(Msg):
    """``uav/{i}/actuators``: vehicle inputs. X-Cell: ``collective``, ``lon``, ``lat``, ``pedal``
    (rad), ``throttle`` (0..1). Quadrotor: ``rotor_speeds`` (rad/s commands, 4)."""

    collective: float = 0.0
    lon: float = 0.0
    lat: float = 0.0
    pedal: float = 0.0
    throttle: float = 0.0
    rotor_speeds: list[float] = []


class UavAttitudeTarget(Msg):
    """``uav/{i}/attitude_target``: adaptation stage's outer-loop output (what a flight-controller
    link hands to an autopilot as SET_ATTITUDE_TARGET)."""

    quaternion: Quat
    yaw_rate: float
    thrust: Annotated[float, Meta(description="N, along body z (up)")]


class PayloadAttach(Msg):
    """``payload/attach/{i}``: force of cable i on UAV i (world, N), averaged over the exchange
    period, and the point where it acts (world, m)."""

    force: Vec3
    point: Vec3


class PayloadState(Msg):
    """``payload/state``: bar and cable summary (NOTES §3)."""

    bar_ends: Pair3
    bar_end_velocities: Pair3
    bar_center: Vec3
    bar_yaw: float
    bar_pitch: float
    alpha: float
    alpha_dot: float
    cable_force: Pair3
    contact_force: Pair
    in_contact: PairBool
    #: exchange periods so far with a bar point on the ground / inside a robot's body
    #: (sims/robot_body.py; the report's bar_ground_contacts, bar_body_contacts)
    ground_contacts: int = 0
    body_contacts: int = 0


class PayloadCables(Msg):
    """``payload/cables``: decimated cable shapes, ``points[cable][mass][xyz]``."""

    points: Annotated[list[list[Vec3]], Meta(min_length=2, max_length=2)]


class UgvState(Msg):
    """``ugv/{j}/state``: ground robot j, control point position (world x-y), heading, speeds."""

    position: Vec2
    heading: float
    speed: float
    yaw_rate: float
    platform_height: float
    velocity: Vec2 | None = None
    overlap: bool = False


class UgvCmdVel(Msg):
    """``ugv/{j}/cmd_vel``: world-frame control-point velocity command v_m,c,j (m/s)."""

    velocity: Vec2


class EnvWind(Msg):
    """``env/wind``: spatially uniform wind velocity (world, m/s)."""

    velocity: Vec3


class EnvObstacles(Msg):
    """``env/obstacles``: obstacle points (world, m) and velocities (m/s)."""

    positions: list[Vec3]
    velocities: list[Vec3]


class ControllerErrors(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Task errors of the formation controller (reference minus measured, angles wrapped)."""

    d: float
    gamma1: float
    z: float
    x: float
    y: float
    gamma2: float
    psi1: float
    psi2: float
    xm: float | None = None
    ym: float | None = None
    dm: float | None = None
    gammam: float | None = None


Stage = Literal["navigation", "rendezvous", "landing", "touchdown", "settled", "failsafe", "idle", "hold"]


class ControllerStatus(Msg):
    """``controller/status``: stage, collision measure V, task errors, weight share, forces."""

    stage: Stage
    V: float
    errors: ControllerErrors
    d: float
    gamma1: float
    gamma2: float
    rho: float
    force_raw: Pair
    force_filtered: Pair
    reference: Vec3
    reference_velocity: Vec3 | None = None
    uav_reference: list[Vec3] | None = None
    robot_reference: Vec2 | None = None
    #: the collision-avoidance gain k_V the step used (it can be changed live, see
    #: :class:`ControllerCommand`)
    k_v: Annotated[float, Meta(description="k_V in use, 1/s")] | None = None


class ControllerCommand(Msg):
    """``controller/command``: a live command to the controller node (realtime runs only; a
    lockstep run never delivers it). ``t`` = the sender's latest known sim time (s), ``k`` = 0.
    ``command``: ``set`` (change the parameters ``params``, keys ``controller.NAME`` /
    ``landing.NAME``), ``land`` (start the landing stage now), ``hold`` (zero velocity
    commands until ``resume``), ``resume``. ``id`` is echoed in the ``run/events`` entry that
    reports the outcome (``param_set``, ``param_refused``, ``command``, ``command_refused``)."""

    id: Annotated[str, Meta(min_length=1, max_length=64)]
    command: Literal["set", "land", "hold", "resume"]
    params: dict[str, bool | int | float | list[float]] = {}


class RunEvent(Msg):
    """``run/events``: sporadic events (``stage_switch``, ``touchdown``, ``settled``,
    ``node_lost``, ``failsafe``, ``stop``, ...). ``at``: the sim time the event refers to when
    it differs from the stamp ``t`` (``settled``: the start of the settle second, NOTES §4)."""

    kind: str
    detail: str = ""
    node: str = ""
    at: Annotated[float | None, Meta(description="sim time the event refers to, s (None: t)")] = None


Outcome = Literal["completed", "incomplete", "failsafe", "failed"]

#: a report metric's value (``barlift.bridges.report``): a number, a flag, a word, None (not
#: reached / not available), a list of numbers or of [first, last] pairs
MetricValue = float | int | bool | str | None | list[float | list[float]]


class RunOutcome(Msg):
    """``run/outcome`` (once, at the run's end): how the run ended (``completed``: settled,
    ``incomplete``: ran to its duration without settling, ``failsafe``, ``failed``: a node
    error or an interruption), why, the time settled and every report metric
    (:func:`barlift.bridges.report.metrics_of`; empty for a scenario without the mission's
    topics). See :mod:`barlift.bridges.outcome`."""

    outcome: Outcome
    reason: str = ""
    settled_time: Annotated[float | None, Meta(description="start of the settle second, s (None: not settled)")] = None
    metrics: dict[str, MetricValue] = {}


class RunMeta(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``run/meta`` (once): resolved scenario text, seed, version, mode, wall-clock start."""

    scenario: str
    seed: int
    version: str
    mode: str
    started: str
    run_id: str = ""


class NodeStatus(Msg):
    """``node/{name}/status``: per-node health. The only topic (with ``run/meta``) carrying
    wall-clock figures."""

    node: str
    dropped: int
    dropped_by_topic: dict[str, int] = {}
    input_age: dict[str, float] = {}
    input_age_max: dict[str, float] = {}
    #: realtime: periods a node was released too late to step in (integrated by a longer step)
    deadline_misses: int = 0
    #: realtime: steps that covered more than one period (the node was released late)
    overruns: int = 0
    steps: int = 0
    wall_per_step: float = 0.0
    wall_per_step_max: float = 0.0
    extra: dict[str, float | int | str | bool] = {}


class ToyState(Msg):
    """``toy/state``, ``toy/chain/{i}``: the toy mass–spring–damper's position (m) and velocity (m/s)."""

    x: float
    v: float


class ToyForce(Msg):
    """``toy/force``: force on the toy mass (N)."""

    f: float


class ToyProbe(Msg):
    """``toy/probe/{name}``: which input samples a probe node's step used (topic -> stamp, s)."""

    used: dict[str, float]
    step_start: float


#: topic template -> message type (DESIGN §3). ``viz/*`` topics are Foxglove JSON, not listed.
TOPICS: dict[str, type] = {
    "uav/{i}/state": UavState,
    "uav/{i}/cmd_vel": UavCmdVel,
    "uav/{i}/actuators": UavActuators,
    "uav/{i}/attitude_target": UavAttitudeTarget,
    # MAVLink vehicle endpoint (issue 8): the multiplexed command (source = who commands) and
    # the external client's SET_ATTITUDE_TARGET
    "uav/{i}/cmd_mux": UavCmdVel,
    "uav/{i}/attitude_cmd": UavAttitudeTarget,
    "payload/attach/{i}": PayloadAttach,
    "payload/state": PayloadState,
    "payload/cables": PayloadCables,
    "ugv/{j}/state": UgvState,
    "ugv/{j}/cmd_vel": UgvCmdVel,
    "env/wind": EnvWind,
    "env/obstacles": EnvObstacles,
    "controller/status": ControllerStatus,
    "controller/command": ControllerCommand,
    "run/events": RunEvent,
    "run/meta": RunMeta,
    "run/outcome": RunOutcome,
    "node/{name}/status": NodeStatus,
    "toy/state": ToyState,
    "toy/force": ToyForce,
    "toy/chain/{i}": ToyState,
    "toy/probe/{name}": ToyProbe,
}

_PATTERNS = [
    (re.compile("^" + re.sub(r"\\\{(i|j)\\\}", r"[1-9][0-9]*", re.escape(k)).replace(r"\{name\}", r"[A-Za-z0-9_\-]+") + "$"), v)
    for k, v in TOPICS.items()
]


#: topics declared by plug-in nodes with message types of their own (DESIGN §8), concrete topic ->
#: type; filled by :func:`register_topic` when a run's nodes are built
PLUGIN_TOPICS: dict[str, type] = {}


def builtin_type(topic: str) -> type | None:
    """Message type of a concrete topic of :data:`TOPICS`, or None when it is not one."""
    for pat, typ in _PATTERNS:
        if pat.match(topic):
            return typ
    return None


def register_topic(topic: str, typ: type) -> None:
    """A plug-in node's own topic and its msgspec Struct type (checked by the caller)."""
    PLUGIN_TOPICS[topic] = typ


def message_type(topic: str) -> type:
    """Message type of a concrete topic (e.g. ``uav/2/state`` -> :class:`UavState`).

    Raises KeyError naming the topic when it matches no template of :data:`TOPICS` and no
    plug-in node declared it.
    """
    typ = PLUGIN_TOPICS.get(topic) or builtin_type(topic)
    if typ is None:
        raise KeyError(f"unknown topic {topic!r}: expected one of {sorted(TOPICS)} or a topic a plug-in node declares")
    return typ


def schema_name(typ: type) -> str:
    """Schema name used in MCAP (``barlift.UavState``; a plug-in's type: ``module.Name``)."""
    mod = typ.__module__
    return f"barlift.{typ.__name__}" if mod.startswith("barlift.") else f"{mod}.{typ.__qualname__}"


def json_schema(typ: type) -> dict:
    """JSON Schema of a message type, generated from its definition (self-contained, with $defs)."""
    schema = msgspec.json.schema(typ)
    if "$ref" in schema:
        name = schema["$ref"].split("/")[-1]
        defs = schema.get("$defs", {})
        top = dict(defs.pop(name))
        if defs:
            top["$defs"] = defs
        schema = top
    schema["title"] = schema_name(typ)
    return schema


#: ``viz/*`` topic -> Foxglove schema name (message encoding ``json``, schema encoding
#: ``jsonschema``; the schemas are the official ones, vendored in ``barlift/bridges/schemas``).
FOXGLOVE_TOPICS: dict[str, str] = {"viz/scene": "foxglove.SceneUpdate", "viz/tf": "foxglove.FrameTransform"}


def foxglove_schema(name: str) -> dict:
    """Official Foxglove JSON Schema ``name`` (e.g. ``"foxglove.SceneUpdate"``), loaded from the
    copy vendored in package ``barlift.bridges`` (``schemas/<name>.json``). A fresh dict per call.

    Raises KeyError naming the schema and the available ones when it is not vendored.
    """
    import json
    from importlib import resources

    root = resources.files("barlift.bridges").joinpath("schemas")
    f = root.joinpath(f"{name}.json")
    if not f.is_file():
        have = sorted(p.name[: -len(".json")] for p in root.iterdir() if p.name.endswith(".json"))
        raise KeyError(f"Foxglove schema {name!r} is not vendored: expected one of {have}")
    return json.loads(f.read_text(encoding="utf-8"))
