"""Campaign files: a family of scenarios drawn from one base (DESIGN §8).

A campaign is a TOML file (``campaigns/*.toml``, bundled with the package like ``scenarios/``,
or any file)::

    base = "paper"            # a scenario: bundled name or path (relative to this file)
    samples = 20              # random draws per grid point (default 1)
    seed = 1                  # seeds every draw (numpy PCG64; variant i uses [seed, cell, i])
    description = "..."
    wall_time_limit = 900.0   # s per variant (default 3600); a variant over it is a failed row

    [set]                     # fixed values for every variant (key path = value)
    "env.turbulence.enabled" = true

    [vary]                    # key path = distribution (or a label = cases, see below)
    "controller.k_v" = { uniform = [0.02, 0.04] }
    "uav.*.model" = { choice = ["xcell", "quad"] }
    "run.seed" = { int = [0, 1000] }
    "env.wind.segments[0].velocity" = { scale = { uniform = [0.8, 1.2] } }

    [success]                 # named criteria on the report's metrics
    settled = "settled"
    placement = "final_xy_error < 0.10"

**Key paths** name a value of the *resolved* scenario (every default filled in, so
``controller.k_v`` exists whether or not the base sets it): table keys joined by ``.``, array
elements as ``[i]``; ``*`` (a key) or ``[*]`` (an index) stands for every key or element
there, and the drawn value is set at each of them. A path that names nothing is refused,
naming the first missing part and the keys that exist there.

**Distributions** (one key each):

- ``choice = [v, ...]`` (any TOML values; optional ``weights = [w, ...]``)
- ``uniform = [low, high]``; ``loguniform = [low, high]`` (0 < low: uniform in log)
- ``normal = [mean, std]`` with ``bounds = [low, high]`` (required): the normal truncated to
  the bounds (scipy.stats.truncnorm)
- ``int = [low, high]``: an integer, both ends included
- ``grid = [v, ...]``: every value; the campaign is the full factorial over its grid entries,
  with ``samples`` random draws of the other entries at each grid point
- derived helpers: ``scale = DIST`` multiplies the base scenario's value there (a number or a
  vector) by a factor drawn from DIST (e.g. ``{ uniform = [0.8, 1.2] }``: ±20 %);
  ``wind = { speed = DIST, direction = DIST, vertical = DIST }`` sets a world ENU velocity
  vector [s cos θ, s sin θ, w] from a speed (m/s), the direction the wind blows toward
  (rad from +x, counter-clockwise) and an optional vertical component (m/s, default 0); each
  DIST may be a plain number (fixed).

**Cases** — a choice among whole sub-tables, each with its own dependent parameters: a
``[vary]`` entry whose table has ``cases`` is a group (its key a label, the results column
holding the chosen case's name, not a key path)::

    [vary.trajectory]
    weights = { eight = 2, circle = 1 }          # optional; equal by default
    [vary.trajectory.cases.eight]
    "controller.trajectory.kind" = "eight"
    "controller.trajectory.period" = { uniform = [70.0, 100.0] }
    [vary.trajectory.cases.circle]
    "controller.trajectory.kind" = "circle"
    "controller.trajectory.amplitude[0]" = { uniform = [5.0, 9.0] }

One case is drawn per variant (``grid = true``: every case, a grid entry); its entries are applied in order (a plain value — a number, a
vector, a whole table — is set; a distribution, not a grid, is drawn), so a later entry may
draw inside a table an earlier one set. Every case's key paths are checked at load, drawn or
not.

**Derived values** (``[derive]``, :mod:`barlift.deploy.campaign_derive`): after ``[set]`` and
``[vary]``, named helpers compute values that depend on what was drawn, from the variant's own
scenario — ``"uav" = "formation_start"`` (the UAVs hang the bar at the trajectory's start),
``"ugv.initial_poses" = "path_start"`` (the robots on the start of their path),
``"run.duration" = { mission_bound = { ... } }`` (a bound on the whole mission). Helpers and
their arguments are typed; one applied at another key path is refused.

**Extending** another campaign: ``extends = "NAME"`` (a bundled campaign or a path relative to
this file) reads that one first and merges this file's tables on top (arrays replaced): e.g.
the same family with another ``base``.

``samples`` may be overridden (``barlift campaign CAMPAIGN --samples N``): variant i of a grid
point is drawn from ``[seed, cell, i]``, so N samples are the file's first N.

**Success criteria**: ``NAME`` or ``NAME OP NUMBER`` (OP one of ``<``, ``<=``, ``>``, ``>=``,
``==``, ``!=``), joined by ``and``. NAME is a report metric
(:func:`barlift.bridges.report.metrics_of`, e.g. ``final_bar_error_xy``, ``d_band_fraction``,
``V_max``, ``settled_time``), ``settled`` (the run settled), ``completed`` (its outcome is
``completed``), or one of :data:`ALIASES`. A metric that is not available (None) fails the
comparison.

Everything is checked before anything runs: the file's keys, each distribution, each key
path against the base scenario, each criterion; then every variant is resolved and goes
through the scenario's own validation and ``barlift check``'s (its nodes are built: a node
class that does not load is found here, not in a Ray worker) — one refused variant refuses
the campaign, naming it.
``[set]`` is applied first and the result resolved again (a table it adds gets its defaults), so
``[vary]`` may name what ``[set]`` added (``"env.obstacles[2].time"``).
A variant is identified by the SHA-256 of its resolved scenario text (``--resume``).
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import itertools
import math
import operator
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from barlift.bridges.report import METRIC_ALIASES, is_metric_name

from . import campaign_derive as derive
from . import scenario as scn
from .build import make_plan


class CampaignError(ValueError):
    """A campaign was refused; the message names the key path, distribution or variant."""


TOP_KEYS = {"base", "samples", "seed", "description", "wall_time_limit", "set", "vary", "derive", "success", "extends"}
DISTRIBUTIONS = ("choice", "uniform", "loguniform", "normal", "int", "grid", "scale", "wind")
#: short criterion names -> report metric
ALIASES = METRIC_ALIASES
#: criterion names that are not report metrics: the outcome's
OUTCOME_NAMES = ("settled", "completed")
_OPS = {"<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge, "==": operator.eq,
        "!=": operator.ne}
_COMPARISON = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(?:(<=|>=|==|!=|<|>)\s*([-+]?[0-9.]+(?:[eE][-+]?[0-9]+)?))?\s*$")
_SEGMENT = re.compile(r"^([^\[\]]+)((?:\[(?:\d+|\*)\])*)$")


# ---------------------------------------------------------------------------------------------
# key paths
def parse_path(path: str) -> list[str | int]:
    """``"env.wind.segments[0].velocity"`` -> ``["env", "wind", "segments", 0, "velocity"]``
    (``*`` stays ``"*"``, as a key or an index). Raises CampaignError on a malformed path."""
    if not isinstance(path, str) or not path:
        raise CampaignError(f"invalid key path {path!r}: expected e.g. 'controller.k_v' or 'uav.*.model'")
    out: list[str | int] = []
    for seg in path.split("."):
        m = _SEGMENT.match(seg)
        if not m:
            raise CampaignError(f"invalid key path {path!r}: cannot read the part {seg!r} "
                                "(expected name, name[i] or *)")
        out.append(m.group(1))
        for idx in re.findall(r"\[(\d+|\*)\]", m.group(2)):
            out.append("*" if idx == "*" else int(idx))
    return out


def _fmt(parts) -> str:
    s = ""
    for p in parts:
        s += f"[{p}]" if isinstance(p, int) else (f".{p}" if s else str(p))
    return s


def expand(doc, path: str) -> list[list[str | int]]:
    """Concrete paths (no ``*``) that ``path`` names in the resolved scenario ``doc`` (a dict).
    Raises CampaignError naming the first part that names nothing."""
    parts = parse_path(path)
    found: list[list[str | int]] = []

    def walk(node, i, prefix):
        if i == len(parts):
            found.append(prefix)
            return
        p = parts[i]
        where = _fmt(prefix) or "the scenario"
        if isinstance(node, dict):
            if isinstance(p, int):
                raise CampaignError(f"unknown key path {path!r}: {where!r} is a table, not an array")
            if p == "*":
                if not node:
                    raise CampaignError(f"unknown key path {path!r}: {where!r} has no entries for '*'")
                for k in node:
                    walk(node[k], i + 1, [*prefix, k])
                return
            if p not in node:
                near = difflib.get_close_matches(p, list(node), n=1)
                hint = f"; did you mean {near[0]!r}?" if near else f"; keys there: {', '.join(sorted(node))}"
                raise CampaignError(f"unknown key path {path!r}: no key {p!r} in {where!r}{hint}")
            walk(node[p], i + 1, [*prefix, p])
        elif isinstance(node, list):
            if p == "*":
                if not node:
                    raise CampaignError(f"unknown key path {path!r}: {where!r} is an empty array")
                for k in range(len(node)):
                    walk(node[k], i + 1, [*prefix, k])
                return
            if not isinstance(p, int):
                raise CampaignError(f"unknown key path {path!r}: {where!r} is an array (index it as [i])")
            if p >= len(node):
                raise CampaignError(f"unknown key path {path!r}: {where!r} has {len(node)} elements, no [{p}]")
            walk(node[p], i + 1, [*prefix, p])
        else:
            raise CampaignError(f"unknown key path {path!r}: {where!r} is a value, not a table or array")

    walk(doc, 0, [])
    return found


def _get(doc, parts):
    for p in parts:
        doc = doc[p]
    return doc


def _set(doc, parts, value) -> None:
    for p in parts[:-1]:
        doc = doc[p]
    doc[parts[-1]] = copy.deepcopy(value)


# ---------------------------------------------------------------------------------------------
# distributions
def _pair(name: str, key: str, v, *, positive=False) -> tuple[float, float]:
    if (not isinstance(v, list) or len(v) != 2 or not all(isinstance(x, int | float) and not isinstance(x, bool)
                                                            for x in v) or not v[0] < v[1]):
        raise CampaignError(f"invalid distribution for {name!r}: {key} expects [low, high] with low < high, got {v!r}")
    if positive and v[0] <= 0:
        raise CampaignError(f"invalid distribution for {name!r}: {key} expects 0 < low < high, got {v!r}")
    return float(v[0]), float(v[1])


@dataclass
class Dist:
    """One ``[vary]`` entry's distribution (checked on construction)."""

    name: str
    spec: object
    kind: str = ""
    sub: dict = field(default_factory=dict)

    def __post_init__(self):
        s, name = self.spec, self.name
        if isinstance(s, int | float) and not isinstance(s, bool) and self.sub.get("_scalar_ok"):
            self.kind = "const"
            return
        if not isinstance(s, dict) or len([k for k in s if k in DISTRIBUTIONS]) != 1:
            raise CampaignError(f"invalid distribution for {name!r}: expected a table with one of "
                                f"{', '.join(DISTRIBUTIONS)}, got {s!r}")
        self.kind = next(k for k in s if k in DISTRIBUTIONS)
        extra = set(s) - {self.kind} - {"choice": {"weights"}, "normal": {"bounds"}}.get(self.kind, set())
        if extra:
            raise CampaignError(f"invalid distribution for {name!r}: unknown key(s) {sorted(extra)} beside {self.kind!r}")
        v = s[self.kind]
        k = self.kind
        if k in ("choice", "grid"):
            if not isinstance(v, list) or not v:
                raise CampaignError(f"invalid distribution for {name!r}: {k} expects a non-empty array, got {v!r}")
            if k == "choice" and "weights" in s:
                w = s["weights"]
                if (not isinstance(w, list) or len(w) != len(v) or any(not isinstance(x, int | float) or x < 0 for x in w)
                        or sum(w) <= 0):
                    raise CampaignError(f"invalid distribution for {name!r}: weights expects {len(v)} non-negative "
                                        f"numbers with a positive sum, got {w!r}")
        elif k in ("uniform", "loguniform"):
            _pair(name, k, v, positive=(k == "loguniform"))
        elif k == "int":
            if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in v)
                    and v[0] <= v[1]):
                raise CampaignError(f"invalid distribution for {name!r}: int expects [low, high] integers with "
                                    f"low <= high, got {v!r}")
        elif k == "normal":
            if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, int | float) for x in v) and v[1] > 0):
                raise CampaignError(f"invalid distribution for {name!r}: normal expects [mean, std] with std > 0, got {v!r}")
            if "bounds" not in s:
                raise CampaignError(f"invalid distribution for {name!r}: normal needs bounds = [low, high]")
            _pair(name, "bounds", s["bounds"])
        elif k == "scale":
            self.sub = {"factor": Dist(f"{name} (scale)", v)}
            if self.sub["factor"].kind == "grid":
                raise CampaignError(f"invalid distribution for {name!r}: scale takes a random distribution, not a grid")
        elif k == "wind":
            if not isinstance(v, dict) or not {"speed", "direction"} <= set(v) or set(v) - {"speed", "direction", "vertical"}:
                raise CampaignError(f"invalid distribution for {name!r}: wind expects {{ speed = ..., direction = ..., "
                                    f"vertical = ... (optional) }}, got {v!r}")
            self.sub = {c: Dist(f"{name} (wind {c})", v[c], sub={"_scalar_ok": True}) for c in v}
            for c, d in self.sub.items():
                if d.kind == "grid":
                    raise CampaignError(f"invalid distribution for {name!r}: wind {c} takes a number or a random "
                                        "distribution, not a grid")

    @property
    def grid(self) -> list | None:
        return self.spec["grid"] if self.kind == "grid" else None

    def draw(self, rng: np.random.Generator):
        """A value drawn with ``rng`` (plain Python types). Derived helpers return a callable
        taking the base value at the path."""
        s, k = self.spec, self.kind
        if k == "const":
            return float(s)
        v = s[k]
        if k == "choice":
            w = s.get("weights")
            p = None if w is None else np.asarray(w, float) / float(sum(w))
            return copy.deepcopy(v[int(rng.choice(len(v), p=p))])
        if k == "uniform":
            return float(rng.uniform(v[0], v[1]))
        if k == "loguniform":
            return float(math.exp(rng.uniform(math.log(v[0]), math.log(v[1]))))
        if k == "int":
            return int(rng.integers(v[0], v[1], endpoint=True))
        if k == "normal":
            from scipy.stats import truncnorm

            mu, sd = float(v[0]), float(v[1])
            lo, hi = s["bounds"]
            return float(truncnorm.rvs((lo - mu) / sd, (hi - mu) / sd, loc=mu, scale=sd, random_state=rng))
        if k == "scale":
            return {"scale": self.sub["factor"].draw(rng)}
        if k == "wind":
            d = {c: self.sub[c].draw(rng) for c in ("speed", "direction", "vertical") if c in self.sub}
            return {"wind": d}
        raise CampaignError(f"{self.name!r}: a grid has no random draw")  # pragma: no cover


def apply_value(base_value, drawn):
    """The value set at a path: ``drawn``, or for a derived helper its result on ``base_value``."""
    if isinstance(drawn, dict) and set(drawn) == {"scale"}:
        f = drawn["scale"]
        if isinstance(base_value, list):
            return [float(x) * f for x in base_value]
        if isinstance(base_value, int | float) and not isinstance(base_value, bool):
            return float(base_value) * f
        raise CampaignError(f"scale: the base value {base_value!r} is not a number or a vector")
    if isinstance(drawn, dict) and "wind" in drawn:
        w = drawn["wind"]
        s, th = float(w["speed"]), float(w["direction"])
        return [s * math.cos(th), s * math.sin(th), float(w.get("vertical", 0.0))]
    return drawn


def column_value(drawn):
    """What the results table shows for a drawn value (scale: the factor; wind: speed,
    direction and vertical as separate entries; vectors as lists)."""
    if isinstance(drawn, dict) and set(drawn) == {"scale"}:
        return {":scale": drawn["scale"]}
    if isinstance(drawn, dict) and "wind" in drawn:
        return {f":{k}": v for k, v in drawn["wind"].items()}
    return {"": drawn}


_GROUP_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]*$")


def _is_dist(v) -> bool:
    return isinstance(v, dict) and len([k for k in v if k in DISTRIBUTIONS]) == 1


def _resolve_in_place(doc: dict) -> None:
    """Fill in the defaults of ``doc`` (a scenario dict) if it validates as it is; else leave it
    (a later entry may complete it, and the variant's own validation names what is wrong)."""
    import msgspec

    try:
        full = msgspec.to_builtins(scn.from_dict(doc))
    except scn.ScenarioError:
        return
    doc.clear()
    doc.update(full)


@dataclass
class Cases:
    """A ``[vary]`` entry ``NAME = { cases = { CASE = { "key.path" = value or DIST, ... }, ... },
    weights = { CASE = w, ... } }``: one case drawn per variant (equal weights by default), then
    its entries applied in order — a plain value is set, a distribution (not a grid) is drawn.
    NAME is a label (the results column holding the case's name), not a key path."""

    name: str
    spec: object
    cases: dict[str, list[tuple[str, object]]] = field(default_factory=dict)
    weights: list[float] | None = None
    #: ``grid = true``: every case, as a grid entry (the full factorial with the other grids)
    grid: bool = False

    def __post_init__(self):
        name, s = self.name, self.spec
        if not _GROUP_NAME.match(name):
            raise CampaignError(f"invalid cases entry {name!r}: its key is a label (letters, digits, '_', '-'), "
                                "not a key path")
        extra = set(s) - {"cases", "weights", "grid"}
        if extra:
            raise CampaignError(f"invalid cases entry {name!r}: unknown key(s) {sorted(extra)} beside 'cases'")
        cs = s["cases"]
        if not isinstance(cs, dict) or not cs or not all(isinstance(v, dict) for v in cs.values()):
            raise CampaignError(f"invalid cases entry {name!r}: cases expects a table of named cases, each a table "
                                f"of key path = value or distribution, got {cs!r}")
        for case, entries in cs.items():
            out = []
            for path, v in entries.items():
                parse_path(path)
                label = f"{name}.{case}: {path}"
                if isinstance(v, dict) and "cases" in v:
                    raise CampaignError(f"invalid cases entry {label!r}: cases do not nest")
                if _is_dist(v):
                    d = Dist(label, v)
                    if d.kind == "grid":
                        raise CampaignError(f"invalid cases entry {label!r}: a case takes a value or a random "
                                            "distribution, not a grid")
                    out.append((path, d))
                else:
                    out.append((path, ("value", copy.deepcopy(v))))
            self.cases[case] = out
        if not isinstance(s.get("grid", False), bool) or (s.get("grid") and "weights" in s):
            raise CampaignError(f"invalid cases entry {name!r}: grid expects true or false (true: every case, "
                                "no weights)")
        self.grid = bool(s.get("grid", False))
        if "weights" in s:
            w = s["weights"]
            if (not isinstance(w, dict) or set(w) != set(cs) or any(not isinstance(x, int | float) or isinstance(x, bool)
                                                                    or x < 0 for x in w.values())
                    or sum(w.values()) <= 0):
                raise CampaignError(f"invalid cases entry {name!r}: weights expects {{ CASE = w }} for each of "
                                    f"{sorted(cs)}, non-negative with a positive sum, got {w!r}")
            self.weights = [float(w[c]) for c in cs]

    def check(self, doc) -> None:
        """Every case's key paths name something in ``doc`` (each case applied to a copy of it)."""
        rng = np.random.Generator(np.random.PCG64(0))
        for case in self.cases:
            self.apply(copy.deepcopy(doc), case, rng)

    def draw_case(self, rng: np.random.Generator) -> str:
        names = list(self.cases)
        p = None if self.weights is None else np.asarray(self.weights) / sum(self.weights)
        return names[int(rng.choice(len(names), p=p))]

    def apply(self, vdoc, case: str, rng: np.random.Generator) -> dict:
        """Apply ``case`` to ``vdoc`` (in place, drawing with ``rng``); return its columns."""
        values: dict = {self.name: case}
        for path, d in self.cases[case]:
            try:
                targets = expand(vdoc, path)
            except CampaignError as e:
                raise CampaignError(f"cases {self.name!r}, case {case!r}: {e}") from None
            if isinstance(d, tuple):
                for parts in targets:
                    _set(vdoc, parts, d[1])
                if isinstance(d[1], dict | list):  # a table set whole gets its defaults back
                    _resolve_in_place(vdoc)
                continue
            drawn = d.draw(rng)
            for parts in targets:
                _set(vdoc, parts, apply_value(_get(vdoc, parts), drawn))
            for suffix, cv in column_value(drawn).items():
                values[path + suffix] = cv
        return values


# ---------------------------------------------------------------------------------------------
# success criteria
@dataclass
class Criterion:
    """A named success criterion: terms (metric, op or None, number) joined by ``and``."""

    name: str
    text: str
    terms: list[tuple[str, str | None, float | None]]

    def evaluate(self, metrics: dict, outcome: str) -> bool:
        for metric, op, num in self.terms:
            if metric == "completed":
                v = outcome == "completed"
            elif metric == "settled":
                v = metrics.get("settled_time") is not None
            else:
                v = metrics.get(ALIASES.get(metric, metric))
            if op is None:
                if not (v is True or (isinstance(v, int | float) and not isinstance(v, bool) and v != 0)):
                    return False
                continue
            if v is None or isinstance(v, bool | str | list) or not _OPS[op](float(v), num):
                return False
        return True


def parse_criterion(name: str, text) -> Criterion:
    if not isinstance(text, str) or not text.strip():
        raise CampaignError(f"invalid success criterion {name!r}: expected a string like 'final_xy_error < 0.10'")
    terms = []
    for part in re.split(r"\s+and\s+", text.strip()):
        m = _COMPARISON.match(part)
        if not m:
            raise CampaignError(f"invalid success criterion {name!r}: cannot read {part!r} (expected NAME or "
                                "NAME OP NUMBER, OP one of < <= > >= == !=, joined by 'and')")
        metric, op, num = m.group(1), m.group(2), m.group(3)
        if metric not in OUTCOME_NAMES and not is_metric_name(ALIASES.get(metric, metric)):
            raise CampaignError(f"invalid success criterion {name!r}: unknown metric {metric!r} (expected a report "
                                f"metric, e.g. final_bar_error_xy, d_band_fraction, V_max, settled_time; "
                                f"{', '.join(OUTCOME_NAMES)}; or one of {sorted(ALIASES)})")
        try:
            terms.append((metric, op, float(num) if num is not None else None))
        except ValueError:
            raise CampaignError(f"invalid success criterion {name!r}: {num!r} is not a number") from None
    return Criterion(name, text.strip(), terms)


# ---------------------------------------------------------------------------------------------
# the campaign
@dataclass
class Variant:
    """One resolved scenario of a campaign."""

    name: str
    index: int
    text: str
    hash: str
    #: table column -> value (the drawn values; see :func:`column_value`)
    values: dict


@dataclass
class Campaign:
    name: str
    base: str
    samples: int
    seed: int
    description: str
    wall_time_limit: float
    fixed: dict
    vary: dict[str, Dist]
    success: list[Criterion]
    variants: list[Variant]

    @property
    def columns(self) -> list[str]:
        """Names of the varied-value columns, in file order."""
        return list(dict.fromkeys(c for v in self.variants for c in v.values))


def bundled_campaigns() -> dict[str, Path]:
    """Campaign files shipped with the package, by stem (``paper-seeds``, ``smoke``)."""
    root = resources.files("barlift.campaigns")
    return {Path(p.name).stem: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}


def resolve_path(spec: str) -> Path:
    p = Path(spec)
    if p.is_file():
        return p
    bundled = bundled_campaigns()
    stem = p.stem if p.suffix == ".toml" else spec
    if stem in bundled:
        return bundled[stem]
    raise CampaignError(f"campaign {spec!r} not found: not a file, and not one of the bundled {sorted(bundled)}")


def load(spec: str, samples: int | None = None) -> Campaign:
    """Read, check and resolve a campaign (a file or a bundled name); ``samples`` overrides the
    file's (``barlift campaign --samples N``: the first N draws of each grid point, the same
    variants as the file's first N). Raises :class:`CampaignError` (or
    :class:`~barlift.deploy.scenario.ScenarioError` for the base)."""
    path = resolve_path(spec)
    raw = _read(path, 0)
    if samples is not None:
        raw["samples"] = samples
    return from_dict(raw, base_dir=path.parent, name=path.stem)


def _read(path: Path, depth: int) -> dict:
    """A campaign file's table; ``extends = "OTHER"`` (a bundled campaign or a path relative to
    the file) is read first and this file's tables are merged on top (arrays replaced)."""
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise CampaignError(f"campaign {str(path)!r} is not valid TOML: {e}") from None
    parent = raw.pop("extends", None)
    if parent is None:
        return raw
    if not isinstance(parent, str) or not parent or depth > 8:
        raise CampaignError(f"invalid value for 'extends' in {str(path)!r}: expected the name or path of another "
                            "campaign (and no loop)")
    cand = path.parent / parent
    ppath = cand if cand.is_file() else (cand.with_suffix(".toml") if cand.with_suffix(".toml").is_file()
                                         else resolve_path(parent))
    return scn.merge(_read(ppath, depth + 1), raw)


def _int(raw, key, default, lo):
    v = raw.get(key, default)
    if not isinstance(v, int) or isinstance(v, bool) or v < lo:
        raise CampaignError(f"invalid value for {key!r}: expected an integer >= {lo}, got {v!r}")
    return v


def from_dict(raw: dict, base_dir: Path | None = None, name: str = "campaign") -> Campaign:
    unknown = set(raw) - TOP_KEYS
    if unknown:
        raise CampaignError(f"unknown campaign key(s) {sorted(unknown)}: expected {sorted(TOP_KEYS)}")
    base = raw.get("base")
    if not isinstance(base, str) or not base:
        raise CampaignError("invalid value for 'base': expected the name or path of a scenario")
    samples = _int(raw, "samples", 1, 1)
    seed = _int(raw, "seed", 0, 0)
    wall = raw.get("wall_time_limit", 3600.0)
    if not isinstance(wall, int | float) or isinstance(wall, bool) or wall <= 0:
        raise CampaignError(f"invalid value for 'wall_time_limit': expected seconds > 0, got {wall!r}")
    desc = raw.get("description", "")
    for key in ("set", "vary", "derive", "success"):
        if not isinstance(raw.get(key, {}), dict):
            raise CampaignError(f"invalid value for {key!r}: expected a table")
    fixed, vary_raw, success_raw = raw.get("set", {}), raw.get("vary", {}), raw.get("success", {})
    success = [parse_criterion(k, v) for k, v in success_raw.items()]
    vary: dict[str, Dist | Cases] = {k: (Cases(k, v) if isinstance(v, dict) and "cases" in v else Dist(k, v))
                                     for k, v in vary_raw.items()}
    try:
        derived = [(k, *derive.parse(k, v)) for k, v in raw.get("derive", {}).items()]
    except derive.DeriveError as e:
        raise CampaignError(str(e)) from None

    # the base scenario, resolved (every default filled in)
    bpath = (base_dir / base) if base_dir is not None else Path(base)
    bspec = str(bpath) if bpath.is_file() else (str(bpath.with_suffix(".toml")) if bpath.with_suffix(".toml").is_file()
                                                else base)
    try:
        base_sc, _ = scn.load(bspec)
    except scn.ScenarioError as e:
        raise CampaignError(f"invalid value for 'base': {e}") from None
    import msgspec

    doc = msgspec.to_builtins(base_sc)
    for k, v in fixed.items():
        for parts in expand(doc, k):
            _set(doc, parts, v)
    if fixed:  # resolved again: what [set] adds (e.g. a table in an array) has its defaults
        try:
            doc = msgspec.to_builtins(scn.from_dict(doc))
        except scn.ScenarioError as e:
            raise CampaignError(f"invalid value in 'set': {e}") from None
    # [vary] paths name something once [set] is applied (e.g. an element [set] adds)
    targets = {k: expand(doc, k) for k, d in vary.items() if isinstance(d, Dist)}
    for k, d in vary.items():
        if isinstance(d, Cases):
            d.check(doc)
        elif d.kind == "scale":
            for parts in targets[k]:
                apply_value(_get(doc, parts), {"scale": 1.0})  # the base value must be a number or vector
    for k, *_ in derived:
        expand(doc, k)

    grids = [(k, list(d.cases) if isinstance(d, Cases) else d.grid) for k, d in vary.items()
             if (d.grid if isinstance(d, Cases) else d.kind == "grid")]
    variants: list[Variant] = []
    seen: dict[str, str] = {}
    cells = list(itertools.product(*[g for _, g in grids])) if grids else [()]
    for c, cell in enumerate(cells):
        at_cell = dict(zip([k for k, _ in grids], cell))
        for s in range(samples):
            rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, c, s])))
            vdoc = copy.deepcopy(doc)
            values: dict = {}
            drawn_all = [(k, at_cell[k] if k in at_cell else d.draw(rng)) for k, d in vary.items()
                         if not isinstance(d, Cases)]
            dists = dict(drawn_all)
            for k, d in vary.items():  # in file order (the random draws were made in that order)
                if isinstance(d, Cases):
                    values.update(d.apply(vdoc, at_cell[k] if d.grid else d.draw_case(rng), rng))
                    continue
                drawn = dists[k]
                for parts in expand(vdoc, k):
                    _set(vdoc, parts, apply_value(_get(vdoc, parts), drawn))
                for suffix, cv in column_value(drawn).items():
                    values[k + suffix] = cv
            idx = len(variants)
            label = ", ".join(f"{k} = {v!r}" for k, v in values.items())
            try:
                for k, hname, args in derived:
                    val = derive.apply(hname, args, vdoc)
                    for parts in expand(vdoc, k):
                        _set(vdoc, parts, val)
                    if isinstance(val, int | float) and not isinstance(val, bool):
                        values[k] = val
                vsc = scn.from_dict(vdoc)
                make_plan(vsc)  # as `barlift check`: node kinds load, periods and topics fit
                text = scn.to_toml(vsc)
            except (scn.ScenarioError, derive.DeriveError) as e:
                raise CampaignError(f"variant {idx} ({label or 'the base'}) refused: {e}") from None
            h = hashlib.sha256(text.encode()).hexdigest()
            vname = f"v{idx:04d}-{h[:8]}"
            if h in seen:  # e.g. a grid and a choice that meet: run once
                continue
            seen[h] = vname
            variants.append(Variant(vname, idx, text, h, values))
    return Campaign(name=name, base=base, samples=samples, seed=seed, description=str(desc),
                    wall_time_limit=float(wall), fixed=dict(fixed), vary=vary, success=success, variants=variants)
