"""Study specifications: the parameters of one point (``PARAMETERS``), the study file's schema
(``StudySpec``, ``parse_spec``, ``load_spec``), the bundled presets (``haptic/sweep_presets/*.toml``)
and a study's points (``expand_points``). The layout of a study file is in ``haptic.sweep``'s
docstring."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from controllers.sliding_mode import COMPENSATOR_VARIANTS
from controllers.teleop import ARCHITECTURES, DEFAULT_ARCHITECTURE
from haptic.metrics import LIMIT_CYCLE_AMPLITUDE_N, METRIC_NAMES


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

# the compensator's own list, so a new variant is sweepable without touching this module
_VARIANTS = COMPENSATOR_VARIANTS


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
    "experiment": _Param("spiral", "choice", "spiral: Table 1's free-space spiral (the parameters above); "
                         "tele-contact: haptic contact's pd_sm push with the slave across a channel "
                         "(haptic tele-study's run; the parameters below)", ("spiral", "tele-contact")),
    # tele-contact (haptic.experiments.tele.tele_run; docs/teleoperation.md)
    "architecture": _Param(DEFAULT_ARCHITECTURE, "choice", "bilateral architecture across the channel",
                           tuple(ARCHITECTURES)),
    "round_trip_ms": _Param(0.0, "nonneg", "round-trip delay [ms], split evenly between the two directions"),
    "loss": _Param(0.0, "nonneg", "probability that a message is lost, 0 to 1 (each direction)"),
    "environment": _Param("wall", "choice", "contact environment: the stiff wall (x) or the soft sample (z)",
                          ("wall", "sample")),
    "channel_seed": _Param(0, "int", "seed of the channel's random draws"),
}

#: Parameters added with the tele-contact experiment: left out of a point's id while they hold their
#: default, so the ids (and journals) of spiral studies made before them stay what they were.
_ID_OPTIONAL: tuple[str, ...] = ("experiment", "architecture", "round_trip_ms", "loss", "environment",
                                 "channel_seed")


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
    """Stable id of a point: SHA-256 of its canonical JSON, first 16 hex digits (``_ID_OPTIONAL``
    parameters at their default left out)."""
    point = {k: v for k, v in point.items() if k not in _ID_OPTIONAL or v != PARAMETERS[k].default}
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
    stable: bool = False
    """A tele-contact run is not stable (a limit cycle in the hold, the master's safety net left the
    compensator, or it diverged: ``haptic tele-study``'s "stable")."""
    passive: bool = False
    """A tele-contact run's channel generated energy beyond its architecture's declared storage."""

    def describe(self) -> str:
        parts = [f"PD+SM felt max > {self.felt_max_n:g} N on X, Y or Z"]
        if self.saturation:
            parts.append("a translational motor saturated")
        if self.limit_cycle:
            parts.append(f"limit cycle (spectral peak >= {LIMIT_CYCLE_AMPLITUDE_N:g} N in [max(2.5 f_path, 2 Hz), 50 Hz])")
        if self.stable:
            parts.append("a tele-contact run not stable (hold limit cycle, net fell back, diverged)")
        if self.passive:
            parts.append("its channel generated energy")
        parts.append("or the run raised")
        return ", or ".join(parts[:-1]) + ", " + parts[-1]

    def failed(self, record: dict) -> bool:
        """Whether ``record`` (a journal record) fails this criterion (a metric a point's experiment
        does not have, None, fails nothing)."""
        if record.get("error"):
            return True
        m = record["metrics"]
        felt = m.get("felt_max_n")
        return bool(
            (felt is not None and felt > self.felt_max_n)
            or (self.saturation and m.get("motor_saturated"))
            or (self.limit_cycle and m.get("limit_cycle"))
            or (self.stable and m.get("stable") is False)
            or (self.passive and m.get("passive") is False)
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
    for k in ("saturation", "limit_cycle", "stable", "passive"):
        if not isinstance(crit_in.get(k, True), bool):
            raise ValueError(f"{source} [criterion]: {k} must be true or false, got {crit_in[k]!r}")
    criterion = Criterion(float(fm), crit_in.get("saturation", True), crit_in.get("limit_cycle", True),
                          crit_in.get("stable", False), crit_in.get("passive", False))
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


def _spiral(point: dict):
    from haptic.operator import SpiralPath

    return SpiralPath(
        frequency_hz=point["path_frequency_hz"], radius_start_m=point["radius_start_m"],
        radius_end_m=point["radius_end_m"], turns=point["turns"], axis=PATH_AXES[point["path_axis"]],
    )


def _check_point(point: dict, source: str) -> None:
    """Cheap checks of a combination (path duration vs ramp, a loss beyond 1) before any worker starts."""
    if point.get("loss", 0.0) > 1.0:
        raise ValueError(f"{source}: parameter 'loss' = {point['loss']!r} must be a probability from 0 to 1")
    try:
        _spiral(point).duration_s
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None
