"""``haptic sweep``: where does the compensator work? Robustness studies over plant, hand and design.

A *study* (``StudySpec``) is declared in a TOML or JSON file or picked by preset name
(``haptic/sweep_presets/*.toml``; ``haptic sweep --list-presets``). It expands into *points*:
flat dicts of every parameter of ``PARAMETERS`` (defaults filled in), each with a stable id, the
first 16 hex digits of the SHA-256 of its canonical JSON. One point is one run of the Table 1
spiral through the full bilateral loop, PD + SM, and (``compare_pd``) the same hand, path and
plant with PD only, for the PD+SM / PD ratio. Spec layout::

    name = "my-study"
    seed = 1                  # Monte Carlo seed: the same seed gives the same points
    runs = 32                 # Monte Carlo samples (per grid cell when there is a grid)
    [base]                    # fixed values (override the defaults)
    design = "paper"
    [grid]                    # full factorial
    gamma_scale = [0.5, 1.0, 2.0]
    [monte_carlo]             # one distribution per parameter
    mass_scale = { uniform = [0.8, 1.2] }    # also normal = [mean, sd], loguniform, choice, integer
    [criterion]               # a PD+SM run fails when ...
    felt_max_n = 0.2          # ... its felt max on X, Y or Z exceeds this, or
    saturation = true         # ... a translational motor reached its limit, or
    limit_cycle = true        # ... the limit-cycle flag is set (or the run raised)
    [[maps]]                  # robustness-map PNGs
    kind = "heatmap"          # or "line"
    x = "gamma_scale"
    y = "relay_filter_tau_s"
    metric = "felt_max_n"     # any metric, or "failure_rate"
    facet = "design"          # optional: one panel (heatmap) or one line (line) per value

With a grid and a Monte Carlo part, every grid cell gets the same ``runs`` samples (common random
numbers, so differences between cells are not sampling noise). Duplicate points run once.

Execution (``run_study``): one task per batch of points (``batch_size``; default automatic, at
most 32 points, a whole number of tasks per worker) through ``run_batch``, which runs the batch's
loops together in ``haptic.batch.BatchLoop`` (N environments, controllers over (N, 6): the same
records as one loop per point, bit for bit, at ~0.7x a single loop's cost). Engine ``auto`` picks Ray
when it is importable (a local ``ray.init(num_cpus=workers)``, or ``--address auto`` /
``ray://HOST:PORT`` for a cluster), else a ``concurrent.futures.ProcessPoolExecutor`` (fork),
which needs nothing beyond the standard library. Every finished run is appended to
``OUT/runs.jsonl`` and fsync'd at once, so a killed study loses only its runs in flight; started
again on the same ``--out`` it skips every id already there (``docs/sweep.md``).

Outputs in ``--out``: ``runs.jsonl`` (the journal), ``runs.csv`` and ``runs.parquet`` (when
pyarrow is installed; one row per run: parameters, metrics, ``failed``), ``summary.json`` (spec,
package versions, git commit, wall time, runs/s, statistics: median / p95 of the felt forces,
failure rate against the stated criterion), ``maps/*.png``.

Metrics of a run (``METRIC_NAMES``, ``point_metrics``) and the limit-cycle flag
(``limit_cycle_metrics``) are ``haptic.metrics``'s (its docstring defines the flag).

The package, by job: ``spec`` (parameters, the study file, presets, a study's points), ``points``
(what a point's run is built from), ``runner`` (one point, a batch, a study through an engine),
``journal`` (``runs.jsonl``), ``outputs`` (statistics, tables, maps), ``cli`` (``haptic sweep``).
Everything is importable from ``haptic.sweep`` as before the split.
"""

from __future__ import annotations

from haptic.metrics import CHATTER_CUTOFF_HZ, LIMIT_CYCLE_AMPLITUDE_N, METRIC_NAMES, limit_cycle_metrics, point_metrics
from haptic.sweep.cli import main, register
from haptic.sweep.journal import JOURNAL, RECORD_VERSION, read_journal
from haptic.sweep.outputs import MAP_LABELS, statistics, text_maps
from haptic.sweep.outputs import _maps  # noqa: F401 (tests draw the maps of a synthetic study)
from haptic.sweep.points import build_axes, build_params, build_trajectory
from haptic.sweep.runner import (
    MAX_AUTO_BATCH,
    METRIC_SIGNALS,
    SCALING_BLOCKS,
    auto_batch_size,
    run_batch,
    run_point,
    run_study,
)
from haptic.sweep.spec import (
    DESIGNS,
    PARAMETERS,
    PATH_AXES,
    Criterion,
    MapSpec,
    StudySpec,
    expand_points,
    load_spec,
    parse_spec,
    point_id,
    preset_names,
    preset_spec,
)

__all__ = [
    "PARAMETERS",
    "DESIGNS",
    "PATH_AXES",
    "LIMIT_CYCLE_AMPLITUDE_N",
    "Criterion",
    "MapSpec",
    "StudySpec",
    "parse_spec",
    "load_spec",
    "preset_names",
    "preset_spec",
    "expand_points",
    "point_id",
    "build_trajectory",
    "build_axes",
    "build_params",
    "run_point",
    "run_batch",
    "limit_cycle_metrics",
    "run_study",
    "read_journal",
    "register",
    "main",
    "JOURNAL",
    "RECORD_VERSION",
    "METRIC_NAMES",
    "CHATTER_CUTOFF_HZ",
    "METRIC_SIGNALS",
    "MAX_AUTO_BATCH",
    "SCALING_BLOCKS",
    "MAP_LABELS",
    "auto_batch_size",
    "point_metrics",
    "statistics",
    "text_maps",
]
