"""``haptic sweep``: the command line of the study runner (``register``, ``main``)."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from haptic.sweep.journal import JOURNAL
from haptic.sweep.outputs import text_maps
from haptic.sweep.runner import SCALING_BLOCKS, _engine, _ray_start, run_study
from haptic.sweep.spec import StudySpec, expand_points, load_spec, preset_names, preset_spec


# ---------------------------------------------------------------------------------------------
# Command line


def _print_summary(res: dict, file, spec: StudySpec | None = None) -> None:
    s = res["statistics"]["all"]
    print(f"study {res['study']}: {res['n_finished']}/{res['n_points']} runs finished "
          f"({res['n_computed']} computed now, {res['n_skipped']} already in the journal) on "
          f"{res['engine']} x {res['workers']}; wall {res['wall_s']:.1f} s"
          + (f", {res['runs_per_s']:.2f} runs/s" if res["runs_per_s"] else ""), file=file)
    fm = s["felt_max_n"]
    if fm["median"] is not None:
        print(f"PD+SM felt max (X/Y/Z) median {fm['median']:.3f} N, p95 {fm['p95']:.3f} N; failure rate "
              f"{s['failure_rate'] * 100:.1f} % ({res['criterion']})", file=file)
    for d, b in res["statistics"].get("by_design", {}).items():
        if b["felt_max_n"]["median"] is not None:
            print(f"  design {d}: felt max median {b['felt_max_n']['median']:.3f} N, p95 {b['felt_max_n']['p95']:.3f} N,"
                  f" failure rate {b['failure_rate'] * 100:.1f} %, limit cycles {b['limit_cycle_rate'] * 100:.0f} %",
                  file=file)
    for line in text_maps(spec, res["runs"]) if spec is not None else ():
        print(line, file=file)
    for k, v in res["files"].items():
        for p in v if isinstance(v, list) else [v]:
            print(f"wrote {p}", file=file)


def _spec_from_args(args) -> StudySpec:
    if args.spec and args.preset:
        raise ValueError("give --spec FILE or --preset NAME, not both")
    spec = load_spec(args.spec) if args.spec else preset_spec(args.preset or "default-envelope")
    if args.runs is not None:
        spec = spec.with_runs(args.runs)
    if args.seed is not None:
        spec = spec.with_seed(args.seed)
    return spec


def _scaling_check(args, spec: StudySpec) -> int:
    """Run ``spec`` fresh with 1 worker and with ``--workers``; print wall, runs/s, efficiency.

    The machine may be shared, so the two configurations alternate in ``SCALING_BLOCKS`` blocks
    (1 worker: first block of points, N workers: the same block, 1 worker: the next, ...), each
    block a resumed call of ``run_study`` on its own journal: both see the same load over time.
    Each configuration's wall time is the sum of its blocks. With Ray, one local instance with the
    larger CPU count is started once and serves both (at most w tasks in flight); the process pool
    is started per block (a fork, milliseconds).
    """
    out = Path(args.out)
    n = len(expand_points(spec))
    block = math.ceil(n / SCALING_BLOCKS)
    counts = sorted({1, args.workers})
    wall = {w: 0.0 for w in counts}
    done = {w: 0 for w in counts}
    cpu_s = {w: 0.0 for w in counts}
    run_cpu_s = {w: 0.0 for w in counts}
    load = [os.getloadavg()[0]]
    for w in counts:
        if (out / f"workers{w}" / JOURNAL).exists():
            (out / f"workers{w}" / JOURNAL).unlink()  # a scaling check times fresh runs
    # One Ray instance with the larger CPU count serves both configurations (at most w tasks in
    # flight): no engine start per block, and the same worker processes for both.
    own_ray = _engine(args.engine, args.address) == "ray" and _ray_start(counts[-1], args.address)
    try:
        _scaling_blocks(args, spec, out, n, block, counts, wall, done, cpu_s, run_cpu_s, load)
    finally:
        if own_ray:
            import ray

            ray.shutdown()
    engine = "ray" if _engine(args.engine, args.address) == "ray" else args.engine
    _scaling_report(args, spec, n, counts, wall, done, cpu_s, run_cpu_s, load, engine)
    return 0


def _scaling_blocks(args, spec, out, n, block, counts, wall, done, cpu_s, run_cpu_s, load) -> None:
    while any(done[w] < n for w in counts):
        for w in counts:
            r = run_study(spec, out / f"workers{w}", workers=w, engine=args.engine, address=args.address,
                          quiet=True, max_runs=block, maps=False, batch_size=args.batch_size)
            wall[w] += r["wall_s"]
            done[w] += r["n_computed"]
            cpu_s[w] = sum(x["wall_s"] for x in r["runs"])
            run_cpu_s[w] = sum(x.get("cpu_s", 0.0) for x in r["runs"])
            load.append(os.getloadavg()[0])
            if not args.quiet:
                print(f"  {w} worker(s): {done[w]}/{n} runs, {wall[w]:.1f} s so far (load {load[-1]:.2f})",
                      file=sys.stderr, flush=True)


def _scaling_report(args, spec, n, counts, wall, done, cpu_s, run_cpu_s, load, engine) -> None:
    rate = {w: done[w] / wall[w] for w in counts}
    for w in counts:
        print(f"{w} worker(s): {done[w]} runs, wall {wall[w]:.1f} s, {rate[w]:.3f} runs/s, mean run "
              f"{cpu_s[w] / done[w]:.2f} s wall / {run_cpu_s[w] / done[w]:.2f} s CPU; the runs got "
              f"{run_cpu_s[w] / wall[w]:.2f} of the {w} CPU(s) asked for")
    wn = counts[-1]
    eff = rate[wn] / rate[1] / wn if wn > 1 else 1.0
    print(f"scaling efficiency 1 -> {wn} workers: {eff:.2f} (runs/s {rate[1]:.3f} -> {rate[wn]:.3f}; engine {engine}; "
          f"{os.cpu_count()} CPUs; 1-min load average {min(load):.2f}-{max(load):.2f} during the check)")
    # Work per run at N workers against 1: below 1 if parallel runs slow each other (memory, caches,
    # engine overhead); the wall-time efficiency above also drops when other jobs hold the CPUs.
    eff_cpu = (run_cpu_s[1] / done[1]) / (run_cpu_s[wn] / done[wn])
    print(f"CPU time per run 1 -> {wn} workers: {run_cpu_s[1] / done[1]:.2f} -> {run_cpu_s[wn] / done[wn]:.2f} s "
          f"(per-run efficiency {eff_cpu:.2f}); CPUs the runs got: {run_cpu_s[1] / wall[1]:.2f} -> "
          f"{run_cpu_s[wn] / wall[wn]:.2f} of {wn}")
    if args.json:
        doc = {"study": spec.name, "n_runs": n, "engine": engine, "blocks": SCALING_BLOCKS, "efficiency": eff,
               "cpu_time_efficiency": eff_cpu,
               "by_workers": {str(w): {"wall_s": wall[w], "runs_per_s": rate[w], "n_runs": done[w],
                                       "mean_run_wall_s": cpu_s[w] / done[w],
                                       "mean_run_cpu_s": run_cpu_s[w] / done[w],
                                       "cpus_used": run_cpu_s[w] / wall[w]} for w in counts},
               "loadavg_1min": load, "cpu_count": os.cpu_count()}
        _dump(doc, args.json)


def _dump(doc: dict, dest: str) -> None:
    text = json.dumps(doc, indent=2, allow_nan=False)
    if dest == "-":
        from haptic.cliutil import json_stdout

        out = json_stdout()  # the real standard output, also while haptic.cli sends prints to stderr
        out.write(text + "\n")
        out.flush()
    else:
        Path(dest).write_text(text)


def _cmd(args: argparse.Namespace) -> int:
    if args.list_presets:
        for n in preset_names():
            s = preset_spec(n)
            print(f"{n:18s} {len(expand_points(s)):4d} points  {s.description}")
        return 0
    if not args.out:
        raise ValueError("--out DIR is required (the journal, tables, summary and maps go there)")
    # the study creates --out and missing parents, but a file on the way is a one-line error
    for q in (Path(args.out), *Path(args.out).parents):
        if q.exists():
            if not q.is_dir():
                raise ValueError(f"--out {args.out!r}: {str(q)!r} is a file, not a directory")
            from haptic.cliutil import check_output_tree

            check_output_tree("--out", Path(args.out) / JOURNAL)  # writable, before Ray or a pool starts
            break
    if args.json and args.json != "-":
        from haptic.cliutil import check_output_file

        check_output_file("--json", args.json)
    spec = _spec_from_args(args)
    if args.scaling_check:
        return _scaling_check(args, spec)
    res = run_study(spec, args.out, workers=args.workers, engine=args.engine, address=args.address,
                    quiet=args.quiet, max_runs=args.max_runs, maps=not args.no_maps, batch_size=args.batch_size)
    _print_summary(res, sys.stderr if args.json == "-" else sys.stdout, spec)
    if args.json:
        _dump(res, args.json)
        if args.json != "-":
            print(f"wrote {args.json}")
    return 0 if res["complete"] or args.max_runs is not None else 1


def register(subparsers) -> None:
    """Add ``haptic sweep``."""
    from haptic.cliutil import nonnegative_int, positive_int

    p = subparsers.add_parser(
        "sweep", help="robustness study (grid / Monte Carlo) over plant, hand and design, on Ray or a process pool",
        description="Run a robustness study declared in a TOML/JSON file or by preset; resumable (docs/sweep.md).",
    )
    p.add_argument("--spec", metavar="FILE", help="study file (.toml or .json)")
    p.add_argument("--preset", metavar="NAME", help="bundled study (default: default-envelope; --list-presets)")
    p.add_argument("--list-presets", action="store_true", help="list the bundled studies and exit")
    d = preset_spec("default-envelope")
    p.add_argument("--runs", type=positive_int, default=None,
                   help=f"Monte Carlo samples (default: the study's own; default-envelope: {d.runs})")
    p.add_argument("--seed", type=int, default=None,
                   help=f"Monte Carlo seed (default: the study's own; default-envelope: {d.seed})")
    p.add_argument("--workers", type=positive_int, default=2, help="parallel workers on this machine (default 2)")
    p.add_argument("--engine", choices=("auto", "ray", "process", "serial"), default="auto",
                   help="auto: Ray when installed, else a process pool (default)")
    p.add_argument("--address", default=None, help="Ray cluster: auto or ray://HOST:PORT (default: local)")
    p.add_argument("--out", metavar="DIR", help="output folder; an existing journal there is resumed")
    p.add_argument("--json", metavar="F", help="write the result (runs, wall_s, runs_per_s, statistics) as JSON; - for stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--batch-size", type=positive_int, default=None, metavar="N",
                   help="points per task, stepped together by haptic.batch (default: the spec's, else automatic: "
                        "<= 32, a whole number of tasks per worker; 1: one loop per point)")
    p.add_argument("--max-runs", type=nonnegative_int, default=None, help="stop after this many new runs (resume later)")
    p.add_argument("--no-maps", action="store_true", help="skip the PNG maps")
    p.add_argument("--scaling-check", action="store_true",
                   help="run the study fresh with 1 and with --workers workers; print runs/s and the efficiency")
    p.set_defaults(func=_cmd)


def main(argv: list[str] | None = None) -> int:
    """``python -m haptic.sweep ...``: the same command without the other sub-commands' imports."""
    parser = argparse.ArgumentParser(prog="haptic")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["sweep", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"haptic: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("haptic: interrupted (finished runs are in the journal; run again to resume)", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
