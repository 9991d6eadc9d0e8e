"""``haptic bilateral --device URL``: the bilateral loop of Fig. 3 with the master behind a driver.

The master is a device (``sim://`` in-process, ``udp://host:port`` e.g. ``haptic device-emulator
--lockstep --operator spiral``): the hand is on the device's side, as on a real rig, and the
host sees only what a driver reports -- pose, velocity and the grip F/T sensor's wrench. The micro
slave runs locally (``scene_slave.xml``: its servo and contact environment, as in
``haptic.bilateral.BilateralLoop``), and the master force law is the very same
``haptic.bilateral.MasterForceController`` the in-process loop runs.

Order of operations of one tick (``DeviceBilateralLoop.tick``, period Ts of the device):

1. take the device's latest ``Sample`` (``SafeDevice.sample``, read at the end of the previous
   tick): ``x_m[k]``, ``v_m[k]`` and ``F_o[k] = wrench_measured`` (the grip sensor, sampled in the
   last physics substep of the device's previous period); the slave's ``x_s[k]``, ``v_s[k]``;
2. slave environment: ``F_env[k]`` on the tool from ``x_s, v_s`` (``haptic.bilateral.contact_wrench``);
   ``F_r = -F_env`` of the previous sample through the slave force sensor's low-pass (1 ms);
3. force scaling slave -> master and its safety limiter: ``F_rm[k]``;
4. master force controller (``MasterForceController``, mode none / pd / pd_sm): ``F_mot[k]``;
5. position scaling master -> slave and its safety limiter: ``x_s,ref[k]`` -> slave servo ctrl;
6. ``SafeDevice.command(F_mot, ttl)`` then ``SafeDevice.tick()``: the safety chain governs the
   command, the device applies it for one period (its own hand pushing the grip meanwhile) and
   returns sample ``k + 1``;
7. the slave's physics for one period with ``F_env`` held (ZOH), servo at every substep.

As in the in-process loop, the measurement-to-actuation delay is one period, plus the link's.
Without a valid sample (link loss) the loop commands nothing new: the safety layer's TTL decays
the last command to zero and latches a fault; the loop stops at the first latched fault and
reports it (``DeviceRunResult.fault``), with zero force written from that tick on.

Differences from ``haptic table1`` (by design, they are a device's properties, not the loop's):
the device's master has no calibrated mass offsets (``axis_mass_offsets_kg`` are an in-process
MJCF armature change), the safety layer ramps the force in over ``ramp_in_s`` and limits its rate,
and mode ``none`` commands zero: a device's electronics offset (MasterSim's F_off) is not known to
the host, so it is not cancelled as the in-process loop does.

Measured (sim:// = lockstep udp://, 5 s: 1 s at rest + the 1.2 Hz spiral), max |F_o| x/y/z [N]:
none 9.88/34.0/13.7, pd 0.706/2.19/0.950, pd_sm 0.099/0.176/0.108 (Table 1 in-process:
9.95/32.0/14.0, 0.706/2.09/0.966, 0.103/0.116/0.092). The pd_sm gap on y is the safety layer's
force-rate limit (``SafetyLimits.max_force_rate_n_per_s`` = 1e4 N/s, 4 N per tick): in the
bilateral loop ``F_mot = F_sys - F_o`` carries the (1 + K_p)-amplified chatter and moves faster
than the 1 N relay step the limit was sized for, so it acts on ~27 % of the ticks; with
``--max-force-rate-n-per-s 1e7`` the same run gives 0.095/0.121/0.092.

Against a free-running emulator (``haptic device-emulator --operator spiral``, real time, loopback
RTT ~1 ms, i.e. ~2.5 periods of extra delay) the loop is device-paced (each tick takes the next
STATE in order) and one measured run gave pd 0.706/2.19/0.950 (as in lockstep) but pd_sm
0.142/1.29/0.160: the compensator loses most of its benefit on y with the link's delay (not
separated here from the 19 STATEs the host skipped to catch up on a shared 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from controllers.filters import zoh_first_order
from haptic.bilateral import (
    MODES,
    BilateralParams,
    MasterForceController,
    SlaveEnvironment,
    contact_wrench,
)
from haptic.params import AXIS_NAMES
from haptic.scaling import SafetyLimiter

__all__ = ["LocalSlave", "DeviceBilateralLoop", "DeviceRunResult", "run_bilateral_device", "register"]


class LocalSlave:
    """The micro slave on ``scene_slave.xml``, stepped one control period at a time.

    Steps 2, 3, 5 and 7 of the module docstring: contact environment, force sensor, force scaling,
    position scaling, physics. The laws are those of ``haptic.bilateral`` (``contact_wrench``, the
    same sensor filter, scalings and safety limiters from ``BilateralParams``).

    Args:
        params: scaling, limits and sensor time constant are used.
        dt_s: control period [s]; must be a multiple of the scene's timestep.
        scene: slave MJCF (bundled name or path).
        environment: contact environment (default: read from the scene, enabled).

    Raises:
        ValueError: period not a multiple of the timestep, or joints/servos missing.
    """

    def __init__(self, params: BilateralParams, dt_s: float, *, scene: str = "scene_slave.xml",
                 environment: SlaveEnvironment | None = None) -> None:
        from haptic.assets import load_model

        self.params = params
        m = load_model(scene)
        d = mujoco.MjData(m)
        self.model, self.data = m, d
        n = round(dt_s / m.opt.timestep)
        if n < 1 or abs(n * m.opt.timestep - dt_s) > 1e-9 * dt_s:
            raise ValueError(f"control period {dt_s} s is not a multiple of the slave timestep {m.opt.timestep} s")
        self.n_substeps = n
        J = mujoco.mjtObj
        qadr, dadr, act = [], [], []
        for name in AXIS_NAMES:
            j = mujoco.mj_name2id(m, J.mjOBJ_JOINT, f"slave/{name}_flexure")
            a = mujoco.mj_name2id(m, J.mjOBJ_ACTUATOR, f"slave/servo_{name}")
            if j < 0 or a < 0:
                raise ValueError(f"{scene} has no slave joint 'slave/{name}_flexure' or servo 'slave/servo_{name}'")
            qadr.append(int(m.jnt_qposadr[j]))
            dadr.append(int(m.jnt_dofadr[j]))
            act.append(a)
        self._qadr, self._dadr = np.array(qadr), np.array(dadr)
        self._act = np.array(act)
        self._iqx, self._iqz, self._idx, self._idz = qadr[0], qadr[2], dadr[0], dadr[2]
        self.environment = environment if environment is not None else SlaveEnvironment.from_model(m)
        p = params
        self._force_limiter = SafetyLimiter(p.force_limits, dt_s)
        self._slave_limiter = SafetyLimiter(p.slave_limits, dt_s)
        self._fr_b, self._fr_a = zoh_first_order(p.slave_force_filter_tau_s, dt_s)
        self.f_env = np.zeros(6)
        """(6,) environment force on the tool, this sample [N]."""
        self.f_r = np.zeros(6)
        """(6,) filtered slave force sensor F_r [N]."""
        self._fr_raw = np.zeros(6)
        self.f_rm = np.zeros(6)
        """(6,) scaled force to the master after its limiter [N, N m]."""
        self.x_ref = np.zeros(6)
        """(6,) slave position command after its limiter [m, rad]."""
        self.reset()

    def reset(self) -> None:
        """Slave at home, sensor and limiters at rest."""
        m, d = self.model, self.data
        key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
        if key >= 0:
            mujoco.mj_resetDataKeyframe(m, d, key)
        else:
            mujoco.mj_resetData(m, d)
        d.ctrl[:] = 0.0
        d.qfrc_applied[:] = 0.0
        mujoco.mj_forward(m, d)
        self._force_limiter.reset()
        self._slave_limiter.reset()
        self.f_env[:] = 0.0
        self.f_r[:] = 0.0
        self._fr_raw[:] = 0.0
        self.f_rm[:] = 0.0

    @property
    def pos(self) -> np.ndarray:
        """(6,) slave joint positions [m, rad] (a new array)."""
        return self.data.qpos[self._qadr]

    @property
    def clamps(self) -> int:
        """Steps where the slave command hit the stroke or rate limit."""
        return self._slave_limiter.magnitude_clamps + self._slave_limiter.rate_clamps

    def force_to_master(self) -> np.ndarray:
        """Steps 2-3: environment, force sensor, scaling and limiter; returns ``F_rm`` (6,)."""
        env = self.environment
        q, v = self.data.qpos, self.data.qvel
        if env.enabled:
            contact_wrench(env, q[self._iqx], v[self._idx], q[self._iqz], v[self._idz], self.f_env)
        fr = self.f_r
        fr *= self._fr_a
        fr -= self._fr_b * self._fr_raw  # F_r = -F_env of the previous sample
        self._fr_raw[:] = self.f_env
        sc = self.params.scaling.force
        self.f_rm[:] = self._force_limiter.step(sc.forward(fr))
        return self.f_rm

    def command(self, dx_m: np.ndarray) -> np.ndarray:
        """Step 5: master displacement from its start (6,) -> slave servo reference; returns it."""
        xref = self._slave_limiter.step(self.params.scaling.position.forward(dx_m))
        self.x_ref[:] = xref
        self.data.ctrl[self._act] = xref
        return self.x_ref

    def step(self) -> None:
        """Step 7: one control period of slave physics with ``F_env`` held."""
        self.data.qfrc_applied[self._dadr] = self.f_env
        mujoco.mj_step(self.model, self.data, self.n_substeps)


@dataclass
class DeviceRunResult:
    """What one device run measured; arrays (n_ticks, 6) in AXIS_NAMES order."""

    mode: str
    url: str
    dt_s: float
    felt_force: np.ndarray
    """F_o from the device's grip F/T sensor [N, N m] (NaN where the sample was invalid)."""
    master_pos: np.ndarray
    """x_m reported by the device [m, rad]."""
    motor_force: np.ndarray
    """Effort the device reports it applied [N, N m]."""
    commanded: np.ndarray
    """F_mot the controller asked for [N, N m] (before the safety layer)."""
    written: np.ndarray
    """Effort the safety layer wrote to the device [N, N m]."""
    slave_pos: np.ndarray
    """x_s [m, rad]."""
    slave_ref: np.ndarray
    """x_s,ref [m, rad]."""
    n_ticks: int = 0
    invalid_samples: int = 0
    slave_clamps: int = 0
    fault: str = ""
    """Latched fault (cause and message) that ended the run early; empty when none."""
    device_state: str = ""
    device_stats: dict = field(default_factory=dict)
    wall_s: float = 0.0

    def metrics(self) -> dict:
        """JSON-ready summary: per-axis max / p99 / RMS of |F_o|, slave tracking, motor peak."""
        n = self.n_ticks
        f = self.felt_force[:n]
        ok = np.isfinite(f).all(axis=1)
        fa = np.abs(f[ok]) if ok.any() else np.zeros((1, 6))
        mot = self.motor_force[:n]
        mot = np.abs(mot[np.isfinite(mot).all(axis=1)]) if n else np.zeros((1, 6))
        err = np.abs(self.slave_pos[:n] - self.slave_ref[:n]) if n else np.zeros((1, 6))
        return {
            "mode": self.mode,
            "device": self.url,
            "n_ticks": n,
            "duration_s": n * self.dt_s,
            "felt_max": fa.max(axis=0).tolist(),
            "felt_p99": np.percentile(fa, 99, axis=0).tolist(),
            "felt_rms": np.sqrt(np.mean(fa**2, axis=0)).tolist(),
            "motor_peak": (mot.max(axis=0) if len(mot) else np.zeros(6)).tolist(),
            "slave_tracking_error_max_m": err[:, :3].max(axis=0).tolist() if len(err) else [0.0] * 3,
            "slave_clamps": self.slave_clamps,
            "invalid_samples": self.invalid_samples,
            "final_written": self.written[n - 1].tolist() if n else [0.0] * 6,
            "fault": self.fault,
            "device_state": self.device_state,
            "wall_s": self.wall_s,
        }


class DeviceBilateralLoop:
    """Bilateral loop whose master is an open ``SafeDevice`` (order of a tick: module docstring).

    Args:
        device: an open ``SafeDevice`` (the loop resets it if the backend can, then enables it).
        params: the bilateral configuration (mode, gains, compensators, scaling, limits).
        ttl_s: time-to-live of each command [s] (default: the safety limits' ``command_ttl_s``).
        environment: slave contact environment (default: scene_slave.xml's).
    """

    def __init__(self, device, params: BilateralParams, *, ttl_s: float | None = None,
                 environment: SlaveEnvironment | None = None) -> None:
        self.dev = device
        self.params = params
        self.dt_s = device.spec.period_s
        self.ttl_s = ttl_s
        self.controller = MasterForceController(params, self.dt_s)
        self.slave = LocalSlave(params, self.dt_s, environment=environment)
        self._x0 = np.zeros(6)
        self._dx = np.zeros(6)
        self._zero = np.zeros(6)
        self.result: DeviceRunResult | None = None

    def start(self) -> None:
        """Device home (if it can reset) and enabled; slave and controller at rest; x_m0 latched."""
        from haptic.drivers.types import DeviceError

        dev = self.dev
        try:
            dev.backend.reset()
        except DeviceError:
            pass  # a real device cannot be sent home: start from where it is
        dev.tick()  # a fresh sample (zero effort, not yet enabled)
        s = dev.sample
        if not s.valid:
            raise DeviceError(f"no valid sample from the device at start ({dev.status().message or 'invalid'})")
        self._x0[:] = s.joint_pos
        self.slave.reset()
        self.controller.reset()
        dev.enable()

    def tick(self, k: int) -> bool:
        """One control period (module docstring); returns False once a fault has latched."""
        from haptic.drivers.types import DeviceState

        dev = self.dev
        r = self.result
        s = dev.sample
        slave = self.slave
        if s.valid:
            x_m = s.joint_pos
            f_rm = slave.force_to_master()
            f_mot = self.controller.step(s.wrench_measured, f_rm, x_m)
            np.subtract(x_m, self._x0, out=self._dx)
            slave.command(self._dx)
            dev.command(f_mot, self.ttl_s)
            r.commanded[k] = f_mot
        else:
            r.invalid_samples += 1
            r.commanded[k] = np.nan  # no new command: the last one ages out under its TTL
        s = dev.tick()
        slave.step()
        r.felt_force[k] = s.wrench_measured
        r.master_pos[k] = s.joint_pos
        r.motor_force[k] = s.wrench_applied
        r.written[k] = dev.last_written
        r.slave_pos[k] = slave.pos
        r.slave_ref[k] = slave.x_ref
        r.n_ticks = k + 1
        return dev.state is not DeviceState.FAULT

    def run(self, n_ticks: int, *, url: str = "") -> DeviceRunResult:
        """Start, run ``n_ticks`` (or until a fault latches), disable; never raises on a dead link."""
        z = lambda: np.full((n_ticks, 6), np.nan)  # noqa: E731
        self.result = r = DeviceRunResult(self.params.mode, url, self.dt_s, z(), z(), z(), z(), z(), z(), z())
        t0 = time.perf_counter()
        self.start()
        tick = self.tick
        for k in range(n_ticks):
            if not tick(k):
                break
        r.wall_s = time.perf_counter() - t0
        st = self.dev.status()
        if st.cause:
            names = "|".join(c.name for c in type(st.cause) if c and c in st.cause)
            r.fault = f"{names}: {st.message}"
        r.device_state = st.state.value
        r.slave_clamps = self.slave.clamps
        try:
            self.dev.disable()
        except Exception:  # noqa: BLE001 -- a dead device is already at zero and reported
            pass
        r.device_stats = self.dev.stats()
        return r


def device_params(mode: str) -> BilateralParams:
    """The Table 1 settings for ``mode`` without the in-process mass offsets (module docstring)."""
    from haptic.experiments.table1 import default_params

    return default_params(mode).replace(axis_mass_offsets_kg=(0.0,) * 6)


def _backend(url: str, operator: str, spiral_freq_hz: float, start_delay_s: float, seed: int):
    from haptic.drivers.url import backend_from_url

    backend = backend_from_url(url)
    if url.startswith("sim://"):
        from haptic.operator import rig_operator

        # In-process device: the hand goes on its grip here (over UDP the emulator carries it).
        backend.operator = rig_operator(operator, spiral_freq_hz=spiral_freq_hz, start_delay_s=start_delay_s,
                                        seed=seed)
    return backend


def run_bilateral_device(url: str, mode: str, duration_s: float, *, operator: str = "spiral",
                         spiral_freq_hz: float = 1.2, start_delay_s: float = 1.0, seed: int = 0,
                         limits=None, max_force_rate_n_per_s: float | None = None) -> DeviceRunResult:
    """Open ``url``, run the bilateral loop in ``mode`` for ``duration_s``, close; return the result.

    Args:
        url: ``sim://`` (the hand options below apply) or ``udp://host:port`` (the hand is the
            device's: e.g. ``haptic device-emulator --operator spiral``).
        mode: ``"none"``, ``"pd"`` or ``"pd_sm"``.
        duration_s: run length [s] (> 0, finite).
        operator, spiral_freq_hz, start_delay_s, seed: the hand on a ``sim://`` device.
        limits: ``SafetyLimits`` (default: the backend's TTL, other limits default).
        max_force_rate_n_per_s: override of the safety layer's force-rate limit [N/s] (module
            docstring); None: keep the limits' value.

    Raises:
        ValueError: unknown mode, bad duration or URL.
        DeviceError: the device cannot be opened or gives no valid first sample.
    """
    if mode not in MODES:
        raise ValueError(f"unknown bilateral mode {mode!r}; choose one of {', '.join(MODES)}")
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be finite and > 0, got {duration_s!r}")
    from haptic.drivers.safety import SafeDevice, SafetyLimits

    params = device_params(mode)
    backend = _backend(url, operator, spiral_freq_hz, start_delay_s, seed)
    if limits is None:
        ttl = getattr(backend, "ttl_s", None)
        limits = SafetyLimits(command_ttl_s=ttl) if ttl else SafetyLimits()
    if max_force_rate_n_per_s is not None:
        limits = limits.replace(max_force_rate_n_per_s=max_force_rate_n_per_s)  # validated there
    dev = SafeDevice(backend, limits)
    dev.open()
    if hasattr(backend, "wait_for_new") and not getattr(backend, "lockstep", False):
        # A free-running network device paces the loop (as in ``haptic run``): each tick consumes
        # the next STATE in order, so one tick is one device period, never a reused stale sample.
        backend.wait_for_new = True
    try:
        loop = DeviceBilateralLoop(dev, params)
        n = int(round(duration_s / loop.dt_s))
        return loop.run(max(n, 1), url=url)
    finally:
        dev.close()


# --------------------------------------------------------------------------------- CLI
def _print(res: DeviceRunResult, met: dict) -> None:
    print(f"{'axis':>6} {'max |F_o|':>11} {'p99':>9} {'RMS':>9} {'motor peak':>11}   [N; N m for roll/pitch/yaw]")
    for i, ax in enumerate(AXIS_NAMES):
        print(f"{ax:>6} {met['felt_max'][i]:11.4f} {met['felt_p99'][i]:9.4f} {met['felt_rms'][i]:9.4f} "
              f"{met['motor_peak'][i]:11.3f}")
    e = met["slave_tracking_error_max_m"]
    print(f"slave tracking error max [um] x/y/z: {e[0] * 1e6:.3f}/{e[1] * 1e6:.3f}/{e[2] * 1e6:.3f}, "
          f"slave clamps {met['slave_clamps']}, invalid samples {met['invalid_samples']}")
    print(f"{met['n_ticks']} ticks ({met['duration_s']:.3f} s) in {met['wall_s']:.2f} s wall; "
          f"device state {met['device_state']}" + (f"; FAULT {met['fault']}" if met["fault"] else ""))
    print("link/device stats():", json.dumps(res.device_stats, default=float))


def _cmd(args: argparse.Namespace) -> int:
    from haptic.drivers.types import DeviceError

    try:
        res = run_bilateral_device(args.device, args.mode, args.duration_s, operator=args.operator,
                                   spiral_freq_hz=args.spiral_freq_hz, start_delay_s=args.start_delay_s,
                                   seed=args.operator_seed, max_force_rate_n_per_s=args.max_force_rate_n_per_s)
    except DeviceError as exc:
        print(f"haptic bilateral: error: {exc}", file=sys.stderr)
        return 2
    met = res.metrics()
    print(f"haptic bilateral: {args.device}, mode {args.mode}, {args.duration_s:g} s")
    _print(res, met)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"metrics": met, "device": res.device_stats}, fh, indent=2, default=float)
        print(f"wrote {args.json}")
    if args.save:
        from haptic.drivers.cli import _save_rrd

        n = res.n_ticks
        _save_rrd(args.save, {"pos_m": res.master_pos[:n, :3], "f_felt_n": res.felt_force[:n, :3],
                              "f_mot_n": res.motor_force[:n, :3], "slave_pos_m": res.slave_pos[:n, :3],
                              "slave_ref_m": res.slave_ref[:n, :3]}, np.arange(n) * res.dt_s,
                  {"command": "bilateral", "device": args.device, "mode": args.mode})
    return 1 if res.fault else 0


def register(subparsers) -> None:
    """Add ``haptic bilateral`` to the sub-commands."""
    p = subparsers.add_parser("bilateral", help="run the bilateral loop with the master behind a device driver",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="sim://",
                   help="sim:// (in-process, the hand options below apply) or udp://host:port "
                        "(e.g. haptic device-emulator --lockstep --operator spiral)")
    p.add_argument("--mode", choices=MODES, default="pd_sm", help="master force control (default pd_sm)")
    p.add_argument("--duration-s", type=float, default=5.0, help="run length [s] (default 5)")
    p.add_argument("--operator", choices=["none", "spiral", "freehand"], default="spiral",
                   help="hand on a sim:// device (default spiral); a udp:// device brings its own")
    p.add_argument("--spiral-freq-hz", type=float, default=1.2, help="sim:// hand: spiral frequency [Hz]")
    p.add_argument("--start-delay-s", type=float, default=1.0, help="sim:// hand: rest before the spiral [s]")
    p.add_argument("--operator-seed", type=int, default=0, help="sim:// hand: freehand seed")
    p.add_argument("--max-force-rate-n-per-s", type=float, default=None, metavar="N_PER_S",
                   help="safety layer's force-rate limit [N/s] (default 1e4; see above)")
    p.add_argument("--json", default=None, metavar="PATH", help="write the metrics and link stats as JSON")
    p.add_argument("--save", default=None, metavar="FILE.rrd", help="record the run to a rerun file")
    p.set_defaults(func=_cmd)
