"""The simulated teleoperation session behind ``haptic serve``: physics thread, operator, controllers.

Threads: :class:`Session` steps the MuJoCo master at the control rate (2.5 kHz) on its own thread,
paced in batches against the wall clock ("step while sim time lags wall time", one sleep per
batch, never one per step). Every step appends one row to a :class:`viewer.ring.SignalRing`;
the viewer and the recorder read the ring on their own threads and never block the physics.
Inputs from the GUI (hand target, mode, gains) are written as whole new objects (latest wins)
and picked up by the physics thread between steps or batches.

Operator: the user's hand is a point ``p_hand`` (the page's gizmo, the scripted spiral) coupled
to the grip by a spring-damper, so the operator force is computed, never teleported (notes
section 9)::

    F_o = k_g (p_hand - p_grip) + b_g (dp_hand/dt - v_grip)        [N], world frame

The gizmo target arrives at ~20 Hz; it is low-passed (tau 20 ms) before the spring. The force felt
is F_o. Square pulses apply ``F_o = +-A`` on x directly (hand released). A released hand (no
controlling client, or a client gone mid-drag) applies exactly zero.

Control (notes sections 10-11, Fig. 3), translations x, y, z; the gimbal gets no motor torque:

``none``   F_mot = 0
``pd``     F_mot = K_p F_e + K_d dF_e/dt - alpha_f F_r, with F_e = F_o - alpha_f F_r
``pd_sm``  F_in = F_e + K_p F_e + K_d dF_e/dt feeds the reference model, the sliding-mode
           compensator gives F_sys = F_in + F_comp (Eq. 30), F_mot = F_sys - F_o so the mechanism
           input is F_o + F_mot = F_sys.

Slave side: until ``haptic.bilateral`` drives a slave model, the slave follows kinematically,
``x_s = alpha_p x_m``, and an optional virtual wall at ``x_s,x = wall_m`` pushes back with
``F_r = k_env max(0, x_s,x - wall_m)`` (the scaled environment force is alpha_f F_r).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np

from controllers import CompensatorParams, ModelFollowingCompensator, PDForceController, PDParams
from haptic.params import CONTROL_PERIOD_S, REFERENCE_TRANSLATION
from viewer.ring import SignalRing

__all__ = [
    "BACKENDS",
    "MODES",
    "SIGNALS",
    "SessionConfig",
    "SessionStats",
    "Session",
    "spiral_intent",
]

MODES = ("none", "pd", "pd_sm")
#: ``bilateral``: haptic.bilateral.BilateralLoop on scene.xml (master + slave + environment);
#: ``master``: MasterSim alone with this module's controllers and a kinematic slave.
BACKENDS = ("bilateral", "master")

#: The signals both rings (this one and ``viewer.device_session``'s) begin with, in this order:
#: what the live plots (``viewer.panels``) read. Names follow viewer.recording.
_COMMON_SIGNALS: dict[str, int] = {
    "pos_m": 3,
    "v_m_per_s": 3,
    "v_ref_m_per_s": 3,
    "f_in_n": 3,
    "f_sys_n": 3,
    "f_comp_n": 3,
    "f_felt_n": 3,
    "s_m_per_s": 3,
}


def _column_slices(signals: dict[str, int]) -> tuple[dict[str, slice], int]:
    """Row layout of a ring: signal name -> its column slice, and the row width."""
    cols: dict[str, slice] = {}
    c = 0
    for k, w in signals.items():
        cols[k] = slice(c, c + w)
        c += w
    return cols, c


#: Row layout of the session ring: name -> columns (x, y, z). Names follow viewer.recording.
SIGNALS: dict[str, int] = {
    **_COMMON_SIGNALS,
    "f_env_scaled_n": 3,
    "f_mot_n": 3,
    "hand_m": 3,
}
_COL, ROW_WIDTH = _column_slices(SIGNALS)


def col(name: str) -> slice:
    """Column slice of signal ``name`` in a session ring row."""
    return _COL[name]


@dataclass(frozen=True, slots=True, kw_only=True)
class SessionConfig:
    """Controller, operator and scaling settings of a session (x, y, z per-axis tuples)."""

    mode: str = "pd_sm"
    """Controller: ``none``, ``pd`` or ``pd_sm``."""
    variant: str = "boundary"
    """Sliding-mode variant (``controllers.COMPENSATOR_VARIANTS``)."""
    switching_gain_n: tuple[float, float, float] = (2.0, 8.0, 2.85)
    """Relay amplitude Gamma per axis [N] (Eq. 29); tuned for the spiral, notes section 10."""
    relay_filter_tau_s: tuple[float, float, float] = (0.02, 0.03, 0.02)
    """Relay filter T_f per axis [s]; notes section 10 (the paper's 1 ms limit-cycles through the grip)."""
    boundary_layer_m_per_s: float = 5.0e-3
    """Boundary layer phi [m/s] for the ``boundary`` variant (notes section 10)."""
    kp: tuple[float, float, float] = (7.0, 15.0, 4.0)
    """PD force gain K_p per axis [N/N]; reproduces Table 1's PD row (notes section 10)."""
    kd_s: float = 0.0
    """PD derivative gain K_d [N s/N]."""
    grip_stiffness_n_per_m: float = 500.0
    """Hand-grip spring k_g [N/m] (notes section 9)."""
    grip_damping_n_s_per_m: float = 10.0
    """Hand-grip damper b_g [N s/m] (notes section 9)."""
    position_scale: float = 1.0e-4
    """alpha_p: slave displacement per master displacement (800 mm -> 80 um, notes section 11)."""
    force_scale: float = 1.0e3
    """alpha_f: master force per slave force (1 mN -> 1 N, notes section 11)."""
    wall_enabled: bool = False
    """Slave environment on: the scene's wall and sample (bilateral backend), or a virtual wall on
    the slave's +x side (master backend)."""
    wall_m: float = 2.0e-5
    """Wall position on the slave's x axis [m] (20 um = 0.2 m of master travel at alpha_p 1e-4)."""
    wall_stiffness_n_per_m: float = 1.0e4
    """Wall stiffness k_env [N/m]; felt stiffness alpha_f alpha_p k_env = 1 kN/m by default."""
    pulse_amplitude_n: float = 0.1
    """Square-pulse amplitude A [N] (Figs. 10-23)."""
    pulse_period_s: float = 2.0
    """Square-pulse period [s] (haptic.experiments.pulses default)."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; choose one of {', '.join(MODES)}")
        for name in ("grip_stiffness_n_per_m", "grip_damping_n_s_per_m", "position_scale", "force_scale",
                     "wall_stiffness_n_per_m", "pulse_period_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite, got {v!r}")
        for name in ("switching_gain_n", "relay_filter_tau_s", "kp"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(x) and x >= 0 for x in v):
                raise ValueError(f"{name} must be three non-negative numbers, got {v!r}")
        # Builds (and so validates) the compensator settings.
        self.compensators()

    @staticmethod
    def table1(mode: str = "pd_sm", **changes) -> "SessionConfig":
        """The documented Table 1 settings (``haptic.experiments.table1.default_params``) as a config."""
        from haptic.experiments.table1 import default_params

        p = default_params(mode)
        values = dict(
            mode=mode,
            variant=p.compensator[0].variant,
            switching_gain_n=tuple(round(float(c.switching_gain_n), 3) for c in p.compensator[:3]),
            relay_filter_tau_s=tuple(float(c.relay_filter_tau_s) for c in p.compensator[:3]),
            kp=tuple(round(float(q.kp), 3) for q in p.pd[:3]),
            grip_stiffness_n_per_m=p.hand.grip_stiffness_n_per_m,
            grip_damping_n_s_per_m=p.hand.grip_damping_n_s_per_m,
            position_scale=float(p.scaling.position.translation.gain_at_zero),
            force_scale=float(p.scaling.force.translation.gain_at_zero),
            wall_enabled=True,
        )
        values.update(changes)
        return SessionConfig(**values)

    def compensators(self) -> list[CompensatorParams]:
        """One ``CompensatorParams`` per translation axis."""
        return [
            CompensatorParams(
                variant=self.variant,
                switching_gain_n=float(g),
                relay_filter_tau_s=float(tf),
                boundary_layer_m_per_s=self.boundary_layer_m_per_s,
                velocity_filter_tau_s=1.0e-4,
            )
            for g, tf in zip(self.switching_gain_n, self.relay_filter_tau_s)
        ]

    def summary(self) -> dict[str, object]:
        """Flat dict for the recording's parameter panel."""
        return {
            "mode": self.mode,
            "variant": self.variant,
            "Gamma [N]": self.switching_gain_n,
            "T_f [s]": self.relay_filter_tau_s,
            "phi [m/s]": self.boundary_layer_m_per_s,
            "K_p": self.kp,
            "K_d [s]": self.kd_s,
            "k_g [N/m]": self.grip_stiffness_n_per_m,
            "b_g [N s/m]": self.grip_damping_n_s_per_m,
            "alpha_p": self.position_scale,
            "alpha_f": self.force_scale,
            "wall": f"{self.wall_enabled} at {self.wall_m} m, {self.wall_stiffness_n_per_m} N/m",
        }


@dataclass(slots=True)
class SessionStats:
    """Real-time statistics of the physics thread (read by the GUI, printed by the bench)."""

    steps: int = 0
    """Control steps executed."""
    missed: int = 0
    """Steps that finished later than ``deadline_s`` after their wall-clock due time (step k is due
    at ``t0 + k Ts``: the moment the simulated time k Ts is reached by the wall clock)."""
    skipped: int = 0
    """Steps dropped because the thread fell more than ``max_lag_s`` behind (wall clock resynced)."""
    max_late_s: float = 0.0
    """Largest lateness of a step [s]."""
    busy_s: float = 0.0
    """Wall time spent stepping [s]."""
    rtf: float = 0.0
    """Real-time factor over the last ~1 s (sim time advanced / wall time)."""
    wall_s: float = 0.0
    """Wall time the thread has been running unpaused [s]."""
    late_hist: list = field(default_factory=lambda: [0] * 8)
    """Lateness histogram, bins < 0.5, 1, 2, 5, 10, 20, 50 ms, more."""

    @property
    def miss_fraction(self) -> float:
        return (self.missed + self.skipped) / max(1, self.steps + self.skipped)

    @property
    def rtf_total(self) -> float:
        return self.steps * CONTROL_PERIOD_S / self.wall_s if self.wall_s > 0 else 0.0


_LATE_EDGES_S = (0.5e-3, 1e-3, 2e-3, 5e-3, 10e-3, 20e-3, 50e-3)


def _raised_cosine_progress(t: np.ndarray, run_s: float, ramp_s: float) -> np.ndarray:
    """Progress 0..1 along a path with C1 raised-cosine speed ramps of ``ramp_s`` at both ends."""
    t = np.clip(t, 0.0, run_s)
    cruise = run_s - 2 * ramp_s
    # speed profile w: ramp 0->1, 1, 1->0; its integral is piecewise closed-form.
    def ramp_int(tau):
        return 0.5 * (tau - ramp_s / math.pi * np.sin(math.pi * tau / ramp_s))
    total = ramp_s + cruise  # integral of w over the run
    s = np.where(
        t < ramp_s,
        ramp_int(t),
        np.where(
            t < ramp_s + cruise,
            0.5 * ramp_s + (t - ramp_s),
            0.5 * ramp_s + cruise + (0.5 * ramp_s - ramp_int(run_s - t)),
        ),
    )
    return s / total


def spiral_intent(t_s, *, turns: float = 4.0, freq_hz: float = 1.2, r0_m: float = 0.05, r1_m: float = 0.20,
                  advance_m: float = 0.25, ramp_s: float = 0.25) -> np.ndarray:
    """Operator intent on the Table 1 spiral (notes section 10), relative to its start point.

    Conical helix about n = (1, 1, 1)/sqrt(3): radius r0 -> r1 over ``turns`` at ``freq_hz``,
    advancing ``advance_m`` along n, with raised-cosine speed ramps. Returns (N, 3) [m] (or (3,))
    with ``p(0) = 0``. Used when ``haptic.operator`` does not provide the path.
    """
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    run_s = turns / freq_hz + 2 * ramp_s
    u = _raised_cosine_progress(t, run_s, ramp_s)
    n = np.ones(3) / math.sqrt(3.0)
    e1 = np.array([1.0, -1.0, 0.0]) / math.sqrt(2.0)
    e2 = np.cross(n, e1)
    theta = 2 * math.pi * turns * u
    r = r0_m + (r1_m - r0_m) * u
    p = (advance_m * u - 0.5 * advance_m)[:, None] * n + (r * np.cos(theta))[:, None] * e1 + (r * np.sin(theta))[:, None] * e2
    p0 = -0.5 * advance_m * n + r0_m * e1
    p = p - p0
    return p[0] if np.ndim(t_s) == 0 else p


def spiral_duration_s(turns: float = 4.0, freq_hz: float = 1.2, ramp_s: float = 0.25) -> float:
    """Length of :func:`spiral_intent`'s run [s]."""
    return turns / freq_hz + 2 * ramp_s


class _LiveOperator:
    """Stands in for ``haptic.operator.Operator`` inside ``BilateralLoop``: the force comes from the
    session (gizmo hand, the Table 1 spiral through the hand model, or square pulses)."""

    __slots__ = ("session", "force", "traj")

    def __init__(self, session: "Session") -> None:
        self.session = session
        self.force = np.zeros(6)
        """(6,) the last grip force/torque on the handle [N, N m]: the force felt."""
        self.traj = None

    def reset(self) -> None:
        self.force[:] = 0.0

    def intended_pose(self) -> np.ndarray:
        out = np.zeros(6)
        out[:3] = self.session._hand_f
        return out

    def step(self, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        self.session._operator_force(pos, vel, self.force)
        return self.force


class _LoopThread:
    """start / stop / run_forever of a loop (``self._run``) in a daemon thread or the caller's.

    Subclasses set ``_thread_name`` and ``_join_s`` and create ``_stop`` (an Event) and ``_thread``.
    """

    _thread_name = "physics-2.5kHz"
    _join_s = 2.0

    def start(self) -> None:
        """Start the loop thread."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=self._thread_name, daemon=True)
        self._thread.start()

    def _join(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self._join_s)
            self._thread = None

    def stop(self) -> None:
        """Stop the loop thread (joins it)."""
        self._join()

    def run_forever(self) -> None:
        """Run the loop in the calling thread until :meth:`stop` (used by the worker process)."""
        self._run()


class Session(_LoopThread):
    """A master (``haptic.master.MasterSim``) with operator, controllers and a paced physics thread.

    Args:
        config: initial ``SessionConfig``.
        friction: master friction law (``"stiction"``, ``"smooth"``, ``"none"``).
        ring_capacity: rows kept for the viewer (default 8 s at 2.5 kHz).
        batch_s: pacing period: the thread sleeps once per batch [s].
        lead_s: how far the simulation may run ahead of the wall clock [s] (default one batch).
        deadline_s: a step is *missed* if it finishes later than this after its due time [s].
        max_lag_s: beyond this lag the thread drops steps and resyncs to the wall clock [s].
    """

    def __init__(self, config: SessionConfig | None = None, *, friction: str = "stiction",
                 backend: str = "bilateral", ring: SignalRing | None = None, ring_capacity: int = 20_000,
                 batch_s: float = 1.0e-3, lead_s: float | None = None, deadline_s: float = 2.0e-3,
                 max_lag_s: float = 0.1) -> None:
        from haptic.master import MasterSim

        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
        self.backend = backend
        self.friction = friction
        self.loop = None
        """The ``haptic.bilateral.BilateralLoop`` (backend ``"bilateral"``), else None."""
        if backend == "bilateral":
            self.sim = MasterSim(friction=friction, scene="scene.xml")
        else:
            self.sim = MasterSim(friction=friction)
        self.dt_s = self.sim.control_period_s
        self.config = config or SessionConfig()
        self.ring = ring if ring is not None else SignalRing(ROW_WIDTH, ring_capacity)
        self.on_batch = None
        """Optional callable run by the physics loop once per batch (command polling, stats export)."""
        self.stats = SessionStats()
        self.batch_s = batch_s
        self.lead_s = batch_s if lead_s is None else lead_s
        self.deadline_s = deadline_s
        self.max_lag_s = max_lag_s
        self.recorder = None
        """Optional ``viewer.recording.Recorder`` draining :attr:`ring` on its own thread."""
        self.session_time_s = 0.0
        """Monotonic time of the session [s] (does not restart on reset: the recording's timeline)."""
        # Inputs (written by other threads as whole objects; read by the physics thread).
        self.hand_target_m: np.ndarray | None = None
        """Target of the operator's hand, world frame (3,) [m], or None: hand released."""
        self.script: str | None = None
        """``"spiral"``, ``"pulses"`` or None (the gizmo / released)."""
        self.paused = False
        self._pending_config: SessionConfig | None = None
        self._pending_reset = False
        self._script_t0 = 0.0
        self._script_origin = np.zeros(3)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # State of the hot path.
        self._row = np.zeros(ROW_WIDTH)
        self._q6 = np.zeros(6)
        self._wrench = np.zeros(6)
        self._motor = np.zeros(6)
        self._hand_f = np.zeros(3)  # low-passed hand position (joint coordinates)
        self._hand_prev = np.zeros(3)
        self._hand_active = False
        self._hand_alpha = 1.0 - math.exp(-self.dt_s / 0.02)
        # The spiral is tabulated once per control step: evaluating it per step would cost more
        # than the physics.
        self._spiral_operator = None
        self._spiral_traj = None
        self._spiral_home = np.zeros(6)
        self._spiral_leg = 0
        self._spiral_table = spiral_intent(np.arange(int(spiral_duration_s() / self.dt_s) + 1) * self.dt_s)
        self._script_k = 0
        self.grip_home_m = self.sim.data.xpos[self.sim._grip_id].copy()
        """Grip position at home, world frame (3,) [m]; joint coordinates are offsets from it."""
        self._k_g = self.config.grip_stiffness_n_per_m
        self._b_g = self.config.grip_damping_n_s_per_m
        self._build_controllers()
        if backend == "bilateral":
            self.step = self._step_bilateral

    # ------------------------------------------------------------------ control
    def _build_controllers(self) -> None:
        c = self.config
        if self.backend == "bilateral":
            self._build_loop()
        self._pd = PDForceController([PDParams(kp=k, kd_s=c.kd_s) for k in c.kp], self.dt_s, 3)
        self._mfc = ModelFollowingCompensator(c.compensators(), REFERENCE_TRANSLATION, self.dt_s, 3)
        self._pd_is_p = c.kd_s == 0.0  # a pure P gain needs no filter state: one numpy call
        self._kp = np.array(c.kp, dtype=float)
        self._u = np.zeros(3)
        self._mode = {"none": 0, "pd": 1, "pd_sm": 2}[c.mode]
        self._k_g = c.grip_stiffness_n_per_m
        self._b_g = c.grip_damping_n_s_per_m

    def set_config(self, config: SessionConfig) -> None:
        """Apply new settings at the next step (controllers restart from rest)."""
        self._pending_config = config

    def update_config(self, **changes) -> SessionConfig:
        """``set_config(replace(current, **changes))``; returns the new config (validated)."""
        base = self._pending_config or self.config
        new = replace(base, **changes)
        self.set_config(new)
        return new

    def reset(self) -> None:
        """Return the master to home, stop scripts, release the hand (applied at the next step)."""
        self.script = None
        self.hand_target_m = None
        self._pending_reset = True

    def run_script(self, name: str | None) -> None:
        """Start ``"spiral"`` or ``"pulses"`` from the current handle position; None stops."""
        if name not in (None, "spiral", "pulses"):
            raise ValueError(f"unknown script {name!r}")
        self._script_t0 = self.session_time_s
        self._script_k = 0
        self._script_origin = self.sim.pos[:3].copy()
        self._spiral_operator = None
        self.script = name

    def handle_pos_m(self) -> np.ndarray:
        """Current grip position, world frame (3,) [m]."""
        return self.sim.data.xpos[self.sim._grip_id].copy()

    def refresh_kinematics(self) -> None:
        """Make ``sim.data``'s body poses current for the viewer (in-process: they already are)."""

    def _apply_pending(self) -> None:
        """Between steps: a pending reset (home, controllers from rest, hand released), then a
        pending config (controllers rebuilt)."""
        if self._pending_reset:
            self._pending_reset = False
            if self.loop is not None:
                self.loop.reset()
            else:
                self.sim.reset()
                self._pd.reset()
            self._mfc.reset()
            self._hand_active = False
        pc = self._pending_config
        if pc is not None:
            self._pending_config = None
            self.config = pc
            self._build_controllers()

    def step(self) -> None:
        """One control period (the hot path)."""
        sim = self.sim
        if self._pending_reset or self._pending_config is not None:
            self._apply_pending()
        c = self.config
        q = sim.pos[:3]
        v = sim.vel[:3]
        row = self._row
        # --- operator
        script = self.script
        f_o = row[_COL["f_felt_n"]]
        hand = None
        if script == "spiral":
            # The spiral repeats as a palindrome (there and back along the same path): it starts
            # and ends at rest, so the intent stays continuous and never drifts out of the workspace.
            n = self._spiral_table.shape[0]
            k = self._script_k % (2 * n)
            self._script_k += 1
            hand = self._script_origin + self._spiral_table[k if k < n else 2 * n - 1 - k]
        elif script == "pulses":
            t = self.session_time_s - self._script_t0
            f_o[:] = 0.0
            f_o[0] = c.pulse_amplitude_n if (t % c.pulse_period_s) < 0.5 * c.pulse_period_s else -c.pulse_amplitude_n
            self._hand_active = False
        else:
            target = self.hand_target_m
            if target is not None:
                hand = target - self.grip_home_m
        if script != "pulses":
            if hand is None:
                self._hand_active = False
                f_o[:] = 0.0
            else:
                if not self._hand_active:  # grab where the handle is: no force step
                    self._hand_f[:] = q
                    self._hand_prev[:] = q
                    self._hand_active = True
                self._hand_prev[:] = self._hand_f
                self._hand_f += self._hand_alpha * (hand - self._hand_f)
                # F_o = k_g (p_hand - p_grip) + b_g (v_hand - v_grip)
                np.subtract(self._hand_f, q, out=f_o)
                f_o *= self._k_g
                f_o += self._b_g * ((self._hand_f - self._hand_prev) / self.dt_s - v)
        row[_COL["hand_m"]] = self._hand_f if self._hand_active else q
        # --- slave side (kinematic until haptic.bilateral drives a slave model)
        f_env = row[_COL["f_env_scaled_n"]]
        f_env[:] = 0.0
        if c.wall_enabled:
            pen = c.position_scale * q[0] - c.wall_m
            if pen > 0.0:
                f_env[0] = c.force_scale * c.wall_stiffness_n_per_m * pen  # alpha_f F_r
        # --- controller
        f_e = f_o - f_env
        if self._pd_is_p:
            u = self._u
            np.multiply(self._kp, f_e, out=u)
        else:
            u = self._pd.step(f_e)
        f_in = row[_COL["f_in_n"]]
        f_sys = row[_COL["f_sys_n"]]
        mode = self._mode
        if mode == 0:
            f_in[:] = f_o
        else:
            np.add(f_e, u, out=f_in)
        self._mfc.step(f_in, q)
        f_mot = self._motor[:3]
        if mode == 0:
            f_mot[:] = 0.0
            row[_COL["f_comp_n"]] = 0.0
        elif mode == 1:
            np.subtract(u, f_env, out=f_mot)
            row[_COL["f_comp_n"]] = 0.0
        else:
            np.subtract(self._mfc.f_sys, f_o, out=f_mot)
            row[_COL["f_comp_n"]] = self._mfc.f_comp
        np.add(f_o, f_mot, out=f_sys)
        row[_COL["f_mot_n"]] = f_mot
        row[_COL["pos_m"]] = q
        row[_COL["v_m_per_s"]] = v
        row[_COL["v_ref_m_per_s"]] = self._mfc.v_ref
        row[_COL["s_m_per_s"]] = self._mfc.s
        # --- plant: the hand pushes the grip, the environment pushes the hand back through F_o
        self._wrench[:3] = f_o
        sim.set_operator_wrench(self._wrench)
        sim.set_motor_force(self._motor)
        sim.step()
        self.session_time_s += self.dt_s
        self.ring.append(self.session_time_s, row)

    # ------------------------------------------------------------------ bilateral backend
    def bilateral_params(self):
        """``haptic.bilateral.BilateralParams`` for the current config.

        Starts from ``haptic.experiments.table1.default_params(mode)`` (the documented Table 1
        settings, calibrated masses) and overrides the translations with the GUI's K_p (K_d from
        ``kd_from_grip_mode``), compensator variant, Gamma and T_f, and the scaling factors.
        """
        from haptic.bilateral import kd_from_grip_mode
        from haptic.experiments.table1 import default_params
        from haptic.scaling import AxisScaling, BilateralScaling, LinearScale

        c = self.config
        base = default_params(c.mode)
        hand = base.hand
        pd = list(base.pd)
        comp = list(base.compensator)
        for i in range(3):
            kd = kd_from_grip_mode(c.kp[i], REFERENCE_TRANSLATION.mass_kg, hand.grip_stiffness_n_per_m)
            pd[i] = PDParams(kp=c.kp[i], kd_s=kd if c.kd_s == 0.0 else c.kd_s)
            comp[i] = comp[i].replace(variant=c.variant, switching_gain_n=float(c.switching_gain_n[i]),
                                      relay_filter_tau_s=float(c.relay_filter_tau_s[i]))
        comp[3:] = [p.replace(variant=c.variant) for p in comp[3:]]
        ds = base.scaling
        scaling = BilateralScaling(
            position=AxisScaling(translation=LinearScale(gain=c.position_scale), rotation=ds.position.rotation),
            force=AxisScaling(translation=LinearScale(gain=c.force_scale), rotation=ds.force.rotation),
        )
        return base.replace(pd=tuple(pd), compensator=tuple(comp), scaling=scaling, friction=self.friction)

    def _build_loop(self) -> None:
        from haptic.bilateral import BilateralLoop, SlaveEnvironment

        d = self.sim.data
        qpos, qvel = d.qpos.copy(), d.qvel.copy()
        old = self.loop
        env = SlaveEnvironment.from_model(self.sim.model, enabled=self.config.wall_enabled)
        loop = BilateralLoop(self.bilateral_params(), sim=self.sim, environment=env)  # resets the sim
        if old is not None:
            # A settings change keeps the devices where they are (and the slave's reference point).
            import mujoco

            d.qpos[:] = qpos
            d.qvel[:] = qvel
            mujoco.mj_forward(self.sim.model, d)
            loop._x0[:] = old._x0  # noqa: SLF001
        loop.operator = _LiveOperator(self)
        self.loop = loop
        self._slave_q = loop._sq  # noqa: SLF001 - slave joint positions (6,) view

    def _step_bilateral(self) -> None:
        """One control period through ``BilateralLoop.step`` with the live operator."""
        if self._pending_reset or self._pending_config is not None:
            self._apply_pending()
        loop = self.loop
        sim = self.sim
        row = self._row
        q = sim.pos[:3]
        row[_COL["pos_m"]] = q
        row[_COL["v_m_per_s"]] = sim.vel[:3]
        loop.step()  # operator (self._live_force) -> controller -> physics
        f_o = loop.operator.force[:3]
        row[_COL["f_felt_n"]] = f_o
        row[_COL["hand_m"]] = self._hand_f if self._hand_active else q
        row[_COL["f_env_scaled_n"]] = loop._frm[:3]  # noqa: SLF001
        f_mot = loop._fmot[:3]  # noqa: SLF001
        row[_COL["f_mot_n"]] = f_mot
        np.add(f_o, f_mot, out=row[_COL["f_sys_n"]])
        mode = self._mode
        f_in = row[_COL["f_in_n"]]
        if mode == 0:
            f_in[:] = f_o
        elif mode == 1:
            # PD: F_mot = u - F_rm, so the PD output u = F_mot + F_rm and F_in = F_e + u.
            np.add(loop._fe[:3], f_mot, out=f_in)  # noqa: SLF001
            f_in += loop._frm[:3]  # noqa: SLF001
        else:
            f_in[:] = loop._fin[:3]  # noqa: SLF001 - (1 + K_p) F_e + K_d dF_e/dt, the reference model's input
        if mode == 2:
            comps = loop.compensators
            v_ref = row[_COL["v_ref_m_per_s"]]
            s_var = row[_COL["s_m_per_s"]]
            f_c = row[_COL["f_comp_n"]]
            for i in range(3):
                c = comps[i]
                v_ref[i] = c.v_ref
                s_var[i] = c.s
                f_c[i] = c.f_comp
        else:
            # Display only: what the reference model would do with this F_in.
            self._mfc.step(f_in, q)
            row[_COL["v_ref_m_per_s"]] = self._mfc.v_ref
            row[_COL["s_m_per_s"]] = self._mfc.s
            row[_COL["f_comp_n"]] = 0.0
        self.session_time_s += self.dt_s
        self.ring.append(self.session_time_s, row)

    def _operator_force(self, pos6: np.ndarray, vel6: np.ndarray, out6: np.ndarray) -> None:
        """The operator's force on the grip (6,) for the bilateral loop (hand, spiral, pulses)."""
        c = self.config
        script = self.script
        out6[:] = 0.0
        if script == "pulses":
            t = self.session_time_s - self._script_t0
            out6[0] = c.pulse_amplitude_n if (t % c.pulse_period_s) < 0.5 * c.pulse_period_s else -c.pulse_amplitude_n
            self._hand_active = False
            return
        if script == "spiral":
            op = self._spiral_operator
            if op is None or op.step_index >= op.traj.n_steps:
                # The Table 1 spiral through the hand model, repeated as a palindrome about the pose
                # where the script started (it begins and ends at rest: no jump, no drift).
                from haptic.experiments.table1 import spiral_trajectory
                from haptic.operator import Operator, Trajectory

                if self._spiral_traj is None:
                    fwd = spiral_trajectory()
                    back = Trajectory(fwd.dt_s, fwd.pos[::-1].copy(), -fwd.vel[::-1], fwd.acc[::-1].copy())
                    self._spiral_traj = (fwd, back)
                if op is None:
                    self._spiral_home = pos6.copy()
                    self._spiral_leg = 0
                else:
                    self._spiral_leg ^= 1
                op = Operator(self._spiral_traj[self._spiral_leg], self.bilateral_params().hand, home=self._spiral_home)
                op.reset()
                self._spiral_operator = op
            out6[:] = op.step(pos6, vel6)
            self._hand_f[:] = op.x_h[:3]
            self._hand_active = True
            return
        self._spiral_operator = None
        target = self.hand_target_m
        if target is None:
            self._hand_active = False
            return
        q = pos6[:3]
        if not self._hand_active:
            self._hand_f[:] = q
            self._hand_prev[:] = q
            self._hand_active = True
        self._hand_prev[:] = self._hand_f
        self._hand_f += self._hand_alpha * ((target - self.grip_home_m) - self._hand_f)
        f = out6[:3]
        np.subtract(self._hand_f, q, out=f)
        f *= self._k_g
        f += self._b_g * ((self._hand_f - self._hand_prev) / self.dt_s - vel6[:3])

    # ------------------------------------------------------------------ thread (start / stop: _LoopThread)
    def _run(self) -> None:
        dt = self.dt_s
        perf = time.perf_counter
        st = self.stats
        hist = st.late_hist
        t0 = perf()
        k = 0
        rtf_wall0, rtf_steps0 = t0, 0
        wall_acc = 0.0
        last = t0
        while not self._stop.is_set():
            hook = self.on_batch
            if hook is not None:
                hook()
            now = perf()
            if self.paused:
                time.sleep(0.01)
                t0, k = perf(), 0
                last = t0
                rtf_wall0, rtf_steps0 = t0, st.steps
                st.rtf = 0.0
                continue
            wall_acc += now - last
            last = now
            # Steps due up to one batch ahead: the simulation may lead the wall clock by at most
            # ``lead_s``, so a step computed early in a batch is not counted late by the batching.
            due = int((now - t0 + self.lead_s) / dt)
            lag = due - k
            if lag * dt > self.max_lag_s:
                st.skipped += lag
                k = due
                lag = 0
            b0 = perf()
            for _ in range(lag):
                self.step()
                k += 1
                late = perf() - (t0 + k * dt)
                if late > self.deadline_s:
                    st.missed += 1
                if late > st.max_late_s:
                    st.max_late_s = late
                i = 0
                while i < 7 and late >= _LATE_EDGES_S[i]:
                    i += 1
                hist[i] += 1
            st.steps += lag
            end = perf()
            st.busy_s += end - b0
            st.wall_s = wall_acc
            if end - rtf_wall0 >= 1.0:
                st.rtf = (st.steps - rtf_steps0) * dt / (end - rtf_wall0)
                rtf_wall0, rtf_steps0 = end, st.steps
            # One sleep per batch; the next wake-up runs every step that came due meanwhile.
            pause = max(self.batch_s, t0 + (k + 1) * dt - self.lead_s - perf())
            time.sleep(pause)
