"""Bilateral teleoperation architectures over a delayed channel: the two ends and their messages.

Each architecture has a *master port* (beside the master device's force law) and a *slave port*
(beside the slave's servo and force sensor). The two exchange one message per control period in
each direction through a channel that may delay, lose, reorder or duplicate them
(``haptic.tele.channel``, or UDP: ``haptic slave``). Everything here is in **master units**: the
slave's position is scaled up (``x_s / alpha_p``) and its force is the scaled, limited force
``F_rm = S_f(F_r)`` before it is sent, so the power a port exchanges is the power the operator
feels, and passivity is judged where the hand is.

Messages are float64 vectors of fixed length (:data:`DOWN_LEN`, :data:`UP_LEN`): a header
(``seq``: the sender's tick, ``flags``, two counters) and named six-vector blocks
(:data:`DOWN_BLOCKS`, :data:`UP_BLOCKS`), read with :func:`block`. A port keeps only the newest
message by ``seq`` (a late one is stale, a lost one leaves the last value held).

:class:`PositionForce` is today's architecture (paper Fig. 3): the master sends its displacement,
the slave its scaled force. With no delay it is exactly the in-process loop.
"""

from __future__ import annotations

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
    "PositionForce",
    "ARCHITECTURES",
    "architecture",
]

#: Header of every message: sender's tick (sequence), flag bits, two counters.
HEADER = ("seq", "flags", "count_a", "count_b")
#: master -> slave: displacement from the start [m, rad], velocity [m/s, rad/s], a wave variable,
#: cumulative energy [J] and a spare block, all in master units.
DOWN_BLOCKS = ("x_m", "v_m", "wave", "energy", "aux")
#: slave -> master: scaled force F_rm [N, N m] (master units), slave pose x_s [m, rad] (slave
#: units), its servo reference after the limiter (slave units), the sensor's F_r [N, N m] (slave
#: units), a wave variable, cumulative energy [J] and a spare block (master units).
UP_BLOCKS = ("f_rm", "x_s", "x_s_ref", "f_r", "wave", "energy", "aux")
DOWN_LEN = len(HEADER) + 6 * len(DOWN_BLOCKS)
UP_LEN = len(HEADER) + 6 * len(UP_BLOCKS)
_H = len(HEADER)
_DOWN_IDX = {n: slice(_H + 6 * i, _H + 6 * i + 6) for i, n in enumerate(DOWN_BLOCKS)}
_UP_IDX = {n: slice(_H + 6 * i, _H + 6 * i + 6) for i, n in enumerate(UP_BLOCKS)}

#: up-message flag bits: the slave's position command / scaled force hit its limiter this tick
UP_FLAG_POSITION_CLAMP = 1
UP_FLAG_FORCE_CLAMP = 2


def block(msg: np.ndarray, name: str) -> np.ndarray:
    """The six-vector ``name`` of a down or up message (a view)."""
    idx = _DOWN_IDX if len(msg) == DOWN_LEN else _UP_IDX
    try:
        return msg[idx[name]]
    except KeyError:
        raise KeyError(f"message of length {len(msg)} has no block {name!r}; blocks: {', '.join(idx)}") from None


def new_down(seq: int) -> np.ndarray:
    """An empty master -> slave message of tick ``seq``."""
    m = np.zeros(DOWN_LEN)
    m[0] = seq
    return m


def new_up(seq: int) -> np.ndarray:
    """An empty slave -> master message of tick ``seq``."""
    m = np.zeros(UP_LEN)
    m[0] = seq
    return m


class PositionForce:
    """Position-force (paper Fig. 3): master displacement down, scaled slave force up.

    Master port: ``F_rm`` is the newest received force (held when nothing new arrives). Slave
    port: the servo's reference is the newest received displacement. No energy bookkeeping: with
    a round-trip delay in stiff contact this is the architecture that goes unstable (Anderson and
    Spong 1989); it is kept for comparison.
    """

    name = "position-force"

    class MasterPort:
        def __init__(self, dt_s: float) -> None:
            self.dt_s = dt_s
            self.reset()

        def reset(self) -> None:
            self.seq_in = -1
            self.f = np.zeros(6)
            self.dx = np.zeros(6)
            self._dx_prev = np.zeros(6)

        def receive(self, up: np.ndarray) -> bool:
            """Take an arrived up message; returns False (ignored) when it is older than the newest."""
            if up[0] <= self.seq_in:
                return False
            self.seq_in = int(up[0])
            self.f = block(up, "f_rm").copy()
            return True

        def force(self) -> np.ndarray:
            """``F_rm`` for the master's law this tick (master units)."""
            return self.f

        def message(self, k: int, dx_m) -> np.ndarray:
            """This tick's down message from the master displacement ``dx_m`` (master units)."""
            m = new_down(k)
            dx = np.asarray(dx_m, dtype=float)
            block(m, "x_m")[:] = dx
            block(m, "v_m")[:] = (dx - self._dx_prev) / self.dt_s
            self._dx_prev = dx.copy()
            self.dx = dx
            return m

    class SlavePort:
        def __init__(self, dt_s: float) -> None:
            self.dt_s = dt_s
            self.reset()

        def reset(self) -> None:
            self.seq_in = -1
            self.dx = np.zeros(6)

        def receive(self, down: np.ndarray) -> bool:
            if down[0] <= self.seq_in:
                return False
            self.seq_in = int(down[0])
            self.dx = block(down, "x_m").copy()
            return True

        def command(self, f_rm: np.ndarray, x_s_master: np.ndarray) -> np.ndarray:
            """Displacement (master units) the slave's servo is to follow this tick."""
            return self.dx

        def message(self, k: int, f_rm: np.ndarray, x_s_master: np.ndarray, up: np.ndarray) -> np.ndarray:
            """Fill the architecture's blocks of ``up`` (tick ``k``; the station fills x_s, f_r, flags)."""
            block(up, "f_rm")[:] = f_rm
            return up


#: Architectures by their stable name (``--architecture``).
ARCHITECTURES = {PositionForce.name: PositionForce}


def architecture(name: str):
    """The architecture class called ``name``."""
    try:
        return ARCHITECTURES[name]
    except KeyError:
        raise ValueError(f"unknown architecture {name!r}; choose one of {', '.join(ARCHITECTURES)}") from None
