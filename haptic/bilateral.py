"""The bilateral configuration of the control spine (paper Fig. 3): parameters, the micro slave,
and ``BilateralLoop`` (the master + slave scene with a simulated hand).

Architecture (Fig. 3, docs/models.md, "The bilateral loop and its scaling"): the slave's own position servo tracks the scaled master
pose, ``x_s,ref = S_p(x_m - x_m0)``; the slave's contact force ``F_r`` (force the slave exerts on
its environment) is scaled up, ``F_rm = S_f(F_r)``, and the master's force law
(``haptic.loop.ForceLaw``) drives the force error ``F_e = F_o - F_rm`` to zero, ``F_o`` being the
operator's force measured by the grip F/T sensor:

``"none"``   ``F_mot = 0`` (motors off, windings open: the Table 1 "no controller" row; the
             electronics offset F_off that MasterSim adds is cancelled, there is no current).
``"pd"``     ``F_mot = K_p F_e + K_d dF_e/dt - F_rm``; in free space the operator feels
             ``(m a + friction)/(1 + K_p)``.
``"pd_sm"``  ``F_in = (1 + K_p) F_e + K_d dF_e/dt`` drives the reference model and the sliding-mode
             compensator (Eqs. 28-30, Figs. 7-8), ``F_sys = F_in + F_comp``, and
             ``F_mot = F_sys - F_o`` so that the mechanism's total input is ``F_o + F_mot = F_sys``;
             the operator then feels ``(m_hat a + nu_hat v)/(1 + K_p)`` plus chatter.

The order of operations of a tick is ``haptic.loop``'s (the spine): read the master, slave force
back (environment, sensor low-pass 1 ms, scaling, limiter), force law, scaled position to the
slave servo (limiter), hand, actuation, physics. :class:`Slave` is the one slave implementation:
either inside the master's MuJoCo scene (``scene.xml``, :class:`BilateralLoop`) or on its own
scene (``scene_slave.xml``, the slave of ``haptic bilateral --device``, whose master is a device).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from controllers import CompensatorParams, PDParams
from controllers.filters import zoh_first_order
from controllers.passivity import NetParams
from haptic.design import Design, default_design
from haptic.loop import MODES, ControlLoop, ForceLaw, RunRecord
from haptic.master import MasterSim
from haptic.operator import HandParams, Operator, Trajectory, hold_still
from haptic.params import AXIS_NAMES, CONTROL_PERIOD_S, MASTER_AXES, ReferenceModelParams
from haptic.rig import RIG_PRESETS, RigParams, RigStage
from haptic.scaling import DEFAULT_SCALING, BilateralScaling, SafetyLimiter, SafetyLimits

__all__ = [
    "MODES",
    "SlaveEnvironment",
    "BilateralParams",
    "default_params",
    "BilateralLoop",
    "Slave",
    "contact_wrench",
    "force_law",
    "SLAVE_STROKE",
    "MASTER_FORCE_LIMITS",
]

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


#: Free space: no wall, no sample (Table 1's spiral).
FREE_SPACE = SlaveEnvironment(enabled=False)


def contact_wrench(env: SlaveEnvironment, x_m: float, vx_m_per_s: float, z_m: float, vz_m_per_s: float,
                   out: np.ndarray) -> None:
    """Wall (x) and sample (z) forces of ``env`` on the slave tool, written to ``out[0]``, ``out[2]``.

    The one implementation of the contact laws. Plain floats: two scalar laws.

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


#: The fields that default to ``haptic.design.default_design()``'s, built when a ``BilateralParams``
#: is made (never at import: the design reads the calibration file, which may be bad or change).
_DESIGN_FIELDS = {"pd": "pd", "compensator": "compensator", "reference": "reference", "hand": "hand",
                  "axis_mass_offsets_kg": "mass_offsets_kg"}

#: The safety net every hand-in-the-loop run has unless told otherwise (``controllers.passivity``).
DEFAULT_NET = NetParams()


@dataclass(frozen=True, slots=True, kw_only=True)
class BilateralParams:
    """Everything that configures one bilateral run; the gains default to ``haptic.design.default_design()``.

    A field left at None (pd, compensator, reference, hand, axis_mass_offsets_kg) takes the default
    design's value, computed when the parameters are made.
    """

    mode: str = "pd_sm"
    """Master force law: ``"none"``, ``"pd"`` or ``"pd_sm"`` (module docstring)."""
    pd: tuple[PDParams, ...] | None = None
    """PD force gains per axis (AXIS_NAMES order; None: the default design's)."""
    compensator: tuple[CompensatorParams, ...] | None = None
    """Sliding-mode settings per axis (one variant), used in ``pd_sm`` (None: the default design's)."""
    reference: tuple[ReferenceModelParams, ...] | None = None
    """Reference model per axis (Eq. 1 for translations)."""
    scaling: BilateralScaling = DEFAULT_SCALING
    """Position and force scaling."""
    slave_limits: SafetyLimits = SLAVE_STROKE
    """Safety limits of the slave position command."""
    force_limits: SafetyLimits = MASTER_FORCE_LIMITS
    """Safety limits of the scaled force sent to the master."""
    slave_force_filter_tau_s: float = 1.0e-3
    """Low-pass time constant of the slave force sensor [s]."""
    hand: HandParams | None = None
    """Operator hand impedance (None: the default design's)."""
    friction: str = "stiction"
    """Master friction law (MasterSim)."""
    axis_mass_offsets_kg: tuple[float, ...] | None = None
    """Added equivalent mass per axis [kg or kg m^2] (dof armature), from calibration (None: the design's)."""
    rig: RigParams = RIG_PRESETS["ideal"]
    """The realism model between physics and law (``haptic.rig``; ideal: none)."""
    net: NetParams | None = DEFAULT_NET
    """The runtime safety net (``controllers.passivity``; None: none)."""

    def __post_init__(self) -> None:
        if not isinstance(self.rig, RigParams):
            raise ValueError(f"rig must be a haptic.rig.RigParams, got {self.rig!r}")
        if self.net is not None and not isinstance(self.net, NetParams):
            raise ValueError(f"net must be a controllers.passivity.NetParams or None, got {self.net!r}")
        if self.mode not in MODES:
            raise ValueError(f"unknown bilateral mode {self.mode!r}; choose one of {', '.join(MODES)}")
        if any(getattr(self, f) is None for f in _DESIGN_FIELDS):
            design = default_design()
            for f, attr in _DESIGN_FIELDS.items():
                if getattr(self, f) is None:
                    object.__setattr__(self, f, getattr(design, attr))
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

    @staticmethod
    def from_design(mode: str, design: Design, **changes) -> "BilateralParams":
        """The parameters of ``design`` in ``mode`` (other fields default or ``changes``)."""
        return BilateralParams(mode=mode, pd=design.pd, compensator=design.compensator, reference=design.reference,
                               hand=design.hand, axis_mass_offsets_kg=design.mass_offsets_kg, **changes)


def default_params(mode: str, *, switching_scale: float = 1.0, kp: tuple[float, ...] | None = None,
                   kd_s: tuple[float, ...] | None = None, hand: HandParams | None = None) -> BilateralParams:
    """The default design (``haptic.design.default_design``) in ``mode`` ("none", "pd", "pd_sm")."""
    design = default_design(switching_scale=switching_scale, kp=kp, kd_s=kd_s, hand=hand)  # built now, not at import
    return BilateralParams.from_design(mode, design)


def force_law(params: BilateralParams, dt_s: float = CONTROL_PERIOD_S, *, none_output=None,
              axes: tuple[int, ...] = tuple(range(6)), motor_limit=None) -> ForceLaw:
    """The spine's ``ForceLaw`` for ``params`` (mode, PD, compensators, reference models, and the
    safety net when ``params.net`` is set and ``motor_limit`` is given: the net needs the limits)."""
    net = params.net if motor_limit is not None else None
    masses = [a.mass_kg + params.axis_mass_offsets_kg[i] for i, a in enumerate(MASTER_AXES)]
    return ForceLaw(params.mode, params.pd, params.compensator, params.reference, dt_s, none_output=none_output,
                    axes=axes, net=net, motor_limit=motor_limit, plant_mass_kg=masses)


class Slave:
    """The micro slave: contact environment, force sensor, scalings and their safety limiters.

    Args:
        params: scaling, limits and sensor time constant are used.
        model, data: the MuJoCo model holding the slave (``slave/<axis>_flexure`` joints and
            ``slave/servo_<axis>`` servos, contiguous in AXIS_NAMES order).
        dt_s: control period [s].
        environment: contact environment (default: read from the scene, enabled).
        own_physics: the slave has its own ``MjData`` and :meth:`advance` steps it (a device's
            master); False: it shares the master's scene, whose step advances both.

    Raises:
        ValueError: the model has no slave, or its period is not a multiple of the timestep.
    """

    def __init__(self, params: BilateralParams, model, data, dt_s: float, *,
                 environment: SlaveEnvironment | None = None, own_physics: bool = False) -> None:
        J = mujoco.mjtObj
        m, d = model, data
        qadr, dadr, act = [], [], []
        for name in AXIS_NAMES:
            j = mujoco.mj_name2id(m, J.mjOBJ_JOINT, f"slave/{name}_flexure")
            a = mujoco.mj_name2id(m, J.mjOBJ_ACTUATOR, f"slave/servo_{name}")
            if j < 0 or a < 0:
                raise ValueError(f"scene has no slave joint 'slave/{name}_flexure' or servo 'slave/servo_{name}'")
            qadr.append(int(m.jnt_qposadr[j]))
            dadr.append(int(m.jnt_dofadr[j]))
            act.append(a)
        if (qadr != list(range(qadr[0], qadr[0] + 6)) or dadr != list(range(dadr[0], dadr[0] + 6))
                or act != list(range(act[0], act[0] + 6))):
            raise ValueError("the slave's joints and servos must be contiguous, in AXIS_NAMES order")
        self.model, self.data = m, d
        self.params = params
        self.own_physics = own_physics
        if own_physics:
            n = round(dt_s / m.opt.timestep)
            if n < 1 or abs(n * m.opt.timestep - dt_s) > 1e-9 * dt_s:
                raise ValueError(f"control period {dt_s} s is not a multiple of the slave timestep {m.opt.timestep} s")
            self.n_substeps = int(n)
        self._sq = d.qpos[qadr[0]: qadr[0] + 6]
        self._sv = d.qvel[dadr[0]: dadr[0] + 6]
        self._sctrl = d.ctrl[act[0]: act[0] + 6]
        self._ctrl_start = int(act[0])
        self._sfrc = d.qfrc_applied[dadr[0]: dadr[0] + 6]
        self._iqx, self._iqz = qadr[0], qadr[0] + 2
        self._idx, self._idz = dadr[0], dadr[0] + 2
        self.environment = environment if environment is not None else SlaveEnvironment.from_model(m)
        p = params
        self._force_limiter = SafetyLimiter(p.force_limits, dt_s)
        self._slave_limiter = SafetyLimiter(p.slave_limits, dt_s)
        self._fr_b, self._fr_a = zoh_first_order(p.slave_force_filter_tau_s, dt_s)
        self._pos_linear = p.scaling.position.is_linear
        self._force_linear = p.scaling.force.is_linear
        self._pos_gain_l = p.scaling.position.gains_at_zero.tolist()
        self._force_gain = p.scaling.force.gains_at_zero
        self._fr = np.zeros(6)
        self._fr_raw = np.zeros(6)
        self._fenv = np.zeros(6)
        self._tmp = np.zeros(6)
        self.pos_l = [0.0] * 6
        """Slave pose at the start of the tick [m, rad]."""
        self.f_r_l = [0.0] * 6
        """Filtered slave force sensor F_r [N, N m] (force on the environment)."""
        self.clamped_position = False
        self.clamped_force = False
        self.reset()

    def reset(self) -> None:
        """Sensor and limiters at rest (the pose is the scene's: reset it with the scene)."""
        if self.own_physics:
            m, d = self.model, self.data
            key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
            if key >= 0:
                mujoco.mj_resetDataKeyframe(m, d, key)
            else:
                mujoco.mj_resetData(m, d)
            d.ctrl[:] = 0.0
            d.qfrc_applied[:] = 0.0
            mujoco.mj_forward(m, d)
        self._sctrl[:] = 0.0
        self._sfrc[:] = 0.0
        self._force_limiter.reset()
        self._slave_limiter.reset()
        self._fr[:] = 0.0
        self._fr_raw[:] = 0.0
        self._fenv[:] = 0.0
        self._fenv_held = False
        self._fr_idle = True
        self.f_r_l = [0.0] * 6
        self.clamped_position = self.clamped_force = False

    @property
    def layout(self) -> dict:
        """Where the slave lives in its ``data`` and the constants of :meth:`command` (``haptic.batch``):
        ``qpos_start``, ``ctrl_start`` (absolute indices of its six joints / servos),
        ``position_linear``, ``position_gain`` (six floats) and ``limiter`` (the position limiter)."""
        return {"qpos_start": self._iqx, "ctrl_start": self._ctrl_start, "position_linear": self._pos_linear,
                "position_gain": tuple(self._pos_gain_l), "limiter": self._slave_limiter}

    @property
    def clamps(self) -> int:
        """Ticks where the slave command hit the stroke or rate limit."""
        return self._slave_limiter.magnitude_clamps + self._slave_limiter.rate_clamps

    @property
    def force_clamps(self) -> int:
        """Ticks where the scaled force hit its magnitude or rate limit."""
        return self._force_limiter.magnitude_clamps + self._force_limiter.rate_clamps

    @property
    def pos(self) -> np.ndarray:
        """(6,) slave joint positions [m, rad] (a new array)."""
        return self._sq.copy()

    def force_to_master(self) -> list:
        """Environment, force sensor (strictly proper low-pass), scaling and limiter -> ``F_rm``."""
        self.pos_l = self._sq.tolist()
        env = self.environment
        fenv = self._fenv
        if env.enabled:
            q, v = self.data.qpos, self.data.qvel
            contact_wrench(env, q[self._iqx], v[self._idx], q[self._iqz], v[self._idz], fenv)
        fr = self._fr
        lim = self._force_limiter
        if self._fr_idle and fenv[0] == 0.0 and fenv[2] == 0.0:
            # Free space and a settled sensor: F_r = 0 exactly and the limiter output stays 0 (the
            # same result as the full path, without its dozen calls).
            self.clamped_force = False
            return lim.y_l
        fr *= self._fr_a
        fr -= self._fr_b * self._fr_raw  # F_r = -F_env of the previous sample
        self._fr_raw[:] = fenv
        if self._force_linear:
            np.multiply(fr, self._force_gain, out=self._tmp)
            frm = lim.step(self._tmp)
        else:
            frm = lim.step(self.params.scaling.force.forward(fr))
        self.clamped_force = lim.clamped
        # Back to the fast path once the sensor has decayed below 1e-15 N (no denormal tail).
        if fenv[0] == 0.0 and fenv[2] == 0.0 and np.abs(fr).max() < 1e-15 and not frm.any():
            fr[:] = 0.0
            self._fr_idle = True
        else:
            self._fr_idle = False
        self.f_r_l = fr.tolist()
        return lim.y_l

    def command(self, dx_m: list) -> list:
        """Master displacement from its start (six floats) -> slave servo reference (after the limiter).

        Also holds the environment force on the tool for the next period (ZOH).
        """
        if self._pos_linear:
            g = self._pos_gain_l
            xref = self._slave_limiter.step([dx_m[i] * g[i] for i in range(6)])
        else:
            xref = self._slave_limiter.step(self.params.scaling.position.forward(np.array(dx_m)))
        self.clamped_position = self._slave_limiter.clamped
        self._sctrl[:] = xref
        if self._fenv_held or not self._fr_idle:
            # hold the environment force on the tool over the next period (ZOH); in free space it
            # stays exactly zero and is not rewritten
            self._sfrc[:] = self._fenv
            self._fenv_held = bool(self._fenv.any())
        return self._slave_limiter.y_l

    def advance(self) -> None:
        """One period of the slave's own physics (nothing when it shares the master's scene)."""
        if self.own_physics:
            mujoco.mj_step(self.model, self.data, self.n_substeps)

    @staticmethod
    def local(params: BilateralParams, dt_s: float, *, scene: str = "scene_slave.xml",
              environment: SlaveEnvironment | None = None) -> "Slave":
        """A slave on its own scene (``scene_slave.xml``), stepped by :meth:`advance`."""
        from haptic.assets import load_model

        m = load_model(scene)
        return Slave(params, m, mujoco.MjData(m), dt_s, environment=environment, own_physics=True)


class BilateralLoop(ControlLoop):
    """The spine on ``scene.xml`` (master + slave) with a simulated hand on ``trajectory``.

    Args:
        params: configuration.
        trajectory: the operator's intended path (default: hold still at home).
        sim: an existing ``MasterSim`` on a scene that also holds the slave (default: a new one on
            ``scene.xml`` with ``params.friction``).
        environment: contact environment (default: read from the scene, enabled; Table 1 passes
            ``FREE_SPACE``).
        hand: a hand object instead of ``Operator(trajectory, params.hand)`` (the viewer's live hand).
        slave: a slave side of its own instead of the scene's (``haptic.tele.link.TeleSlave``: the
            slave across a link); the master then runs on ``scene_master.xml`` unless ``sim`` is given.

    Raises:
        ValueError: bad parameters, or a scene without the slave's joints/servos.
    """

    def __init__(self, params: BilateralParams | None = None, trajectory: Trajectory | None = None, *,
                 sim: MasterSim | None = None, environment: SlaveEnvironment | None = None, hand=None,
                 slave=None) -> None:
        params = BilateralParams() if params is None else params  # the default design, built now
        self.params = params
        dt = CONTROL_PERIOD_S
        if sim is None:
            sim = MasterSim(friction=params.friction, scene="scene.xml" if slave is None else "scene_master.xml")
        if abs(sim.control_period_s - dt) > 1e-12:
            raise ValueError(f"MasterSim control period {sim.control_period_s} s != Ts {dt} s")
        if slave is None:
            slave = Slave(params, sim.model, sim.data, dt, environment=environment)
            self.environment = slave.environment
        else:
            self.environment = environment
        sim.set_mass_offsets(params.axis_mass_offsets_kg)
        self.sim = sim
        self.model, self.data = sim.model, sim.data
        self.trajectory = trajectory if trajectory is not None else hold_still(1.0, dt)
        # "none": cancel MasterSim's electronics offset F_off (windings open: no current).
        law = force_law(params, dt, none_output=[-a.offset_n for a in sim.axes], motor_limit=sim.motor_limit)
        op = hand if hand is not None else Operator(self.trajectory, params.hand)
        rig = None if params.rig.ideal else RigStage(params.rig, dt, sim.motor_limit)
        super().__init__(sim, law, hand=op, slave=slave, rig=rig)
        self.operator = op
        self.reset()

    def reset(self) -> None:
        """Both devices at home, controllers and filters at rest, operator at the path start."""
        super().reset()

    def reconfigure(self, **parts) -> None:
        """``ControlLoop.reconfigure``; a new ``master`` is also the loop's :attr:`sim` (as at
        construction: the master is the simulation whose scene the page draws)."""
        super().reconfigure(**parts)
        if "master" in parts:
            self.sim = parts["master"]

    def run(self, n_steps: int | None = None, *, record: bool = True) -> RunRecord | None:
        """Reset and run the whole trajectory (or ``n_steps``); return the record (``record``).

        Raises:
            FloatingPointError: the run produced NaN or inf (an unstable configuration).
        """
        n = self.trajectory.n_steps if n_steps is None else int(n_steps)
        rec = super().run(n, record=record)
        if not record:
            return None
        if not np.isfinite(rec.f_o).all() or not np.isfinite(rec.x_m).all():
            raise FloatingPointError("bilateral run produced NaN/inf (unstable configuration)")
        return rec
