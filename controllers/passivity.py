"""The runtime safety net: a per-axis passivity observer with saturation and oscillation detectors.

The net does not trust the design. Per axis, at the grip port (force ``F_e = F_o - F_rm`` the law
sees, velocity ``v`` the law measured), it watches three things:

* **energy** (time-domain passivity: Hannaford and Ryu, IEEE T-RA 18(1) 2002; the bounded-credit
  form follows Ryu, Artigas, Preusche, Mechatronics 20(7) 2010): ``E[k] = min(E_cap[k],
  E[k-1] + F_e v Ts)`` with the credit capped at what the device can physically hand back,
  ``E_cap = 1/2 m_store v^2 + E_tol`` (``m_store`` the mass the active level renders, times a
  margin). A passive device whose stored energy is at most that keeps ``E >= 0`` (after each cap
  the inequality restarts from at least the stored energy), so ``E < 0`` means the controller put
  energy into the hand;
* **saturation**: ``|F_mot|`` within 2 % of the motor limit for ``saturation_s`` (the compensator) or
  ``pd_saturation_s`` (PD: a saturated PD still helps the hand through a fast motion's peaks);
* **oscillation**: the RMS of the motor command (clipped at the limit) above ~50 Hz (first-order high-pass, RMS over
  ``oscillation_window_s``) beyond ``oscillation_fraction`` of the motor limit, or a felt limit
  cycle: the port force above ~50 Hz swinging beyond +-``felt_oscillation_n`` and back
  ``felt_alternations`` times within ``felt_window_s`` (a firm grip's 90-130 Hz mode, caught
  before it grows; a contact's step or F/T noise does not alternate like that). The felt detector
  watches the compensator only. (A detector on the compensator's sliding variable far outside its
  boundary layer was tried and dropped: the legacy design's narrow layer reaches 95 phi at a
  contact, harmlessly.)

Levels: 0 the compensator (``pd_sm``), 1 PD, 2 motors off. A trip moves one level down, blended
linearly over ``ramp_s`` (bumpless: the output is the mix of the two laws, both computed every
tick). A level held ``clear_s * 2**trips`` without a trip moves one level back up (back-off: a
condition that returns costs ever less felt time); the compensator comes back only with the axis
at rest, and the caller re-aligns its states then (``controllers.law_kernel.align``, ``ForceLaw.align``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controllers import net_kernel as _nk

__all__ = ["NetParams", "AxisNet", "NET_LEVELS", "TRIP_ENERGY", "TRIP_SATURATION", "TRIP_OSCILLATION"]

NET_LEVELS: tuple[str, ...] = ("pd_sm", "pd", "off")
TRIP_ENERGY, TRIP_SATURATION, TRIP_OSCILLATION = "energy", "saturation", "oscillation"


@dataclass(frozen=True, slots=True, kw_only=True)
class NetParams:
    """Thresholds of the net (module docstring); one set serves every axis (masses per axis)."""

    energy_tolerance_j: float = 2.0e-3
    """E_tol: energy the observer forgives [J, translations] (rotations: times ``rotation_energy_scale``)."""
    rotation_energy_scale: float = 1.0e-2
    """E_tol of a rotation relative to a translation (the wrist's energies are ~100x smaller)."""
    pd_energy_factor: float = 5.0
    """E_tol of the PD level relative to the compensator's: PD is the trusted fallback, and right after
    a fallback it still hands back what the misbehaving law left in the mechanism (measured: a PD at
    2 periods of latency under a firm grip tripped on 2 mJ and the motors-off Z felt 47 N instead of 4)."""
    storage_mass_margin: float = 2.0
    """m_store = margin x the mass a level may hand back: the reference mass for the compensator; the
    mechanism's own mass for PD and motors off (after a fallback the heavy mechanism returns what it
    stored: with m / (1 + K_p) a PD that took over from the legacy design's chatter tripped to motors
    off 80 ms later and the hand felt the bare mechanism, 32 N on Y)."""
    saturation_s: float = 10.0e-3
    """Time at the motor limit that trips the compensator [s] (it winds up on saturated motors: the 2.4 Hz
    spiral unguarded, Y 121-136 N against the motors-off 36-71 N)."""
    pd_saturation_s: float = 0.2
    """Time at the motor limit that trips PD to motors off [s]. A PD on saturated motors still carries part
    of the mechanism for the hand (measured, the 2.4 Hz spiral where the hand asks Y for ~100 N: PD unguarded
    21-31 N against the motors-off 36-71 N; with 10 ms here the net turned the motors off and the hand felt
    the motion the light rendering had left behind, 57-72 N). A hand's periodic motion saturates the motors
    for part of each half period, ``(pi - 2 asin(L / D)) / (2 pi f)``: 0.13 s at 2.4 Hz (demand D ~ 104 N,
    limit L 60 N), 0.14 s at 3 Hz (D ~ 280 N); a fault saturates them for good."""
    oscillation_cutoff_hz: float = 50.0
    """High-pass corner of the oscillation detector [Hz]."""
    oscillation_window_s: float = 50.0e-3
    """RMS window of the oscillation detector [s]."""
    oscillation_fraction: float = 0.15
    """Trip when the high-passed motor RMS exceeds this fraction of the motor limit."""
    felt_oscillation_n: float = 0.08
    """Swing of the high-passed port force that counts [N; rotations: times ``rotation_felt_scale``]
    (4 sigma of 20 mN RMS F/T noise, which at 2.5 sigma tripped it; the ideal loop's felt chatter is 0.0006 N RMS)."""
    felt_alternations: float = 6.0
    """Swings of alternating sign within ``felt_window_s`` that trip (three cycles)."""
    rotation_felt_scale: float = 0.02
    """The felt-oscillation threshold of a rotation relative to a translation's [N m per N] (a 20 mm lever)."""
    felt_window_s: float = 50.0e-3
    """Memory of the felt-oscillation counter [s] (a leaky count: it reaches six only for swings faster than ~50 Hz)."""
    ramp_s: float = 20.0e-3
    """Blend time of a level change [s]."""
    settle_s: float = 50.0e-3
    """After a level change completes, the detectors restart from rest and wait this long [s] (the
    oscillation that tripped the level above must not trip the one below while it dies out)."""
    clear_s: float = 1.0
    """Quiet time before a level comes back (doubled per trip of the axis) [s]."""
    max_backoff: int = 5
    """Cap of the doubling (clear_s * 2**5 = 32 s)."""
    rest_velocity_m_per_s: float = 0.02
    """The compensator comes back only while the axis is this slow [m/s; rotations: rad/s times
    ``rotation_rest_scale``]: re-entering at speed on a rig it cannot hold is a jolt (measured: a
    return at 0.8 m/s with one period too much latency reached 24 N before the energy tripped)."""
    rotation_rest_scale: float = 5.0
    """Rest velocity of a rotation relative to a translation's [rad/s per m/s]."""
    rest_force_n: float = 0.1
    """... and while the reference model's input ``(1 + K_p) F_e`` is this small [N; rotations: N m
    times ``rotation_rest_scale`` x 1e-3]: a PD leaves a steady force error in contact, which the
    reference model would turn into an acceleration the moment the compensator came back (measured:
    a return with 0.07 N of force error pressing into the soft sample had the motor at 31 N on the
    first tick, ``K_v Ts (1 + K_p) F_e / m_hat``, and diverged)."""
    rest_s: float = 0.25
    """How long the axis must have stayed below the rest velocity before the compensator comes back [s]."""

    def __post_init__(self) -> None:
        for f in self.__dataclass_fields__:
            v = getattr(self, f)
            if f == "max_backoff":
                if not (isinstance(v, int) and v >= 0):
                    raise ValueError(f"NetParams.max_backoff must be an int >= 0, got {v!r}")
            elif not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"NetParams.{f} must be finite and > 0, got {v!r}")


class AxisNet:
    """The net of one axis (module docstring): ``controllers.net_kernel.net_step`` on the axis'
    coefficient and state rows, run interpreted (``haptic.force_law.ForceLaw`` runs the same step
    compiled, inside ``controllers.law_kernel.law_net_step``, on rows it owns; this class then reads
    them: ``ForceLaw.nets``).

    Args:
        params: ``NetParams``.
        dt_s: control period [s].
        motor_limit: the axis' motor force limit [N or N m].
        masses: masses levels 0, 1, 2 may hand back (``storage_mass_margin``) [kg or kg m^2].
        rotation: a rotational axis (energies scaled by ``rotation_energy_scale``).
        floor: the level the law runs at when nothing trips (0: pd_sm, 1: a PD law).
        force_gain: ``1 + K_p`` of the axis (the reference model sees ``force_gain F_e``).
        rows: ``(ncoef_row, nstate_row)`` to use instead of rows of its own (views into a caller's
            arrays; ``ncoef_row`` must be what :func:`controllers.net_kernel.net_coefficients` gives
            for the other arguments).
    """

    __slots__ = ("p", "dt_s", "coef", "state")

    def __init__(self, params: NetParams, dt_s: float, motor_limit: float, masses: tuple[float, float, float],
                 rotation: bool = False, floor: int = 0, force_gain: float = 1.0, *, rows=None) -> None:
        self.p = params
        self.dt_s = float(dt_s)
        if rows is None:
            self.coef = _nk.net_coefficients(params, dt_s, motor_limit, masses, rotation=rotation, floor=floor,
                                             force_gain=force_gain)
            """The axis' ``NET_COEF_FIELDS`` row."""
            self.state = _nk.net_rest_state(self.coef)
            """The axis' ``NET_STATE_FIELDS`` row (advanced in place by :meth:`step`)."""
        else:
            self.coef, self.state = rows
        self.reset()

    def reset(self) -> None:
        """At the floor level, full credit, detectors at rest, no trips."""
        self.state[:] = _nk.net_rest_state(self.coef)

    def step(self, f_e: float, v: float, f_sm: float, f_pd: float, f_off: float) -> float:
        """One period: port force and velocity, the three laws' motor commands -> the command to apply."""
        return float(_nk.net_step(self.coef, self.state, f_e, v, f_sm, f_pd, f_off))

    @property
    def floor(self) -> int:
        """The level the law runs at when nothing trips (0: pd_sm, 1: a PD law)."""
        return int(self.coef[_nk.NC_FLOOR])

    @property
    def target(self) -> int:
        """Level the net is at or moving to: 0 pd_sm, 1 pd, 2 off."""
        return int(self.state[_nk.NS_LEVEL])

    level = target

    @property
    def mix(self) -> float:
        """Blend position in [0, 2]: 0 pd_sm, 1 pd, 2 off (fractions: a ramp in progress)."""
        return float(self.state[_nk.NS_MIX])

    @property
    def e(self) -> float:
        """The observer's energy credit [J]."""
        return float(self.state[_nk.NS_E])

    @property
    def trips(self) -> int:
        """Trips so far."""
        return int(self.state[_nk.NS_TRIPS])

    @property
    def transitions(self) -> int:
        """Level changes so far (down and up)."""
        return int(self.state[_nk.NS_TRANSITIONS])

    @property
    def last_trip(self) -> str:
        """Cause of the last trip (``energy``, ``saturation``, ``oscillation``; empty: none)."""
        return _nk.TRIP_CODES[int(self.state[_nk.NS_LAST_TRIP])]

    @property
    def realign(self) -> bool:
        """True for the one tick where the level returned to 0 (the caller re-aligns the compensator)."""
        return bool(self.state[_nk.NS_REALIGN])

    @property
    def settle(self) -> int:
        """Ticks left with the detectors held at rest after a level change."""
        return int(self.state[_nk.NS_SETTLE])

    @property
    def m_store(self) -> tuple[float, float, float]:
        """The masses levels 0, 1, 2 may hand back, times ``storage_mass_margin`` [kg or kg m^2]."""
        return tuple(self.coef[_nk.NC_M0: _nk.NC_M0 + 3].tolist())

    @property
    def e_tols(self) -> tuple[float, float, float]:
        """The energy tolerance of levels 0, 1, 2 [J]."""
        return tuple(self.coef[_nk.NC_ET0: _nk.NC_ET0 + 3].tolist())
