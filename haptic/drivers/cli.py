"""``haptic device-emulator`` and ``haptic run``: a simulated device on the wire, and a run over any device.

``haptic device-emulator`` serves the MuJoCo master over UDP (docs/protocol.md) as if it were
hardware; it binds 127.0.0.1 unless ``--host`` says otherwise.

``haptic run`` drives a device (``--device URL``, default the in-process simulator) with the
paper's loop on one axis -- square F_in pulses into the reference model, the sliding-mode
compensator producing F_sys (Fig. 7) -- through the safety layer, either paced in real time
(``--realtime``: prints achieved rate, deadline misses and jitter) or in lockstep (default:
deterministic, as fast as the CPU allows).
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np

__all__ = ["register"]


def _faults(args):
    from haptic.drivers.faults import LinkFaults

    loss = args.inject_loss / 100.0
    if not 0.0 <= loss <= 1.0:
        raise ValueError(f"--inject-loss must be a percentage in 0..100, got {args.inject_loss!r}")
    if not (math.isfinite(args.inject_delay_ms) and args.inject_delay_ms >= 0):
        raise ValueError(f"--inject-delay-ms must be >= 0, got {args.inject_delay_ms!r}")
    return LinkFaults(loss=loss, delay_s=args.inject_delay_ms * 1e-3, seed=args.seed)


def _add_fault_flags(p) -> None:
    from haptic.cliutil import finite_float, nonnegative_float

    p.add_argument("--inject-loss", type=finite_float, default=0.0, metavar="PCT",
                   help="drop this percentage of outgoing datagrams (fault injection)")
    p.add_argument("--inject-delay-ms", type=nonnegative_float, default=0.0, metavar="MS",
                   help="delay every outgoing datagram by this much (fault injection)")
    p.add_argument("--seed", type=int, default=0, help="fault-injection RNG seed")


def _save_rrd(path: str, signals: dict, times_s: np.ndarray, params: dict) -> None:
    from haptic.recording import save_run

    save_run(path, signals, times_s, params=params)
    print(f"wrote {path}")


#: ``haptic run --rate-hz`` range [Hz]: what a device may declare in INFO (``protocol.INFO_BOUNDS``).
RATE_HZ_RANGE: tuple[float, float] = (100.0, 20_000.0)


# --------------------------------------------------------------------------------- device-emulator
def _emulator(args) -> int:
    from haptic.drivers.emulator import DeviceEmulator
    from haptic.drivers.replay import SessionRecorder

    from haptic.drivers.emulator import is_loopback
    from haptic.drivers.protocol import load_key

    from haptic.cliutil import check_output_file

    check_output_file("--save", args.save)
    if args.duration_s is not None and not (math.isfinite(args.duration_s) and args.duration_s > 0):
        raise ValueError(f"--duration-s must be finite and > 0, got {args.duration_s!r}")
    key = None
    if args.key_file:
        try:
            key = load_key(args.key_file)
        except (OSError, ValueError) as exc:
            print(f"haptic device-emulator: error: --key-file: {exc}", file=sys.stderr)
            return 2
    if not is_loopback(args.host):
        if key is None:
            # a device that pushes on a hand must not take commands from anyone on the network
            print(f"haptic device-emulator: error: refusing to serve on {args.host} (beyond loopback) without "
                  "--key-file: every datagram must carry an HMAC with a shared key", file=sys.stderr)
            return 2
        print(f"haptic device-emulator: serving on {args.host}, reachable from other hosts; every datagram is "
              "authenticated with the shared key", file=sys.stderr)
    from haptic.drivers.sim import SimBackend
    from haptic.operator import rig_operator

    # The hand on the rig lives in the device's world: its grip wrench is what the F/T sensor reports.
    hand = rig_operator(args.operator, spiral_freq_hz=args.spiral_freq_hz, start_delay_s=args.start_delay_s,
                        seed=args.operator_seed)
    em = DeviceEmulator(host=args.host, port=args.port, friction=args.friction, lockstep=args.lockstep,
                        faults=_faults(args), batch_ticks=args.batch_ticks, rt_priority=args.rt_priority,
                        spin_s=args.spin_ms * 1e-3, backend=SimBackend(friction=args.friction, operator=hand),
                        key=key)
    try:
        port = em.bind()
    except OSError as exc:
        print(f"haptic device-emulator: error: cannot bind udp://{args.host}:{args.port}: {exc}", file=sys.stderr)
        return 2
    # SIGTERM (and SIGINT where a background shell ignores it) ends the session cleanly: zero
    # effort, statistics printed, recording saved.
    import signal

    def _terminate(signum, frame):
        em.request_stop()

    signal.signal(signal.SIGTERM, _terminate)
    rec = None
    if args.save:
        rec = SessionRecorder(em.backend.spec)
        em.on_tick = lambda s: rec.append(s, s.wrench_applied)
    mode = "lockstep (one period per COMMAND)" if args.lockstep else f"real time, {em.backend.spec.nominal_rate_hz:g} Hz"
    print(f"haptic device-emulator: serving the MuJoCo master on udp://{em.host}:{port} ({mode}); Ctrl-C stops",
          flush=True)
    if hand is not None:
        print(f"  operator on the grip: {args.operator} at {args.spiral_freq_hz:g} Hz after {args.start_delay_s:g} s at "
              f"rest ({hand.traj.duration_s:.2f} s in all; RESET restarts it)")
    if em.faults.active:
        print(f"  injecting: loss {100 * em.faults.loss:g} %, delay {em.faults.delay_s * 1e3:g} ms on outgoing STATE")
    stats = em.serve(args.duration_s)
    em.stop()
    if stats is not None:
        print(stats.format())
    print("emulator statistics:", json.dumps(em.stats()))
    if rec is not None and rec.n:
        d = rec.arrays()
        t = d["t_device_s"] - d["t_device_s"][0]
        _save_rrd(args.save, {"x_m": d["joint_pos"], "v": d["joint_vel"],
                              "f_sys": d["wrench_applied"]}, t,
                  {"command": "device-emulator", "friction": args.friction, "lockstep": args.lockstep})
    return 0


# --------------------------------------------------------------------------------- run
def _steady_velocity(rec, period_s: float) -> tuple[float, float]:
    """(measured, reference) mean of v sign(F_in) over the last 40 % of each half-period after the first period."""
    n = rec.n_ticks
    if n == 0:
        return math.nan, math.nan
    t = rec.t_s
    v, vr, fin = rec.v[:, 0], rec.v_hat[:, 0], rec.f_in[:, 0]
    half = 0.5 * period_s
    m = (t >= period_s) & ((t % half) / half >= 0.6) & np.isfinite(v) & np.isfinite(vr)
    if not m.any():
        return math.nan, math.nan
    sg = np.sign(fin[m])
    return float(np.mean(v[m] * sg)), float(np.mean(vr[m] * sg))


def _run(args) -> int:
    from haptic.drivers.types import DeviceError

    try:
        return _run_device(args)
    except DeviceError as exc:  # typed and loud, but a message, not a traceback
        print(f"haptic run: error: {exc}", file=sys.stderr)
        return 2


def _run_device(args) -> int:
    """``haptic run``: the spine in its pulse configuration (``pulse_loop``) on a device."""
    from haptic.drivers.types import DeviceError
    from haptic.drivers.replay import SessionRecorder
    from haptic.drivers.safety import SafeDevice, SafetyLimits
    from haptic.drivers.url import backend_from_url
    from haptic.loop import DeviceMaster, RunRecord
    from haptic.pacing import RealtimeLoop, run_lockstep
    from haptic.params import AXIS_NAMES, COMPENSATOR_PRESETS, REFERENCE_AXES
    from haptic.pulse import pulse_loop

    from haptic.cliutil import check_output_file, record_params, run_config_record, write_json

    for opt in ("json", "save", "record"):
        check_output_file(f"--{opt}", getattr(args, opt))
    if not (math.isfinite(args.duration_s) and args.duration_s > 0):
        raise ValueError(f"--duration-s must be > 0, got {args.duration_s!r}")
    if args.axis not in AXIS_NAMES:
        raise ValueError(f"--axis must be one of {', '.join(AXIS_NAMES)}, got {args.axis!r}")
    if not (math.isfinite(args.amplitude_n) and args.amplitude_n > 0):
        raise ValueError(f"--amplitude-n must be finite and > 0, got {args.amplitude_n!r}")
    if not (math.isfinite(args.period_s) and args.period_s > 0):
        raise ValueError(f"--period-s must be finite and > 0, got {args.period_s!r}")
    lo, hi = RATE_HZ_RANGE
    if args.rate_hz is not None and not (math.isfinite(args.rate_hz) and lo <= args.rate_hz <= hi):
        raise ValueError(f"--rate-hz must be in {lo:g}..{hi:g} Hz, got {args.rate_hz!r}")
    url = args.device
    if url.startswith("sim://") and args.realtime and "realtime=" not in url:
        url += ("&" if "?" in url else "?") + "realtime=1"
    faults = _faults(args)
    backend = backend_from_url(url, faults=faults if faults.active else None)
    ttl = getattr(backend, "ttl_s", None)
    limits = SafetyLimits(command_ttl_s=ttl) if ttl else SafetyLimits()
    dev = SafeDevice(backend, limits)
    dev.open()
    device_paced = hasattr(backend, "wait_for_new") and not getattr(backend, "lockstep", False)
    if device_paced:
        # A free-running network device paces the loop: each tick consumes the next STATE in order
        # (blocking until it arrives), so the host never reuses one stale position for several ticks.
        backend.wait_for_new = True
    comp = None if args.compensator == "none" else COMPENSATOR_PRESETS[args.compensator]
    rate = args.rate_hz or dev.spec.nominal_rate_hz
    n_ticks = int(round(args.duration_s * rate))
    axis = AXIS_NAMES.index(args.axis)
    # The pulse experiment: F_in is the square wave alone (the F/T sensor is not read).
    master = DeviceMaster(dev, use_sensor=False, name=url)
    loop = pulse_loop(master, args.amplitude_n, compensator=comp, reference=REFERENCE_AXES[axis],
                      period_s=args.period_s, axis=axis)
    recorder = SessionRecorder(dev.spec, capacity=n_ticks + 16) if args.record else None
    print(f"haptic run: {url} ({dev.spec.name}, {'real time' if args.realtime else 'lockstep'}), "
          f"{args.duration_s:g} s at {rate:g} Hz, F_in +/-{args.amplitude_n:g} {'N' if axis < 3 else 'N m'} on "
          f"{args.axis}, compensator {args.compensator}", flush=True)
    stopper: list = []
    stats = None
    loop_tick = loop.tick
    from haptic.cliutil import Progress

    progress = Progress(n_ticks, "haptic run: ticks", quiet=getattr(args, "quiet", False))

    def tick() -> None:
        loop_tick()
        if recorder is not None:
            recorder.append(dev.sample, dev.applied)
        if master.faulted and stopper:
            stopper[0]()
        if loop.k % 2500 == 0:
            progress.advance(loop.k - progress.done)

    try:
        try:
            loop.reset()
        except DeviceError:
            if not master.faulted:
                raise
            # the device faulted while it was sent home (e.g. its STATEs lag): a run that ended on a
            # device fault, before its first tick
            stats = None
        loop.record = RunRecord.allocate(n_ticks, loop.dt_s, (axis,))
        if master.faulted:
            pass  # faulted at start: nothing to run
        elif args.realtime:
            rt = RealtimeLoop(tick, rate, batch_ticks=args.batch_ticks, spin_s=args.spin_ms * 1e-3,
                              rt_priority=args.rt_priority, paced=not device_paced)
            stopper.append(rt.stop)
            if device_paced:
                print("  paced by the device's STATE stream: deadlines below are measured from the first sample and "
                      "include the device's own stalls; the device reports its loop statistics itself")
            stats = rt.run(n_ticks=n_ticks)
            if args.rt_priority is not None:
                print(f"SCHED_FIFO priority {args.rt_priority}: {'granted' if rt.rt_applied else 'refused'}")
        else:
            stats = run_lockstep(tick, n_ticks, rate_hz=rate, should_stop=lambda: master.faulted)
    finally:
        progress.close()
        rec = loop.record if loop.record is not None else RunRecord.allocate(0, loop.dt_s, (axis,))
        loop.record = None
        fault = master.fault_text() if master.faulted else ""
        status = dev.status()
        dstats = dev.stats()
        dev.close()
    if stats is None:
        stats = run_lockstep(lambda: None, 0, rate_hz=rate)  # no tick ran: empty statistics
    print(stats.format())
    v, vr = _steady_velocity(rec, args.period_s)
    ideal = args.amplitude_n * REFERENCE_AXES[axis].dc_gain_m_per_s_per_n
    unit = "m/s" if axis < 3 else "rad/s"
    if v == v:
        print(f"steady velocity {v:.5g} {unit} (reference {vr:.5g} {unit}, ideal {ideal:.5g})")
    else:
        print(f"steady velocity: n/a (the run ended before the second pulse period; ideal {ideal:.5g} {unit})")
    print(f"device: state {status.state.value}, link {status.link.value}" + (f"; {fault}" if fault else ""))
    print("device statistics:", json.dumps(dstats, default=float))
    if args.record:
        p = recorder.save(args.record)
        print(f"wrote {p} (replay with --device replay://{p})")
    if args.json:
        write_json(args.json, {"config": run_config_record("run", record_params(args)), "loop": stats.as_dict(),
                               "device": dstats, "steady_velocity_m_per_s": v,
                               "reference_velocity_m_per_s": vr, "fault": fault})
    if args.save:
        _save_rrd(args.save, {"f_in": rec.f_in[:, 0], "f_sys": rec.f_sys[:, 0], "x_m": rec.x_m[:, 0],
                              "v": rec.v[:, 0], "v_hat": rec.v_hat[:, 0]}, rec.t_s,
                  {"command": "run", "device": url, "realtime": args.realtime, "compensator": args.compensator})
    if fault:
        print(f"haptic run: the run ended on a device fault after {rec.n_ticks} ticks: {fault}", file=sys.stderr)
        return 1
    return 0


EMULATOR_DESCRIPTION = """Serve the MuJoCo master over UDP (docs/protocol.md) as if it were hardware.

It binds 127.0.0.1 unless --host says otherwise (beyond loopback it needs --key-file: every
datagram then carries an HMAC). --lockstep steps one control period per COMMAND (deterministic);
without it the device free-runs at 2.5 kHz. --operator puts a simulated hand on the grip.

Example:  haptic device-emulator --lockstep --operator spiral   then   haptic bilateral --device udp://127.0.0.1:7700
"""

RUN_DESCRIPTION = """Drive a device with the paper's loop on one axis.

Square F_in pulses into the reference model, the sliding-mode compensator producing F_sys
(Fig. 7), through the safety layer; --device URL (default the in-process simulator), either paced
in real time (--realtime: prints the achieved rate, deadline misses and jitter) or in lockstep
(default: deterministic, as fast as the CPU allows). Exits 1 when the run ends on a device fault.
"""


def register(sub) -> None:
    """Add ``device-emulator`` and ``run`` to the ``haptic`` sub-commands."""
    from haptic.cliutil import (
        ArgumentDefaultsRawFormatter,
        add_config_option,
        add_json_option,
        nonnegative_float,
        port,
        positive_float,
        positive_int,
        rt_priority,
        spin_ms,
    )

    p = sub.add_parser("device-emulator", help="serve the MuJoCo master over UDP as if it were hardware",
                       description=EMULATOR_DESCRIPTION, formatter_class=ArgumentDefaultsRawFormatter)
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1; anything else exposes the device to the network)")
    p.add_argument("--port", type=port, default=7700, help="UDP port, 0..65535 (default 7700; 0 picks a free one)")
    p.add_argument("--lockstep", action="store_true",
                   help="step one control period per COMMAND (deterministic) instead of free-running")
    p.add_argument("--friction", choices=["stiction", "smooth", "none"], default="stiction", help="friction law")
    p.add_argument("--duration-s", type=positive_float, default=None, help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--batch-ticks", type=positive_int, default=4, help="real-time loop batch size")
    p.add_argument("--rt-priority", type=rt_priority, default=None, metavar="N",
                   help="serve under SCHED_FIFO priority N (Linux, root/CAP_SYS_NICE; default off)")
    p.add_argument("--save", default=None, metavar="FILE.rrd", help="record the served session to a rerun file")
    p.add_argument("--spin-ms", type=nonnegative_float, default=1.0,
                   help="spin instead of sleeping for the last MS of a wait")
    p.add_argument("--operator", choices=["none", "spiral", "freehand"], default="none",
                   help="a simulated hand on the grip drawing the Table 1 spiral (default none: a free handle)")
    p.add_argument("--spiral-freq-hz", type=positive_float, default=1.2, help="operator spiral frequency [Hz] (default 1.2)")
    p.add_argument("--start-delay-s", type=nonnegative_float, default=1.0,
                   help="the operator holds the grip at home this long before the spiral [s] (default 1)")
    p.add_argument("--operator-seed", type=int, default=0, help="freehand spiral seed (default 0)")
    p.add_argument("--key-file", default=None, metavar="PATH",
                   help="shared key (>= 16 bytes) for HMAC on every datagram; required with a --host beyond "
                        "loopback (clients open udp://HOST:PORT?key_file=PATH)")
    _add_fault_flags(p)
    p.set_defaults(func=_emulator)

    r = sub.add_parser("run", help="run the compensated pulse loop on a device (real time or lockstep)",
                       description=RUN_DESCRIPTION, formatter_class=ArgumentDefaultsRawFormatter)
    r.add_argument("--device", default="sim://", help="sim:// (default), udp://host:port or replay://FILE.npz")
    mode = r.add_mutually_exclusive_group()
    mode.add_argument("--realtime", action="store_true", help="pace against the wall clock and print timing stats")
    mode.add_argument("--lockstep", action="store_true", help="run as fast as possible, deterministic (default)")
    r.add_argument("--duration-s", type=positive_float, default=10.0, help="run length [s] (default 10)")
    r.add_argument("--rate-hz", type=positive_float, default=None,
                   help="servo rate, 100..20000 Hz (default: the device's, 2500 Hz)")
    r.add_argument("--batch-ticks", type=positive_int, default=8, help="ticks per real-time batch (default 8 = 3.2 ms)")
    r.add_argument("--spin-ms", type=spin_ms, default="all",
                   help="busy-wait the last MS of each wait instead of sleeping; 'all' (default) never sleeps: one "
                        "core stays busy and the first tick of a batch does not run cold (haptic.pacing)")
    r.add_argument("--rt-priority", type=rt_priority, default=None, metavar="N",
                   help="run the servo loop under SCHED_FIFO priority N (Linux, root/CAP_SYS_NICE; default off)")
    r.add_argument("--axis", default="x", help="axis the pulses drive: x, y, z, roll, pitch or yaw (default x)")
    r.add_argument("--amplitude-n", type=positive_float, default=0.1, help="F_in pulse amplitude [N] (default 0.1)")
    r.add_argument("--period-s", type=positive_float, default=2.0, help="pulse period [s] (default 2)")
    r.add_argument("--compensator", choices=["robust", "paper", "none"], default="robust",
                   help="sliding-mode preset (default robust: MuJoCo's true stiction)")
    r.add_argument("--record", default=None, metavar="FILE.npz", help="record the session for replay://")
    add_json_option(r, "loop and device statistics")
    add_config_option(r, "run")
    r.add_argument("--save", default=None, metavar="FILE.rrd", help="record the run to a rerun file")
    _add_fault_flags(r)
    r.add_argument("--quiet", action="store_true", help="no progress line on standard error")
    r.set_defaults(func=_run)
