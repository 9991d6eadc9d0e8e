"""The simulated device: ``haptic.master.MasterSim`` (MuJoCo) behind the driver contract.

Two modes:

* **lockstep** (``Pacing.LOCKSTEP``, default): every ``write`` advances the simulation by exactly one
  control period; the safety layer's clock is ``ticks * period``, so a run is deterministic and
  runs as fast as the CPU allows (benchmarks, tests, the pulse experiment).
* **real time** (``Pacing.HOST_PACED``): the same stepping, paced against the wall clock by
  ``haptic.drivers.RealtimeLoop``; the safety layer uses ``time.monotonic``.

Batched delivery (``batch=N``, lockstep only): the device steps ``N`` periods back to back with the
newest command it holds and then answers ``N`` samples in a row, one per ``read`` -- what the
free-running ``haptic device-emulator`` does with ``--batch-ticks N`` (4 by default) -- but
deterministic, with a host that is never late: the command of a sample acts 1 to ``N`` periods
later instead of one. ``batch=1`` is the plain lockstep device.

Operator on the rig (``operator=``): a ``haptic.operator.Operator`` -- the hand model pushing the
grip along its path, as a robot operator would on a test rig -- is stepped inside ``write`` with the
pose and velocity at the start of the period (the order of ``haptic.bilateral``), and its grip
wrench is applied for that period. The F/T sensor then reads it back as ``Sample.wrench_measured``
(``MasterSim.handle_wrench``): what the hand feels. ``reset``/``open`` put the hand back at its
path start. Without an operator the handle is free (or pushed by ``set_operator_wrench``).

Frames: MasterSim's joint order is ``AXIS_NAMES`` and its world frame is the base frame; the grip
sensor's ``handle_wrench()`` is already in the world frame, so no conversion is needed here.
"""

from __future__ import annotations

import math
import time

import numpy as np

from haptic.drivers.types import (
    DeviceBackend,
    DeviceSpec,
    N_AXES,
    Pacing,
    Sample,
)
from haptic.params import AXIS_NAMES, CONTROL_PERIOD_S

_ZERO_L = [0.0] * 6

__all__ = ["SimBackend"]


class SimBackend(DeviceBackend):
    """MuJoCo master as a device.

    Args:
        friction: MasterSim friction law (``"stiction"``, ``"smooth"``, ``"none"``).
        control_period_s: servo period [s] (paper: 0.4 ms).
        realtime: pace against the wall clock (``HOST_PACED``) instead of lockstep.
        scene: MJCF scene passed to MasterSim (None: its default).
        master: an already-built MasterSim-like object (tests); overrides the arguments above.
        operator: hand model on the grip (``haptic.operator.Operator``), stepped once per ``write``;
            None: no hand.
        batch: periods the device steps back to back with the newest command before it answers
            them one by one (module docstring; lockstep only); 1: every ``write`` steps once.
    """

    def __init__(self, *, friction: str = "stiction", control_period_s: float = CONTROL_PERIOD_S,
                 realtime: bool = False, scene: str | None = None, master=None, operator=None,
                 batch: int = 1) -> None:
        if not (math.isfinite(control_period_s) and control_period_s > 0):
            raise ValueError(f"control_period_s must be finite and > 0, got {control_period_s!r}")
        if not (isinstance(batch, int) and 1 <= batch <= 64):
            raise ValueError(f"batch must be an int in 1..64, got {batch!r}")
        if batch > 1 and realtime:
            raise ValueError("batch > 1 models a batching device in lockstep; it does not combine with realtime")
        self.batch = batch
        self._batch_cmd = np.zeros(N_AXES)
        self._batch_q: list = []
        self.friction = friction
        self.control_period_s = control_period_s
        self.realtime = realtime
        self.scene = scene
        self.sim = master
        self.operator = operator
        self._powered = False
        self._zero = np.zeros(N_AXES)
        self._operator = np.zeros(N_AXES)
        self._seq = 0
        self.spec = self._spec_from(master) if master is not None else DeviceSpec(
            name="mujoco-master", driver="sim", nominal_rate_hz=1.0 / control_period_s,
            max_rate_hz=1.0 / control_period_s, pacing=Pacing.HOST_PACED if realtime else Pacing.LOCKSTEP,
        )

    def _spec_from(self, sim) -> DeviceSpec:
        limit = np.asarray(sim.motor_limit, dtype=np.float64)
        lo, hi = np.array([-0.4] * 3 + [-math.pi / 3] * 3), np.array([0.4] * 3 + [math.pi / 3] * 3)
        model = getattr(sim, "model", None)
        if model is not None:
            import mujoco

            for i, name in enumerate(AXIS_NAMES):
                j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
                if j < 0:
                    j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "master/" + name)
                if j >= 0 and model.jnt_limited[j]:
                    lo[i], hi[i] = model.jnt_range[j]
        period = float(getattr(sim, "control_period_s", self.control_period_s))
        return DeviceSpec(
            name="mujoco-master", driver="sim", workspace_lo=lo, workspace_hi=hi, effort_limit=limit,
            max_force_n=float(np.linalg.norm(limit[:3])), max_torque_n_m=float(np.linalg.norm(limit[3:])),
            nominal_rate_hz=1.0 / period, max_rate_hz=1.0 / period,
            pacing=Pacing.HOST_PACED if self.realtime else Pacing.LOCKSTEP,
        )

    def open(self) -> None:
        if self.sim is None:
            from haptic.master import MasterSim

            kwargs = {"friction": self.friction, "control_period_s": self.control_period_s}
            if self.scene is not None:
                kwargs["scene"] = self.scene
            self.sim = MasterSim(**kwargs)
        self.spec = self._spec_from(self.sim)
        self.sim.reset()
        self._powered = False
        self.sim.set_motor_force(self._zero)
        self._reset_operator()

    def _reset_operator(self) -> None:
        if self.operator is not None:
            self.operator.reset()
            self.sim.set_operator_wrench(self.operator.force)

    def close(self) -> None:
        self._powered = False
        if self.sim is not None:
            self.sim.set_motor_force(self._zero)

    def enable(self) -> None:
        self._powered = True

    def disable(self) -> None:
        self._powered = False
        if self.sim is not None:
            self.sim.set_motor_force(self._zero)

    def reset(self) -> None:
        """Home keyframe, zero state, unpowered (a batch in flight is dropped)."""
        self.sim.reset()
        self._powered = False
        self._batch_q.clear()
        self._batch_cmd = self._zero
        self.sim.set_operator_wrench(self._operator * 0.0)
        self._reset_operator()

    def set_operator_wrench(self, wrench) -> None:
        """(6,) external force/torque of the operator on the grip, world (= base) frame [N, N m]."""
        self._operator = np.asarray(wrench, dtype=np.float64).copy()
        self.sim.set_operator_wrench(self._operator)

    def write(self, effort: np.ndarray) -> None:
        """Apply ``effort`` for one control period and advance the simulation by that period (with
        ``batch`` > 1: hold it as the newest command; ``read`` steps the next batch with it)."""
        if self.batch > 1:
            self._batch_cmd = np.array(effort, dtype=np.float64) if self._powered else self._zero
            return
        self._step(effort)

    def _step(self, effort) -> None:
        sim = self.sim
        # MasterSim.actuate: set_motor_force's arithmetic in plain floats (the same values, a third
        # of the cost); it raises on a non-finite entry as set_motor_force does
        sim.actuate(np.asarray(effort, dtype=np.float64).tolist() if self._powered else _ZERO_L, None)
        op = self.operator
        if op is not None:
            sim.set_operator_wrench(op.step(sim.pos, sim.vel))  # the hand reacts to x_m[k], v_m[k]
        sim.step()

    def read(self) -> Sample:
        if self.batch > 1:
            q = self._batch_q
            if not q:
                for _ in range(self.batch):
                    self._step(self._batch_cmd)
                    q.append(self._sample())
                q.reverse()
            return q.pop()
        return self._sample()

    def _sample(self) -> Sample:
        sim = self.sim
        self._seq += 1
        t_host = time.monotonic() if self.realtime else sim.time_s
        # pos, vel, handle_wrench() and motor_force() are new float64 arrays already
        return Sample(self._seq, sim.time_s, t_host, True, sim.pos, sim.vel, sim.handle_wrench(), sim.motor_force())

    def stats(self) -> dict:
        return {"sim_time_s": float(self.sim.time_s) if self.sim is not None else 0.0}
