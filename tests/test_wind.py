"""Wind: schedule, gusts, Dryden turbulence (MIL-F-8785C low altitude)."""

import math

import msgspec
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from barlift.sims.wind import (
    DrydenTurbulence,
    GustParams,
    TurbulenceParams,
    Wind,
    WindParams,
    WindSegment,
    _gust_factor,
    _segment_factor,
    discretize,
    dryden_scales,
    dryden_state_space,
    stationary_covariance,
)


def test_default_is_the_paper_wind():
    w = Wind(WindParams())
    assert np.allclose(w.steady(29.99), 0.0)
    for t in (30.0, 45.0, 90.0):
        assert np.allclose(w.steady(t), [5.5, 0.0, 0.0])
    assert np.allclose(w.steady(90.01), 0.0)


def test_one_minus_cos_gust_shape():
    g = GustParams(onset=10.0, duration=4.0, amplitude=[2.0, -1.0, 0.5])
    w = Wind(WindParams(segments=[], gusts=[g]))
    A = np.array(g.amplitude)
    assert np.allclose(w.steady(10.0), 0) and np.allclose(w.steady(14.0), 0, atol=1e-12)
    assert np.allclose(w.steady(12.0), A)  # peak at mid-gust
    assert np.allclose(w.steady(11.0), 0.5 * A)
    ts = np.linspace(9, 15, 60001)
    vals = np.array([w.steady(t) for t in ts[::10]])
    # integral of A(1 − cos)/2 over the duration is A·d/2
    assert np.allclose(np.trapezoid(vals, ts[::10], axis=0), A * 2.0, rtol=1e-4)


def test_ramp_gust_rises_holds_and_falls():
    g = GustParams(onset=5.0, duration=2.0, amplitude=[0.0, 3.0, 0.0], shape="ramp", hold=10.0)
    w = Wind(WindParams(segments=[], gusts=[g]))
    assert w.steady(6.0)[1] == pytest.approx(1.5)
    assert w.steady(7.0)[1] == pytest.approx(3.0) and w.steady(16.9)[1] == pytest.approx(3.0)
    assert w.steady(18.0)[1] == pytest.approx(1.5)
    assert w.steady(19.0)[1] == pytest.approx(0.0, abs=1e-12) and w.steady(25.0)[1] == 0.0
    forever = Wind(WindParams(segments=[], gusts=[GustParams(onset=0, duration=1, amplitude=[1, 0, 0], shape="ramp")]))
    assert forever.steady(1e4)[0] == 1.0


def test_segment_ramps_are_continuous():
    s = WindSegment(start=10.0, end=20.0, velocity=[4.0, 0.0, 0.0], ramp=2.0)
    w = Wind(WindParams(segments=[s]))
    ts = np.arange(9.0, 21.0, 0.001)
    x = np.array([w.steady(t)[0] for t in ts])
    assert np.max(np.abs(np.diff(x))) < 4.0 * math.pi / 4 * 0.001 * 1.01  # max slope A·π/(2·ramp)
    assert x[ts.searchsorted(15.0)] == 4.0 and w.steady(11.0)[0] == pytest.approx(2.0)


def test_bad_values_are_refused_naming_the_field():
    with pytest.raises(msgspec.ValidationError, match="ramp"):
        msgspec.convert({"start": 0, "end": 1, "ramp": 0.6}, WindSegment)
    with pytest.raises(msgspec.ValidationError, match="altitude"):
        msgspec.convert({"altitude": 1000.0}, TurbulenceParams)
    with pytest.raises(msgspec.ValidationError, match="hold"):
        msgspec.convert({"onset": 0, "duration": 1, "amplitude": [1, 0, 0], "hold": 2}, GustParams)


def test_mil_scales_become_isotropic_at_1000_ft_and_follow_the_cascade_law():
    h = 1000 * 0.3048
    s, L = dryden_scales(TurbulenceParams(altitude=h, wind_20ft=10.0))
    assert np.allclose(L, h) and np.allclose(s, 1.0)  # σ_w = 0.1 W20, all equal at 1000 ft
    s, L = dryden_scales(TurbulenceParams(altitude=14.0, wind_20ft=7.7))
    assert L[2] == 14.0 and s[2] == pytest.approx(0.77)
    assert L[0] == L[1] > L[2] and s[0] == s[1] > s[2]
    # σ_u/σ_w = f^-0.4 and L_u/L_w = f^-1.2: σ²/L^(2/3) is the same for every axis
    assert s[0] / s[2] == pytest.approx((L[0] / L[2]) ** (1 / 3), rel=1e-12)
    # explicit values override
    s, L = dryden_scales(TurbulenceParams(sigma=[1, 2, 3], length=[4, 5, 6]))
    assert list(s) == [1, 2, 3] and list(L) == [4, 5, 6]


@pytest.mark.parametrize("lateral", [False, True])
def test_filter_normalisation_gives_the_configured_variance(lateral):
    # MIL transfer functions with unit one-sided input spectrum: σ² = ∫₀^∞ |H(jω)|² dω
    sigma, L, V = 1.7, 30.0, 12.0
    A, B, C = dryden_state_space(sigma, L, V, lateral)
    P = stationary_covariance(A, B)
    assert C @ P @ C == pytest.approx(sigma**2, rel=1e-10)
    # the exact discretisation preserves the stationary covariance: P = A_d P A_dᵀ + Q_d
    Ad, Qd = discretize(A, B, 0.01)
    assert np.allclose(Ad @ P @ Ad.T + Qd, P, rtol=1e-9, atol=1e-12)


def _autocorr(x, nlag):
    x = x - x.mean()
    n = len(x)
    f = np.fft.rfft(x, 2 * n)
    r = np.fft.irfft(f * np.conj(f))[:nlag] / np.arange(n, n - nlag, -1)
    return r / r[0]


def test_dryden_sample_statistics_match_the_configuration():
    V = 10.0
    sigma = np.array([1.0, 0.8, 0.5])
    length = np.array([20.0, 10.0, 5.0])
    p = TurbulenceParams(enabled=True, airspeed=V, sigma=sigma.tolist(), length=length.tolist(), direction=0.0)
    dt = 0.05
    turb = DrydenTurbulence(p, seed=7)
    uvw = turb.generate(200_000, dt, world=False)  # 10 000 s = 5000 L_u/V
    std = uvw.std(axis=0)
    assert np.allclose(std, sigma, rtol=0.10)
    for c in range(3):
        T = length[c] / V
        nlag = int(1.5 * T / dt)
        rho = _autocorr(uvw[:, c], nlag)
        tau = dt * np.arange(nlag)

        def model(Lc, c=c, tau=tau):
            x = V * tau / Lc
            return np.exp(-x) if c == 0 else np.exp(-x) * (1 - 0.5 * x)

        fit = minimize_scalar(lambda Lc, rho=rho: np.sum((model(Lc) - rho) ** 2), bounds=(0.2 * length[c], 5 * length[c]),
                              method="bounded")
        assert fit.x == pytest.approx(length[c], rel=0.10)
    # axes: u along 'direction', v to its left, w up
    p2 = msgspec.structs.replace(p, direction=math.pi / 2)
    world = DrydenTurbulence(p2, seed=7).generate(100, dt)
    assert np.allclose(world, np.column_stack([-uvw[:100, 1], uvw[:100, 0], uvw[:100, 2]]))


def test_same_seed_same_wind_and_step_equals_batch():
    p = TurbulenceParams(enabled=True)
    a = DrydenTurbulence(p, seed=3)
    b = DrydenTurbulence(p, seed=3)
    c = DrydenTurbulence(p, seed=4)
    sa = np.array([a.step(0.01) for _ in range(500)])
    sb = b.generate(500, 0.01)
    assert np.array_equal(sa, sb)
    assert not np.allclose(sb, c.generate(500, 0.01))


def test_turbulence_gating_window_does_not_change_the_noise():
    tp = TurbulenceParams(enabled=True, start=1.0, end=2.0)
    w = Wind(WindParams(segments=[]), tp, seed=1)
    ref = DrydenTurbulence(TurbulenceParams(enabled=True), seed=1)
    assert np.allclose(w.initial(), 0.0)
    for k in range(300):
        t = 0.01 * k
        v = w.step(t, 0.01)
        r = ref.step(0.01)
        t1 = t + 0.01
        if 1.0 + 1e-9 < t1 < 2.0 - 1e-9:
            assert np.array_equal(v, r)
        elif t1 < 1.0 - 1e-9 or t1 > 2.0 + 1e-9:
            assert np.allclose(v, 0.0)


def test_step_list_is_step_and_steady_sums_element_by_element():
    """The env node's list path (``step_list``) gives the numbers of ``step`` (turbulence on, a
    ramped segment and both gust shapes), and ``steady`` is the segment/gust sum."""
    wp = WindParams(
        segments=[WindSegment(start=1.0, end=3.0, velocity=[5.5, -1.0, 0.25], ramp=0.5),
                  WindSegment(start=2.0, velocity=[0.0, 2.0, 0.0])],
        gusts=[GustParams(onset=1.5, duration=1.0, amplitude=[0.0, 3.0, -1.0]),
               GustParams(onset=0.5, duration=0.4, amplitude=[1.0, 0.0, 0.0], shape="ramp", hold=1.0)],
    )
    tp = TurbulenceParams(enabled=True, start=0.7, end=2.6)
    a, b = Wind(wp, tp, seed=3), Wind(wp, tp, seed=3)
    t, dt = 0.0, 0.01
    for _ in range(400):
        wa, wb = a.step(t, dt), b.step_list(t, dt)
        assert isinstance(wb, list) and np.asarray(wb).tobytes() == wa.tobytes()
        t += dt
    for s in np.linspace(0.0, 4.0, 81):  # the former array sum, term by term
        exp = np.zeros(3)
        for seg in wp.segments:
            exp += np.asarray(seg.velocity) * _segment_factor(seg, s)
        for g in wp.gusts:
            exp += np.asarray(g.amplitude) * _gust_factor(g, s)
        assert a.steady(s).tobytes() == exp.tobytes()
