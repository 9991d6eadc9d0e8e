"""``haptic bench``: per-tick costs of the control spine, measured in one run, as ratios.

Every figure times ``haptic.loop.ControlLoop.tick`` -- the one tick of every entry point -- in
one of its configurations, against bare ``mj_step`` of the same scene for one control period
(all substeps), **interleaved**: chunks of 250 ticks alternate with chunks of 250 bare physics
steps continuing from the same state, and the ratio is the median of the per-chunk ratios, so
both see the same states and the same machine load (this machine is shared and noisy).

* ``loop_*``: the pulse configuration (``haptic pulses`` on the MuJoCo master: F_ext a square
  wave on x, no hand, no slave; one 0.4 ms physics step per tick, as the pulse runs use), the
  tick alone (nobody reads its signals: a real-time loop between two reads);
  ``loop_recording_*`` the same with every tick appended to a record of x, as ``haptic pulses``
  and ``haptic run`` run it;
* ``master_loop_*``: the master alone with the simulated hand on the Table 1 spiral (the
  ``serve --backend master`` configuration; 4 substeps of 0.1 ms);
* ``bilateral_*``: master + slave on ``scene.xml`` with the hand (``haptic table1``, ``serve``);
* ``controller_us_per_step`` / ``axis_controller_us_per_step``: the force law's compiled kernel
  alone, called as ``ForceLaw.step`` calls it (lists in and out), six axes and one axis;
  ``table1_wall_s``: a whole ``haptic table1`` (three runs);
* ``kernel_warm_up_s``: the first call of the compiled force-law kernel in this process
  (``haptic.kernels.warm_up``: a compile, or a load from numba's cache, ``kernel_cache_hit``),
  measured before everything else so that no figure above carries it; ``kernels_first_call``:
  every compiled block's first call (``haptic.kernels.first_calls``: seconds and cache hit per
  block; the limiter, hand, actuation and Stribeck kernels at their modules' import, the batch's
  physics loop when a batch is built), and their sum ``kernels_first_call_s``.

* ``batch_*`` (``--batch N``): ``haptic.batch.BatchLoop`` over N bilateral loops (the sweep's
  configuration, recording what a sweep records) against bare ``mj_step`` of the same N datas,
  per environment step, one thread (``batch_over_physics``) and ``--threads`` physics threads
  (``batch_threads_*``, over the same one-thread bare physics); the physics loop runs compiled
  (``haptic.mj_native``, ``batch_native_physics``), and ``batch_bindings_*`` times the same batch
  with it through the Python bindings in the same round, for comparison;
* ``pacing_floor_*`` (``--pacing-floor S``, instead of the rest): the real-time loop of
  ``haptic run --realtime`` with an empty tick for S seconds: the deadline misses the machine
  alone causes.

Targets (:data:`TARGETS`, issue "each block's maths written once, compiled"): the pulse loop 1.3,
the pulse loop recording every tick 1.4, master + hand 1.3, bilateral 1.3, the one-thread batch 1.1;
each line says whether its figure meets its target. ``realtime_factor`` = Ts / pulse-loop tick.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

from haptic.params import CONTROL_PERIOD_S, PAPER_COMPENSATOR, REFERENCE_AXES, ROBUST_COMPENSATOR

#: The ratio each figure is held to (module docstring).
TARGETS = {"loop_over_physics": 1.3, "loop_recording_over_physics": 1.4, "master_loop_over_physics": 1.3,
           "bilateral_over_physics": 1.3, "batch_over_physics": 1.1}

__all__ = ["bench_bilateral", "interleaved", "run_bench", "register"]

CHUNK = 250


def interleaved(tick, model, data, n_substeps: int, n_steps: int, *, chunk: int = CHUNK) -> dict:
    """Alternate chunks of ``tick()`` and of bare ``mj_step(model, data, n_substeps)``; medians.

    Returns:
        ``{"tick_us", "physics_us", "ratio", "n_steps"}`` (medians over the chunks; ``ratio`` is
        the median of the per-chunk ratios).
    """
    import mujoco

    return _interleaved_fn(tick, lambda: mujoco.mj_step(model, data, n_substeps), n_steps, chunk=chunk)


def _pulse_config(n_steps: int, *, recording: bool = False) -> dict:
    from haptic.experiments.pulses import make_plant
    from haptic.pulse import pulse_loop
    from haptic.loop import RunRecord

    sim = make_plant("mujoco", friction="stiction")
    # long enough that the handle never reaches the workspace limit: a 0.01 N square wave
    loop = pulse_loop(sim, 0.01, compensator=ROBUST_COMPENSATOR, period_s=2.0)
    loop.reset()
    if recording:  # as ``haptic pulses`` runs it: every tick appended to a record of axis x
        loop.record = RunRecord.allocate(max(CHUNK, int(n_steps)), loop.dt_s, loop.axes)
    try:
        return interleaved(loop.tick, sim.model, sim.data, sim.n_substeps, n_steps)
    finally:
        loop.record = None


def _master_config(n_steps: int) -> dict:
    from haptic.bilateral import default_params, force_law
    from haptic.loop import ControlLoop
    from haptic.master import MasterSim
    from haptic.operator import Operator, SpiralPath

    p = default_params("pd_sm")
    sim = MasterSim(friction="stiction", scene="scene_master.xml")
    sim.set_mass_offsets(p.axis_mass_offsets_kg)
    traj = SpiralPath().sample(CONTROL_PERIOD_S)
    loop = ControlLoop(sim, force_law(p, none_output=[-a.offset_n for a in sim.axes]), hand=Operator(traj, p.hand))
    loop.reset()
    return interleaved(loop.tick, sim.model, sim.data, sim.n_substeps, min(n_steps, traj.n_steps - 1))


def _bilateral_config(n_steps: int) -> dict:
    from haptic.bilateral import FREE_SPACE, BilateralLoop, default_params
    from haptic.operator import SpiralPath

    traj = SpiralPath().sample(CONTROL_PERIOD_S)
    loop = BilateralLoop(default_params("pd_sm"), traj, environment=FREE_SPACE)
    loop.reset()
    out = interleaved(loop.tick, loop.model, loop.data, loop.sim.n_substeps, min(n_steps, traj.n_steps - 1))
    out["n_substeps"] = loop.sim.n_substeps
    return out


def bench_bilateral(n_steps: int = 5000) -> dict:
    """Cost of one bilateral tick vs bare ``mj_step`` of the same combined scene .

    Returns:
        ``{"bilateral_us_per_step", "physics_us_per_step_combined", "bilateral_over_physics",
        "n_steps", "n_substeps"}``.
    """
    r = _bilateral_config(n_steps)
    return {"bilateral_us_per_step": r["tick_us"], "physics_us_per_step_combined": r["physics_us"],
            "bilateral_over_physics": r["ratio"], "n_steps": r["n_steps"], "n_substeps": r["n_substeps"]}


def _batch_loops(n_env: int):
    from haptic.bilateral import FREE_SPACE, BilateralLoop, default_params
    from haptic.operator import SpiralPath

    traj = SpiralPath().sample(CONTROL_PERIOD_S)
    p = default_params("pd_sm")
    return [BilateralLoop(p, traj, environment=FREE_SPACE) for _ in range(n_env)], traj


def _batch_config(n_env: int, n_steps: int, threads: int, *, native: bool = True) -> dict:
    """``haptic.batch.BatchLoop`` of ``n_env`` bilateral loops against bare ``mj_step`` of their datas
    (``native``: the physics loop compiled, ``haptic.mj_native``; False: through the bindings)."""
    import mujoco

    from haptic.batch import BatchLoop

    from haptic.sweep import METRIC_SIGNALS

    loops, traj = _batch_loops(n_env)
    batch = BatchLoop(loops, threads=threads, native=native)
    batch.start(METRIC_SIGNALS)  # what a sweep's batch records
    models, datas, nsub = batch.models, batch.datas, batch.n_substeps
    pairs = list(zip(models, datas))
    step = mujoco.mj_step

    def bare_chunk_tick():  # bare physics of the same N datas, one period each (all substeps)
        for m, d in pairs:
            step(m, d, nsub)

    try:
        out = _interleaved_fn(batch.tick, bare_chunk_tick, min(n_steps, traj.n_steps - 1))
        out["native"] = batch.native
    finally:
        batch.close()
    out["tick_us"] /= n_env
    out["physics_us"] /= n_env
    return out


def _interleaved_fn(tick, bare, n_steps: int, *, chunk: int = CHUNK) -> dict:
    """``interleaved`` for any pair of callables: chunks of ``tick()`` alternate with ``bare()``."""
    ticks, phys, ratio = [], [], []
    done = 0
    n = max(chunk, int(n_steps))
    while done + chunk <= n:
        t0 = time.perf_counter()
        for _ in range(chunk):
            tick()
        tb = (time.perf_counter() - t0) / chunk
        t0 = time.perf_counter()
        for _ in range(chunk):
            bare()
        tp = (time.perf_counter() - t0) / chunk
        ticks.append(tb)
        phys.append(tp)
        ratio.append(tb / tp)
        done += chunk
    return {"tick_us": statistics.median(ticks) * 1e6, "physics_us": statistics.median(phys) * 1e6,
            "ratio": statistics.median(ratio), "n_steps": done}


def _time_controller(n: int) -> tuple[float, float]:
    """The force law's kernel call as ``ForceLaw.step`` makes it, without the rest of the tick: six
    axes (lists in through one slice assignment, ``law_step``, one ``tolist`` out) and one axis
    (``law_step_one``: floats in, a tuple out); the robust compensator, zero PD gains."""
    from controllers import law_kernel as lk
    from controllers.law import KernelLaw
    from haptic.kernels import law_step, law_step_one

    law = KernelLaw.compensator(ROBUST_COMPENSATOR, list(REFERENCE_AXES), CONTROL_PERIOD_S, n_axes=6)
    coef, state, inp, out, axes = law.coef, law.state, law.inp, law.out, np.arange(6, dtype=np.int64)
    zero, f = [0.0] * 6, [0.01] * 6
    x = [0.0] * 6
    t0 = time.perf_counter()
    for k in range(n):
        x[0] = x[1] = x[2] = x[3] = x[4] = x[5] = 1e-6 * k
        inp[:] = (zero, zero, f, x)
        law_step(coef, state, axes, inp, lk.MODE_PD_SM, out)
        out.tolist()
    t_vec = (time.perf_counter() - t0) / n
    one = KernelLaw.compensator(PAPER_COMPENSATOR, REFERENCE_AXES[0], CONTROL_PERIOD_S)
    coef, state, inp, out, axes = one.coef, one.state, one.inp, one.out, np.zeros(1, dtype=np.int64)
    t0 = time.perf_counter()
    for k in range(n):
        law_step_one(coef, state, axes, inp, lk.MODE_PD_SM, out, 0, 0.0, 0.0, 0.01, 1e-6 * k)
    return t_vec, (time.perf_counter() - t0) / n


def run_bench(n_steps: int = 10000, rounds: int = 3, *, with_bilateral: bool = True, with_table1: bool = True,
              batch: int = 0, threads: int | None = None, only_batch: bool = False, progress=None) -> dict:
    """Measure the figures of the module docstring; returns a dict with the JSON keys.

    ``progress(text)`` (optional) is told each measurement as it starts (``haptic bench`` prints
    it on standard error).
    """
    from haptic import kernels, mj_native

    kernels.warm_up()  # the compile (or cache load) first, on its own line, out of every figure
    med = statistics.median
    ctrl, actrl, pulse, pulse_rec, master, bil, bat, bat_t, bat_b = [], [], [], [], [], [], [], [], []
    n_threads = threads if threads is not None else (os.cpu_count() or 1)
    t0 = time.perf_counter()

    def step(k: int, what: str) -> None:
        if progress is not None:
            progress(f"round {k + 1}/{rounds}: {what} ({time.perf_counter() - t0:.0f} s so far)")

    for k in range(rounds):
        if batch:
            step(k, f"batch of {batch} bilateral loops, 1 thread, {n_steps} steps")
            bat.append(_batch_config(batch, n_steps, 1))
            if mj_native.available:
                step(k, f"batch of {batch}, physics through the Python bindings")
                bat_b.append(_batch_config(batch, n_steps, 1, native=False))
            if n_threads > 1:
                step(k, f"batch of {batch}, {n_threads} threads")
                bat_t.append(_batch_config(batch, n_steps, n_threads))
        if only_batch:
            continue
        step(k, f"compensators, pulse loop, master loop{', bilateral loop' if with_bilateral else ''}, "
                f"{n_steps} ticks each")
        c, a = _time_controller(n_steps)
        ctrl.append(c)
        actrl.append(a)
        pulse.append(_pulse_config(n_steps))
        pulse_rec.append(_pulse_config(n_steps, recording=True))
        master.append(_master_config(n_steps))
        if with_bilateral:
            bil.append(_bilateral_config(n_steps))

    def pick(rs, key):
        return med(r[key] for r in rs)

    out: dict = {"control_period_s": CONTROL_PERIOD_S, "n_steps": n_steps, "rounds": rounds,
                 "kernel_warm_up_s": kernels.warm_up_s,
                 "kernel_cache_hit": bool(kernels.law_step.stats.cache_hits),
                 "kernels_first_call": {k: {"s": v[0], "cache_hit": v[1]} for k, v in kernels.first_calls.items()},
                 "kernels_first_call_s": sum(v[0] for v in kernels.first_calls.values())}
    if batch:
        out.update({
            "batch_envs": batch,
            "batch_us_per_env_step": pick(bat, "tick_us"),
            "batch_physics_us_per_env_step": pick(bat, "physics_us"),
            "batch_over_physics": pick(bat, "ratio"),
            "batch_native_physics": all(r["native"] for r in bat),
        })
        if bat_b:
            out.update({
                "batch_bindings_us_per_env_step": pick(bat_b, "tick_us"),
                "batch_bindings_over_physics": pick(bat_b, "ratio"),
            })
        if bat_t:
            out.update({
                "batch_threads": n_threads,
                "batch_threads_us_per_env_step": pick(bat_t, "tick_us"),
                "batch_threads_physics_us_per_env_step": pick(bat_t, "physics_us"),
                "batch_threads_over_physics": pick(bat_t, "ratio"),
                "batch_threads_speedup": pick(bat, "tick_us") / pick(bat_t, "tick_us"),
            })
    if only_batch:
        return out
    out.update({
        "physics_us_per_step": pick(pulse, "physics_us"),
        "loop_us_per_step": pick(pulse, "tick_us"),
        "loop_over_physics": pick(pulse, "ratio"),
        "loop_recording_us_per_step": pick(pulse_rec, "tick_us"),
        "loop_recording_physics_us_per_step": pick(pulse_rec, "physics_us"),
        "loop_recording_over_physics": pick(pulse_rec, "ratio"),
        "master_physics_us_per_step": pick(master, "physics_us"),
        "master_loop_us_per_step": pick(master, "tick_us"),
        "master_loop_over_physics": pick(master, "ratio"),
        "controller_us_per_step": med(ctrl) * 1e6,
        "axis_controller_us_per_step": med(actrl) * 1e6,
    })
    out["realtime_factor"] = CONTROL_PERIOD_S * 1e6 / out["loop_us_per_step"]
    if with_bilateral:
        out.update({
            "physics_us_per_step_combined": pick(bil, "physics_us"),
            "bilateral_us_per_step": pick(bil, "tick_us"),
            "bilateral_over_physics": pick(bil, "ratio"),
            "bilateral_n_substeps": bil[0]["n_substeps"],
        })
    if with_table1:
        from haptic.experiments.table1 import run_table1

        if progress is not None:
            progress(f"a full haptic table1 (three runs; {time.perf_counter() - t0:.0f} s so far)")
        t1 = time.perf_counter()
        run_table1()
        out["table1_wall_s"] = time.perf_counter() - t1
    return out


def _cmd(args) -> int:
    if args.steps < 300 or args.rounds < 1:
        raise ValueError(f"--steps must be >= 300 and --rounds >= 1, got {args.steps!r} / {args.rounds!r}")
    out_stream = None
    if args.json and args.json != "-":
        from haptic.cliutil import check_output_file

        check_output_file("--json", args.json)
    if not 0 <= args.batch <= 1024:
        raise ValueError(f"--batch must be 1-1024 environments (0: no batch figure), got {args.batch!r}")
    if args.only_batch and args.batch == 0:
        raise ValueError("--only-batch needs --batch N (N >= 1)")
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads!r}")
    if args.pacing_floor is not None and not (0 < args.pacing_floor <= 3600):
        raise ValueError(f"--pacing-floor must be in (0, 3600] seconds, got {args.pacing_floor!r}")
    import sys

    def note(text: str) -> None:  # progress on standard error (--quiet: none)
        if not args.quiet:
            print(f"haptic bench: {text}", file=sys.stderr, flush=True)

    if args.pacing_floor is not None:
        r = {"control_period_s": CONTROL_PERIOD_S, "n_steps": args.steps, "rounds": args.rounds}
        note(f"running the real-time loop with an empty tick for {args.pacing_floor:g} s")
    else:
        r = run_bench(args.steps, args.rounds, with_bilateral=not args.no_bilateral, with_table1=not args.no_table1,
                      batch=args.batch, threads=args.threads, only_batch=args.only_batch, progress=note)

    out_stream = sys.stderr if args.json == "-" else sys.stdout

    def say(text: str) -> None:
        print(text, file=out_stream)

    def verdict(key: str) -> str:
        x, t = r[key], TARGETS[key]
        return f"{'meets' if x <= t else 'MISSES'} <= {t:g}"

    if args.pacing_floor is not None:
        _pacing_floor(args, r, say)
        _write(args, r, say)
        return 0
    if r.get("kernel_warm_up_s") is not None:
        how = "loaded from numba's cache" if r["kernel_cache_hit"] else "compiled (numba; cached for the next process)"
        say(f"force-law kernel {how} in {r['kernel_warm_up_s']:.2f} s (its first call, in no figure below)")
    if r.get("kernels_first_call_s") is not None:
        fc = r["kernels_first_call"]
        hits = sum(1 for v in fc.values() if v["cache_hit"])
        say(f"compiled blocks: {len(fc)}, {hits} loaded from numba's cache, {len(fc) - hits} compiled; first calls "
            f"{r['kernels_first_call_s']:.2f} s in all (at import or construction, in no figure below)")
    say(f"per 0.4 ms control tick, median of {r['rounds']} rounds of {r['n_steps']} ticks (chunks of {CHUNK} ticks "
        "interleaved with bare physics):")
    if "batch_us_per_env_step" in r:
        v = r["batch_over_physics"]
        say(f"  batch of {r['batch_envs']} bilateral loops, 1 thread  {r['batch_us_per_env_step']:8.2f} us per env step, "
            f"bare mj_step {r['batch_physics_us_per_env_step']:6.2f} us, ratio {v:5.2f}  "
            f"({verdict('batch_over_physics')}; physics {'compiled' if r['batch_native_physics'] else 'via bindings'})")
        if "batch_bindings_over_physics" in r:
            say(f"    the same, physics through the bindings  {r['batch_bindings_us_per_env_step']:8.2f} us per env step, "
                f"ratio {r['batch_bindings_over_physics']:5.2f}")
        if "batch_threads_us_per_env_step" in r:
            say(f"  batch of {r['batch_envs']}, {r['batch_threads']} threads          "
                f"{r['batch_threads_us_per_env_step']:8.2f} us per env step, over 1-thread bare mj_step "
                f"{r['batch_threads_over_physics']:5.2f}, {r['batch_threads_speedup']:.2f}x the 1-thread batch")
    if not args.only_batch:
        _say_spine(r, say, verdict)
    _write(args, r, say)
    return 0


def _pacing_floor(args, r: dict, say) -> None:
    """``--pacing-floor S``: the real-time loop of ``haptic run --realtime`` with an empty tick."""
    from haptic.pacing import pacing_floor

    load0 = os.getloadavg()[0]
    st = pacing_floor(args.pacing_floor)
    r.update({
        "pacing_floor_duration_s": st.duration_s, "pacing_floor_ticks": st.ticks,
        "pacing_floor_deadline_misses": st.deadline_misses, "pacing_floor_miss_fraction": st.miss_fraction,
        "pacing_floor_jitter_p99_s": st.jitter_p99_s, "pacing_floor_jitter_max_s": st.jitter_max_s,
        "pacing_floor_worst_lateness_s": st.worst_lateness_s,
        "pacing_floor_load_average": [load0, os.getloadavg()[0]],
    })
    say(f"pacing floor: haptic.pacing.RealtimeLoop at 2500 Hz with haptic run --realtime's defaults (batches of "
        f"{st.batch_ticks}{st.spin_description()}) and an empty tick, {st.duration_s:.1f} s:")
    say(f"  deadline misses {st.deadline_misses} of {st.ticks} ({100 * st.miss_fraction:.3f} %) of 400 us deadlines; "
        f"wake-up jitter p99 {st.jitter_p99_s * 1e6:.1f} us, max {st.jitter_max_s * 1e3:.2f} ms; worst lateness "
        f"{st.worst_lateness_s * 1e3:.2f} ms (1-min load {load0:.2f} -> {os.getloadavg()[0]:.2f})")
    say("  no tick can miss fewer deadlines than this empty one on this machine without SCHED_FIFO")


def _say_spine(r: dict, say, verdict) -> None:
    say(f"  pulse loop (MuJoCo X, 1 physics step)   {r['loop_us_per_step']:8.2f} us, bare mj_step "
        f"{r['physics_us_per_step']:6.2f} us, ratio {r['loop_over_physics']:5.2f}  ({verdict('loop_over_physics')})")
    say(f"    the same, recording every tick (haptic pulses) {r['loop_recording_us_per_step']:5.2f} us, bare mj_step "
        f"{r['loop_recording_physics_us_per_step']:6.2f} us, ratio {r['loop_recording_over_physics']:5.2f}  "
        f"({verdict('loop_recording_over_physics')})")
    say(f"  master + hand (4 substeps)              {r['master_loop_us_per_step']:8.2f} us, bare mj_step "
        f"{r['master_physics_us_per_step']:6.2f} us, ratio {r['master_loop_over_physics']:5.2f}  "
        f"({verdict('master_loop_over_physics')})")
    if "bilateral_us_per_step" in r:
        say(f"  bilateral, master + slave + hand         {r['bilateral_us_per_step']:8.2f} us, bare mj_step "
            f"{r['physics_us_per_step_combined']:6.2f} us, ratio {r['bilateral_over_physics']:5.2f}  "
            f"({verdict('bilateral_over_physics')})")
    say(f"  6-axis force law (kernel call + lists)  {r['controller_us_per_step']:8.2f} us")
    say(f"  1-axis force law (law_step_one)         {r['axis_controller_us_per_step']:8.2f} us")
    say(f"  real-time factor of the pulse loop      {r['realtime_factor']:8.1f} x")
    if r.get("table1_wall_s") is not None:
        say(f"  full haptic table1 wall time            {r['table1_wall_s']:8.1f} s")


def _write(args, r: dict, say) -> None:
    if args.json:
        from haptic.cliutil import run_config_record, write_json

        r["config"] = run_config_record("bench", {"steps": args.steps, "rounds": args.rounds,
                                                  "bilateral": not args.no_bilateral, "table1": not args.no_table1,
                                                  "batch": args.batch, "threads": args.threads,
                                                  "only_batch": args.only_batch,
                                                  "pacing_floor_s": args.pacing_floor})
        if args.json == "-":
            write_json("-", r)
        else:
            Path(args.json).write_text(json.dumps(r, indent=2, default=str))
            say(f"wrote {args.json}")


def register(sub) -> None:
    p = sub.add_parser("bench", help="per-tick cost of the control spine against the physics it drives",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=10000, help="control ticks per measurement (default 10000, >= 300)")
    p.add_argument("--rounds", type=int, default=3, help="rounds, median reported (default 3)")
    p.add_argument("--no-bilateral", action="store_true", help="skip the bilateral configuration")
    p.add_argument("--no-table1", action="store_true", help="skip timing a full haptic table1")
    p.add_argument("--batch", type=int, default=0, metavar="N",
                   help="also time haptic.batch.BatchLoop over N bilateral loops (batch_* keys; e.g. 32)")
    p.add_argument("--threads", type=int, default=None, metavar="T",
                   help="physics threads of the all-threads batch figure (default: the CPU count)")
    p.add_argument("--only-batch", action="store_true", help="time the batch only (with --batch)")
    p.add_argument("--pacing-floor", type=float, default=None, metavar="S",
                   help="instead: run the real-time loop with an empty tick for S seconds and print its deadline "
                        "misses (the floor any haptic run --realtime meets on this machine)")
    p.add_argument("--json", default=None, metavar="PATH", help="write the figures as JSON ('-': standard output)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on standard error")
    p.set_defaults(func=_cmd)
