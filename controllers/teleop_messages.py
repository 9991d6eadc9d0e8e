"""The messages the two ports of a ``controllers.teleop`` architecture exchange: fixed-length
float64 vectors, a header and named six-vector blocks (the wire layout of docs/slave-protocol.md)."""

from __future__ import annotations

import numpy as np

__all__ = ["HEADER", "DOWN_BLOCKS", "UP_BLOCKS", "DOWN_LEN", "UP_LEN", "block", "new_down", "new_up",
           "UP_FLAG_POSITION_CLAMP", "UP_FLAG_FORCE_CLAMP"]

#: Header of every message: sender's tick (sequence), flag bits, two counters.
HEADER = ("seq", "flags", "count_a", "count_b")
#: master -> slave: displacement from the start [m, rad], velocity [m/s, rad/s], a wave variable,
#: the port's cumulative energy in (``energy``) and out (``aux``) [J], and the cumulative energy it
#: grants the receiver (``budget``; wave: of the waves sent, sum w^2/2 Ts; passivity: its input energy
#: less what it keeps in its own reservoir), all in master units.
DOWN_BLOCKS = ("x_m", "v_m", "wave", "energy", "aux", "budget")
#: slave -> master: scaled force F_rm [N, N m] (master units), slave pose x_s [m, rad] (slave
#: units), its servo reference after the limiter (slave units), the sensor's F_r [N, N m] (slave
#: units), a wave variable (position-position: the slave's coupling point x_c), the port's cumulative
#: energy in (``energy``) and out (``aux``) [J] and the energy it grants the master (``budget``), master units.
UP_BLOCKS = ("f_rm", "x_s", "x_s_ref", "f_r", "wave", "energy", "aux", "budget")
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
