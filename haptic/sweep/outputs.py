"""A study's outputs: statistics against the criterion, ``runs.csv`` / ``runs.parquet`` /
``summary.json``, and the robustness maps (text and PNG)."""

from __future__ import annotations

import csv
import json
import math
import platform
from pathlib import Path
from typing import Any

import numpy as np

from haptic.metrics import METRIC_NAMES
from haptic.sweep.journal import JOURNAL
from haptic.sweep.spec import Criterion, MapSpec, PARAMETERS, StudySpec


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
    "round_trip_ms": "round-trip delay [ms]",
    "loss": "message loss (each direction)",
    "architecture": "architecture",
    "k_ratio": "felt stiffness / alpha_f alpha_p k_env",
    "k_felt_n_per_m": "felt stiffness [N/m]",
    "drift_end_m": "slave drift after the retract [m]",
    "drift_hold_end_m": "slave drift at the end of the hold [m]",
    "energy_generated_max_j": "energy the channel generated, max [J]",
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
