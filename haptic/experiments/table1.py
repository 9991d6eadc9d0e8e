"""``haptic table1``: the Table 1 spiral benchmark (paper Sect. 6, Table 1, Figs. 24-25).

The operator model (``haptic.operator``) moves the master along the spatial spiral with force
control off, with PD force control, and with PD + sliding-mode compensation, through the control
spine (``haptic.loop``) in its bilateral configuration (``haptic.bilateral.BilateralLoop``), the
slave in free space. Reported per axis: max |F_o| (the paper's "maximum sensed force"), p99 and
RMS beside it, the chatter (RMS above 50 Hz of the felt force and of the motor force,
``haptic.metrics.high_frequency_rms``), the rotational torques (beyond the paper: it reports only
X / Y / Z), the reduction ratios, motor peaks and tracking errors, and the acceptance bands.

The gains are the default design (``haptic.design.default_design``: PD gain from the grip-mode
margin, K_d on the rendered grip mode, the sliding-mode rule from each axis' breakaway force and
the envelope's equivalent-control rate), never fitted to the paper's PD or PD + SM rows; the Y
and Z masses are the ones ``haptic calibrate`` fitted on the "no controller" row only. See
``haptic/design.py`` for the rules and their reasons. ``--compensator NAME`` picks another
variant under the same rules (or ``legacy`` / ``paper``), ``--compare`` runs them all, and
``--envelope`` runs the declared operating envelope (``haptic.design.DEFAULT_ENVELOPE``).

Limit-cycle flag (PD + SM runs): ``haptic.sweep.limit_cycle_metrics`` (a spectral peak of the
felt force on X / Y / Z >= 0.1 N between max(2.5 f_path, 2 Hz) and 50 Hz in the second half of
the full-speed part or in the slow-down), the same definition as ``haptic sweep``. It is not
applied to the none / PD rows: their felt force carries the path's friction harmonics in that band.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers import COMPENSATOR_VARIANTS, CompensatorParams
from haptic.bilateral import DEFAULT_NET, FREE_SPACE, BilateralLoop, BilateralParams, default_params
from haptic.design import DEFAULT_ENVELOPE, Design, default_design, design_for_rig, legacy_design
from haptic.design import compensator_rule as default_compensator  # noqa: F401 (re-exported, tests)
from haptic.loop import RunRecord
from haptic.metrics import high_frequency_rms
from haptic.operator import FreehandSpiral, SpiralPath, Trajectory, WristPath
from haptic.params import AXIS_NAMES, CONTROL_PERIOD_S
from haptic.rig import RIG_PRESETS, RigParams, add_rig_arguments, rig_from_args, rig_from_options

__all__ = [
    "PAPER_TABLE1_N",
    "CONFIGS",
    "COMPENSATOR_CHOICES",
    "HandPathSpec",
    "envelope_paths",
    "default_params",
    "design_for",
    "spiral_trajectory",
    "run_config",
    "run_table1",
    "run_compare",
    "run_envelope",
    "evaluate_bands",
    "evaluate_targets",
    "export_runs",
    "register",
]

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


# ------------------------------------------------------------------------------ the hand's path
_SPIRAL = SpiralPath()


@dataclass(frozen=True, slots=True, kw_only=True)
class HandPathSpec:
    """The operator's intended path of a run: the spiral (or a freehand one), wrist rotations on top.

    Defaults: the Table 1 spiral (50 -> 200 mm over 4 turns at 1.2 Hz about (1, 1, 1), advancing
    250 mm), no added wrist motion. ``wrist_only``: the hand holds the handle at home and only turns
    the grip for ``wrist_duration_s``. The speed ramps are 0.5 s, or half the spiral if it is shorter.
    """

    # the spiral's defaults are SpiralPath's (one place for the Table 1 helix)
    frequency_hz: float = _SPIRAL.frequency_hz
    radius_start_m: float = _SPIRAL.radius_start_m
    radius_end_m: float = _SPIRAL.radius_end_m
    turns: float = _SPIRAL.turns
    axis: tuple[float, float, float] = _SPIRAL.axis
    advance_m: float = _SPIRAL.advance_m
    freehand_seed: int | None = None
    wrist_deg: float = 0.0
    wrist_freq_hz: float = 0.5
    wrist_only: bool = False
    wrist_duration_s: float = 4.0

    def spiral(self) -> SpiralPath:
        """The base spiral."""
        ramp = min(0.5, 0.5 * self.turns / self.frequency_hz)
        return SpiralPath(radius_start_m=self.radius_start_m, radius_end_m=self.radius_end_m, turns=self.turns,
                          frequency_hz=self.frequency_hz, advance_m=self.advance_m,
                          axis=tuple(float(v) for v in self.axis), ramp_s=ramp)

    def trajectory(self) -> Trajectory:
        """Sampled on the control grid; ``ValueError`` for an unreachable path (cached)."""
        return _trajectory(self)

    @property
    def rotates(self) -> bool:
        """Whether the grip turns (wrist motion, or the freehand path's small wrist rotations)."""
        return self.wrist_deg > 0 or (self.freehand_seed is not None and not self.wrist_only)

    def limit_cycle_point(self) -> dict:
        """What ``haptic.sweep.limit_cycle_metrics`` needs: the path frequency and its turns."""
        if self.wrist_only:
            return {"path_frequency_hz": self.wrist_freq_hz, "turns": self.wrist_freq_hz * self.wrist_duration_s}
        return {"path_frequency_hz": self.frequency_hz, "turns": self.turns}

    def label(self) -> str:
        """Short description, e.g. ``spiral 1.2 Hz, 50-200 mm, 4 turns, axis (1, 1, 1)``."""
        wrist = f"wrist +-{self.wrist_deg:g} deg at {self.wrist_freq_hz:g} Hz"
        if self.wrist_only:
            return f"{wrist} alone ({self.wrist_duration_s:g} s)"
        ax = ", ".join(f"{v:g}" for v in self.axis)
        s = (f"{'freehand (seed %d) ' % self.freehand_seed if self.freehand_seed is not None else ''}spiral "
             f"{self.frequency_hz:g} Hz, {self.radius_start_m * 1e3:g}-{self.radius_end_m * 1e3:g} mm, "
             f"{self.turns:g} turns, axis ({ax})")
        return s + (f" + {wrist}" if self.wrist_deg > 0 else "")

    def as_dict(self) -> dict:
        """JSON-ready fields."""
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in dataclasses.fields(self)}


@functools.lru_cache(maxsize=32)
def _trajectory(spec: HandPathSpec) -> Trajectory:
    if spec.wrist_only:
        return WristPath(base=None, amplitude_deg=spec.wrist_deg, frequency_hz=spec.wrist_freq_hz,
                         duration_s=spec.wrist_duration_s).sample(CONTROL_PERIOD_S)
    base = spec.spiral()
    path = base if spec.freehand_seed is None else FreehandSpiral(base=base, seed=spec.freehand_seed)
    if spec.wrist_deg > 0:
        return WristPath(base=path, amplitude_deg=spec.wrist_deg, frequency_hz=spec.wrist_freq_hz).sample(
            CONTROL_PERIOD_S)
    return path.sample(CONTROL_PERIOD_S)


def spiral_trajectory(speed_scale: float = 1.0, *, freehand_seed: int | None = None) -> Trajectory:
    """The Table 1 spiral (notes section 10) at ``speed_scale`` x 1.2 Hz; optionally freehand."""
    if not (speed_scale > 0 and math.isfinite(speed_scale)):
        raise ValueError(f"spiral speed scale must be > 0 and finite, got {speed_scale!r}")
    return HandPathSpec(frequency_hz=1.2 * speed_scale, freehand_seed=freehand_seed).trajectory()


def fastest_admitted_frequency_hz(radius_end_m: float, *, step_hz: float = 0.1) -> float:
    """The fastest spiral frequency (0.6-1.6 Hz, ``step_hz`` steps) whose path at ``radius_end_m`` keeps
    every translation within the envelope's acceleration cap (``DEFAULT_ENVELOPE.translation``)."""
    cap = DEFAULT_ENVELOPE.translation.max_acceleration_m_per_s2
    f = 1.6
    while f >= 0.6 - 1e-9:
        tr = HandPathSpec(frequency_hz=round(f, 3), radius_end_m=radius_end_m).trajectory()
        if np.abs(tr.acc[:, :3]).max() <= cap:
            return round(f, 3)
        f -= step_hz
    raise ValueError(f"no spiral frequency in 0.6-1.6 Hz keeps |a| <= {cap:g} m/s^2 at radius {radius_end_m} m")


# ------------------------------------------------------------------------------ one run
def _metrics(log: RunRecord, motor_limit: np.ndarray, lc_point: dict | None = None) -> dict:
    f = np.abs(log.operator_force)
    err = np.abs(log.master_pos - log.intended_pos)
    motor_peak = np.abs(log.motor_force).max(axis=0)
    within = bool((motor_peak < motor_limit * (1 - 1e-9)).all())
    out = {
        "max": f.max(axis=0).tolist(),
        "p99": np.percentile(f, 99, axis=0).tolist(),
        "rms": np.sqrt(np.mean(log.operator_force**2, axis=0)).tolist(),
        "chatter_felt_rms_n": high_frequency_rms(log.operator_force, log.dt_s).tolist(),
        "chatter_motor_rms_n": high_frequency_rms(log.motor_force, log.dt_s).tolist(),
        "motor_peak": motor_peak.tolist(),
        "motor_limit": np.asarray(motor_limit, dtype=float).tolist(),
        "motor_within_limits": within,
        "motor_saturated": not within,
        "tracking_error_max_m": err[:, :3].max(axis=0).tolist(),
        "tracking_error_max_rad": err[:, 3:].max(axis=0).tolist(),
        "slave_tracking_error_max_m": np.abs(log.slave_pos - log.slave_ref)[:, :3].max(axis=0).tolist(),
        "slave_clamps": log.slave_clamps,
    }
    if lc_point is not None:
        from haptic.sweep import limit_cycle_metrics  # numpy-only at import, no side effects

        out.update(limit_cycle_metrics(log.operator_force, log.dt_s, lc_point))
    return out


def run_config(mode: str, trajectory: Trajectory, params: BilateralParams | None = None, *,
               lc_point: dict | None = None) -> tuple[dict, RunRecord]:
    """Run one configuration on ``trajectory`` in free space; return (metrics, record).

    ``lc_point`` (``HandPathSpec.limit_cycle_point()``) adds the limit-cycle flag to the metrics.
    """
    p = params if params is not None else default_params(mode)
    loop = BilateralLoop(p.replace(mode=mode), trajectory, environment=FREE_SPACE)
    log = loop.run()
    met = _metrics(log, loop.sim.motor_limit, lc_point)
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
    """Issue 9's must-shows for PD + SM (meant for the default spiral): felt max <= the paper's row,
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
                         "no motor saturation, no limit cycle (haptic.sweep.limit_cycle_metrics)",
            "rows": rows, "all_pass": all(r["pass"] for r in rows)}


# ------------------------------------------------------------------------------ export
#: What ``--export DIR`` writes per configuration (npz keys; the CSV has one column per axis).
EXPORT_SIGNALS: tuple[tuple[str, str], ...] = (
    ("operator_force", "f_o"), ("motor_force", "f_act"), ("master_pos", "x_m"), ("intended_pos", "x_d"))


def export_runs(logs: dict[str, RunRecord], out_dir: Path, *, csv: bool = True) -> list[Path]:
    """Write ``DIR/<config>.npz`` (``t_s`` (n,), ``operator_force`` / ``motor_force`` / ``master_pos`` /
    ``intended_pos`` (n, 6) in SI units, ``AXIS_NAMES`` order, plus ``axis_names``) and, with ``csv``,
    ``DIR/<config>.csv`` (one row per 0.4 ms tick, a header naming each column with its unit)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(exist_ok=True)
    files = []
    for mode, log in logs.items():
        arrays = {"t_s": log.t_s} | {key: np.ascontiguousarray(getattr(log, attr)) for key, attr in EXPORT_SIGNALS}
        p = out_dir / f"{mode}.npz"
        np.savez(p, **arrays, axis_names=np.array(AXIS_NAMES))
        files.append(p)
        if csv:
            units = {"operator_force": ("N", "N m"), "motor_force": ("N", "N m"), "master_pos": ("m", "rad"),
                     "intended_pos": ("m", "rad")}
            cols = ["t_s"] + [f"{key}_{ax}_{units[key][0 if i < 3 else 1].replace(' ', '_')}"
                              for key, _ in EXPORT_SIGNALS for i, ax in enumerate(AXIS_NAMES)]
            table = np.column_stack([arrays["t_s"]] + [arrays[key] for key, _ in EXPORT_SIGNALS])
            c = out_dir / f"{mode}.csv"
            np.savetxt(c, table, delimiter=",", header=",".join(cols), comments="", fmt="%.9g")
            files.append(c)
    return files


# ------------------------------------------------------------------------------ reports
def _f3(v, fmt="{:.3f}") -> str:
    return "/".join(fmt.format(x) for x in v)


def _print_table(res: dict, out=None) -> None:
    out = sys.stdout if out is None else out

    def say(s=""):
        print(s, file=out)

    dname = res.get("compensator", "boundary")
    say(f"Table 1 ({res.get('path', {}).get('label', 'spiral')}; compensator {dname}, Gamma x "
        f"{res['switching_scale']:g}): max |F_o| [N] (p99 / RMS), simulation vs paper")
    say(f"{'configuration':26s} " + " ".join(f"{ax.upper():>26s}" for ax in "xyz") + "   paper X/Y/Z")
    for m, c in res["configs"].items():
        cells = " ".join(f"{c['max'][i]:8.3f} ({c['p99'][i]:7.3f}/{c['rms'][i]:6.3f})" for i in range(3))
        say(f"{_LABEL[m]:26s} {cells}   {_f3(PAPER_TABLE1_N[m], '{:g}')}")
    say("chatter, RMS above 50 Hz [N]:  felt X/Y/Z            motor X/Y/Z")
    for m, c in res["configs"].items():
        say(f"  {_LABEL[m]:26s} {_f3(c['chatter_felt_rms_n'][:3], '{:.4f}'):22s} "
            f"{_f3(c['chatter_motor_rms_n'][:3], '{:.3f}')}")
    say("beyond the paper (it reports X/Y/Z only): felt torque max [N m] roll/pitch/yaw (p99), "
        "torque chatter RMS > 50 Hz felt | motor [N m], motor torque peak [N m]")
    for m, c in res["configs"].items():
        say(f"  {_LABEL[m]:26s} {_f3(c['max'][3:], '{:.4f}')} ({_f3(c['p99'][3:], '{:.4f}')})   "
            f"{_f3(c['chatter_felt_rms_n'][3:], '{:.5f}')} | {_f3(c['chatter_motor_rms_n'][3:], '{:.4f}')}   "
            f"{_f3(c['motor_peak'][3:], '{:.3f}')}")
    if not res.get("path", {}).get("wrist_deg") and res.get("path", {}).get("freehand_seed") is None:
        say("  (the grip does not turn on this path: give --wrist-deg A for the rotations)")
    cf = res["configs"]
    if res.get("path", {}).get("wrist_only"):
        say("  (wrist only: the hand holds the handle at home, the paper's X/Y/Z rows and bands do not apply)")
    elif set(cf) == set(CONFIGS):
        for a, b_ in (("none", "pd"), ("pd", "pd_sm"), ("none", "pd_sm")):
            sim = [cf[a]["max"][i] / cf[b_]["max"][i] for i in range(3)]
            pap = [PAPER_TABLE1_N[a][i] / PAPER_TABLE1_N[b_][i] for i in range(3)]
            say(f"ratio {a}/{b_}: " + " / ".join(f"{v:.1f}" for v in sim) + "   (paper " + " / ".join(f"{v:.1f}" for v in pap) + ")")
    for m, c in cf.items():
        lc = ("limit cycle " + ("YES" if c["limit_cycle"] else "no")
              + (f" (largest peak {c['limit_cycle_amp_n']:.3f} N at {c['limit_cycle_freq_hz']:.1f} Hz)"
                 if c.get("limit_cycle_amp_n") is not None else "")) if "limit_cycle" in c else ""
        say(f"{m}: motor peak [N] " + _f3(c["motor_peak"][:3], "{:.1f}")
            + f" ({'SATURATED' if c['motor_saturated'] else 'not saturated'}), tracking error max [mm] "
            + _f3([v * 1e3 for v in c["tracking_error_max_m"]], "{:.1f}")
            + f", slave clamps {c['slave_clamps']}" + (f", {lc}" if lc else ""))
    if res["bands"]:
        held = [k for k, v in res["bands"].items() if v]
        failed = [k for k, v in res["bands"].items() if not v]
        say(f"bands held ({len(held)}/{len(res['bands'])}): {', '.join(held)}")
        say(f"bands FAILED: {', '.join(failed) if failed else 'none'}")
    if res.get("targets"):
        t = res["targets"]
        failed = [k for k, v in t.items() if not v]
        say(f"issue 9 targets held ({len(t) - len(failed)}/{len(t)}); FAILED: {', '.join(failed) if failed else 'none'}")
    rig = res.get("rig")
    if rig is not None:
        from haptic.rig import RigParams

        r = RigParams(**{k: (math.inf if v is None else v) for k, v in rig.items()})
        say(f"{r.describe()}; design for rig {res.get('design_rig', r.name)}"
            + (f" and grips to x{res['design_grip_max']:g}" if res.get("design_grip_max", 1.0) != 1.0 else "")
            + f"; grip damping x"
            f"{res.get('grip_damping_scale', 1.0):g}, stiffness x{res.get('grip_stiffness_scale', 1.0):g}")
    if not res.get("net_enabled", True):
        say("safety net: OFF (--no-net)")
    for m, c in cf.items():
        n = c.get("net")
        if n is None:
            continue
        if n["fell_back"]:
            axes = [f"{AXIS_NAMES[i]} {n['trips'][i]}x ({n['last_cause'][i]}, now {n['level'][i]})"
                    for i in range(6) if n["trips"][i]]
            say(f"safety net {m}: FELL BACK on " + "; ".join(axes))
        else:
            say(f"safety net {m}: never tripped")
    say(f"wall time {res['wall_s']:.1f} s")


def _print_compare(cmp: dict, out) -> None:
    def say(s=""):
        print(s, file=out)

    say(f"\nCompensators on {cmp['path']['label']} (PD + SM row; the none and PD rows are the default design's):")
    hdr = (f"{'compensator':16s} {'felt max X/Y/Z [N]':22s} {'felt >50 Hz X/Y/Z':20s} {'motor >50 Hz X/Y/Z':20s} "
           f"{'motor peak X/Y/Z':18s} {'sat':4s} limit cycle")
    say(hdr)
    say(f"{'paper Table 1':16s} {_f3(PAPER_TABLE1_N['pd_sm'], '{:.2f}'):22s} {'-':20s} {'-':20s} {'-':18s} {'-':4s} -")
    for name, c in cmp["compensators"].items():
        if c.get("error"):
            say(f"{name:16s} unstable: {c['error']}")
            continue
        say(f"{name:16s} {_f3(c['max'][:3]):22s} {_f3(c['chatter_felt_rms_n'][:3]):20s} "
            f"{_f3(c['chatter_motor_rms_n'][:3]):20s} {_f3(c['motor_peak'][:3], '{:.1f}'):18s} "
            f"{'yes' if c['motor_saturated'] else 'no':4s} {'YES' if c.get('limit_cycle') else 'no'}")
    for m in ("none", "pd"):
        c = cmp[m]
        say(f"({_LABEL[m]}: felt max {_f3(c['max'][:3])} N, motor peak {_f3(c['motor_peak'][:3], '{:.1f}')} N)")
    if not cmp.get("net_enabled", False):
        say("(the PD + SM rows with the safety net off: each law unguarded; with the net, a law that limit-cycles "
            "falls back to the PD row: haptic table1 --compensator NAME)")


def _print_envelope(env: dict, out) -> None:
    def say(s=""):
        print(s, file=out)

    say("\nDeclared operating envelope (haptic.design.DEFAULT_ENVELOPE):")
    for line in env["envelope"].splitlines():
        say(f"  {line}")
    say(f"Default design ({env['compensator']}), no retuning per path. PASS: {env['criterion']}.")
    say(f"{'path':42s} {'PD felt X/Y/Z [N]':19s} {'PD+SM felt X/Y/Z [N]':21s} {'torque PD | PD+SM [mN m]':31s} "
        f"{'felt>50Hz max':13s} {'motor>50Hz max':14s} {'motor peak':10s} sat  l.c.  verdict")
    for r in env["rows"]:
        pd, sm = r["pd"], r["pd_sm"]
        if "error" in pd or "error" in sm:
            say(f"{r['label']:42s} FAIL: {'; '.join(r['failed_because'])}")
            continue
        tq = (f"{_f3([v * 1e3 for v in pd['max'][3:]], '{:.2f}')} | {_f3([v * 1e3 for v in sm['max'][3:]], '{:.2f}')}"
              if r["rotates"] else "-")
        verdict = "PASS" if r["pass"] else "FAIL (" + "; ".join(r["failed_because"]) + ")"
        say(f"{r['label']:42s} {_f3(pd['max'][:3]):19s} {_f3(sm['max'][:3]):21s} {tq:31s} "
            f"{max(sm['chatter_felt_rms_n'][:3]):13.4f} {max(sm['chatter_motor_rms_n'][:3]):14.3f} "
            f"{max(sm['motor_peak'][:3]):10.1f} {'yes' if sm['motor_saturated'] else 'no':4s} "
            f"{'YES' if sm.get('limit_cycle') else 'no':5s} {verdict}")
    n_pass = sum(r["pass"] for r in env["rows"])
    say(f"envelope: {n_pass}/{len(env['rows'])} paths PASS" + ("" if env["all_pass"] else
        "; FAILED: " + ", ".join(r["label"] for r in env["rows"] if not r["pass"])))


# ------------------------------------------------------------------------------ plots
def _plots(res: dict, plot_dir: Path) -> list[Path]:
    """Fig. 24-style trajectories, Fig. 25-style force curves, and force vs time per axis.

    Fig. 24: the intent (dashed, drawn last) over the master. Fig. 25: each configuration on its
    own scale (stated in the title; equal axes so the shape reads), few ticks. ``force_time_<axis>``:
    the three configurations stacked on one shared, symmetric-log scale (linear below 10 mN / 0.1
    mN m), so 30 N and 0.05 N can be compared on the same axis.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    plot_dir.mkdir(exist_ok=True)
    files = []
    logs = res["_logs"]
    for mode, log in logs.items():
        for kind in ("trajectory", "force"):
            fig = plt.figure(figsize=(6.4, 5.4))
            ax = fig.add_subplot(projection="3d")
            if kind == "trajectory":
                d = log.master_pos[:, :3] * 1e3
                ax.plot(*d.T, lw=2.2, color="tab:orange", alpha=0.55, label="master", zorder=1)
                ax.plot(*log.intended_pos[:, :3].T * 1e3, lw=0.9, ls="--", color="k", label="intent", zorder=2)
                unit, fig_no, title = "mm", 24, ""
                ax.legend(loc="upper left")
            else:
                d = log.operator_force[:, :3]
                ax.plot(*d.T, lw=0.35, color="tab:blue", alpha=0.8)
                lim = float(np.abs(d).max()) * 1.05 or 1e-3
                for set_lim in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
                    set_lim(-lim, lim)
                unit, fig_no, title = "N", 25, f"\n(own scale: +-{lim:.3g} N on every axis)"
            for a in (ax.xaxis, ax.yaxis, ax.zaxis):
                a.set_major_locator(MaxNLocator(4))
            ax.tick_params(labelsize=7)
            ax.set_xlabel(f"X [{unit}]")
            ax.set_ylabel(f"Y [{unit}]")
            ax.set_zlabel(f"Z [{unit}]")
            ax.set_title(f"Fig. {fig_no}-style {kind}: {_LABEL.get(mode, mode)}{title}", fontsize=9)
            path = plot_dir / f"fig{fig_no}_{kind}_{mode}.png"
            fig.tight_layout()
            fig.savefig(path, dpi=110)
            plt.close(fig)
            files.append(path)
    rot = any(np.abs(log.intended_pos[:, 3:]).max() > 0 for log in logs.values())  # the grip turns
    for i, axn in enumerate(AXIS_NAMES if rot else AXIS_NAMES[:3]):
        unit, lin = ("N", 1e-2) if i < 3 else ("N m", 1e-4)
        fig, axes = plt.subplots(len(logs), 1, sharex=True, sharey=True, figsize=(8, 1.9 * len(logs) + 0.8),
                                 squeeze=False)
        for a, (mode, log) in zip(axes[:, 0], logs.items()):
            a.plot(log.t_s, log.operator_force[:, i], lw=0.5)
            a.set_yscale("symlog", linthresh=lin)
            a.set_ylabel(f"F_o {axn} [{unit}]", fontsize=8)
            a.set_title(f"{_LABEL.get(mode, mode)}: max |F_o| {np.abs(log.operator_force[:, i]).max():.3g} {unit}",
                        fontsize=8)
            a.grid(alpha=0.3)
        axes[-1, 0].set_xlabel("t [s]")
        fig.suptitle(f"Felt force {axn} vs time, shared scale (symlog, linear below {lin:g} {unit})", fontsize=9)
        fig.tight_layout()
        path = plot_dir / f"force_time_{axn}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)
    return files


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


def _rrd_params(speed_scale: float, switching_scale: float) -> dict:
    return {"experiment": "Table 1 spiral (Sect. 6, Figs. 24-25)", "speed_scale": speed_scale,
            "switching_scale": switching_scale}


def save_rrd(path: str | Path, res: dict) -> Path:
    """Record every configuration's full-rate signals (one prefix per configuration) to ``path``.

    Each configuration keeps all its steps. ``haptic table1 --save`` writes the same file
    configuration by configuration, as each completes.
    """
    from viewer.recording import RUNLOG_NAMES, RunFileWriter, runlog_signals, views_for_names  # composition root

    with RunFileWriter(path, params=_rrd_params(res["speed_scale"], res["switching_scale"]),
                       views=views_for_names(RUNLOG_NAMES.values()), runs=CONFIGS, run_labels=_LABEL) as writer:
        for mode, log in res["_logs"].items():
            sig, t = runlog_signals(log)
            writer.add_run(mode, sig, t, params={"configuration": _LABEL.get(mode, mode)})
    return Path(path)


#: ``args`` entries that shape a run: the ``config.params`` of a JSON record (what ``--config`` reruns).
RUN_OPTIONS: tuple[str, ...] = (
    "speed_scale", "gamma_scale", "compensator", "compare", "envelope", "sweep", "spiral_freq_hz",
    "spiral_radius_mm", "spiral_turns", "spiral_axis", "spiral_advance_mm", "freehand_seed", "wrist_deg",
    "wrist_freq_hz", "wrist_only", "wrist_duration_s", "kp", "rig", "latency_samples", "encoder_um", "ft_noise_mn",
    "ft_bias_mn", "rig_seed", "design_rig", "no_net", "grip_damping_scale", "grip_stiffness_scale")
_PARSER_DEFAULTS: dict = {}


def _check(option: str, value, ok: bool, what: str) -> None:
    if not ok:
        raise ValueError(f"{option} must be {what}, got {value!r}")


def _finite(*v) -> bool:
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)


def path_from_args(args: argparse.Namespace) -> HandPathSpec:
    """The hand's path the options describe, validated (``ValueError`` naming the option), reachable."""
    f = args.spiral_freq_hz
    _check("--spiral-freq-hz", f, _finite(f) and 0 < f <= 5.0, "a finite frequency in (0, 5] Hz")
    _check("--speed-scale", args.speed_scale, _finite(args.speed_scale) and args.speed_scale > 0, "> 0 and finite")
    _check("--gamma-scale", args.gamma_scale, _finite(args.gamma_scale) and args.gamma_scale > 0, "> 0 and finite")
    f_eff = f * args.speed_scale
    _check("--spiral-freq-hz x --speed-scale", f_eff, 0 < f_eff <= 5.0, "in (0, 5] Hz")
    r0, r1 = args.spiral_radius_mm
    _check("--spiral-radius-mm", [r0, r1], _finite(r0, r1) and r0 >= 0 and r1 >= 0, "two finite radii >= 0 [mm]")
    n = args.spiral_turns
    _check("--spiral-turns", n, _finite(n) and 0 < n <= 50, "a finite number of turns in (0, 50]")
    ax = list(args.spiral_axis)
    _check("--spiral-axis", ax, _finite(*ax) and any(v != 0 for v in ax), "three finite numbers, not all zero")
    adv = args.spiral_advance_mm
    _check("--spiral-advance-mm", adv, _finite(adv), "finite [mm]")
    seed = args.freehand_seed
    _check("--freehand-seed", seed, seed is None or (isinstance(seed, int) and seed >= 0), "an integer >= 0")
    w = args.wrist_deg
    _check("--wrist-deg", w, _finite(w) and 0 <= w <= 60, "a finite angle in [0, 60] deg (the gimbal limit)")
    wf = args.wrist_freq_hz
    _check("--wrist-freq-hz", wf, _finite(wf) and 0 < wf <= 5.0, "a finite frequency in (0, 5] Hz")
    wd = args.wrist_duration_s
    _check("--wrist-duration-s", wd, _finite(wd) and 0 < wd <= 60, "a finite duration in (0, 60] s")
    if args.wrist_only and w <= 0:
        raise ValueError("--wrist-only needs --wrist-deg > 0 (the hand would hold still)")
    if args.wrist_only and seed is not None:
        raise ValueError("--freehand-seed has no effect with --wrist-only (the hand holds the handle at home)")
    spec = HandPathSpec(frequency_hz=f_eff, radius_start_m=r0 * 1e-3, radius_end_m=r1 * 1e-3, turns=n,
                        axis=tuple(float(v) for v in ax), advance_m=adv * 1e-3, freehand_seed=seed,
                        wrist_deg=w, wrist_freq_hz=wf, wrist_only=bool(args.wrist_only), wrist_duration_s=wd)
    try:
        spec.trajectory()
    except ValueError as exc:
        opts = "--wrist-deg" if args.wrist_only else (
            "--spiral-radius-mm / --spiral-advance-mm / --spiral-axis / --spiral-turns / --wrist-deg")
        raise ValueError(f"the hand path ({opts}) is not reachable: {exc}") from None
    return spec


def _load_config(args: argparse.Namespace) -> None:
    """``--config FILE``: the record's ``config.params`` replace every option left at its default
    (idempotent, so it agrees with ``haptic.cli``'s own ``--config`` handling where that ran first)."""
    from haptic.cliutil import load_config_params

    for k, v in load_config_params(args.config, "table1").items():
        if k in RUN_OPTIONS and getattr(args, k, None) == _PARSER_DEFAULTS.get(k):
            setattr(args, k, v)


def _record_params(args: argparse.Namespace) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k in RUN_OPTIONS if hasattr(args, k)
            for v in (getattr(args, k),)}


def _cmd(args: argparse.Namespace) -> int:
    from haptic.cliutil import Progress, check_output_dir, check_output_file, report_stream, run_config_record, write_json

    if args.config:
        _load_config(args)
    # Everything the user typed is checked before any work (one line naming the option, exit 2).
    check_output_file("--json", args.json)
    check_output_file("--save", args.save)
    check_output_dir("--plot-dir", args.plot_dir)
    check_output_dir("--export", args.export)
    if sum(bool(v) for v in (args.compare, args.envelope, args.stress)) > 1:
        raise ValueError("--compare, --envelope and --stress are separate reports: give one of them")
    rig_from_args(args)  # the rig options, validated before any work
    if (args.compare or args.envelope) and (args.save or args.plot_dir or args.export or args.sweep):
        raise ValueError("--save, --plot-dir, --export and --sweep belong to the main table, not to "
                         f"{'--compare' if args.compare else '--envelope'}")
    if args.compensator not in COMPENSATOR_CHOICES:
        raise ValueError(f"--compensator {args.compensator!r}: choose one of {', '.join(COMPENSATOR_CHOICES)}")
    kp_from_option(args.kp)  # validated here, before any work
    if args.kp is not None and (args.compare or args.envelope or args.sweep or args.compensator == "legacy"):
        raise ValueError("--kp applies to the main table with the default or another rule-based compensator, "
                         "not to --compare, --envelope, --sweep or --compensator legacy")
    spec = path_from_args(args)
    out = report_stream(args.json)
    record = {"config": run_config_record("table1", _record_params(args))}

    if args.stress:
        from haptic.experiments.stress import print_stress, run_stress, stress_cells

        dr = rig_from_options(args.design_rig) if args.design_rig else None  # None: each cell's own rig (stress.py)
        prog = Progress(len(stress_cells()), "table1 --stress", quiet=args.quiet)
        grip = 3.0 if args.design_grip_max is None else args.design_grip_max

        def run_cell(cell: dict, rig) -> dict:
            return run_table1(path=HandPathSpec(frequency_hz=cell["spiral_freq_hz"]), rig=rig, design_rig=dr,
                              grip_damping_scale=cell["grip_damping_scale"],
                              grip_stiffness_scale=cell["grip_stiffness_scale"], design_grip_max=grip)["configs"]

        st = run_stress(run_cell, design_rig=dr, seed=args.rig_seed or 0, on_progress=lambda c: prog.advance(1, ""),
                        design_grip_max=grip)
        prog.close()
        print_stress(st, out)
        record["stress"] = st
    elif args.compare:
        prog = Progress(2 + len(COMPENSATOR_CHOICES), "table1 --compare", quiet=args.quiet)
        cmp = run_compare(spec, switching_scale=args.gamma_scale, on_progress=lambda lab: prog.advance(1, lab))
        prog.close()
        _print_compare(cmp, out)
        record["compare"] = cmp
    elif args.envelope:
        paths = envelope_paths()
        prog = Progress(2 * len(paths), "table1 --envelope", quiet=args.quiet)
        env = run_envelope(compensator=args.compensator, paths=paths, on_progress=lambda lab: prog.advance(1, lab))
        prog.close()
        _print_envelope(env, out)
        record["envelope"] = env
    else:
        t_start = time.monotonic()
        n_done = [0]

        def progress_line(mode: str) -> None:  # whole lines: the --save messages share standard error
            n_done[0] += 1
            if not args.quiet:
                print(f"table1: {mode} done ({n_done[0]}/3, {time.monotonic() - t_start:.1f} s)", file=sys.stderr,
                      flush=True)

        rc = _main_table(args, spec, progress_line, out)
        if isinstance(rc, int):
            return rc
        res = rc
        record.update({k: v for k, v in res.items() if not k.startswith("_")})
        if args.plot_dir:
            for p in _plots(res, Path(args.plot_dir)):
                print(f"wrote {p}", file=out)
        if args.export:
            for p in export_runs(res["_logs"], Path(args.export)):
                print(f"wrote {p}", file=out)
        if args.sweep:
            n = len(SWEEP_SPEEDS) * (2 + len(SWEEP_GAINS))
            prog = Progress(n, "table1 --sweep", quiet=args.quiet)
            sw = _sweep(compensator=args.compensator, path=spec, progress=prog)
            prog.close()
            _print_sweep(sw, out)
            record["sweep"] = sw
    if args.json:
        write_json(args.json, record, message=False)
        if args.json != "-":
            print(f"wrote {args.json}", file=out)
    return 0


def _design_rig(args: argparse.Namespace) -> RigParams:
    """``--design-rig NAME`` (default: the rig the run meets, ``--rig`` with its overrides)."""
    return rig_from_args(args) if args.design_rig is None else rig_from_options(args.design_rig)


def _print_sweep(sw: dict, out) -> None:
    n = len(sw["runs"])
    print(f"\nsweep: speed x {SWEEP_SPEEDS} x Gamma x {SWEEP_GAINS} ({n} runs); fraction of runs in which each band holds:",
          file=out)
    for k, v in sw["band_frequency"].items():
        print(f"  {k:28s} {v * 100:5.0f} %   at the sweep median: {'holds' if sw['median_bands'].get(k, v == 1.0) else 'fails'}"
              if k in sw["median_bands"] else f"  {k:28s} {v * 100:5.0f} %", file=out)
    print("sweep median max |F| [N]: " + "; ".join(
        f"{m}: " + "/".join(f"{v:.3f}" for v in sw["median"][m]["max"]) for m in CONFIGS), file=out)
    print("PD+SM max |F| per run [N] (speed, Gamma scale: X/Y/Z): " + "; ".join(
        f"({r['speed_scale']:g}, {r['switching_scale']:g}): " + "/".join(f"{v:.3f}" for v in r["max"]["pd_sm"])
        for r in sw["runs"]), file=out)


def _main_table(args: argparse.Namespace, spec: HandPathSpec, progress_line, out):
    """The three configurations (with ``--save``'s recording); the result, or an exit status."""
    # ``spec`` has --speed-scale applied already (run_table1 gets speed 1 and the record the typed scale).
    import contextlib
    import signal

    guard = writer = res = None
    recorded: list[str] = []
    interrupted = False
    if args.save:
        # Composition root (docs/architecture.md). SIGINT and SIGTERM -> one KeyboardInterrupt,
        # never inside the write of a configuration; each is flushed as it completes.
        from viewer.recording import RUNLOG_NAMES, InterruptGuard, RunFileWriter, runlog_signals, views_for_names

        guard = InterruptGuard(reraise=False)

        def open_writer():
            return RunFileWriter(args.save, params=_rrd_params(args.speed_scale, args.gamma_scale),
                                 views=views_for_names(RUNLOG_NAMES.values()), runs=CONFIGS, run_labels=_LABEL, guard=guard)

        def on_config(mode: str, log) -> None:
            with guard.deferred():
                sig, t = runlog_signals(log)
                n = writer.add_run(mode, sig, t, params={"configuration": _LABEL.get(mode, mode)})
                recorded.append(mode)
                print(f"haptic: recorded {mode} ({n} samples) to {writer.path}", file=sys.stderr, flush=True)

    with guard if guard is not None else contextlib.nullcontext():
        try:
            if args.save:
                with guard.deferred():  # a signal here is raised once ``writer`` is set (and closed)
                    writer = open_writer()
                    print(f"haptic: recording to {writer.path}; each configuration is written as it completes",
                          file=sys.stderr, flush=True)
            res = run_table1(speed_scale=1.0, switching_scale=args.gamma_scale, path=spec, kp=kp_from_option(args.kp),
                             compensator=args.compensator, keep_logs=bool(args.plot_dir or args.export),
                             rig=rig_from_args(args), design_rig=_design_rig(args), net=not args.no_net,
                             grip_damping_scale=args.grip_damping_scale, grip_stiffness_scale=args.grip_stiffness_scale,
                             design_grip_max=1.0 if args.design_grip_max is None else args.design_grip_max,
                             on_config=on_config if args.save else None, on_progress=progress_line)
            interrupted = res["interrupted"]
            if guard is not None:
                guard.hold()  # from here on a signal only sets the exit status: the file gets closed
        except KeyboardInterrupt:  # outside a configuration's run (e.g. building the spiral)
            if guard is not None:
                guard.hold()
            interrupted = True
        finally:
            if guard is not None:
                guard.hold()
            if args.save and writer is None and interrupted:
                writer = open_writer()  # stopped before it opened: an empty file
            if writer is not None:
                print(f"wrote {writer.close()}")
        signum = guard.signum if guard is not None else None
        if interrupted or signum is not None:
            n_done = len(res["configs"]) if res is not None else len(recorded)
            how = f"interrupted ({signal.Signals(signum).name})" if signum is not None else "interrupted"
            saved = (f"the {len(recorded)} completed configuration(s) were written to {writer.path}"
                     if writer is not None else "no --save recording")
            if args.json:
                # the completed configurations' numbers are not lost with the rest (no bands: incomplete)
                from haptic.cliutil import run_config_record, write_json

                part = {k: v for k, v in (res or {"configs": {}}).items() if not k.startswith("_")}
                write_json(args.json, {"config": run_config_record("table1", _record_params(args)), **part,
                                       "interrupted": True}, message=False)
                saved += f"; their numbers to {'standard output' if args.json == '-' else args.json}"
            print(f"haptic: {how} after {n_done} configuration(s); {saved}", file=sys.stderr)
            return guard.exit_code if signum is not None else 130
    res["speed_scale"] = args.speed_scale
    _print_table(res, out)
    return res


_DESCRIPTION = """\
The Table 1 spiral benchmark (paper Sect. 6): the operator's hand model moves the master along a
spiral with the motors off (no controller), with PD force control, and with PD + sliding-mode
compensation; reported per axis: the max felt force |F_o| (the paper's "maximum sensed force")
beside the paper's row, p99 / RMS, chatter (RMS above 50 Hz of the felt and of the motor force),
and, beyond the paper, the felt roll / pitch / yaw torque; then ratios, motor peaks, saturation,
the limit-cycle flag, the acceptance bands and issue 9's targets.

Each 0.4 ms control tick runs the one control loop of haptic/loop.py (ControlLoop.tick), in this
order: read the master (pose, velocity, grip F/T sensor F_o); the slave's force back (contact
model, 1 ms sensor low-pass, force scaling, safety limiter) -> F_rm; the force law ("none",
"pd" or "pd_sm": PD on F_e = F_o - F_rm, reference model and sliding-mode compensator) -> motor
effort; the scaled position to the slave servo (limiter); the hand model's force on the handle
toward its intended pose; apply motor effort and hand force; one physics step (MuJoCo).
Here the slave is in free space (F_rm = 0).

Hand path (stable option names): --spiral-freq-hz F, --spiral-radius-mm R0 R1 (start and end
radius), --spiral-turns N, --spiral-axis AX AY AZ (any non-zero direction), --spiral-advance-mm,
--freehand-seed N (a spiral as a person draws it), --wrist-deg A / --wrist-freq-hz F (wrist roll,
pitch and yaw +-A deg on top, phases 0/120/240 deg), --wrist-only. The path must stay in the
800 mm workspace and +-60 deg; a bad value is an error naming its option, before any run.

Gains: the default design (haptic/design.py, docs/paper-errata.md "Compensator design"), never
retuned per path. --compensator picks another variant under the same rules, or legacy / paper;
--compare prints them all; --envelope runs the declared operating envelope.

Outputs: --json PATH ('-' = standard output, the tables then on standard error) with a config
object (every parameter, versions, git commit; --config FILE reruns it), --export DIR
(none/pd/pd_sm .npz and .csv: t_s, operator_force, motor_force, master_pos, intended_pos, SI,
x y z roll pitch yaw), --plot-dir DIR, --save FILE.rrd.
"""


def register(subparsers) -> None:
    """Add ``haptic table1``."""
    p = subparsers.add_parser("table1", help="Table 1 spiral: max operator force with none / PD / PD+SM",
                              description=_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", metavar="PATH", help="write the results as JSON with a config object; '-' = standard output")
    p.add_argument("--config", metavar="FILE.json", default=None,
                   help="rerun the run a 'haptic table1 --json' record describes; options given here win")
    p.add_argument("--quiet", action="store_true", help="no progress report on standard error")
    p.add_argument("--plot-dir", metavar="DIR",
                   help="write Fig. 24/25-style 3-D plots per configuration and felt force vs time per axis")
    p.add_argument("--export", metavar="DIR", help="write DIR/none.npz, pd.npz, pd_sm.npz and the same as CSV")
    p.add_argument("--save", metavar="FILE.rrd", help="record every configuration's signals at full rate (rerun)")
    p.add_argument("--sweep", action="store_true", help="repeat over spiral speed +-20%% and Gamma 0.5x-2x")
    p.add_argument("--compensator", default="boundary", metavar="NAME",
                   help="compensator of the PD + SM row: " + ", ".join(COMPENSATOR_CHOICES)
                        + " (default boundary = the default design; legacy = v0.1 rules incl. its PD; "
                          "paper = eqest Gamma 0.5 N, T_f 1 ms on every axis)")
    p.add_argument("--compare", action="store_true",
                   help="PD + SM with every --compensator choice side by side with the paper's row")
    p.add_argument("--envelope", action="store_true",
                   help="PD and PD + SM over the declared operating envelope; PASS/FAIL per path")
    p.add_argument("--kp", type=float, nargs="+", default=None, metavar="K",
                   help="K_p instead of the design's rule: one value for X, Y, Z or three (rotations keep the rule); "
                        "for evidence runs (docs/paper-errata.md), the default design never uses it")
    p.add_argument("--speed-scale", type=float, default=1.0, help="factor on the spiral frequency (default 1)")
    p.add_argument("--gamma-scale", type=float, default=1.0, help="switching-gain factor (default 1)")
    p.add_argument("--spiral-freq-hz", type=float, default=1.2, metavar="F", help="spiral turn rate [Hz] (default 1.2)")
    p.add_argument("--spiral-radius-mm", type=float, nargs=2, default=[50.0, 200.0], metavar=("R0", "R1"),
                   help="spiral radius at the start and at the end [mm] (default 50 200)")
    p.add_argument("--spiral-turns", type=float, default=4.0, metavar="N", help="number of turns (default 4)")
    p.add_argument("--spiral-axis", type=float, nargs=3, default=[1.0, 1.0, 1.0], metavar=("AX", "AY", "AZ"),
                   help="spiral axis direction, normalised (default 1 1 1)")
    p.add_argument("--spiral-advance-mm", type=float, default=250.0, metavar="D",
                   help="travel of the spiral's centre along its axis [mm] (default 250)")
    p.add_argument("--freehand-seed", type=int, default=None, metavar="N",
                   help="a freehand-like spiral (radius, speed, wobble and +-5 deg wrist variations) with this seed")
    p.add_argument("--wrist-deg", type=float, default=0.0, metavar="A",
                   help="wrist roll, pitch and yaw +-A deg on top of the path (default 0: none)")
    p.add_argument("--wrist-freq-hz", type=float, default=0.5, metavar="F", help="wrist rotation frequency [Hz] (default 0.5)")
    p.add_argument("--wrist-only", action="store_true", help="the wrist motion alone, the hand held at home")
    p.add_argument("--wrist-duration-s", type=float, default=4.0, metavar="T",
                   help="length of the --wrist-only path [s] (default 4)")
    add_rig_arguments(p, design_rig="the --rig the run meets, with its overrides; --stress: each cell's own rig",
                      design_grip_max=None)
    p.add_argument("--no-net", action="store_true",
                   help="switch the runtime safety net off (evidence runs: what the design does unguarded)")
    p.add_argument("--grip-damping-scale", type=float, default=1.0, metavar="K",
                   help="factor on the simulated hand's grip damping (default 1; firm grasps: 2-3)")
    p.add_argument("--grip-stiffness-scale", type=float, default=1.0, metavar="K",
                   help="factor on the simulated hand's grip stiffness (default 1)")
    p.add_argument("--stress", action="store_true",
                   help="none / PD / PD + SM over a grid of rigs, grips and spirals with a verdict per cell "
                        "(haptic/experiments/stress.py; a few minutes)")
    p.set_defaults(func=_cmd)
    _PARSER_DEFAULTS.update({k: p.get_default(k) for k in RUN_OPTIONS})  # what --config may replace
