"""Metrics of a run's signals: chatter, the limit-cycle flag, and the per-run metrics of
``haptic table1`` (``run_metrics``) and ``haptic sweep`` (``point_metrics``), in one place.

Chatter: how much of a force is high-frequency. A geared motor slammed at 100-300 Hz and a hand that feels vibration there far below 0.01 N make
"RMS above 50 Hz" the chatter metric, per axis, of both the felt force and the motor force.

Method (``high_frequency_rms``): per column, remove the mean, take the real FFT of the whole
record, zero every bin below ``cutoff_hz`` (the DC bin included), and return the RMS of what is
left, computed by Parseval from the one-sided spectrum (so no inverse transform is needed). This
is an ideal (brick-wall) high-pass over the record; a sinusoid that falls between bins leaks a
little across the cutoff, which matters only for tones within a few bins (1/T Hz) of it. No window
is applied: a window would bias the RMS, and the records are long (seconds, thousands of
periods of the chatter) compared with the leakage.

Limit-cycle flag (``limit_cycle_metrics``): a sustained oscillation of the felt force that the
path does not explain. In two windows, the last half of the spiral's full-speed part (after the
speed ramp) and the slow-down with the final rest, the Hann-windowed spectrum of each
translational F_o is searched between ``max(2.5 f_path, 2 Hz)`` and 50 Hz; a peak of at least
``LIMIT_CYCLE_AMPLITUDE_N`` (0.1 N sinusoidal amplitude, half the sweep's 0.2 N criterion) on any
axis in either window sets the flag. The paper's settings limit-cycle there at 4-7 Hz with
0.8-1.7 N; the default design's largest peak in that band is 0.01-0.02 N. Above 50 Hz is chatter,
reported separately (``chatter_rms_*``, RMS above 50 Hz).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "CHATTER_CUTOFF_HZ",
    "LIMIT_CYCLE_AMPLITUDE_N",
    "METRIC_NAMES",
    "TELE_METRIC_NAMES",
    "high_frequency_rms",
    "limit_cycle_metrics",
    "point_metrics",
    "tele_point_metrics",
    "run_metrics",
]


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


#: Limit-cycle flag threshold: sinusoidal amplitude of the felt-force peak [N] (the module docstring).
LIMIT_CYCLE_AMPLITUDE_N: float = 0.1
#: Upper edge of the limit-cycle band [Hz]; above it is chatter (RMS above 50 Hz).
CHATTER_CUTOFF_HZ: float = 50.0

_AX = ("x", "y", "z")
#: The metrics of a ``tele-contact`` point (below ``METRIC_NAMES``).
TELE_METRIC_NAMES: tuple[str, ...] = (
    "k_felt_n_per_m", "k_ratio", "stable", "passive", "energy_generated_max_j", "drift_hold_end_m",
    "drift_end_m", "net_level_max", "max_operator_force_n", "lost_down", "lost_up",
)
METRIC_NAMES: tuple[str, ...] = (
    *(f"felt_max_{a}_n" for a in _AX), "felt_max_n", "felt_torque_max_n_m",
    *(f"felt_p99_{a}_n" for a in _AX), *(f"felt_rms_{a}_n" for a in _AX),
    *(f"chatter_rms_{a}_n" for a in _AX), *(f"motor_chatter_rms_{a}_n" for a in _AX),
    *(f"motor_peak_{a}_n" for a in _AX), "motor_saturated", "saturation_fraction",
    "limit_cycle", "limit_cycle_freq_hz", "limit_cycle_amp_n", "tracking_error_max_m",
    *(f"pd_felt_max_{a}_n" for a in _AX), "pd_felt_max_n", *(f"ratio_{a}" for a in _AX), "ratio_max",
    "sim_wall_s", *TELE_METRIC_NAMES,
)
"""``TELE_METRIC_NAMES`` (the last eleven) are those of a ``tele-contact`` point (``haptic tele-study``'s
row: felt stiffness and its ratio to alpha_f alpha_p k_env, stable, channel passive, the most
energy the channel generated, slave drift, the net's highest level); a spiral point has None there,
and a tele-contact point None in the spiral's names."""


def _band_peak(seg: np.ndarray, dt_s: float, f_lo_hz: float) -> tuple[float, float] | None:
    """(frequency [Hz], sinusoidal amplitude) of the largest Hann-windowed peak in [f_lo, 50 Hz]."""
    if seg.shape[0] < 64:
        return None
    w = np.hanning(seg.shape[0])[:, None]
    amp = 2.0 * np.abs(np.fft.rfft((seg - seg.mean(axis=0)) * w, axis=0)) / w.sum()
    freq = np.fft.rfftfreq(seg.shape[0], dt_s)
    band = (freq >= f_lo_hz) & (freq <= CHATTER_CUTOFF_HZ)
    if not band.any():
        return None
    a = amp[band]
    k, ax = np.unravel_index(int(np.argmax(a)), a.shape)
    return float(freq[band][k]), float(a[k, ax])


def limit_cycle_metrics(force: np.ndarray, dt_s: float, point: dict) -> dict[str, Any]:
    """The limit-cycle flag of the module docstring from the felt force (n, >= 3).

    Two windows: the last half of the spiral's full-speed part, and the slow-down with the final
    rest (a limit cycle can start where the axis decelerates toward stiction). In each, the
    largest spectral peak of F_o on X, Y, Z in ``[max(2.5 f_path, 2 Hz), 50 Hz]``; the flag is set
    when either reaches ``LIMIT_CYCLE_AMPLITUDE_N``.

    Returns:
        ``{"limit_cycle": bool, "limit_cycle_freq_hz", "limit_cycle_amp_n"}``: the larger peak's
        frequency and sinusoidal amplitude (None when the path is too short to tell).
    """
    f_path = point["path_frequency_hz"]
    run_s = point["turns"] / f_path
    ramp_s = 0.5  # SpiralPath default, the same for every point
    t0 = 0.5 * (ramp_s + run_s) if run_s - ramp_s >= 0.4 else ramp_s
    f_lo = max(2.5 * f_path, 2.0)
    n = force.shape[0]
    i_run = min(int(run_s / dt_s), n)
    peaks = [p for p in (_band_peak(force[int(t0 / dt_s) : i_run, :3], dt_s, f_lo),
                         _band_peak(force[i_run:, :3], dt_s, f_lo)) if p is not None]
    if not peaks:
        return {"limit_cycle": False, "limit_cycle_freq_hz": None, "limit_cycle_amp_n": None}
    f_hz, amp = max(peaks, key=lambda p: p[1])
    return {"limit_cycle": amp >= LIMIT_CYCLE_AMPLITUDE_N, "limit_cycle_freq_hz": f_hz, "limit_cycle_amp_n": amp}


def _felt(log) -> np.ndarray:
    return np.abs(log.f_o)


def point_metrics(point: dict, log, motor_limit: np.ndarray, log_pd=None) -> dict[str, Any]:
    """The metrics of ``METRIC_NAMES`` (but ``sim_wall_s``) from a point's PD + SM record ``log``
    (and its PD record ``log_pd`` when the point compares with PD)."""
    f = _felt(log)
    fo = log.f_o
    motor = np.abs(log.f_act)
    sat = motor[:, :3] >= motor_limit[:3] * (1.0 - 1e-9)
    m: dict[str, Any] = dict.fromkeys(TELE_METRIC_NAMES)
    for i, a in enumerate(_AX):
        m[f"felt_max_{a}_n"] = float(f[:, i].max())
    m["felt_max_n"] = float(f[:, :3].max())
    m["felt_torque_max_n_m"] = float(f[:, 3:].max())
    p99 = np.percentile(f[:, :3], 99, axis=0)
    rms = np.sqrt(np.mean(fo[:, :3] ** 2, axis=0))
    hf = high_frequency_rms(fo[:, :3], log.dt_s)
    hfm = high_frequency_rms(log.f_act[:, :3], log.dt_s)
    for i, a in enumerate(_AX):
        m[f"felt_p99_{a}_n"] = float(p99[i])
        m[f"felt_rms_{a}_n"] = float(rms[i])
        m[f"chatter_rms_{a}_n"] = float(hf[i])
        m[f"motor_chatter_rms_{a}_n"] = float(hfm[i])
        m[f"motor_peak_{a}_n"] = float(motor[:, i].max())
    m["motor_saturated"] = bool(sat.any())
    m["saturation_fraction"] = float(sat.any(axis=1).mean())
    m.update(limit_cycle_metrics(fo, log.dt_s, point))
    m["tracking_error_max_m"] = float(np.abs(log.x_m - log.x_d)[:, :3].max())
    for k in ("pd_felt_max_n", *(f"pd_felt_max_{a}_n" for a in _AX), "ratio_max", *(f"ratio_{a}" for a in _AX)):
        m[k] = None
    if log_pd is not None:
        fp = _felt(log_pd)
        for i, a in enumerate(_AX):
            m[f"pd_felt_max_{a}_n"] = float(fp[:, i].max())
            m[f"ratio_{a}"] = m[f"felt_max_{a}_n"] / m[f"pd_felt_max_{a}_n"]
        m["pd_felt_max_n"] = float(fp[:, :3].max())
        m["ratio_max"] = m["felt_max_n"] / m["pd_felt_max_n"]
    return m



def run_metrics(log, motor_limit: np.ndarray, lc_point: dict | None = None) -> dict:
    """``haptic table1``'s metrics of one run's record (a ``haptic.loop.RunRecord``): felt max, p99
    and RMS per axis, chatter of the felt and the motor force, motor peaks against ``motor_limit``,
    tracking errors; ``lc_point`` (``HandPathSpec.limit_cycle_point()``) adds the limit-cycle flag."""
    f = np.abs(log.f_o)
    err = np.abs(log.x_m - log.x_d)
    motor_peak = np.abs(log.f_act).max(axis=0)
    within = bool((motor_peak < motor_limit * (1 - 1e-9)).all())
    out = {
        "max": f.max(axis=0).tolist(),
        "p99": np.percentile(f, 99, axis=0).tolist(),
        "rms": np.sqrt(np.mean(log.f_o**2, axis=0)).tolist(),
        "chatter_felt_rms_n": high_frequency_rms(log.f_o, log.dt_s).tolist(),
        "chatter_motor_rms_n": high_frequency_rms(log.f_act, log.dt_s).tolist(),
        "motor_peak": motor_peak.tolist(),
        "motor_limit": np.asarray(motor_limit, dtype=float).tolist(),
        "motor_within_limits": within,
        "motor_saturated": not within,
        "tracking_error_max_m": err[:, :3].max(axis=0).tolist(),
        "tracking_error_max_rad": err[:, 3:].max(axis=0).tolist(),
        "slave_tracking_error_max_m": np.abs(log.x_s - log.x_s_ref)[:, :3].max(axis=0).tolist(),
        "slave_clamps": log.slave_clamps,
    }
    if lc_point is not None:
        out.update(limit_cycle_metrics(log.f_o, log.dt_s, lc_point))
    return out


def tele_point_metrics(row: dict) -> dict[str, Any]:
    """The metrics of ``METRIC_NAMES`` (but ``sim_wall_s``) of a ``tele-contact`` point from its
    ``haptic.experiments.tele.tele_run`` row (the spiral's names None)."""
    m: dict[str, Any] = dict.fromkeys(METRIC_NAMES)
    m.pop("sim_wall_s")
    for k in TELE_METRIC_NAMES:
        v = row[k]
        m[k] = bool(v) if isinstance(v, (bool, np.bool_)) else (None if isinstance(v, float) and not math.isfinite(v)
                                                               else v)
    return m
