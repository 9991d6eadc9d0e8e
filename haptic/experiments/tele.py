"""``haptic tele-study``: the contact experiment across a delayed, lossy channel (docs/teleoperation.md).

Each run is ``haptic contact``'s pd_sm push (``haptic.experiments.contact.run_contact``) with the
slave on its own scene behind an in-process channel (``haptic.tele.channel``: the round-trip delay
split evenly, the loss on each direction) and one of the architectures of
``controllers.teleop`` (each designed for the declared delay: ``controllers.teleop.design``). The
table lists, per environment, loss, architecture and round-trip delay:

* k_felt: felt stiffness (slope of F_o against x_m in contact) and its ratio to alpha_f alpha_p k_env;
* stable: no limit cycle in the hold (hold p-p < 0.1 N + 5 % of the contact force), the master's
  safety net never left the compensator (a trip is the loop's own oscillation or saturation), no
  divergence;
* E_gen: the most energy the channel had generated at any tick (out minus in over both ports and
  all axes; <= 0 for a passive channel, up to the architecture's declared initial storage);
* drift: the slave (its own state, on its own time base) minus alpha_p x_m at the end of the hold
  and at the end of the run (after the retract).

``tele_run(architecture, delay_ms, loss, env, seed)`` is the per-run function (a plain function
returning a flat dict of metrics, usable from a sweep).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from haptic.tele.options import _channel, add_channel_arguments, channel_from_args, fraction

__all__ = ["tele_run", "fraction", "add_channel_arguments", "channel_from_args", "DELAYS_MS", "LOSSES",
           "register"]

#: The issue's grid: round-trip delays [ms] and loss fractions.
DELAYS_MS: tuple[float, ...] = (0.0, 2.0, 10.0, 50.0, 200.0)
LOSSES: tuple[float, ...] = (0.0, 0.05)
QUICK_DELAYS_MS: tuple[float, ...] = (0.0, 10.0, 50.0)


def tele_run(architecture: str, delay_ms: float, loss: float, env: str, seed: int = 0, *, mode: str = "pd_sm",
             jitter_ms: float = 0.0, variation_ms: float = 0.0, arch_params: dict | None = None) -> dict:
    """One contact run across the channel; a flat dict of metrics (module docstring)."""
    from haptic.experiments.contact import run_contact

    r = run_contact(mode, env, architecture=architecture,
                    channel=_channel(delay_ms, loss, jitter_ms=jitter_ms, variation_ms=variation_ms, seed=seed),
                    arch_params=arch_params)
    return flatten(r, delay_ms=delay_ms, loss=loss, seed=seed)


def flatten(r: dict, *, delay_ms: float, loss: float, seed: int) -> dict:
    """A ``run_contact`` row with its ``tele`` entry as one flat dict (the study's row)."""
    t = r["tele"]
    diverged = bool(t.get("diverged"))
    lc_free = bool(r["limit_cycle_free"]) and not diverged
    net = int(r.get("net_level_max", 0)) if not diverged else 2
    counters = t.get("counters", {})
    k_felt = r["k_felt_n_per_m"]
    return {
        "architecture": t["architecture"],
        "delay_ms": float(delay_ms),
        "loss": float(loss),
        "environment": r["environment"],
        "seed": int(seed),
        "mode": r["mode"],
        "arch_params": t.get("arch_params", {}),
        "k_felt_n_per_m": k_felt,
        "k_ideal_n_per_m": r["k_ideal_n_per_m"],
        "k_ratio": k_felt / r["k_ideal_n_per_m"] if math.isfinite(k_felt) else math.nan,
        "limit_cycle_free": lc_free,
        "net_level_max": net,
        "diverged": diverged,
        "stable": lc_free and net == 0,
        "hold_force_p2p_n": r["hold_force_p2p_n"],
        "max_operator_force_n": r["max_operator_force_n"],
        "energy_generated_max_j": t.get("channel_energy_generated_max_j", math.nan),
        "energy_generated_end_j": t.get("channel_energy_generated_j", math.nan),
        "energy_in_j": t.get("channel_energy_in_j", math.nan),
        "passive": bool(t.get("passive")),
        "drift_hold_end_m": t.get("drift_hold_end_m", math.nan),
        "drift_end_m": t.get("drift_end_m", math.nan),
        "slave_tracking_rms_m": t.get("slave_tracking_rms_m", math.nan),
        "force_error_rms_n": t.get("force_error_rms_n", math.nan),
        "pc_dissipated_j": t.get("pc_dissipated_j", 0.0),
        "lost_down": counters.get("down", {}).get("lost", 0),
        "lost_up": counters.get("up", {}).get("lost", 0),
        "sent_down": counters.get("down", {}).get("sent", 0),
        "sent_up": counters.get("up", {}).get("sent", 0),
    }


# --------------------------------------------------------------------------- the study
def _task(t):
    arch, d, loss, env, seed = t
    return tele_run(arch, d, loss, env, seed)


def _fmt(x: float, scale: float = 1.0, w: int = 8, p: int = 1) -> str:
    return f"{x * scale:{w}.{p}f}" if isinstance(x, (int, float)) and math.isfinite(x) else f"{'--':>{w}s}"


def table(rows: list[dict]) -> list[str]:
    """The study's table (one line per run) and the verdicts under it."""
    hdr = (f"{'env':6s} {'loss':>4s} {'architecture':17s} {'RTT ms':>6s} {'k_felt':>7s} {'k/ideal':>7s} {'stable':>6s} "
           f"{'LC-free':>7s} {'net':>3s} {'E_gen mJ':>9s} {'E_in mJ':>8s} {'drift hold nm':>13s} {'drift end nm':>12s} "
           f"{'lost d/u':>9s}")
    out = [hdr, "-" * len(hdr)]
    for r in rows:
        out.append(
            f"{r['environment']:6s} {r['loss'] * 100:3.0f}% {r['architecture']:17s} {r['delay_ms']:6.0f} "
            f"{_fmt(r['k_felt_n_per_m'], 1, 7, 0)} {_fmt(r['k_ratio'], 100, 6, 1)}% {'yes' if r['stable'] else 'NO':>6s} "
            f"{'yes' if r['limit_cycle_free'] else 'NO':>7s} {r['net_level_max']:3d} "
            f"{_fmt(r['energy_generated_max_j'], 1e3, 9, 3)} {_fmt(r['energy_in_j'], 1e3, 8, 0)} "
            f"{_fmt(r['drift_hold_end_m'], 1e9, 13, 1)} {_fmt(r['drift_end_m'], 1e9, 12, 1)} "
            f"{r['lost_down']:4d}/{r['lost_up']:<4d}")
    return out


def verdicts(rows: list[dict]) -> list[str]:
    """position-force's stability limit per environment and loss; whether each passive architecture
    was stable and passive at every delay."""
    out = []
    groups = sorted({(r["environment"], r["loss"]) for r in rows})
    for env, loss in groups:
        pf = sorted((r for r in rows if r["architecture"] == "position-force" and r["environment"] == env
                     and r["loss"] == loss), key=lambda r: r["delay_ms"])
        if pf:
            bad = [r["delay_ms"] for r in pf if not r["stable"]]
            good = [r["delay_ms"] for r in pf if r["stable"] and (not bad or r["delay_ms"] < bad[0])]
            if bad:
                out.append(f"position-force, {env}, loss {loss * 100:.0f} %: stability limit between "
                           f"{max(good) if good else 0:g} ms (stable) and {bad[0]:g} ms round trip (not stable)")
            else:
                out.append(f"position-force, {env}, loss {loss * 100:.0f} %: stable at every delay tested "
                           f"(up to {pf[-1]['delay_ms']:g} ms)")
    for arch in sorted({r["architecture"] for r in rows} - {"position-force"}):
        rs = [r for r in rows if r["architecture"] == arch]
        unstable = [f"{r['environment']}/{r['loss'] * 100:.0f}%/{r['delay_ms']:g} ms" for r in rs if not r["stable"]]
        active = [f"{r['environment']}/{r['loss'] * 100:.0f}%/{r['delay_ms']:g} ms ({r['energy_generated_max_j'] * 1e3:.3f} mJ)"
                  for r in rs if not r["passive"]]
        out.append(f"{arch}: {'stable in all ' + str(len(rs)) + ' runs' if not unstable else 'NOT stable at ' + ', '.join(unstable)}; "
                   f"{'channel passive in all runs' if not active else 'channel generated energy at ' + ', '.join(active)}")
    return out


_LEGEND = """\
k_felt: slope of F_o against x_m over the contact samples [N/m], ideal alpha_f alpha_p k_env = 1000 N/m. stable: hold p-p
  < 0.1 N + 5 % of the contact force, the safety net stayed at the compensator (net: highest level, 0 pd_sm, 1 PD, 2 off)
  and no divergence. E_gen: the most energy the channel had generated at any tick, out minus in over both ports
  and all axes (passive: <= 1e-9 J; passivity: <= its declared initial storage, 2 x 6 x energy_tol_j). E_in: energy
  into the channel. drift: slave (its own state) minus alpha_p x_m on the push axis at the end of the hold and
  after the retract [nm, slave units]. lost d/u: messages lost down / up."""


def plot(rows: list[dict], out_dir: Path) -> list[Path]:
    """felt stiffness and |drift at the end of the hold| vs round-trip delay, per architecture."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({r["environment"] for r in rows})
    fig, axes = plt.subplots(2, len(envs), figsize=(6 * len(envs), 7), squeeze=False, sharex=True)
    for j, env in enumerate(envs):
        for arch in sorted({r["architecture"] for r in rows}):
            for loss, style in ((0.0, "-o"), (0.05, "--s")):
                rs = sorted((r for r in rows if r["environment"] == env and r["architecture"] == arch
                             and abs(r["loss"] - loss) < 1e-12), key=lambda r: r["delay_ms"])
                if not rs:
                    continue
                d = [r["delay_ms"] for r in rs]
                k = [r["k_felt_n_per_m"] if r["stable"] else math.nan for r in rs]
                dr = [abs(r["drift_hold_end_m"]) * 1e9 for r in rs]
                lbl = f"{arch}, loss {loss * 100:.0f} %"
                axes[0, j].plot(d, k, style, label=lbl)
                axes[1, j].plot(d, dr, style, label=lbl)
        axes[0, j].axhline(1000.0, color="k", lw=0.8)
        axes[0, j].set_title(f"{env}: felt stiffness (unstable runs left out)")
        axes[0, j].set_ylabel("k_felt [N/m]")
        axes[1, j].set_title(f"{env}: |drift| at the end of the hold")
        axes[1, j].set_ylabel("drift [nm]")
        axes[1, j].set_yscale("symlog", linthresh=10.0)
        axes[1, j].set_ylim(bottom=0.0)
        for a in axes[:, j]:
            a.set_xscale("symlog", linthresh=1.0)
            a.grid(True, which="both", alpha=0.3)
        axes[1, j].set_xlabel("round-trip delay [ms]")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "tele_study.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return [path]


def _cmd(args: argparse.Namespace) -> int:
    from controllers.teleop import ARCHITECTURES
    from haptic.cliutil import Progress, check_output_dir, check_output_file, record_params, run_config_record, write_json

    check_output_file("--json", args.json)
    check_output_dir("--plot", args.plot)
    delays = tuple(args.delays_ms) if args.delays_ms else (QUICK_DELAYS_MS if args.quick else DELAYS_MS)
    losses = tuple(args.losses) if args.losses else ((0.0,) if args.quick else LOSSES)
    envs = ("wall",) if (args.quick and args.env == "all") else (("wall", "sample") if args.env == "all" else (args.env,))
    archs = tuple(args.architectures) if args.architectures else tuple(ARCHITECTURES)
    tasks = [(a, d, l, e, args.seed) for e in envs for l in losses for a in archs for d in delays]
    progress = Progress(len(tasks), "haptic tele-study: runs", quiet=args.quiet, delay_s=0.0)
    rows = []
    if args.jobs > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(args.jobs) as pool:
            for r in pool.imap(_task, tasks):
                rows.append(r)
                progress.advance(1, f"{r['environment']} {r['architecture']} {r['delay_ms']:g} ms")
    else:
        for t in tasks:
            r = _task(t)
            rows.append(r)
            progress.advance(1, f"{r['environment']} {r['architecture']} {r['delay_ms']:g} ms")
    progress.close()
    print("\n".join(table(rows)))
    print(_LEGEND)
    print("\n".join(verdicts(rows)))
    if args.plot:
        for p in plot(rows, Path(args.plot)):
            print(f"wrote {p}")
    if args.json:
        cfg = run_config_record("tele-study", record_params(args))
        write_json(args.json, {"config": cfg, "rows": rows})
    return 0


def register(subparsers) -> None:
    """Add ``haptic tele-study``."""
    from controllers.teleop import ARCHITECTURES
    from haptic.cliutil import (
        ArgumentDefaultsRawFormatter,
        add_json_option,
        add_quiet_option,
        help_text,
        nonnegative_float,
        nonnegative_int,
        positive_int,
    )

    p = subparsers.add_parser("tele-study", help="contact across a delayed, lossy channel: delay x loss x environment x architecture",
                              description=help_text(__doc__), formatter_class=ArgumentDefaultsRawFormatter)
    p.add_argument("--quick", action="store_true",
                   help=f"a subset: the wall, loss 0, round trips {', '.join(f'{d:g}' for d in QUICK_DELAYS_MS)} ms")
    p.add_argument("--delays-ms", type=nonnegative_float, nargs="+", default=None,
                   help=f"round-trip delays [ms] (default {' '.join(f'{d:g}' for d in DELAYS_MS)})")
    p.add_argument("--losses", type=fraction, nargs="+", default=None,
                   help=f"loss fractions (default {' '.join(f'{x:g}' for x in LOSSES)})")
    p.add_argument("--env", choices=("all", "wall", "sample"), default="all", help="environment")
    p.add_argument("--architectures", choices=tuple(ARCHITECTURES), nargs="+", default=None,
                   help="architectures (default: all)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="channel seed")
    p.add_argument("--jobs", type=positive_int, default=1, help="worker processes")
    p.add_argument("--plot", default=None, metavar="DIR", help="write tele_study.png (felt stiffness and drift vs delay) into DIR")
    add_json_option(p, "the rows (one per run)")
    add_quiet_option(p)
    p.set_defaults(func=_cmd)
