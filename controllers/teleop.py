"""Bilateral teleoperation architectures over a delayed channel: the two ends and their messages.

Each architecture has a *master port* (beside the master device's force law) and a *slave port*
(beside the slave's servo and force sensor). The two exchange one message per control period in
each direction through a channel that may delay, lose, reorder or duplicate them
(``haptic.tele.channel``, or UDP: ``haptic slave``). Everything here is in **master units**: the
slave's position is scaled up (``x_s / alpha_p``) and its force is the scaled, limited force
``F_rm = S_f(F_r)`` before it is sent, so the power a port exchanges is the power the operator
feels, and passivity is judged where the hand is. The contact experiments' environments are then
a ``alpha_f alpha_p k_env = 1000 N/m`` spring in master units (``K_ENV_MASTER``).

Messages are float64 vectors of fixed length (:data:`DOWN_LEN`, :data:`UP_LEN`): a header
(``seq``: the sender's tick, ``flags``, two counters) and named six-vector blocks
(:data:`DOWN_BLOCKS`, :data:`UP_BLOCKS`), read with :func:`block`. A port keeps only the newest
message by ``seq`` (a late one is stale, a lost one leaves the last value held).

Ports, per tick ``k`` (``haptic.tele.link`` calls them in this order):

* master: ``receive(up)`` for each arrived up message, ``force()`` once (the ``F_rm`` the master's
  law gets), ``message(k, dx)`` (the master's displacement from its start);
* slave: ``message(k, f_rm, x_s, up)`` (fills the up message: the sensor's force of this tick),
  ``receive(down)`` for each arrived down message, ``command(f_rm, x_s)`` once (the displacement the
  slave servo is to follow, master units).

**Energy** (time-domain passivity observers, Hannaford and Ryu 2002, in the two-port energy-flow
form of Ryu, Artigas and Preusche 2010). Every port of every architecture counts the energy that
flows *into* the channel at its side, ``e_in``, and *out of* it, ``e_out`` (six axes, cumulative,
each non-decreasing), with the power ``P_m = F_m v_m`` at the master (``F_m`` the force the port
hands the master's law, ``v_m`` the velocity it used to compute it: the backward difference of the
last displacement it was sent, so that the port's controller acts on exactly what it counts) and
``P_s = -F_s v_c`` at the slave (``F_s`` this tick's sensed force, ``v_c`` the velocity of the
command this tick). Both go into every message (``energy``: ``e_in``, ``aux``: ``e_out``), so
either side (and a UDP master's metrics) can judge the whole channel: the energy it *generated*
is ``sum(e_out) - sum(e_in)`` over both ports, <= 0 for a passive channel.

Architectures (stable names, :data:`ARCHITECTURES`; ``design(round_trip_s, k_env)`` gives each
one's parameters for a declared round-trip delay; docs/teleoperation.md has the derivations):

* :class:`PositionForce` ``position-force`` -- paper Fig. 3, unguarded (observers only).
* :class:`Passivity` ``passivity`` -- position-force with a passivity observer/controller at each
  port (Ryu, Artigas, Preusche 2010) and energy-gated position-drift compensation: the channel is
  passive for any delay, time-varying delay, loss, reordering and duplication (with this master the
  loop is not stable in contact beyond zero delay: docs/teleoperation.md).
* :class:`WaveVariables` ``wave`` -- Niemeyer and Slotine 1991 wave transform, impedance matched at
  the slave, with impedance ``b`` per axis designed for the delay, energy-supervised hold on loss,
  energy-gated drift compensation. The default (:data:`DEFAULT_ARCHITECTURE`).
* :class:`PositionPosition` ``position-position`` -- symmetric P+d coupling (stiffness ``K_c``,
  master damping ``B_m``) with the slave made compliant by an admittance on its force sensor
  (damping ``b_s``); stable for constant delay when ``4 B_m b_s > K_c^2 (T_1^2 + T_2^2)`` (Nuno,
  Ortega, Barabanov, Basanez 2008), no energy guarantee on loss.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "HEADER",
    "DOWN_BLOCKS",
    "UP_BLOCKS",
    "DOWN_LEN",
    "UP_LEN",
    "block",
    "new_down",
    "new_up",
    "UP_FLAG_POSITION_CLAMP",
    "UP_FLAG_FORCE_CLAMP",
    "K_ENV_MASTER",
    "PositionForce",
    "Passivity",
    "WaveVariables",
    "PositionPosition",
    "ARCHITECTURES",
    "DEFAULT_ARCHITECTURE",
    "architecture",
    "design",
]

from controllers.teleop_messages import (  # noqa: F401 (the layout is part of this module's API)
    DOWN_BLOCKS,
    DOWN_LEN,
    HEADER,
    UP_BLOCKS,
    UP_FLAG_FORCE_CLAMP,
    UP_FLAG_POSITION_CLAMP,
    UP_LEN,
    block,
    new_down,
    new_up,
)

#: The contact environments in master units: alpha_f alpha_p k_env [N/m] (wall and sample alike).
K_ENV_MASTER = 1000.0

_Z6 = (0.0,) * 6


def _finite(name: str, value, *, positive: bool = False, nonnegative: bool = False) -> float:
    """An architecture parameter as a float, refused (naming it) when it is not finite or out of range."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"architecture parameter {name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or (positive and v <= 0.0) or (nonnegative and v < 0.0):
        need = "> 0" if positive else ">= 0" if nonnegative else "finite"
        raise ValueError(f"architecture parameter {name} must be finite and {need}, got {value!r}")
    return v


def _six(name: str, value) -> np.ndarray:
    """A per-axis parameter: one number for every axis or six (AXIS_NAMES order), each finite and > 0."""
    vals = [value] * 6 if isinstance(value, (int, float)) else list(value)
    if len(vals) != 6:
        raise ValueError(f"architecture parameter {name} must be one number or six, got {value!r}")
    return np.array([_finite(name, v, positive=True) for v in vals])


class _MasterPort:
    """What every master port shares: newest-by-seq, the displacement and velocity it sends, its
    energy observer (module docstring). Subclasses set ``_read(up)`` and ``_force() -> F_m``."""

    def __init__(self, dt_s: float) -> None:
        self.dt_s = _finite("dt_s", dt_s, positive=True)
        self.reset()

    def reset(self) -> None:
        self.seq_in = -1
        self.f = np.zeros(6)
        """The force of the last ``force()`` [N, N m] (master units)."""
        self.dx = np.zeros(6)
        self._dx_prev = np.zeros(6)
        self.v = np.zeros(6)
        """Velocity of the last displacement sent [m/s, rad/s] (what ``force()`` pairs with its force)."""
        self.e_in = np.zeros(6)
        """Energy that flowed into the channel at this port [J] (cumulative, per axis)."""
        self.e_out = np.zeros(6)
        """Energy that flowed out of the channel at this port [J] (cumulative, per axis)."""
        self.peer_e_in = np.zeros(6)
        """The slave port's ``e_in`` as its newest message said."""
        self.peer_e_out = np.zeros(6)
        self.dissipated = np.zeros(6)
        """Energy the port's passivity controller removed [J] (cumulative; zero without one)."""
        self.pc_ticks = 0
        """Ticks on which the passivity controller acted (any axis)."""
        self._reset()

    def _reset(self) -> None:
        pass

    def receive(self, up: np.ndarray) -> bool:
        """Take an arrived up message; returns False (ignored) when it is older than the newest."""
        if up[0] <= self.seq_in:
            return False
        self.seq_in = int(up[0])
        self.peer_e_in = block(up, "energy").copy()
        self.peer_e_out = block(up, "aux").copy()
        self._read(up)
        return True

    def _account(self, f: np.ndarray) -> None:
        p = f * self.v * self.dt_s
        self.e_in += np.maximum(p, 0.0)
        self.e_out += np.maximum(-p, 0.0)

    def force(self) -> np.ndarray:
        """``F_rm`` for the master's law this tick (master units); call once per tick."""
        f = self._force()
        self._account(f)
        self.f = f
        return f

    def message(self, k: int, dx_m) -> np.ndarray:
        """This tick's down message from the master displacement ``dx_m`` (master units)."""
        m = new_down(k)
        dx = np.asarray(dx_m, dtype=float)
        v = (dx - self._dx_prev) / self.dt_s
        block(m, "x_m")[:] = dx
        block(m, "v_m")[:] = v
        block(m, "energy")[:] = self.e_in
        block(m, "aux")[:] = self.e_out
        self._dx_prev = dx.copy()
        self.dx = dx
        self.v = v
        self._fill(m)
        return m

    def _fill(self, m: np.ndarray) -> None:
        pass


class _SlavePort:
    """What every slave port shares: newest-by-seq, the master displacement received, the command
    it issued, its energy observer (module docstring). Subclasses set ``_read(down)``,
    ``_command(f) -> x_c`` and may fill more of the up message in ``_fill(up)``."""

    def __init__(self, dt_s: float) -> None:
        self.dt_s = _finite("dt_s", dt_s, positive=True)
        self.reset()

    def reset(self) -> None:
        self.seq_in = -1
        self.dx = np.zeros(6)
        """The newest master displacement received (master units)."""
        self._dx_last = np.zeros(6)
        self.x_c = np.zeros(6)
        """The displacement commanded last (master units)."""
        self.v_c = np.zeros(6)
        self.e_in = np.zeros(6)
        self.e_out = np.zeros(6)
        self.peer_e_in = np.zeros(6)
        """The master port's ``e_in`` as its newest message said."""
        self.peer_e_out = np.zeros(6)
        self.dissipated = np.zeros(6)
        self.pc_ticks = 0
        self._reset()

    def _reset(self) -> None:
        pass

    def receive(self, down: np.ndarray) -> bool:
        """Take an arrived down message; returns False (ignored) when it is older than the newest."""
        if down[0] <= self.seq_in:
            return False
        self.seq_in = int(down[0])
        self.dx = block(down, "x_m").copy()
        self.peer_e_in = block(down, "energy").copy()
        self.peer_e_out = block(down, "aux").copy()
        self._read(down)
        return True

    def _read(self, down: np.ndarray) -> None:
        pass

    def command(self, f_rm: np.ndarray, x_s_master: np.ndarray) -> np.ndarray:
        """Displacement (master units) the slave's servo is to follow this tick; call once per tick."""
        f = np.asarray(f_rm, dtype=float)
        x = self._command(f)
        self.v_c = (x - self.x_c) / self.dt_s
        p = -f * self.v_c * self.dt_s
        self.e_in += np.maximum(p, 0.0)
        self.e_out += np.maximum(-p, 0.0)
        self.x_c = x
        self._dx_last = self.dx
        return x

    def message(self, k: int, f_rm: np.ndarray, x_s_master: np.ndarray, up: np.ndarray) -> np.ndarray:
        """Fill the architecture's blocks of ``up`` (tick ``k``; the station fills x_s, f_r, flags)."""
        block(up, "f_rm")[:] = f_rm
        block(up, "energy")[:] = self.e_in
        block(up, "aux")[:] = self.e_out
        self._fill(up)
        return up

    def _fill(self, up: np.ndarray) -> None:
        pass


class PositionForce:
    """Position-force (paper Fig. 3): master displacement down, scaled slave force up.

    Master port: ``F_rm`` is the newest received force (held when nothing new arrives). Slave
    port: the servo's reference is the newest received displacement. Energy is observed, never
    controlled: with a round-trip delay in stiff contact this is the architecture that goes
    unstable (Anderson and Spong 1989); it is kept for comparison. No parameters.
    """

    name = "position-force"

    @staticmethod
    def design(round_trip_s: float = 0.0, k_env_n_per_m: float = K_ENV_MASTER) -> dict:
        """No parameters: position-force is not designed for a delay (its stability limit is measured)."""
        return {}

    class MasterPort(_MasterPort):
        def _read(self, up: np.ndarray) -> None:
            self._f_new = block(up, "f_rm").copy()

        def _reset(self) -> None:
            self._f_new = np.zeros(6)

        def _force(self) -> np.ndarray:
            return self._f_new

    class SlavePort(_SlavePort):
        def _command(self, f: np.ndarray) -> np.ndarray:
            return self.dx


class Passivity:
    """Position-force with the time-domain passivity approach on the channel (Ryu, Artigas and
    Preusche 2010, for time-varying delay; Hannaford and Ryu 2002 for the observer/controller).

    Each port sends its cumulative input energy ``e_in``; the other port keeps its own output
    energy at or below what it last heard: ``e_out_m[k] <= e_in_s(received)`` at the master and
    ``e_out_s[k] <= e_in_m(received)`` at the slave. Since received energies are never newer than the
    sender's, ``e_out_m + e_out_s <= e_in_s + e_in_m``: the channel is passive for any delay, any
    variation of it, loss (energies are cumulative: the next message carries what a lost one said),
    reordering and duplication (newest by ``seq``).

    * Master PC (impedance causality: velocity in, force out): when ``F_d v < 0`` would take more
      energy than is available, ``F_m = c F_d`` with ``c`` in [0, 1] chosen to use exactly what is
      available, i.e. a damper ``F_m = F_d + beta v`` with ``beta = (1 - c)(-F_d v) / v^2 >= 0``.
    * Slave PC (admittance causality: force in, position command out): the commanded velocity
      ``v_d`` is scaled by ``c`` in [0, 1] when ``F_s v_d`` would exceed the energy available (a
      series damper ``v_c = v_d - alpha F_s``, ``alpha >= 0``).
    * Position drift (the slave PC holds back the command): the slave follows the master's increments
      ``x_d[k] - x_d[k-1]`` first (a retreat returns energy and is always allowed), then ``(x_d -
      x_c) / drift_tau_s`` from what is left of the budget (never from this tick's retreat), so the
      drift decays whenever the energy allows it (always in free space, where the force does no work).
    * Optional master reservoir (``reservoir_share`` of each input increment, while the master holds
      less than ``reservoir_j``): the master grants the slave only its input less what it keeps
      (sent as ``budget``, non-decreasing) and may spend what it keeps itself, so it can pay a retreat
      before the slave's returned energy arrives; still passive (``e_out_m <= e_in_s + kept``,
      ``e_out_s <= e_in_m - kept``). Off by default (share 0).

    Parameters: ``drift_tau_s``, ``force_rate_n_per_s``, ``energy_tol_j`` (the declared initial storage
    per port and axis), ``reservoir_j``, ``reservoir_share``. Passive for any delay; see
    docs/teleoperation.md for what the loop does with it.
    """

    name = "passivity"

    @staticmethod
    def design(round_trip_s: float = 0.0, k_env_n_per_m: float = K_ENV_MASTER) -> dict:
        """The drift time constant: ten times the round trip, at least 50 ms (drift correction slower
        than the loop's own delay, so it does not excite it)."""
        rt = _finite("round_trip_s", round_trip_s, nonnegative=True)
        return {"drift_tau_s": max(0.05, 10.0 * rt), "force_rate_n_per_s": 2000.0, "energy_tol_j": 1.0e-4,
                "reservoir_j": 0.01, "reservoir_share": 0.0}

    class MasterPort(_MasterPort):
        def __init__(self, dt_s: float, drift_tau_s: float = 0.05, force_rate_n_per_s: float = 2000.0,
                     energy_tol_j: float = 1.0e-4, reservoir_j: float = 0.01, reservoir_share: float = 0.0) -> None:
            _finite("drift_tau_s", drift_tau_s, positive=True)
            self.rate = _finite("force_rate_n_per_s", force_rate_n_per_s, positive=True)
            self.energy_tol_j = _finite("energy_tol_j", energy_tol_j, nonnegative=True)
            self.reservoir_j = _finite("reservoir_j", reservoir_j, nonnegative=True)
            self.reservoir_share = _finite("reservoir_share", reservoir_share, nonnegative=True)
            if self.reservoir_share > 1.0:
                raise ValueError(f"architecture parameter reservoir_share must be from 0 to 1, got {reservoir_share!r}")
            super().__init__(dt_s)

        def _reset(self) -> None:
            self._f_new = np.zeros(6)
            self.beta = np.zeros(6)
            """The damping the master PC added on the last tick [N s/m] (>= 0)."""
            self.reserved = np.zeros(6)
            """Input energy kept in the master's own reservoir, cumulative [J] (never granted to the slave)."""

        def _read(self, up: np.ndarray) -> None:
            self._f_new = block(up, "f_rm").copy()

        def _account(self, f: np.ndarray) -> None:
            # a share of the input goes to the master's own reservoir while it is below reservoir_j: it
            # pays the master's output in the round trip before the slave's returned energy arrives
            p = f * self.v * self.dt_s
            gain = np.maximum(p, 0.0)
            level = self.peer_e_in + self.reserved - self.e_out
            keep = np.minimum(self.reservoir_share * gain, np.maximum(self.reservoir_j - level, 0.0))
            self.reserved += keep
            self.e_in += gain
            self.e_out += np.maximum(-p, 0.0)

        def _fill(self, m: np.ndarray) -> None:
            block(m, "budget")[:] = self.e_in - self.reserved

        def _force(self) -> np.ndarray:
            fd = self._f_new
            v = self.v
            dt = self.dt_s
            p = fd * v * dt  # > 0: into the channel
            f = fd.copy()
            self.beta[:] = 0.0
            acted = False
            step = self.rate * dt
            for i in range(6):
                strict = self.peer_e_in[i] + self.reserved[i] - self.e_out[i]
                # the target: the received force, or as much of it as the energy that came back allows
                target = fd[i]
                if -p[i] > max(strict, 0.0):
                    target = fd[i] * max(strict, 0.0) / (-p[i])
                    acted = True
                # no faster than the force limiter's rate (a cut in one tick jolts the master's law:
                # measured +-60 N motor swings at 10 ms round trip), the deficit meanwhile drawn
                # from energy_tol_j, and a hard cut when that is spent
                prev = self.f[i]
                fi = target if abs(target - prev) <= step else prev + math.copysign(step, target - prev)
                if fi * fd[i] < 0.0 or abs(fi) > abs(fd[i]):
                    fi = target  # never reverse nor exceed the received force
                out = -fi * v[i] * dt
                hard = strict + self.energy_tol_j
                if out > max(hard, 0.0):
                    fi = fi * max(hard, 0.0) / out
                    acted = True
                f[i] = fi
                if fi != fd[i] and v[i] != 0.0:
                    self.beta[i] = (fi - fd[i]) / v[i]
                    self.dissipated[i] += (fi - fd[i]) * v[i] * dt
            self.pc_ticks += acted
            return f

    class SlavePort(_SlavePort):
        def __init__(self, dt_s: float, drift_tau_s: float = 0.05, force_rate_n_per_s: float = 2000.0,
                     energy_tol_j: float = 1.0e-4, reservoir_j: float = 0.01, reservoir_share: float = 0.0) -> None:
            self.drift_tau_s = _finite("drift_tau_s", drift_tau_s, positive=True)
            _finite("force_rate_n_per_s", force_rate_n_per_s, positive=True)
            self.energy_tol_j = _finite("energy_tol_j", energy_tol_j, nonnegative=True)
            _finite("reservoir_j", reservoir_j, nonnegative=True)
            _finite("reservoir_share", reservoir_share, nonnegative=True)
            super().__init__(dt_s)

        def _read(self, down: np.ndarray) -> None:
            self.granted = block(down, "budget").copy()

        def _reset(self) -> None:
            self.granted = np.zeros(6)
            """The energy the master grants (its input less its reservoir), as its newest message said."""
            self.scale = np.ones(6)
            """The slave PC's factor on the commanded velocity on the last tick (in [0, 1])."""

        def _command(self, f: np.ndarray) -> np.ndarray:
            dt = self.dt_s
            drift_free = np.array_equal(self.x_c, self._dx_last)
            if drift_free:
                # no drift: the master's increment alone (position-force's command when it is allowed)
                v1 = (self.dx - self.x_c) / dt
                v2 = np.zeros(6)
            else:
                v1 = (self.dx - self._dx_last) / dt
                v2 = (self._dx_last - self.x_c) / max(self.drift_tau_s, dt)
            # the master's increment first (a retreat returns energy and is always allowed), then the
            # drift correction from what is left of the budget -- never from what this tick's retreat
            # returns: that energy is the master's, which it needs before the slave's force can leave
            # it (a correction that spent it kept a lagging slave from retreating at all)
            avail = self.granted + self.energy_tol_j - self.e_out
            self.scale[:] = 1.0
            acted = False
            for v in (v1, v2):
                o = f * v * dt
                for i in range(6):
                    if o[i] <= 0.0:
                        continue
                    if o[i] > avail[i]:
                        c = max(avail[i], 0.0) / o[i]
                        if v is v1:
                            self.scale[i] = c
                            acted = True
                        self.dissipated[i] += (1.0 - c) * o[i]
                        v[i] *= c
                    avail[i] -= f[i] * v[i] * dt
            self.pc_ticks += acted
            if drift_free and not acted:
                return self.dx.copy()
            return self.x_c + (v1 + v2) * dt


class WaveVariables:
    """Wave variables (Niemeyer and Slotine 1991) with impedance ``b`` [N s/m].

    Master: from the received wave ``v_m`` and its velocity ``xd_m``: ``F_m = b xd_m - sqrt(2b) v_m``,
    sends ``u_m = sqrt(2b) xd_m - v_m``. Slave: from the received ``u_s`` and its force ``F_s``:
    ``xd_s = (sqrt(2b) u_s - F_s) / b``, sends ``v_s = u_s - sqrt(2/b) F_s``. At each port
    ``F xd = (u^2 - v^2) / 2`` exactly, so the channel is passive when no port uses more wave energy
    than was sent to it: a port holds the last wave when none arrives (loss, jitter, a delay that
    grows) but never spends more than the waves it received carried (Hirche and Buss's
    energy-supervised hold; a time-varying delay is covered the same way).

    Position drift (the slave integrates a velocity): a correction ``(x_d - x_c) / drift_tau_s``
    toward the master's transmitted displacement, paid for from an energy account it fills itself
    (a correction that does no work or takes energy out of the environment is free; one that
    pushes into it spends only what earlier corrections took out), so it never adds energy.

    Design (:meth:`design`): in contact the channel is a spring ``b / T`` (``T`` the one-way
    delay) in series with the environment, in free space a mass ``b T``. Per axis, ``b = B_MAX``
    (the largest the master's law takes, measured) while ``b T <= M_MAX`` (the hand's own mass),
    else ``M_MAX / T``. The environment does not change the choice (the felt stiffness
    ``k (b/T) / (k + b/T)`` grows with ``b`` for any ``k``). ``b`` may be one number or six.
    """

    name = "wave"
    #: the largest b each axis' master law takes [N s/m; N m s/rad] (measured: x 10 in contact at zero
    #: delay, 20 tripped the safety net; z 10 tripped it at the palpation's start on the sample, 5 did
    #: not; y taken as z; the wrist scaled by its hand inertia, 5e-4 kg m^2 against 0.5 kg)
    B_MAX = (10.0, 5.0, 5.0, 0.01, 0.01, 0.01)
    #: the largest felt channel mass b T per axis [kg; kg m^2]: the hand's own
    M_MAX = (0.5, 0.5, 0.5, 5.0e-4, 5.0e-4, 5.0e-4)
    VELOCITY_CUTOFF_HZ = 50.0

    @staticmethod
    def design(round_trip_s: float = 0.0, k_env_n_per_m: float = K_ENV_MASTER) -> dict:
        rt = _finite("round_trip_s", round_trip_s, nonnegative=True)
        _finite("k_env_n_per_m", k_env_n_per_m, positive=True)  # validated; b does not depend on it
        T = 0.5 * rt
        W = WaveVariables
        b = [bm if T * bm <= mm else mm / T for bm, mm in zip(W.B_MAX, W.M_MAX)]
        return {"b": b, "drift_tau_s": max(0.05, 10.0 * rt), "energy_tol_j": 2.0e-3,
                "velocity_cutoff_hz": WaveVariables.VELOCITY_CUTOFF_HZ}

    class _Hold:
        """Energy-supervised hold of a received wave (six axes): the budget is the sender's cumulative
        wave energy as of the newest message (lost waves entered the channel too), the use of each
        tick is counted, and a held wave is scaled down so the use never exceeds the budget."""

        def __init__(self, dt_s: float, reserve_j: float) -> None:
            self.dt_s = dt_s
            self.reserve = reserve_j
            self.w = np.zeros(6)
            self.budget = np.zeros(6)
            self.used = np.zeros(6)

        def take(self, msg: np.ndarray) -> None:
            self.w = block(msg, "wave").copy()
            self.budget = block(msg, "budget").copy()

        def use(self) -> np.ndarray:
            w = self.w
            e = 0.5 * w * w * self.dt_s
            left = self.budget + self.reserve - self.used
            out = w.copy()
            over = e > left
            if over.any():
                out[over] = np.sign(w[over]) * np.sqrt(2.0 * np.maximum(left[over], 0.0) / self.dt_s)
            self.used += 0.5 * out * out * self.dt_s
            return out

    class MasterPort(_MasterPort):
        def __init__(self, dt_s: float, b: float = 10.0, drift_tau_s: float = 0.05, energy_tol_j: float = 2.0e-3,
                     velocity_cutoff_hz: float = 0.0) -> None:
            self.b = _six("b", b)
            _finite("drift_tau_s", drift_tau_s, positive=True)
            self.energy_tol_j = _finite("energy_tol_j", energy_tol_j, nonnegative=True)
            fc = _finite("velocity_cutoff_hz", velocity_cutoff_hz, nonnegative=True)
            self._va = math.exp(-2.0 * math.pi * fc * dt_s) if fc > 0.0 else 0.0
            super().__init__(dt_s)

        def message(self, k: int, dx_m) -> np.ndarray:
            v_prev = self.v
            m = super().message(k, dx_m)
            if self._va:  # the port's velocity: the backward difference through a first-order low-pass
                self.v = self._va * v_prev + (1.0 - self._va) * self.v
            return m

        def _reset(self) -> None:
            self._hold = WaveVariables._Hold(self.dt_s, self.energy_tol_j)
            self.u = np.zeros(6)
            """The wave sent last (u_m)."""
            self.sent = np.zeros(6)
            """Cumulative energy of the waves sent [J]."""

        def _read(self, up: np.ndarray) -> None:
            self._hold.take(up)

        def _force(self) -> np.ndarray:
            w = self._hold.use()
            r = np.sqrt(2.0 * self.b)
            f = self.b * self.v - r * w
            self.u = r * self.v - w
            self.sent += 0.5 * self.u * self.u * self.dt_s
            return f

        def _fill(self, m: np.ndarray) -> None:
            block(m, "wave")[:] = self.u
            block(m, "budget")[:] = self.sent

    class SlavePort(_SlavePort):
        def __init__(self, dt_s: float, b: float = 10.0, drift_tau_s: float = 0.05, energy_tol_j: float = 2.0e-3,
                     velocity_cutoff_hz: float = 0.0) -> None:
            self.b = _six("b", b)
            _finite("velocity_cutoff_hz", velocity_cutoff_hz, nonnegative=True)
            self.drift_tau_s = _finite("drift_tau_s", drift_tau_s, positive=True)
            self.energy_tol_j = _finite("energy_tol_j", energy_tol_j, nonnegative=True)
            super().__init__(dt_s)

        def _reset(self) -> None:
            self._hold = WaveVariables._Hold(self.dt_s, self.energy_tol_j)
            self.w = np.zeros(6)
            """The wave sent last (v_s)."""
            self.credit = np.zeros(6)
            """Energy the drift correction has taken out and may spend again [J]."""
            self.sent = np.zeros(6)

        def _read(self, down: np.ndarray) -> None:
            self._hold.take(down)

        def _command(self, f: np.ndarray) -> np.ndarray:
            b, dt = self.b, self.dt_s
            u = self._hold.use()
            # impedance matched: a virtual damper b beside the servo, F' = F + b v, so that a free
            # slave returns no wave (v_s = -F / sqrt(2b)) and the line does not ring between the ends
            v = (np.sqrt(2.0 * b) * u - f) / (2.0 * b)
            self.w = -f / np.sqrt(2.0 * b)
            self.sent += 0.5 * self.w * self.w * dt
            c = (self.dx - (self.x_c + v * dt)) / max(self.drift_tau_s, dt)
            e = f * c * dt
            for i in range(6):
                if e[i] > 0.0 and e[i] > self.credit[i]:
                    c[i] *= max(self.credit[i], 0.0) / e[i]
                    e[i] = min(f[i] * c[i] * dt, max(self.credit[i], 0.0))
            self.credit = np.maximum(self.credit - e, 0.0)
            return self.x_c + (v + c) * dt

        def _fill(self, up: np.ndarray) -> None:
            block(up, "wave")[:] = self.w
            block(up, "budget")[:] = self.sent


class PositionPosition:
    """Position-position: a symmetric P+d coupling across the channel.

    Master: ``F_m = K_c (x_m - x_c,d) + B_m xd_m`` (``x_c,d`` the slave's coupling point as it last
    reported, the master's velocity its own). Slave: the servo is made compliant by an admittance
    on its force sensor, ``b_s xd_c = K_c (x_d - x_c) - F_s`` (``x_d`` the received master
    displacement), and it reports ``x_c`` in the up message's ``wave`` block (position-position has
    no wave). In steady contact ``K_c (x_m - x_c) = F_s``: the operator feels ``K_c`` in series with
    the environment, ``K_c k / (K_c + k)``, not the environment alone.

    Design (:meth:`design`): the P+d controller is stable for constant delays ``T_1``, ``T_2`` when
    ``4 B_m b_s > K_c^2 (T_1^2 + T_2^2)`` (Nuno, Ortega, Barabanov, Basanez, IEEE T-RO 24(3) 2008);
    with ``T_1 = T_2 = T`` and a factor 2 of margin, ``B_m b_s = K_c^2 T^2``. ``b_s = 20 N s/m`` (the
    slave's admittance at least 8 ms slow against ``K_c + k`` with ``K_c <= 1500``, eight times the
    force sensor's 1 ms), ``B_m <= 10 N s/m`` (drag the operator feels in free space), hence
    ``K_c = min(1500, sqrt(B_max b_s) / T)`` and ``B_m = max(1, K_c^2 T^2 / b_s)``. ``K_c = 1500`` is
    the master's limit, not the theory's: at zero delay 3000 N/m (with ``B_m`` 3) tripped the master's
    safety net (its sampled law sees the coupling one period late). No energy guarantee under loss
    or time-varying delay.
    """

    name = "position-position"
    K_MAX = 1500.0
    B_MAX = 10.0
    B_SLAVE = 20.0
    B_MIN = 1.0

    @staticmethod
    def design(round_trip_s: float = 0.0, k_env_n_per_m: float = K_ENV_MASTER) -> dict:
        rt = _finite("round_trip_s", round_trip_s, nonnegative=True)
        _finite("k_env_n_per_m", k_env_n_per_m, positive=True)
        T = 0.5 * rt
        P = PositionPosition
        k_c = P.K_MAX if T == 0.0 else min(P.K_MAX, math.sqrt(P.B_MAX * P.B_SLAVE) / T)
        b_m = max(P.B_MIN, k_c * k_c * T * T / P.B_SLAVE)
        return {"k_c": k_c, "b_m": b_m, "b_s": P.B_SLAVE}

    class MasterPort(_MasterPort):
        def __init__(self, dt_s: float, k_c: float = 1500.0, b_m: float = 1.0, b_s: float = 20.0) -> None:
            self.k_c = _finite("k_c", k_c, positive=True)
            self.b_m = _finite("b_m", b_m, nonnegative=True)
            _finite("b_s", b_s, positive=True)
            super().__init__(dt_s)

        def _reset(self) -> None:
            self.x_c = np.zeros(6)

        def _read(self, up: np.ndarray) -> None:
            self.x_c = block(up, "wave").copy()

        def _force(self) -> np.ndarray:
            return self.k_c * (self.dx - self.x_c) + self.b_m * self.v

    class SlavePort(_SlavePort):
        def __init__(self, dt_s: float, k_c: float = 1500.0, b_m: float = 1.0, b_s: float = 20.0) -> None:
            self.k_c = _finite("k_c", k_c, positive=True)
            _finite("b_m", b_m, nonnegative=True)
            self.b_s = _finite("b_s", b_s, positive=True)
            super().__init__(dt_s)

        def _command(self, f: np.ndarray) -> np.ndarray:
            return self.x_c + self.dt_s / self.b_s * (self.k_c * (self.dx - self.x_c) - f)

        def _fill(self, up: np.ndarray) -> None:
            block(up, "wave")[:] = self.x_c


#: Architectures by their stable name (``--architecture``).
ARCHITECTURES = {a.name: a for a in (Passivity, WaveVariables, PositionPosition, PositionForce)}
#: The one a run with a channel gets unless it names another: passive at any delay and loss.
DEFAULT_ARCHITECTURE = WaveVariables.name


def architecture(name: str):
    """The architecture class called ``name``."""
    try:
        return ARCHITECTURES[name]
    except KeyError:
        raise ValueError(f"unknown architecture {name!r}; choose one of {', '.join(ARCHITECTURES)}") from None


def design(name: str, round_trip_s: float = 0.0, k_env_n_per_m: float = K_ENV_MASTER) -> dict:
    """The ports' parameters of architecture ``name`` for a declared round-trip delay and environment
    stiffness (master units): JSON-able keyword arguments of its ``MasterPort`` / ``SlavePort``."""
    return architecture(name).design(round_trip_s, k_env_n_per_m)
