"""The stress grid (haptic.experiments.stress): the design per declared rig, the fallback where a rig has
no compensator design, the ideal-controller evidence.

The grid's bookkeeping (which design a cell runs, what a rig without a compensator design runs, what
the command prints) is checked with a stand-in runner: no physics, exact. The ideal-controller
evidence is a deterministic 1-DOF model, checked against the simulated motors-off mechanism within
2 % (the model and the MuJoCo mechanism are the same mass and friction: measured 0.1-0.3 %) and on
the claims the docs make from it by factors, not digits.
"""

from __future__ import annotations

import io
import math

import pytest

from haptic.design import design_for_rig
from haptic.experiments.stress import (
    FALLBACK_DESIGN_RIG,
    STRESS_SPIRALS_HZ,
    ideal_controller,
    print_stress,
    run_stress,
    stress_cells,
)
from haptic.rig import RIG_PRESETS


def _cell(lat=1.0, enc=1.0, ft=5.0, grip=1.0, hz=1.2) -> dict:
    return {"latency_samples": lat, "encoder_um": enc, "ft_noise_mn": ft, "grip_damping_scale": grip,
            "grip_stiffness_scale": grip, "spiral_freq_hz": hz}


def test_the_grid_spans_the_issue():
    cells = stress_cells()
    assert len(cells) == 48
    assert set(STRESS_SPIRALS_HZ) == {c["spiral_freq_hz"] for c in cells} and min(STRESS_SPIRALS_HZ) == 0.6
    assert max(STRESS_SPIRALS_HZ) == 3.0
    for key, lo, hi in (("latency_samples", 0, 4), ("encoder_um", 0.1, 10), ("ft_noise_mn", 0, 20),
                        ("grip_damping_scale", 0.5, 3), ("grip_stiffness_scale", 0.5, 3)):
        vals = [c[key] for c in cells]
        assert min(vals) == lo and max(vals) == hi, key


def _fake_runner(log: list):
    """A runner that designs like table1 does (design_for_rig on the design rig, or the cell's rig) and
    returns fixed metrics: none 10 N, PD 1 N, PD + SM 0.1 N."""
    def runner(design_rig, grip, configs=None):
        def run(cell, rig):
            design_for_rig(rig if design_rig is None else design_rig, grip_scale_max=grip)  # may refuse
            log.append((cell["latency_samples"], None if design_rig is None else design_rig.name, configs))
            felt = {"none": 10.0, "pd": 1.0, "pd_sm": 0.1}
            return {m: {"max": [felt[m]] * 6, "chatter_felt_rms_n": [0.0] * 6, "chatter_motor_rms_n": [0.0] * 6,
                        "motor_limit": [60.0] * 6}
                    for m in (configs or ("none", "pd", "pd_sm"))}
        return run
    return runner


def test_each_cell_runs_its_rigs_design_and_a_rig_without_one_runs_pd_and_says_why():
    log: list = []
    res = run_stress(runner=_fake_runner(log), cells=[_cell(lat=1.0), _cell(lat=4.0, enc=10.0, ft=20.0)])
    good, slow = res["cells"]
    assert res["design_rig"] == "per rig" and res["n"] == 2 and res["passed"] == 2 and res["no_compensator"] == 1
    assert good["no_compensator"] == "" and good["max"]["pd_sm"] == [0.1] * 3
    # the 4-period rig: design_for_rig refuses it; PD + SM is the fallback design's PD, the same run
    assert "cannot out-damp the Stribeck slope" in slow["no_compensator"]
    assert slow["max"]["pd_sm"] == slow["max"]["pd"] == [1.0] * 3
    assert log == [(1.0, None, None), (4.0, FALLBACK_DESIGN_RIG, ("none", "pd"))]
    buf = io.StringIO()
    print_stress(res, buf)
    out = buf.getvalue()
    assert "each cell runs the design for its own rig" in out
    assert "PD + SM = PD: no compensator design for this rig" in out and "stress verdict: 2/2 PASS" in out


def test_one_design_for_every_cell_is_still_an_option():
    log: list = []
    lab = RIG_PRESETS["lab-ethercat"]
    res = run_stress(runner=_fake_runner(log), design_rig=lab, cells=[_cell(lat=4.0, enc=10.0, ft=20.0)])
    assert res["design_rig"] == "lab-ethercat" and res["no_compensator"] == 0 and log == [(4.0, "lab-ethercat", None)]
    buf = io.StringIO()
    print_stress(res, buf)
    assert "one design in every cell, rig lab-ethercat's" in buf.getvalue()


@pytest.fixture(scope="module")
def ideal_24():
    return ideal_controller(_cell(hz=2.4), 1, reference_mass_kg=0.129, motor_limit_n=60.0)


def test_an_ideal_controller_with_these_motors_feels_less_than_the_mechanism_only_while_it_keeps_rendering(ideal_24):
    r = ideal_24
    # 2.4 Hz, Y: the hand asks ~100 N; rendering m_hat through the saturation carries most of the mechanism
    assert r["clip"] < 0.5 * r["off"]
    # switching the motors off at the limit (a perfect detector) leaves the hand the motion the light
    # rendering built up: more than the motors-off mechanism
    assert r["switch"] > r["off"] and r["switch_s"] is not None
    free = ideal_controller(_cell(hz=2.4), 1, reference_mass_kg=0.129, motor_limit_n=math.inf)
    assert free["switch_s"] is None and free["switch"] == free["clip"] < r["clip"]


def test_the_ideal_model_is_the_simulated_mechanism(ideal_24):
    from haptic.experiments.table1 import HandPathSpec, run_table1

    sim = run_table1(path=HandPathSpec(frequency_hz=2.4), configs=("none",))["configs"]["none"]["max"]
    assert ideal_24["off"] == pytest.approx(sim[1], rel=0.02)
    x = ideal_controller(_cell(hz=2.4), 0, reference_mass_kg=0.129, motor_limit_n=60.0)["off"]
    assert x == pytest.approx(sim[0], rel=0.02)


def test_a_cell_above_the_motors_off_mechanism_prints_its_pd_at_lighter_gains():
    """Where PD + SM feels more than the motors-off run, the cell runs its own PD at K_p x PD_GAIN_SCALES
    (all three axes) and prints the failing axes' numbers with the verdict on any gain."""
    from haptic.experiments.stress import PD_GAIN_SCALES

    calls = []

    def runner(design_rig, grip, configs=None, pd_scale=1.0):
        def run(cell, rig):
            calls.append((configs, pd_scale))
            # Y: motors off 36.7 N; PD rises with the gain from 37.3 N (x0.025) to 44 N (x1); X and Z pass
            y = 37.3 + 6.7 * pd_scale
            felt = {"none": [43.0, 36.7, 41.0], "pd": [7.0, y, 13.0], "pd_sm": [7.0, 44.1, 13.0]}
            return {m: {"max": felt[m] + [0.0] * 3, "chatter_felt_rms_n": [0.0] * 6, "chatter_motor_rms_n": [0.0] * 6,
                        "motor_limit": [60.0] * 6} for m in (configs or ("none", "pd", "pd_sm"))}
        return run

    res = run_stress(runner=runner, cells=[_cell(lat=0.0, enc=0.1, ft=0.0, grip=0.5, hz=3.0)], ideal=False)
    c = res["cells"][0]
    assert not c["pass"] and c["pd_gains"]["axes"] == [1]
    assert c["pd_gains"]["scales"] == list(PD_GAIN_SCALES) and PD_GAIN_SCALES[-1] == 1.0
    # x1 is the grid's own PD column: only the lighter gains run again, PD alone
    assert calls[1:] == [(("pd",), g) for g in PD_GAIN_SCALES[:-1]]
    buf = io.StringIO()
    print_stress(res, buf)
    line = next(ln for ln in buf.getvalue().splitlines() if "PD at K_p x" in ln)
    assert "Y 37.5 / 38.0 / 40.0 / 44.0 N, motors off 36.7 N: no gain of force feedback meets the bound" in line
    assert "X " not in line and "Z " not in line
