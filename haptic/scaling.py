"""Position and force scaling between the master and the micro slave, and the safety limits.

Micro-telemanipulation (paper Sect. 1, Fig. 1) downscales the master motion to the slave and
upscales the slave force to the operator: ``x_s,ref = S_p(x_m - x_m0)``, ``F_felt,ref = S_f(F_r)``.
"The scaling can be linear, piecewise linear, or nonlinear" and "safety functions (rate of
change, absolute magnitude) should be considered" (Sect. 1). Here:

``LinearScale``
    ``y = g x`` (alpha_p or alpha_f of Fig. 3).
``PiecewiseLinearScale``
    odd, strictly increasing polyline through the origin given by its knots on the positive side,
    extended beyond the last knot with the last slope (e.g. fine gain near the origin, coarse
    gain for large motions).
``LogScale``
    ``y = g k sign(x) ln(1 + |x|/k)``: slope ``g`` at the origin, logarithmic compression beyond
    the knee ``k`` (keeps both a 1 uN touch and a 1 mN push in the operator's perception range).

Every scale is an odd bijection of the real line with ``forward`` and an exact ``inverse``, and
works elementwise on floats or numpy arrays. ``AxisScaling`` applies one scale to the three
translations and one to the three rotations of a 6-vector (``AXIS_NAMES`` order).

``SafetyLimiter`` bounds a 6-vector signal (scaled force to the master or scaled motion to the
slave) in magnitude and in rate of change. Limits are per axis; when one is exceeded the whole
translational (or rotational) 3-vector is shrunk by one factor, so a clamped force or motion never
exceeds any limit *and keeps its direction*. Clamps are counted, never silent; a NaN or infinite
input raises ``ValueError``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, Union

import numpy as np

from controllers._checks import check_finite, check_positive

__all__ = [
    "BatchSafetyLimiter",
    "Scale",
    "LinearScale",
    "PiecewiseLinearScale",
    "LogScale",
    "AxisScaling",
    "BilateralScaling",
    "SafetyLimits",
    "SafetyLimiter",
    "DEFAULT_SCALING",
]

ArrayLike = Union[float, np.ndarray]


class Scale(Protocol):
    """An odd, strictly increasing bijection of the real line."""

    def forward(self, x: ArrayLike) -> ArrayLike: ...

    def inverse(self, y: ArrayLike) -> ArrayLike: ...

    @property
    def gain_at_zero(self) -> float: ...


def _check_gain(name: str, gain: float) -> None:
    check_finite(name, gain)
    if gain <= 0.0:
        raise ValueError(f"{name} must be > 0 (a scale of zero or below cannot be inverted), got {gain!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class LinearScale:
    """``y = gain * x`` (alpha_p or alpha_f of Fig. 3)."""

    gain: float
    """Scale factor [output unit per input unit], finite and > 0."""

    def __post_init__(self) -> None:
        _check_gain("LinearScale.gain", self.gain)

    def forward(self, x: ArrayLike) -> ArrayLike:
        """Scale ``x`` (float or array, elementwise)."""
        return x * self.gain

    def inverse(self, y: ArrayLike) -> ArrayLike:
        """Exact inverse of ``forward``."""
        return y / self.gain

    @property
    def gain_at_zero(self) -> float:
        """Small-signal slope dy/dx at 0."""
        return self.gain


@dataclass(frozen=True, slots=True, kw_only=True)
class PiecewiseLinearScale:
    """Odd polyline through the origin: knots ``(knots_in[i], knots_out[i])`` on the positive side.

    Between knots the map is linear; beyond the last knot it continues with the last segment's
    slope; for negative inputs ``f(-x) = -f(x)``.
    """

    knots_in: tuple[float, ...]
    """Input breakpoints, strictly increasing, all > 0 (the origin is implied)."""
    knots_out: tuple[float, ...]
    """Output values at the breakpoints, strictly increasing, all > 0."""

    def __post_init__(self) -> None:
        if len(self.knots_in) != len(self.knots_out) or len(self.knots_in) < 1:
            raise ValueError(
                f"knots_in and knots_out need the same non-zero length, got {len(self.knots_in)} and {len(self.knots_out)}"
            )
        for name, knots in (("knots_in", self.knots_in), ("knots_out", self.knots_out)):
            prev = 0.0
            for v in knots:
                check_finite(f"PiecewiseLinearScale.{name}", v)
                if v <= prev:
                    raise ValueError(f"PiecewiseLinearScale.{name} must be > 0 and strictly increasing, got {knots!r}")
                prev = v

    def _xs_ys(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(([0.0], self.knots_in)), np.concatenate(([0.0], self.knots_out))

    @staticmethod
    def _odd_interp(v: ArrayLike, xs: np.ndarray, ys: np.ndarray) -> ArrayLike:
        a = np.abs(v)
        slope_end = (ys[-1] - ys[-2]) / (xs[-1] - xs[-2])
        inside = np.interp(a, xs, ys)
        out = np.where(a > xs[-1], ys[-1] + slope_end * (a - xs[-1]), inside)
        out = np.copysign(out, v)
        return float(out) if np.ndim(out) == 0 else out

    def forward(self, x: ArrayLike) -> ArrayLike:
        """Scale ``x`` (float or array, elementwise)."""
        xs, ys = self._xs_ys()
        return self._odd_interp(x, xs, ys)

    def inverse(self, y: ArrayLike) -> ArrayLike:
        """Exact inverse of ``forward`` (the same polyline with the axes swapped)."""
        xs, ys = self._xs_ys()
        return self._odd_interp(y, ys, xs)

    @property
    def gain_at_zero(self) -> float:
        """Slope of the first segment."""
        return self.knots_out[0] / self.knots_in[0]


@dataclass(frozen=True, slots=True, kw_only=True)
class LogScale:
    """``y = gain * knee * sign(x) * ln(1 + |x|/knee)``: linear near 0, logarithmic beyond the knee."""

    gain: float
    """Slope at the origin [output unit per input unit], finite and > 0."""
    knee: float
    """Input level where compression starts [input unit], finite and > 0."""

    def __post_init__(self) -> None:
        _check_gain("LogScale.gain", self.gain)
        check_positive("LogScale.knee", self.knee)

    def forward(self, x: ArrayLike) -> ArrayLike:
        """Scale ``x`` (float or array, elementwise)."""
        c = self.gain * self.knee
        if isinstance(x, float):
            return math.copysign(c * math.log1p(abs(x) / self.knee), x)
        return np.copysign(c * np.log1p(np.abs(x) / self.knee), x)

    def inverse(self, y: ArrayLike) -> ArrayLike:
        """Exact inverse: ``x = knee * sign(y) * (exp(|y| / (gain*knee)) - 1)``."""
        c = self.gain * self.knee
        if isinstance(y, float):
            return math.copysign(self.knee * math.expm1(abs(y) / c), y)
        return np.copysign(self.knee * np.expm1(np.abs(y) / c), y)

    @property
    def gain_at_zero(self) -> float:
        """Small-signal slope dy/dx at 0."""
        return self.gain


@dataclass(frozen=True, slots=True, kw_only=True)
class AxisScaling:
    """One scale for the translations (x, y, z) and one for the rotations (roll, pitch, yaw)."""

    translation: Scale
    """Scale of the first three components [m -> m, or N -> N]."""
    rotation: Scale
    """Scale of the last three components [rad -> rad, or N m -> N m]."""

    @property
    def is_linear(self) -> bool:
        """Both parts are ``LinearScale`` (the bilateral loop then uses one multiply)."""
        return isinstance(self.translation, LinearScale) and isinstance(self.rotation, LinearScale)

    @property
    def gains_at_zero(self) -> np.ndarray:
        """(6,) small-signal gain per axis."""
        return np.array([self.translation.gain_at_zero] * 3 + [self.rotation.gain_at_zero] * 3)

    def forward(self, v6: np.ndarray) -> np.ndarray:
        """Scale a (6,) vector (translations then rotations)."""
        v = np.asarray(v6, dtype=np.float64)
        return np.concatenate((np.asarray(self.translation.forward(v[:3])), np.asarray(self.rotation.forward(v[3:]))))

    def inverse(self, v6: np.ndarray) -> np.ndarray:
        """Exact inverse of ``forward``."""
        v = np.asarray(v6, dtype=np.float64)
        return np.concatenate((np.asarray(self.translation.inverse(v[:3])), np.asarray(self.rotation.inverse(v[3:]))))


@dataclass(frozen=True, slots=True, kw_only=True)
class BilateralScaling:
    """Position scaling master -> slave and force scaling slave -> master (Fig. 1, docs/models.md, "The bilateral loop and its scaling")."""

    position: AxisScaling
    """``x_s,ref = position.forward(x_m - x_m0)``: master [m, rad] -> slave [m, rad]."""
    force: AxisScaling
    """``F_ref,master = force.forward(F_r)``: slave [N, N m] -> master [N, N m]."""

    @property
    def transparency_gain(self) -> np.ndarray:
        """(6,) alpha_f * alpha_p at small signals: felt stiffness = this times k_env."""
        return self.force.gains_at_zero * self.position.gains_at_zero


#: alpha_p = 1e-4 (800 mm master workspace -> 80 um, inside the +-50 um stroke per side),
#: alpha_rot = 4e-3 (+-60 deg = 1.05 rad -> 4.2 mrad, inside +-5 mrad); alpha_f = 1e3 (1 mN -> 1 N)
#: for translations and for torques (docs/models.md, "The bilateral loop and its scaling").
DEFAULT_SCALING = BilateralScaling(
    position=AxisScaling(translation=LinearScale(gain=1.0e-4), rotation=LinearScale(gain=4.0e-3)),
    force=AxisScaling(translation=LinearScale(gain=1.0e3), rotation=LinearScale(gain=1.0e3)),
)


@dataclass(frozen=True, slots=True, kw_only=True)
class SafetyLimits:
    """Magnitude and rate limits of a 6-vector signal (translations then rotations)."""

    max_translation: float
    """Largest |component| of the first three axes [N or m]."""
    max_rotation: float
    """Largest |component| of the last three axes [N m or rad]."""
    max_translation_rate_per_s: float = math.inf
    """Largest |d component/dt| of the first three axes [N/s or m/s]; inf disables."""
    max_rotation_rate_per_s: float = math.inf
    """Largest |d component/dt| of the last three axes [N m/s or rad/s]; inf disables."""

    def __post_init__(self) -> None:
        check_positive("SafetyLimits.max_translation", self.max_translation)
        check_positive("SafetyLimits.max_rotation", self.max_rotation)
        for name in ("max_translation_rate_per_s", "max_rotation_rate_per_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0.0 and not math.isnan(v)):
                raise ValueError(f"SafetyLimits.{name} must be > 0 (inf disables), got {v!r}")


def limit_rows(lim, stp, rate_on, y, u, hit):
    """The limiter's one definition: one step of ``n`` limiters, one per row (numba subset;
    :data:`limit_rows_compiled` is it compiled, what :class:`SafetyLimiter` and
    :class:`BatchSafetyLimiter` run).

    Per row and 3-vector group: ``d = u - y``; if any |d_i| > the group's step, d is scaled by the
    largest ratio (rate); then if any |y + d| > the group's limit, the sum is scaled likewise
    (magnitude), so the output keeps its direction.

    Args:
        lim: (n, 2) magnitude limits (translation, rotation group).
        stp: (n, 2) largest change per step (1e300 where a rate is unlimited).
        rate_on: (n,) 1.0 where any rate limit acts.
        y: (n, 6) the last outputs, replaced by the new ones.
        u: (n, 6) the requests.
        hit: (n, 2) out: 1.0 where the rate / the magnitude limit acted this step.
    """
    for i in range(y.shape[0]):
        hit_rate = 0.0
        hit_mag = 0.0
        for grp in range(2):
            g = 3 * grp
            d0, d1, d2 = u[i, g] - y[i, g], u[i, g + 1] - y[i, g + 1], u[i, g + 2] - y[i, g + 2]
            if rate_on[i] != 0.0:
                r = max(abs(d0), abs(d1), abs(d2)) / stp[i, grp]
                if r > 1.0:
                    d0, d1, d2 = d0 / r, d1 / r, d2 / r
                    hit_rate = 1.0
            n0, n1, n2 = y[i, g] + d0, y[i, g + 1] + d1, y[i, g + 2] + d2
            r = max(abs(n0), abs(n1), abs(n2)) / lim[i, grp]
            if r > 1.0:
                n0, n1, n2 = n0 / r, n1 / r, n2 / r
                hit_mag = 1.0
            y[i, g], y[i, g + 1], y[i, g + 2] = n0, n1, n2
        hit[i, 0] = hit_rate
        hit[i, 1] = hit_mag


from haptic.kernels import first_call as _first_call  # noqa: E402 - below the definition it compiles
from haptic.kernels import jit as _jit  # noqa: E402

limit_rows_compiled = _jit(limit_rows)
""":func:`limit_rows` compiled (``haptic.kernels.jit``: no fastmath, cached); compiled or loaded from
numba's cache here, at import, so that no loop's first tick carries it (``haptic.kernels.warm_up``)."""
_first_call("limit_rows", limit_rows_compiled, np.ones((1, 2)), np.ones((1, 2)), np.zeros(1), np.zeros((1, 6)),
            np.zeros((1, 6)), np.zeros((1, 2)))


class SafetyLimiter:
    """Clamp a 6-vector in magnitude and rate, keeping the direction of each 3-vector group.

    Per step: ``d = u - y_prev``; if any |d_i| > rate_i Ts the group's d is scaled by the smallest
    ``rate_i Ts / |d_i|``; then if any |y_i| > max_i the group is scaled by the smallest
    ``max_i / |y_i|``. The output never exceeds a limit; the rate stage moves it at most
    ``rate Ts`` per step along the requested change, the magnitude stage then only shrinks it
    towards the origin, so with the rate limit idle the output is parallel to the input. ``magnitude_clamps`` and ``rate_clamps``
    count the steps where a limit acted; ``clamped`` says whether the last step was clamped.
    The maths is :func:`limit_rows` (compiled) on a one-row state.

    Args:
        limits: the limits.
        dt_s: step period [s] (the rate limit is per step).
        initial: (6,) starting output (default zeros).
    """

    __slots__ = ("limits", "dt_s", "_lim", "_step", "_rate_on", "_k", "_y2", "_u2", "_hit", "y", "y_l",
                 "magnitude_clamps", "rate_clamps", "clamped")

    def __init__(self, limits: SafetyLimits, dt_s: float, initial: np.ndarray | None = None) -> None:
        check_positive("dt_s", dt_s)
        self.limits = limits
        self.dt_s = dt_s
        self._lim = (limits.max_translation, limits.max_rotation)
        rt, rr = limits.max_translation_rate_per_s, limits.max_rotation_rate_per_s
        self._rate_on = math.isfinite(rt) or math.isfinite(rr)
        self._step = (rt * dt_s if math.isfinite(rt) else 1e300, rr * dt_s if math.isfinite(rr) else 1e300)
        self.y = np.zeros(6)
        """(6,) the last output (the array ``step`` returns)."""
        self._y2 = self.y.reshape(1, 6)  # the same memory, as the kernel's one row
        self._u2 = np.zeros((1, 6))
        self._hit = np.zeros((1, 2))
        self._k = (np.array([self._lim]), np.array([self._step]), np.array([1.0 if self._rate_on else 0.0]))
        self.y_l = [0.0] * 6
        """The last output as six floats (the same values as ``y``; the spine's tick reads it)."""
        self.reset(initial)

    @property
    def bounds(self) -> tuple[float, float, float, float, bool]:
        """``(max_translation, max_rotation, step_translation, step_rotation, rate_on)``: the
        magnitude limits, the largest change per step (1e300 where a rate is unlimited) and
        whether any rate limit acts -- the constants :meth:`step` uses (``haptic.batch``)."""
        return (*self._lim, *self._step, self._rate_on)

    def reset(self, initial: np.ndarray | None = None) -> None:
        """Set the output to ``initial`` (zeros by default) and zero the counters."""
        self.y[:] = 0.0 if initial is None else initial
        self.y_l = self.y.tolist()
        self.magnitude_clamps = 0
        self.rate_clamps = 0
        self.clamped = False

    def step(self, u) -> np.ndarray:
        """Limit the requested (6,) value ``u`` (an array or six floats); return the output (an
        internal buffer; ``y_l`` holds it as floats).

        Raises:
            ValueError: ``u`` contains NaN or an infinity, or has not six entries.
        """
        v = u.tolist() if isinstance(u, np.ndarray) else (u if type(u) is list else [float(x) for x in u])
        if len(v) != 6:
            raise ValueError(f"safety limiter input must have 6 entries, got {len(v)}")
        s = sum(v)
        if s - s != 0.0 and not all(math.isfinite(x) for x in v):  # NaN/inf anywhere makes s - s NaN
            raise ValueError(f"safety limiter input must be finite, got {v!r}")
        self._u2[0] = v
        lim, stp, rate = self._k
        hit = self._hit
        limit_rows_compiled(lim, stp, rate, self._y2, self._u2, hit)
        hr, hm = hit[0].tolist()
        self.rate_clamps += hr != 0.0
        self.magnitude_clamps += hm != 0.0
        self.clamped = hr != 0.0 or hm != 0.0
        self.y_l = self.y.tolist()
        return self.y


class BatchSafetyLimiter:
    """N ``SafetyLimiter``s stepped together on (N, 6) arrays: the same :func:`limit_rows`, one
    row per limiter (``haptic.batch``).

    Args:
        limiters: the N limiters whose limits (and period) it runs; their own state is not used.
    """

    def __init__(self, limiters) -> None:
        b = [lim.bounds for lim in limiters]
        n = len(b)
        self._lim = np.array([[x[0], x[1]] for x in b])  # (N, 2): translation, rotation group
        self._step = np.array([[x[2], x[3]] for x in b])
        self._rate = np.array([1.0 if x[4] else 0.0 for x in b])
        self._hit = np.zeros((n, 2))
        self.n = n
        self.reset()

    def reset(self) -> None:
        """Outputs zero, counters zero."""
        self.y = np.zeros((self.n, 6))
        """(N, 6) the last outputs."""
        self.clamps = np.zeros(self.n, dtype=np.int64)
        """(N,) rate plus magnitude clamps (``SafetyLimiter.rate_clamps + magnitude_clamps``)."""

    def step(self, u: np.ndarray, count: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Limit the (N, 6) requests ``u``; return (outputs, clamped per row). ``count`` (N,) bools:
        which rows' clamps are counted (default all). The outputs are a new array each step."""
        y = self.y.copy()
        hit = self._hit
        limit_rows_compiled(self._lim, self._step, self._rate, y, np.ascontiguousarray(u, dtype=np.float64), hit)
        self.y = y
        inc = (hit[:, 0] != 0.0).astype(np.int64) + (hit[:, 1] != 0.0)
        self.clamps += inc if count is None else inc * count
        return y, inc > 0
