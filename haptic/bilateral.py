"""Force-position bilateral loop of Fig. 3 on all six axes, master + micro slave in one MuJoCo scene.

Architecture (paper Fig. 3, notes section 11): the slave's own position servo tracks the scaled
master pose, ``x_s,ref = S_p(x_m - x_m0)``; the slave's contact force ``F_r`` (force the slave
exerts on its environment) is scaled up, ``F_rm = S_f(F_r)``, and the master's force controller
drives the force error ``F_e = F_o - F_rm`` to zero, ``F_o`` being the operator's force measured
by the grip F/T sensor. Master force control, per ``mode``:

``"none"``   ``F_mot = 0`` (motors off, windings open: the Table 1 "no controller" row; the
             electronics offset F_off that MasterSim adds is cancelled, there is no current).
``"pd"``     ``F_mot = K_p F_e + K_d dF_e/dt - F_rm``; in free space the operator feels
             ``(m a + friction)/(1 + K_p)``.
``"pd_sm"``  ``F_in = (1 + K_p) F_e + K_d dF_e/dt`` drives the reference model of the sliding-mode
             compensator (``controllers.AxisModelFollowing`` per axis, the plain-float twin of
             ``ModelFollowingCompensator``, sample-identical and ~3x cheaper for six axes;
             Eqs. 28-30, Figs. 7-8),
             ``F_sys = F_in + F_comp``, and ``F_mot = F_sys - F_o`` so that the mechanism's total
             input is ``F_o + F_mot = F_sys``. The master then follows the light reference dynamics
             ``m_hat dv/dt + nu_hat v = (1 + K_p)(F_o - F_rm)``: the operator feels
             ``(m_hat a + nu_hat v)/(1 + K_p)`` plus chatter (notes section 10). ``F_o`` must be in
             F_in, otherwise the compensator rejects the operator's own push as a disturbance.

Order of operations of one loop step (``BilateralLoop.step``, period Ts = 0.4 ms, sample k):

1. read the master pose/velocity ``x_m[k]``, ``v_m[k]`` and the slave's ``x_s[k]``, ``v_s[k]``
   (state at the end of the previous physics step);
2. read the operator force ``F_o[k]`` from the grip F/T sensor (sampled in the last substep);
3. slave environment: the wall and sample laws give ``F_env[k]`` on the tool from ``x_s, v_s``;
   ``F_r = -F_env`` goes through the slave force sensor's low-pass (strictly proper, 1 ms);
4. force scaling slave -> master and its safety limiter (magnitude, rate): ``F_rm[k]``;
5. master force controller (mode above): ``F_mot[k]``;
6. position scaling master -> slave and its safety limiter (stroke, rate): ``x_s,ref[k]``,
   written to the slave servo's ctrl (clamps counted in ``slave_clamps``);
7. operator: the hand model advances with ``x_m[k], v_m[k]`` and returns the grip wrench;
8. apply ``F_mot`` (MasterSim adds F_off and clips to the motor limit), the grip wrench and
   ``F_env`` (ZOH over the period);
9. ``MasterSim.step()``: all physics substeps of both devices (the slave servo runs inside
   MuJoCo at every substep, 10 kHz), with the master's friction law.

So the measurement-to-actuation delay is one control period, as on a sampled device.
The loop is written for speed: every MuJoCo view and index is bound in ``__init__``, outputs go
to preallocated arrays, no name lookups or allocations in ``step`` beyond MasterSim's own.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from controllers import AxisModelFollowing, PDForceController, PDParams
from controllers.filters import zoh_first_order
from haptic.master import MasterSim
from haptic.operator import HandParams, Operator, Trajectory, hold_still
from haptic.params import AXIS_NAMES, CONTROL_PERIOD_S, REFERENCE_AXES, CompensatorParams, ReferenceModelParams
from haptic.scaling import DEFAULT_SCALING, BilateralScaling, SafetyLimiter, SafetyLimits

__all__ = [
    "MODES",
    "SlaveEnvironment",
    "BilateralParams",
    "BilateralLoop",
    "MasterForceController",
    "contact_wrench",
    "RunLog",
    "SLAVE_STROKE",
    "bench_bilateral",
    "kp_from_grip_margin",
    "kd_from_grip_mode",
]

MODES: tuple[str, ...] = ("none", "pd", "pd_sm")

#: Slave command limits: the stroke of slave.xml (+-50 um, +-5 mrad) and a rate limit well above
#: anything the scaled spiral needs (1.4 m/s x 1e-4 = 0.14 mm/s) but below a servo-slamming jump.
SLAVE_STROKE = SafetyLimits(
    max_translation=5.0e-5,
    max_rotation=5.0e-3,
    max_translation_rate_per_s=5.0e-3,
    max_rotation_rate_per_s=0.5,
)

#: Scaled force to the master: never more than the +-60 N the master motors can render (notes
#: section 8) and no faster than 2 kN/s (a 20 N step takes 10 ms), rotations likewise.
MASTER_FORCE_LIMITS = SafetyLimits(
    max_translation=20.0,
    max_rotation=0.5,
    max_translation_rate_per_s=2.0e3,
    max_rotation_rate_per_s=50.0,
)


def kp_from_grip_margin(
    reference_mass_kg: float, grip_damping_n_s_per_m: float, dt_s: float = CONTROL_PERIOD_S, margin: float = 2.0
) -> float:
    """Largest PD force gain with a gain margin ``margin`` on the sampled grip mode.

    With PD + SM the handle renders ``m_hat/(1 + K_p)`` against the grip damper ``b_g``; a damper on
    a mass sampled at Ts is stable only for ``(1 + K_p) b_g Ts / m_hat < 2`` (notes section 10, the
    limit-cycle mechanism). With margin 2 (6 dB): ``1 + K_p = m_hat / (b_g Ts)``.

    Args:
        reference_mass_kg: reference-model mass m_hat [kg] (or inertia [kg m^2]).
        grip_damping_n_s_per_m: grip damping b_g [N s/m] (or [N m s/rad]).
        dt_s: control period [s].
        margin: gain margin (>= 1).
    """
    return 2.0 * reference_mass_kg / (margin * grip_damping_n_s_per_m * dt_s) - 1.0


def kd_from_grip_mode(kp: float, reference_mass_kg: float, grip_stiffness_n_per_m: float) -> float:
    """Derivative force gain that puts the PD zero at the rendered grip mode.

    With PD + SM the handle renders ``m_hat/(1 + K_p)`` on the grip spring ``k_g``: a mode at
    ``w_r = sqrt((1 + K_p) k_g / m_hat)`` (56 Hz for the defaults), fast enough for the sampled
    compensator to lose phase there and sustain a limit cycle through the hand (notes section 10).
    ``K_d = (1 + K_p) / w_r`` places the zero of ``(1 + K_p) + K_d s`` on that mode: 45 deg of phase
    lead where it is needed, negligible lead (4 deg) at the 1-8 Hz of the operator's motion.

    Args:
        kp: proportional force gain K_p.
        reference_mass_kg: reference mass m_hat [kg] (or inertia [kg m^2]).
        grip_stiffness_n_per_m: grip stiffness k_g [N/m] (or [N m/rad]).

    Returns:
        K_d [s].
    """
    return math.sqrt((1.0 + kp) * reference_mass_kg / grip_stiffness_n_per_m)


@dataclass(frozen=True, slots=True, kw_only=True)
class SlaveEnvironment:
    """The slave's contact environment (scene_slave.xml / scene.xml ``<custom>``), tool-tip frame.

    Stiff wall: unilateral spring-damper on x beyond ``wall_pos_x_m``. Soft sample: unilateral
    Kelvin-Voigt on -z below ``sample_surface_z_m``. Forces only push (no adhesion).
    """

    wall_pos_x_m: float = 3.0e-5
    """Wall position along +x from the tip's home [m]."""
    wall_stiffness_n_per_m: float = 1.0e4
    """Wall stiffness [N/m]."""
    wall_damping_n_s_per_m: float = 2.0
    """Wall damping [N s/m] (only while in contact)."""
    sample_surface_z_m: float = -2.0e-5
    """Sample surface along z [m] (the tip presses down, -z)."""
    sample_stiffness_n_per_m: float = 100.0
    """Sample (cell-like) stiffness [N/m]."""
    sample_damping_n_s_per_m: float = 0.05
    """Sample damping [N s/m]."""
    enabled: bool = True
    """False: free space (Table 1)."""

    @staticmethod
    def from_model(model: mujoco.MjModel, *, enabled: bool = True) -> "SlaveEnvironment":
        """Read the ``<custom><numeric>`` parameters of a slave scene."""
        values = {}
        for name in SlaveEnvironment.__dataclass_fields__:
            if name == "enabled":
                continue
            i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name)
            if i < 0:
                raise ValueError(f"scene has no <numeric name={name!r}> for the slave environment")
            values[name] = float(model.numeric_data[model.numeric_adr[i]])
        return SlaveEnvironment(enabled=enabled, **values)


def contact_wrench(env: SlaveEnvironment, x_m: float, vx_m_per_s: float, z_m: float, vz_m_per_s: float,
                   out: np.ndarray) -> None:
    """Wall (x) and sample (z) forces of ``env`` on the slave tool, written to ``out[0]``, ``out[2]``.

    The one implementation of the contact laws, shared by ``BilateralLoop`` and the device loop
    (``haptic.experiments.bilateral_device``). Plain floats: two scalar laws.

    Args:
        env: the environment (``enabled`` is not checked here).
        x_m, vx_m_per_s: tool position [m] and velocity [m/s] along x.
        z_m, vz_m_per_s: tool position [m] and velocity [m/s] along z.
        out: (6,) force on the tool [N]; other entries untouched.
    """
    pen = x_m - env.wall_pos_x_m
    if pen > 0.0:
        f = -env.wall_stiffness_n_per_m * pen - env.wall_damping_n_s_per_m * vx_m_per_s
        out[0] = f if f < 0.0 else 0.0
    else:
        out[0] = 0.0
    pen = env.sample_surface_z_m - z_m
    if pen > 0.0:
        f = env.sample_stiffness_n_per_m * pen - env.sample_damping_n_s_per_m * vz_m_per_s
        out[2] = f if f > 0.0 else 0.0
    else:
        out[2] = 0.0


def _six(values, what: str) -> tuple:
    t = tuple(values) if isinstance(values, (list, tuple)) else (values,) * 6
    if len(t) != 6:
        raise ValueError(f"{what}: expected one value or six (AXIS_NAMES order), got {len(t)}")
    return t


@dataclass(frozen=True, slots=True, kw_only=True)
class BilateralParams:
    """Everything that configures one bilateral run."""

    mode: str = "pd_sm"
    """Master force control: ``"none"``, ``"pd"`` or ``"pd_sm"`` (module docstring)."""
    pd: tuple[PDParams, ...] = (PDParams(kp=11.5, kd_s=math.sqrt(12.5 * 0.05 / 500.0)),) * 6
    """PD force gains per axis (AXIS_NAMES order); default the rules of ``kp_from_grip_margin`` and
    ``kd_from_grip_mode`` for the default hand (K_p = 11.5, K_d = 35.4 ms)."""
    compensator: tuple[CompensatorParams, ...] = (CompensatorParams(),) * 6
    """Sliding-mode settings per axis (one variant), used in ``pd_sm``. Default: the paper's
    Appendix A values (Gamma 0.5 N, T_f 1 ms), which limit-cycle through the grip (notes section
    10); ``haptic.experiments.table1.default_params`` gives the documented per-axis choice."""
    reference: tuple[ReferenceModelParams, ...] = REFERENCE_AXES
    """Reference model per axis (Eq. 1 for translations)."""
    scaling: BilateralScaling = DEFAULT_SCALING
    """Position and force scaling."""
    slave_limits: SafetyLimits = SLAVE_STROKE
    """Safety limits of the slave position command."""
    force_limits: SafetyLimits = MASTER_FORCE_LIMITS
    """Safety limits of the scaled force sent to the master."""
    slave_force_filter_tau_s: float = 1.0e-3
    """Low-pass time constant of the slave force sensor [s]."""
    hand: HandParams = HandParams()
    """Operator hand impedance."""
    friction: str = "stiction"
    """Master friction law (MasterSim)."""
    axis_mass_offsets_kg: tuple[float, ...] = (0.0,) * 6
    """Added equivalent mass per axis [kg or kg m^2] (dof armature), from calibration."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown bilateral mode {self.mode!r}; choose one of {', '.join(MODES)}")
        object.__setattr__(self, "pd", _six(self.pd, "pd"))
        object.__setattr__(self, "compensator", _six(self.compensator, "compensator"))
        object.__setattr__(self, "reference", _six(self.reference, "reference"))
        object.__setattr__(self, "axis_mass_offsets_kg", _six(self.axis_mass_offsets_kg, "axis_mass_offsets_kg"))
        if not (self.slave_force_filter_tau_s > 0 and math.isfinite(self.slave_force_filter_tau_s)):
            raise ValueError(f"slave_force_filter_tau_s must be > 0, got {self.slave_force_filter_tau_s!r}")

    def replace(self, **changes) -> "BilateralParams":
        """Copy with ``changes`` applied (validated)."""
        values = {f: getattr(self, f) for f in self.__dataclass_fields__}
        values.update(changes)
        return BilateralParams(**values)


@dataclass(slots=True)
class RunLog:
    """Per-step records of a run, arrays of shape (n_steps, 6) unless noted (AXIS_NAMES order)."""

    dt_s: float
    operator_force: np.ndarray
    """F_o measured by the grip sensor [N, N m]: the force the operator feels."""
    master_pos: np.ndarray
    """x_m [m, rad]."""
    intended_pos: np.ndarray
    """The operator's intended pose [m, rad]."""
    motor_force: np.ndarray
    """Applied master motor force after offset and clipping [N, N m]."""
    slave_pos: np.ndarray
    """x_s [m, rad]."""
    slave_ref: np.ndarray
    """x_s,ref after the safety limiter [m, rad]."""
    slave_force: np.ndarray
    """F_r, force the slave exerts on the environment (filtered) [N, N m]."""
    scaled_force: np.ndarray
    """F_rm = S_f(F_r) after the safety limiter [N, N m]."""
    n_steps: int = 0
    slave_clamps: int = 0
    """Steps where the slave command was clamped (stroke or rate)."""
    force_clamps: int = 0
    """Steps where the scaled force was clamped."""
    extra: dict = field(default_factory=dict)

    @staticmethod
    def allocate(n: int, dt_s: float) -> "RunLog":
        z = lambda: np.zeros((n, 6))  # noqa: E731
        return RunLog(dt_s, z(), z(), z(), z(), z(), z(), z(), z())

    def trim(self) -> "RunLog":
        """Views of the filled rows."""
        n = self.n_steps
        return RunLog(
            self.dt_s, self.operator_force[:n], self.master_pos[:n], self.intended_pos[:n], self.motor_force[:n],
            self.slave_pos[:n], self.slave_ref[:n], self.slave_force[:n], self.scaled_force[:n], n,
            self.slave_clamps, self.force_clamps, self.extra,
        )


class MasterForceController:
    """Step 5 of the loop: the master's force control law, ``F_mot = f(F_o, F_rm, x_m)``.

    The one implementation of the three modes of the module docstring, shared by ``BilateralLoop``
    (master and slave in one MuJoCo scene) and ``haptic.experiments.bilateral_device`` (the master is
    a driver's device, the slave runs locally): the same code, sample for sample.

    Args:
        params: ``mode``, ``pd``, ``compensator`` and ``reference`` are used.
        dt_s: control period [s].
        none_output: (6,) effort returned in mode ``"none"`` [N, N m] (default zero). The in-process
            loop passes ``-F_off`` so MasterSim's electronics offset is cancelled (windings open).

    ``step`` returns a preallocated (6,) array that the next call overwrites (copy it to keep it).
    Intermediate buffers (``_fe`` = F_e, ``_u`` = K_p F_e, ``_fin`` = F_in) and the per-axis
    ``compensators`` (``v_ref``, ``s``, ``f_comp``) stay readable after each step.
    """

    def __init__(self, params: BilateralParams, dt_s: float = CONTROL_PERIOD_S, *, none_output=None) -> None:
        p = params
        self.params = p
        self.dt_s = dt_s
        self.mode = p.mode
        self.pd = PDForceController(list(p.pd), dt_s, 6)
        self.kp1 = np.array([1.0 + q.kp for q in p.pd])
        # K_d = 0 on every axis: the PD is a gain; skip its derivative filter (ten numpy calls).
        self._kp_only = all(q.kd_s == 0.0 for q in p.pd)
        self._kp = np.array([q.kp for q in p.pd])
        self._u = np.zeros(6)
        # Six scalar compensators: for 6-vectors the numpy version's ~25 calls cost more than six
        # plain-float steps (controllers' tests check that the two agree sample by sample).
        self.compensators = (
            [AxisModelFollowing(c, r, dt_s) for c, r in zip(p.compensator, p.reference)]
            if p.mode == "pd_sm" else None
        )
        self._fsys = np.zeros(6)
        self._fsys_l = [0.0] * 6
        self._mode = MODES.index(p.mode)
        self._none = np.zeros(6) if none_output is None else np.array(none_output, dtype=np.float64).reshape(6)
        self._fe = np.zeros(6)
        self._fin = np.zeros(6)
        self._fmot = np.zeros(6)

    def reset(self) -> None:
        """PD derivative filter and compensators at rest."""
        self.pd.reset()
        if self.compensators is not None:
            for c in self.compensators:
                c.reset()
        self._fmot[:] = 0.0

    def step(self, f_o: np.ndarray, f_rm: np.ndarray, x_m: np.ndarray) -> np.ndarray:
        """One control period.

        Args:
            f_o: (6,) operator wrench measured by the grip F/T sensor [N, N m].
            f_rm: (6,) scaled slave force after its safety limiter [N, N m].
            x_m: (6,) master pose [m, rad] (the compensators' position input).

        Returns:
            (6,) motor effort ``F_mot`` [N, N m] (an internal buffer).
        """
        fmot = self._fmot
        if self._mode == 0:
            fmot[:] = self._none  # motors off
            return fmot
        fe = self._fe
        np.subtract(f_o, f_rm, out=fe)
        if self._kp_only:
            u = self._u
            np.multiply(self._kp, fe, out=u)
        else:
            u = self.pd.step(fe)  # K_p e + K_d de/dt
        if self._mode == 1:
            np.subtract(u, f_rm, out=fmot)
        else:
            fin = self._fin
            np.add(u, fe, out=fin)  # (1 + K_p) e + K_d de/dt
            fin_l = fin.tolist()
            x_l = x_m.tolist()
            fs = self._fsys_l
            i = 0
            for c in self.compensators:
                fs[i] = c.step(fin_l[i], x_l[i])
                i += 1
            f_sys = self._fsys
            f_sys[:] = fs
            np.subtract(f_sys, f_o, out=fmot)
        return fmot


class BilateralLoop:
    """One bilateral master-slave system on ``scene.xml``, stepped at Ts.

    Args:
        params: configuration.
        trajectory: the operator's intended path (default: hold still at home).
        sim: an existing ``MasterSim`` on a scene that also holds the slave (default: a new one on
            ``scene.xml`` with ``params.friction``).
        environment: contact environment (default: read from the scene, enabled).

    Raises:
        ValueError: bad parameters, or a scene without the slave's joints/servos.
    """

    def __init__(
        self,
        params: BilateralParams = BilateralParams(),
        trajectory: Trajectory | None = None,
        *,
        sim: MasterSim | None = None,
        environment: SlaveEnvironment | None = None,
    ) -> None:
        self.params = params
        dt = CONTROL_PERIOD_S
        self.sim = sim if sim is not None else MasterSim(friction=params.friction, scene="scene.xml")
        if abs(self.sim.control_period_s - dt) > 1e-12:
            raise ValueError(f"MasterSim control period {self.sim.control_period_s} s != Ts {dt} s")
        self.dt_s = dt
        m, d = self.sim.model, self.sim.data
        self.model, self.data = m, d
        self.trajectory = trajectory if trajectory is not None else hold_still(1.0, dt)

        # Calibrated extra equivalent mass: added to the master dofs' armature (runtime field).
        J = mujoco.mjtObj
        # The MJCF's armature is remembered on the MasterSim, so a second loop sharing the same sim
        # sets the offsets again from the original values instead of adding them twice.
        base = getattr(self.sim, "_bilateral_base_armature", None)
        if base is None:
            base = m.dof_armature.copy()
            self.sim._bilateral_base_armature = base
        self._base_armature = base
        for i, name in enumerate(AXIS_NAMES):
            j = mujoco.mj_name2id(m, J.mjOBJ_JOINT, "master/" + name)
            if j < 0:
                j = mujoco.mj_name2id(m, J.mjOBJ_JOINT, name)
            m.dof_armature[m.jnt_dofadr[j]] = self._base_armature[m.jnt_dofadr[j]] + params.axis_mass_offsets_kg[i]

        # Slave handles.
        sj = []
        sa = []
        for name in AXIS_NAMES:
            j = mujoco.mj_name2id(m, J.mjOBJ_JOINT, f"slave/{name}_flexure")
            a = mujoco.mj_name2id(m, J.mjOBJ_ACTUATOR, f"slave/servo_{name}")
            if j < 0 or a < 0:
                raise ValueError(f"scene has no slave joint 'slave/{name}_flexure' or servo 'slave/servo_{name}'")
            sj.append(j)
            sa.append(a)
        qadr = [int(m.jnt_qposadr[j]) for j in sj]
        dadr = [int(m.jnt_dofadr[j]) for j in sj]
        if qadr != list(range(qadr[0], qadr[0] + 6)) or dadr != list(range(dadr[0], dadr[0] + 6)) or sa != list(
            range(sa[0], sa[0] + 6)
        ):
            raise ValueError("the slave's joints and servos must be contiguous, in AXIS_NAMES order")
        self._sq = d.qpos[qadr[0] : qadr[0] + 6]
        self._sv = d.qvel[dadr[0] : dadr[0] + 6]
        self._sctrl = d.ctrl[sa[0] : sa[0] + 6]
        self._sfrc = d.qfrc_applied[dadr[0] : dadr[0] + 6]
        self._iqx, self._iqz = qadr[0], qadr[0] + 2
        self._idx, self._idz = dadr[0], dadr[0] + 2
        self.environment = environment if environment is not None else SlaveEnvironment.from_model(m)

        p = params
        self._no_current = -np.array([a.offset_n for a in self.sim.axes])
        # Step 5 is the shared master force controller (also run against a device by
        # haptic.experiments.bilateral_device); "none" cancels MasterSim's F_off (no current).
        self.controller = MasterForceController(p, dt, none_output=self._no_current)
        c = self.controller
        # Aliases of the controller's objects and in-place buffers (read by viewer/session.py).
        self.pd, self.compensators, self.kp1 = c.pd, c.compensators, c.kp1
        self._fe, self._u, self._fmot, self._fin = c._fe, c._u, c._fmot, c._fin
        self._force_limiter = SafetyLimiter(p.force_limits, dt)
        self._slave_limiter = SafetyLimiter(p.slave_limits, dt)
        self._fr_b, self._fr_a = zoh_first_order(p.slave_force_filter_tau_s, dt)
        self._pos_linear = p.scaling.position.is_linear
        self._force_linear = p.scaling.force.is_linear
        self._pos_gain = p.scaling.position.gains_at_zero
        self._force_gain = p.scaling.force.gains_at_zero
        self.operator = Operator(self.trajectory, p.hand)

        self._fr = np.zeros(6)  # filtered F_r
        self._fr_raw = np.zeros(6)
        self._fenv = np.zeros(6)
        self._frm = np.zeros(6)
        self._xref = np.zeros(6)
        self._x0 = np.zeros(6)
        self._tmp = np.zeros(6)
        self.log: RunLog | None = None
        self.reset()

    # ------------------------------------------------------------------
    def reset(self) -> None:
        """Both devices at home, controllers and filters at rest, operator at the path start."""
        self.sim.reset()
        self._sctrl[:] = 0.0
        self._sfrc[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self.controller.reset()
        self._force_limiter.reset()
        self._slave_limiter.reset()
        self.operator.reset()
        self._x0[:] = self.sim.pos
        self._fr[:] = 0.0
        self._fr_raw[:] = 0.0
        self._fenv[:] = 0.0
        self._fr_idle = True
        self.sim.set_operator_wrench(self.operator.force)

    @property
    def slave_clamps(self) -> int:
        """Steps where the slave command hit the stroke or rate limit."""
        return self._slave_limiter.magnitude_clamps + self._slave_limiter.rate_clamps

    @property
    def force_clamps(self) -> int:
        """Steps where the scaled force hit its magnitude or rate limit."""
        return self._force_limiter.magnitude_clamps + self._force_limiter.rate_clamps

    def _environment(self) -> None:
        """Step 3: wall and sample forces on the tool (plain floats: two scalar laws)."""
        env = self.environment
        if not env.enabled:
            return
        q, v = self.data.qpos, self.data.qvel
        contact_wrench(env, q[self._iqx], v[self._idx], q[self._iqz], v[self._idz], self._fenv)

    def step(self) -> None:
        """One control period (order of operations in the module docstring)."""
        sim = self.sim
        p = self.params
        # 1-2: measurements
        x_m = sim.pos
        v_m = sim.vel
        f_o = sim.handle_wrench()
        # 3: slave environment and force sensor (strictly proper low-pass)
        self._environment()
        fr = self._fr
        fenv = self._fenv
        if self._fr_idle and fenv[0] == 0.0 and fenv[2] == 0.0:
            # Free space and a settled sensor: F_r = 0 exactly, the limiter output stays 0 (same
            # result as the full path, without its dozen calls).
            frm = self._force_limiter.y
        else:
            fr *= self._fr_a
            fr -= self._fr_b * self._fr_raw  # F_r = -F_env of the previous sample
            self._fr_raw[:] = fenv
            # 4: force scaling and safety
            if self._force_linear:
                np.multiply(fr, self._force_gain, out=self._tmp)
                frm = self._force_limiter.step(self._tmp)
            else:
                frm = self._force_limiter.step(p.scaling.force.forward(fr))
            # Back to the fast path once the sensor has decayed below 1e-15 N (no denormal tail).
            if fenv[0] == 0.0 and fenv[2] == 0.0 and np.abs(fr).max() < 1e-15 and not frm.any():
                fr[:] = 0.0
                self._fr_idle = True
            else:
                self._fr_idle = False
        # 5: master force control
        fmot = self.controller.step(f_o, frm, x_m)
        # 6: slave position command
        np.subtract(x_m, self._x0, out=self._tmp)
        if self._pos_linear:
            self._tmp *= self._pos_gain
            xref = self._slave_limiter.step(self._tmp)
        else:
            xref = self._slave_limiter.step(p.scaling.position.forward(self._tmp))
        self._sctrl[:] = xref
        # 7: operator
        grip = self.operator.step(x_m, v_m)
        # 8: actuation
        sim.set_motor_force(fmot)
        sim.set_operator_wrench(grip)
        self._sfrc[:] = self._fenv
        # logging (preallocated)
        log = self.log
        if log is not None:
            k = log.n_steps
            log.operator_force[k] = f_o
            log.master_pos[k] = x_m
            log.intended_pos[k] = self.operator.intended_pose()
            log.motor_force[k] = sim._motor_n
            log.slave_pos[k] = self._sq
            log.slave_ref[k] = xref
            log.slave_force[k] = fr
            log.scaled_force[k] = frm
            log.n_steps = k + 1
        # 9: physics
        sim.step()

    def run(self, n_steps: int | None = None, *, record: bool = True) -> RunLog | None:
        """Reset and run the whole trajectory (or ``n_steps``); return the log (``record``)."""
        n = self.trajectory.n_steps if n_steps is None else int(n_steps)
        self.reset()
        self.log = RunLog.allocate(n, self.dt_s) if record else None
        step = self.step
        for _ in range(n):
            step()
        log = self.log
        self.log = None
        if log is None:
            return None
        log.slave_clamps = self.slave_clamps
        log.force_clamps = self.force_clamps
        out = log.trim()
        if not np.isfinite(out.operator_force).all() or not np.isfinite(out.master_pos).all():
            raise FloatingPointError("bilateral run produced NaN/inf (unstable configuration)")
        return out


def bench_bilateral(n_steps: int = 5000) -> dict:
    """Cost of one bilateral step vs bare ``mj_step`` of the same combined scene, in one run.

    Both on ``scene.xml`` (master + slave, 12 dof), PD + SM mode, the operator on the Table 1
    spiral. The run alternates chunks of 250 control steps: a chunk of full ``BilateralLoop.step``
    (``bilateral_us_per_step``, which includes the physics substeps) and a chunk of bare
    ``mj_step`` for one control period each (all substeps) continuing from the same state with the
    controls held (``physics_us_per_step_combined``). Medians over the chunks, so both see the same
    states and the same machine load; ``bilateral_over_physics`` is the median of the per-chunk ratios.

    Returns:
        ``{"bilateral_us_per_step", "physics_us_per_step_combined", "bilateral_over_physics",
        "n_steps", "n_substeps"}``.
    """
    from haptic.experiments.table1 import default_params, spiral_trajectory

    traj = spiral_trajectory()
    loop = BilateralLoop(default_params("pd_sm"), traj)
    m, d, nsub = loop.model, loop.data, loop.sim.n_substeps
    chunk = 250
    n = max(chunk, min(int(n_steps), traj.n_steps - 1))
    loop.reset()
    step = loop.step
    phys, bil, ratio = [], [], []
    done = 0
    while done + chunk <= n:
        t0 = time.perf_counter()
        for _ in range(chunk):
            step()
        tb = (time.perf_counter() - t0) / chunk
        t0 = time.perf_counter()
        for _ in range(chunk):
            mujoco.mj_step(m, d, nsub)
        tp = (time.perf_counter() - t0) / chunk
        bil.append(tb)
        phys.append(tp)
        ratio.append(tb / tp)
        done += chunk
    b = statistics.median(bil) * 1e6
    ph = statistics.median(phys) * 1e6
    return {
        "bilateral_us_per_step": b,
        "physics_us_per_step_combined": ph,
        "bilateral_over_physics": statistics.median(ratio),
        "n_steps": done,
        "n_substeps": nsub,
    }
