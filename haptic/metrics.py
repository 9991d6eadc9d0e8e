"""Signal metrics for the chatter of a run (issue 9): how much of a force is high-frequency.

A geared motor slammed at 100-300 Hz and a hand that feels vibration there far below 0.01 N make
"RMS above 50 Hz" the chatter metric, per axis, of both the felt force and the motor force.

Method (``high_frequency_rms``): per column, remove the mean, take the real FFT of the whole
record, zero every bin below ``cutoff_hz`` (the DC bin included), and return the RMS of what is
left, computed by Parseval from the one-sided spectrum (so no inverse transform is needed). This
is an ideal (brick-wall) high-pass over the record; a sinusoid that falls between bins leaks a
little across the cutoff, which matters only for tones within a few bins (1/T Hz) of it. No window
is applied: a window would bias the RMS, and the records are long (seconds, thousands of
periods of the chatter) compared with the leakage.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["high_frequency_rms"]


def high_frequency_rms(x: np.ndarray, dt_s: float, cutoff_hz: float = 50.0) -> np.ndarray:
    """RMS of the part of each column of ``x`` above ``cutoff_hz``.

    Args:
        x: samples, shape (n,) or (n, k) (time along axis 0), n >= 2.
        dt_s: sampling period [s], > 0.
        cutoff_hz: lower edge of the band kept [Hz], >= 0 and below the Nyquist frequency; bins
            at exactly the cutoff are kept.

    Returns:
        (k,) RMS [units of x] of the band ``[cutoff_hz, 1/(2 dt_s)]`` per column ((,) shape
        ``()`` for 1-D input); the mean (DC) is always removed.

    Raises:
        ValueError: bad shape, non-finite samples, or a period / cutoff out of range (the message
            names the value).
    """
    arr = np.asarray(x, dtype=np.float64)
    one_d = arr.ndim == 1
    if one_d:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] < 2:
        raise ValueError(f"x must have shape (n >= 2,) or (n >= 2, k), got {np.shape(x)}")
    if not np.isfinite(arr).all():
        raise ValueError("x contains NaN or infinite samples")
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
    nyquist = 0.5 / dt_s
    if not (math.isfinite(cutoff_hz) and 0.0 <= cutoff_hz < nyquist):
        raise ValueError(f"cutoff_hz must be in [0, {nyquist:g}) Hz (Nyquist), got {cutoff_hz!r}")
    n = arr.shape[0]
    spec = np.fft.rfft(arr - arr.mean(axis=0), axis=0)
    freq = np.fft.rfftfreq(n, dt_s)
    keep = freq >= cutoff_hz
    keep[0] = False  # the mean is removed in any case
    # Parseval for the one-sided spectrum: interior bins count twice, DC and (even n) Nyquist once.
    weight = np.full(freq.shape, 2.0)
    weight[0] = 1.0
    if n % 2 == 0:
        weight[-1] = 1.0
    power = (weight[keep, None] * np.abs(spec[keep]) ** 2).sum(axis=0) / (n * n)
    out = np.sqrt(power)
    return out[0] if one_d else out
