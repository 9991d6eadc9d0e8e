"""``haptic contact``: transparency in contact (stiff wall, soft sample), docs/models.md.

The operator pushes the slave into the environment through the bilateral loop, palpates, holds
and retracts (intent: approach by minimum-jerk in 3 s to ``depth`` past the contact point, palpate
+-1 cm at 1 Hz for 2 s, hold 1 s, retract in 2 s). For each configuration ("none", "pd",
"pd_sm") and environment ("wall": k = 1e4 N/m at 30 um on x with alpha_f = 1e3; "sample":
k = 100 N/m at -20 um on z with alpha_f = 1e5; alpha_p = 1e-4) it reports

* felt stiffness: least-squares slope of F_o against x_m over the contact samples, against the
  ideal ``alpha_f alpha_p k_env`` (1 kN/m in both cases);
* slave position-tracking error ``e_x = x_s - alpha_p x_m`` (RMS, max);
* force-tracking error ``e_f = F_o - alpha_f F_r`` in contact (RMS, and relative to the RMS of
  alpha_f F_r);
* limit cycles: the peak-to-peak of F_o over the last 0.5 s of the hold (intent constant); the loop
  is called free of limit cycles when it is below 0.1 N + 5 % of the mean contact force.

With ``--delay-ms``, ``--loss`` (and ``--jitter-ms``, ``--delay-variation-ms``, ``--duplicate``,
``--channel-seed``, ``--architecture``) the slave runs on its own scene behind an in-process channel
and a second table gives the channel's energy, the drift and the net's level (docs/teleoperation.md).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from haptic.bilateral import BilateralLoop, SlaveEnvironment
from haptic.experiments.table1 import CONFIGS, default_params
from haptic.operator import Trajectory
from haptic.params import CONTROL_PERIOD_S
from haptic.scaling import AxisScaling, BilateralScaling, LinearScale

__all__ = ["ENVIRONMENTS", "contact_trajectory", "run_contact", "register"]

#: environment -> (axis index, sign of the push, force scale alpha_f)
ENVIRONMENTS: dict[str, tuple[int, float, float]] = {"wall": (0, 1.0, 1.0e3), "sample": (2, -1.0, 1.0e5)}
ALPHA_P = 1.0e-4


def contact_trajectory(axis: int, contact_m: float, depth_m: float = 0.03, dt_s: float = CONTROL_PERIOD_S,
                       *, approach_s: float = 3.0, palpate_s: float = 2.0, hold_s: float = 1.0,
                       retract_s: float = 2.0) -> tuple[Trajectory, dict]:
    """Intent along one axis: approach to ``contact_m + depth_m`` (signed), palpate, hold, retract.

    Returns the trajectory and the sample indices of the phases (``hold_start``, ``hold_end``).
    """
    sign = math.copysign(1.0, contact_m)
    target = contact_m + sign * depth_m
    t_total = approach_s + palpate_s + hold_s + retract_s
    n = int(round(t_total / dt_s)) + 1
    t = np.arange(n) * dt_s

    def minjerk(u):
        u = np.clip(u, 0.0, 1.0)
        return u**3 * (10 - 15 * u + 6 * u * u)

    x = target * minjerk(t / approach_s)
    pal = (t >= approach_s) & (t < approach_s + palpate_s)
    x[pal] = target + sign * 0.01 * np.sin(2 * math.pi * 1.0 * (t[pal] - approach_s))
    hold = (t >= approach_s + palpate_s) & (t < approach_s + palpate_s + hold_s)
    x[hold] = target
    t_r = approach_s + palpate_s + hold_s
    ret = t >= t_r
    x[ret] = target * (1.0 - minjerk((t[ret] - t_r) / retract_s))
    pos = np.zeros((n, 6))
    pos[:, axis] = x
    phases = {"hold_start": int((approach_s + palpate_s) / dt_s), "hold_end": int(t_r / dt_s)}
    return Trajectory.from_positions(pos, dt_s).check_reachable(), phases


def _scaling(alpha_f: float) -> BilateralScaling:
    return BilateralScaling(
        position=AxisScaling(translation=LinearScale(gain=ALPHA_P), rotation=LinearScale(gain=4.0e-3)),
        force=AxisScaling(translation=LinearScale(gain=alpha_f), rotation=LinearScale(gain=alpha_f)),
    )


def run_contact(mode: str, env: str, *, depth_m: float = 0.03, params=None, on_log=None, rig=None,
                design_rig=None, architecture: str | None = None, channel=None,
                arch_params: dict | None = None, slave_url: str | None = None) -> dict:
    """One configuration against one environment; return the metrics (module docstring).

    ``params`` (a ``BilateralParams``, default ``default_params(mode)``) gives the gains; the
    environment's force scaling replaces its scaling. ``on_log(log)`` (optional) gets the run's
    full-rate log (``haptic contact --export``). ``rig`` (``haptic.rig.RigParams``) puts the realism
    model between physics and law; ``design_rig`` makes the design for a rig (default: ``rig``).
    ``architecture`` (``controllers.teleop.ARCHITECTURES``) with ``channel`` (a (down, up) pair of
    ``haptic.tele.channel.ChannelParams``) puts the slave on its own scene across that channel;
    both None: the slave inside the master's scene, as the paper's loop. ``channel`` alone gets
    ``controllers.teleop.DEFAULT_ARCHITECTURE``; ``arch_params`` (default: the architecture's
    ``design`` for the channel's round trip and the environment's ``alpha_f alpha_p k_env``) go to
    both ports. A tele run adds the ``tele`` entry to the metrics (``_tele_metrics``). ``slave_url``
    (``udp://HOST:PORT``, ``haptic slave``) puts the slave in another process across UDP instead
    (its fault options are the channel, and the design is made for the round trip it declares;
    ``haptic.tele.udp``); a slave link that goes down ends the run at zero force with
    ``haptic.tele.link.LinkDown``. A UDP run has no in-process station to trace, so it has no
    ``tele`` entry.
    """
    if env not in ENVIRONMENTS:
        raise ValueError(f"unknown environment {env!r}; choose one of {', '.join(ENVIRONMENTS)}")
    from haptic.metrics import high_frequency_rms as _hf_rms

    axis, sign, alpha_f = ENVIRONMENTS[env]
    if params is None and design_rig is not None and not design_rig.ideal:
        from haptic.bilateral import BilateralParams
        from haptic.design import design_for_rig

        params = BilateralParams.from_design(mode, design_for_rig(design_rig))
    base = default_params(mode) if params is None else params.replace(mode=mode)
    if rig is not None:
        base = base.replace(rig=rig)
    params = base.replace(scaling=_scaling(alpha_f))
    from haptic.assets import load_model

    e = SlaveEnvironment.from_model(load_model("scene.xml"))
    contact_slave = e.wall_pos_x_m if env == "wall" else e.sample_surface_z_m
    k_env = e.wall_stiffness_n_per_m if env == "wall" else e.sample_stiffness_n_per_m
    contact_m = contact_slave / ALPHA_P
    traj, ph = contact_trajectory(axis, contact_m, depth_m)
    tele = sim = link = trace = None
    arch = ap = None
    k_ideal = alpha_f * ALPHA_P * k_env
    if slave_url is not None:
        from controllers.teleop import DEFAULT_ARCHITECTURE
        from controllers.teleop import design as arch_design
        from haptic.tele.udp import udp_slave

        if channel is not None:
            raise ValueError("a slave across UDP brings its own channel (haptic slave --delay-ms ...): pass no channel")
        arch = architecture or DEFAULT_ARCHITECTURE
        ap = (lambda rt: arch_design(arch, rt, k_ideal)) if arch_params is None else dict(arch_params)
        tele, sim = udp_slave(slave_url, params, arch, env, CONTROL_PERIOD_S, arch_params=ap)
    elif architecture is not None or channel is not None:
        from controllers.teleop import DEFAULT_ARCHITECTURE
        from controllers.teleop import design as arch_design
        from haptic.tele.link import InProcessLink, SlaveStation, TeleSlave

        down, up = channel if channel is not None else (None, None)
        arch = architecture or DEFAULT_ARCHITECTURE
        rt = (down.delay_s if down is not None else 0.0) + (up.delay_s if up is not None else 0.0)
        ap = arch_design(arch, rt, k_ideal) if arch_params is None else dict(arch_params)
        station = SlaveStation(params, arch, CONTROL_PERIOD_S, environment=e, arch_params=ap)
        link = InProcessLink(station, down, up)
        tele = TeleSlave(arch, link, CONTROL_PERIOD_S, arch_params=ap)
        trace = _TeleTrace(traj.n_steps, station, tele)
        tele.on_advance = trace.sample
    try:
        loop = BilateralLoop(params, traj, environment=e, slave=tele, sim=sim)
        try:
            log = loop.run()
        except FloatingPointError:
            if trace is None:
                raise
            return _diverged(mode, env, k_env, alpha_f, k_ideal, arch, ap, link, trace)
    finally:
        if tele is not None:
            tele.close()
    if on_log is not None:
        on_log(log)
    if log.fault:
        from haptic.tele.link import LinkDown

        raise LinkDown(log.fault)
    xm = log.x_m[:, axis]
    fo = log.f_o[:, axis]
    fr_scaled = alpha_f * log.f_r[:, axis]
    pen = sign * (log.x_s[:, axis] - contact_slave)
    inside = pen > 1e-9
    if inside.sum() > 10:
        A = np.vstack([xm[inside], np.ones(inside.sum())]).T
        k_felt = float(np.linalg.lstsq(A, fo[inside], rcond=None)[0][0])
        ef = fo[inside] - fr_scaled[inside]
        ef_rms = float(np.sqrt(np.mean(ef**2)))
        ref_rms = float(np.sqrt(np.mean(fr_scaled[inside] ** 2)))
    else:
        k_felt, ef_rms, ref_rms = 0.0, math.nan, 0.0
    ex = log.x_s[:, :3] - ALPHA_P * log.x_m[:, :3]
    he = ph["hold_end"]
    tail = fo[he - int(0.5 / CONTROL_PERIOD_S) : he]
    p2p = float(np.ptp(tail))
    mean_contact = float(np.mean(np.abs(tail)))
    out = {
        "mode": mode,
        "environment": env,
        "k_env_n_per_m": k_env,
        "alpha_f": alpha_f,
        "alpha_p": ALPHA_P,
        "k_felt_n_per_m": k_felt,
        "k_ideal_n_per_m": k_ideal,
        "slave_tracking_rms_m": float(np.sqrt(np.mean(np.sum(ex**2, axis=1)))),
        "slave_tracking_max_m": float(np.abs(ex).max()),
        "force_error_rms_n": ef_rms,
        "force_error_rel": ef_rms / ref_rms if ref_rms > 0 else math.nan,
        "max_operator_force_n": float(np.abs(fo).max()),
        "max_slave_force_n": float(np.abs(log.f_r[:, axis]).max()),
        "hold_force_p2p_n": p2p,
        "limit_cycle_free": bool(p2p < 0.1 + 0.05 * mean_contact),
        "contact_fraction": float(inside.mean()),
        # the safety net's highest level on the push axis (0 compensator, 1 PD, 2 motors off): a trip
        # is the loop's own oscillation, saturation or energy (controllers.passivity)
        "net_level_max": int(np.max(log.flags[:, axis]) // 16),
        "slave_clamps": log.slave_clamps,
        "force_clamps": log.force_clamps,
        # Chatter (haptic.metrics): RMS above 50 Hz per axis (AXIS_NAMES order) of the felt and motor force.
        "chatter_felt_rms_n": _hf_rms(log.f_o, log.dt_s).tolist(),
        "chatter_motor_rms_n": _hf_rms(log.f_act, log.dt_s).tolist(),
    }
    if trace is not None:
        out["tele"] = _tele_metrics(arch, ap, link, trace, log, axis, sign, alpha_f, contact_slave, ph)
    return out


class _TeleTrace:
    """Per tick of an in-process tele run, on the slave's own time base (the station's state after
    its period, i.e. at the start of the next tick) and the two ports' energy observers."""

    def __init__(self, n: int, station, tele) -> None:
        self.station, self.tele = station, tele
        self.x_s = np.zeros((n + 1, 6))
        self.f_r = np.zeros((n + 1, 6))
        self.channel_energy = np.zeros(n + 1)
        self.n = 0

    def sample(self, k: int) -> None:
        if k + 1 >= len(self.x_s):
            return
        s = self.station.slave
        self.x_s[k + 1] = s.pos_l
        self.f_r[k + 1] = s.f_r_l
        self.channel_energy[k + 1] = _channel_energy(self.tele.port, self.station.port)
        self.n = k + 2


def _channel_energy(mp, sp) -> float:
    """Energy the channel generated so far: out minus in over both ports and all axes [J]."""
    return float(mp.e_out.sum() + sp.e_out.sum() - mp.e_in.sum() - sp.e_in.sum())


#: Energy the channel may "generate" and still count as passive, beyond the architecture's declared
#: initial storage (``energy_tol_j`` per port and axis: 12 of them): the observers' arithmetic is exact
#: (each port's controller acts on exactly what it counts), so what is left is float rounding of
#: sums of ~1e4 products of ~1e-3 J: 1e-9 J.
PASSIVE_TOL_J = 1.0e-9


def declared_storage_j(arch_params: dict) -> float:
    """The channel's declared initial storage [J]: ``energy_tol_j`` per port (2) and axis (6)."""
    return 12.0 * float(arch_params.get("energy_tol_j", 0.0))


def _tele_metrics(arch, ap, link, trace, log, axis, sign, alpha_f, contact_slave, ph) -> dict:
    """The tele run's own figures (docs/teleoperation.md). Slave-side signals are the station's, on
    the slave's time base (the master's record holds the slave as the last up message reported it)."""
    n = len(log.x_m)
    xs = trace.x_s[:n, axis]
    fr = trace.f_r[:n, axis]
    xm = log.x_m[:, axis]
    fo = log.f_o[:, axis]
    e_x = xs - ALPHA_P * xm
    pen = sign * (xs - contact_slave)
    inside = pen > 1e-9
    e_f = fo[inside] - alpha_f * fr[inside] if inside.any() else np.zeros(0)
    he = ph["hold_end"]
    sp, mp = link.station.port, trace.tele.port
    ce = trace.channel_energy[: trace.n]
    return {
        "architecture": arch,
        "arch_params": ap,
        "channel": {"down": link.down.params.summary(), "up": link.up.params.summary()},
        "counters": link.stats(),
        "slave_tracking_rms_m": float(np.sqrt(np.mean(e_x**2))),
        "force_error_rms_n": float(np.sqrt(np.mean(e_f**2))) if len(e_f) else math.nan,
        "drift_hold_end_m": float(trace.x_s[he, axis] - ALPHA_P * log.x_m[he, axis]),
        "drift_end_m": float(trace.x_s[n - 1, axis] - ALPHA_P * log.x_m[n - 1, axis]),
        "channel_energy_generated_j": float(ce[-1]) if len(ce) else 0.0,
        "channel_energy_generated_max_j": float(ce.max()) if len(ce) else 0.0,
        "channel_energy_in_j": float(mp.e_in.sum() + sp.e_in.sum()),
        "declared_storage_j": declared_storage_j(ap),
        "passive": bool(len(ce) == 0 or ce.max() <= declared_storage_j(ap) + PASSIVE_TOL_J),
        "pc_dissipated_j": float(mp.dissipated.sum() + sp.dissipated.sum()),
        "pc_ticks_master": int(mp.pc_ticks),
        "pc_ticks_slave": int(sp.pc_ticks),
        "diverged": False,
    }


def _diverged(mode, env, k_env, alpha_f, k_ideal, arch, ap, link, trace) -> dict:
    """The row of a tele run that went to NaN/inf (an unstable loop): no figures, the verdict."""
    ce = trace.channel_energy[: trace.n]
    return {"mode": mode, "environment": env, "k_env_n_per_m": k_env, "alpha_f": alpha_f, "alpha_p": ALPHA_P,
            "k_felt_n_per_m": math.nan, "k_ideal_n_per_m": k_ideal, "limit_cycle_free": False,
            "hold_force_p2p_n": math.nan, "max_operator_force_n": math.nan,
            "tele": {"architecture": arch, "arch_params": ap, "counters": link.stats(), "diverged": True,
                     "channel_energy_generated_max_j": float(ce.max()) if len(ce) else math.nan,
                     "passive": False}}


#: What the table's columns are, printed under it.
_LEGEND = """\
k_felt: slope of the felt force F_o against the master position over the contact samples [N/m]; ideal
  alpha_f alpha_p k_env. e_x: slave tracking error x_s - alpha_p x_m (RMS); e_f: force error F_o - alpha_f F_r
  in contact (RMS, and relative to alpha_f F_r); hold p-p: peak-to-peak F_o over the last 0.5 s of the hold;
  felt/motor>50Hz: chatter, RMS above 50 Hz of the felt and the motor force on the pushing axis (all axes in --json).
none: no controller, so no force is reflected to the operator: F_o is the master's own inertia, damping and
  friction, which does not grow with penetration -- its k_felt (near zero, of either sign) and e_f rel
  (~100 %: nothing of the environment is felt) say the contact is not felt at all, not a negative stiffness."""


def _check_args(args):
    """Every input check of ``haptic contact``, before any work; returns the tele link's
    (architecture, channel, round-trip ms) (``haptic.experiments.tele.channel_from_args``)."""
    from haptic.cliutil import check_output_dir, check_output_file

    if not (math.isfinite(args.depth_mm) and args.depth_mm > 0):
        raise ValueError(f"--depth-mm must be finite and > 0, got {args.depth_mm!r}")
    e = SlaveEnvironment()
    for env in _envs(args):
        axis, _, _ = ENVIRONMENTS[env]
        contact_m = (e.wall_pos_x_m if env == "wall" else e.sample_surface_z_m) / ALPHA_P
        try:
            contact_trajectory(axis, contact_m, args.depth_mm * 1e-3)
        except ValueError as exc:
            raise ValueError(f"--depth-mm {args.depth_mm:g}: {exc}") from None
    check_output_file("--json", args.json)
    check_output_dir("--export", args.export)
    if getattr(args, "slave", None) is not None:
        from haptic.tele.udp import parse_slave_url

        parse_slave_url(args.slave)
        _slave_kw(args)
        from controllers.teleop import DEFAULT_ARCHITECTURE

        # across UDP the slave injects the channel; the architecture is still the master's choice
        return args.architecture or DEFAULT_ARCHITECTURE, None, 0.0
    from haptic.tele.options import channel_from_args

    return channel_from_args(args)


def _slave_kw(args) -> dict:
    """``--slave URL``: the slave in another process across UDP (``haptic slave``; its options inject the channel)."""
    if getattr(args, "slave", None) is None:
        return {}
    for opt in ("delay_ms", "loss", "jitter_ms", "delay_variation_ms", "duplicate", "channel_seed"):
        if getattr(args, opt, None) not in (None, False):  # the in-process channel's options, when contact has them
            raise ValueError(f"--{opt.replace('_', '-')} is the in-process channel; with --slave the slave injects it "
                             f"(haptic slave --{opt.replace('_', '-')} ...)")
    return {"slave_url": args.slave}


def _envs(args) -> tuple[str, ...]:
    return tuple(ENVIRONMENTS) if args.env == "all" else (args.env,)


def _export(out_dir: Path, env: str, mode: str, log) -> list[Path]:
    """One run's log as ``contact_<env>_<mode>.npz`` (every array) and ``.csv`` (the contact axis)."""
    out_dir.mkdir(exist_ok=True)
    axis = ENVIRONMENTS[env][0]
    n = len(log.x_m)
    cols = {"time_s": np.arange(n) * log.dt_s}
    arrays = {}
    for name in ("x_m", "x_s", "f_o", "f_r", "f_act"):  # haptic.loop.SIGNALS names
        a = getattr(log, name, None)
        if a is None:
            continue
        arrays[name] = np.asarray(a)
        unit = "m" if name.startswith("x_") else "n"
        cols[f"{name}_{unit}"] = np.asarray(a)[:, axis]
    stem = out_dir / f"contact_{env}_{mode}"
    np.savez_compressed(stem.with_suffix(".npz"), time_s=cols["time_s"], axis=axis, **arrays)
    np.savetxt(stem.with_suffix(".csv"), np.column_stack(list(cols.values())), delimiter=",",
               header=",".join(cols), comments="", fmt="%.9g")
    return [stem.with_suffix(".npz"), stem.with_suffix(".csv")]


def _push_axis(row: dict, key: str) -> float:
    """A per-axis metric of ``row`` on the axis its environment pushes (x for the wall, z for the sample)."""
    return float(row[key][ENVIRONMENTS[row["environment"]][0]])


def _cmd(args: argparse.Namespace) -> int:
    from haptic.cliutil import Progress, record_params, run_config_record, write_json

    arch, channel, delay_ms = _check_args(args)
    from haptic.tele.link import LinkDown

    rows = []
    from haptic.rig import rig_from_args

    rig = rig_from_args(args)
    modes = CONFIGS if args.mode == "all" else (args.mode,)
    envs = _envs(args)
    progress = Progress(len(modes) * len(envs), "haptic contact: runs", quiet=args.quiet, delay_s=0.0)
    written: list[Path] = []
    hdr = (f"{'env':7s} {'config':6s} {'k_felt':>9s} {'ideal':>7s} {'e_x rms':>10s} {'e_f rms':>8s} {'e_f rel':>8s} "
           f"{'max F_o':>8s} {'max F_r':>10s} {'hold p-p':>9s} {'felt>50Hz':>9s} {'motor>50Hz':>10s} limit-cycle-free")
    lines = []
    for env in envs:
        for mode in modes:
            logs = []
            try:
                r = run_contact(mode, env, depth_m=args.depth_mm * 1e-3, on_log=logs.append if args.export else None,
                                rig=rig, design_rig=rig, architecture=arch, channel=channel, **_slave_kw(args))
            except LinkDown as exc:  # the slave's process died or its link failed: zero force, exit 1
                progress.close()
                print(f"haptic contact: {env} {mode}: the run ended on a slave link fault: {exc}", file=sys.stderr)
                return 1
            if args.export:
                written += _export(Path(args.export), env, mode, logs[0])
            rows.append(r)
            progress.advance(1, f"{env} {mode}")
            lines.append(
                f"{env:7s} {mode:6s} {r['k_felt_n_per_m']:7.0f} N/m {r['k_ideal_n_per_m']:5.0f} "
                f"{r['slave_tracking_rms_m'] * 1e9:7.2f} nm {r['force_error_rms_n']:6.3f} N {r['force_error_rel'] * 100:6.1f} % "
                f"{r['max_operator_force_n']:6.2f} N {r['max_slave_force_n'] * 1e3:7.4f} mN {r['hold_force_p2p_n']:7.3f} N "
                f"{_push_axis(r, 'chatter_felt_rms_n'):7.4f} N {_push_axis(r, 'chatter_motor_rms_n'):8.3f} N "
                f"{'yes' if r['limit_cycle_free'] else 'NO'}")
    progress.close()
    if not rig.ideal:
        print(f"{rig.describe()}; the design made for it (haptic.design.design_for_rig)")
    print("\n".join([hdr] + lines))
    print(_LEGEND)
    if arch is not None and getattr(args, "slave", None) is not None:
        print(f"tele link: {arch} across UDP to {args.slave} (the slave's own options inject the channel)")
    elif arch is not None:
        d, u = channel
        print(f"tele link: {arch} {rows[0]['tele']['arch_params']}, round trip {delay_ms:g} ms (one way "
              f"{d.delay_s * 1e3:g} ms each), loss {d.loss:g}, jitter {2e3 * d.jitter_s:g} ms, delay variation "
              f"{2e3 * d.delay_variation_s:g} ms, duplicate {d.duplicate:g}, seed {args.channel_seed or 0}")
        print(f"{'env':7s} {'config':6s} {'E_gen max':>10s} {'E_in':>9s} {'drift hold':>11s} {'drift end':>10s} "
              f"{'e_x rms':>10s} {'net':>3s} {'lost d/u':>9s}   (slave side on the slave's own time base)")
        for r in rows:
            t = r["tele"]
            if t.get("diverged"):
                print(f"{r['environment']:7s} {r['mode']:6s} diverged (NaN/inf)")
                continue
            c = t["counters"]
            print(f"{r['environment']:7s} {r['mode']:6s} {t['channel_energy_generated_max_j'] * 1e3:7.3f} mJ "
                  f"{t['channel_energy_in_j'] * 1e3:6.0f} mJ {t['drift_hold_end_m'] * 1e9:8.1f} nm "
                  f"{t['drift_end_m'] * 1e9:7.1f} nm {t['slave_tracking_rms_m'] * 1e9:7.1f} nm {r['net_level_max']:3d} "
                  f"{c['down']['lost']:4d}/{c['up']['lost']:<4d}")
        print("E_gen max: the most energy the channel had generated at any tick (out - in, both ports, all axes; <= 0:"
              " passive). drift: slave - alpha_p x_m at the end of the hold / of the run. net: the safety net's"
              " highest level on the push axis (0 compensator, 1 PD, 2 motors off).")
    for p in written:
        print(f"wrote {p}")
    if args.json:
        cfg = run_config_record("contact", record_params(args))
        cfg["resolved"] = {"alpha_p": ALPHA_P, "architecture": arch,
                           "channel": None if channel is None else [c.summary() for c in channel], "environments": {e: dict(zip(("axis", "push_sign", "alpha_f"),
                                                                          ENVIRONMENTS[e])) for e in envs},
                           "control_period_s": CONTROL_PERIOD_S, "depth_m": args.depth_mm * 1e-3,
                           "rig": rig.summary()}
        write_json(args.json, {"config": cfg, "rows": rows})
    cycling = [f"{r['environment']}/{r['mode']}" for r in rows
               if not r["limit_cycle_free"] or r.get("tele", {}).get("diverged")]
    if cycling:
        print(f"haptic contact: limit-cycle check failed for {', '.join(cycling)} (hold p-p >= 0.1 N + 5 % of the "
              "mean contact force)", file=sys.stderr)
        return 1
    return 0


def register(subparsers) -> None:
    """Add ``haptic contact``."""
    from haptic.cliutil import (
        ArgumentDefaultsRawFormatter,
        add_config_option,
        add_json_option,
        add_quiet_option,
        help_text,
        positive_float,
    )

    p = subparsers.add_parser("contact", help="contact transparency: wall and soft sample, per configuration",
                              description=help_text(__doc__), formatter_class=ArgumentDefaultsRawFormatter)
    p.add_argument("--mode", choices=("all",) + CONFIGS, default="all",
                   help="controller configuration: none (no force feedback), pd, pd_sm, or all")
    p.add_argument("--env", choices=("all",) + tuple(ENVIRONMENTS), default="all",
                   help="environment: wall (stiff, on x), sample (soft, on z), or all")
    p.add_argument("--depth-mm", type=positive_float, default=30.0,
                   help="intended push past the contact, master side [mm]")
    from haptic.rig import add_rig_arguments

    add_rig_arguments(p)
    from haptic.tele.options import add_channel_arguments

    add_channel_arguments(p)
    p.add_argument("--slave", default=None, metavar="udp://HOST:PORT",
                   help="the slave in another process across UDP (haptic slave; options ?key_file=PATH&ttl_ms=N); "
                        "default: in process")
    add_json_option(p, "the rows (one per environment and configuration)")
    p.add_argument("--export", default=None, metavar="DIR",
                   help="write every run's time series into DIR as .npz (all axes) and .csv (the contact axis)")
    add_config_option(p, "contact")
    add_quiet_option(p)
    p.set_defaults(func=_cmd)
