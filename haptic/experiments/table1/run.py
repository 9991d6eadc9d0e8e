"""One run of ``haptic table1`` per configuration (``run_config``), the table (``run_table1``) and
its acceptance bands and targets; the constants of the table (``PAPER_TABLE1_N``, ``CONFIGS``)."""

from __future__ import annotations

import dataclasses
import math
import time


from controllers import COMPENSATOR_VARIANTS, CompensatorParams
from haptic.bilateral import DEFAULT_NET, FREE_SPACE, BilateralLoop, BilateralParams, default_params
from haptic.design import Design, default_design, design_for_rig, legacy_design
from haptic.loop import RunRecord
from haptic.metrics import run_metrics
from haptic.operator import Trajectory
from haptic.params import AXIS_NAMES
from haptic.rig import RIG_PRESETS, RigParams
from haptic.experiments.table1.paths import HandPathSpec


#: Table 1 of the paper: maximum sensed force [N] per axis X, Y, Z.
PAPER_TABLE1_N: dict[str, tuple[float, float, float]] = {
    "none": (10.0, 32.0, 14.0),
    "pd": (1.2, 1.9, 2.8),
    "pd_sm": (0.07, 0.14, 0.09),
}
CONFIGS: tuple[str, ...] = ("none", "pd", "pd_sm")
_LABEL = {"none": "no controller", "pd": "PD without compensation", "pd_sm": "PD with SM compensation"}
_ROT = AXIS_NAMES[3:]

#: ``--compensator`` names: every variant of ``controllers.COMPENSATOR_VARIANTS`` under the one rule
#: set (``default_design(variant=NAME)``), ``legacy`` (``legacy_design()``, PD included) and
#: ``paper`` (the paper's Appendix A law on every axis: eqest, Gamma 0.5 N, T_f 1 ms).
COMPENSATOR_CHOICES: tuple[str, ...] = tuple(COMPENSATOR_VARIANTS) + ("legacy", "paper")

#: Spiral speed factors and switching-gain factors of ``--sweep``.
SWEEP_SPEEDS: tuple[float, ...] = (0.8, 1.0, 1.2)
SWEEP_GAINS: tuple[float, ...] = (0.5, 0.71, 1.0, 1.41, 2.0)

#: Issue 9's targets for the default spiral, PD + SM: felt chatter and motor chatter [N] per axis.
TARGET_FELT_CHATTER_N: float = 0.005
TARGET_MOTOR_CHATTER_N: float = 0.5
#: The envelope's criterion: PD + SM felt max on every translation [N].
ENVELOPE_FELT_MAX_N: float = 0.2
#: Below this PD felt max [N, N m] an axis does not take part in "PD + SM below PD" (both negligible).
_NEGLIGIBLE = {"force": 0.01, "torque": 1e-4}


def design_for(name: str = "boundary", switching_scale: float = 1.0, kp: tuple[float, ...] | None = None) -> Design:
    """The design ``--compensator NAME`` runs (``COMPENSATOR_CHOICES``), Gamma times ``switching_scale``;
    ``kp`` (six values) overrides the K_p rule (``--kp``: K_d and the K_p low-pass follow their rules)."""
    if name not in COMPENSATOR_CHOICES:
        raise ValueError(f"--compensator {name!r}: choose one of {', '.join(COMPENSATOR_CHOICES)}")
    if name == "legacy":
        if kp is not None:
            raise ValueError("--kp does not apply to --compensator legacy (its own v0.1 gains)")
        return legacy_design(switching_scale=switching_scale)
    if name == "paper":
        base = default_design(kp=kp)
        paper = CompensatorParams()  # eqest, Gamma 0.5 N, T_f 1 ms (Appendix A)
        comp = (paper.replace(switching_gain_n=paper.switching_gain_n * switching_scale),) * 6
        return dataclasses.replace(base, compensator=comp, name="paper")
    d = default_design(switching_scale=switching_scale, variant=name, kp=kp)
    return d if name == "boundary" else dataclasses.replace(d, name=f"default ({name})")


def kp_from_option(values) -> tuple[float, ...] | None:
    """``--kp K`` (X, Y, Z) or ``--kp KX KY KZ`` -> six K_p values, the rotations' from the rule."""
    if values is None:
        return None
    v = list(values)
    if len(v) not in (1, 3) or not all(isinstance(x, (int, float)) and math.isfinite(x) and x >= 0 for x in v):
        raise ValueError(f"--kp must be one or three finite values >= 0 (X, Y, Z), got {values!r}")
    t = v * 3 if len(v) == 1 else v
    return tuple(float(x) for x in t) + tuple(p.kp for p in default_design().pd[3:])


# ------------------------------------------------------------------------------ one run
def run_config(mode: str, trajectory: Trajectory, params: BilateralParams | None = None, *,
               lc_point: dict | None = None) -> tuple[dict, RunRecord]:
    """Run one configuration on ``trajectory`` in free space; return (metrics, record).

    ``lc_point`` (``HandPathSpec.limit_cycle_point()``) adds the limit-cycle flag to the metrics.
    """
    p = params if params is not None else default_params(mode)
    loop = BilateralLoop(p.replace(mode=mode), trajectory, environment=FREE_SPACE)
    log = loop.run()
    met = run_metrics(log, loop.sim.motor_limit, lc_point)
    net = loop.law.net_summary()
    if net is not None:
        met["net"] = net
    return met, log


def _with_axes(met: dict) -> dict:
    """Per-axis felt max under the axis names (``x`` ... ``yaw``), the rest as it is."""
    return {ax: met["max"][i] for i, ax in enumerate(AXIS_NAMES)} | met


def evaluate_bands(configs: dict) -> dict[str, bool]:
    """The issue's acceptance bands from ``{"none"|"pd"|"pd_sm": {"max": [6 floats], ...}}``."""
    b: dict[str, bool] = {}
    paper = PAPER_TABLE1_N
    for i, ax in enumerate("xyz"):
        n, p, s = (configs[c]["max"][i] for c in CONFIGS)
        b[f"order_{ax}"] = n > p > s
        b[f"none_over_pd_4_30_{ax}"] = 4.0 <= n / p <= 30.0
        b[f"pd_over_pdsm_5_50_{ax}"] = 5.0 <= p / s <= 50.0
        b[f"none_over_pdsm_ge_50_{ax}"] = n / s >= 50.0
        b[f"none_within_30pct_{ax}"] = abs(n / paper["none"][i] - 1.0) <= 0.30
        b[f"pd_within_x2_{ax}"] = 0.5 <= p / paper["pd"][i] <= 2.0
        b[f"pdsm_le_0.2N_{ax}"] = s <= 0.2
    b["motor_within_limits"] = all(configs[c].get("motor_within_limits", True) for c in CONFIGS)
    b["tracking_le_10mm_pd_pdsm"] = all(
        max(configs[c].get("tracking_error_max_m", [0.0])) <= 0.010 for c in ("pd", "pd_sm")
    )
    return b


def evaluate_targets(configs: dict, *, rotates: bool = False, translations: bool = True) -> dict[str, bool]:
    """The design targets for PD + SM (meant for the default spiral): felt max <= the paper's row,
    felt chatter <= 5 mN and motor chatter <= 0.5 N per translation, no saturation, no limit cycle;
    with a rotating grip (``rotates``) also felt torque none > PD > PD + SM on roll, pitch, yaw;
    without ``translations`` (a wrist-only path) the X/Y/Z felt-max targets are left out."""
    t: dict[str, bool] = {}
    s = configs.get("pd_sm")
    if s is not None:
        for i, ax in enumerate("xyz"):
            if translations:
                t[f"pdsm_felt_le_paper_{ax}"] = s["max"][i] <= PAPER_TABLE1_N["pd_sm"][i]
            t[f"pdsm_felt_chatter_le_5mN_{ax}"] = s["chatter_felt_rms_n"][i] <= TARGET_FELT_CHATTER_N
            t[f"pdsm_motor_chatter_le_0.5N_{ax}"] = s["chatter_motor_rms_n"][i] <= TARGET_MOTOR_CHATTER_N
        t["pdsm_not_saturated"] = not s["motor_saturated"]
        if "limit_cycle" in s:
            t["pdsm_no_limit_cycle"] = not s["limit_cycle"]
    if rotates and set(CONFIGS) <= set(configs):
        for j, ax in enumerate(_ROT):
            n, p, sm = (configs[c]["max"][3 + j] for c in CONFIGS)
            t[f"torque_order_{ax}"] = n > p > sm
    return t


def run_table1(
    *,
    speed_scale: float = 1.0,
    switching_scale: float = 1.0,
    freehand_seed: int | None = None,
    configs: tuple[str, ...] = CONFIGS,
    keep_logs: bool = False,
    on_config=None,
    path: HandPathSpec | None = None,
    compensator: str = "boundary",
    on_progress=None,
    kp: tuple[float, ...] | None = None,
    rig: RigParams | None = None,
    design_rig: RigParams | None = None,
    net: bool = True,
    grip_damping_scale: float = 1.0,
    grip_stiffness_scale: float = 1.0,
    design_grip_max: float = 1.0,
    pd_scale: float = 1.0,
) -> dict:
    """Run the three configurations on the hand's path; return the JSON-ready result.

    Args:
        speed_scale: factor on the spiral frequency (of ``path``; default path: 1.2 Hz).
        switching_scale: factor on every Gamma.
        freehand_seed: freehand spiral with this seed (only without ``path``).
        configs: which of ``CONFIGS`` to run.
        keep_logs: keep each configuration's ``RunRecord`` under ``"_logs"`` (not JSON).
        on_config: ``on_config(mode, log)`` is called with each configuration's record as soon as
            it has completed, e.g. to flush it to a recording; a ``KeyboardInterrupt`` it raises (a
            deferred Ctrl-C) ends the loop like one during the run, with this configuration kept.
        path: the hand's path (default: the Table 1 spiral, ``HandPathSpec()``).
        compensator: ``COMPENSATOR_CHOICES`` name of the design (default: the default design).
        on_progress: ``on_progress(mode)`` after each configuration (progress reports).
        kp: six K_p values instead of the K_p rule (``--kp``; evidence runs, not a tuning knob).
        rig: the realism model the runs meet (``haptic.rig``; default ideal).
        design_rig: the rig the design is made for (``haptic.design.design_for_rig``; default:
            ``rig``); ``ideal`` with a realistic ``rig`` shows the ideal design on a real device.
        net: the runtime safety net on (``controllers.passivity``).
        grip_damping_scale, grip_stiffness_scale: factors on the simulated hand's grip damping and
            stiffness (a firmer or a looser grasp than the design assumes).
        design_grip_max: the firmest grip the design must hold (``design_for_rig``'s
            ``grip_scale_max``; 1: the design hand).
        pd_scale: factor on the design's K_p on every axis, K_d following its grip-mode rule
            (``K_d ~ sqrt(1 + K_p)``), filters kept: the stress grid's evidence of what any gain of
            force feedback feels (``haptic.experiments.stress.pd_gain_evidence``), not a tuning knob.

    Returns:
        ``{"configs": {mode: {"x" ... "yaw", "max", "p99", "rms", "chatter_felt_rms_n", ...}},
        "p99": {mode: {"x","y","z"}}, "rms": {...}, "torques": {...}, "paper": {...},
        "bands": {name: bool}, "targets": {name: bool}, "path": {...}, "wall_s", ...}``; with
        ``keep_logs`` also ``"_logs"`` (RunRecord per mode, not JSON).
    """
    t0 = time.perf_counter()
    spec = path if path is not None else HandPathSpec(freehand_seed=freehand_seed)
    if speed_scale != 1.0:
        if not (speed_scale > 0 and math.isfinite(speed_scale)):
            raise ValueError(f"spiral speed scale must be > 0 and finite, got {speed_scale!r}")
        spec = dataclasses.replace(spec, frequency_hz=spec.frequency_hz * speed_scale)
    traj = spec.trajectory()
    rig = RIG_PRESETS["ideal"] if rig is None else rig
    design_rig = rig if design_rig is None else design_rig
    for name, v in (("--grip-damping-scale", grip_damping_scale), ("--grip-stiffness-scale", grip_stiffness_scale)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.05 <= v <= 20):
            raise ValueError(f"{name} must be in [0.05, 20], got {v!r}")
    if design_rig.ideal and design_grip_max == 1.0:
        design = design_for(compensator, switching_scale, kp)
    else:
        if compensator in ("legacy", "paper") or kp is not None:
            raise ValueError(f"a design for rig {design_rig.name!r} follows the rules: --compensator {compensator!r} "
                             "and --kp do not combine with it (give --design-rig ideal)")
        design = design_for_rig(design_rig, switching_scale=switching_scale, variant=compensator,
                                grip_scale_max=design_grip_max)
    if pd_scale != 1.0:
        if not (math.isfinite(pd_scale) and pd_scale >= 0):
            raise ValueError(f"pd_scale must be finite and >= 0, got {pd_scale!r}")
        design = dataclasses.replace(design, pd=tuple(
            dataclasses.replace(q, kp=q.kp * pd_scale, kd_s=q.kd_s * math.sqrt((1.0 + q.kp * pd_scale) / (1.0 + q.kp)))
            for q in design.pd))
    h = design.hand
    hand = dataclasses.replace(
        h, grip_damping_n_s_per_m=h.grip_damping_n_s_per_m * grip_damping_scale,
        grip_damping_n_m_s_per_rad=h.grip_damping_n_m_s_per_rad * grip_damping_scale,
        grip_stiffness_n_per_m=h.grip_stiffness_n_per_m * grip_stiffness_scale,
        grip_stiffness_n_m_per_rad=h.grip_stiffness_n_m_per_rad * grip_stiffness_scale)
    out_cfg, logs = {}, {}
    interrupted = False
    for mode in configs:
        try:
            params = BilateralParams.from_design(mode, design).replace(
                rig=rig, net=DEFAULT_NET if net else None, hand=hand)
            met, log = run_config(mode, traj, params,
                                  lc_point=spec.limit_cycle_point() if mode == "pd_sm" else None)
        except KeyboardInterrupt:  # Ctrl-C: keep the configurations that completed
            interrupted = True
            break
        out_cfg[mode] = _with_axes(met)
        if keep_logs:
            logs[mode] = log
        if on_config is not None:
            try:
                on_config(mode, log)
            except KeyboardInterrupt:
                interrupted = True
                break
        if on_progress is not None:
            on_progress(mode)
    complete = set(out_cfg) == set(CONFIGS)
    result = {
        "configs": out_cfg,
        "p99": {m: dict(zip("xyz", c["p99"][:3])) for m, c in out_cfg.items()},
        "rms": {m: dict(zip("xyz", c["rms"][:3])) for m, c in out_cfg.items()},
        "torques": {m: dict(zip(_ROT, c["max"][3:])) for m, c in out_cfg.items()},
        "beyond_the_paper": ["roll", "pitch", "yaw", "chatter_felt_rms_n", "chatter_motor_rms_n", "limit_cycle"],
        "paper": {m: dict(zip("xyz", v)) for m, v in PAPER_TABLE1_N.items()},
        # Not after a Ctrl-C; the paper's X/Y/Z bands mean nothing when the hand only turns the grip.
        "bands": evaluate_bands(out_cfg) if complete and not spec.wrist_only else {},
        "targets": evaluate_targets(out_cfg, rotates=spec.rotates, translations=not spec.wrist_only) if complete else {},
        "path": spec.as_dict() | {"label": spec.label()},
        "compensator": compensator,
        "design": design.summary(),
        "speed_scale": speed_scale,
        "switching_scale": switching_scale,
        "kp_override": None if kp is None else list(kp),
        "rig": rig.summary(),
        "design_rig": design_rig.name,
        "design_grip_max": design_grip_max,
        "net_enabled": bool(net),
        "grip_damping_scale": grip_damping_scale,
        "grip_stiffness_scale": grip_stiffness_scale,
        "spiral_duration_s": traj.duration_s,
        "wall_s": time.perf_counter() - t0,
        "interrupted": interrupted,
    }
    if keep_logs:
        result["_logs"] = logs
    return result
