"""``haptic table1``'s command line (``register``, ``path_from_args``)."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path


from haptic.rig import RigParams, add_rig_arguments, rig_from_args, rig_from_options
from haptic.experiments.table1.paths import HandPathSpec
from haptic.experiments.table1.report import _plots, _print_compare, _print_envelope, _print_sweep, _print_table, _rrd_params, export_runs
from haptic.experiments.table1.run import COMPENSATOR_CHOICES, CONFIGS, SWEEP_GAINS, SWEEP_SPEEDS, _LABEL, kp_from_option, run_table1
from haptic.experiments.table1.studies import _sweep, envelope_paths, run_compare, run_envelope


RUN_OPTIONS: tuple[str, ...] = (
    "speed_scale", "gamma_scale", "compensator", "compare", "envelope", "sweep", "spiral_freq_hz",
    "spiral_radius_mm", "spiral_turns", "spiral_axis", "spiral_advance_mm", "freehand_seed", "wrist_deg",
    "wrist_freq_hz", "wrist_only", "wrist_duration_s", "kp", "rig", "latency_samples", "encoder_um", "ft_noise_mn",
    "ft_bias_mn", "rig_seed", "design_rig", "no_net", "grip_damping_scale", "grip_stiffness_scale")
_PARSER_DEFAULTS: dict = {}


def _check(option: str, value, ok: bool, what: str) -> None:
    if not ok:
        raise ValueError(f"{option} must be {what}, got {value!r}")


def _finite(*v) -> bool:
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)


def path_from_args(args: argparse.Namespace) -> HandPathSpec:
    """The hand's path the options describe, validated (``ValueError`` naming the option), reachable."""
    f = args.spiral_freq_hz
    _check("--spiral-freq-hz", f, _finite(f) and 0 < f <= 5.0, "a finite frequency in (0, 5] Hz")
    _check("--speed-scale", args.speed_scale, _finite(args.speed_scale) and args.speed_scale > 0, "> 0 and finite")
    _check("--gamma-scale", args.gamma_scale, _finite(args.gamma_scale) and args.gamma_scale > 0, "> 0 and finite")
    f_eff = f * args.speed_scale
    _check("--spiral-freq-hz x --speed-scale", f_eff, 0 < f_eff <= 5.0, "in (0, 5] Hz")
    r0, r1 = args.spiral_radius_mm
    _check("--spiral-radius-mm", [r0, r1], _finite(r0, r1) and r0 >= 0 and r1 >= 0, "two finite radii >= 0 [mm]")
    n = args.spiral_turns
    _check("--spiral-turns", n, _finite(n) and 0 < n <= 50, "a finite number of turns in (0, 50]")
    ax = list(args.spiral_axis)
    _check("--spiral-axis", ax, _finite(*ax) and any(v != 0 for v in ax), "three finite numbers, not all zero")
    adv = args.spiral_advance_mm
    _check("--spiral-advance-mm", adv, _finite(adv), "finite [mm]")
    seed = args.freehand_seed
    _check("--freehand-seed", seed, seed is None or (isinstance(seed, int) and seed >= 0), "an integer >= 0")
    w = args.wrist_deg
    _check("--wrist-deg", w, _finite(w) and 0 <= w <= 60, "a finite angle in [0, 60] deg (the gimbal limit)")
    wf = args.wrist_freq_hz
    _check("--wrist-freq-hz", wf, _finite(wf) and 0 < wf <= 5.0, "a finite frequency in (0, 5] Hz")
    wd = args.wrist_duration_s
    _check("--wrist-duration-s", wd, _finite(wd) and 0 < wd <= 60, "a finite duration in (0, 60] s")
    if args.wrist_only and w <= 0:
        raise ValueError("--wrist-only needs --wrist-deg > 0 (the hand would hold still)")
    if args.wrist_only and seed is not None:
        raise ValueError("--freehand-seed has no effect with --wrist-only (the hand holds the handle at home)")
    spec = HandPathSpec(frequency_hz=f_eff, radius_start_m=r0 * 1e-3, radius_end_m=r1 * 1e-3, turns=n,
                        axis=tuple(float(v) for v in ax), advance_m=adv * 1e-3, freehand_seed=seed,
                        wrist_deg=w, wrist_freq_hz=wf, wrist_only=bool(args.wrist_only), wrist_duration_s=wd)
    try:
        spec.trajectory()
    except ValueError as exc:
        opts = "--wrist-deg" if args.wrist_only else (
            "--spiral-radius-mm / --spiral-advance-mm / --spiral-axis / --spiral-turns / --wrist-deg")
        raise ValueError(f"the hand path ({opts}) is not reachable: {exc}") from None
    return spec


def _load_config(args: argparse.Namespace) -> None:
    """``--config FILE``: the record's ``config.params`` replace every option left at its default
    (idempotent, so it agrees with ``haptic.cli``'s own ``--config`` handling where that ran first)."""
    from haptic.cliutil import load_config_params

    for k, v in load_config_params(args.config, "table1").items():
        if k in RUN_OPTIONS and getattr(args, k, None) == _PARSER_DEFAULTS.get(k):
            setattr(args, k, v)


def _record_params(args: argparse.Namespace) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k in RUN_OPTIONS if hasattr(args, k)
            for v in (getattr(args, k),)}


def _cmd(args: argparse.Namespace) -> int:
    from haptic.cliutil import Progress, check_output_dir, check_output_file, report_stream, run_config_record, write_json

    if args.config:
        _load_config(args)
    # Everything the user typed is checked before any work (one line naming the option, exit 2).
    check_output_file("--json", args.json)
    check_output_file("--save", args.save)
    check_output_dir("--plot-dir", args.plot_dir)
    check_output_dir("--export", args.export)
    if sum(bool(v) for v in (args.compare, args.envelope, args.stress)) > 1:
        raise ValueError("--compare, --envelope and --stress are separate reports: give one of them")
    rig_from_args(args)  # the rig options, validated before any work
    if (args.compare or args.envelope) and (args.save or args.plot_dir or args.export or args.sweep):
        raise ValueError("--save, --plot-dir, --export and --sweep belong to the main table, not to "
                         f"{'--compare' if args.compare else '--envelope'}")
    if args.compensator not in COMPENSATOR_CHOICES:
        raise ValueError(f"--compensator {args.compensator!r}: choose one of {', '.join(COMPENSATOR_CHOICES)}")
    kp_from_option(args.kp)  # validated here, before any work
    if args.kp is not None and (args.compare or args.envelope or args.sweep or args.compensator == "legacy"):
        raise ValueError("--kp applies to the main table with the default or another rule-based compensator, "
                         "not to --compare, --envelope, --sweep or --compensator legacy")
    spec = path_from_args(args)
    out = report_stream(args.json)
    record = {"config": run_config_record("table1", _record_params(args))}

    if args.stress:
        from haptic.experiments.stress import print_stress, run_stress, stress_cells

        dr = rig_from_options(args.design_rig) if args.design_rig else None  # None: each cell's own rig (stress.py)
        prog = Progress(len(stress_cells()), "table1 --stress", quiet=args.quiet)
        grip = 3.0 if args.design_grip_max is None else args.design_grip_max

        def run_cell(cell: dict, rig) -> dict:
            return run_table1(path=HandPathSpec(frequency_hz=cell["spiral_freq_hz"]), rig=rig, design_rig=dr,
                              grip_damping_scale=cell["grip_damping_scale"],
                              grip_stiffness_scale=cell["grip_stiffness_scale"], design_grip_max=grip)["configs"]

        st = run_stress(run_cell, design_rig=dr, seed=args.rig_seed or 0, on_progress=lambda c: prog.advance(1, ""),
                        design_grip_max=grip)
        prog.close()
        print_stress(st, out)
        record["stress"] = st
    elif args.compare:
        prog = Progress(2 + len(COMPENSATOR_CHOICES), "table1 --compare", quiet=args.quiet)
        cmp = run_compare(spec, switching_scale=args.gamma_scale, on_progress=lambda lab: prog.advance(1, lab))
        prog.close()
        _print_compare(cmp, out)
        record["compare"] = cmp
    elif args.envelope:
        paths = envelope_paths()
        prog = Progress(2 * len(paths), "table1 --envelope", quiet=args.quiet)
        env = run_envelope(compensator=args.compensator, paths=paths, on_progress=lambda lab: prog.advance(1, lab))
        prog.close()
        _print_envelope(env, out)
        record["envelope"] = env
    else:
        t_start = time.monotonic()
        n_done = [0]

        def progress_line(mode: str) -> None:  # whole lines: the --save messages share standard error
            n_done[0] += 1
            if not args.quiet:
                print(f"table1: {mode} done ({n_done[0]}/3, {time.monotonic() - t_start:.1f} s)", file=sys.stderr,
                      flush=True)

        rc = _main_table(args, spec, progress_line, out)
        if isinstance(rc, int):
            return rc
        res = rc
        record.update({k: v for k, v in res.items() if not k.startswith("_")})
        if args.plot_dir:
            for p in _plots(res, Path(args.plot_dir)):
                print(f"wrote {p}", file=out)
        if args.export:
            for p in export_runs(res["_logs"], Path(args.export)):
                print(f"wrote {p}", file=out)
        if args.sweep:
            n = len(SWEEP_SPEEDS) * (2 + len(SWEEP_GAINS))
            prog = Progress(n, "table1 --sweep", quiet=args.quiet)
            sw = _sweep(compensator=args.compensator, path=spec, progress=prog)
            prog.close()
            _print_sweep(sw, out)
            record["sweep"] = sw
    if args.json:
        write_json(args.json, record, message=False)
        if args.json != "-":
            print(f"wrote {args.json}", file=out)
    return 0


def _design_rig(args: argparse.Namespace) -> RigParams:
    """``--design-rig NAME`` (default: the rig the run meets, ``--rig`` with its overrides)."""
    return rig_from_args(args) if args.design_rig is None else rig_from_options(args.design_rig)


def _main_table(args: argparse.Namespace, spec: HandPathSpec, progress_line, out):
    """The three configurations (with ``--save``'s recording); the result, or an exit status."""
    # ``spec`` has --speed-scale applied already (run_table1 gets speed 1 and the record the typed scale).
    import contextlib
    import signal

    guard = writer = res = None
    recorded: list[str] = []
    interrupted = False
    if args.save:
        # Composition root (docs/architecture.md). SIGINT and SIGTERM -> one KeyboardInterrupt,
        # never inside the write of a configuration; each is flushed as it completes.
        from haptic.interrupts import InterruptGuard
        from haptic.recording import RECORD_SIGNALS, RunFileWriter, record_signals, views_for_names

        guard = InterruptGuard(reraise=False)

        def open_writer():
            return RunFileWriter(args.save, params=_rrd_params(args.speed_scale, args.gamma_scale),
                                 views=views_for_names(RECORD_SIGNALS), runs=CONFIGS, run_labels=_LABEL, guard=guard)

        def on_config(mode: str, log) -> None:
            with guard.deferred():
                sig, t = record_signals(log)
                n = writer.add_run(mode, sig, t, params={"configuration": _LABEL.get(mode, mode)})
                recorded.append(mode)
                print(f"haptic: recorded {mode} ({n} samples) to {writer.path}", file=sys.stderr, flush=True)

    with guard if guard is not None else contextlib.nullcontext():
        try:
            if args.save:
                with guard.deferred():  # a signal here is raised once ``writer`` is set (and closed)
                    writer = open_writer()
                    print(f"haptic: recording to {writer.path}; each configuration is written as it completes",
                          file=sys.stderr, flush=True)
            res = run_table1(speed_scale=1.0, switching_scale=args.gamma_scale, path=spec, kp=kp_from_option(args.kp),
                             compensator=args.compensator, keep_logs=bool(args.plot_dir or args.export),
                             rig=rig_from_args(args), design_rig=_design_rig(args), net=not args.no_net,
                             grip_damping_scale=args.grip_damping_scale, grip_stiffness_scale=args.grip_stiffness_scale,
                             design_grip_max=1.0 if args.design_grip_max is None else args.design_grip_max,
                             on_config=on_config if args.save else None, on_progress=progress_line)
            interrupted = res["interrupted"]
            if guard is not None:
                guard.hold()  # from here on a signal only sets the exit status: the file gets closed
        except KeyboardInterrupt:  # outside a configuration's run (e.g. building the spiral)
            if guard is not None:
                guard.hold()
            interrupted = True
        finally:
            if guard is not None:
                guard.hold()
            if args.save and writer is None and interrupted:
                writer = open_writer()  # stopped before it opened: an empty file
            if writer is not None:
                print(f"wrote {writer.close()}")
        signum = guard.signum if guard is not None else None
        if interrupted or signum is not None:
            n_done = len(res["configs"]) if res is not None else len(recorded)
            how = f"interrupted ({signal.Signals(signum).name})" if signum is not None else "interrupted"
            saved = (f"the {len(recorded)} completed configuration(s) were written to {writer.path}"
                     if writer is not None else "no --save recording")
            if args.json:
                # the completed configurations' numbers are not lost with the rest (no bands: incomplete)
                from haptic.cliutil import run_config_record, write_json

                part = {k: v for k, v in (res or {"configs": {}}).items() if not k.startswith("_")}
                write_json(args.json, {"config": run_config_record("table1", _record_params(args)), **part,
                                       "interrupted": True}, message=False)
                saved += f"; their numbers to {'standard output' if args.json == '-' else args.json}"
            print(f"haptic: {how} after {n_done} configuration(s); {saved}", file=sys.stderr)
            return guard.exit_code if signum is not None else 130
    res["speed_scale"] = args.speed_scale
    _print_table(res, out)
    return res


_DESCRIPTION = """\
The Table 1 spiral benchmark (paper Sect. 6): the operator's hand model moves the master along a
spiral with the motors off (no controller), with PD force control, and with PD + sliding-mode
compensation; reported per axis: the max felt force |F_o| (the paper's "maximum sensed force")
beside the paper's row, p99 / RMS, chatter (RMS above 50 Hz of the felt and of the motor force),
and, beyond the paper, the felt roll / pitch / yaw torque; then ratios, motor peaks, saturation,
the limit-cycle flag, the acceptance bands and the design targets (``evaluate_targets``).

Each 0.4 ms control tick runs the one control loop of haptic/loop.py (ControlLoop.tick), in this
order: read the master (pose, velocity, grip F/T sensor F_o); the slave's force back (contact
model, 1 ms sensor low-pass, force scaling, safety limiter) -> F_rm; the force law ("none",
"pd" or "pd_sm": PD on F_e = F_o - F_rm, reference model and sliding-mode compensator) -> motor
effort; the scaled position to the slave servo (limiter); the hand model's force on the handle
toward its intended pose; apply motor effort and hand force; one physics step (MuJoCo).
Here the slave is in free space (F_rm = 0).

Hand path (stable option names): --spiral-freq-hz F, --spiral-radius-mm R0 R1 (start and end
radius), --spiral-turns N, --spiral-axis AX AY AZ (any non-zero direction), --spiral-advance-mm,
--freehand-seed N (a spiral as a person draws it), --wrist-deg A / --wrist-freq-hz F (wrist roll,
pitch and yaw +-A deg on top, phases 0/120/240 deg), --wrist-only. The path must stay in the
800 mm workspace and +-60 deg; a bad value is an error naming its option, before any run.

Gains: the default design (haptic/design.py, docs/paper-errata.md "Compensator design"), never
retuned per path. --compensator picks another variant under the same rules, or legacy / paper;
--compare prints them all; --envelope runs the declared operating envelope.

Outputs: --json PATH ('-' = standard output, the tables then on standard error) with a config
object (every parameter, versions, git commit; --config FILE reruns it), --export DIR
(none/pd/pd_sm .npz and .csv: t_s and the signals f_o, f_act, x_m, x_d of haptic.loop.SIGNALS, SI,
x y z roll pitch yaw), --plot-dir DIR, --save FILE.rrd.
"""


def register(subparsers) -> None:
    """Add ``haptic table1``."""
    p = subparsers.add_parser("table1", help="Table 1 spiral: max operator force with none / PD / PD+SM",
                              description=_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", metavar="PATH", help="write the results as JSON with a config object; '-' = standard output")
    p.add_argument("--config", metavar="FILE.json", default=None,
                   help="rerun the run a 'haptic table1 --json' record describes; options given here win")
    p.add_argument("--quiet", action="store_true", help="no progress report on standard error")
    p.add_argument("--plot-dir", metavar="DIR",
                   help="write Fig. 24/25-style 3-D plots per configuration and felt force vs time per axis")
    p.add_argument("--export", metavar="DIR", help="write DIR/none.npz, pd.npz, pd_sm.npz and the same as CSV")
    p.add_argument("--save", metavar="FILE.rrd", help="record every configuration's signals at full rate (rerun)")
    p.add_argument("--sweep", action="store_true", help="repeat over spiral speed +-20%% and Gamma 0.5x-2x")
    p.add_argument("--compensator", default="boundary", metavar="NAME",
                   help="compensator of the PD + SM row: " + ", ".join(COMPENSATOR_CHOICES)
                        + " (default boundary = the default design; legacy = v0.1 rules incl. its PD; "
                          "paper = eqest Gamma 0.5 N, T_f 1 ms on every axis)")
    p.add_argument("--compare", action="store_true",
                   help="PD + SM with every --compensator choice side by side with the paper's row")
    p.add_argument("--envelope", action="store_true",
                   help="PD and PD + SM over the declared operating envelope; PASS/FAIL per path")
    p.add_argument("--kp", type=float, nargs="+", default=None, metavar="K",
                   help="K_p instead of the design's rule: one value for X, Y, Z or three (rotations keep the rule); "
                        "for evidence runs (docs/paper-errata.md), the default design never uses it")
    p.add_argument("--speed-scale", type=float, default=1.0, help="factor on the spiral frequency (default 1)")
    p.add_argument("--gamma-scale", type=float, default=1.0, help="switching-gain factor (default 1)")
    p.add_argument("--spiral-freq-hz", type=float, default=1.2, metavar="F", help="spiral turn rate [Hz] (default 1.2)")
    p.add_argument("--spiral-radius-mm", type=float, nargs=2, default=[50.0, 200.0], metavar=("R0", "R1"),
                   help="spiral radius at the start and at the end [mm] (default 50 200)")
    p.add_argument("--spiral-turns", type=float, default=4.0, metavar="N", help="number of turns (default 4)")
    p.add_argument("--spiral-axis", type=float, nargs=3, default=[1.0, 1.0, 1.0], metavar=("AX", "AY", "AZ"),
                   help="spiral axis direction, normalised (default 1 1 1)")
    p.add_argument("--spiral-advance-mm", type=float, default=250.0, metavar="D",
                   help="travel of the spiral's centre along its axis [mm] (default 250)")
    p.add_argument("--freehand-seed", type=int, default=None, metavar="N",
                   help="a freehand-like spiral (radius, speed, wobble and +-5 deg wrist variations) with this seed")
    p.add_argument("--wrist-deg", type=float, default=0.0, metavar="A",
                   help="wrist roll, pitch and yaw +-A deg on top of the path (default 0: none)")
    p.add_argument("--wrist-freq-hz", type=float, default=0.5, metavar="F", help="wrist rotation frequency [Hz] (default 0.5)")
    p.add_argument("--wrist-only", action="store_true", help="the wrist motion alone, the hand held at home")
    p.add_argument("--wrist-duration-s", type=float, default=4.0, metavar="T",
                   help="length of the --wrist-only path [s] (default 4)")
    add_rig_arguments(p, design_rig="the --rig the run meets, with its overrides; --stress: each cell's own rig",
                      design_grip_max=None)
    p.add_argument("--no-net", action="store_true",
                   help="switch the runtime safety net off (evidence runs: what the design does unguarded)")
    p.add_argument("--grip-damping-scale", type=float, default=1.0, metavar="K",
                   help="factor on the simulated hand's grip damping (default 1; firm grasps: 2-3)")
    p.add_argument("--grip-stiffness-scale", type=float, default=1.0, metavar="K",
                   help="factor on the simulated hand's grip stiffness (default 1)")
    p.add_argument("--stress", action="store_true",
                   help="none / PD / PD + SM over a grid of rigs, grips and spirals with a verdict per cell "
                        "(haptic/experiments/stress.py; a few minutes)")
    p.set_defaults(func=_cmd)
    _PARSER_DEFAULTS.update({k: p.get_default(k) for k in RUN_OPTIONS})  # what --config may replace
