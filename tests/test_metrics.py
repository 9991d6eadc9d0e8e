"""haptic.metrics against sums of sinusoids whose band RMS is known in closed form."""

import math

import numpy as np
import pytest

from haptic.metrics import high_frequency_rms

DT = 4e-4


def test_band_rms_of_a_sum_of_sinusoids_matches_the_closed_form():
    n = 5000  # 2 s: every tone below sits on a bin (0.5 Hz spacing)
    t = np.arange(n) * DT
    # offset + 10 Hz (cut) + 120 Hz and 300 Hz (kept): RMS above 50 Hz = sqrt(A2^2/2 + A3^2/2)
    low = 3.0 + 1.0 * np.sin(2 * math.pi * 10 * t)
    high = 0.02 * np.sin(2 * math.pi * 120 * t + 0.3) + 0.05 * np.cos(2 * math.pi * 300 * t)
    x = np.column_stack([low + high, low, high])
    got = high_frequency_rms(x, DT, 50.0)
    want = math.sqrt(0.02**2 / 2 + 0.05**2 / 2)
    assert got[0] == pytest.approx(want, rel=1e-9)
    assert got[1] == pytest.approx(0.0, abs=1e-12)
    assert got[2] == pytest.approx(want, rel=1e-9)


def test_zero_cutoff_is_the_standard_deviation_and_1d_input_gives_a_scalar():
    rng = np.random.default_rng(1)
    x = rng.normal(2.0, 0.7, size=1001)  # odd n: no Nyquist bin
    assert high_frequency_rms(x, DT, 0.0) == pytest.approx(np.std(x), rel=1e-12)
    assert np.shape(high_frequency_rms(x, DT)) == ()


def test_off_bin_tone_far_from_the_cutoff_is_measured_within_leakage():
    n = 4321
    t = np.arange(n) * DT
    x = 0.1 * np.sin(2 * math.pi * 151.3 * t) + 0.5 * np.sin(2 * math.pi * 1.7 * t)
    assert high_frequency_rms(x, DT, 50.0) == pytest.approx(0.1 / math.sqrt(2), rel=0.02)


@pytest.mark.parametrize("kwargs, needle", [
    (dict(x=np.zeros(1), dt_s=DT), "shape"),
    (dict(x=np.array([0.0, np.nan]), dt_s=DT), "NaN"),
    (dict(x=np.zeros(10), dt_s=0.0), "dt_s"),
    (dict(x=np.zeros(10), dt_s=DT, cutoff_hz=1250.0), "1250"),
    (dict(x=np.zeros(10), dt_s=DT, cutoff_hz=-1.0), "-1"),
])
def test_bad_arguments_name_the_value(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        high_frequency_rms(**kwargs)
