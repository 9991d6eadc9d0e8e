"""``haptic pulses``'s command line (``register``)."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict
from pathlib import Path


from controllers import COMPENSATOR_VARIANTS, CompensatorParams
from haptic.design import PULSE_PLANT_DEFAULTS as PLANT_DEFAULTS
from haptic.friction import FRICTION_LAWS
from haptic.params import (
    COMPENSATOR_PRESETS,
    CONTROL_PERIOD_S,
    REFERENCE_TRANSLATION,
    X_AXIS_IDENTIFIED,
    check_positive,
)
from haptic.experiments.pulses import run as run_module
from haptic.experiments.pulses.files import PulseRecording, export_runs
from haptic.experiments.pulses.plots import plot_runs
from haptic.experiments.pulses.run import COMPARE_BELOW_N, MAX_AMPLITUDE_N, MAX_RUN_STEPS, MUJOCO_IMPLICIT_TIMESTEP_S, PULSE_AMPLITUDES_N, PulseRun, TS_RANGE_S, format_table, run_pulse_suite


def _compensator_from_args(args) -> CompensatorParams | None:
    if (args.preset is None and args.variant is None and args.gamma_n is None and args.relay_tau_s is None
            and args.velocity_stages is None):
        return None
    base = COMPENSATOR_PRESETS[args.preset or "paper"]
    changes = {}
    if args.variant is not None:
        changes["variant"] = args.variant
        if args.variant == "dob" and not base.has_feedforward:
            # the observer needs the plant model: the X axis as identified (Appendix A), and only
            # the observer uses it (no inertia feed-forward), as controllers.design does for dob
            x = X_AXIS_IDENTIFIED
            changes.update(model_mass_kg=x.mass_kg, model_damping_n_s_per_m=x.damping_n_s_per_m,
                           inertia_feedforward=False)
        if args.variant == "adaptive" and base.adaptation_rate_n_per_m == 0.0:
            # controllers.design's adaptive rule on the preset's Gamma and phi (a zero rate freezes Gamma)
            g, phi = args.gamma_n or base.switching_gain_n, base.boundary_layer_m_per_s
            changes.update(adaptation_rate_n_per_m=g / (0.01 * 2.0 * phi), adaptive_gain_min_n=0.1 * g,
                           adaptive_gain_max_n=2.0 * g)
    if args.gamma_n is not None:
        changes["switching_gain_n"] = args.gamma_n
    if args.relay_tau_s is not None:
        changes["relay_filter_tau_s"] = args.relay_tau_s
    if args.velocity_stages is not None:
        changes["velocity_filter_stages"] = args.velocity_stages
    try:
        return base.replace(**changes)
    except ValueError as exc:  # name the option as well as the parameter
        opts = {"variant": "--variant", "switching_gain_n": "--gamma-n", "relay_filter_tau_s": "--relay-tau-s",
                "velocity_filter_stages": "--velocity-stages"}
        names = [o for k, o in opts.items() if k in changes and (k in str(exc) or str(changes[k]) in str(exc))]
        raise ValueError(f"{'/'.join(names) or 'compensator option'}: {exc}") from None


def _n_runs(plants: list[str], amplitudes, compare_dt_s: float, compare_below_n: float = COMPARE_BELOW_N) -> int:
    """How many runs ``run_pulse_suite`` makes (for the progress report)."""
    n = 0
    for kind in plants:
        n += 2 * len(amplitudes)
        if compare_dt_s and kind != "device":
            n += sum(a < compare_below_n for a in amplitudes)
    return n


def _resolved(plants: list[str], args, comp: CompensatorParams | None) -> dict:
    """What each plant ran with after the defaults were applied (friction, compensator, timesteps)."""
    out = {}
    for kind in plants:
        law = args.friction or PLANT_DEFAULTS[kind][0]
        preset = None if comp is not None else PLANT_DEFAULTS[kind][1]
        c = comp or COMPENSATOR_PRESETS[preset]
        phys = args.physics_dt_s
        if phys is None and kind == "mujoco" and law != "smooth":
            phys = args.ts_s if args.ts_s <= MUJOCO_IMPLICIT_TIMESTEP_S else "MasterSim default"
        elif phys is None and kind == "1dof":
            phys = 1.0e-5
        out[kind] = {"friction": law, "compensator_preset": preset or "(from options)",
                     "compensator": asdict(c), "control_period_s": args.ts_s, "physics_dt_s": phys,
                     "compare_control_period_s": args.compare_ts_s, "offset_n": args.offset_n,
                     "reference_model": asdict(REFERENCE_TRANSLATION)}
    return out


def _check_args(args) -> None:
    """Every input check of ``haptic pulses``, before any work (one line naming the option)."""
    from haptic.cliutil import check_output_dir, check_output_file

    for a in args.amplitudes:
        if not (math.isfinite(a) and 0 < a <= MAX_AMPLITUDE_N):
            raise ValueError(f"--amplitudes {a!r}: must be in (0, {MAX_AMPLITUDE_N:g}] N (the X motor's limit)")
    check_positive("--period-s", args.period_s)
    if args.periods < 2:
        raise ValueError(f"--periods must be >= 2 (the first period is skipped), got {args.periods!r}")
    lo, hi = TS_RANGE_S
    check_positive("--ts-s", args.ts_s)
    if not lo <= args.ts_s <= hi:
        raise ValueError(f"--ts-s {args.ts_s!r}: must be a control period in [{lo:g}, {hi:g}] s (paper 4e-4)")
    if not (math.isfinite(args.compare_ts_s) and (args.compare_ts_s == 0 or lo <= args.compare_ts_s <= hi)):
        raise ValueError(f"--compare-ts-s {args.compare_ts_s!r}: must be 0 (off) or a control period in "
                         f"[{lo:g}, {hi:g}] s")
    for opt, ts in (("--ts-s", args.ts_s), ("--compare-ts-s", args.compare_ts_s)):
        if ts and args.periods * args.period_s / ts > MAX_RUN_STEPS:
            raise ValueError(f"--periods {args.periods} x --period-s {args.period_s:g} at {opt} {ts:g} is "
                             f"{args.periods * args.period_s / ts:.3g} control steps; at most {MAX_RUN_STEPS:,} "
                             "a run (its signals are kept in memory)")
    for opt, v in (("--offset-n", args.offset_n), ("--physics-dt-s", args.physics_dt_s)):
        if v is not None and not math.isfinite(v):
            raise ValueError(f"{opt} must be finite, got {v!r}")
    if args.physics_dt_s is not None:
        check_positive("--physics-dt-s", args.physics_dt_s)
        if not 1.0e-6 <= args.physics_dt_s <= args.ts_s:
            raise ValueError(f"--physics-dt-s {args.physics_dt_s!r}: must be in [1e-06, --ts-s {args.ts_s:g}] s "
                             "(at least one physics step per control period)")
    if args.offset_n is not None and abs(args.offset_n) > MAX_AMPLITUDE_N:
        raise ValueError(f"--offset-n {args.offset_n!r}: must be within +-{MAX_AMPLITUDE_N:g} N")
    if args.velocity_stages is not None and args.velocity_stages < 1:
        raise ValueError(f"--velocity-stages must be >= 1, got {args.velocity_stages!r}")
    check_output_file("--json", args.json)
    check_output_file("--save", args.save)
    check_output_dir("--plot-dir", args.plot_dir)
    check_output_dir("--export", args.export)


def _cmd(args) -> int:
    _check_args(args)
    import contextlib
    import signal

    from haptic.cliutil import Progress, record_params, run_config_record, write_json

    comp = _compensator_from_args(args)
    from haptic.rig import rig_from_args

    rig = rig_from_args(args)
    plants = ["1dof", "mujoco"] if args.plant == "both" else [args.plant]
    if args.device:
        plants = ["device"]
    guard = None
    if args.save:
        from haptic.interrupts import InterruptGuard

        # SIGINT and SIGTERM -> one KeyboardInterrupt, never inside the write of a run.
        guard = InterruptGuard(reraise=False)
    device_plant = None
    recording: PulseRecording | None = None
    completed: list[PulseRun] = []
    runs: list[PulseRun] = []
    interrupted = False
    progress = Progress(_n_runs(plants, args.amplitudes, args.compare_ts_s), "haptic pulses: runs",
                        quiet=args.quiet or bool(args.save), delay_s=0.0)  # --save reports each run itself

    def on_run(r: PulseRun) -> None:
        with guard.deferred() if guard is not None else contextlib.nullcontext():
            completed.append(r)
            if recording is not None:
                recording.add(r)
        progress.advance(1, f"{r.plant} {r.amplitude_n:g} N {r.compensator}")

    with guard if guard is not None else contextlib.nullcontext():
        try:
            if args.device:
                from haptic.drivers import pulse_plant_from_url

                device_plant = pulse_plant_from_url(args.device, axis=0)
            if args.save:
                with guard.deferred():  # a signal here is raised once ``recording`` is set (and closed)
                    recording = PulseRecording(args.save, guard=guard, announce=True)
                    extra = ""
                    if args.compare_ts_s and not args.device and any(a < COMPARE_BELOW_N for a in args.amplitudes):
                        # one file has one time base: the Ts-comparison reruns get a file of their own
                        side = recording.path.with_name(
                            f"{recording.path.stem}_Ts{args.compare_ts_s * 1e3:g}ms{recording.path.suffix}")
                        extra = (f" (the Ts = {args.compare_ts_s * 1e3:g} ms reruns of amplitudes < 7.5 mN go to "
                                 f"{side}: one file per control period; --compare-ts-s 0 skips them)")
                    print(f"haptic: recording to {recording.path}{extra}; each run is written as it completes",
                          file=sys.stderr, flush=True)
            runs = run_pulse_suite(
                plants, list(args.amplitudes), friction=args.friction, compensator=comp,
                period_s=args.period_s, n_periods=args.periods, dt_s=args.ts_s, compare_dt_s=args.compare_ts_s,
                keep_signals=bool(args.plot_dir or args.save or args.export), device_plant=device_plant,
                offset_n=args.offset_n, physics_dt_s=args.physics_dt_s, on_run=on_run, rig=rig,
            )
            interrupted = any(r.interrupted for r in runs)
            if recording is not None and runs and runs[-1].interrupted:
                recording.add(runs[-1])  # the part of the interrupted run that ran
            if guard is not None:
                guard.hold()  # from here on a signal only sets the exit status: the files get closed
        except KeyboardInterrupt:  # outside a run's control loop (between runs, while writing one)
            if guard is not None:
                guard.hold()
            interrupted = True
            runs = list(completed)
        finally:
            progress.close()
            if guard is not None:
                guard.hold()
            if args.save and recording is None and interrupted:
                recording = PulseRecording(args.save, guard=guard, announce=True)  # stopped before it opened: an empty file
            files = recording.close() if recording is not None else []
            if device_plant is not None:
                stats = getattr(device_plant, "stats", None)
                if callable(stats):
                    print("link statistics:", json.dumps(stats(), default=float))
                device_plant.close()
        # The guard stays installed (held) to the end: a signal from here on only sets the exit status.
        for p in files:
            print(f"wrote {p}")
        print(format_table(runs))
        if args.json:
            cfg = run_config_record("pulses", record_params(args))
            cfg["resolved"] = _resolved(plants, args, comp) | {"rig": rig.summary()}
            write_json(args.json, {"config": cfg, "runs": [r.summary() for r in runs]})
        if args.plot_dir:
            for p in plot_runs(runs, Path(args.plot_dir)):
                print(f"wrote {p}")
        if args.export:
            for p in export_runs(runs, Path(args.export)):
                print(f"wrote {p}")
        signum = guard.signum if guard is not None else None
        faults = [r for r in runs if getattr(r, "fault", "")]
        for r in faults:
            print(f"haptic pulses: the run {r.plant} {r.amplitude_n:g} N {r.compensator} ended on a device fault: "
                  f"{r.fault}", file=sys.stderr)
        if not interrupted and signum is None:
            return 1 if faults else 0
        n_done = sum(not r.interrupted for r in runs)
        how = f"interrupted ({signal.Signals(signum).name})" if signum is not None else "interrupted"
        if recording is not None:
            n_rec = sum(not r.interrupted for r, *_ in recording.written)
            part = " and the part of the interrupted run that ran" if recording.partial else ""
            saved = f"the {n_rec} completed run(s){part} were written to {', '.join(map(str, files))}"
        else:
            saved = "nothing was recorded (no --save)"
        print(f"haptic: {how} after {n_done} completed run(s); {saved}", file=sys.stderr)
        return guard.exit_code if signum is not None else 130  # the guard restores the handlers on return


def register(sub) -> None:
    from haptic.cliutil import (
        ArgumentDefaultsRawFormatter,
        add_config_option,
        add_json_option,
        add_quiet_option,
        finite_float,
        help_text,
        nonnegative_float,
        positive_float,
        positive_int,
    )

    p = sub.add_parser("pulses", help="square-pulse experiments (Figs. 10-23)",
                       description=help_text(run_module.__doc__), formatter_class=ArgumentDefaultsRawFormatter)
    p.add_argument("--plant", choices=["1dof", "mujoco", "both"], default="both",
                   help="the paper's 1-DOF model, the X axis of the MuJoCo master, or both")
    p.add_argument("--amplitudes", type=positive_float, nargs="+", default=list(PULSE_AMPLITUDES_N), metavar="N",
                   help="pulse amplitudes [N]")
    p.add_argument("--period-s", type=positive_float, default=2.0, help="square-wave period [s]")
    p.add_argument("--periods", type=int, default=3, help="number of periods, >= 2 (the first one is skipped by the metrics)")
    p.add_argument("--ts-s", type=positive_float, default=CONTROL_PERIOD_S, help="control period [s] (paper 4e-4)")
    p.add_argument("--compare-ts-s", type=nonnegative_float, default=1.0e-4,
                   help="rerun amplitudes < 7.5 mN at this control period [s] (0 disables)")
    p.add_argument("--friction", choices=list(FRICTION_LAWS), default=None,
                   help="friction law (default: smooth on 1dof, stiction on mujoco)")
    per_plant = ", ".join(f"{c} on {k}" for k, (_, c) in PLANT_DEFAULTS.items())
    p.add_argument("--preset", choices=sorted(COMPENSATOR_PRESETS), default=None,
                   help=f"compensator preset (default: {per_plant}; with --variant or a gain alone: paper)")
    p.add_argument("--variant", choices=COMPENSATOR_VARIANTS, default=None,
                   help="compensator variant (default: the preset's); dob gets the identified X axis "
                        "(Appendix A) as its observer model, adaptive controllers.design's adaptation rule")
    p.add_argument("--gamma-n", type=float, default=None, help="switching gain Gamma [N] (default: the preset's)")
    p.add_argument("--relay-tau-s", type=float, default=None, help="relay filter time constant T_f [s] (default: the preset's)")
    p.add_argument("--velocity-stages", type=positive_int, default=None,
                   help="identical velocity filters in series (Sect. 4.2 says three; default: the preset's)")
    p.add_argument("--offset-n", type=finite_float, default=None, help="override F_off of the X axis [N] (Table 2: 0.03)")
    p.add_argument("--physics-dt-s", type=positive_float, default=None,
                   help="MuJoCo timestep or 1-DOF integration substep [s] (default: per friction law)")
    p.add_argument("--device", default=None, help="run on a driver instead, e.g. udp://127.0.0.1:7700 or sim://")
    add_json_option(p, "the runs (metrics per run)")
    p.add_argument("--plot-dir", default=None, metavar="DIR", help="write paper-style PNG figures into DIR")
    p.add_argument("--save", default=None, metavar="FILE.rrd",
                   help="record every signal to a rerun file; the --compare-ts-s reruns go beside it to "
                        "FILE_Ts<ms>ms.rrd (one file per control period)")
    p.add_argument("--export", default=None, metavar="DIR",
                   help="write every run's time series into DIR as .npz and .csv (one pair per run)")
    add_config_option(p, "pulses")
    add_quiet_option(p)
    from haptic.rig import add_rig_arguments

    add_rig_arguments(p)
    p.set_defaults(func=_cmd)
