"""Scaling is invertible and the safety limiter bounds without changing direction."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from haptic.scaling import (
    DEFAULT_SCALING,
    AxisScaling,
    LinearScale,
    LogScale,
    PiecewiseLinearScale,
    SafetyLimiter,
    SafetyLimits,
)

finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)
gains = st.floats(min_value=1e-5, max_value=1e5)

PIECEWISE = PiecewiseLinearScale(knots_in=(0.01, 0.1, 0.3), knots_out=(1e-6, 5e-6, 4e-5))
SCALES = [LinearScale(gain=1e-4), PIECEWISE, LogScale(gain=1e3, knee=1e-3)]


@pytest.mark.parametrize("scale", SCALES, ids=lambda s: type(s).__name__)
@given(x=finite)
@settings(max_examples=200, deadline=None)
def test_inverse_of_forward_is_identity(scale, x):
    y = scale.forward(x)
    assert math.isfinite(y)
    assert scale.inverse(y) == pytest.approx(x, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("scale", SCALES, ids=lambda s: type(s).__name__)
@given(a=finite, b=finite)
@settings(max_examples=200, deadline=None)
def test_scales_are_odd_and_increasing(scale, a, b):
    assert scale.forward(-a) == pytest.approx(-scale.forward(a))
    if a < b:
        assert scale.forward(a) < scale.forward(b) or math.isclose(scale.forward(a), scale.forward(b), abs_tol=1e-300)


@given(g=gains, x=finite)
@settings(max_examples=100, deadline=None)
def test_linear_scale_property(g, x):
    s = LinearScale(gain=g)
    assert s.forward(x) == pytest.approx(g * x)
    assert s.inverse(s.forward(x)) == pytest.approx(x, rel=1e-12, abs=1e-300)


def test_array_inputs_round_trip():
    x = np.linspace(-1.0, 1.0, 101)
    for s in SCALES:
        np.testing.assert_allclose(s.inverse(s.forward(x)), x, rtol=1e-9, atol=1e-12)
    v = np.array([0.1, -0.2, 0.3, 0.5, -0.4, 0.0])
    axis = AxisScaling(translation=PIECEWISE, rotation=LogScale(gain=2.0, knee=0.1))
    np.testing.assert_allclose(axis.inverse(axis.forward(v)), v, atol=1e-12)


def test_piecewise_knots_and_extrapolation():
    s = PIECEWISE
    assert s.forward(0.1) == pytest.approx(5e-6)
    assert s.forward(-0.01) == pytest.approx(-1e-6)
    slope = (4e-5 - 5e-6) / 0.2
    assert s.forward(0.5) == pytest.approx(4e-5 + slope * 0.2)


def test_log_scale_gain_at_origin_and_compression():
    s = LogScale(gain=1e3, knee=1e-3)
    assert s.forward(1e-7) == pytest.approx(1e-4, rel=1e-3)
    assert s.forward(1.0) < 1e3 * 1.0 / 10


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_bad_gain_is_a_clear_error(bad):
    with pytest.raises(ValueError, match="gain"):
        LinearScale(gain=bad)
    with pytest.raises(ValueError, match="gain"):
        LogScale(gain=bad, knee=1.0)


def test_bad_piecewise_knots():
    with pytest.raises(ValueError):
        PiecewiseLinearScale(knots_in=(0.1, 0.05), knots_out=(1.0, 2.0))
    with pytest.raises(ValueError):
        PiecewiseLinearScale(knots_in=(0.1,), knots_out=(math.nan,))
    with pytest.raises(ValueError):
        PiecewiseLinearScale(knots_in=(0.0, 1.0), knots_out=(1.0, 2.0))


def test_default_transparency_gain():
    np.testing.assert_allclose(DEFAULT_SCALING.transparency_gain[:3], 0.1)


vec6 = st.lists(st.floats(min_value=-1e4, max_value=1e4, allow_nan=False), min_size=6, max_size=6)


@given(u=vec6)
@settings(max_examples=300, deadline=None)
def test_magnitude_clamp_bounds_and_keeps_direction(u):
    lim = SafetyLimits(max_translation=5.0, max_rotation=0.2)
    sl = SafetyLimiter(lim, dt_s=4e-4)
    u = np.array(u)
    y = sl.step(u).copy()
    assert np.all(np.abs(y[:3]) <= 5.0 * (1 + 1e-12))
    assert np.all(np.abs(y[3:]) <= 0.2 * (1 + 1e-12))
    for grp in (slice(0, 3), slice(3, 6)):
        a, b = u[grp], y[grp]
        # parallel and same sense: b = c a with 0 <= c <= 1
        if np.linalg.norm(a) > 0:
            c = np.dot(a, b) / np.dot(a, a)
            assert -1e-12 <= c <= 1 + 1e-12
            np.testing.assert_allclose(b, c * a, atol=1e-9 * (1 + np.abs(a).max()))
    assert sl.clamped == bool(np.any(np.abs(u[:3]) > 5.0) or np.any(np.abs(u[3:]) > 0.2))


@given(u=vec6, n=st.integers(min_value=1, max_value=20))
@settings(max_examples=100, deadline=None)
def test_rate_limit(u, n):
    lim = SafetyLimits(max_translation=1e9, max_rotation=1e9, max_translation_rate_per_s=100.0,
                       max_rotation_rate_per_s=1.0)
    sl = SafetyLimiter(lim, dt_s=1e-3)
    prev = np.zeros(6)
    for _ in range(n):
        y = sl.step(np.array(u)).copy()
        assert np.all(np.abs(y[:3] - prev[:3]) <= 0.1 * (1 + 1e-9))
        assert np.all(np.abs(y[3:] - prev[3:]) <= 1e-3 * (1 + 1e-9))
        prev = y


def test_limiter_counts_and_rejects_nan():
    sl = SafetyLimiter(SafetyLimits(max_translation=1.0, max_rotation=1.0), dt_s=1e-3)
    sl.step(np.array([2.0, 0, 0, 0, 0, 0]))
    sl.step(np.array([0.5, 0, 0, 0, 0, 0]))
    assert sl.magnitude_clamps == 1 and not sl.clamped
    with pytest.raises(ValueError, match="finite"):
        sl.step(np.array([math.nan, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError):
        SafetyLimits(max_translation=0.0, max_rotation=1.0)
    with pytest.raises(ValueError):
        SafetyLimits(max_translation=1.0, max_rotation=math.nan)
