"""``haptic table1 --compare``, ``--envelope`` and ``--sweep``: the table's runs over every
compensator, over the declared envelope, and over spiral speeds and switching gains."""

from __future__ import annotations

import dataclasses
import statistics


from haptic.bilateral import BilateralParams
from haptic.design import DEFAULT_ENVELOPE, default_design
from haptic.params import AXIS_NAMES
from haptic.experiments.table1.paths import HandPathSpec, fastest_admitted_frequency_hz
from haptic.experiments.table1.run import COMPENSATOR_CHOICES, CONFIGS, ENVELOPE_FELT_MAX_N, PAPER_TABLE1_N, SWEEP_GAINS, SWEEP_SPEEDS, _NEGLIGIBLE, _with_axes, design_for, evaluate_bands, run_config, run_table1


# ------------------------------------------------------------------------------ compare, envelope
def run_compare(path: HandPathSpec | None = None, *, names: tuple[str, ...] = COMPENSATOR_CHOICES,
                switching_scale: float = 1.0, on_progress=None, net: bool = False) -> dict:
    """The pd_sm row for each compensator ``names`` on ``path``, beside one none and one PD run of the
    default design (``legacy`` runs with its own PD as well). Unstable runs are reported, not raised.

    The safety net is off by default here: the comparison is of the laws themselves (with the net,
    every law that limit-cycles would show the PD row it falls back to)."""
    spec = path if path is not None else HandPathSpec()
    traj = spec.trajectory()
    lc = spec.limit_cycle_point()
    base = default_design(switching_scale=switching_scale)
    rows: dict[str, dict] = {}
    for mode in ("none", "pd"):
        rows[mode] = _with_axes(run_config(mode, traj, BilateralParams.from_design(mode, base))[0])
        if on_progress is not None:
            on_progress(mode)
    comps: dict[str, dict] = {}
    for name in names:
        try:
            params = BilateralParams.from_design("pd_sm", design_for(name, switching_scale))
            met, _ = run_config("pd_sm", traj, params if net else params.replace(net=None), lc_point=lc)
            comps[name] = _with_axes(met) | {"error": None}
        except FloatingPointError as exc:  # an unstable configuration
            comps[name] = {"error": f"{type(exc).__name__}: {exc}"}
        if on_progress is not None:
            on_progress(name)
    return {"path": spec.as_dict() | {"label": spec.label()}, "none": rows["none"], "pd": rows["pd"],
            "compensators": comps, "paper": dict(zip("xyz", PAPER_TABLE1_N["pd_sm"])), "net_enabled": net}


def envelope_paths() -> tuple[tuple[str, HandPathSpec], ...]:
    """The declared envelope's paths (label, spec): frequencies, radius, axes, freehand, wrist."""
    f250 = fastest_admitted_frequency_hz(0.25)
    return (
        ("default spiral 1.2 Hz", HandPathSpec()),
        ("spiral 0.6 Hz", HandPathSpec(frequency_hz=0.6)),
        ("spiral 1.6 Hz", HandPathSpec(frequency_hz=1.6)),
        ("radius 250 mm, 1.2 Hz", HandPathSpec(radius_end_m=0.25)),
        (f"radius 250 mm, {f250:g} Hz (fastest <= a cap)", HandPathSpec(radius_end_m=0.25, frequency_hz=f250)),
        ("axis (1, -1, 1)", HandPathSpec(axis=(1.0, -1.0, 1.0))),
        ("axis (0, 0, 1)", HandPathSpec(axis=(0.0, 0.0, 1.0))),
        ("axis (1, 0, 0)", HandPathSpec(axis=(1.0, 0.0, 0.0))),
        ("freehand seed 1", HandPathSpec(freehand_seed=1)),
        ("freehand seed 2", HandPathSpec(freehand_seed=2)),
        ("freehand seed 3", HandPathSpec(freehand_seed=3)),
        ("wrist +-30 deg 0.5 Hz alone", HandPathSpec(wrist_only=True, wrist_deg=30.0)),
        ("wrist +-30 deg 1 Hz alone", HandPathSpec(wrist_only=True, wrist_deg=30.0, wrist_freq_hz=1.0)),
        ("default spiral + wrist 0.5 Hz", HandPathSpec(wrist_deg=30.0)),
        ("spiral 1.6 Hz + wrist 0.5 Hz", HandPathSpec(frequency_hz=1.6, wrist_deg=30.0)),
        ("freehand seed 1 + wrist 0.5 Hz", HandPathSpec(freehand_seed=1, wrist_deg=30.0)),
    )


def envelope_verdict(pd: dict, sm: dict) -> tuple[bool, list[str]]:
    """PASS / FAIL of one envelope path and the reasons it failed.

    PASS: PD + SM felt max <= 0.2 N on X, Y, Z and below PD on every axis (rotations included)
    where PD's felt max is above ~nothing (10 mN, 0.1 mN m), no motor saturation, no limit cycle.
    """
    why = []
    for i, ax in enumerate(AXIS_NAMES):
        if i < 3 and sm["max"][i] > ENVELOPE_FELT_MAX_N:
            why.append(f"{ax} {sm['max'][i]:.3f} N > {ENVELOPE_FELT_MAX_N:g} N")
        neg = _NEGLIGIBLE["force" if i < 3 else "torque"]
        if pd["max"][i] > neg and not sm["max"][i] < pd["max"][i]:
            why.append(f"{ax} not below PD")
    if sm["motor_saturated"]:
        why.append("saturated")
    if sm.get("limit_cycle"):
        why.append(f"limit cycle {sm['limit_cycle_amp_n']:.2f} N at {sm['limit_cycle_freq_hz']:.1f} Hz")
    return not why, why


def run_envelope(*, compensator: str = "boundary", on_progress=None,
                 paths: tuple[tuple[str, HandPathSpec], ...] | None = None) -> dict:
    """PD and PD + SM of the design on every path of the declared envelope (no retuning per path)."""
    paths = envelope_paths() if paths is None else paths
    design = design_for(compensator)
    rows = []
    for label, spec in paths:
        traj = spec.trajectory()
        lc = spec.limit_cycle_point()
        res = {}
        for mode in ("pd", "pd_sm"):
            try:
                res[mode] = _with_axes(run_config(mode, traj, BilateralParams.from_design(mode, design),
                                                  lc_point=lc if mode == "pd_sm" else None)[0])
            except FloatingPointError as exc:
                res[mode] = {"error": f"{type(exc).__name__}: {exc}"}
            if on_progress is not None:
                on_progress(f"{label} {mode}")
        if any("error" in r for r in res.values()):
            ok, why = False, [r["error"] for r in res.values() if "error" in r]
        else:
            ok, why = envelope_verdict(res["pd"], res["pd_sm"])
        rows.append({"label": label, "path": spec.as_dict() | {"label": spec.label()}, "rotates": spec.rotates,
                     "pd": res["pd"], "pd_sm": res["pd_sm"], "pass": ok, "failed_because": why})
    return {"envelope": DEFAULT_ENVELOPE.describe(), "compensator": compensator,
            "criterion": f"PD+SM felt max <= {ENVELOPE_FELT_MAX_N:g} N on X/Y/Z and below PD on every axis, "
                         "no motor saturation, no limit cycle (haptic.metrics.limit_cycle_metrics)",
            "rows": rows, "all_pass": all(r["pass"] for r in rows)}


def _sweep(*, compensator: str = "boundary", path: HandPathSpec | None = None, progress=None) -> dict:
    """Spiral speed x switching gain; none and PD do not depend on Gamma, so they run once per speed."""
    spec = path if path is not None else HandPathSpec()
    runs = []
    for sp in SWEEP_SPEEDS:
        base = run_table1(speed_scale=sp, configs=("none", "pd"), path=spec, compensator=compensator,
                          on_progress=(lambda m: progress.advance(1, f"x{sp:g} {m}")) if progress else None)
        s = dataclasses.replace(spec, frequency_hz=spec.frequency_hz * sp)
        traj = s.trajectory()
        for g in SWEEP_GAINS:
            met, _ = run_config("pd_sm", traj, BilateralParams.from_design("pd_sm", design_for(compensator, g)),
                                lc_point=s.limit_cycle_point())
            if progress is not None:
                progress.advance(1, f"x{sp:g} Gamma x{g:g}")
            cfg = dict(base["configs"])
            cfg["pd_sm"] = met
            runs.append({"speed_scale": sp, "switching_scale": g,
                         "max": {m: cfg[m]["max"][:3] for m in CONFIGS}, "bands": evaluate_bands(cfg)})
    names = list(runs[0]["bands"])
    freq = {n: sum(r["bands"][n] for r in runs) / len(runs) for n in names}
    median_cfg = {
        m: {"max": [statistics.median(r["max"][m][i] for r in runs) for i in range(3)]} for m in CONFIGS
    }
    median_bands = {k: v for k, v in evaluate_bands(median_cfg).items() if k not in ("motor_within_limits", "tracking_le_10mm_pd_pdsm")}
    return {"runs": runs, "band_frequency": freq, "median": median_cfg, "median_bands": median_bands}
