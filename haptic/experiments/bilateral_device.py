"""``haptic bilateral --device URL``: the bilateral loop of Fig. 3 with the master behind a driver.

The master is a device (``sim://`` in-process, ``udp://host:port`` e.g. ``haptic device-emulator
--lockstep --operator spiral``): the hand is on the device's side, as on a real rig, and the
host sees only what a driver reports -- pose, velocity and the grip F/T sensor's wrench. The micro
slave runs locally (``haptic.bilateral.Slave.local``: ``scene_slave.xml``, its servo and contact
environment). It is the control spine (``haptic.loop.ControlLoop``) with a
``haptic.loop.DeviceMaster``: the same tick, force law and default design as ``haptic table1``;
only the master differs.

Order of operations of one tick: the spine's. Step 6 is ``SafeDevice.command(F_mot, ttl)`` then
``SafeDevice.tick()``: the safety chain governs the command, the device applies it for one
period (its own hand pushing the grip meanwhile) and returns sample ``k + 1``; then the slave's
physics runs one period. Without a valid sample (link loss) the loop commands nothing new: the
safety layer's TTL decays the last command to zero and latches a fault; the run ends at the
first latched fault, with the cause in words (``RunRecord.fault``) and exit status 1.

Differences from ``haptic table1`` (by design, they are a device's properties, not the loop's):
the device's master has no calibrated mass offsets (they are an in-process MJCF armature
change), the safety layer ramps the force in over ``ramp_in_s`` and limits its rate, and mode
``none`` commands zero: a device's electronics offset (MasterSim's F_off) is not known to the
host, so it is not cancelled as the in-process loop does. The safety layer's force-rate limit
(``SafetyLimits.max_force_rate_n_per_s`` = 1e4 N/s, 4 N per tick) acts on part of the pd_sm ticks
(``--max-force-rate-n-per-s`` overrides it; the run prints how many ticks it slew-limited).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from haptic.bilateral import MODES, BilateralParams, Slave, default_params, force_law
from haptic.loop import ControlLoop, DeviceMaster, RunRecord
from haptic.params import AXIS_NAMES

__all__ = ["device_params", "device_loop", "SampleTimedMaster", "run_bilateral_device", "device_metrics", "register",
           "FREE_RUNNING_DESIGN_RIG", "free_running", "device_law", "device_design_rig", "device_summary_line"]

#: Longest ``haptic bilateral --duration-s`` [s]: the record keeps every tick (measured 912 B a tick
#: at 2.5 kHz, 2.3 MB/s: 1.4 GB at this bound), so a longer run would end in a MemoryError.
MAX_DURATION_S: float = 600.0


#: The rig preset a *free-running* device's design is made for when none is named (``--design-rig``
#: left out): a device that streams STATEs at its own rate across a link (``udp://`` without
#: ``--lockstep``) acts on a command 1-4 periods after its sample (the emulator's batches of 4) and
#: more when the host is late; the default design, made for the ideal loop (one period), falls back
#: on every such device here (``haptic bilateral`` against a free-running emulator: 3.3 / 11.4 / 2.9 N,
#: the net falling back; ``haptic serve --device``: 25-65 N and a VELOCITY fault without the net),
#: while the design for ``lab-ethercat`` (one extra period, 1 um, 5 mN) holds there (0.056 / 0.053 /
#: 0.064 N, net never tripped). A lockstep device (``sim://``, ``device-emulator --lockstep``,
#: ``replay://``) answers each command in the next period, as the in-process loop does, and keeps the
#: default design. ``--design-rig ideal`` asks for the default design on any device.
FREE_RUNNING_DESIGN_RIG: str = "lab-ethercat"


def free_running(backend) -> bool:
    """Whether ``backend`` streams samples at its own rate (a network device not in lockstep)."""
    return hasattr(backend, "wait_for_new") and not getattr(backend, "lockstep", False)


def device_design_rig(backend, design_rig: str | None) -> tuple[str, str]:
    """The rig preset the design on ``backend`` is made for, and why in words.

    ``design_rig`` is the user's ``--design-rig`` (None: not given): a named preset is kept; without
    one a free-running device gets :data:`FREE_RUNNING_DESIGN_RIG` and any other the default design
    (``"ideal"``)."""
    if design_rig is not None:
        return design_rig, "--design-rig"
    if free_running(backend):
        return FREE_RUNNING_DESIGN_RIG, "the default on a free-running device"
    return "ideal", "the default on an in-process or lockstep device"


def device_params(mode: str, design_rig=None) -> BilateralParams:
    """The design in ``mode`` for ``design_rig`` (a ``RigParams`` or a preset name;
    ``haptic.design.design_for_rig``); None or an ideal rig: the default design
    (``haptic.bilateral.default_params``)."""
    if isinstance(design_rig, str):
        from haptic.rig import rig_from_options

        design_rig = rig_from_options(design_rig)
    if design_rig is not None and not design_rig.ideal:
        from haptic.design import design_for_rig

        return BilateralParams.from_design(mode, design_for_rig(design_rig))
    return default_params(mode)


def device_summary_line(design_rig: str, why: str, net: dict | None, stats: dict) -> str:
    """One line: the design that ran, the safety net's trips and the command age at the device."""
    design = "the default design (ideal loop)" if design_rig == "ideal" else f"the design for rig {design_rig}"
    out = f"design: {design} ({why})"
    if net is not None:
        out += "; safety net: " + ("FELL BACK on " + ", ".join(
            f"{AXIS_NAMES[i]} {net['trips'][i]}x ({net['last_cause'][i]}, now {net['level'][i]})"
            for i in range(6) if net["trips"][i]) if net["fell_back"] else "never tripped")
    if "cmd_age_p50_periods" in stats:
        out += (f"; command age at the device p50 {stats['cmd_age_p50_periods']:.2f} / p99 "
                f"{stats['cmd_age_p99_periods']:.2f} / max {stats['cmd_age_max_periods']:.2f} periods")
    return out


class SampleTimedMaster(DeviceMaster):
    """A ``DeviceMaster`` that runs the law's velocity estimate on the device's sample times: when
    the next sample comes more than one period after the last (``Sample.t_device_s``: the host
    skipped STATEs after a stall, or STATEs were lost), the compensators differentiate over the time
    that passed (``ForceLaw.elapsed``) instead of taking it for one period (the velocity
    estimate jumped by the number of periods skipped). ``gaps`` counts such samples."""

    def __init__(self, device, **kw) -> None:
        super().__init__(device, **kw)
        self.law = None
        self.gaps = 0
        self.max_gap = 1
        """The longest interval between two samples the law saw [periods]."""
        self._t_prev = None

    def reset(self) -> None:
        self._t_prev = None
        self.gaps = 0
        self.max_gap = 1
        super().reset()

    def sense(self) -> bool:
        ok = super().sense()
        if ok:
            t = self.device.sample.t_device_s
            prev, self._t_prev = self._t_prev, t
            if prev is not None and self.law is not None:
                n = int(round((t - prev) / self.dt_s))
                if n > 1:
                    self.gaps += 1
                    self.max_gap = max(self.max_gap, n)
                    law = self.law
                    for i in law.axes:
                        law.elapsed(i, n)
        return ok


def device_law(device, params: BilateralParams, dt_s: float):
    """The force law of ``params`` on ``device`` (an open ``SafeDevice``), with the safety net
    (``params.net``) watching it against the host's effort limits."""
    return force_law(params, dt_s, motor_limit=[float(v) for v in device.limits.host_effort_limit])


def device_loop(device, params: BilateralParams, *, ttl_s: float | None = None, environment=None,
                slave_url: str | None = None) -> ControlLoop:
    """The spine with ``device`` (an open ``SafeDevice``) as master and a local slave.

    The safety net (``params.net``) watches the law against the host's effort limits; a realism
    model in ``params.rig`` (other than ideal) is put between the device and the law on top of the
    device's own (evidence runs: a device made worse on purpose)."""
    from haptic.rig import RigStage

    # The device's enable ramp runs before the law's first tick (as in the pulse runs): a law that
    # ran through it would wind its compensator up against motors that are not yet at full force.
    timed = master = SampleTimedMaster(device, ttl_s=ttl_s, ramp_in_on_reset=True)
    if slave_url is not None:
        # the slave in another process across UDP (haptic slave): its link going down e-stops the device
        from haptic.tele.udp import udp_slave

        slave, master = udp_slave(slave_url, params, "position-force", "scene", master.dt_s, master=master)
    else:
        slave = Slave.local(params, master.dt_s, environment=environment)
    limit = [float(v) for v in device.limits.host_effort_limit]
    rig = None if params.rig.ideal else RigStage(params.rig, master.dt_s, limit)
    law = device_law(device, params, master.dt_s)
    timed.law = law  # the law's velocity estimate on the device's sample times (SampleTimedMaster)
    return ControlLoop(master, law, slave=slave, rig=rig)


def device_metrics(rec: RunRecord) -> dict:
    """JSON-ready summary: per-axis max / p99 / RMS of |F_o|, slave tracking, motor peak."""
    n = rec.n_ticks
    f = rec.f_o
    ok = np.isfinite(f).all(axis=1) if n else np.zeros(0, bool)
    fa = np.abs(f[ok]) if ok.any() else np.zeros((1, 6))
    act = rec.f_act
    act = np.abs(act[np.isfinite(act).all(axis=1)]) if n else np.zeros((0, 6))
    err = np.abs(rec.x_s - rec.x_s_ref) if n else np.zeros((1, 6))
    err = err[np.isfinite(err).all(axis=1)] if n else err
    return {
        "mode": rec.info.get("mode"),
        "device": rec.info.get("url"),
        "n_ticks": n,
        "duration_s": n * rec.dt_s,
        "felt_max": fa.max(axis=0).tolist(),
        "felt_p99": np.percentile(fa, 99, axis=0).tolist(),
        "felt_rms": np.sqrt(np.mean(fa**2, axis=0)).tolist(),
        "motor_peak": (act.max(axis=0) if len(act) else np.zeros(6)).tolist(),
        "slave_tracking_error_max_m": err[:, :3].max(axis=0).tolist() if len(err) else [0.0] * 3,
        "slave_clamps": rec.slave_clamps,
        "invalid_samples": rec.invalid_samples,
        "final_written": rec.info.get("final_written", [0.0] * 6),
        "fault": rec.fault,
        "device_state": rec.info.get("device_state", ""),
        "wall_s": rec.wall_s,
    }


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
                         limits=None, max_force_rate_n_per_s: float | None = None,
                         on_progress=None, rig=None, design_rig=None, catch_interrupt: bool = False,
                         slave_url: str | None = None, rt_priority: int | None = None) -> RunRecord:
    """Open ``url``, run the bilateral loop in ``mode`` for ``duration_s``, close; return the record.

    Args:
        url: ``sim://`` (the hand options below apply) or ``udp://host:port`` (the hand is the
            device's: e.g. ``haptic device-emulator --operator spiral``).
        mode: ``"none"``, ``"pd"`` or ``"pd_sm"``.
        duration_s: run length [s] (> 0, finite).
        operator, spiral_freq_hz, start_delay_s, seed: the hand on a ``sim://`` device.
        limits: ``SafetyLimits`` (default: the backend's TTL, other limits default).
        max_force_rate_n_per_s: override of the safety layer's force-rate limit [N/s]; None: keep
            the limits' value.
        rig: a realism model put between the device and the law (``haptic.rig``; None: none).
        design_rig: the rig the design is made for (``haptic.design.design_for_rig``; a ``RigParams``
            or a preset name; None: :func:`device_design_rig`'s default, the design for
            :data:`FREE_RUNNING_DESIGN_RIG` on a free-running device, else the default design).
        catch_interrupt: Ctrl-C ends the run and returns the ticks that ran (``interrupted``)
            instead of raising (the device is disabled and closed either way).
        slave_url: ``udp://HOST:PORT`` of ``haptic slave`` (None: the slave in process); a slave
            link that goes down e-stops the device and ends the run with the link named in ``fault``.
        rt_priority: run the loop under ``SCHED_FIFO`` at this priority with the collector paused
            (``haptic.pacing.realtime_section``; None: normal priority, the collector running).
            ``info["rt_granted"]`` says whether it was granted.

    Returns:
        The ``RunRecord``; ``info`` holds ``mode``, ``url``, ``device_state``, ``device_stats``
        and ``final_written``; ``fault`` the latched fault in words ("" when none).

    Raises:
        ValueError: unknown mode, bad duration or URL.
        DeviceError: the device cannot be opened or gives no valid first sample.
    """
    if mode not in MODES:
        raise ValueError(f"unknown bilateral mode {mode!r}; choose one of {', '.join(MODES)}")
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be finite and > 0, got {duration_s!r}")
    from haptic.drivers.safety import SafeDevice, SafetyLimits

    backend = _backend(url, operator, spiral_freq_hz, start_delay_s, seed)
    if limits is None:
        ttl = getattr(backend, "ttl_s", None)
        limits = SafetyLimits(command_ttl_s=ttl) if ttl else SafetyLimits()
    if max_force_rate_n_per_s is not None:
        limits = limits.replace(max_force_rate_n_per_s=max_force_rate_n_per_s)  # validated there
    dev = SafeDevice(backend, limits)
    dev.open()
    if free_running(backend):
        # A free-running network device paces the loop (as in ``haptic run``): each tick consumes
        # the next STATE in order, so one tick is one device period, never a reused stale sample.
        backend.wait_for_new = True
    loop = None
    try:
        # the design: the one named, else the default for this device (known once it is open: lockstep or not)
        if design_rig is None:
            name, why = device_design_rig(backend, None)
            design_rig = name
        else:
            name, why = (design_rig if isinstance(design_rig, str) else design_rig.name), "--design-rig"
        params = device_params(mode, design_rig)
        if rig is not None:
            params = params.replace(rig=rig)
        loop = device_loop(dev, params) if slave_url is None else device_loop(dev, params, slave_url=slave_url)
        n = max(int(round(duration_s / loop.dt_s)), 1)
        from haptic.pacing import realtime_section

        with realtime_section(rt_priority, pause_gc=rt_priority is not None, who="haptic bilateral") as granted:
            rec = loop.run(n, on_progress=None if on_progress is None else (lambda k: on_progress(k, n)),
                           catch_interrupt=catch_interrupt)
        rec.info["rt_granted"] = granted
        st = dev.status()
        rec.info["sample_gaps"] = loop.master.gaps
        rec.info.update(mode=mode, url=url, device_state=st.state.value,
                        final_written=dev.last_written.tolist(), net=loop.law.net_summary(),
                        rig=params.rig.summary(), design_rig=name, design_why=why)
        if not rec.fault and st.cause:
            rec.fault = loop.master.fault_text()
        try:
            dev.disable()
        except Exception:  # noqa: BLE001 -- a dead device is already at zero and reported
            pass
        rec.info["device_stats"] = dev.stats()
        if slave_url is not None:
            rec.info["slave_link"] = loop.slave.link.stats()
        return rec
    finally:
        if slave_url is not None and loop is not None:
            loop.slave.close()
        dev.close()


# --------------------------------------------------------------------------------- CLI
def _print(rec: RunRecord, met: dict) -> None:
    print(f"{'axis':>6} {'max |F_o|':>11} {'p99':>9} {'RMS':>9} {'motor peak':>11}   [N; N m for roll/pitch/yaw]")
    for i, ax in enumerate(AXIS_NAMES):
        print(f"{ax:>6} {met['felt_max'][i]:11.4f} {met['felt_p99'][i]:9.4f} {met['felt_rms'][i]:9.4f} "
              f"{met['motor_peak'][i]:11.3f}")
    e = met["slave_tracking_error_max_m"]
    print(f"slave tracking error max [um] x/y/z: {e[0] * 1e6:.3f}/{e[1] * 1e6:.3f}/{e[2] * 1e6:.3f}, "
          f"slave clamps {met['slave_clamps']}, invalid samples {met['invalid_samples']}")
    stats = rec.info.get("device_stats", {})
    after = stats.get("state")
    state = (f"device {met['device_state']} through the last tick" +
             (f", then {after} by haptic on exit" if after and after != met["device_state"] else ""))
    print(f"{met['n_ticks']} ticks ({met['duration_s']:.3f} s) in {met['wall_s']:.2f} s wall; {state}"
          + (f"; {met['fault']}" if met["fault"] else ""))
    print(f"safety layer: slew-limited {stats.get('slew_ticks', 0)} of {stats.get('ticks', 0)} ticks, "
          f"clamped {stats.get('clamp_ticks', 0)}")
    if "cmd_age_p50_periods" in stats:
        print(f"command age at the device [periods]: p50 {stats['cmd_age_p50_periods']:.2f} / p99 "
              f"{stats['cmd_age_p99_periods']:.2f} / max {stats['cmd_age_max_periods']:.2f} (1: the in-process loop; "
              f"a rig's latency adds to it); host behind the device by up to {stats.get('backlog_max', 0)} STATEs, "
              f"{stats.get('superseded', 0)} commands superseded, {stats.get('backlog_dropped', 0)} STATEs skipped "
              f"({rec.info.get('sample_gaps', 0)} gaps the law differentiated over)")
    net = rec.info.get("net")
    if net is not None:
        if net["fell_back"]:
            print("safety net: FELL BACK on " + "; ".join(
                f"{AXIS_NAMES[i]} {net['trips'][i]}x ({net['last_cause'][i]}, now {net['level'][i]})"
                for i in range(6) if net["trips"][i]))
        else:
            print("safety net: never tripped")
    if "design_rig" in rec.info:
        print(device_summary_line(rec.info["design_rig"], rec.info["design_why"], None, {}))
    print("link/device stats():", json.dumps(stats, default=float))
    if "slave_link" in rec.info:
        print("slave link stats():", json.dumps(rec.info["slave_link"], default=float))


def _cmd(args: argparse.Namespace) -> int:
    from haptic.cliutil import check_output_file, record_params, run_config_record, write_json
    from haptic.drivers.types import DeviceError
    from haptic.rig import rig_from_args, rig_from_options

    if not args.duration_s <= MAX_DURATION_S:
        raise ValueError(f"--duration-s {args.duration_s!r}: must be in (0, {MAX_DURATION_S:g}] s (every tick is "
                         "kept in memory)")
    check_output_file("--json", args.json)
    check_output_file("--save", args.save)
    rig_from_args(args)  # checked before the device is opened
    if args.slave is not None:
        from haptic.tele.udp import parse_slave_url

        parse_slave_url(args.slave)
    try:
        from haptic.cliutil import Progress

        progress = Progress(max(1, int(round(args.duration_s / 4e-4))), "haptic bilateral: ticks",
                            quiet=getattr(args, "quiet", False))
        try:
            rec = run_bilateral_device(args.device, args.mode, args.duration_s, operator=args.operator,
                                       spiral_freq_hz=args.spiral_freq_hz, start_delay_s=args.start_delay_s,
                                       seed=args.operator_seed, max_force_rate_n_per_s=args.max_force_rate_n_per_s,
                                       on_progress=lambda k, n: progress.advance(k - progress.done),
                                       rig=rig_from_args(args),
                                       design_rig=None if args.design_rig is None else rig_from_options(args.design_rig),
                                       catch_interrupt=True,  # Ctrl-C: the ticks that ran are still reported
                                       slave_url=args.slave, rt_priority=args.rt_priority)
        finally:
            progress.close()
    except DeviceError as exc:
        print(f"haptic bilateral: error: {exc}", file=sys.stderr)
        return 2
    if rec.interrupted and rec.n_ticks == 0:
        print("haptic bilateral: interrupted before the first tick; nothing to write", file=sys.stderr)
        return 130
    met = device_metrics(rec)
    print(f"haptic bilateral: {args.device}, mode {args.mode}, {args.duration_s:g} s"
          + (f" (interrupted after {rec.n_ticks} ticks)" if rec.interrupted else ""))
    _print(rec, met)
    if args.rt_priority is not None:
        print(f"SCHED_FIFO priority {args.rt_priority}: {'granted' if rec.info.get('rt_granted') else 'refused'}")
    if args.json:
        cfg = run_config_record("bilateral", record_params(args))
        write_json(args.json, {"config": cfg, "metrics": met, "device": rec.info.get("device_stats", {}),
                               "net": rec.info.get("net"), "rig": rec.info.get("rig"), "design_rig": rec.info.get("design_rig"),
                               "interrupted": rec.interrupted})
    if args.save:
        from haptic.recording import save_run

        save_run(args.save, {name: rec.signal(name)[:, :3] for name in ("x_m", "f_o", "f_act", "x_s", "x_s_ref")},
                 rec.t_s, params={"command": "bilateral", "device": args.device, "mode": args.mode}
                 | ({"interrupted": f"after {rec.n_ticks} ticks"} if rec.interrupted else {}))
        print(f"wrote {args.save}")
    if rec.interrupted:
        print(f"haptic: interrupted after {rec.n_ticks} ticks ({rec.n_ticks * rec.dt_s:.3f} s); what ran was reported"
              + (" and written" if args.json or args.save else ""), file=sys.stderr)
        return 130
    if rec.fault:
        what = "a slave link fault" if rec.fault.startswith("slave link") else "a device fault"
        print(f"haptic bilateral: the run ended on {what}: {rec.fault}", file=sys.stderr)
        return 1
    return 0


def register(subparsers) -> None:
    """Add ``haptic bilateral`` to the sub-commands."""
    from haptic.cliutil import (
        ArgumentDefaultsRawFormatter,
        add_config_option,
        add_json_option,
        help_text,
        nonnegative_float,
        positive_float,
        rt_priority,
    )

    p = subparsers.add_parser("bilateral", help="run the bilateral loop with the master behind a device driver",
                              description=help_text(__doc__), formatter_class=ArgumentDefaultsRawFormatter)
    p.add_argument("--device", default="sim://",
                   help="sim:// (in-process, the hand options below apply) or udp://host:port "
                        "(e.g. haptic device-emulator --lockstep --operator spiral)")
    p.add_argument("--slave", default=None, metavar="udp://HOST:PORT",
                   help="the slave in another process across UDP (haptic slave; options ?key_file=PATH&ttl_ms=N); "
                        "default: in process")
    p.add_argument("--mode", choices=MODES, default="pd_sm", help="master force control")
    p.add_argument("--duration-s", type=positive_float, default=5.0, help=f"run length [s], at most {MAX_DURATION_S:g}")
    p.add_argument("--operator", choices=["none", "spiral", "freehand"], default="spiral",
                   help="hand on a sim:// device; a udp:// device brings its own")
    p.add_argument("--spiral-freq-hz", type=positive_float, default=1.2, help="sim:// hand: spiral frequency [Hz]")
    p.add_argument("--start-delay-s", type=nonnegative_float, default=1.0, help="sim:// hand: rest before the spiral [s]")
    p.add_argument("--operator-seed", type=int, default=0, help="sim:// hand: freehand seed")
    p.add_argument("--max-force-rate-n-per-s", type=positive_float, default=None, metavar="N_PER_S",
                   help="safety layer's force-rate limit [N/s] (default 1e4; see above)")
    add_json_option(p, "the metrics and link stats")
    add_config_option(p, "bilateral")
    p.add_argument("--save", default=None, metavar="FILE.rrd", help="record the run to a rerun file")
    from haptic.rig import add_rig_arguments

    add_rig_arguments(p, design_rig=f"{FREE_RUNNING_DESIGN_RIG}'s on a free-running device (udp:// without "
                                    "--lockstep: its commands act 1-4+ periods late, where the ideal loop's design "
                                    "falls back), the default design (ideal loop) on a lockstep one")
    p.add_argument("--rt-priority", type=rt_priority, default=None, metavar="N",
                   help="run the loop under SCHED_FIFO priority N with the garbage collector paused, as a "
                        "real-time host would (Linux, root/CAP_SYS_NICE; default off)")
    p.add_argument("--quiet", action="store_true", help="no progress line on standard error")
    p.set_defaults(func=_cmd)
