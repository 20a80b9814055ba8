"""Spatially uniform wind: steady segments, 1 − cos gusts and Dryden turbulence (DESIGN §3).

The wind is one world-frame vector for every body, a function of time only:

    w(t) = Σ segments(t) + Σ gusts(t) + turbulence(t)

- Steady segments (``[[env.wind.segments]]``): a constant velocity on [start, end], with
  optional (1 − cos)/2 ramps of ``ramp`` seconds inside the segment at both ends. The paper's
  wind (NOTES §4: 5.5 m/s toward +x for 30 s ≤ t ≤ 90 s) is the default.
- Gusts (``[[env.wind.gusts]]``): ``shape = "1-cos"`` is the discrete gust
  A·(1 − cos(2π τ/d))/2 for 0 ≤ τ = t − onset ≤ d; ``shape = "ramp"`` rises as
  A·(1 − cos(π τ/d))/2 over d, holds A for ``hold`` s (forever if unset), then falls back over d.
- Dryden turbulence (``[env.turbulence]``), MIL-F-8785C low-altitude model (h < 1000 ft), with
  h in ft and W20 the wind speed at 20 ft:
  L_w = h, L_u = L_v = h/(0.177 + 0.000823 h)^1.2;
  σ_w = 0.1 W20, σ_u = σ_v = σ_w/(0.177 + 0.000823 h)^0.4;
  or explicit σ_u,v,w and L_u,v,w. Shaping filters at airspeed V (MIL-F-8785C):
  H_u(s) = σ_u √(2L_u/(πV)) / (1 + (L_u/V)s),
  H_v(s) = σ_v √(L_v/(πV)) (1 + √3 (L_v/V)s)/(1 + (L_v/V)s)², H_w likewise with L_w, σ_w,
  driven by white noise of one-sided spectral density 1 in that normalisation (two-sided
  intensity π), so that σ² = ∫₀^∞ Φ(ω)dω. The filters are discretised exactly at the sample
  period (zero-order sampling of the continuous process: A_d = e^{AΔt}, Q_d by Van Loan) and
  started from their stationary distribution, so every sample has exactly the Dryden
  variance and autocorrelation R_u(τ) = σ_u² e^{−Vτ/L_u}, R_v(τ) = σ_v² e^{−Vτ/L_v}(1 − Vτ/(2L_v)).
  Axes: u along the horizontal direction ``direction`` (rad from +x, counter-clockwise), v
  horizontal and 90° to its left, w up (world ENU). The noise comes from ``numpy`` PCG64 seeded
  by the scenario seed: the same seed and period give the same wind.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec
import numba
import numpy as np
from msgspec import Meta

Vec3 = Annotated[list[float], Meta(min_length=3, max_length=3, description="3-vector, world ENU")]
_FT = 0.3048


class WindSegment(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """A steady wind on [start, end] (s), with optional (1 − cos)/2 ramps of ``ramp`` s inside."""

    start: Annotated[float, Meta(ge=0.0, description="s")] = 0.0
    end: Annotated[float, Meta(ge=0.0, description="s; unset = never ends")] | None = None
    velocity: Vec3 = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    ramp: Annotated[float, Meta(ge=0.0, description="rise and fall time, s (0 = step)")] = 0.0

    def __post_init__(self):
        if self.end is not None:
            if self.end < self.start:
                raise ValueError(f"wind segment 'end' ({self.end} s) must be >= 'start' ({self.start} s)")
            if 2.0 * self.ramp > self.end - self.start:
                raise ValueError(
                    f"wind segment 'ramp' ({self.ramp} s) must be at most half the segment "
                    f"({self.end - self.start} s)"
                )
        if not all(math.isfinite(x) for x in self.velocity):
            raise ValueError(f"wind segment 'velocity' must be finite, got {self.velocity}")


class GustParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """A gust: ``1-cos`` bump of length ``duration`` or ``ramp`` rise / hold / fall."""

    onset: Annotated[float, Meta(ge=0.0, description="s")]
    duration: Annotated[float, Meta(gt=0.0, description="bump length, or rise (and fall) time, s")]
    amplitude: Vec3
    shape: Literal["1-cos", "ramp"] = "1-cos"
    hold: Annotated[float, Meta(ge=0.0, description="ramp: time at full amplitude, s; unset = forever")] | None = None

    def __post_init__(self):
        if not all(math.isfinite(x) for x in self.amplitude):
            raise ValueError(f"gust 'amplitude' must be finite, got {self.amplitude}")
        if self.shape == "1-cos" and self.hold is not None:
            raise ValueError("gust field 'hold' applies only to shape = 'ramp'")


def _paper_segments() -> list[WindSegment]:
    return [WindSegment(start=30.0, end=90.0, velocity=[5.5, 0.0, 0.0])]


class WindParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``[env.wind]``: steady segments and gusts (default: the paper's 5.5 m/s toward +x, 30–90 s)."""

    segments: list[WindSegment] = msgspec.field(default_factory=_paper_segments)
    gusts: list[GustParams] = []


class TurbulenceParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """``[env.turbulence]``: Dryden turbulence (MIL-F-8785C, low altitude), off by default.

    Intensities: ``sigma`` = [σ_u, σ_v, σ_w] if given, else from ``wind_20ft``. Scales:
    ``length`` = [L_u, L_v, L_w] if given, else from ``altitude``.
    """

    enabled: bool = False
    airspeed: Annotated[float, Meta(gt=0.0, le=200.0, description="reference airspeed V, m/s")] = 5.5
    altitude: Annotated[
        float, Meta(ge=3.048, le=304.8, description="reference altitude, m (low-altitude model: 10–1000 ft)")
    ] = 14.0
    wind_20ft: Annotated[float, Meta(ge=0.0, le=50.0, description="wind speed at 20 ft, m/s (7.7 = light)")] = 7.7
    sigma: Annotated[list[Annotated[float, Meta(ge=0.0)]], Meta(min_length=3, max_length=3)] | None = None
    length: Annotated[list[Annotated[float, Meta(gt=0.0)]], Meta(min_length=3, max_length=3)] | None = None
    direction: Annotated[float, Meta(description="heading of the u axis, rad from +x (ENU)")] = 0.0
    start: Annotated[float, Meta(ge=0.0, description="turbulence on from this time, s")] = 0.0
    end: Annotated[float, Meta(ge=0.0, description="and off after this time, s; unset = never")] | None = None

    def __post_init__(self):
        if self.end is not None and self.end < self.start:
            raise ValueError(f"turbulence 'end' ({self.end} s) must be >= 'start' ({self.start} s)")


def dryden_scales(p: TurbulenceParams) -> tuple[np.ndarray, np.ndarray]:
    """Intensities σ (3,) m/s and scales L (3,) m of [u, v, w] (MIL-F-8785C low altitude)."""
    h = p.altitude / _FT
    f = 0.177 + 0.000823 * h
    if p.sigma is not None:
        sigma = np.array(p.sigma, dtype=float)
    else:
        sw = 0.1 * p.wind_20ft
        su = sw / f**0.4
        sigma = np.array([su, su, sw])
    if p.length is not None:
        length = np.array(p.length, dtype=float)
    else:
        lu = h / f**1.2 * _FT
        length = np.array([lu, lu, p.altitude])
    return sigma, length


def dryden_state_space(sigma: float, L: float, V: float, lateral: bool):
    """Continuous shaping filter (A, B, C) of one Dryden component; noise intensity π.

    u (lateral=False): H = σ√(2L/(πV))/(1 + Ts); v, w (lateral=True):
    H = σ√(L/(πV))(1 + √3 Ts)/(1 + Ts)², T = L/V. Returns A (n, n), B (n,), C (n,).
    """
    T = L / V
    if not lateral:
        K = sigma * math.sqrt(2.0 * L / (math.pi * V))
        return np.array([[-1.0 / T]]), np.array([1.0]), np.array([K / T])
    K = sigma * math.sqrt(L / (math.pi * V))
    A = np.array([[0.0, 1.0], [-1.0 / T**2, -2.0 / T]])
    return A, np.array([0.0, 1.0]), np.array([K / T**2, K * math.sqrt(3.0) / T])


NOISE_INTENSITY = math.pi  # two-sided intensity of the driving white noise (MIL normalisation)


def _bbt(B: np.ndarray, n: int) -> np.ndarray:
    Bm = np.asarray(B, dtype=float).reshape(n, -1)
    return Bm @ Bm.T


def stationary_covariance(A: np.ndarray, B: np.ndarray, q: float = NOISE_INTENSITY) -> np.ndarray:
    """P (n, n) solving A P + P Aᵀ + q B Bᵀ = 0 (B (n,) or (n, m))."""
    import scipy.linalg  # here: only turbulence needs it, and it takes 0.1–0.2 s to import

    return scipy.linalg.solve_continuous_lyapunov(A, -q * _bbt(B, A.shape[0]))


def discretize(A: np.ndarray, B: np.ndarray, dt: float, q: float = NOISE_INTENSITY):
    """Exact sampling at period dt (s) of dx = A x dt + B dW, W of intensity q.

    Returns (A_d = e^{A dt} (n, n), Q_d (n, n) the covariance of the noise added per step),
    by Van Loan's method."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = q * _bbt(B, n)
    M[n:, n:] = A.T
    import scipy.linalg

    E = scipy.linalg.expm(M * dt)
    Ad = E[n:, n:].T
    Qd = Ad @ E[:n, n:]
    return Ad, 0.5 * (Qd + Qd.T)


def _psd_sqrt(Q: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(Q)
    return V * np.sqrt(np.clip(w, 0.0, None))


@numba.njit(cache=True)
def _run_filters(Ad, S, C, x, noise, out):  # pragma: no cover - compiled
    n = noise.shape[0]
    m = x.shape[0]
    for k in range(n):
        xn = np.zeros(m)
        for i in range(m):
            acc = 0.0
            for j in range(m):
                acc += Ad[i, j] * x[j] + S[i, j] * noise[k, j]
            xn[i] = acc
        x[:] = xn
        for c in range(3):
            acc = 0.0
            for j in range(m):
                acc += C[c, j] * x[j]
            out[k, c] = acc


class DrydenTurbulence:
    """Dryden turbulence sampled at a fixed period (pure; seeded)."""

    def __init__(self, params: TurbulenceParams, seed: int = 0):
        """params: :class:`TurbulenceParams`; seed: integer (the scenario's ``run.seed``).

        The filter state starts from its stationary distribution (first sample already has
        the Dryden statistics)."""
        self.params = params
        self.sigma, self.length = dryden_scales(params)
        V = params.airspeed
        blocks = [dryden_state_space(self.sigma[c], self.length[c], V, lateral=c > 0) for c in range(3)]
        import scipy.linalg

        self._A = scipy.linalg.block_diag(*[b[0] for b in blocks])
        self._B = scipy.linalg.block_diag(*[b[1][:, None] for b in blocks])  # (5, 3)
        m = self._A.shape[0]
        self._C = np.zeros((3, m))
        col = 0
        for c, b in enumerate(blocks):
            self._C[c, col : col + len(b[2])] = b[2]
            col += len(b[2])
        self._P = stationary_covariance(self._A, self._B)
        self.rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(0x7475,))))
        self._x = _psd_sqrt(self._P) @ self.rng.standard_normal(m)
        self._disc: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        psi = params.direction
        self._R = np.array([[math.cos(psi), -math.sin(psi), 0.0], [math.sin(psi), math.cos(psi), 0.0], [0.0, 0.0, 1.0]])

    def _discrete(self, dt: float):
        key = round(dt, 12)
        if key not in self._disc:
            if not (dt > 0.0 and math.isfinite(dt)):
                raise ValueError(f"turbulence period dt must be positive and finite, got {dt}")
            if len(self._disc) >= 64:  # jittery realtime periods: keep the cache bounded
                self._disc.clear()
            Ad, Qd = discretize(self._A, self._B, dt)
            self._disc[key] = (np.ascontiguousarray(Ad), np.ascontiguousarray(_psd_sqrt(Qd)))
        return self._disc[key]

    def variance(self) -> np.ndarray:
        """Stationary variance of [u, v, w] of the filters (m²/s²), = σ² by construction."""
        return np.einsum("ij,jk,ik->i", self._C, self._P, self._C)

    def components(self) -> np.ndarray:
        """Current [u, v, w] (m/s) along the turbulence axes."""
        return self._C @ self._x

    def velocity(self) -> np.ndarray:
        """Current turbulence velocity (3,), world ENU, m/s."""
        return self._R @ self.components()

    def step(self, dt: float) -> np.ndarray:
        """Advance one period dt (s). Returns the turbulence velocity (3,), world ENU, m/s."""
        return self.generate(1, dt)[0]

    def generate(self, n: int, dt: float, world: bool = True) -> np.ndarray:
        """Advance n periods of dt (s); identical to n calls of :meth:`step`.

        Returns (n, 3) m/s: world ENU if ``world`` else [u, v, w] along the turbulence axes.
        """
        Ad, S = self._discrete(dt)
        noise = self.rng.standard_normal((n, self._x.shape[0]))
        out = np.empty((n, 3))
        _run_filters(Ad, S, self._C, self._x, noise, out)
        return out @ self._R.T if world else out


class Wind:
    """The whole wind: schedule (segments + gusts) plus optional turbulence (pure)."""

    def __init__(self, wind: WindParams, turbulence: TurbulenceParams | None = None, seed: int = 0):
        """wind: ``[env.wind]``; turbulence: ``[env.turbulence]`` (None or disabled = none);
        seed: the scenario's ``run.seed``."""
        self.params = wind
        tp = turbulence
        self.turbulence = DrydenTurbulence(tp, seed) if tp is not None and tp.enabled else None
        self._tp = tp

    def steady(self, t: float) -> np.ndarray:
        """Deterministic part at time t (s): segments + gusts, (3,) world ENU, m/s."""
        return np.array(self._steady(t))

    def _steady(self, t: float) -> list[float]:
        """:meth:`steady` as a list of floats (summed in the same order, element by element)."""
        w0 = w1 = w2 = 0.0
        for s in self.params.segments:
            f = _segment_factor(s, t)
            v = s.velocity
            w0, w1, w2 = w0 + v[0] * f, w1 + v[1] * f, w2 + v[2] * f
        for g in self.params.gusts:
            f = _gust_factor(g, t)
            v = g.amplitude
            w0, w1, w2 = w0 + v[0] * f, w1 + v[1] * f, w2 + v[2] * f
        return [float(w0), float(w1), float(w2)]

    def _turb_on(self, t: float) -> bool:
        tp = self._tp
        return t >= tp.start and (tp.end is None or t <= tp.end)

    def initial(self) -> np.ndarray:
        """Wind at t = 0, (3,) world ENU, m/s."""
        w = self.steady(0.0)
        if self.turbulence is not None and self._turb_on(0.0):
            w += self.turbulence.velocity()
        return w

    def step(self, t: float, dt: float) -> np.ndarray:
        """Advance from t to t + dt (s). Returns the wind at t + dt, (3,) world ENU, m/s.

        The turbulence filters run at every step (on or off) so the gating window does not
        change the noise sequence."""
        return np.array(self.step_list(t, dt))

    def step_list(self, t: float, dt: float) -> list[float]:
        """:meth:`step` with the wind returned as a list of floats (the ``env/wind`` field)."""
        t1 = t + dt
        w = self._steady(t1)
        if self.turbulence is not None:
            turb = self.turbulence.step(dt).tolist()
            if self._turb_on(t1):
                w = [w[0] + turb[0], w[1] + turb[1], w[2] + turb[2]]
        return w


def _segment_factor(s: WindSegment, t: float) -> float:
    if t < s.start or (s.end is not None and t > s.end):
        return 0.0
    if s.ramp <= 0.0:
        return 1.0
    tau = t - s.start
    f = 1.0 if tau >= s.ramp else 0.5 * (1.0 - math.cos(math.pi * tau / s.ramp))
    if s.end is not None:
        rem = s.end - t
        if rem < s.ramp:
            f = min(f, 0.5 * (1.0 - math.cos(math.pi * rem / s.ramp)))
    return f


def _gust_factor(g: GustParams, t: float) -> float:
    tau = t - g.onset
    d = g.duration
    if tau < 0.0:
        return 0.0
    if g.shape == "1-cos":
        return 0.5 * (1.0 - math.cos(2.0 * math.pi * tau / d)) if tau <= d else 0.0
    if tau < d:
        return 0.5 * (1.0 - math.cos(math.pi * tau / d))
    if g.hold is None:
        return 1.0
    tau -= d + g.hold
    if tau <= 0.0:
        return 1.0
    return 0.5 * (1.0 + math.cos(math.pi * tau / d)) if tau < d else 0.0
