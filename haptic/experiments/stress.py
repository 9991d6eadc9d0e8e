"""``haptic table1 --stress``: none / PD / PD + SM over a grid of rigs, grips and spirals, with a verdict per cell.

The grid spans what a real device and a real hand bring (the realism issue's stress grid): extra
latency 0-4 periods with encoder steps 0.1-10 um and F/T noise 0-20 mN rising together (one
condition per row, from a near-ideal rig to a poor one), grips from relaxed (damping and stiffness
x0.5) to firm (x3), spirals at 0.6, 1.2, 2.4 and 3 Hz. The safety net is on in every run.

**Which design runs** (printed in the header and per cell):

* default, *a design per declared rig*: each cell runs the design a user who declares the cell's rig
  runs, ``design_for_rig(cell rig, grips to x3)`` (the project's principle: design from the declared
  envelope). Where ``design_for_rig`` refuses a compensator for the rig (its velocity gain cannot
  out-damp a Stribeck slope at the rig's dead time, and the observer's Stribeck floor fails the
  linearised check: the 4-period row), there is no PD + SM
  for that rig: the cell runs PD (the gains of the ``FALLBACK_DESIGN_RIG`` design) in the PD + SM
  column and says so and why. A design on a rig 4x later than it was made for, under a firm grip,
  diverges in ~40 ms at 80 Hz, faster than the net can catch without tripping on 20 mN of F/T
  noise (docs/realism.md, section 5): that is a mis-declared rig, not a design;
* ``design_rig=RIG`` (``--design-rig NAME``): one design in every cell, the net alone guarding the
  cells beyond its rig (the evidence run for the net).

Verdict of a cell, per axis X/Y/Z: PD + SM feels at most ``1.1 PD + 0.01 N`` and at most what the
motors-off mechanism makes the hand feel, and stays finite. Where the net fell back, the cell
says on which axes, to which level and why. Where the PD + SM run feels more than the motors-off
mechanism, or its motors reached their limit, the cell also prints what an *ideal* controller with the
same motors would feel on that axis (:func:`ideal_controller`: the axis as one mass with its friction, the cell's hand, no delay,
exact sensing): the evidence of what the bound asks of any controller when the hand asks for more
than the motors give.
"""

from __future__ import annotations

import itertools
import math
import time

from haptic.rig import RigParams

__all__ = ["STRESS_CONDITIONS", "STRESS_GRIPS", "STRESS_SPIRALS_HZ", "FALLBACK_DESIGN_RIG", "stress_cells", "cell_rig",
           "table1_runner", "run_stress", "PD_GAIN_SCALES", "cell_verdict", "ideal_controller", "print_stress"]

#: (extra latency [periods], encoder [um], F/T noise [mN]) rising together, near-ideal to poor.
STRESS_CONDITIONS: tuple[tuple[float, float, float], ...] = ((0.0, 0.1, 0.0), (1.0, 1.0, 5.0), (2.0, 3.0, 10.0),
                                                             (4.0, 10.0, 20.0))
#: (grip damping scale, grip stiffness scale): relaxed, the design's, firm.
STRESS_GRIPS: tuple[tuple[float, float], ...] = ((0.5, 0.5), (1.0, 1.0), (3.0, 3.0))
#: Spiral turn rates [Hz]: the realism issue's 0.6-3 Hz (the design envelope ends at 1.6 Hz; from
#: ~2 Hz the hand asks Y for more than its 60 N motors give).
STRESS_SPIRALS_HZ: tuple[float, ...] = (0.6, 1.2, 2.4, 3.0)
#: Whose design gives the PD of a cell whose own rig has no compensator design (the nearest
#: preset that has one; ``--rig usb-1khz --design-rig lab-ethercat`` is the same choice on table1).
FALLBACK_DESIGN_RIG: str = "lab-ethercat"

_AXES6 = ("X", "Y", "Z", "roll", "pitch", "yaw")

#: The factors on the cell's own K_p that a failing cell's evidence runs PD at (1: the grid's PD):
#: where even a 40x lighter force feedback feels more than the motors-off mechanism, no gain of
#: force feedback meets the bound there.
PD_GAIN_SCALES: tuple[float, ...] = (0.025, 0.1, 0.4, 1.0)


def stress_cells(conditions=STRESS_CONDITIONS, grips=STRESS_GRIPS, spirals=STRESS_SPIRALS_HZ) -> list[dict]:
    """The grid's cells in run order."""
    return [{"latency_samples": c[0], "encoder_um": c[1], "ft_noise_mn": c[2], "grip_damping_scale": g[0],
             "grip_stiffness_scale": g[1], "spiral_freq_hz": f}
            for c, g, f in itertools.product(conditions, grips, spirals)]


def cell_rig(cell: dict, seed: int = 0) -> RigParams:
    """The rig of a cell: its latency, encoder (rotations 5 urad per um) and F/T noise; jitter, sensor and
    amplifier bandwidths of ``lab-ethercat``."""
    from haptic.rig import RIG_PRESETS

    base = RIG_PRESETS["lab-ethercat"]
    return RigParams(name="stress", latency_samples=cell["latency_samples"], jitter_samples=base.jitter_samples,
                     encoder_um=cell["encoder_um"], encoder_urad=5.0 * cell["encoder_um"],
                     ft_noise_mn=cell["ft_noise_mn"], ft_bandwidth_hz=base.ft_bandwidth_hz,
                     motor_bandwidth_hz=base.motor_bandwidth_hz, seed=seed)


def table1_runner(design_rig: RigParams | None, design_grip_max: float, configs: tuple[str, ...] | None = None,
                  pd_scale: float = 1.0):
    """``run_cell(cell, rig)`` on Table 1's runs: the cell's spiral and hand, ``design_rig``'s design
    (None: the design for the cell's rig), ``configs`` (default all three), the design's K_p times
    ``pd_scale`` (``run_table1``'s)."""
    def run_cell(cell: dict, rig: RigParams) -> dict:
        from haptic.experiments.table1 import HandPathSpec, run_table1

        kw = {} if configs is None else {"configs": configs}
        if pd_scale != 1.0:
            kw["pd_scale"] = pd_scale
        return run_table1(path=HandPathSpec(frequency_hz=cell["spiral_freq_hz"]), rig=rig, design_rig=design_rig,
                          grip_damping_scale=cell["grip_damping_scale"],
                          grip_stiffness_scale=cell["grip_stiffness_scale"], design_grip_max=design_grip_max,
                          **kw)["configs"]
    return run_cell


def cell_verdict(cfg: dict) -> tuple[bool, list[str]]:
    """PASS/FAIL of one cell's three configurations and the reasons (module docstring)."""
    why = []
    for i, ax in enumerate("XYZ"):
        sm, pd, off = cfg["pd_sm"]["max"][i], cfg["pd"]["max"][i], cfg["none"]["max"][i]
        if not math.isfinite(sm):
            why.append(f"{ax} diverged")
            continue
        if sm > 1.1 * pd + 0.01:
            why.append(f"{ax} {sm:.3f} N > 1.1 x PD {pd:.3f} + 0.01")
        if sm > off:
            why.append(f"{ax} {sm:.3f} N > motors off {off:.3f} (+{100.0 * (sm / off - 1.0):.2f} %)")
    return not why, why


def _refusal(exc: ValueError) -> str:
    """The reason of ``design_for_rig``'s refusal, short ("velocity gain 199 cannot out-damp ... on x")."""
    s = str(exc)
    head, _, tail = s.partition("too slow for the compensator on ")
    if not tail:
        return s
    axis, _, rest = tail.partition(": ")
    return f"{rest.split(';')[0]} on {axis}"


def _fell_back(net: dict, i: int, floor: str) -> str:
    """One axis of the net's summary: where it ended and the last cause ("Y at motors off (saturation)")."""
    level = {"pd_sm": "PD + SM", "pd": "PD", "off": "motors off"}[net["level"][i]]
    where = f"back at {level}" if net["level"][i] == floor else f"at {level}"
    n = net["trips"][i]
    return f"{_AXES6[i]} {where} ({n} trip{'s' if n > 1 else ''}, last {net['last_cause'][i]})"


def ideal_controller(cell: dict, axis: int, *, reference_mass_kg: float, motor_limit_n: float,
                     dt_s: float | None = None) -> dict:
    """What an ideal controller with motors of ``motor_limit_n`` would make the cell's hand feel on ``axis``.

    The axis is one mass with its viscous and Coulomb/Stribeck friction (``haptic.params.MASTER_AXES``
    and the calibrated mass offset: the mechanism the motors-off run moves); the hand is the cell's
    (``haptic.operator.HandParams`` with the cell's grip scales, on the spiral's intended path, the
    same equations as ``Operator.step_l``); no delay, exact sensing. Three laws:

    * ``off``: motors off (checks the model against the simulated motors-off run);
    * ``clip``: renders ``reference_mass_kg`` exactly (motor force ``(M / m_hat - 1) F_o`` plus the
      friction), clipped at the limit, and keeps rendering through the saturation (no integrator
      to wind up);
    * ``switch``: the same until the first tick its command reaches the limit, then motors off for
      good (a perfect detector, no ramp).

    Returns ``{"off", "clip", "switch"}`` felt maxima [N] and ``"switch_s"`` (when it switched; None).
    """
    from haptic.design import calibrated_mass_offsets
    from haptic.experiments.table1 import HandPathSpec
    from haptic.operator import HandParams
    from haptic.params import CONTROL_PERIOD_S, MASTER_AXES

    dt = CONTROL_PERIOD_S if dt_s is None else dt_s
    tr = HandPathSpec(frequency_hz=cell["spiral_freq_hz"]).trajectory()
    if abs(tr.dt_s - dt) > 1e-15:
        raise ValueError(f"the trajectory's step {tr.dt_s} s differs from dt_s {dt} s")
    xd = (tr.pos[:, axis] - tr.pos[0, axis]).tolist()
    vd, ad = tr.vel[:, axis].tolist(), tr.acc[:, axis].tolist()
    h = HandParams()
    kg, bg = h.grip_stiffness_n_per_m * cell["grip_stiffness_scale"], h.grip_damping_n_s_per_m * cell["grip_damping_scale"]
    km, bm, mh = h.muscle_stiffness_n_per_m, h.muscle_damping_n_s_per_m, h.mass_kg
    p = MASTER_AXES[axis]
    m = p.mass_kg + calibrated_mass_offsets()[axis]
    gain = m / reference_mass_kg - 1.0
    lim = motor_limit_n

    def run(law: str) -> tuple[float, float | None]:
        x = v = xh = vh = 0.0
        off = law == "off"
        peak, t_sw = 0.0, None
        for k in range(len(xd)):
            fo = kg * (xh - x) + bg * (vh - v)
            vh += (km * (xd[k] - xh) + bm * (vd[k] - vh) + mh * ad[k] - fo) / mh * dt
            xh += vh * dt
            fr = p.damping_n_s_per_m * v + math.tanh(v / 1e-4) * (
                p.coulomb_n + p.stribeck_n / (1.0 + (v / p.stribeck_velocity_m_per_s) ** 2))
            f = 0.0
            if not off:
                f = gain * fo + fr
                if abs(f) >= lim:
                    if law == "switch":
                        off, t_sw, f = True, k * dt, 0.0
                    else:
                        f = math.copysign(lim, f)
            peak = max(peak, abs(fo))
            v += (fo + f - fr) / m * dt
            x += v * dt
        return peak, t_sw

    out = {law: run(law)[0] for law in ("off", "clip")}
    out["switch"], out["switch_s"] = run("switch")
    return out


def run_stress(run_cell=None, *, design_rig: RigParams | None = None, cells: list[dict] | None = None, seed: int = 0,
               on_progress=None, design_grip_max: float = 3.0, ideal: bool = True, runner=table1_runner,
               pd_gains: bool = True) -> dict:
    """Run every cell (``stress_cells()`` by default); return the JSON-ready result.

    ``run_cell(cell, rig)`` runs the three configurations of one cell with ``rig`` and returns
    ``{mode: metrics}`` (default ``runner(design_rig, design_grip_max)``; ``haptic table1 --stress``
    passes its own). ``design_rig`` None: a design per declared rig (module docstring): ``run_cell``
    must then design for the rig it is given, and a ``design_for_rig`` refusal (ValueError) makes the
    cell run PD with the ``FALLBACK_DESIGN_RIG`` design (``runner(that rig, design_grip_max,
    ("none", "pd"))``, default :func:`table1_runner`) in the PD + SM column. ``ideal``: add
    :func:`ideal_controller` on each axis whose motors reached their limit in the PD + SM run or where
    PD + SM felt more than the motors-off mechanism. ``pd_gains``: in each failing cell where PD + SM
    felt more than the motors-off mechanism, run the cell's own PD at K_p times ``PD_GAIN_SCALES``
    (``runner(design, grip, ("pd",), pd_scale=g)``; ``pd_gains`` in the cell).
    """
    from haptic.design import design_for_rig
    from haptic.rig import RIG_PRESETS

    t0 = time.perf_counter()
    per_rig = design_rig is None
    if run_cell is None:
        run_cell = runner(design_rig, design_grip_max)
    fallback = RIG_PRESETS[FALLBACK_DESIGN_RIG]
    out = []
    for cell in stress_cells() if cells is None else cells:
        rig = cell_rig(cell, seed)
        no_design = ""
        try:
            cfg = run_cell(cell, rig)
            design = design_for_rig(rig if per_rig else design_rig, grip_scale_max=design_grip_max)
        except ValueError as exc:
            if not per_rig or "too slow for the compensator" not in str(exc):
                raise
            no_design = _refusal(exc)
            cfg = runner(fallback, design_grip_max, ("none", "pd"))(cell, rig)
            cfg["pd_sm"] = cfg["pd"]  # no compensator for this rig: what runs is PD
            design = design_for_rig(fallback, grip_scale_max=design_grip_max)
        ok, why = cell_verdict(cfg)
        gains = {}
        above = [i for i in range(3) if math.isfinite(cfg["pd_sm"]["max"][i])
                 and cfg["pd_sm"]["max"][i] > cfg["none"]["max"][i]]
        if not ok and above and pd_gains:
            # the evidence: the cell's own PD at lighter gains (all three axes run; the failing ones printed)
            own = fallback if no_design else (None if per_rig else design_rig)
            for g in PD_GAIN_SCALES:
                felt = (cfg["pd"]["max"] if g == 1.0 else
                        runner(own, design_grip_max, ("pd",), pd_scale=g)(cell, rig)["pd"]["max"])
                gains[g] = [float(v) for v in felt[:3]]
        net = cfg["pd_sm"].get("net") or {}
        fell = [_fell_back(net, i, floor="pd" if no_design else "pd_sm")
                for i in range(6) if net.get("trips") and net["trips"][i]]
        ideal_rows = {}
        if ideal:
            sm = cfg["pd_sm"]
            for i, ax in enumerate("XYZ"):
                lim = cfg["none"].get("motor_limit", [60.0] * 6)[i]
                at_limit = sm.get("motor_peak", [0.0] * 6)[i] >= lim * (1.0 - 1e-9)
                if at_limit or (math.isfinite(sm["max"][i]) and sm["max"][i] > cfg["none"]["max"][i]):
                    ideal_rows[ax] = ideal_controller(cell, i, reference_mass_kg=design.reference[i].mass_kg,
                                                      motor_limit_n=lim) | {"reference_mass_kg":
                                                                            design.reference[i].mass_kg,
                                                                            "motor_limit_n": lim}
        out.append({**cell, "max": {m: cfg[m]["max"][:3] for m in cfg},
                    "chatter_felt_rms_n": {m: cfg[m]["chatter_felt_rms_n"][:3] for m in cfg},
                    "chatter_motor_rms_n": {m: cfg[m]["chatter_motor_rms_n"][:3] for m in cfg},
                    "design": (f"{FALLBACK_DESIGN_RIG}'s PD (no compensator for this rig)" if no_design else
                               "this rig's" if per_rig else design_rig.name),
                    "no_compensator": no_design, "pass": ok, "why": why, "net_fell_back": fell, "ideal": ideal_rows,
                    "pd_gains": {"scales": list(gains), "max": list(gains.values()), "axes": above} if gains else {}})
        if on_progress is not None:
            on_progress(cell)
    return {"design_rig": "per rig" if per_rig else design_rig.name, "design_grip_max": design_grip_max,
            "fallback_design_rig": FALLBACK_DESIGN_RIG if per_rig else None, "cells": out,
            "passed": sum(c["pass"] for c in out), "n": len(out),
            "fell_back": sum(bool(c["net_fell_back"]) for c in out),
            "no_compensator": sum(bool(c["no_compensator"]) for c in out), "wall_s": time.perf_counter() - t0}


def print_stress(res: dict, out) -> None:
    """The grid as a table, a verdict per cell."""
    def say(s=""):
        print(s, file=out)

    g = res["design_grip_max"]
    if res["design_rig"] == "per rig":
        say(f"stress grid ({res['n']} cells, safety net on): each cell runs the design for its own rig, grips to "
            f"x{g:g} (haptic.design.design_for_rig: what a user who declares that rig runs); where that refuses a "
            f"compensator, PD + SM is PD ({res['fallback_design_rig']}'s gains) and the cell says why. "
            "--design-rig NAME: one design in every cell")
    else:
        say(f"stress grid ({res['n']} cells, safety net on): one design in every cell, rig {res['design_rig']}'s with "
            f"grips to x{g:g} (the net alone guards the cells beyond its rig)")
    say("felt max X/Y/Z [N]")
    say(f"{'lat':>4s} {'enc um':>6s} {'FT mN':>5s} {'grip':>5s} {'Hz':>4s}  {'none':>20s}  {'PD':>20s}  "
        f"{'PD + SM':>20s}  verdict")
    for c in res["cells"]:
        cells = "  ".join("/".join(f"{v:6.3f}" for v in c["max"][m]) for m in ("none", "pd", "pd_sm"))
        note = "PASS" if c["pass"] else "FAIL: " + "; ".join(c["why"])
        if c.get("no_compensator"):
            note += f"  (PD + SM = PD: no compensator design for this rig: {c['no_compensator']})"
        if c["net_fell_back"]:
            note += "  (net fell back: " + ", ".join(c["net_fell_back"]) + ")"
        say(f"{c['latency_samples']:4g} {c['encoder_um']:6g} {c['ft_noise_mn']:5g} {c['grip_damping_scale']:5g} "
            f"{c['spiral_freq_hz']:4g}  {cells}  {note}")
        for ax, r in c.get("ideal", {}).items():
            sw = "never reached the limit" if r["switch_s"] is None else f"switched at {r['switch_s']:.2f} s"
            say(f"{'':28s}ideal controller on {ax} (one mass, this hand, no delay): motors off {r['off']:.3f}, "
                f"m_hat {r['reference_mass_kg']:.3f} kg clipped at {r['motor_limit_n']:g} N {r['clip']:.3f}, "
                f"motors off from the first tick at the limit {r['switch']:.3f} ({sw})")
        pg = c.get("pd_gains") or {}
        for i in pg.get("axes", ()):
            felt = [m[i] for m in pg["max"]]
            off = c["max"]["none"][i]
            verdict = ("no gain of force feedback meets the bound" if min(felt) > off else
                       f"K_p x {pg['scales'][felt.index(min(felt))]:g} meets it")
            say(f"{'':28s}PD at K_p x {{{', '.join(f'{g:g}' for g in pg['scales'])}}}: {'XYZ'[i]} "
                + " / ".join(f"{v:.1f}" for v in felt) + f" N, motors off {off:.1f} N: {verdict}")
    say(f"stress verdict: {res['passed']}/{res['n']} PASS; the net fell back in {res['fell_back']} cell(s); "
        f"{res.get('no_compensator', 0)} cell(s) without a compensator design for their rig; "
        f"wall time {res['wall_s']:.1f} s")
