"""Reference paths and trajectories of the formation controller (paper Sections 4.1, 4.2, 6).

Pure models (no bus, no clock), in ``sims`` because the ground robots' ``[ugv.path]`` section
(:class:`PlanarPathParams`, part of :class:`barlift.sims.ground.UgvSection`) is defined here and
the controller, one layer up, uses the same definitions.

Two kinds of reference:

- :class:`BarTrajectory` — the bar g.c. reference ξ_ℓ*(t) of the navigation stage (3-D, a
  function of time), with its first three time derivatives (velocity, acceleration, jerk; the
  jerk is needed for ψ̇_i*, the rate of the UAVs' yaw references). The paper's eight (Section 6),
  ξ_ℓ*(t) = [12 cos(πt/T), −12 sin(2πt/T), 14 − 8t/T], T = 90 s, is the default.
  Kinds ``eight``, ``circle``, ``line``, ``lissajous`` are sums of sinusoids plus a linear drift
  (derivatives analytic); kind ``expr`` takes three expressions in ``t`` (see below).
- :class:`PlanarPath` — the robots' planar path ξ_m*(s) of Section 4.2 with tangent
  θ*(s) = atan2(y*'(s), x*'(s)), its rate dθ*/ds (= the curvature κ when s is the arc length)
  and the closest-point parameter s(t) = argmin_s ‖ξ_m(t) − ξ_m*(s)‖ with its rate
  ṡ = ξ̇_m·ξ*' / (‖ξ*'‖² − (ξ_m − ξ*)·ξ*'') (differentiating (ξ_m − ξ*(s))·ξ*'(s) = 0).
  The paper's robot path (NOTES §4) is the default: circle of radius 9 m centred at the origin,
  start (9, 0), counter-clockwise, v_m* = 0.5 m/s. Kinds ``circle`` and ``line`` (s = arc
  length), ``expr`` (x(s), y(s) expressions, s any parameter).

Expressions (``expr`` kinds) are a small safe language: numbers, the variable (``t`` or ``s``),
named constants (``pi``, ``e``, the trajectory's period ``T`` and any entry of ``constants``),
``+ - * / **`` and the functions sin cos tan exp log sqrt tanh sinh cosh arctan (atan) arcsin
(asin) arccos (acos) abs, optionally written ``np.sin`` / ``numpy.sin``. They are parsed once
(Python ``ast``, whitelisted nodes only, no attribute access, no names outside that list) and
differentiated exactly by forward-mode automatic differentiation on truncated Taylor series
(:class:`Jet`), so the derivatives are accurate to rounding.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable
from typing import Annotated, Literal

import msgspec
import numpy as np
from msgspec import Meta
from numba import njit

Vec2 = Annotated[list[float], Meta(min_length=2, max_length=2, description="2-vector, world x-y")]
Vec3 = Annotated[list[float], Meta(min_length=3, max_length=3, description="3-vector, world ENU")]
Pos = Annotated[float, Meta(gt=0.0)]


# ---------------------------------------------------------------------------------------------
# Truncated Taylor series (forward-mode AD of any order)
# ---------------------------------------------------------------------------------------------
class Jet:
    """Truncated Taylor series c[0] + c[1]h + ... + c[K]h^K of a function around a point.

    ``c[k] = f^(k)(x0)/k!``. Arithmetic and the elementary functions follow the usual
    recurrences, so evaluating an expression on ``Jet.variable(x0, K)`` gives its first K
    derivatives exactly (up to rounding). Plain floats mix freely with jets.
    """

    __slots__ = ("c",)

    def __init__(self, c):
        self.c = [float(x) for x in c]

    @staticmethod
    def variable(x0: float, order: int) -> Jet:
        return Jet([x0, 1.0] + [0.0] * (order - 1)) if order >= 1 else Jet([x0])

    @staticmethod
    def const(v: float, order: int) -> Jet:
        return Jet([v] + [0.0] * order)

    @property
    def order(self) -> int:
        return len(self.c) - 1

    def derivatives(self) -> list[float]:
        """[f, f', f'', ...] (value and derivatives up to the order)."""
        return [x * math.factorial(k) for k, x in enumerate(self.c)]

    # -- arithmetic ----------------------------------------------------------------------------
    def _lift(self, o) -> Jet:
        return o if isinstance(o, Jet) else Jet.const(float(o), self.order)

    def __add__(self, o):
        o = self._lift(o)
        return Jet([a + b for a, b in zip(self.c, o.c)])

    __radd__ = __add__

    def __neg__(self):
        return Jet([-a for a in self.c])

    def __pos__(self):
        return self

    def __sub__(self, o):
        return self + (-self._lift(o))

    def __rsub__(self, o):
        return self._lift(o) - self

    def __mul__(self, o):
        if not isinstance(o, Jet):
            f = float(o)
            return Jet([a * f for a in self.c])
        a, b = self.c, o.c
        return Jet([sum(a[j] * b[k - j] for j in range(k + 1)) for k in range(len(a))])

    __rmul__ = __mul__

    def __truediv__(self, o):
        if not isinstance(o, Jet):
            f = float(o)
            if f == 0.0:
                raise ZeroDivisionError("division by zero in expression")
            return Jet([a / f for a in self.c])
        a, b = self.c, o.c
        if b[0] == 0.0:
            raise ZeroDivisionError("division by zero in expression")
        out: list[float] = []
        for k in range(len(a)):
            out.append((a[k] - sum(b[j] * out[k - j] for j in range(1, k + 1))) / b[0])
        return Jet(out)

    def __rtruediv__(self, o):
        return self._lift(o) / self

    def __pow__(self, p):
        if isinstance(p, Jet):
            if all(x == 0.0 for x in p.c[1:]):
                return self ** p.c[0]
            return jexp(p * jlog(self))
        p = float(p)
        if p == int(p) and 0 <= p <= 16:
            out = Jet.const(1.0, self.order)
            for _ in range(int(p)):
                out = out * self
            return out
        a = self.c
        if a[0] == 0.0:
            raise ValueError("non-integer power of zero in expression (derivative undefined)")
        if a[0] < 0.0 and p != int(p):
            raise ValueError("non-integer power of a negative number in expression")
        y = [a[0] ** p]
        for k in range(1, len(a)):
            y.append(sum((p * j - (k - j)) * a[j] * y[k - j] for j in range(1, k + 1)) / (k * a[0]))
        return Jet(y)

    def __rpow__(self, base):
        return self._lift(base) ** self

    def deriv(self) -> Jet:
        """Jet of the derivative (one order less)."""
        return Jet([(k + 1) * self.c[k + 1] for k in range(self.order)]) if self.order else Jet([0.0])


def _integrate(f0: float, d: Jet, order: int) -> Jet:
    """Jet of order ``order`` with value f0 whose derivative has the jet d (order - 1)."""
    return Jet([f0] + [d.c[k - 1] / k for k in range(1, order + 1)])


def _via_derivative(f0: float, x: Jet, dfun: Callable[[Jet], Jet]) -> Jet:
    """f(x) from f(x0) = f0 and f'(x) = dfun(x): (f∘x)' = dfun(x)·x'."""
    if x.order == 0:
        return Jet([f0])
    xl = Jet(x.c[:-1])  # one order less suffices for the derivative
    return _integrate(f0, dfun(xl) * x.deriv(), x.order)


def jexp(x):
    if not isinstance(x, Jet):
        return math.exp(x)
    a = x.c
    e = [math.exp(a[0])]
    for k in range(1, len(a)):
        e.append(sum(j * a[j] * e[k - j] for j in range(1, k + 1)) / k)
    return Jet(e)


def jlog(x):
    if not isinstance(x, Jet):
        return math.log(x)
    a = x.c
    if a[0] <= 0.0:
        raise ValueError("log of a non-positive number in expression")
    out = [math.log(a[0])]
    for k in range(1, len(a)):
        out.append((a[k] - sum(j * out[j] * a[k - j] for j in range(1, k)) / k) / a[0])
    return Jet(out)


def _sincos(x: Jet) -> tuple[Jet, Jet]:
    a = x.c
    s, c = [math.sin(a[0])], [math.cos(a[0])]
    for k in range(1, len(a)):
        s.append(sum(j * a[j] * c[k - j] for j in range(1, k + 1)) / k)
        c.append(-sum(j * a[j] * s[k - j] for j in range(1, k + 1)) / k)
    return Jet(s), Jet(c)


def jsin(x):
    return _sincos(x)[0] if isinstance(x, Jet) else math.sin(x)


def jcos(x):
    return _sincos(x)[1] if isinstance(x, Jet) else math.cos(x)


def jtan(x):
    if not isinstance(x, Jet):
        return math.tan(x)
    s, c = _sincos(x)
    return s / c


def jsqrt(x):
    if not isinstance(x, Jet):
        return math.sqrt(x)
    return x**0.5


def jsinh(x):
    return (jexp(x) - jexp(-x)) * 0.5 if isinstance(x, Jet) else math.sinh(x)


def jcosh(x):
    return (jexp(x) + jexp(-x)) * 0.5 if isinstance(x, Jet) else math.cosh(x)


def jtanh(x):
    if not isinstance(x, Jet):
        return math.tanh(x)
    return _via_derivative(math.tanh(x.c[0]), x, lambda u: 1.0 - jtanh(u) * jtanh(u))


def jatan(x):
    if not isinstance(x, Jet):
        return math.atan(x)
    return _via_derivative(math.atan(x.c[0]), x, lambda u: 1.0 / (1.0 + u * u))


def jasin(x):
    if not isinstance(x, Jet):
        return math.asin(x)
    return _via_derivative(math.asin(x.c[0]), x, lambda u: (1.0 - u * u) ** -0.5)


def jacos(x):
    if not isinstance(x, Jet):
        return math.acos(x)
    return _via_derivative(math.acos(x.c[0]), x, lambda u: -((1.0 - u * u) ** -0.5))


def jabs(x):
    if not isinstance(x, Jet):
        return abs(x)
    return -x if x.c[0] < 0.0 else x


_FUNCS: dict[str, Callable] = {
    "sin": jsin, "cos": jcos, "tan": jtan, "exp": jexp, "log": jlog, "sqrt": jsqrt,
    "tanh": jtanh, "sinh": jsinh, "cosh": jcosh, "arctan": jatan, "atan": jatan,
    "arcsin": jasin, "asin": jasin, "arccos": jacos, "acos": jacos, "abs": jabs,
}
_BINOPS = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}


class ExpressionError(ValueError):
    """An expression was refused (names the field and what was expected)."""


class Expression:
    """A parsed scalar expression of one variable, evaluated with derivatives.

    ``Expression("12*cos(pi*t/T)", "t", {"T": 90.0}, field="x")``; ``e(t)`` gives the value,
    ``e.jet(t, K)`` the Taylor jet of order K (``.derivatives()`` = [f, f', ..., f^(K)]).
    """

    def __init__(self, text: str, var: str, constants: dict[str, float] | None = None, field: str = "expr"):
        self.text = text
        self.var = var
        self.field = field
        consts = {"pi": math.pi, "e": math.e}
        for k, v in (constants or {}).items():
            if not k.isidentifier() or k == var or k in _FUNCS:
                raise ExpressionError(f"{field}: invalid constant name {k!r}")
            consts[k] = float(v)
        self.constants = consts
        try:
            tree = ast.parse(text, mode="eval")
        except SyntaxError as e:
            raise ExpressionError(f"{field}: cannot parse expression {text!r}: {e.msg}") from None
        self._fn = self._compile(tree.body)
        try:  # evaluate once to catch unknown names early (and domain errors at 0)
            self._fn(0.0)
        except (ZeroDivisionError, ValueError, OverflowError):
            pass

    def _compile(self, node) -> Callable:
        f = self.field
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, int | float):
                raise ExpressionError(f"{f}: only numbers are allowed as literals, got {node.value!r}")
            v = float(node.value)
            return lambda x: v
        if isinstance(node, ast.Name):
            if node.id == self.var:
                return lambda x: x
            if node.id in self.constants:
                v = self.constants[node.id]
                return lambda x: v
            raise ExpressionError(
                f"{f}: unknown name {node.id!r} in {self.text!r}: expected the variable {self.var!r}, "
                f"a constant {sorted(self.constants)} or a function call"
            )
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            op, a, b = _BINOPS[type(node.op)], self._compile(node.left), self._compile(node.right)
            return lambda x: op(a(x), b(x))
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
            a = self._compile(node.operand)
            return (lambda x: -a(x)) if isinstance(node.op, ast.USub) else a
        if isinstance(node, ast.Call):
            fn = node.func
            name = None
            if isinstance(fn, ast.Name):
                name = fn.id
            elif isinstance(fn, ast.Attribute) and isinstance(fn.value, ast.Name) and fn.value.id in ("np", "numpy"):
                name = fn.attr
            if name not in _FUNCS or node.keywords or len(node.args) != 1:
                raise ExpressionError(
                    f"{f}: unsupported call in {self.text!r}: expected one of {sorted(_FUNCS)} with one argument"
                )
            g, a = _FUNCS[name], self._compile(node.args[0])
            return lambda x: g(a(x))
        raise ExpressionError(f"{f}: unsupported syntax {type(node).__name__} in {self.text!r}")

    def __call__(self, x: float) -> float:
        return float(self._fn(float(x)))

    def jet(self, x: float, order: int) -> Jet:
        r = self._fn(Jet.variable(float(x), order))
        return r if isinstance(r, Jet) else Jet.const(float(r), order)


# ---------------------------------------------------------------------------------------------
# Bar trajectory (navigation reference)
# ---------------------------------------------------------------------------------------------
class BarTrajectoryParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``[controller.trajectory]``: bar g.c. reference ξ_ℓ*(t) of the navigation stage.

    With c = ``center``, A = ``amplitude``, T = ``period``, D = ``drift`` (linear displacement per
    period, i.e. the velocity D/T is added to every kind):

    - ``eight`` (default, paper Section 6): [c_x + A_x cos(πt/T), c_y − A_y sin(2πt/T), c_z] + D t/T
      (defaults give [12 cos(πt/T), −12 sin(2πt/T), 14 − 8t/T], T = 90 s);
    - ``circle``: c + A_x [cos φ, sin φ, 0] + D t/T with φ = ``phase[0]`` + dir·2πt/T
      (dir = +1 counter-clockwise, ``direction``);
    - ``line``: c + D t/T;
    - ``lissajous``: c + [A_k sin(2π f_k t/T + φ_k)]_k + D t/T (``frequency`` f, ``phase`` φ);
    - ``expr``: [x(t), y(t), z(t)] from the expressions ``x``, ``y``, ``z`` (constants: pi, e, T and
      ``constants``).
    """

    kind: Literal["eight", "circle", "line", "lissajous", "expr"] = "eight"
    period: Annotated[float, Meta(gt=0.0, description="T, s")] = 90.0
    center: Vec3 = msgspec.field(default_factory=lambda: [0.0, 0.0, 14.0])
    amplitude: Vec3 = msgspec.field(default_factory=lambda: [12.0, 12.0, 0.0])
    drift: Annotated[list[float], Meta(min_length=3, max_length=3, description="displacement per period T, m")] = (
        msgspec.field(default_factory=lambda: [0.0, 0.0, -8.0])
    )
    frequency: Annotated[list[float], Meta(min_length=3, max_length=3, description="lissajous: cycles per T")] = (
        msgspec.field(default_factory=lambda: [1.0, 2.0, 0.0])
    )
    phase: Annotated[list[float], Meta(min_length=3, max_length=3, description="rad")] = msgspec.field(
        default_factory=lambda: [0.0, 0.0, 0.0]
    )
    direction: Literal[1, -1] = 1
    x: str = ""
    y: str = ""
    z: str = ""
    constants: dict[str, float] = {}
    #: heading (rad) used for the UAV/bar yaw references while the reference's horizontal
    #: speed is below 1e-6 m/s (e.g. a vertical line) and no earlier heading exists
    heading: float = 0.0
    #: end of the navigation trajectory, s (then the rendezvous stage flies the formation to
    #: the robots, barlift.controller.rendezvous). Unset: one full cycle of a periodic kind
    #: (eight 2T, circle T, lissajous T with integer frequencies), never for line / expr; inf:
    #: never. A descending reference also ends where it reaches the floor (controller.floor).
    end: Annotated[float, Meta(gt=0.0, description="end of the navigation trajectory, s (unset: one cycle of a periodic kind)")] | None = None

    def __post_init__(self):
        if self.kind == "expr":
            for f in ("x", "y", "z"):
                if not getattr(self, f).strip():
                    raise ValueError(f"controller.trajectory.{f}: kind 'expr' needs three expressions x, y, z in t")
            for f in ("x", "y", "z"):  # raises ExpressionError (a ValueError) naming the field
                Expression(getattr(self, f), "t", {"T": self.period, **self.constants}, f"controller.trajectory.{f}")


class BarTrajectory:
    """ξ_ℓ*(t) and its derivatives (pure)."""

    def __init__(self, params: BarTrajectoryParams | None = None):
        """params: :class:`BarTrajectoryParams` (default: the paper's eight)."""
        p = params or BarTrajectoryParams()
        self.params = p
        T = p.period
        c = np.array(p.center, float)
        A = np.array(p.amplitude, float)
        self._lin0 = c.copy()
        self._lin1 = np.array(p.drift, float) / T
        terms: list[tuple[int, float, float, float]] = []  # (axis, amplitude, omega, phase)
        self._expr = None
        if p.kind == "eight":
            terms += [(0, A[0], math.pi / T, 0.5 * math.pi), (1, -A[1], 2 * math.pi / T, 0.0)]
        elif p.kind == "circle":
            w = p.direction * 2 * math.pi / T
            terms += [(0, A[0], w, p.phase[0] + 0.5 * math.pi), (1, A[0], w, p.phase[0])]
        elif p.kind == "lissajous":
            for k in range(3):
                if A[k] != 0.0:
                    terms.append((k, A[k], 2 * math.pi * p.frequency[k] / T, p.phase[k]))
        elif p.kind == "expr":
            consts = {"T": T, **p.constants}
            self._expr = [Expression(getattr(p, f), "t", consts, f"controller.trajectory.{f}") for f in "xyz"]
        self._ax = np.array([t[0] for t in terms], dtype=int)
        self._A = np.array([t[1] for t in terms], float)
        self._w = np.array([t[2] for t in terms], float)
        self._ph = np.array([t[3] for t in terms], float)

    def evaluate(self, t: float) -> np.ndarray:
        """Input t (s). Returns D (4, 3): rows ξ_ℓ*, ξ̇_ℓ*, ξ̈_ℓ*, ξ⃛_ℓ* (m, m/s, m/s², m/s³), world."""
        if self._expr is not None:
            out = np.zeros((4, 3))
            for k, e in enumerate(self._expr):
                out[:, k] = e.jet(t, 3).derivatives()
            return out
        return _sinusoids(float(t), self._lin0, self._lin1, self._ax, self._A, self._w, self._ph)

    def position(self, t: float) -> np.ndarray:
        """ξ_ℓ*(t), (3,) m."""
        return self.evaluate(t)[0]


@njit(cache=True)
def _sinusoids(t, lin0, lin1, ax, A, w, ph):
    """D (4, 3) of c + D t/T + Σ_i A_i sin(ω_i t + φ_i) ê_ax(i) (:meth:`BarTrajectory.evaluate`)."""
    out = np.zeros((4, 3))
    for k in range(3):
        out[0, k] = lin0[k] + lin1[k] * t
        out[1, k] = lin1[k]
    for i in range(A.size):
        arg = w[i] * t + ph[i]
        s, c = math.sin(arg), math.cos(arg)
        Aw = A[i] * w[i]
        k = ax[i]
        out[0, k] += A[i] * s
        out[1, k] += Aw * c
        out[2, k] += -Aw * w[i] * s
        out[3, k] += -Aw * (w[i] * w[i]) * c
    return out


# ---------------------------------------------------------------------------------------------
# Robots' planar path (landing stage, Section 4.2)
# ---------------------------------------------------------------------------------------------
class PlanarPathParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``[ugv.path]``: planar path ξ_m*(s) of the robots' midpoint and the speed v_m* along it.

    - ``circle`` (default, NOTES §4): centre c, radius R, start angle φ0 (the start point is
      c + R[cos φ0, sin φ0]), ``direction`` ccw/cw; s = arc length from the start point.
    - ``line``: ``start`` + s [cos h, sin h], h = ``heading``; s = arc length.
    - ``expr``: [x(s), y(s)] from the expressions ``x``, ``y`` in ``s`` (constants: pi, e and
      ``constants``); the robots move toward increasing s; the closest point is searched first
      over ``s_range`` (then tracked locally).
    """

    kind: Literal["circle", "line", "expr"] = "circle"
    speed: Annotated[float, Meta(gt=0.0, le=5.0, description="v_m*, m/s along the path")] = 0.5
    center: Vec2 = msgspec.field(default_factory=lambda: [0.0, 0.0])
    radius: Annotated[float, Meta(gt=0.0, description="circle radius, m")] = 9.0
    start_angle: Annotated[float, Meta(description="circle: angle of the start point from +x, rad")] = 0.0
    direction: Literal["ccw", "cw"] = "ccw"
    start: Vec2 = msgspec.field(default_factory=lambda: [0.0, 0.0])
    heading: Annotated[float, Meta(description="line: direction, rad from +x")] = 0.0
    x: str = ""
    y: str = ""
    constants: dict[str, float] = {}
    s_range: Annotated[list[float], Meta(min_length=2, max_length=2, description="expr: [s0, s1] searched first")] = (
        msgspec.field(default_factory=lambda: [0.0, 1.0])
    )

    def __post_init__(self):
        if self.kind == "expr":
            for f in ("x", "y"):
                if not getattr(self, f).strip():
                    raise ValueError(f"ugv.path.{f}: kind 'expr' needs two expressions x, y in s")
                Expression(getattr(self, f), "s", self.constants, f"ugv.path.{f}")
            if not self.s_range[1] > self.s_range[0]:
                raise ValueError(f"ugv.path.s_range: expected [s0, s1] with s1 > s0, got {self.s_range}")


class PlanarPath:
    """ξ_m*(s), θ*(s), dθ*/ds and the closest-point parameter s(t) (pure, but remembers the
    last closest point to track it continuously)."""

    def __init__(self, params: PlanarPathParams | None = None):
        """params: :class:`PlanarPathParams` (default: the paper's circle)."""
        p = params or PlanarPathParams()
        self.params = p
        self.speed = p.speed
        self._c = np.array(p.center, float)
        self._cxy = tuple(self._c.tolist())
        self._dir = 1.0 if p.direction == "ccw" else -1.0
        #: (R, direction, start angle, centre x, centre y) of the circle kind (:func:`_circle`)
        self._circle = (float(p.radius), self._dir, float(p.start_angle), *self._cxy)
        self._u = np.array([math.cos(p.heading), math.sin(p.heading)])
        self._ex = None
        if p.kind == "expr":
            self._ex = [Expression(getattr(p, f), "s", p.constants, f"ugv.path.{f}") for f in ("x", "y")]
        self._s: float | None = None

    def derivatives(self, s: float) -> np.ndarray:
        """Input s. Returns D (3, 2): rows ξ_m*(s), ξ_m*'(s), ξ_m*''(s) (m, m per unit s, ...)."""
        p = self.params
        if p.kind == "circle":
            return _circle(float(s), *self._circle)
        if p.kind == "line":
            start = np.array(p.start, float)
            return np.array([start + s * self._u, self._u, [0.0, 0.0]])
        out = np.zeros((3, 2))
        for k, e in enumerate(self._ex):
            out[:, k] = e.jet(s, 2).derivatives()
        return out

    def point(self, s: float) -> np.ndarray:
        """ξ_m*(s), (2,) m."""
        return self.derivatives(s)[0]

    def tangent(self, s: float) -> float:
        """θ*(s) = atan2(y*', x*'), rad."""
        d1 = self.derivatives(s)[1]
        return math.atan2(d1[1], d1[0])

    def dtheta_ds(self, s: float) -> float:
        """dθ*/ds = (x'y'' − y'x'')/(x'² + y'²) (the signed curvature κ when s is the arc length)."""
        return _dtheta_ds(self.derivatives(s))

    def closest(self, xi: np.ndarray, s_guess: float | None = None) -> float:
        """Closest-point parameter s = argmin ‖xi − ξ_m*(s)‖ (xi (2,) m), tracked from the last
        call (or ``s_guess``) so that s is continuous in time (laps of a circle accumulate)."""
        p = self.params
        xi = np.asarray(xi, float)
        s0 = self._s if s_guess is None else s_guess
        if p.kind == "circle":
            R, d = p.radius, self._dir
            (x, y), (cx, cy) = xi.tolist(), self._cxy
            phi = math.atan2(y - cy, x - cx)
            s = d * R * (phi - p.start_angle)
            period = 2 * math.pi * R
            ref = 0.0 if s0 is None else s0
            s = s + period * round((ref - s) / period)
        elif p.kind == "line":
            s = float((xi - np.array(p.start, float)) @ self._u)
        else:
            if s0 is None:
                grid = np.linspace(p.s_range[0], p.s_range[1], 2001)
                pts = np.array([[self._ex[0](g), self._ex[1](g)] for g in grid])
                s = float(grid[np.argmin(((pts - xi) ** 2).sum(1))])
            else:
                s = float(s0)
            for _ in range(20):  # Newton on g(s) = (ξ*(s) − xi)·ξ*'(s) = 0
                P, d1, d2 = self.derivatives(s)
                g = (P - xi) @ d1
                dg = d1 @ d1 + (P - xi) @ d2
                if dg <= 1e-12 * max(1.0, d1 @ d1):
                    dg = d1 @ d1
                if dg <= 0.0:
                    break
                step = -g / dg
                s += step
                if abs(step) < 1e-12 * max(1.0, abs(s)):
                    break
        self._s = s
        return s

    def s_rate(self, s: float, xi: np.ndarray, xi_dot: np.ndarray) -> float:
        """ṡ = ξ̇_m·ξ*' / (‖ξ*'‖² − (ξ_m − ξ*)·ξ*'') at the closest point s (xi, xi_dot (2,))."""
        return _path_rates(self.derivatives(s), np.ascontiguousarray(xi, dtype=np.float64),
                           np.ascontiguousarray(xi_dot, dtype=np.float64))[0]

    def track(self, xi: np.ndarray, xi_dot: np.ndarray) -> tuple[float, float, np.ndarray, float]:
        """:meth:`closest`, :meth:`s_rate`, :meth:`derivatives` and :meth:`dtheta_ds` at once:
        (s, ṡ, D (3, 2) at s, dθ*/ds) for the robots' midpoint xi and its velocity xi_dot (2,)."""
        s = self.closest(xi)
        xi, xi_dot = np.ascontiguousarray(xi, dtype=np.float64), np.ascontiguousarray(xi_dot, dtype=np.float64)
        if self.params.kind == "circle":
            D, s_dot, dtheta = _circle_track(float(s), *self._circle, xi, xi_dot)
        else:
            D = self.derivatives(s)
            s_dot, dtheta = _path_rates(D, xi, xi_dot)
        return s, s_dot, D, dtheta

    def reset(self, s: float | None = None) -> None:
        """Forget (or set) the tracked closest point."""
        self._s = s


@njit(cache=True)
def _s_rate(D, xi, xi_dot):
    """ṡ of :meth:`PlanarPath.s_rate` from D (3, 2) = [ξ*, ξ*', ξ*''] at s."""
    P, d1, d2 = D[0], D[1], D[2]
    n2 = d1 @ d1
    den = n2 - (xi - P) @ d2
    if den < 0.1 * n2:  # near the evolute: the closest point is ill-defined
        den = n2
    return xi_dot @ d1 / den if den > 0 else 0.0


@njit(cache=True)
def _dtheta_ds(D):
    """dθ*/ds of :meth:`PlanarPath.dtheta_ds` from D (3, 2) = [ξ*, ξ*', ξ*''] at s."""
    d1, d2 = D[1], D[2]
    n2 = d1 @ d1
    return (d1[0] * d2[1] - d1[1] * d2[0]) / n2 if n2 > 0 else 0.0


@njit(cache=True)
def _path_rates(D, xi, xi_dot):
    """(ṡ, dθ*/ds) of :meth:`PlanarPath.s_rate` and :meth:`PlanarPath.dtheta_ds` from D (3, 2)."""
    return _s_rate(D, xi, xi_dot), _dtheta_ds(D)


@njit(cache=True)
def _circle(s, R, d, start, cx, cy):
    """D (3, 2) = [ξ_m*(s), ξ_m*'(s), ξ_m*''(s)] of the circle kind (:meth:`PlanarPath.derivatives`):
    centre (cx, cy), radius R, direction d (+1 ccw), start angle; s = arc length."""
    phi = start + d * s / R
    c, sn = math.cos(phi), math.sin(phi)
    D = np.empty((3, 2))
    D[0, 0], D[0, 1] = cx + R * c, cy + R * sn
    D[1, 0], D[1, 1] = -d * sn, d * c
    D[2, 0], D[2, 1] = -c / R, -sn / R
    return D


@njit(cache=True)
def _circle_track(s, R, d, start, cx, cy, xi, xi_dot):
    """(D, ṡ, dθ*/ds) of :meth:`PlanarPath.track` for the circle kind (:func:`_circle`, :func:`_path_rates`)."""
    D = _circle(s, R, d, start, cx, cy)
    s_dot, dtheta = _path_rates(D, xi, xi_dot)
    return D, s_dot, dtheta
