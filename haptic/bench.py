"""``haptic bench``: per-step costs measured in one run, as ratios (the machines are noisy).

Figures (microseconds per 0.4 ms control step, medians over ``--rounds`` interleaved rounds):

* ``physics_us_per_step``: bare ``mj_step`` of the master scene for one control period, at the
  timestep the pulse runs use (``MUJOCO_IMPLICIT_TIMESTEP_S``, one step), constant controls, the
  ``stiction`` law's frictionloss in the model;
* ``controller_us_per_step``: the 6-axis ``ModelFollowingCompensator`` (numpy) step;
  ``axis_controller_us_per_step``: the single-axis plain-float twin;
* ``loop_us_per_step``: the full pulse loop on the X axis of the MuJoCo master (square F_in,
  compensator, MasterSim with its Stribeck schedule, logging into preallocated arrays);
* ``loop_over_physics`` and ``realtime_factor`` = Ts / loop time (targets: <= 3 and >= 20).

When the bilateral loop exists: ``bilateral_us_per_step`` and ``bilateral_over_physics`` on the
combined master + slave scene, and ``table1_wall_s`` for a full ``haptic table1``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from haptic.params import CONTROL_PERIOD_S, PAPER_COMPENSATOR, REFERENCE_AXES, ROBUST_COMPENSATOR

__all__ = ["run_bench", "register"]


def _time_physics(n: int) -> float:
    import mujoco

    from haptic.master import MasterSim

    from haptic.experiments.pulses import MUJOCO_IMPLICIT_TIMESTEP_S

    sim = MasterSim(friction="stiction", physics_timestep_s=MUJOCO_IMPLICIT_TIMESTEP_S)
    m, d, k = sim.model, sim.data, sim.n_substeps
    d.ctrl[:] = 0.0
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(m, d, k)
    return (time.perf_counter() - t0) / n


def _time_controller(n: int) -> tuple[float, float]:
    from controllers import AxisModelFollowing, ModelFollowingCompensator

    vec = ModelFollowingCompensator(ROBUST_COMPENSATOR, list(REFERENCE_AXES), CONTROL_PERIOD_S, n_axes=6)
    f = np.full(6, 0.01)
    x = np.zeros(6)
    t0 = time.perf_counter()
    for k in range(n):
        x += 1e-6
        vec.step(f, x)
    t_vec = (time.perf_counter() - t0) / n
    sca = AxisModelFollowing(PAPER_COMPENSATOR, REFERENCE_AXES[0], CONTROL_PERIOD_S)
    xs = 0.0
    t0 = time.perf_counter()
    for k in range(n):
        xs += 1e-6
        sca.step(0.01, xs)
    return t_vec, (time.perf_counter() - t0) / n


def _time_loop(n: int) -> float:
    from haptic.experiments.pulses import make_plant, run_pulse

    plant = make_plant("mujoco", friction="stiction")
    period = 2.0
    n_periods = max(2, int(round(n * CONTROL_PERIOD_S / period)))
    r = run_pulse(plant, 0.01, compensator=ROBUST_COMPENSATOR, period_s=period, n_periods=n_periods,
                  keep_signals=False)
    return r.wall_s / int(round(n_periods * period / CONTROL_PERIOD_S))


def run_bench(n_steps: int = 10000, rounds: int = 3, *, with_bilateral: bool = True, with_table1: bool = True) -> dict:
    """Measure the figures above; returns a dict with the JSON keys."""
    phys, ctrl, actrl, loop = [], [], [], []
    for _ in range(rounds):
        phys.append(_time_physics(n_steps))
        c, a = _time_controller(n_steps)
        ctrl.append(c)
        actrl.append(a)
        loop.append(_time_loop(n_steps))
    med = statistics.median
    out = {
        "control_period_s": CONTROL_PERIOD_S,
        "n_steps": n_steps,
        "rounds": rounds,
        "physics_us_per_step": med(phys) * 1e6,
        "controller_us_per_step": med(ctrl) * 1e6,
        "axis_controller_us_per_step": med(actrl) * 1e6,
        "loop_us_per_step": med(loop) * 1e6,
    }
    out["loop_over_physics"] = out["loop_us_per_step"] / out["physics_us_per_step"]
    out["realtime_factor"] = CONTROL_PERIOD_S * 1e6 / out["loop_us_per_step"]
    if with_bilateral:
        try:
            from haptic.bilateral import bench_bilateral
        except ImportError:
            out["bilateral"] = "not available in this checkout"
        else:
            b = bench_bilateral(n_steps)
            # Its own step count and substeps are reported under bilateral_* names.
            out.update({(k if k.startswith(("bilateral", "physics_us_per_step_combined")) else f"bilateral_{k}"): v
                        for k, v in b.items()})
    if with_table1:
        try:
            from haptic.experiments.table1 import run_table1
        except ImportError:
            out["table1_wall_s"] = None
        else:
            t0 = time.perf_counter()
            run_table1()
            out["table1_wall_s"] = time.perf_counter() - t0
    return out


def _cmd(args) -> int:
    if args.steps < 100 or args.rounds < 1:
        raise ValueError(f"--steps must be >= 100 and --rounds >= 1, got {args.steps!r} / {args.rounds!r}")
    r = run_bench(args.steps, args.rounds, with_bilateral=not args.no_bilateral, with_table1=not args.no_table1)
    print(f"per 0.4 ms control step, median of {r['rounds']} interleaved rounds of {r['n_steps']} steps:")
    print(f"  bare mj_step of the master scene     {r['physics_us_per_step']:8.2f} us")
    print(f"  6-axis controller step (numpy)       {r['controller_us_per_step']:8.2f} us")
    print(f"  1-axis controller step (floats)      {r['axis_controller_us_per_step']:8.2f} us")
    print(f"  full pulse-loop step (MuJoCo X)      {r['loop_us_per_step']:8.2f} us")
    print(f"  loop / bare physics                  {r['loop_over_physics']:8.2f}   (target <= 3)")
    print(f"  real-time factor of the pulse loop   {r['realtime_factor']:8.1f} x (target >= 20)")
    if "bilateral_us_per_step" in r:
        print(f"  bare mj_step, master + slave scene   {r['physics_us_per_step_combined']:8.2f} us")
        print(f"  bilateral step (master + slave)      {r['bilateral_us_per_step']:8.2f} us")
        print(f"  bilateral / bare physics (combined)  {r['bilateral_over_physics']:8.2f}   (target <= 3)")
    if r.get("table1_wall_s") is not None:
        print(f"  full haptic table1 wall time         {r['table1_wall_s']:8.1f} s (target < 30)")
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2, default=str))
        print(f"wrote {args.json}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("bench", help="per-step cost of physics, controller and loops",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=10000, help="control steps per measurement")
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds (median reported)")
    p.add_argument("--no-bilateral", action="store_true", help="skip the bilateral-step figures")
    p.add_argument("--no-table1", action="store_true", help="skip timing a full table1")
    p.add_argument("--json", default=None, metavar="PATH")
    p.set_defaults(func=_cmd)
