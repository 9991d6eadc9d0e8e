"""The spine's public per-tick signals (``SIGNALS``, ``SIGNAL_DOCS``, the ``FLAG_*`` bits), their
named view (``TickSignals``) and the one record of a run (``RunRecord``). ``haptic.loop`` re-exports
every name; the order of operations that computes them is in its docstring."""

from __future__ import annotations

import itertools
import math
import struct
from dataclasses import dataclass, field

import numpy as np


__all__ = [
    "SIGNALS",
    "SIGNAL_DOCS",
    "FLAG_SLIDING",
    "FLAG_SLAVE_CLAMP",
    "FLAG_FORCE_CLAMP",
    "FLAG_INVALID",
    "FLAG_NET_PD",
    "FLAG_NET_OFF",
    "MODES",
    "TickSignals",
    "RunRecord",
]

MODES: tuple[str, ...] = ("none", "pd", "pd_sm")

#: The public per-tick signals, each (6,) in AXIS_NAMES order [N, N m | m, rad | m/s, rad/s].
SIGNAL_DOCS: dict[str, str] = {
    "f_o": "operator wrench on the grip, measured by the F/T sensor: the force felt [N, N m]",
    "f_in": "reference-model input F_in = F_e + u + F_ext [N, N m]",
    "f_rm": "scaled slave force to the master after its safety limiter, S_f(F_r) [N, N m]",
    "f_e": "force error F_e = F_o - F_rm [N, N m]",
    "f_comp": "sliding-mode compensation F_comp (0 unless pd_sm) [N, N m]",
    "f_sys": "mechanism input F_sys = F_o + F_mot (pd_sm: F_in + F_comp) [N, N m]",
    "f_mot": "motor command of the force law F_mot [N, N m]",
    "f_act": "effort the actuators applied (after F_off and clipping; a device: what its safety "
             "layer wrote) [N, N m]",
    "v": "master velocity reported by the master [m/s, rad/s]",
    "v_hat": "reference-model velocity v_hat [m/s, rad/s]",
    "s": "sliding variable s = v_meas - v_hat (v_meas: filtered finite difference) [m/s, rad/s]",
    "x_m": "master pose [m, rad]",
    "x_d": "the hand's intended pose (NaN without a hand model) [m, rad]",
    "x_s": "slave pose (NaN without a slave) [m, rad]",
    "x_s_ref": "slave position command after its limiter (NaN without a slave) [m, rad]",
    "f_r": "slave contact force after its sensor filter (force on the environment) [N, N m]",
    "f_ext": "input force of the experiment (square pulses, page buttons) [N, N m]",
    "f_hand": "wrench the simulated hand applies to the grip (NaN without a simulated hand) [N, N m]",
    "flags": "per-axis bit flags: 1 sliding, 2 slave command clamped, 4 scaled force clamped, "
             "8 invalid master sample, 16 the safety net holds PD, 32 the safety net holds the motors off",
}
SIGNALS: tuple[str, ...] = tuple(SIGNAL_DOCS)
_IDX = {name: i for i, name in enumerate(SIGNALS)}
N_SIGNALS = len(SIGNALS)

FLAG_SLIDING, FLAG_SLAVE_CLAMP, FLAG_FORCE_CLAMP, FLAG_INVALID = 1.0, 2.0, 4.0, 8.0
FLAG_NET_PD, FLAG_NET_OFF = 16.0, 32.0

(_FO, _FIN, _FRM, _FE, _FCOMP, _FSYS, _FMOT, _FACT, _V, _VHAT, _S, _XM, _XD, _XS, _XSREF, _FR, _FEXT,
 _FHAND, _FLAGS) = range(N_SIGNALS)

_NAN6 = [math.nan] * 6
_INVALID6 = [FLAG_INVALID] * 6
_PACK_ROW = struct.Struct(f"{N_SIGNALS * 6}d").pack_into
_PACK_ONE = struct.Struct(f"{N_SIGNALS}d").pack_into
_chain = itertools.chain.from_iterable


# The tick's 19 lists into a buffer, written out: unpacking each list is half the cost of chaining
# them (2 us); ``ControlLoop._record`` indexes one entry of each (a third of ``map(itemgetter)``).
def _pack_all(buf, offset: int, src: tuple) -> None:
    """All six entries of the 19 lists of ``src`` (``SIGNALS`` order) at byte ``offset``."""
    a, b, c, d, e, f, g, h, i, j, k, l, m, n, o, p, q, r, s = src
    _PACK_ROW(buf, offset, *a, *b, *c, *d, *e, *f, *g, *h, *i, *j, *k, *l, *m, *n, *o, *p, *q, *r, *s)


class TickSignals:
    """Every signal of the last tick: a named view of one ``(K, 6)`` array (``SIGNALS`` order).

    ``signals.f_o`` etc. are (6,) views (valid until the next tick); ``signals.array`` is the
    whole (K, 6) block and ``signals.flat`` its (6K,) flat view (what recordings and the viewer's
    rings read). The documentation of each name is ``SIGNAL_DOCS``.

    The tick publishes its signals as references to the 19 six-float lists it computed (one
    tuple, ~0.15 us); the array is filled from them when it is first read after the tick (one
    ``struct`` pack, ~1 us) and a recording packs them straight into its own buffer. A loop
    nobody reads between ticks (a real-time device loop, the bench) pays for neither. The lists
    are never mutated before the next tick, so a late read sees sample k's values.
    """

    __slots__ = ("_array", "_flat", "_buf", "_src")

    def __init__(self) -> None:
        self._array = np.full((N_SIGNALS, 6), np.nan)
        self._flat = self._array.reshape(-1)
        self._buf = memoryview(self._flat)
        self._src: tuple | None = None  # the tick's 19 lists, not yet packed into the array

    @property
    def array(self) -> np.ndarray:
        """(K, 6) signals of the last tick (``SIGNALS`` order)."""
        src = self._src
        if src is not None:
            _pack_all(self._buf, 0, src)
            self._src = None
        return self._array

    @property
    def flat(self) -> np.ndarray:
        """(6K,) flat view of :attr:`array` (row-major: signal, then axis)."""
        if self._src is not None:
            self.array  # noqa: B018 -- fills the array
        return self._flat

    def __getattr__(self, name: str) -> np.ndarray:
        i = _IDX.get(name)
        if i is None:
            raise AttributeError(f"no tick signal {name!r}; signals are {', '.join(SIGNALS)}")
        return self.array[i]

    def as_dict(self) -> dict[str, np.ndarray]:
        """Copies of all signals by name."""
        arr = self.array
        return {n: arr[i].copy() for i, n in enumerate(SIGNALS)}


@dataclass
class RunRecord:
    """Every tick of a run: ``data`` (n, K, len(axes)) with one slice per signal, plus the run's facts.

    ``record.f_o`` is an (n, len(axes)) view of signal ``f_o`` for the recorded axes (all six by
    default; the pulse runs keep only x). Only the ``SIGNALS`` names read signals: the record
    type's earlier field names (``operator_force``, ``master_pos``, ...) are gone from the code,
    and an old rerun file's entity names map to signals through ``haptic.recording.LEGACY_NAMES``.
    """

    dt_s: float
    """Control period [s]."""
    data: np.ndarray
    """(capacity, K, n_axes) tick signals (``SIGNALS`` order)."""
    axes: tuple[int, ...] = tuple(range(6))
    """Which axes (AXIS_NAMES indices) are recorded."""
    n_ticks: int = 0
    """Ticks recorded."""
    slave_clamps: int = 0
    """Ticks where the slave command was clamped (stroke or rate)."""
    force_clamps: int = 0
    """Ticks where the scaled force was clamped."""
    invalid_samples: int = 0
    """Ticks without a valid master sample."""
    fault: str = ""
    """Latched fault that ended the run early, in words ("" when none)."""
    interrupted: bool = False
    """The run was stopped by Ctrl-C."""
    wall_s: float = 0.0
    """Wall-clock time of the run [s]."""
    info: dict = field(default_factory=dict)
    """What else the run reports (device statistics, final sample, ...)."""
    signals: tuple[str, ...] = SIGNALS
    """The signals ``data`` holds, in its second axis (all of ``SIGNALS`` unless a batch run kept
    fewer: ``haptic.batch``)."""

    @staticmethod
    def allocate(n_ticks: int, dt_s: float, axes: tuple[int, ...] = tuple(range(6))) -> "RunRecord":
        """A record for up to ``n_ticks`` ticks (NaN-filled)."""
        return RunRecord(dt_s, np.full((int(n_ticks), N_SIGNALS, len(axes)), np.nan), tuple(axes))

    def __getattr__(self, name: str) -> np.ndarray:
        if name.startswith("__") or name == "signals":
            raise AttributeError(name)
        sig = self.signals
        i = _IDX.get(name) if sig is SIGNALS else (sig.index(name) if name in sig else None)
        if i is None:
            if name in _IDX:
                raise AttributeError(f"this RunRecord kept only {', '.join(sig)}, not {name!r}")
            raise AttributeError(f"RunRecord has no attribute or signal {name!r}")
        return self.data[: self.n_ticks, i]

    @property
    def t_s(self) -> np.ndarray:
        """(n,) tick times k Ts [s]."""
        return np.arange(self.n_ticks) * self.dt_s

    def signal(self, name: str) -> np.ndarray:
        """(n, n_axes) signal ``name`` (a view)."""
        return self.__getattr__(name)

    def full_axes(self, name: str) -> np.ndarray:
        """(n, 6) signal ``name`` with the unrecorded axes NaN."""
        out = np.full((self.n_ticks, 6), np.nan)
        out[:, list(self.axes)] = self.signal(name)
        return out

    @property
    def n_steps(self) -> int:
        return self.n_ticks
