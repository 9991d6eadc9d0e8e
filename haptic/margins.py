"""The design's margins on a rig: ``haptic analyze --design [--rig NAME] [--verify]``.

For each translation the linearised loop of ``controllers.design.linearised_loop_spectral_radius``
(hand - grip - PD - compensator - mechanism, with the rig's latency, amplifier and F/T sensor lags)
is evaluated at the axis' viscous damping (the loop while the mechanism slides); its spectral
radius at the Stribeck curve's negative slope (the loop at breakaway, |v| < v_s) is printed
beside it: above 1 the compensator hunts at breakaway, bounded by the few mm/s of the Stribeck
region (measured: the lab-ethercat design's start-up, 70-84 Hz). Printed per axis, over the declared grip range (relaxed x0.5 to firm x3 of the
design hand's grip stiffness and damping; the range is an assumption informed by Hasser and
Cutkosky 2002, "System identification of the human hand grasping a haptic knob": grasp stiffness and
damping rise steadily with grip force):

* **delay margin**: the extra latency beyond the rig's declared one the loop stays stable for
  [control periods];
* **gain margin**: the factor on the compensator's gain K_v (up and down) before instability;
* **grip**: the largest factor on the grip's stiffness and damping it is stable for (to x10).

``--verify`` checks them by simulation on the Table 1 spiral with the net off: the latency is raised
in quarter periods until the run limit-cycles (felt force above 50 Hz beyond 0.01 N, or the motor
saturating), to compare with the predicted onset (the realism issue asks for one sample); and the
encoder steps 0.5-10 um are run on the rig to find the largest the design holds the realistic-rig
bounds for (felt <= 0.10 N, felt above 50 Hz <= 0.005 N). Rotations: the same rules, not analysed
here (the wrist's loop is the same structure, scaled; docs/realism.md).
"""

from __future__ import annotations

import math

from controllers.design import linearised_loop_spectral_radius
from haptic.design import Design, calibrated_mass_offsets
from haptic.kernels import law_step
from haptic.params import AXIS_NAMES, CONTROL_PERIOD_S, MASTER_AXES

__all__ = ["GRIP_RANGE", "axis_rho", "design_margins", "verify_onset", "verify_encoder", "print_margins"]

#: Grip factors (stiffness and damping together) of the declared grip range: relaxed, design, firm.
GRIP_RANGE: tuple[float, ...] = (0.5, 1.0, 3.0)
_STABLE = 1.0 - 1e-9


def _poles(rig) -> tuple[float, float]:
    amp = 0.0 if math.isinf(rig.motor_bandwidth_hz) else math.exp(-2 * math.pi * rig.motor_bandwidth_hz * CONTROL_PERIOD_S)
    sen = 0.0 if math.isinf(rig.ft_bandwidth_hz) else math.exp(-2 * math.pi * rig.ft_bandwidth_hz * CONTROL_PERIOD_S)
    return amp, sen


def axis_rho(design: Design, i: int, rig, *, extra_samples: float = 0.0, kv_scale: float = 1.0,
             grip_scale: float = 1.0, stribeck: bool = False) -> tuple[float, float]:
    """Spectral radius of translation ``i``'s loop and its frequency, at its viscous damping (or at the
    Stribeck slope, ``stribeck``)."""
    p = MASTER_AXES[i]
    m = p.mass_kg + calibrated_mass_offsets()[i]
    amp, sen = _poles(rig)
    h = design.hand
    nu = p.damping_n_s_per_m - (0.65 * p.stribeck_n / p.stribeck_velocity_m_per_s if stribeck else 0.0)
    return linearised_loop_spectral_radius(
        mass_kg=m, damping_n_s_per_m=nu, pd=design.pd[i], compensator=design.compensator[i],
        reference_mass_kg=design.reference[i].mass_kg,
        reference_damping_n_s_per_m=design.reference[i].damping_n_s_per_m,
        dt_s=CONTROL_PERIOD_S, hand_mass_kg=h.mass_kg, muscle_stiffness_n_per_m=h.muscle_stiffness_n_per_m,
        muscle_damping_n_s_per_m=h.muscle_damping_n_s_per_m,
        grip_stiffness_n_per_m=h.grip_stiffness_n_per_m * grip_scale,
        grip_damping_n_s_per_m=h.grip_damping_n_s_per_m * grip_scale,
        delay_samples=rig.delay_samples() + extra_samples, amplifier_pole=amp, sensor_pole=sen, kv_scale=kv_scale,
        step=law_step)


def _edge(stable, lo: float, hi: float, step: float, *, iters: int = 8) -> float:
    """Largest x in [lo, hi] with ``stable(x)`` scanning up by ``step`` then bisecting (lo must be stable)."""
    x = lo
    while x + step <= hi and stable(x + step):
        x += step
    if x + step > hi:
        return hi if stable(hi) else x
    a, b = x, x + step
    for _ in range(iters):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if stable(mid) else (a, mid)
    return a


def design_margins(design: Design, rig) -> dict:
    """Per translation: the margins of the module docstring, and the worst over the grip range."""
    axes = {}
    for i in range(3):
        def ok(i=i, **kw):
            return axis_rho(design, i, rig, **kw)[0] < _STABLE

        rho0, f0 = axis_rho(design, i, rig)
        rs, fs = axis_rho(design, i, rig, stribeck=True)
        row = {"rho": rho0, "rho_freq_hz": f0, "stable": rho0 < _STABLE, "rho_stribeck": rs, "rho_stribeck_freq_hz": fs}
        if row["stable"]:
            row["delay_margin_samples"] = {
                f"grip x{g:g}": (_edge(lambda d, g=g: ok(extra_samples=d, grip_scale=g), 0.0, 8.0, 0.25)
                                 if ok(grip_scale=g) else None) for g in GRIP_RANGE}
            row["gain_margin_up"] = _edge(lambda g: ok(kv_scale=g), 1.0, 10.0, 0.25)
            low = _edge(lambda g: ok(kv_scale=1.0 / g), 1.0, 10.0, 0.25)
            row["gain_margin_down"] = 1.0 / low
            row["max_grip_scale"] = _edge(lambda g: ok(grip_scale=g), 1.0, 10.0, 0.5)
        axes[AXIS_NAMES[i]] = row
    dms = [v for r in axes.values() for v in r.get("delay_margin_samples", {}).values()]
    worst = None if (not dms or any(v is None for v in dms)) else min(dms)
    at_design = [r.get("delay_margin_samples", {}).get("grip x1") for r in axes.values()]
    own = None if any(v is None for v in at_design) else min(at_design)
    return {"rig": rig.name, "design": design.name, "declared_latency_samples": rig.delay_samples(), "axes": axes,
            "worst_delay_margin_samples": worst, "delay_margin_samples_design_grip": own,
            "predicted_onset_samples": None if own is None else rig.delay_samples() + own}


def _spiral_run(design: Design, rig) -> dict:
    """PD + SM of ``design`` on the Table 1 spiral with ``rig``, the net off: felt max, felt and motor
    RMS above 50 Hz (X, Y, Z) and whether a motor saturated."""
    import numpy as np

    from haptic.bilateral import FREE_SPACE, BilateralLoop, BilateralParams
    from haptic.metrics import high_frequency_rms
    from haptic.operator import SpiralPath

    params = BilateralParams.from_design("pd_sm", design).replace(rig=rig, net=None)
    loop = BilateralLoop(params, SpiralPath().sample(CONTROL_PERIOD_S), environment=FREE_SPACE)
    try:
        rec = loop.run()
    except FloatingPointError:
        return {"max": [math.inf] * 3, "chatter_felt_rms_n": [math.inf] * 3, "chatter_motor_rms_n": [math.inf] * 3,
                "motor_saturated": True}
    peak = np.abs(rec.f_act).max(axis=0)
    return {"max": np.abs(rec.f_o[:, :3]).max(axis=0).tolist(),
            "chatter_felt_rms_n": high_frequency_rms(rec.f_o, rec.dt_s)[:3].tolist(),
            "chatter_motor_rms_n": high_frequency_rms(rec.f_act, rec.dt_s)[:3].tolist(),
            "motor_saturated": bool((peak >= loop.sim.motor_limit * (1 - 1e-9)).any())}


def verify_onset(design: Design, rig, *, step: float = 0.25, max_samples: float = 6.0, on_progress=None) -> dict:
    """Raise the latency in ``step`` periods (net off, exact sensing otherwise) until the run limit-cycles."""
    from dataclasses import replace

    import numpy as np

    lat = 0.0
    runs = []
    while lat <= max_samples + 1e-9:
        r = replace(rig, name="verify", latency_samples=lat, jitter_samples=0.0, encoder_um=0.0, encoder_urad=0.0,
                    ft_noise_mn=0.0, ft_bias_mn=0.0)
        met = _spiral_run(design, r)
        hf = max(met["chatter_felt_rms_n"][:3])
        bad = (not np.isfinite(met["max"][:3]).all()) or hf > 0.01 or met["motor_saturated"]
        runs.append({"latency_samples": lat, "felt_max_n": met["max"][:3], "felt_hf_rms_n": hf,
                     "motor_saturated": met["motor_saturated"], "unstable": bool(bad)})
        if on_progress is not None:
            on_progress(lat)
        if bad:
            break
        lat += step
    onset = next((r["latency_samples"] for r in runs if r["unstable"]), None)
    return {"runs": runs, "simulated_onset_samples": onset}


def verify_encoder(design: Design, rig, *, steps_um=(0.5, 1.0, 2.0, 5.0, 10.0), on_progress=None) -> dict:
    """The rig with each encoder step (rotations 5 urad per um): felt max and felt > 50 Hz (net off)."""
    from dataclasses import replace

    runs = []
    for q in steps_um:
        met = _spiral_run(design, replace(rig, name="verify", encoder_um=q, encoder_urad=5.0 * q))
        ok = max(met["max"][:3]) <= 0.10 and max(met["chatter_felt_rms_n"][:3]) <= 0.005
        runs.append({"encoder_um": q, "felt_max_n": met["max"][:3], "felt_hf_rms_n": met["chatter_felt_rms_n"][:3],
                     "motor_hf_rms_n": met["chatter_motor_rms_n"][:3], "holds": ok})
        if on_progress is not None:
            on_progress(q)
    held = [r["encoder_um"] for r in runs if r["holds"]]
    return {"runs": runs, "largest_encoder_um_held": max(held) if held else None}


def print_margins(res: dict, out) -> None:
    def say(s=""):
        print(s, file=out)

    say(f"design '{res['design']}' on rig {res['rig']} (declared latency {res['declared_latency_samples']:g} periods "
        f"beyond the ZOH): linearised loop while sliding (rho at breakaway: the Stribeck slope)")
    say(f"{'axis':5s} {'rho':>6s} {'delay margin [periods] grip x0.5 / x1 / x3':>44s} {'gain margin K_v':>18s} "
        f"{'max grip':>9s}  rho at breakaway")
    for ax, r in res["axes"].items():
        if not r["stable"]:
            say(f"{ax:5s} {r['rho']:6.3f}  UNSTABLE at the declared rig ({r['rho_freq_hz']:.0f} Hz)")
            continue
        dm = " / ".join("-" if v is None else f"{v:.2f}" for v in r["delay_margin_samples"].values())
        say(f"{ax:5s} {r['rho']:6.3f} {dm:>44s} {r['gain_margin_down']:7.2f}-{r['gain_margin_up']:<6.2f}x "
            f"{r['max_grip_scale']:8.1f}x  {r['rho_stribeck']:.3f}"
            + (f" (hunts at {r['rho_stribeck_freq_hz']:.0f} Hz)" if r["rho_stribeck"] >= _STABLE else ""))
    if res["worst_delay_margin_samples"] is None:
        say("over the grip range x0.5-x3: UNSTABLE at the firmest grip (a design for it: --design-grip-max 3)")
    else:
        say(f"over the grip range x0.5-x3: worst delay margin {res['worst_delay_margin_samples']:.2f} periods")
    if res["predicted_onset_samples"] is None:
        say("predicted onset of instability with the design hand: already unstable")
    else:
        say(f"with the design hand: delay margin {res['delay_margin_samples_design_grip']:.2f} periods, predicted onset "
            f"at {res['predicted_onset_samples']:.2f} periods of latency beyond the ZOH")
    v = res.get("verify_onset")
    if v is not None:
        runs = "; ".join(f"{r['latency_samples']:g}: {r['felt_hf_rms_n']:.4f} N" + (" UNSTABLE" if r["unstable"] else "")
                         for r in v["runs"])
        say(f"simulated (Table 1 spiral, net off), felt > 50 Hz by latency [periods]: {runs}")
        on, pred = v["simulated_onset_samples"], res["predicted_onset_samples"]
        if on is None or pred is None:
            say("simulated onset: none found" if on is None else f"simulated onset {on:g} periods")
        else:
            say(f"simulated onset {on:g} periods vs predicted {pred:.2f}: "
                f"{'agree within one period' if abs(on - pred) <= 1.0 else 'DISAGREE by more than one period'}")
    e = res.get("verify_encoder")
    if e is not None:
        for r in e["runs"]:
            say(f"  encoder {r['encoder_um']:g} um: felt max {'/'.join(f'{x:.3f}' for x in r['felt_max_n'])} N, "
                f"felt > 50 Hz {'/'.join(f'{x:.4f}' for x in r['felt_hf_rms_n'])} N, motor > 50 Hz "
                f"{'/'.join(f'{x:.2f}' for x in r['motor_hf_rms_n'])} N {'holds' if r['holds'] else 'misses'}")
        say(f"largest encoder step that holds felt <= 0.10 N and felt > 50 Hz <= 0.005 N: "
            f"{e['largest_encoder_um_held']} um")
