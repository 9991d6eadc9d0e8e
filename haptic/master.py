"""The MuJoCo master joystick behind a small step API (docs/architecture.md, ``MasterSim``).

One control period ``Ts`` (0.4 ms, 2.5 kHz) per :meth:`MasterSim.step`, with the motor command held
(ZOH) over ``Ts / h`` physics substeps. The friction law of every axis is chosen by name
(:mod:`haptic.friction`):

``"stiction"`` (physical default)
    MuJoCo ``frictionloss`` constraint with ``solreffriction = 2h`` and ``solimpfriction = 0.9999
    0.9999 0.001 0.5 2`` (true stiction, implicit; docs/models.md, "Friction"). Its level is the
    Stribeck curve ``F_C + F_S / (1 + (v/v_s)^2)`` (Eq. 42) evaluated once per control step from
    the velocity at the start of the step and held over the substeps.
``"smooth"``
    The paper's simulation law, Eq. A1: ``-tanh(500 v) (F_C + F_S / (1 + (v/v_s)^2))`` written to
    ``qfrc_applied`` before every physics substep (explicit, so it needs h <= 40 us; docs/models.md, "Physics step").
``"none"``
    Viscous damping only.

Viscous friction ``nu v`` is the joint damping (implicit in ``implicitfast``). The electronics offset
``F_off`` is added in the actuator channel before the motor limit, as on the real device.

Axis order is ``AXIS_NAMES`` = (x, y, z, roll, pitch, yaw); the MJCF's dof order (kinematic tree) is
(y, z, x, yaw, pitch, roll). The mapping is resolved once in ``__init__``: ``step`` has no name
lookups, dicts or allocations (``pos`` / ``vel`` return fresh 6-vectors: intp fancy indexing costs
0.2 us, less than filling a buffer).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from haptic.assets import load_model
from haptic.friction import SMOOTH_SIGN_SLOPE_S_PER_M, check_law
from haptic.params import AXIS_NAMES, CONTROL_PERIOD_S, MASTER_AXES, AxisPlantParams

__all__ = ["MasterSim", "MasterLayout", "DEFAULT_TIMESTEP_S", "STICTION_SOLIMP"]

_ZERO6 = (0.0,) * 6  # the wrench of an unread grip sensor

#: Largest default physics timestep per friction law: 0.1 ms (4 substeps at Ts = 0.4 ms) with
#: frictionloss, whose result does not depend on h; 40 us (10 substeps) for the explicit smooth law,
#: which a coarser step makes look better than it is (docs/models.md, "Physics step"). The default h is the
#: largest step not above this that divides the control period (Ts = 0.1 ms, smooth: 33.3 us).
DEFAULT_TIMESTEP_S: dict[str, float] = {"stiction": 1.0e-4, "none": 1.0e-4, "smooth": 4.0e-5}

#: solimpfriction for true stiction; 0.99 instead creeps at 8 um/s under 1 N (docs/models.md, "Friction").
STICTION_SOLIMP: tuple[float, ...] = (0.9999, 0.9999, 0.001, 0.5, 2.0)

_LAW_STICTION, _LAW_SMOOTH, _LAW_NONE = 0, 1, 2
_LAW_CODE = {"stiction": _LAW_STICTION, "smooth": _LAW_SMOOTH, "none": _LAW_NONE}


def actuate_rows(effort, offset, limit, inv_gear, motor, ctrl):
    """Actuation, written once (numba subset; :data:`actuate_rows_compiled`, what ``MasterSim`` runs
    on one row and ``haptic.batch`` on N): per axis the motor force ``F + F_off`` clipped to
    +-``limit`` (``motor``, at the joint [N, N m]) and the motor's control ``motor / gear``
    (``ctrl``). All (n, 6); ``motor`` and ``ctrl`` are written."""
    for i in range(effort.shape[0]):
        for j in range(6):
            f = effort[i, j] + offset[i, j]
            lim = limit[i, j]
            f = lim if f > lim else (-lim if f < -lim else f)
            motor[i, j] = f
            ctrl[i, j] = f * inv_gear[i, j]


def stribeck_rows(v, coulomb, fs_vs2, vs2, level):
    """The Stribeck friction level of a period, written once (numba subset;
    :data:`stribeck_rows_compiled`): ``F_C + (F_S v_s^2) / (v^2 + v_s^2)`` (Eq. 42) from the velocity
    at the period's start, held as the ``frictionloss`` of its substeps. All (n, 6); ``level`` is
    written."""
    for i in range(v.shape[0]):
        for j in range(6):
            w = v[i, j]
            level[i, j] = coulomb[i, j] + fs_vs2[i, j] / (w * w + vs2[i, j])


from haptic.kernels import first_call as _first_call  # noqa: E402 - below the definitions it compiles
from haptic.kernels import jit as _jit  # noqa: E402

actuate_rows_compiled = _jit(actuate_rows)
""":func:`actuate_rows` compiled (``haptic.kernels.jit``; compiled or loaded here, at import)."""
stribeck_rows_compiled = _jit(stribeck_rows)
""":func:`stribeck_rows` compiled (``haptic.kernels.jit``; compiled or loaded here, at import)."""
_z = np.zeros((1, 6))
_first_call("actuate_rows", actuate_rows_compiled, _z, _z, _z, _z, _z.copy(), _z.copy())
_first_call("stribeck_rows", stribeck_rows_compiled, _z, _z, _z, np.ones((1, 6)), _z.copy())
del _z


def _find_id(model, obj: mujoco.mjtObj, name: str, what: str, source: str) -> int:
    """Id of element ``name``, or of the unique element named ``<prefix>/name`` (an attached device)."""
    i = mujoco.mj_name2id(model, obj, name)
    if i >= 0:
        return i
    count = {
        mujoco.mjtObj.mjOBJ_JOINT: model.njnt,
        mujoco.mjtObj.mjOBJ_ACTUATOR: model.nu,
        mujoco.mjtObj.mjOBJ_SENSOR: model.nsensor,
        mujoco.mjtObj.mjOBJ_BODY: model.nbody,
        mujoco.mjtObj.mjOBJ_SITE: model.nsite,
    }[obj]
    hits = [j for j in range(count) if (mujoco.mj_id2name(model, obj, j) or "").endswith("/" + name)]
    if len(hits) != 1:
        raise ValueError(f"{source}: expected one {what} named {name!r} (or '<prefix>/{name}'), found {len(hits)}")
    return hits[0]


@dataclass(frozen=True)
class MasterLayout:
    """Indices and constants of one ``MasterSim`` (:meth:`MasterSim.layout`), AXIS_NAMES order.

    Indices are absolute (into ``data.qpos``, ``data.qvel``, ``data.ctrl``, ``data.sensordata``);
    forces [N, N m]; ``coulomb_n``, ``fs_vs2`` (F_S v_s^2) and ``vs2`` (v_s^2) are the Stribeck
    law's per-axis constants (:meth:`MasterSim.step`).
    """

    friction: str
    n_substeps: int
    qpos_index: tuple
    dof_index: tuple
    dof_start: int
    ctrl_start: int
    grip_body: int
    site: int
    ft_force_adr: int
    ft_torque_adr: int
    offset_n: tuple
    motor_limit: tuple
    inv_gear: tuple
    grip_weight_n: tuple
    coulomb_n: tuple
    fs_vs2: tuple
    vs2: tuple


class MasterSim:
    """The 6-DOF master in MuJoCo, stepped one control period at a time.

    Example::

        sim = MasterSim(friction="stiction")
        sim.reset()
        sim.set_motor_force(np.array([0.5, 0, 0, 0, 0, 0]))
        sim.step()
        x_m = sim.pos[0]

    Fast path for single-axis experiments: :meth:`step_axis` sets one axis' motor force from a
    Python float, steps, and returns that axis' position as a float, skipping the 6-vector
    validation and copies (the friction law still acts on all six axes).

    Args:
        friction: ``"stiction"``, ``"smooth"`` or ``"none"`` (see the module docstring).
        control_period_s: control period Ts [s]; the motor command is held over it.
        physics_timestep_s: MuJoCo timestep h [s]; must divide ``control_period_s``. ``None``: the
            largest step up to :data:`DEFAULT_TIMESTEP_S` of the law that divides it.
        scene: bundled MJCF name (``"scene_master.xml"``) or a path. Element names are the plain ones
            of ``master.xml`` or the same with one prefix (``"master/x"``, from ``<attach>``).
        axes: per-axis parameters in ``AXIS_NAMES`` order; friction levels, joint damping and
            ``F_off`` are taken from them (default :data:`haptic.params.MASTER_AXES`). The
            equivalent masses are the MJCF's (bodies + armature * gear^2).

    Raises:
        FileNotFoundError: the scene file does not exist.
        ValueError: unknown friction law, bad timestep, malformed MJCF, or an MJCF without the
            master's joints, motors, sensors or grip body.
    """

    n_axes: int = 6

    def __init__(
        self,
        friction: str = "stiction",
        control_period_s: float = CONTROL_PERIOD_S,
        physics_timestep_s: float | None = None,
        scene: str | Path = "scene_master.xml",
        *,
        axes: Sequence[AxisPlantParams] = MASTER_AXES,
    ) -> None:
        self.friction = check_law(friction)
        ts = control_period_s
        if not (isinstance(ts, (int, float)) and math.isfinite(ts) and ts > 0):
            raise ValueError(f"control_period_s must be a positive finite number, got {control_period_s!r}")
        if physics_timestep_s is None:
            h_max = DEFAULT_TIMESTEP_S[friction]
            h = control_period_s / math.ceil(control_period_s / h_max * (1.0 - 1e-9))
        else:
            h = physics_timestep_s
        if not (isinstance(h, (int, float)) and math.isfinite(h) and h > 0):
            raise ValueError(f"physics_timestep_s must be a positive finite number, got {physics_timestep_s!r}")
        n_sub = round(control_period_s / h)
        if n_sub < 1 or abs(n_sub * h - control_period_s) > 1e-9 * control_period_s:
            raise ValueError(
                f"physics_timestep_s {h!r} must divide control_period_s {control_period_s!r} "
                "into a whole number of substeps"
            )
        axes = tuple(axes)
        if len(axes) != self.n_axes:
            raise ValueError(f"axes must hold {self.n_axes} AxisPlantParams (AXIS_NAMES order), got {len(axes)}")

        model = load_model(scene)
        source = str(scene)
        self.model = model
        self.data = mujoco.MjData(model)
        self.axes: tuple[AxisPlantParams, ...] = axes
        self.control_period_s = float(control_period_s)
        self.physics_timestep_s = float(control_period_s) / n_sub
        self.n_substeps = int(n_sub)
        model.opt.timestep = self.physics_timestep_s

        J = mujoco.mjtObj
        jnt = [_find_id(model, J.mjOBJ_JOINT, n, "joint", source) for n in AXIS_NAMES]
        act = [_find_id(model, J.mjOBJ_ACTUATOR, "motor_" + n, "actuator", source) for n in AXIS_NAMES]
        self._grip_id = _find_id(model, J.mjOBJ_BODY, "grip", "body", source)
        site = _find_id(model, J.mjOBJ_SITE, "ft", "site", source)
        f_sens = _find_id(model, J.mjOBJ_SENSOR, "ft_force", "sensor", source)
        t_sens = _find_id(model, J.mjOBJ_SENSOR, "ft_torque", "sensor", source)

        dof = np.array([model.jnt_dofadr[j] for j in jnt])
        qadr = np.array([model.jnt_qposadr[j] for j in jnt])
        lo = int(dof.min())
        # The hot path works on contiguous views of the six dofs (one subtree, so they are
        # contiguous in any sane scene) and on a contiguous ctrl block in AXIS_NAMES order.
        if sorted(dof - lo) != list(range(6)) or sorted(qadr - int(qadr.min())) != list(range(6)):
            raise ValueError(f"{source}: the master's six joints must be one chain of 1-dof joints")
        if list(np.diff(act)) != [1] * 5 or any(model.actuator_trnid[a, 0] != j for a, j in zip(act, jnt)):
            raise ValueError(f"{source}: motors motor_x..motor_yaw must be consecutive, in AXIS_NAMES order")
        # AXIS_NAMES index -> position in the dof / qpos block. intp: fancy indexing with it is
        # ~10x faster than np.take(..., out=) or int32 indices for 6-vectors.
        self._axis_to_dof = (dof - lo).astype(np.intp)
        q_lo = int(qadr.min())
        self._axis_to_qpos = (qadr - q_lo).astype(np.intp)
        d = self.data
        self._qpos_block = d.qpos[q_lo : q_lo + 6]
        self._qvel_block = d.qvel[lo : lo + 6]
        self._qfrc_applied_block = d.qfrc_applied[lo : lo + 6]
        self._frictionloss_block = model.dof_frictionloss[lo : lo + 6]
        self._armature_block = model.dof_armature[lo : lo + 6]
        self._base_armature = self._armature_block.copy()
        self.mass_offsets_kg: tuple[float, ...] = (0.0,) * 6
        """Equivalent-mass offsets added by :meth:`set_mass_offsets` [kg, kg m^2]."""
        a0 = int(act[0])
        self._ctrl = d.ctrl[a0 : a0 + 6]
        self._ctrl_start = a0
        self._qpos_index = [q_lo + int(i) for i in self._axis_to_qpos]
        self._qvel_index = [lo + int(i) for i in self._axis_to_dof]
        self._xfrc_grip = d.xfrc_applied[self._grip_id]
        self._site_xmat = d.site_xmat[site]
        self._R_site = self._site_xmat.reshape(3, 3)  # a view: R_world_site, row-major
        fa = int(model.sensor_adr[f_sens])
        ta = int(model.sensor_adr[t_sens])
        self._site_id = int(site)
        self._ft_adr = (fa, ta)
        self._ft_force = d.sensordata[fa : fa + 3]
        self._ft_torque = d.sensordata[ta : ta + 3]
        self._key_home = mujoco.mj_name2id(model, J.mjOBJ_KEY, "home")

        gear = model.actuator_gear[act, 0].copy()
        if not (gear > 0).all():
            raise ValueError(f"{source}: motor gears must be positive, got {gear}")
        # Motor limit at the joint: forcerange (motor side) times gear; an unlimited actuator is
        # still bounded by ctrlrange, and MuJoCo applies both.
        lim = np.full(6, np.inf)
        for i, a in enumerate(act):
            if model.actuator_forcelimited[a]:
                lim[i] = min(-model.actuator_forcerange[a, 0], model.actuator_forcerange[a, 1])
            if model.actuator_ctrllimited[a]:
                lim[i] = min(lim[i], -model.actuator_ctrlrange[a, 0], model.actuator_ctrlrange[a, 1])
        self.motor_limit = lim * gear
        self.motor_limit.flags.writeable = False
        self._inv_gear = 1.0 / gear
        self._offset_n = np.array([p.offset_n for p in axes])

        # Per-dof friction parameters (dof-block order, so the law works on qvel without a gather).
        def per_dof(values):
            out = np.empty(6)
            out[self._axis_to_dof] = values
            return out

        self._coulomb_n = per_dof([p.coulomb_n for p in axes])
        self._stribeck_n = per_dof([p.stribeck_n for p in axes])
        # Eq. 42 as F_C + (F_S v_s^2) / (v_s^2 + v^2): one numpy call fewer per evaluation.
        self._vs2 = per_dof([p.stribeck_velocity_m_per_s**2 for p in axes])
        self._fs_vs2 = self._stribeck_n * self._vs2
        self._neg_fs_vs2 = -self._fs_vs2
        model.dof_damping[lo : lo + 6] = per_dof([p.damping_n_s_per_m for p in axes])
        self._law = _LAW_CODE[friction]
        if self._law == _LAW_STICTION:
            # refsafe clamps the friction time constant to >= 2h; 2h is the stiffest allowed.
            model.dof_solref[lo : lo + 6, 0] = 2.0 * self.physics_timestep_s
            model.dof_solref[lo : lo + 6, 1] = 1.0
            model.dof_solimp[lo : lo + 6] = STICTION_SOLIMP
            self._frictionloss_block[:] = self._coulomb_n + self._stribeck_n
        else:
            # No frictionloss rows at all: the smooth law is a force, "none" is damping only.
            self._frictionloss_block[:] = 0.0

        # Grip weight in the world frame: the F/T sensor reads it even with gravcomp (notes sec. 9).
        self._grip_weight_n = float(model.body_mass[self._grip_id]) * model.opt.gravity.copy()
        self._grip_weight_l = self._grip_weight_n.tolist()

        # Preallocated work and output arrays.
        self._tmp_a = np.empty(6)
        self._tmp_b = np.empty(6)
        self._cmd_n = np.zeros(6)
        self._motor_n = np.zeros(6)
        # the kernels' one-row views: effort, constants and outputs (motor force, MuJoCo's ctrl)
        self._eff2 = np.zeros((1, 6))
        self._act_k = (self._offset_n[None].copy(), np.asarray(self.motor_limit)[None].copy(), self._inv_gear[None].copy(),
                       self._motor_n.reshape(1, 6), self._ctrl.reshape(1, 6))
        self._str_k = (self._qvel_block.reshape(1, 6), self._coulomb_n[None].copy(), self._fs_vs2[None].copy(),
                       self._vs2[None].copy(), self._frictionloss_block.reshape(1, 6))
        # The loop spine's MasterSide interface (haptic.loop): plain-float views of the state.
        self.dt_s = self.control_period_s
        self.use_grip_sensor = True
        """``sense()`` reads the grip F/T sensor into ``wrench_l`` (False: zeros, nobody holds the grip)."""
        self._qpos_get = operator.itemgetter(*self._axis_to_qpos.tolist())
        self._qvel_get = operator.itemgetter(*self._axis_to_dof.tolist())
        self._offset_l = self._offset_n.tolist()
        self._lim_l = self.motor_limit.tolist()
        self._inv_gear_l = self._inv_gear.tolist()
        self._motor_l = [0.0] * 6
        self.pos_l = [0.0] * 6
        self.vel_l = [0.0] * 6
        self.wrench_l = [0.0] * 6
        self.reset()

    @property
    def grip_body_id(self) -> int:
        """MuJoCo body id of the grip (the operator's hand acts on it; ``data.xpos[id]`` is its position)."""
        return self._grip_id

    def set_pose(self, pos) -> None:
        """Set the six joint positions (AXIS_NAMES order) [m, rad] without stepping (display)."""
        q = np.asarray(pos, dtype=np.float64)
        if q.shape != (6,) or not np.isfinite(q).all():
            raise ValueError(f"pose must be six finite values, got {pos!r}")
        self._qpos_block[self._axis_to_qpos] = q

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Reset to the ``home`` keyframe (zero velocity, zero operator wrench, zero command + F_off)."""
        m, d = self.model, self.data
        if self._key_home >= 0:
            mujoco.mj_resetDataKeyframe(m, d, self._key_home)
        else:
            mujoco.mj_resetData(m, d)
        if self._law == _LAW_STICTION:
            self._frictionloss_block[:] = self._coulomb_n + self._stribeck_n
        d.qfrc_applied[:] = 0.0
        d.xfrc_applied[:] = 0.0
        self.set_motor_force(np.zeros(6))
        # Make sensors, site frames and handle_wrench valid before the first step.
        mujoco.mj_forward(m, d)

    @property
    def time_s(self) -> float:
        """Simulation time [s]."""
        return self.data.time

    @property
    def pos(self) -> np.ndarray:
        """(6,) joint positions [m, rad], AXIS_NAMES order, after the last step (a new array)."""
        return self._qpos_block[self._axis_to_qpos]

    @property
    def vel(self) -> np.ndarray:
        """(6,) joint velocities [m/s, rad/s], AXIS_NAMES order, after the last step (a new array)."""
        return self._qvel_block[self._axis_to_dof]

    # ------------------------------------------------------------------ inputs
    def set_motor_force(self, force_n) -> None:
        """Command the motors, held until the next call (ZOH).

        Args:
            force_n: (6,) generalized force per axis at the joint [N for x, y, z; N m for roll,
                pitch, yaw], AXIS_NAMES order. ``F_off`` is added, then the sum is clipped to
                :attr:`motor_limit` (the motor's ``forcerange`` times its gear).

        Raises:
            ValueError: wrong shape, or a NaN / Inf entry.
        """
        f = np.asarray(force_n, dtype=float)
        if f.shape != (6,):
            raise ValueError(f"force_n must have shape (6,), got {f.shape}")
        if not np.isfinite(f).all():
            raise ValueError(f"force_n must be finite, got {f!r}")
        self._eff2[0] = f
        actuate_rows_compiled(self._eff2, *self._act_k)
        self._motor_l = self._motor_n.tolist()

    def set_operator_wrench(self, wrench) -> None:
        """Set the operator's force and torque on the grip, held until the next call.

        Args:
            wrench: (6,) ``[F_x, F_y, F_z, T_x, T_y, T_z]`` [N, N m], world frame, acting at the grip
                (the gimbal centre, site ``ft``).

        Raises:
            ValueError: wrong shape, or a NaN / Inf entry.
        """
        w = np.asarray(wrench, dtype=float)
        if w.shape != (6,):
            raise ValueError(f"wrench must have shape (6,), got {w.shape}")
        if not np.isfinite(w).all():
            raise ValueError(f"wrench must be finite, got {w!r}")
        self._xfrc_grip[:] = w

    # ------------------------------------------------------------------ stepping
    def step(self) -> None:
        """Advance one control period: all physics substeps with the friction law."""
        m, d = self.model, self.data
        law = self._law
        if law == _LAW_STICTION:
            # Stribeck level from the velocity at the start of the period, held for its substeps
            # (once per control step; the notes' breakaway/creep numbers were measured this way)
            stribeck_rows_compiled(*self._str_k)
            mujoco.mj_step(m, d, self.n_substeps)
        elif law == _LAW_NONE:
            mujoco.mj_step(m, d, self.n_substeps)
        else:
            # Eq. A1 is explicit: re-evaluate it from the current velocity before every substep.
            v = self._qvel_block
            a, b, out = self._tmp_a, self._tmp_b, self._qfrc_applied_block
            half_slope = 0.5 * SMOOTH_SIGN_SLOPE_S_PER_M
            for _ in range(self.n_substeps):
                np.multiply(v, half_slope, out=a)
                np.tanh(a, out=a)
                np.multiply(v, v, out=b)
                b += self._vs2
                np.divide(self._neg_fs_vs2, b, out=b)
                b -= self._coulomb_n
                np.multiply(a, b, out=out)
                mujoco.mj_step(m, d)

    def step_axis(self, axis_index: int, force_n: float) -> float:
        """Single-axis fast path: set one motor force, step one control period, return its position.

        Equivalent to changing entry ``axis_index`` of the last :meth:`set_motor_force` command and
        calling :meth:`step`; the other axes keep their commands.

        Args:
            axis_index: index into ``AXIS_NAMES`` (0 = x).
            force_n: generalized force at the joint [N or N m]; ``F_off`` added, clipped to the limit.

        Returns:
            The axis' position after the step [m or rad].

        Raises:
            ValueError: ``force_n`` is NaN or infinite.
        """
        if not math.isfinite(force_n):
            raise ValueError(f"force_n must be finite, got {force_n!r}")
        self._eff2[0, axis_index] = force_n
        actuate_rows_compiled(self._eff2, *self._act_k)
        self._motor_l = self._motor_n.tolist()
        self.step()
        return self.data.qpos[self._qpos_index[axis_index]]

    def axis_velocity(self, axis_index: int) -> float:
        """Velocity of one axis [m/s or rad/s] as a float (companion of :meth:`step_axis`)."""
        return self.data.qvel[self._qvel_index[axis_index]]

    def set_mass_offsets(self, offsets_kg) -> None:
        """Add ``offsets_kg`` (6,) [kg, kg m^2] to each axis' equivalent mass (calibration).

        The offsets go into the dof armature (a runtime model field) on top of the MJCF's own value,
        so calling this again replaces the previous offsets instead of adding to them.

        Raises:
            ValueError: not six finite values.
        """
        off = np.asarray(offsets_kg, dtype=np.float64)
        if off.shape != (6,) or not np.isfinite(off).all():
            raise ValueError(f"mass offsets must be six finite values [kg, kg m^2], got {offsets_kg!r}")
        # A negative offset may make the dof armature negative (the MJCF puts the rotor inertia on
        # the actuator): the axis' total equivalent mass stays positive, which is what matters.
        self._armature_block[self._axis_to_dof] = self._base_armature[self._axis_to_dof] + off
        self.mass_offsets_kg = tuple(off.tolist())

    # ------------------------------------------------------------------ haptic.batch
    def layout(self) -> "MasterLayout":
        """Where this master lives in its ``model``/``data`` and the constants of its hot path.

        ``haptic.batch`` steps N masters together with these (the same arithmetic as
        :meth:`sense`, :meth:`actuate` and :meth:`step`).
        """
        v_lo = self._qvel_index[0] - int(self._axis_to_dof[0])
        return MasterLayout(
            friction=self.friction,
            n_substeps=self.n_substeps,
            qpos_index=tuple(self._qpos_index),
            dof_index=tuple(self._qvel_index),
            dof_start=v_lo,
            ctrl_start=int(self._ctrl_start),
            grip_body=self._grip_id,
            site=self._site_id,
            ft_force_adr=self._ft_adr[0],
            ft_torque_adr=self._ft_adr[1],
            offset_n=tuple(self._offset_l),
            motor_limit=tuple(self._lim_l),
            inv_gear=tuple(self._inv_gear_l),
            grip_weight_n=tuple(self._grip_weight_l),
            coulomb_n=tuple(self._coulomb_n[self._axis_to_dof].tolist()),
            fs_vs2=tuple(self._fs_vs2[self._axis_to_dof].tolist()),
            vs2=tuple(self._vs2[self._axis_to_dof].tolist()),
        )

    # ------------------------------------------------------------------ haptic.loop.MasterSide
    simulated = True
    """The loop's hand model pushes this grip (``haptic.loop.MasterSide``)."""

    def sense(self) -> bool:
        """Refresh ``pos_l``, ``vel_l`` and ``wrench_l`` (six floats each) from the current state."""
        # tolist + itemgetter: the AXIS_NAMES reorder in C, ~1/3 of a numpy gather for six values
        self.pos_l = list(self._qpos_get(self._qpos_block.tolist()))
        self.vel_l = list(self._qvel_get(self._qvel_block.tolist()))
        self.wrench_l = self._wrench_l() if self.use_grip_sensor else _ZERO6
        return True

    def actuate(self, effort: list, hand_wrench: list | None) -> None:
        """``set_motor_force`` and ``set_operator_wrench`` for lists of six floats (the loop's fast path).

        Raises:
            ValueError: a NaN or infinite entry.
        """
        e0, e1, e2, e3, e4, e5 = effort
        t = e0 + e1 + e2 + e3 + e4 + e5
        if t - t != 0.0:
            raise ValueError(f"force_n must be finite, got {effort!r}")
        self._eff2[0] = effort
        actuate_rows_compiled(self._eff2, *self._act_k)
        self._motor_l = self._motor_n.tolist()
        if hand_wrench is not None:
            t = sum(hand_wrench)
            if t - t != 0.0:
                raise ValueError(f"wrench must be finite, got {hand_wrench!r}")
            self._xfrc_grip[:] = hand_wrench

    advance = step
    """One control period (``haptic.loop.MasterSide.advance``): :meth:`step` itself, one call less per tick."""

    def applied(self) -> list:
        """Motor force applied over the last period, after F_off and clipping (six floats; read only)."""
        return self._motor_l  # a new list at every actuate: callers read it, nobody mutates it

    def close(self) -> None:
        """Nothing to release (an in-process model); motors off."""
        self.set_motor_force(np.zeros(6))

    # ------------------------------------------------------------------ outputs
    def motor_force(self) -> np.ndarray:
        """(6,) applied motor force per axis at the joint after offset and clipping [N, N m]."""
        return np.array(self._motor_l)

    def handle_wrench(self) -> np.ndarray:
        """(6,) force and torque the operator exerts on the grip, world frame [N, N m].

        From the grip's F/T sensor: it reads the handle-on-grip wrench in the site frame, so the
        operator's wrench is ``-R_world_site @ reading`` minus the grip's weight (which the sensor
        sees even with gravcomp). The 1 g grip's inertia is not removed: like a real sensor, the
        reading is off by ``m_grip * a`` (0.07 N at the 60 N / 0.88 kg peak acceleration of X).
        The sensor is sampled during the last substep of :meth:`step`.

        Returns:
            A new array ``[F_x, F_y, F_z, T_x, T_y, T_z]``.
        """
        return np.array(self._wrench_l())

    def _wrench_l(self) -> list:
        """``handle_wrench()`` as six floats (two numpy calls; the rest in floats, same rounding)."""
        R = self._R_site
        f0, f1, f2 = R.dot(self._ft_force).tolist()
        t0, t1, t2 = R.dot(self._ft_torque).tolist()
        g = self._grip_weight_l
        return [-f0 - g[0], -f1 - g[1], -f2 - g[2], -t0, -t1, -t2]


def benchmark_step_us(n_steps: int = 5000, rounds: int = 3) -> dict[str, dict[str, float]]:
    """Microseconds per control step for each friction law (minimum over ``rounds``; noisy machines).

    Returns:
        ``{law: {"bare_mj_step_us": ..., "step_us": ..., "step_axis_us": ..., "n_substeps": ...}}``,
        where ``bare_mj_step_us`` is ``mj_step`` over the same substeps without the friction law.
    """
    import time

    out: dict[str, dict[str, float]] = {}
    for law in ("stiction", "none", "smooth"):
        sim = MasterSim(friction=law)
        m, d, k = sim.model, sim.data, sim.n_substeps
        n = max(1, n_steps // 4) if law == "smooth" else n_steps
        best = {"bare_mj_step_us": math.inf, "step_us": math.inf, "step_axis_us": math.inf}
        for _ in range(rounds):
            for key, fn in (
                ("bare_mj_step_us", lambda: mujoco.mj_step(m, d, k)),
                ("step_us", sim.step),
                ("step_axis_us", lambda: sim.step_axis(0, 0.5)),
            ):
                sim.reset()
                t0 = time.perf_counter()
                for _ in range(n):
                    fn()
                best[key] = min(best[key], (time.perf_counter() - t0) / n * 1e6)
        out[law] = {**best, "n_substeps": k}
    return out


if __name__ == "__main__":  # python -m haptic.master: print the per-step cost of each law
    for law, r in benchmark_step_us().items():
        print(
            f"{law:9s} {r['n_substeps']:2d} substeps: bare mj_step {r['bare_mj_step_us']:6.1f} us, "
            f"MasterSim.step {r['step_us']:6.1f} us, step_axis {r['step_axis_us']:6.1f} us"
        )
