"""Running points: one point (``run_point``), a batch of points in ``haptic.batch.BatchLoop``
(``run_batch``), and a study (``run_study``) through an engine (serial, process pool, Ray) with
its journal (``runs.jsonl``, resumable)."""

from __future__ import annotations

import concurrent.futures as cf
import importlib.util
import math
import multiprocessing
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from haptic.metrics import point_metrics
from haptic.sweep.journal import JOURNAL, RECORD_VERSION, _Journal, read_journal
from haptic.sweep.outputs import _versions, _write_outputs, statistics
from haptic.sweep.points import build_axes, build_params, build_trajectory
from haptic.sweep.spec import StudySpec, expand_points, point_id


def _new_record(point: dict) -> dict[str, Any]:
    return {"id": point_id(point), "version": RECORD_VERSION, "params": point, "metrics": None, "error": None}


def _close_record(rec: dict, t0: float, c0: float) -> dict:
    rec["wall_s"] = time.perf_counter() - t0
    rec["cpu_s"] = time.process_time() - c0  # CPU time the run got: wall_s / cpu_s shows a shared machine
    rec["pid"] = os.getpid()
    return rec


#: What a run's failure can be (an unstable configuration, an unreachable path): kept in ``error``.
_RUN_ERRORS = (ValueError, FloatingPointError, ArithmeticError)


def run_point(point: dict) -> dict:
    """Run one point; return its journal record.

    Returns:
        ``{"id", "version", "params", "metrics", "error", "wall_s", "cpu_s", "pid"}``; ``metrics``
        holds every name of ``METRIC_NAMES`` (None where it does not apply, e.g. ``ratio_*``
        without ``compare_pd``).
        An exception in the simulation (an unstable configuration, an unreachable path) is caught:
        ``error`` holds its type and message and ``metrics`` is None.
    """
    t0 = time.perf_counter()
    c0 = time.process_time()
    rec = _new_record(point)
    if point.get("experiment", "spiral") == "tele-contact":
        return _close_record(_run_tele(point, rec, t0), t0, c0)
    try:
        loop = _build_loop(point, "pd_sm")
        log = loop.run()
        log_pd = _build_loop(point, "pd").run() if point["compare_pd"] else None
        m = point_metrics(point, log, np.asarray(loop.sim.motor_limit), log_pd)
        m["sim_wall_s"] = time.perf_counter() - t0
        rec["metrics"] = m
    except _RUN_ERRORS as exc:
        rec["error"] = f"{type(exc).__name__}: {exc}"
    return _close_record(rec, t0, c0)


def _run_tele(point: dict, rec: dict, t0: float) -> dict:
    """A ``tele-contact`` point: ``haptic tele-study``'s run (pd_sm, the slave across the channel)."""
    from haptic.experiments.tele import tele_run
    from haptic.metrics import tele_point_metrics

    try:
        row = tele_run(point["architecture"], point["round_trip_ms"], point["loss"], point["environment"],
                       point["channel_seed"])
        m = tele_point_metrics(row)
        m["sim_wall_s"] = time.perf_counter() - t0
        rec["metrics"] = m
    except _RUN_ERRORS as exc:
        rec["error"] = f"{type(exc).__name__}: {exc}"
    return rec


#: The signals a sweep's metrics read (``point_metrics``): what a batched run records.
METRIC_SIGNALS: tuple[str, ...] = ("f_o", "f_act", "x_m", "x_d")


def _build_loop(point: dict, mode: str):
    from haptic.bilateral import FREE_SPACE, BilateralLoop
    from haptic.master import MasterSim

    params = build_params(point, mode)
    sim = MasterSim(friction=params.friction, scene="scene.xml", axes=build_axes(point))
    return BilateralLoop(params, build_trajectory(point), sim=sim, environment=FREE_SPACE)


def _run_batched(loops: dict[int, Any]) -> dict[int, Any]:
    """Run ``{index: loop}`` through ``haptic.batch.BatchLoop``, one batch per compatible group."""
    from haptic.batch import BatchLoop, batch_key

    groups: dict[tuple, list[int]] = {}
    for i, lp in loops.items():
        groups.setdefault(batch_key(lp), []).append(i)
    out: dict[int, Any] = {}
    for idx in groups.values():
        batch = BatchLoop([loops[i] for i in idx])
        try:
            for i, r in zip(idx, batch.run(signals=METRIC_SIGNALS)):
                out[i] = (r, np.asarray(loops[i].sim.motor_limit))
        finally:
            batch.close()
    return out


def run_batch(points: list[dict], *, batched: bool | None = None) -> list[dict]:
    """Run ``points``; return one record each, in order, the same records ``run_point`` gives.

    With more than one point (or ``batched=True``) the points' loops run together in
    ``haptic.batch.BatchLoop`` (N environments, controllers over (N, 6)): the same numbers, bit for
    bit, at about two thirds of a single loop's cost per run (``haptic bench --batch``).
    ``wall_s``/``cpu_s``/``sim_wall_s`` of a batched record are the batch's divided by its runs.
    """
    if any(p.get("experiment", "spiral") != "spiral" for p in points):
        # tele-contact points run one by one (their slave is on its own scene behind a channel,
        # which the batch does not model); the spiral points of the same batch still go together
        tele = {i for i, p in enumerate(points) if p.get("experiment", "spiral") != "spiral"}
        rest = [p for i, p in enumerate(points) if i not in tele]
        done = iter(run_batch(rest, batched=batched) if rest else [])
        return [run_point(p) if i in tele else next(done) for i, p in enumerate(points)]
    if batched is None:
        batched = len(points) > 1
    if not batched:
        return [run_point(p) for p in points]
    t0 = time.perf_counter()
    c0 = time.process_time()
    recs = [_new_record(p) for p in points]

    def build(mode: str, which) -> dict[int, Any]:
        loops: dict[int, Any] = {}
        for i in which:
            try:
                loops[i] = _build_loop(points[i], mode)
            except _RUN_ERRORS as exc:
                recs[i]["error"] = f"{type(exc).__name__}: {exc}"
        return loops

    # PD + SM first, then PD for the points that compare with it: one batch's models at a time
    res_sm = _run_batched(build("pd_sm", range(len(points))))
    res_pd = _run_batched(build("pd", [i for i, (r, _) in res_sm.items()
                                       if points[i]["compare_pd"] and not isinstance(r, Exception)]))
    for i in res_sm:
        if recs[i]["error"] is not None:
            continue
        r, limit = res_sm[i]
        rp = res_pd[i][0] if i in res_pd else None
        err = r if isinstance(r, Exception) else (rp if isinstance(rp, Exception) else None)
        if err is not None:
            recs[i]["error"] = f"{type(err).__name__}: {err}"
            continue
        try:
            recs[i]["metrics"] = point_metrics(points[i], r, limit, rp)
        except _RUN_ERRORS as exc:
            recs[i]["error"] = f"{type(exc).__name__}: {exc}"
    share = 1.0 / max(1, len(points))
    wall, cpu = (time.perf_counter() - t0) * share, (time.process_time() - c0) * share
    for r in recs:
        if r["metrics"] is not None:
            r["metrics"]["sim_wall_s"] = wall
        r["wall_s"], r["cpu_s"], r["pid"] = wall, cpu, os.getpid()
    return recs


# ---------------------------------------------------------------------------------------------
# Journal, engines, study

#: ``--scaling-check``: the two worker counts alternate in this many blocks of points.
SCALING_BLOCKS: int = 5


def _engine(engine: str, address: str | None) -> str:
    if engine not in ("auto", "ray", "process", "serial"):
        raise ValueError(f"unknown engine {engine!r}; choose auto, ray, process or serial")
    if address and engine not in ("auto", "ray"):
        raise ValueError(f"--address {address!r} needs the ray engine, got --engine {engine}")
    if engine in ("auto", "ray"):
        if importlib.util.find_spec("ray") is None:
            if engine == "ray" or address:
                raise ValueError(f"{'--address ' + repr(address) if address else '--engine ray'}: ray is not "
                                 "installed (pip install '.[sweep]')") from None
            return "process"
        return "ray"
    return engine


def _iter_serial(batches, workers, address):
    for b in batches:
        yield from run_batch(b)


def _iter_process(batches, workers, address):
    ctx = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    try:
        futures = [pool.submit(run_batch, b) for b in batches]
        for fut in cf.as_completed(futures):
            yield from fut.result()
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def _ray_start(workers: int, address: str | None) -> bool:
    """Initialise Ray (local with ``workers`` CPUs, or ``address``); False if it was already up."""
    import ray

    if ray.is_initialized():
        return False
    if address:
        try:
            ray.init(address=address, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ValueError(f"--address {address!r}: cannot connect to a Ray cluster ({exc})") from None
    else:
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    return True


def _iter_ray(batches, workers, address):
    """Ray tasks, at most ``workers`` in flight on a local instance (all at once on a cluster)."""
    import ray

    started = _ray_start(workers, address)
    remote = ray.remote(num_cpus=1, max_retries=2)(run_batch)
    limit = len(batches) if address else workers
    queue = list(batches)
    pending = []
    try:
        while queue or pending:
            while queue and len(pending) < limit:
                pending.append(remote.remote(queue.pop(0)))
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                yield from ray.get(ref)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


_ENGINES = {"serial": _iter_serial, "process": _iter_process, "ray": _iter_ray}


def _progress(total: int, initial: int, quiet: bool):
    """A tqdm bar on stderr when installed, else one line per run; a no-op with ``quiet``.

    The time left is the mean time per run computed so far (started at the bar, after the engine
    is up) times the runs left: runs arrive a whole task at a time, and tqdm's default moving
    average of the last bursts made a 70 s study read 36:56.
    """
    if quiet:
        return lambda: None, lambda: None
    try:
        from tqdm import tqdm
    except ImportError:
        state = {"n": initial, "t0": time.perf_counter()}

        def tick() -> None:
            state["n"] += 1
            el = time.perf_counter() - state["t0"]
            left = el / (state["n"] - initial) * (total - state["n"])
            print(f"sweep: {state['n']}/{total} runs ({el:.0f} s, ~{left:.0f} s left)", file=sys.stderr, flush=True)

        return tick, lambda: None
    bar = tqdm(total=total, initial=initial, desc="sweep", unit="run", file=sys.stderr, dynamic_ncols=True,
               smoothing=0.0)
    return (lambda: bar.update(1)), bar.close


#: Largest automatic batch: ``haptic bench --batch 32`` is where the batch's cost per run is measured.
MAX_AUTO_BATCH: int = 32


def auto_batch_size(n_todo: int, workers: int) -> int:
    """Points per task when the spec leaves it open: tasks of at most ``MAX_AUTO_BATCH`` points, a
    whole number of tasks per worker (so the workers finish together), as equal as possible.

    A killed study loses the runs of the tasks in flight (at most ``workers`` batches); the journal
    keeps every finished one.
    """
    if n_todo <= 0:
        return 1
    per_round = workers * MAX_AUTO_BATCH
    n_tasks = workers * math.ceil(n_todo / per_round)
    return max(1, math.ceil(n_todo / n_tasks))


def run_study(
    spec: StudySpec,
    out_dir: str | Path,
    *,
    workers: int = 2,
    engine: str = "auto",
    address: str | None = None,
    quiet: bool = False,
    max_runs: int | None = None,
    maps: bool = True,
    on_record: Callable[[dict], None] | None = None,
    batch_size: int | None = None,
) -> dict:
    """Run (or finish) ``spec`` into ``out_dir``; return the result (what ``--json`` writes).

    Args:
        spec: the study.
        out_dir: output folder; records already in its ``runs.jsonl`` are not recomputed.
        workers: parallel workers (local Ray CPUs or processes); ignored with ``address``.
        engine: "auto" (Ray if importable, else process), "ray", "process" or "serial".
        address: Ray cluster address ("auto", "ray://HOST:PORT").
        quiet: no progress bar.
        max_runs: stop after this many newly computed runs (the rest stays for a later call,
            as if the study had been killed); outputs are then written for what is finished.
        maps: write the PNG maps.
        on_record: called with every new record after it is journalled (tests).
        batch_size: points per task (overrides the spec's; default: the spec's, or automatic).

    Returns:
        ``{"study", "spec", "runs" (records in point order, finished ones), "n_points",
        "n_finished", "n_computed", "n_skipped", "complete", "wall_s", "runs_per_s", "engine",
        "workers", "statistics", "files", "versions"}``.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if batch_size is not None and (isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1):
        raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    if max_runs is not None and (not isinstance(max_runs, int) or max_runs < 0):
        raise ValueError(f"max_runs must be an integer >= 0, got {max_runs!r}")
    t0 = time.perf_counter()
    out = Path(out_dir)
    kind = _engine(engine, address)
    note = None
    owns_ray = False
    if kind == "ray" and len(expand_points(spec)) > len(read_journal(out)):  # no engine for nothing to do
        if not quiet:
            where = f"connecting to Ray at {address}" if address else f"starting Ray ({workers} workers)"
            print(f"sweep: {where}; the bar starts when it is up (a local start takes seconds to a minute)",
                  file=sys.stderr, flush=True)
        try:
            owns_ray = _ray_start(workers, address)
        except ValueError:
            raise
        except Exception as exc:  # noqa: BLE001 - Ray raises a bare Exception on a startup timeout
            if engine != "auto" or address:
                raise
            # A local Ray that does not come up (seen on an overloaded machine) is no reason to fail.
            note = f"local Ray did not start ({type(exc).__name__}: {exc}); ran on the process pool"
            print(f"haptic sweep: {note}", file=sys.stderr)
            kind = "process"
    points = expand_points(spec)
    done = read_journal(out)
    ids = [point_id(p) for p in points]
    todo = [p for p, i in zip(points, ids) if i not in done]
    skipped = len(points) - len(todo)
    if max_runs is not None:
        todo = todo[:max_runs]
    size = batch_size if batch_size is not None else (spec.batch_size or auto_batch_size(len(todo), workers))
    batches = [todo[i : i + size] for i in range(0, len(todo), size)]
    journal = _Journal(out / JOURNAL)
    if batches and not quiet:
        print(f"sweep: {len(todo)} runs in {len(batches)} task(s) of <= {size} points on {workers} {kind} worker(s); "
              "runs are counted when their whole task finishes", file=sys.stderr, flush=True)
    tick, close = _progress(len(points), skipped, quiet)
    computed = 0
    t_first = None
    try:
        if batches:
            for rec in _ENGINES[kind](batches, workers, address):
                if t_first is None:
                    t_first = time.perf_counter()
                journal.append(rec)
                done[rec["id"]] = rec
                computed += 1
                tick()
                if on_record is not None:
                    on_record(rec)
    finally:
        journal.close()
        close()
        if owns_ray:
            import ray

            ray.shutdown()
    wall = time.perf_counter() - t0
    runs = [done[i] for i in ids if i in done]
    result = {
        "study": spec.name,
        "spec": spec.to_dict(),
        "criterion": spec.criterion.describe(),
        "n_points": len(points),
        "n_finished": len(runs),
        "n_computed": computed,
        "n_skipped": skipped,
        "complete": len(runs) == len(points),
        "wall_s": wall,
        "runs_per_s": computed / wall if computed else None,
        "engine": kind if not address else f"ray@{address}",
        "engine_note": note,
        "workers": workers,
        "versions": _versions(kind),
        "statistics": statistics(runs, spec.criterion),
    }
    result["files"] = _write_outputs(out, spec, runs, result, maps=maps)
    result["runs"] = runs
    return result
