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
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import dataclasses
import hashlib
import importlib.util
import itertools
import json
import math
import multiprocessing
import os
import platform
import sys
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Callable

import numpy as np

from haptic.metrics import LIMIT_CYCLE_AMPLITUDE_N, METRIC_NAMES, limit_cycle_metrics, point_metrics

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
]

# ---------------------------------------------------------------------------------------------
# Parameters of one point

#: Helix axes by name (``path_axis``), world frame; "diag" is the Table 1 spiral's (1, 1, 1).
PATH_AXES: dict[str, tuple[float, float, float]] = {
    "diag": (1.0, 1.0, 1.0),
    "x": (1.0, 0.0, 0.0),
    "y": (0.0, 1.0, 0.0),
    "z": (0.0, 0.0, 1.0),
    "xy": (1.0, 1.0, 0.0),
    "xz": (1.0, 0.0, 1.0),
    "yz": (0.0, 1.0, 1.0),
}

#: Compensator designs. "default": whatever ``haptic.experiments.table1.default_params`` gives at
#: this commit (the project's documented design rules; a moving target while the design work goes
#: on, so a study's summary records the git commit). "paper": Appendix A on every axis
#: (``haptic.params.PAPER_COMPENSATOR``: eqest, Gamma 0.5 N, T_f 1 ms), with the default design's
#: PD. Parameters whose default is None (``variant``, ``relay_filter_tau_s``, ``kp``) keep the
#: design's own values, per axis.
DESIGNS: dict[str, str] = {
    "default": "table1.default_params (the documented design rules)",
    "paper": "Appendix A compensator on every axis (eqest, Gamma 0.5 N, T_f 1 ms), default PD",
}

try:  # the compensator's own list, so a new variant is sweepable without touching this module
    from controllers.sliding_mode import COMPENSATOR_VARIANTS as _VARIANTS
except ImportError:  # pragma: no cover
    _VARIANTS = ("relay", "plain", "eqest", "boundary", "super_twisting")


@dataclass(frozen=True, slots=True)
class _Param:
    default: Any
    kind: str  # "pos" (> 0), "nonneg" (>= 0), "real", "int", "bool", or "choice"
    doc: str
    choices: tuple = ()


#: Every parameter of a point: default, kind and meaning. Scales multiply the nominal value
#: (``haptic.params.MASTER_AXES``, ``HandParams()``, the design's compensator).
PARAMETERS: dict[str, _Param] = {
    # plant uncertainty (every axis alike)
    "mass_scale": _Param(1.0, "pos", "equivalent mass m_eq x (via axis_mass_offsets_kg)"),
    "friction_scale": _Param(1.0, "nonneg", "Coulomb and Stribeck levels together x (temperature, wear)"),
    "coulomb_scale": _Param(1.0, "nonneg", "Coulomb level F_C x (on top of friction_scale)"),
    "stribeck_scale": _Param(1.0, "nonneg", "Stribeck excess F_S x (on top of friction_scale)"),
    "viscous_scale": _Param(1.0, "nonneg", "viscous coefficient nu x"),
    "offset_scale": _Param(1.0, "real", "electronics offset F_off x"),
    "stribeck_velocity_scale": _Param(1.0, "pos", "Stribeck velocity v_s x"),
    # operator
    "hand_mass_scale": _Param(1.0, "pos", "hand mass and wrist inertia x"),
    "hand_stiffness_scale": _Param(1.0, "pos", "muscle and grip stiffness x (all axes)"),
    "hand_damping_scale": _Param(1.0, "pos", "muscle and grip damping x (all axes)"),
    "path_frequency_hz": _Param(1.2, "pos", "spiral turn rate at full speed [Hz] (Table 1: 1.2)"),
    "radius_start_m": _Param(0.05, "nonneg", "spiral start radius [m]"),
    "radius_end_m": _Param(0.20, "nonneg", "spiral end radius [m]"),
    "turns": _Param(4.0, "pos", "spiral turns"),
    "path_axis": _Param("diag", "choice", "helix axis", tuple(PATH_AXES)),
    "freehand": _Param(False, "bool", "freehand-like variations of the spiral (FreehandSpiral)"),
    "path_seed": _Param(0, "int", "FreehandSpiral seed (freehand only)"),
    "wrist_deg": _Param(5.0, "nonneg", "wrist rotation amplitude [deg] (freehand only)"),
    # controller
    "design": _Param("default", "choice", "compensator design (DESIGNS)", tuple(DESIGNS)),
    "variant": _Param(None, "choice", "SM variant (None: the design's)", _VARIANTS),
    "gamma_scale": _Param(1.0, "nonneg", "switching gain Gamma x the design's"),
    "relay_filter_tau_s": _Param(None, "pos", "relay filter T_f [s], all axes (None: the design's, per axis)"),
    "boundary_layer_scale": _Param(1.0, "pos", "boundary layer phi x the design's"),
    "kp": _Param(None, "nonneg", "PD force gain K_p, all axes (None: the design's rule)"),
    "kd_scale": _Param(1.0, "nonneg", "PD derivative gain x the grip-mode rule for this K_p"),
    # what to run
    "compare_pd": _Param(True, "bool", "also run PD alone on the same plant and path (ratio_*)"),
}


def _check_value(name: str, value: Any, where: str) -> Any:
    """Validate and normalise one parameter value; errors name the key and the value."""
    if name not in PARAMETERS:
        raise ValueError(f"{where}: unknown parameter {name!r}; known: {', '.join(PARAMETERS)}")
    p = PARAMETERS[name]
    if value is None and p.default is None:
        return None  # JSON null: the design's value
    bad = f"{where}: parameter {name!r} = {value!r}"
    if p.kind == "choice":
        if value not in p.choices:
            raise ValueError(f"{bad} is not one of {', '.join(map(str, p.choices))}")
        return value
    if p.kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{bad} must be true or false")
        return value
    if p.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{bad} must be an integer")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{bad} must be a finite number")
    v = float(value)
    if p.kind == "pos" and not v > 0:
        raise ValueError(f"{bad} must be > 0")
    if p.kind == "nonneg" and not v >= 0:
        raise ValueError(f"{bad} must be >= 0")
    return float(f"{v:.12g}")  # canonical: ids do not depend on float noise


def _resolve(values: dict[str, Any]) -> dict[str, Any]:
    """A full point: ``values`` over ``PARAMETERS``' defaults."""
    point = {k: p.default for k, p in PARAMETERS.items()}
    point.update(values)
    return point


def point_id(point: dict[str, Any]) -> str:
    """Stable id of a point: SHA-256 of its canonical JSON, first 16 hex digits."""
    text = json.dumps(point, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# ---------------------------------------------------------------------------------------------
# Study specification

_DISTRIBUTIONS = ("uniform", "normal", "loguniform", "choice", "integer")


@dataclass(frozen=True, slots=True)
class Criterion:
    """When a PD+SM run counts as a failure (any of the enabled conditions, or an error)."""

    felt_max_n: float = 0.2
    """Felt max |F_o| on X, Y or Z above this [N] (Table 1 band ``pdsm_le_0.2N``)."""
    saturation: bool = True
    """A translational motor reached its limit."""
    limit_cycle: bool = True
    """The limit-cycle flag is set (module docstring)."""

    def describe(self) -> str:
        parts = [f"PD+SM felt max > {self.felt_max_n:g} N on X, Y or Z"]
        if self.saturation:
            parts.append("a translational motor saturated")
        if self.limit_cycle:
            parts.append(f"limit cycle (spectral peak >= {LIMIT_CYCLE_AMPLITUDE_N:g} N in [max(2.5 f_path, 2 Hz), 50 Hz])")
        parts.append("or the run raised")
        return ", or ".join(parts[:-1]) + ", " + parts[-1]

    def failed(self, record: dict) -> bool:
        """Whether ``record`` (a journal record) fails this criterion."""
        if record.get("error"):
            return True
        m = record["metrics"]
        return bool(
            m["felt_max_n"] > self.felt_max_n
            or (self.saturation and m["motor_saturated"])
            or (self.limit_cycle and m["limit_cycle"])
        )


@dataclass(frozen=True, slots=True)
class MapSpec:
    """One robustness-map PNG."""

    kind: str
    """``"heatmap"`` (x by y cells, the median of ``metric``, the failure-free region outlined) or
    ``"line"`` (median of ``metric`` or the failure rate against x, one line per facet value)."""
    x: str
    y: str | None = None
    metric: str = "felt_max_n"
    facet: str | None = None
    bins: int = 8
    """Line maps over a continuous (Monte Carlo) x: number of quantile bins."""
    title: str = ""


@dataclass(frozen=True, slots=True)
class StudySpec:
    """A study: fixed values, a grid and a Monte Carlo part, a failure criterion, maps.

    Build it with ``parse_spec`` (validated); ``to_dict`` gives back the declarative form.
    """

    name: str
    description: str = ""
    seed: int = 0
    runs: int = 0
    """Monte Carlo samples (per grid cell); 0 with no ``monte_carlo`` part."""
    base: tuple[tuple[str, Any], ...] = ()
    grid: tuple[tuple[str, tuple], ...] = ()
    monte_carlo: tuple[tuple[str, tuple[str, tuple]], ...] = ()
    """(parameter, (distribution, arguments))."""
    criterion: Criterion = Criterion()
    maps: tuple[MapSpec, ...] = ()
    batch_size: int = 0
    """Points per task, run together by ``haptic.batch.BatchLoop``; 0 (default): automatic
    (``auto_batch_size``)."""

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "description": self.description,
            "seed": self.seed,
            "runs": self.runs,
            "batch_size": self.batch_size,
            "base": dict(self.base),
            "grid": {k: list(v) for k, v in self.grid},
            "monte_carlo": {k: {d: list(a)} for k, (d, a) in self.monte_carlo},
            "criterion": dataclasses.asdict(self.criterion),
            "maps": [dataclasses.asdict(m) for m in self.maps],
        }

    def with_runs(self, runs: int) -> "StudySpec":
        """Copy with ``runs`` Monte Carlo samples (``--runs``)."""
        if not self.monte_carlo:
            raise ValueError(f"study {self.name!r} has no [monte_carlo] part, so --runs {runs} has no meaning")
        if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
            raise ValueError(f"runs must be an integer >= 1, got {runs!r}")
        return dataclasses.replace(self, runs=runs)

    def with_seed(self, seed: int) -> "StudySpec":
        return dataclasses.replace(self, seed=int(seed))


_TOP_KEYS = ("name", "description", "seed", "runs", "batch_size", "base", "grid", "monte_carlo", "criterion", "maps")


def _parse_dist(name: str, value: Any, where: str) -> tuple[str, tuple]:
    w = f"{where} [monte_carlo] {name}"
    if name not in PARAMETERS:
        raise ValueError(f"{w}: unknown parameter {name!r}; known: {', '.join(PARAMETERS)}")
    if not isinstance(value, dict) or len(value) != 1:
        raise ValueError(f"{w}: expected one distribution, e.g. {{ uniform = [low, high] }}, got {value!r}")
    (dist, args), = value.items()
    if dist not in _DISTRIBUTIONS:
        raise ValueError(f"{w}: unknown distribution {dist!r}; choose one of {', '.join(_DISTRIBUTIONS)}")
    if not isinstance(args, list) or not args:
        raise ValueError(f"{w}: {dist} needs a list of arguments, got {args!r}")
    if dist == "choice":
        return dist, tuple(_check_value(name, v, w) for v in args)
    if len(args) != 2 or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args):
        raise ValueError(f"{w}: {dist} needs two numbers, got {args!r}")
    a, b = args
    if dist == "normal":
        if not b > 0:
            raise ValueError(f"{w}: normal standard deviation must be > 0, got {b!r}")
        _check_value(name, a, w)
    elif dist == "integer":
        if PARAMETERS[name].kind != "int":
            raise ValueError(f"{w}: integer draws are for integer parameters, {name!r} is not one")
        if not (int(a) == a and int(b) == b and a <= b):
            raise ValueError(f"{w}: integer needs [low, high] integers with low <= high, got {args!r}")
        return dist, (int(a), int(b))
    else:
        if not a < b:
            raise ValueError(f"{w}: {dist} needs low < high, got {args!r}")
        if dist == "loguniform" and not a > 0:
            raise ValueError(f"{w}: loguniform needs low > 0, got {a!r}")
        _check_value(name, a, w)
        _check_value(name, b, w)
    if PARAMETERS[name].kind not in ("pos", "nonneg", "real"):
        raise ValueError(f"{w}: {dist} draws need a numeric parameter, {name!r} is {PARAMETERS[name].kind}")
    return dist, (float(a), float(b))


def parse_spec(data: dict, source: str = "spec") -> StudySpec:
    """Validate a study declared as a dict (the TOML / JSON document).

    Raises:
        ValueError: naming the bad key or value and ``source``.
    """
    if not isinstance(data, dict):
        raise ValueError(f"{source}: a study is a table/object, got {type(data).__name__}")
    for k in data:
        if k not in _TOP_KEYS:
            raise ValueError(f"{source}: unknown key {k!r}; expected {', '.join(_TOP_KEYS)}")
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ValueError(f"{source}: 'name' must be a non-empty string, got {name!r}")
    for key in ("seed", "runs", "batch_size"):
        v = data.get(key, 0)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"{source}: {key!r} must be an integer >= 0, got {v!r}"
                             + (" (0: automatic)" if key == "batch_size" else ""))
    for key in ("base", "grid", "monte_carlo", "criterion"):
        if not isinstance(data.get(key, {}), dict):
            raise ValueError(f"{source}: [{key}] must be a table, got {data[key]!r}")
    base = tuple((k, _check_value(k, v, f"{source} [base]")) for k, v in data.get("base", {}).items())
    grid = []
    for k, vals in data.get("grid", {}).items():
        if not isinstance(vals, list) or not vals:
            raise ValueError(f"{source} [grid]: {k!r} needs a non-empty list of values, got {vals!r}")
        grid.append((k, tuple(_check_value(k, v, f"{source} [grid]") for v in vals)))
    mc = tuple((k, _parse_dist(k, v, source)) for k, v in data.get("monte_carlo", {}).items())
    seen: dict[str, str] = {}
    for part, keys in (("base", [k for k, _ in base]), ("grid", [k for k, _ in grid]), ("monte_carlo", [k for k, _ in mc])):
        for k in keys:
            if k in seen:
                raise ValueError(f"{source}: parameter {k!r} is set in both [{seen[k]}] and [{part}]")
            seen[k] = part
    runs = int(data.get("runs", 0))
    if mc and runs < 1:
        raise ValueError(f"{source}: a [monte_carlo] part needs 'runs' >= 1, got {runs}")
    crit_in = data.get("criterion", {})
    for k in crit_in:
        if k not in Criterion.__dataclass_fields__:
            raise ValueError(f"{source} [criterion]: unknown key {k!r}; expected {', '.join(Criterion.__dataclass_fields__)}")
    fm = crit_in.get("felt_max_n", 0.2)
    if isinstance(fm, bool) or not isinstance(fm, (int, float)) or not fm > 0:
        raise ValueError(f"{source} [criterion]: felt_max_n must be a number > 0, got {fm!r}")
    for k in ("saturation", "limit_cycle"):
        if not isinstance(crit_in.get(k, True), bool):
            raise ValueError(f"{source} [criterion]: {k} must be true or false, got {crit_in[k]!r}")
    criterion = Criterion(float(fm), crit_in.get("saturation", True), crit_in.get("limit_cycle", True))
    maps = []
    raw_maps = data.get("maps", [])
    if not isinstance(raw_maps, list):
        raise ValueError(f"{source}: [[maps]] must be a list of tables, got {raw_maps!r}")
    for i, m in enumerate(raw_maps):
        w = f"{source} maps[{i}]"
        if not isinstance(m, dict):
            raise ValueError(f"{w}: expected a table, got {m!r}")
        for k in m:
            if k not in MapSpec.__dataclass_fields__:
                raise ValueError(f"{w}: unknown key {k!r}; expected {', '.join(MapSpec.__dataclass_fields__)}")
        if m.get("kind") not in ("heatmap", "line"):
            raise ValueError(f"{w}: kind must be 'heatmap' or 'line', got {m.get('kind')!r}")
        for k in ("x", "y", "facet"):
            if m.get(k) is not None and m[k] not in PARAMETERS:
                raise ValueError(f"{w}: {k} = {m[k]!r} is not a parameter; known: {', '.join(PARAMETERS)}")
        if "x" not in m or (m["kind"] == "heatmap" and "y" not in m):
            raise ValueError(f"{w}: a {m['kind']} needs x{' and y' if m['kind'] == 'heatmap' else ''}")
        metric = m.get("metric", "felt_max_n")
        if metric != "failure_rate" and metric not in METRIC_NAMES:
            raise ValueError(f"{w}: metric {metric!r} is not 'failure_rate' or a metric ({', '.join(METRIC_NAMES)})")
        maps.append(MapSpec(**m))
    spec = StudySpec(
        name=name, description=str(data.get("description", "")), seed=int(data.get("seed", 0)), runs=runs,
        base=base, grid=tuple(grid), monte_carlo=mc, criterion=criterion, maps=tuple(maps),
        batch_size=int(data.get("batch_size", 0)),
    )
    _check_point(expand_points(spec, limit=1)[0], source)  # a bad combination fails now, not in a worker
    return spec


def load_spec(path: str | Path) -> StudySpec:
    """Read a study from a ``.toml`` or ``.json`` file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"study file {str(path)!r} does not exist")
    if path.suffix.lower() == ".toml":
        import tomllib

        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{path}: not valid TOML: {exc}") from None
    elif path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON: {exc}") from None
    else:
        raise ValueError(f"study file {str(path)!r}: expected a .toml or .json file")
    return parse_spec(data, str(path))


def _preset_dir():
    return resources.files("haptic") / "sweep_presets"


def preset_names() -> list[str]:
    """Names of the bundled studies (``haptic/sweep_presets/*.toml``)."""
    return sorted(p.name[:-5] for p in _preset_dir().iterdir() if p.name.endswith(".toml"))


def preset_spec(name: str) -> StudySpec:
    """A bundled study by name."""
    import tomllib

    if name not in preset_names():
        raise ValueError(f"unknown study preset {name!r}; choose one of {', '.join(preset_names())}")
    f = _preset_dir() / f"{name}.toml"
    return parse_spec(tomllib.loads(f.read_text()), f"preset {name}")


def _draw(rng: np.random.Generator, dist: str, args: tuple) -> Any:
    if dist == "uniform":
        return float(rng.uniform(*args))
    if dist == "loguniform":
        return float(math.exp(rng.uniform(math.log(args[0]), math.log(args[1]))))
    if dist == "normal":
        return float(rng.normal(*args))
    if dist == "integer":
        return int(rng.integers(args[0], args[1], endpoint=True))
    return args[int(rng.integers(len(args)))]


def expand_points(spec: StudySpec, *, limit: int | None = None) -> list[dict[str, Any]]:
    """The study's points in a fixed order (grid cells outer, Monte Carlo samples inner), deduplicated.

    Monte Carlo draws come from ``numpy.random.default_rng(spec.seed)``, sample by sample, one
    draw per parameter in declaration order; a normal draw outside the parameter's domain is an
    error naming the sample. The same spec gives the same points, ids and order.
    """
    base = dict(spec.base)
    samples: list[dict] = [{}]
    if spec.monte_carlo:
        rng = np.random.default_rng(spec.seed)
        samples = []
        for i in range(spec.runs):
            s = {}
            for k, (dist, args) in spec.monte_carlo:
                s[k] = _check_value(k, _draw(rng, dist, args), f"{spec.name} Monte Carlo sample {i}")
            samples.append(s)
    keys = [k for k, _ in spec.grid]
    cells = itertools.product(*(v for _, v in spec.grid)) if spec.grid else [()]
    out, seen = [], set()
    for cell in cells:
        for s in samples:
            p = _resolve({**base, **dict(zip(keys, cell)), **s})
            i = point_id(p)
            if i not in seen:
                seen.add(i)
                out.append(p)
                if limit is not None and len(out) >= limit:
                    return out
    return out


def _check_point(point: dict, source: str) -> None:
    """Cheap checks of a combination (path duration vs ramp) before any worker starts."""
    try:
        _spiral(point).duration_s
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


# ---------------------------------------------------------------------------------------------
# One run

def _spiral(point: dict):
    from haptic.operator import SpiralPath

    return SpiralPath(
        frequency_hz=point["path_frequency_hz"], radius_start_m=point["radius_start_m"],
        radius_end_m=point["radius_end_m"], turns=point["turns"], axis=PATH_AXES[point["path_axis"]],
    )


def build_trajectory(point: dict):
    """The operator's intended path of ``point`` on the control grid (``Trajectory``)."""
    from haptic.operator import FreehandSpiral
    from haptic.params import CONTROL_PERIOD_S

    base = _spiral(point)
    path = FreehandSpiral(base=base, seed=point["path_seed"], wrist_deg=point["wrist_deg"]) if point["freehand"] else base
    return path.sample(CONTROL_PERIOD_S)


def build_axes(point: dict) -> tuple:
    """Per-axis plant parameters of ``point`` (friction, damping, offset scaled; MasterSim ``axes``)."""
    from haptic.params import MASTER_AXES

    fs = point["friction_scale"]
    return tuple(
        dataclasses.replace(
            a,
            coulomb_n=a.coulomb_n * fs * point["coulomb_scale"],
            stribeck_n=a.stribeck_n * fs * point["stribeck_scale"],
            damping_n_s_per_m=a.damping_n_s_per_m * point["viscous_scale"],
            offset_n=a.offset_n * point["offset_scale"],
            stribeck_velocity_m_per_s=a.stribeck_velocity_m_per_s * point["stribeck_velocity_scale"],
        )
        for a in MASTER_AXES
    )


def _hand(point: dict, h):
    """The true hand of ``point``: ``h`` (the design's nominal hand) with its scales applied."""
    m, k, b = point["hand_mass_scale"], point["hand_stiffness_scale"], point["hand_damping_scale"]
    return dataclasses.replace(
        h,
        mass_kg=h.mass_kg * m, inertia_kg_m2=h.inertia_kg_m2 * m,
        muscle_stiffness_n_per_m=h.muscle_stiffness_n_per_m * k, grip_stiffness_n_per_m=h.grip_stiffness_n_per_m * k,
        muscle_stiffness_n_m_per_rad=h.muscle_stiffness_n_m_per_rad * k,
        grip_stiffness_n_m_per_rad=h.grip_stiffness_n_m_per_rad * k,
        muscle_damping_n_s_per_m=h.muscle_damping_n_s_per_m * b, grip_damping_n_s_per_m=h.grip_damping_n_s_per_m * b,
        muscle_damping_n_m_s_per_rad=h.muscle_damping_n_m_s_per_rad * b,
        grip_damping_n_m_s_per_rad=h.grip_damping_n_m_s_per_rad * b,
    )


def build_params(point: dict, mode: str = "pd_sm"):
    """``BilateralParams`` of ``point`` for ``mode`` ("pd" or "pd_sm").

    The controller is designed for the *nominal* plant and hand (``haptic.bilateral.default_params``): K_p,
    K_d and Gamma do not follow the perturbations. The true hand is ``point``'s; mass changes go
    through ``axis_mass_offsets_kg`` (the calibrated offsets plus ``(mass_scale - 1) m_eq``).
    """
    from haptic.bilateral import default_params
    from haptic.params import MASTER_AXES, PAPER_COMPENSATOR

    # K_d from the design's rule for this K_p (default_params computes it when only kp is given).
    p = default_params(mode) if point["kp"] is None else default_params(mode, kp=(point["kp"],) * 6)
    if point["kd_scale"] != 1.0:
        p = p.replace(pd=tuple(dataclasses.replace(q, kd_s=q.kd_s * point["kd_scale"]) for q in p.pd))
    comp = tuple(PAPER_COMPENSATOR for _ in range(6)) if point["design"] == "paper" else p.compensator
    out = []
    for c in comp:  # only what the point changes, so the nominal point is the design itself
        changes: dict[str, Any] = {}
        if point["variant"] is not None:
            changes["variant"] = point["variant"]
        if point["gamma_scale"] != 1.0:
            changes["switching_gain_n"] = c.switching_gain_n * point["gamma_scale"]
        if point["relay_filter_tau_s"] is not None:
            changes["relay_filter_tau_s"] = point["relay_filter_tau_s"]
        if point["boundary_layer_scale"] != 1.0:
            changes["boundary_layer_m_per_s"] = c.boundary_layer_m_per_s * point["boundary_layer_scale"]
        out.append(c.replace(**changes) if changes else c)
    comp = tuple(out)
    offs = tuple(
        o + (point["mass_scale"] - 1.0) * (a.mass_kg + o) for o, a in zip(p.axis_mass_offsets_kg, MASTER_AXES)
    )
    return p.replace(compensator=comp, hand=_hand(point, p.hand), axis_mass_offsets_kg=offs)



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

JOURNAL = "runs.jsonl"
#: Version of a record's metrics: bumped when a metric's definition changes, so resume recomputes
#: records of an older version instead of mixing definitions (ids hash parameters only).
RECORD_VERSION: int = 2
#: ``--scaling-check``: the two worker counts alternate in this many blocks of points.
SCALING_BLOCKS: int = 5


def read_journal(out_dir: str | Path) -> dict[str, dict]:
    """Finished records of ``out_dir/runs.jsonl`` by id (a torn last line is ignored).

    Only records of this ``RECORD_VERSION`` count; for an id journalled twice the last one wins.
    """
    path = Path(out_dir) / JOURNAL
    done: dict[str, dict] = {}
    if not path.exists():
        return done
    with path.open() as fh:
        for line in fh:
            if not line.endswith("\n"):
                break  # torn write of a killed study
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if rec.get("version") == RECORD_VERSION:
                done[rec["id"]] = rec
    return done


class _Journal:
    """Append-only JSONL; every record flushed and fsync'd before the next one is accepted."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():  # cut a torn last line so the next record starts on its own line
            data = path.read_bytes()
            if data and not data.endswith(b"\n"):
                with path.open("r+b") as fh:
                    fh.truncate(data.rfind(b"\n") + 1)
        self._fh = path.open("a")

    def append(self, rec: dict) -> None:
        self._fh.write(json.dumps(rec, allow_nan=False) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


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


# ---------------------------------------------------------------------------------------------
# Statistics and outputs


def _flat(rec: dict, criterion: Criterion) -> dict:
    row = {"id": rec["id"], "error": rec.get("error") or "", "wall_s": rec.get("wall_s")}
    row.update(rec["params"])
    m = rec.get("metrics") or {}
    for k in METRIC_NAMES:
        row[k] = m.get(k)
    row["failed"] = criterion.failed(rec)
    return row


def _q(values: list[float], q: float) -> float | None:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.percentile(v, q)) if v else None


def statistics(runs: list[dict], criterion: Criterion) -> dict:
    """Median and p95 of the main metrics, failure rate; overall and per design (when it varies)."""

    ax = ("x", "y", "z")

    def block(rs: list[dict]) -> dict:
        ok = [r["metrics"] for r in rs if r.get("metrics")]
        out: dict[str, Any] = {"n": len(rs), "n_errors": sum(1 for r in rs if r.get("error"))}
        for k in ("felt_max_n", *(f"felt_max_{a}_n" for a in ax), *(f"felt_p99_{a}_n" for a in ax),
                  *(f"chatter_rms_{a}_n" for a in ax), "ratio_max", "pd_felt_max_n", "limit_cycle_amp_n"):
            vals = [m[k] for m in ok]
            out[k] = {"median": _q(vals, 50), "p95": _q(vals, 95)}
        out["motor_saturated_rate"] = sum(bool(m["motor_saturated"]) for m in ok) / len(ok) if ok else None
        out["limit_cycle_rate"] = sum(bool(m["limit_cycle"]) for m in ok) / len(ok) if ok else None
        out["failure_rate"] = sum(criterion.failed(r) for r in rs) / len(rs) if rs else None
        return out

    res = {"criterion": criterion.describe(), "all": block(runs)}
    designs = sorted({r["params"]["design"] for r in runs})
    if len(designs) > 1:
        res["by_design"] = {d: block([r for r in runs if r["params"]["design"] == d]) for d in designs}
    return res


def _git_state() -> tuple[str | None, bool | None]:
    """(commit, dirty) of the source tree, from ``haptic.cliutil.git_commit`` (None outside a checkout)."""
    from haptic.cliutil import git_commit

    c = git_commit()
    return (None, None) if c is None else (c.removesuffix("+dirty"), c.endswith("+dirty"))


def _versions(engine: str) -> dict:
    import mujoco

    v = {"python": platform.python_version(), "mujoco": mujoco.__version__, "numpy": np.__version__,
         "platform": platform.platform()}
    v["git_commit"], v["git_dirty"] = _git_state()
    if v["git_commit"] is None:
        from haptic.cliutil import git_commit_note

        v["git_commit_note"] = git_commit_note()
    for mod in ("ray", "pyarrow", "tqdm", "matplotlib"):
        try:
            v[mod] = __import__(mod).__version__
        except ImportError:
            v[mod] = None
    return v


def _write_outputs(out: Path, spec: StudySpec, runs: list[dict], result: dict, *, maps: bool) -> dict:
    files: dict[str, Any] = {"journal": str(out / JOURNAL)}
    rows = [_flat(r, spec.criterion) for r in runs]
    cols = ["id", "failed", "error", "wall_s", *PARAMETERS, *METRIC_NAMES]
    with (out / "runs.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    files["csv"] = str(out / "runs.csv")
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pass
    else:
        table = pa.Table.from_pylist(rows) if rows else pa.table({c: [] for c in cols})
        pq.write_table(table, out / "runs.parquet")
        files["parquet"] = str(out / "runs.parquet")
    if maps and runs:
        files["maps"] = [str(p) for p in _maps(out / "maps", spec, rows)]
    summary = {k: v for k, v in result.items() if k != "runs"}
    summary["files"] = files
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
    files["summary"] = str(out / "summary.json")
    return files


def _fmt(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _cell_value(rows: list[dict], metric: str) -> float:
    if metric == "failure_rate":
        return sum(r["failed"] for r in rows) / len(rows) if rows else math.nan
    v = [r[metric] for r in rows if r[metric] is not None]
    return float(np.median(np.asarray(v, dtype=float))) if v else math.nan


#: Axis and colour-bar labels of the maps: the quantity in words and its unit.
MAP_LABELS: dict[str, str] = {
    "friction_scale": "friction (x nominal)",
    "mass_scale": "mass (x nominal)",
    "gamma_scale": "switching gain Γ (x design)",
    "path_frequency_hz": "spiral frequency [Hz]",
    "relay_filter_tau_s": "relay filter T_f [s]",
    "felt_max_n": "PD + SM felt force, max of X/Y/Z [N]",
    "pd_felt_max_n": "PD felt force, max of X/Y/Z [N]",
    "ratio_max": "felt force PD + SM / PD",
    "failure_rate": "share of runs failing",
    "design": "design",
}


def _label(name: str) -> str:
    """A parameter or metric name as an axis label: words and unit (``MAP_LABELS``, else the name's
    unit suffix)."""
    if name in MAP_LABELS:
        return MAP_LABELS[name]
    for suffix, unit in (("_hz", "Hz"), ("_n", "N"), ("_s", "s"), ("_mm", "mm"), ("_kg", "kg")):
        if name.endswith(suffix):
            return f"{name[: -len(suffix)].replace('_', ' ')} [{unit}]"
    return name.replace("_", " ")


def _outline(ax, ok: np.ndarray) -> None:
    """Draw the boundary of the True cells of ``ok`` (row = y index, column = x index): a white line
    on a black halo (all halos first, so no halo crosses a white segment), visible on every colour
    of the map and unclipped at the map's edge."""
    ny, nx = ok.shape
    segments = []
    for iy in range(ny):
        for ix in range(nx):
            if not ok[iy, ix]:
                continue
            x0, x1, y0, y1 = ix - 0.5, ix + 0.5, iy - 0.5, iy + 0.5
            if iy == 0 or not ok[iy - 1, ix]:
                segments.append(([x0, x1], [y0, y0]))
            if iy == ny - 1 or not ok[iy + 1, ix]:
                segments.append(([x0, x1], [y1, y1]))
            if ix == 0 or not ok[iy, ix - 1]:
                segments.append(([x0, x0], [y0, y1]))
            if ix == nx - 1 or not ok[iy, ix + 1]:
                segments.append(([x1, x1], [y0, y1]))
    for colour, width, z in (("black", 5.0, 3), ("white", 2.5, 4)):
        for xs, ys in segments:
            ax.plot(xs, ys, color=colour, lw=width, zorder=z, clip_on=False, solid_capstyle="projecting")


def _heatmap_grids(m: MapSpec, rows: list[dict]) -> tuple[list, list, list, list]:
    """Cells of a heatmap: (x values, y values, facets, [(median of metric, failure rate)] per facet).

    The one computation behind the PNG map and the text map the command prints."""
    facets = sorted({r[m.facet] for r in rows}, key=str) if m.facet else [None]
    xs = sorted({r[m.x] for r in rows})
    ys = sorted({r[m.y] for r in rows})
    grids = []
    for f in facets:
        sub = [r for r in rows if m.facet is None or r[m.facet] == f]
        z = np.full((len(ys), len(xs)), math.nan)
        fail = np.full((len(ys), len(xs)), math.nan)
        for iy, yv in enumerate(ys):
            for ix, xv in enumerate(xs):
                cell = [r for r in sub if r[m.x] == xv and r[m.y] == yv]
                if cell:
                    z[iy, ix] = _cell_value(cell, m.metric)
                    fail[iy, ix] = _cell_value(cell, "failure_rate")
        grids.append((z, fail))
    return xs, ys, facets, grids


def text_maps(spec: StudySpec, records: list[dict]) -> list[str]:
    """The study's heatmaps as text: one table per facet, the median of the metric per cell, a cell
    with a failing run marked ``!`` (what ``haptic sweep`` prints; the PNGs show the same cells)."""
    rows = [_flat(r, spec.criterion) for r in records if r.get("metrics")]
    lines: list[str] = []
    for m in spec.maps:
        if m.kind != "heatmap" or not rows:
            continue
        xs, ys, facets, grids = _heatmap_grids(m, rows)
        for f, (z, fail) in zip(facets, grids):
            head = f"{m.metric} (median per cell; ! = a run fails the criterion)"
            lines.append(head + (f", {m.facet} = {f}" if m.facet else ""))
            corner = f"{m.y} / {m.x}"
            lines.append(f"  {corner:>32s} " + " ".join(f"{_fmt(v):>8s}" for v in xs))
            for iy, yv in enumerate(ys):
                cells = []
                for ix in range(len(xs)):
                    v = z[iy, ix]
                    cells.append(f"{'':>8s}" if not np.isfinite(v) else
                                 f"{v:7.3g}{'!' if fail[iy, ix] > 0 else ' '}")
                lines.append(f"  {_fmt(yv):>32s} " + " ".join(cells))
    return lines


def _maps(folder: Path, spec: StudySpec, rows: list[dict]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for n, m in enumerate(spec.maps):
        facets = sorted({r[m.facet] for r in rows}, key=str) if m.facet else [None]
        sub = {f: [r for r in rows if m.facet is None or r[m.facet] == f] for f in facets}
        label = _label(m.metric)
        if m.kind == "heatmap":
            xs, ys, facets, grids = _heatmap_grids(m, rows)
            fig, axs = plt.subplots(1, len(facets), figsize=(4.8 * len(facets) + 1.0, 4.6), squeeze=False,
                                    layout="constrained")
            allz = np.concatenate([g[0][np.isfinite(g[0])] for g in grids])
            pos = allz[allz > 0]
            norm = (LogNorm(vmin=pos.min(), vmax=pos.max()) if m.metric != "failure_rate" and pos.size
                    and pos.max() > 10 * pos.min() else None)
            for ax, f, (z, fail) in zip(axs[0], facets, grids):
                im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis", norm=norm,
                               vmin=None if norm else (0.0 if m.metric == "failure_rate" else np.nanmin(allz)),
                               vmax=None if norm else (1.0 if m.metric == "failure_rate" else np.nanmax(allz)))
                rgba = im.cmap(im.norm(np.where(np.isfinite(z), z, np.nanmin(allz))))
                for iy in range(len(ys)):
                    for ix in range(len(xs)):
                        if np.isfinite(z[iy, ix]):
                            r, g, b = rgba[iy, ix, :3]
                            dark = 0.2126 * r + 0.7152 * g + 0.0722 * b < 0.5  # relative luminance of the cell
                            ax.text(ix, iy, f"{z[iy, ix]:.3g}{'!' if fail[iy, ix] > 0 else ''}", ha="center",
                                    va="center", fontsize=7, color="white" if dark else "black")
                ok = np.isfinite(fail) & (fail == 0)
                _outline(ax, ok)
                ax.set_xticks(range(len(xs)), [_fmt(v) for v in xs], rotation=45)
                ax.set_yticks(range(len(ys)), [_fmt(v) for v in ys])
                ax.set_xlabel(_label(m.x))
                ax.set_ylabel(_label(m.y))
                if m.facet:
                    ax.set_title(f"{_label(m.facet)} = {f}", fontsize=9)
            fig.colorbar(im, ax=axs[0].tolist(), label=label + " (median per cell)")
            fig.suptitle(f"{m.title or spec.name}\nwhite outline: cells with no failing run; ! = a run fails "
                         f"(felt max > {spec.criterion.felt_max_n:g} N, a motor saturated or a limit cycle)", fontsize=9)
        else:
            fig, ax = plt.subplots(figsize=(6.0, 4.2))
            for f in facets:
                rs = [r for r in sub[f] if r[m.x] is not None]
                xs = sorted({r[m.x] for r in rs})
                if len(xs) > 12:  # continuous x (Monte Carlo): quantile bins
                    edges = np.quantile([r[m.x] for r in rs], np.linspace(0, 1, m.bins + 1))
                    groups = [[r for r in rs if lo <= r[m.x] <= hi] for lo, hi in zip(edges[:-1], edges[1:])]
                    centres = [0.5 * (lo + hi) for lo, hi in zip(edges[:-1], edges[1:])]
                else:
                    groups = [[r for r in rs if r[m.x] == xv] for xv in xs]
                    centres = xs
                yv = [_cell_value(g, m.metric) for g in groups]
                ax.plot(centres, yv, "o-", label=f"{m.facet} = {f}" if m.facet else None)
                if m.metric != "failure_rate":
                    ax.scatter([r[m.x] for r in rs], [r[m.metric] for r in rs if True], s=6, alpha=0.3)
            if m.metric == "failure_rate":
                ax.set_ylim(-0.03, 1.03)
            elif m.metric.startswith("felt"):
                ax.axhline(spec.criterion.felt_max_n, color="red", ls="--", lw=0.8, label="criterion")
                ax.set_yscale("log")
            elif m.metric.startswith("ratio"):
                ax.axhline(1.0, color="0.5", ls="--", lw=0.8)
                ax.set_yscale("log")
            ax.set_xlabel(_label(m.x))
            ax.set_ylabel(label + (" (median)" if m.metric != "failure_rate" else ""))
            ax.set_title(m.title or spec.name, fontsize=9)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
            fig.tight_layout()
        p = folder / f"{n:02d}_{m.kind}_{m.metric}_vs_{m.x}{'_' + m.y if m.y else ''}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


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
