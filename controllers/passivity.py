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
    """The net of one axis (module docstring).

    Args:
        params: ``NetParams``.
        dt_s: control period [s].
        motor_limit: the axis' motor force limit [N or N m].
        masses: masses levels 0, 1, 2 may hand back (``storage_mass_margin``) [kg or kg m^2].
        rotation: a rotational axis (energies scaled by ``rotation_energy_scale``).
        floor: the level the law runs at when nothing trips (0: pd_sm, 1: a PD law).
        force_gain: ``1 + K_p`` of the axis (the reference model sees ``force_gain F_e``).
    """

    __slots__ = ("p", "dt_s", "lim", "m_store", "e_tol", "hp_a", "rms_a", "osc_sq", "sat_n", "ramp_d",
                 "clear_n", "e", "level", "target", "mix", "sat_count", "hp_y", "hp_u", "hp2_y", "hp2_u", "osc", "quiet",
                 "trips", "last_trip", "sat_pd_n", "transitions", "realign", "floor", "settle_n", "settle", "v_rest", "rest_n", "at_rest", "f_rest", "e_tols",
                 "fe_y", "fe_u", "felt", "felt_a", "felt_lim", "felt_sign")

    def __init__(self, params: NetParams, dt_s: float, motor_limit: float, masses: tuple[float, float, float],
                 rotation: bool = False, floor: int = 0, force_gain: float = 1.0) -> None:
        if floor not in (0, 1):
            raise ValueError(f"AxisNet floor must be 0 (pd_sm) or 1 (pd), got {floor!r}")
        self.floor = floor
        self.p = params
        self.dt_s = float(dt_s)
        self.lim = float(motor_limit)
        self.m_store = tuple(params.storage_mass_margin * float(m) for m in masses)
        self.e_tol = params.energy_tolerance_j * (params.rotation_energy_scale if rotation else 1.0)
        self.e_tols = (self.e_tol, self.e_tol * params.pd_energy_factor, self.e_tol * params.pd_energy_factor)
        self.hp_a = math.exp(-2.0 * math.pi * params.oscillation_cutoff_hz * dt_s)
        self.rms_a = math.exp(-dt_s / params.oscillation_window_s)
        self.osc_sq = (params.oscillation_fraction * self.lim) ** 2
        self.felt_a = math.exp(-dt_s / params.felt_window_s)
        self.felt_lim = params.felt_oscillation_n * (params.rotation_felt_scale if rotation else 1.0)
        self.sat_n = max(1, round(params.saturation_s / dt_s))
        self.sat_pd_n = max(1, round(params.pd_saturation_s / dt_s))
        self.ramp_d = dt_s / params.ramp_s
        self.clear_n = max(1, round(params.clear_s / dt_s))
        self.settle_n = max(1, round(params.settle_s / dt_s))
        self.v_rest = params.rest_velocity_m_per_s * (params.rotation_rest_scale if rotation else 1.0)
        self.rest_n = max(1, round(params.rest_s / dt_s))
        self.f_rest = params.rest_force_n * (params.rotation_rest_scale * 1e-3 if rotation else 1.0) / force_gain
        self.reset()

    def reset(self) -> None:
        """At the floor level, full credit, detectors at rest, no trips."""
        self.e = self.e_tols[self.floor]
        self.level = self.floor
        """Level the net is at or moving to: 0 pd_sm, 1 pd, 2 off."""
        self.target = self.floor
        self.mix = float(self.floor)
        """Blend position in [0, 2]: 0 pd_sm, 1 pd, 2 off (fractions: a ramp in progress)."""
        self.sat_count = 0
        self.hp_y = 0.0
        self.hp_u = 0.0
        self.hp2_y = 0.0
        self.hp2_u = 0.0
        self.osc = 0.0
        self.fe_y = 0.0
        self.fe_u = 0.0
        self.felt = 0.0
        self.felt_sign = 0
        self.quiet = 0
        self.trips = 0
        self.last_trip = ""
        """Cause of the last trip (``energy``, ``saturation``, ``oscillation``; empty: none)."""
        self.transitions = 0
        """Level changes so far (down and up)."""
        self.realign = False
        """Set for one tick when the level returns to 0 (the caller re-aligns the compensator)."""
        self.settle = 0
        self.at_rest = 0

    def step(self, f_e: float, v: float, f_sm: float, f_pd: float, f_off: float) -> float:
        """One period: port force and velocity, the three laws' motor commands -> the command to apply."""
        # the observer, with the credit capped at what the current level can hand back
        m = self.m_store[self.level]
        e = self.e + f_e * v * self.dt_s
        cap = 0.5 * m * v * v + self.e_tols[self.level]
        self.e = e = cap if e > cap else e
        mix = self.mix
        if mix <= 1.0:
            f = (1.0 - mix) * f_sm + mix * f_pd
        else:
            f = (2.0 - mix) * f_pd + (mix - 1.0) * f_off
        # saturation and oscillation of what the motors are told; the oscillation detector sees what they
        # can apply (clipped at the limit): the demand beyond it is no oscillation (measured: the 2.4 Hz
        # spiral asks Y for +-200 N, whose 2.4 Hz swing leaked 7-17 N RMS through the 50 Hz high-pass and
        # tripped the PD to motors off)
        self.sat_count = self.sat_count + 1 if abs(f) >= 0.98 * self.lim else 0
        lim = self.lim
        fc = lim if f > lim else (-lim if f < -lim else f)
        y = self.hp_a * (self.hp_y + fc - self.hp_u)
        self.hp_y, self.hp_u = y, fc
        y2 = self.hp_a * (self.hp2_y + y - self.hp2_u)
        self.hp2_y, self.hp2_u = y2, y
        y = y2
        self.osc = osc = self.rms_a * self.osc + (1.0 - self.rms_a) * y * y
        y = self.hp_a * (self.fe_y + f_e - self.fe_u)
        self.fe_y, self.fe_u = y, f_e
        felt = self.felt * self.felt_a
        lim = self.felt_lim
        if y > lim and self.felt_sign != 1:
            felt += 1.0 if self.felt_sign else 0.0
            self.felt_sign = 1
        elif y < -lim and self.felt_sign != -1:
            felt += 1.0 if self.felt_sign else 0.0
            self.felt_sign = -1
        self.felt = felt
        self.at_rest = self.at_rest + 1 if (abs(v) < self.v_rest and abs(f_e) < self.f_rest) else 0
        cause = ""
        if self.settle > 0:  # a level change is blending or has just completed: detectors at rest
            self.settle -= 1
            self.e = cap  # the credit restarts from what the mechanism now stores (capped as every tick)
            self.sat_count = 0
            self.osc = 0.0
            self.felt = 0.0
        elif e < 0.0:
            cause = TRIP_ENERGY
        elif self.sat_count >= (self.sat_n if self.target == 0 else self.sat_pd_n):
            cause = TRIP_SATURATION
        elif osc > self.osc_sq or (felt >= self.p.felt_alternations and self.target == 0):
            cause = TRIP_OSCILLATION
        self.realign = False
        if cause and self.target < 2:
            # one level down; a PD that stays saturated (pd_saturation_s) goes on to motors off (a fault
            # such as a PD amplifying a sensor's bias saturates for good). Straight to motors off from the
            # compensator was tried: an
            # axis whose compensator saturated where PD would not (Z, 2 periods, 3 um, firm grip,
            # 2.4 Hz) then felt the bare mechanism's 47 N instead of PD's 4 N.
            self.target += 1
            self.level = self.target
            self.trips += 1
            self.transitions += 1
            self.last_trip = cause
            self.quiet = 0
            self.settle = self.settle_n + round(1.0 / self.ramp_d)
        elif cause:  # already at motors off: the condition must build up again to count
            self.quiet = 0
            self.e = self.e_tols[self.level]
            self.sat_count = 0
            self.osc = 0.0
            self.felt = 0.0
        else:
            # a level is not quiet while its motors are at the limit (a saturated PD must not hand back to
            # the compensator before pd_saturation_s has decided)
            self.quiet = self.quiet + 1 if self.sat_count == 0 else 0
            back = self.clear_n << min(self.trips, self.p.max_backoff)
            if self.target > self.floor and self.quiet >= back and (self.target > 1 or self.at_rest >= self.rest_n):
                self.target -= 1
                self.level = self.target
                self.transitions += 1
                self.quiet = 0
                self.settle = self.settle_n + round(1.0 / self.ramp_d)
                if self.target == 0:
                    self.realign = True
        t = self.target
        if mix < t:
            mix = min(float(t), mix + self.ramp_d)
        elif mix > t:
            mix = max(float(t), mix - self.ramp_d)
        self.mix = mix
        return f
