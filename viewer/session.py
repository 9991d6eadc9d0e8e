"""The simulated session behind ``haptic serve``: the control spine, paced in real time, with the
page's hand, scripts and settings as its inputs.

The physics is ``haptic.loop.ControlLoop`` -- the same tick as ``haptic table1`` -- configured as
``haptic.bilateral.BilateralLoop`` (backend ``bilateral``: master + slave on ``scene.xml``) or as
the master alone (backend ``master``: ``scene_master.xml``, no slave), with the default design
(``haptic.design``) and the page's overrides (mode, variant, Gamma, T_f, K_p, scalings,
environment). ``haptic.pacing.RealtimeLoop`` paces it at 2.5 kHz on its own thread in batches
("step while sim time lags wall time", one sleep per batch, never one per step); every tick appends
one row of the loop's public signals (``ControlLoop.signals``) to a :class:`viewer.ring.SignalRing`
that the viewer and the recorder read on their own threads.

Inputs from the GUI (hand target, scripts, mode, gains) are written as whole new objects (latest
wins) and picked up between batches (~1 ms):

* the **hand** (:class:`SessionHand`): the page's gizmo target drives ``haptic.inputs.LiveHand``
  (a low-passed target on the grip spring-damper, so the operator force is computed, never
  teleported); the *spiral* script puts ``haptic.operator.Operator`` on the Table 1 spiral instead,
  repeated as a palindrome about the pose where it started; a released hand applies exactly zero;
* the *pulses* script: ``haptic.inputs.SquareWave`` as the loop's F_ext on x (the motors apply it,
  as in ``haptic pulses``; the hand lets go).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, replace

import numpy as np

from haptic.bilateral import BilateralLoop, BilateralParams, Slave, SlaveEnvironment, force_law
from haptic.rig import RIG_PRESETS, RigParams
from haptic.design import default_design, pd_for_axis
from haptic.inputs import LiveHand, SquareWave
from haptic.loop import MODES, SIGNALS, ControlLoop
from haptic.operator import Operator, SpiralPath, Trajectory
from haptic.pacing import LATE_EDGES_S, LiveStats, RealtimeLoop
from haptic.scaling import AxisScaling, BilateralScaling, LinearScale
from viewer.ring import SignalRing

__all__ = ["BACKENDS", "MODES", "SIGNALS_RING", "ROW_WIDTH", "col", "SessionConfig", "SessionStats",
           "Session", "SessionHand", "RING_EXTRAS", "ring_index"]

#: ``bilateral``: the spine on scene.xml (master + slave + environment); ``master``: the master alone.
BACKENDS = ("bilateral", "master")

SessionStats = LiveStats
"""The physics loop's live statistics (``haptic.pacing.LiveStats``)."""

_LATE_EDGES_S = LATE_EDGES_S

#: The ring columns both pages share, in this order (what ``viewer.panels`` plots), each the first
#: three axes (x, y, z) of the ``haptic.loop.SIGNALS`` signal it is named by; a recording names
#: each column the same (one vocabulary: the ring, the recordings, the record and the tick).
_COMMON_SIGNALS: dict[str, int] = {
    "x_m": 3,
    "v": 3,
    "v_hat": 3,
    "f_in": 3,
    "f_sys": 3,
    "f_comp": 3,
    "f_o": 3,
    "s": 3,
}
#: The ring columns that are no tick signal (only the device page's ring has them), with what they
#: hold: every other ring column is a ``haptic.loop.SIGNALS`` name (``tests/test_signal_vocabulary``).
RING_EXTRAS: dict[str, str] = {
    "joint_pos": "all six axes of the tick's x_m, the device page's pose and trails [m, rad]",
    "device_state": "the device's state as a code, viewer.device_session.STATE_CODES [-]",
    "link_state": "the device link's state as a code, viewer.device_session.LINK_CODES [-]",
    "fault_cause": "the latched fault's cause as a code (0: none) [-]",
}


def _column_slices(signals: dict[str, int]) -> tuple[dict[str, slice], int]:
    """Row layout of a ring: signal name -> its column slice, and the row width."""
    cols: dict[str, slice] = {}
    c = 0
    for k, w in signals.items():
        cols[k] = slice(c, c + w)
        c += w
    return cols, c


def ring_index(signals: dict[str, int], n_extra: int = 0) -> np.ndarray:
    """Flat indices into ``ControlLoop.signals.array`` (K, 6) that make a ring row.

    Every ring column of ``signals`` is named by its ``haptic.loop.SIGNALS`` source and takes its
    first ``width`` axes; ``joint_pos`` takes all six of ``x_m``. ``n_extra`` trailing columns (the
    device codes of ``RING_EXTRAS``) are filled by the caller.
    """
    idx = []
    for name, width in list(signals.items())[: len(signals) - n_extra]:
        src = "x_m" if name == "joint_pos" else name
        base = SIGNALS.index(src) * 6
        idx.extend(base + i for i in range(width))
    return np.array(idx, dtype=np.intp)


#: Row layout of the simulated session's ring: name -> columns (x, y, z).
SIGNALS_RING: dict[str, int] = {
    **_COMMON_SIGNALS,
    "f_rm": 3,
    "f_mot": 3,
    "x_d": 3,
    "f_ext": 3,
    "f_hand": 3,
}
#: Kept under its earlier name (the recorder and the page read it).
_COL, ROW_WIDTH = _column_slices(SIGNALS_RING)
_RING_INDEX = ring_index(SIGNALS_RING)


def col(name: str) -> slice:
    """Column slice of signal ``name`` in a session ring row."""
    return _COL[name]


def _design(design_rig: str | None):
    """The design the page starts from: the default design, or ``haptic.design.design_for_rig``
    for the named rig preset."""
    if design_rig is None:
        return default_design()
    from haptic.design import design_for_rig
    from haptic.rig import rig_from_options

    return design_for_rig(rig_from_options(design_rig))


def _design_defaults(design_rig: str | None = None) -> dict[str, object]:
    """The page's defaults from the design, built when a config is made (never at import: the
    design reads the calibration file, which may be bad or change)."""
    d = _design(design_rig)
    return {"variant": d.compensator[0].variant,
            "switching_gain_n": tuple(round(c.switching_gain_n, 3) for c in d.compensator[:3]),
            "relay_filter_tau_s": tuple(c.relay_filter_tau_s for c in d.compensator[:3]),
            "kp": tuple(round(p.kp, 3) for p in d.pd[:3])}


@dataclass(frozen=True, slots=True, kw_only=True)
class SessionConfig:
    """The page's settings: the default design (``haptic.design``) with these overrides on x, y, z.

    A field left at None (variant, switching_gain_n, relay_filter_tau_s, kp) takes the default
    design's value, computed when the config is made.
    """

    mode: str = "pd_sm"
    """Controller: ``none``, ``pd`` or ``pd_sm``."""
    variant: str | None = None
    """Sliding-mode variant (``controllers.COMPENSATOR_VARIANTS``)."""
    switching_gain_n: tuple[float, float, float] | None = None
    """Relay amplitude Gamma per axis [N] (Eq. 29); default the design's rule."""
    relay_filter_tau_s: tuple[float, float, float] | None = None
    """Relay filter T_f per axis [s]; default the design's."""
    kp: tuple[float, float, float] | None = None
    """PD force gain K_p per axis [N/N]; K_d follows the design's grip-mode rule for it."""
    position_scale: float = 1.0e-4
    """alpha_p: slave displacement per master displacement (800 mm -> 80 um, docs/models.md)."""
    force_scale: float = 1.0e3
    """alpha_f: master force per slave force (1 mN -> 1 N, docs/models.md)."""
    wall_enabled: bool = False
    """Slave environment on: the scene's wall (+x) and sample (-z) (backend ``bilateral``)."""
    pulse_amplitude_n: float = 0.1
    """Square-pulse amplitude A [N] (Figs. 10-23)."""
    pulse_period_s: float = 2.0
    """Square-pulse period [s] (``haptic pulses`` default)."""
    rig: RigParams = RIG_PRESETS["ideal"]
    """The realism model between the simulated master and the law (``haptic serve --rig``)."""
    design_rig: str | None = None
    """Rig preset the design is made for (``haptic.design.design_for_rig``; None: the default design)."""

    def __post_init__(self) -> None:
        import math

        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; choose one of {', '.join(MODES)}")
        if any(getattr(self, f) is None for f in ("variant", "switching_gain_n", "relay_filter_tau_s", "kp")):
            for f, v in _design_defaults(self.design_rig).items():
                if getattr(self, f) is None:
                    object.__setattr__(self, f, v)
        for name in ("position_scale", "force_scale", "pulse_period_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite, got {v!r}")
        if not (math.isfinite(self.pulse_amplitude_n) and self.pulse_amplitude_n >= 0):
            raise ValueError(f"pulse_amplitude_n must be finite and >= 0, got {self.pulse_amplitude_n!r}")
        for name in ("switching_gain_n", "relay_filter_tau_s", "kp"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(x) and x >= 0 for x in v):
                raise ValueError(f"{name} must be three non-negative numbers, got {v!r}")
        self.params()  # builds, and so validates, the controller settings

    @staticmethod
    def table1(mode: str = "pd_sm", **changes) -> "SessionConfig":
        """The default design in ``mode`` (what ``haptic table1`` runs)."""
        return SessionConfig(mode=mode, **changes)

    def params(self, friction: str = "stiction") -> BilateralParams:
        """``haptic.bilateral.BilateralParams``: the default design with this config's overrides."""
        d = _design(self.design_rig)
        pd = list(d.pd)
        comp = list(d.compensator)
        for i in range(3):
            if self.kp[i] != round(d.pd[i].kp, 3):
                pd[i] = pd_for_axis(i, kp=self.kp[i], hand=d.hand)  # K_d and the K_p low-pass follow their rules
            comp[i] = comp[i].replace(variant=self.variant, switching_gain_n=float(self.switching_gain_n[i]),
                                      relay_filter_tau_s=float(self.relay_filter_tau_s[i]))
            if self.switching_gain_n[i] == round(d.compensator[i].switching_gain_n, 3):
                comp[i] = comp[i].replace(switching_gain_n=d.compensator[i].switching_gain_n)
        comp[3:] = [c.replace(variant=self.variant) for c in comp[3:]]
        base = BilateralParams.from_design(self.mode, d, friction=friction)
        scaling = BilateralScaling(
            position=AxisScaling(translation=LinearScale(gain=self.position_scale),
                                 rotation=base.scaling.position.rotation),
            force=AxisScaling(translation=LinearScale(gain=self.force_scale), rotation=base.scaling.force.rotation),
        )
        return base.replace(pd=tuple(pd), compensator=tuple(comp), scaling=scaling, rig=self.rig)

    def summary(self) -> dict[str, object]:
        """Flat dict for the recording's parameter panel."""
        p = self.params()
        return {
            "mode": self.mode,
            "variant": self.variant,
            "Gamma [N]": self.switching_gain_n,
            "T_f [s]": self.relay_filter_tau_s,
            "K_p": self.kp,
            "K_d [s]": tuple(round(q.kd_s, 5) for q in p.pd[:3]),
            "alpha_p": self.position_scale,
            "alpha_f": self.force_scale,
            "environment": "wall +x, sample -z" if self.wall_enabled else "free space",
        }


class SessionHand:
    """The hand on the page's grip (``haptic.loop.Hand``): the gizmo, the spiral, or released.

    ``live`` (a ``haptic.inputs.LiveHand``) follows :attr:`target_m`; with ``script == "spiral"`` an
    ``Operator`` on the Table 1 spiral pushes the grip instead, leg after leg (there and back along
    the same path, each starting and ending at rest), about the pose where the script started.
    """

    def __init__(self, params: BilateralParams, dt_s: float, home_m: np.ndarray) -> None:
        self.live = LiveHand(params.hand, dt_s, home_m=home_m)
        self.hand_params = params.hand
        self.dt_s = dt_s
        self.spiral = False
        self._op: Operator | None = None
        self._legs: tuple[Trajectory, Trajectory] | None = None
        self._leg = 0
        self._home6: list | None = None
        self._pos = [0.0] * 6
        self._f = [0.0] * 6
        self._intended = [0.0] * 6

    @property
    def target_m(self):
        return self.live.target_m

    @target_m.setter
    def target_m(self, value) -> None:
        self.live.target_m = value

    @property
    def active(self) -> bool:
        """The hand holds the grip."""
        return self.spiral or self.live.active

    def reset(self) -> None:
        self.live.reset()
        self.spiral = False
        self._op = None

    def start_spiral(self) -> None:
        """Start the spiral from the handle's current pose (next tick)."""
        self._op = None
        self._home6 = None
        self.spiral = True

    def step_l(self, pos: list, vel: list) -> list:
        self._pos = pos
        if self.spiral:
            op = self._op
            if op is None or op.step_index >= op.traj.n_steps:
                if self._legs is None:
                    fwd = SpiralPath().sample(self.dt_s)
                    back = Trajectory(fwd.dt_s, fwd.pos[::-1].copy(), -fwd.vel[::-1], fwd.acc[::-1].copy())
                    self._legs = (fwd, back)
                if op is None:
                    self._home6 = list(pos)
                    self._leg = 0
                else:
                    self._leg ^= 1
                op = Operator(self._legs[self._leg], self.hand_params, home=np.array(self._home6))
                op.reset()
                self._op = op
            f = op.step_l(pos, vel)
            self._intended = list(op.x_h_l)
            return f
        f = self.live.step_l(pos, vel)
        self._intended = list(self.live.intended_l()) if self.live.active else list(pos)
        return f

    def intended_l(self) -> list:
        """The hand's position (the handle's when released), six floats."""
        return self._intended


class _LoopThread:
    """start / stop / run_forever of ``self._pacer`` in a daemon thread or the caller's."""

    _thread_name = "physics-2.5kHz"
    _join_s = 2.0

    def start(self) -> None:
        """Start the loop thread."""
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name=self._thread_name, daemon=True)
        self._thread.start()

    def _join(self) -> None:
        self._pacer.stop()
        if self._thread is not None:
            self._thread.join(timeout=self._join_s)
            self._thread = None

    def stop(self) -> None:
        """Stop the loop thread (joins it)."""
        self._join()

    def request_stop(self) -> None:
        """Ask the loop to end after the current batch (from the loop's own thread or a signal)."""
        self._pacer.stop()

    def run_forever(self) -> None:
        """Run the loop in the calling thread until :meth:`stop` (used by the worker process)."""
        self._run()

    def set_config(self, config) -> None:
        """Apply new settings at the next batch."""
        self._pending_config = config

    def update_config(self, **changes):
        """``set_config(replace(current, **changes))``; returns the new config (validated)."""
        new = replace(self._pending_config or self.config, **changes)
        self.set_config(new)
        return new

    @property
    def stats(self) -> LiveStats:
        """Live statistics of the physics loop."""
        return self._pacer.live

    @property
    def net_levels(self) -> tuple[int, ...] | None:
        """The safety net's level on x, y, z (0 the compensator, 1 PD, 2 motors off; None: no net)."""
        nets = getattr(getattr(self, "loop", None), "law", None)
        nets = getattr(nets, "nets", None)
        return None if nets is None else tuple(n.target for n in nets[:3])

    @property
    def paused(self) -> bool:
        return self._pacer.paused

    @paused.setter
    def paused(self, value: bool) -> None:
        self._pacer.paused = bool(value)


class Session(_LoopThread):
    """The spine with the page's inputs, paced in real time (module docstring).

    Args:
        config: initial ``SessionConfig``.
        friction: master friction law (``"stiction"``, ``"smooth"``, ``"none"``).
        backend: ``"bilateral"`` or ``"master"``.
        ring: signal ring to write (default: a private one of ``ring_capacity`` rows).
        batch_s: pacing batch: the thread sleeps once per batch [s].
        deadline_s: a tick is *missed* if it finishes later than this after its due time [s].
        max_lag_s: beyond this lag the loop drops ticks and resyncs to the wall clock [s].
    """

    backend_names = BACKENDS

    def __init__(self, config: SessionConfig | None = None, *, friction: str = "stiction",
                 backend: str = "bilateral", ring: SignalRing | None = None, ring_capacity: int = 20_000,
                 batch_s: float = 1.0e-3, deadline_s: float = 2.0e-3, max_lag_s: float = 0.1) -> None:
        from haptic.master import MasterSim

        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
        self.backend = backend
        self.friction = friction
        self.config = config or SessionConfig()
        self.sim = MasterSim(friction=friction, scene="scene.xml" if backend == "bilateral" else "scene_master.xml")
        self.dt_s = self.sim.control_period_s
        self.grip_home_m = self.sim.data.xpos[self.sim.grip_body_id].copy()
        """Grip position at home, world frame (3,) [m]; joint coordinates are offsets from it."""
        params = self.config.params(friction)
        self.hand = SessionHand(params, self.dt_s, self.grip_home_m)
        self.pulses = SquareWave(self.config.pulse_amplitude_n, self.config.pulse_period_s, self.dt_s, axis=0)
        self.pulses.active = False
        if backend == "bilateral":
            self.loop: ControlLoop = self._bilateral_loop(params)
            self.loop.reconfigure(input_force=self.pulses)
        else:
            self.sim.set_mass_offsets(params.axis_mass_offsets_kg)
            law = force_law(params, self.dt_s, none_output=[-a.offset_n for a in self.sim.axes],
                            motor_limit=self.sim.motor_limit)
            self.loop = ControlLoop(self.sim, law, hand=self.hand, input_force=self.pulses)
            self.loop.reset()
        self.ring = ring if ring is not None else SignalRing(ROW_WIDTH, ring_capacity)
        self.on_batch = None
        """Optional callable run by the physics loop once per batch (command polling, stats export)."""
        self.recorder = None
        """Optional ``viewer.recording.Recorder`` draining :attr:`ring` on its own thread."""
        self.session_time_s = 0.0
        """Monotonic time of the session [s] (does not restart on reset: the recording's timeline)."""
        self.script: str | None = None
        """``"spiral"``, ``"pulses"`` or None (the gizmo / released)."""
        self._pending_config: SessionConfig | None = None
        self._pending_reset = False
        self._pending_script: tuple | None = None
        self._thread: threading.Thread | None = None
        self._signals = self.loop.signals
        batch = max(1, int(round(batch_s / self.dt_s)))
        self._pacer = RealtimeLoop(self._tick, 1.0 / self.dt_s, batch_ticks=batch, spin_s=0.0,
                                   deadline_s=deadline_s, max_lag_s=max_lag_s, on_batch=self._batch_hook,
                                   pause_gc=False)

    def _bilateral_loop(self, params: BilateralParams) -> ControlLoop:
        """The backend ``bilateral``'s loop: the slave in the master's scene (a remote slave's
        session, ``viewer.remote_slave``, puts its link here instead)."""
        env = SlaveEnvironment.from_model(self.sim.model, enabled=self.config.wall_enabled)
        return BilateralLoop(params, sim=self.sim, environment=env, hand=self.hand)

    def _new_slave(self, params: BilateralParams, config: SessionConfig) -> None:
        """A new config's slave (its scaling and environment): rebuilt in the scene."""
        env = SlaveEnvironment.from_model(self.sim.model, enabled=config.wall_enabled)
        self.loop.reconfigure(slave=Slave(params, self.sim.model, self.sim.data, self.dt_s, environment=env))

    # ------------------------------------------------------------------ inputs
    @property
    def hand_target_m(self) -> np.ndarray | None:
        """Target of the operator's hand, world frame (3,) [m], or None: hand released."""
        return self.hand.target_m

    @hand_target_m.setter
    def hand_target_m(self, value) -> None:
        self.hand.target_m = None if value is None else np.asarray(value, dtype=float).copy()

    def reset(self) -> None:
        """Return the master to home, stop scripts, release the hand (applied at the next batch)."""
        self.script = None
        self.hand_target_m = None
        self._pending_reset = True

    def run_script(self, name: str | None) -> None:
        """Start ``"spiral"`` or ``"pulses"`` from the current handle position; None stops."""
        if name not in (None, "spiral", "pulses"):
            raise ValueError(f"unknown script {name!r}")
        self.script = name
        self._pending_script = (name,)

    def handle_pos_m(self) -> np.ndarray:
        """Current grip position, world frame (3,) [m]."""
        return self.sim.data.xpos[self.sim.grip_body_id].copy()

    def refresh_kinematics(self) -> None:
        """Make ``sim.data``'s body poses current for the viewer (in-process: they already are)."""

    @property
    def priority(self) -> str:
        return "thread in the server process"

    # ------------------------------------------------------------------ between batches
    def _apply_pending(self) -> None:
        """A pending reset (home, controllers from rest, hand released), a pending config (law and
        slave rebuilt, devices where they are), a pending script."""
        loop = self.loop
        if self._pending_reset:
            self._pending_reset = False
            self.pulses.active = False
            loop.reset()
        pc = self._pending_config
        if pc is not None:
            self._pending_config = None
            self.config = pc
            params = pc.params(self.friction)
            loop.reconfigure(law=force_law(params, self.dt_s, none_output=[-a.offset_n for a in self.sim.axes],
                                           motor_limit=self.sim.motor_limit))  # the safety net stays on
            if loop.slave is not None:
                self._new_slave(params, pc)
            self.pulses.amplitude_n = pc.pulse_amplitude_n
            self.pulses.period_s = pc.pulse_period_s
        ps = self._pending_script
        if ps is not None:
            self._pending_script = None
            name = ps[0]
            self.pulses.active = name == "pulses"
            if name == "pulses":
                self.hand.reset()  # the hand lets go: the motors apply the pulses (as haptic pulses)
                self.pulses.restart(loop.k)
                loop.law.reset()
            elif name == "spiral":
                self.hand.start_spiral()
            else:
                self.hand.spiral = False

    def _batch_hook(self) -> None:
        if self._pending_reset or self._pending_config is not None or self._pending_script is not None:
            self._apply_pending()
        hook = self.on_batch
        if hook is not None:
            hook()

    # ------------------------------------------------------------------ the tick
    def _tick(self) -> None:
        self.loop.tick()
        self.session_time_s += self.dt_s
        self.ring.append(self.session_time_s, self._signals.flat[_RING_INDEX])

    def step(self) -> None:
        """One control period (pending inputs first)."""
        if self._pending_reset or self._pending_config is not None or self._pending_script is not None:
            self._apply_pending()
        self._tick()

    def _run(self) -> None:
        self._pacer.run()
