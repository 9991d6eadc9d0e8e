"""The control spine: one tick behind every entry point, the same numbers as before, one design,
public signals (the import graph: tests/test_layering.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from haptic.design import default_design, pulse_compensator
from haptic.loop import SIGNAL_DOCS, SIGNALS, ControlLoop, RunRecord, TickSignals

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = json.loads((ROOT / "tests" / "golden" / "spine_regression.json").read_text())
#: Per pinned number, the largest deviation that last-bit changes of the input cause on one machine
#: [the number's unit], measured by tests/golden/spread.py (rerun it when a pin is added or changed).
SPREAD = json.loads((ROOT / "tests" / "golden" / "spread.json").read_text())["spread_abs"]

# The pins were captured on one CPU; another one (another libm, FMA, SIMD path in MuJoCo) differs in
# the last bits, and stiction and sliding-mode switching amplify that. A pin's tolerance is the
# largest of three, each with its reason:
#: 1. SAFETY x the measured spread. The spread samples a chaotic quantity's range (the sliding-mode
#:    runs, the stuck MuJoCo joystick's creep); the golden values of another CPU (the capture machine
#:    against an AMD EPYC) lie within 1.3x of it, and 4x leaves room for a third CPU. Where the spread
#:    is large (pd_sm's chatter peaks in Table 1: 10 %) it is the physics: a peak of chatter is not a
#:    reproducible number, its rms (0.2 %) is, and both are pinned. A real regression still crosses:
#:    K_p x 1.001 fails 15 Table 1 pins, the switching gain Gamma x 1.01 five of pd_sm's.
SAFETY = 4.0
#: 2. A relative floor for stable quantities: rounding over the 10^4 ticks of a run accumulates to
#:    1e-16 .. 1e-11 relative (measured); 1e-9 is far above that and far below any change of the
#:    model or the law (a gain or a mass moved by 0.1 % moves these numbers by ~1e-3).
REL_FLOOR = 1e-9
#: 3. An absolute floor per unit for quantities that are physically zero and come out as rounding
#:    noise (the felt torques of a purely translational spiral: 1e-13 .. 1e-18 N m; a slave that
#:    never touches): 1e-9 N is 10^7 below the 0.01 N perception threshold, 1e-12 m is a picometre,
#:    so a regression that makes any of them physically present still crosses it. A fraction of
#:    ticks may move by two of the 10,000 ticks of a pulse run (one switching instant each way).
ABS_FLOOR = {"n": 1e-9, "m": 1e-12, "m_per_s": 1e-12, "ratio": 1e-12, "n_per_m": 1e-9, "ticks": 2e-4}


def _unit(key: str) -> str:
    name = key.rpartition(".")[2].split("[")[0]
    if name == "sliding_fraction":
        return "ticks"
    if name in ("max", "p99", "rms", "motor_peak") or name.endswith("_n"):
        return "n"  # N on x, y, z; N m on roll, pitch, yaw (same floor: both are zero when zero)
    for unit in ("n_per_m", "m_per_s", "m"):
        if name.endswith("_" + unit):
            return unit
    assert name.endswith(("_rel", "_over_f_in")), f"no unit for pin {key!r}"
    return "ratio"


def _check_pin(key: str, got, golden) -> None:
    """``got`` (a number, or a per-axis list as pinned) within each pinned number's tolerance."""
    if isinstance(golden, list):
        assert len(got) == len(golden), (key, got, golden)
        for i, (a, b) in enumerate(zip(got, golden)):
            _check_pin(f"{key}[{i}]", a, b)
        return
    assert key in SPREAD, f"no measured spread for the pin {key!r}: rerun tests/golden/spread.py"
    a, b = float(got), float(golden)
    tol = max(SAFETY * SPREAD[key], REL_FLOOR * abs(b), ABS_FLOOR[_unit(key)])
    assert abs(a - b) <= tol, f"{key}: {a!r} vs pinned {b!r} (|diff| {abs(a - b):.3g} > tolerance {tol:.3g})"


def test_two_runs_in_one_process_are_bit_for_bit_equal():
    """The tolerances above are for another machine; on one machine a run repeats exactly."""
    from haptic.bilateral import BilateralParams
    from haptic.design import legacy_design
    from haptic.experiments.pulses import make_plant, run_pulse
    from haptic.experiments.table1 import run_config, spiral_trajectory
    from haptic.params import COMPENSATOR_PRESETS

    plant = make_plant("mujoco", friction="stiction")
    a, b = (run_pulse(plant, 0.005, compensator=COMPENSATOR_PRESETS["robust"], period_s=2.0, n_periods=2,
                      friction="stiction", keep_signals=False) for _ in range(2))
    assert (a.chatter_rms_m_per_s, a.steady_velocity_m_per_s, a.travel_m) == \
        (b.chatter_rms_m_per_s, b.steady_velocity_m_per_s, b.travel_m)
    traj = spiral_trajectory()
    params = BilateralParams.from_design("pd_sm", legacy_design())
    (m1, r1), (m2, r2) = run_config("pd_sm", traj, params), run_config("pd_sm", traj, params)
    assert m1["max"] == m2["max"] and m1["rms"] == m2["rms"]
    np.testing.assert_array_equal(r1.f_o, r2.f_o)


# ------------------------------------------------------------------------------ same numbers
def _spread():
    """tests/golden/spread.py: the one place that runs the pinned experiments (at scale 1 here)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("golden_spread", ROOT / "tests" / "golden" / "spread.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_pulses_reproduce_the_pre_spine_numbers():
    """Metrics captured from the per-experiment loops before the spine, within the pins' tolerances
    (the settings the golden numbers were made with: spread.pulses; the 1-DOF default is now
    paper_feedthrough, the pins keep paper)."""
    sp = _spread()
    golden = sp.golden_flat()
    got = sp.pulses(1.0)
    assert set(got) == {k for k in golden if k.startswith("pulses[")}
    for k, v in got.items():
        _check_pin(k, v, golden[k])


def test_table1_reproduces_the_pre_spine_numbers_in_free_space():
    from haptic.bilateral import BilateralParams
    from haptic.design import legacy_design
    from haptic.experiments.table1 import CONFIGS, run_config, spiral_trajectory

    traj = spiral_trajectory()
    legacy = legacy_design()  # the gains the golden numbers were made with
    for mode in CONFIGS:
        met, rec = run_config(mode, traj, BilateralParams.from_design(mode, legacy))
        for k, v in GOLDEN["table1_free_space"][mode].items():
            _check_pin(f"table1.{mode}.{k}", met[k], v)
        assert isinstance(rec, RunRecord) and rec.n_ticks == traj.n_steps
    # on this spiral the slave never reaches the wall: free space changed nothing
    assert GOLDEN["table1_free_space"] == GOLDEN["table1"]


@pytest.mark.slow
def test_contact_reproduces_the_pre_spine_numbers():
    sp = _spread()
    golden = sp.golden_flat()
    got = sp.contact(1.0)
    assert set(got) == {k for k in golden if k.startswith("contact[")}
    for k, v in got.items():
        _check_pin(k, v, golden[k])


# ------------------------------------------------------------------------------ one design
def test_every_entry_point_defaults_to_the_one_design():
    from haptic.bilateral import BilateralParams, default_params
    from haptic.experiments import bilateral_device, pulses, table1
    from haptic.params import COMPENSATOR_PRESETS
    from viewer.device_session import DeviceConfig
    from viewer.session import SessionConfig

    d = default_design()
    for mode in ("none", "pd", "pd_sm"):
        for p in (default_params(mode), table1.default_params(mode), bilateral_device.device_params(mode),
                  SessionConfig(mode=mode).params(), BilateralParams(mode=mode)):
            assert p.pd == d.pd and p.compensator == d.compensator and p.reference == d.reference
            assert p.axis_mass_offsets_kg == d.mass_offsets_kg
    law = DeviceConfig().law(4e-4)
    assert law.mode == "pd_sm" and law.pd == d.pd and law.compensator == d.compensator
    # the pulse experiments (paper settings) take theirs from the same module
    for kind in ("1dof", "mujoco", "device"):
        assert COMPENSATOR_PRESETS[pulses.PLANT_DEFAULTS[kind][1]] == pulse_compensator(kind)
    assert pulse_compensator("device") == COMPENSATOR_PRESETS["robust"]  # haptic run --compensator default


_IMPORT_ALL = """\
import importlib, pkgutil, sys, traceback
bad = []
for pkg in ("controllers", "haptic", "viewer"):
    names = [pkg] + [m.name for m in pkgutil.walk_packages(importlib.import_module(pkg).__path__, pkg + ".")]
    for name in names:
        if name.endswith(".__main__"):  # runs the command line
            continue
        try:
            importlib.import_module(name)
        except Exception:
            bad.append(name + ": " + traceback.format_exc().strip().splitlines()[-1])
print("\\n".join(bad))
sys.exit(1 if bad else 0)
"""


def test_no_design_is_computed_at_import_time(tmp_path):
    """Every module imports with a malformed calibration file named; the design is built (and the
    file read, with its one-line error) when parameters are made."""
    import os
    import subprocess
    import sys

    bad = tmp_path / "calibration.json"
    bad.write_text("{not json")
    env = {**os.environ, "HAPTIC_CALIBRATION": str(bad), "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    r = subprocess.run([sys.executable, "-c", _IMPORT_ALL], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, f"modules that fail to import with a bad HAPTIC_CALIBRATION:\n{r.stdout}{r.stderr}"
    r = subprocess.run([sys.executable, "-c", "from haptic.bilateral import BilateralParams; BilateralParams()"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0 and str(bad) in r.stderr and "not a calibration record" in r.stderr, r.stderr


def test_design_rules_are_per_axis_and_documented():
    d = default_design()
    assert len(d.pd) == len(d.compensator) == 6
    assert set(d.summary()) == {"x", "y", "z", "roll", "pitch", "yaw"}
    # the rules, not fitted numbers: K_p from the grip margin of each axis' rendered mass
    from haptic.design import kp_from_grip_margin

    assert d.pd[0].kp == pytest.approx(kp_from_grip_margin(d.reference[0].mass_kg, d.hand.grip_damping_n_s_per_m))
    assert d.pd[3].kp == pytest.approx(kp_from_grip_margin(d.reference[3].mass_kg, d.hand.grip_damping_n_m_s_per_rad))


# ------------------------------------------------------------------------------ the one tick
def test_every_loop_is_a_control_loop():
    from haptic.bilateral import BilateralLoop, default_params
    from haptic.drivers import SafeDevice, SimBackend
    from haptic.experiments import bilateral_device
    from haptic.experiments.pulses import make_plant, pulse_loop
    from viewer.device_session import DeviceSession
    from viewer.session import Session

    assert isinstance(BilateralLoop(default_params("pd")), ControlLoop)
    assert type(pulse_loop(make_plant("1dof", friction="smooth"), 0.1, compensator=None)) is ControlLoop
    dev = SafeDevice(SimBackend()).open()
    assert type(bilateral_device.device_loop(dev, bilateral_device.device_params("pd"))) is ControlLoop
    dev.close()
    assert isinstance(Session().loop, ControlLoop)
    s = DeviceSession("sim://", display=False)
    try:
        assert type(s.loop) is ControlLoop
    finally:
        s.stop()


def test_tick_signals_are_public_named_and_documented():
    assert list(SIGNALS) == list(SIGNAL_DOCS)
    for name in ("f_o", "f_in", "f_rm", "f_e", "f_comp", "f_sys", "v", "v_hat", "s", "f_mot", "x_m", "x_s",
                 "x_s_ref", "flags"):
        assert name in SIGNALS, name
    sig = TickSignals()
    assert sig.f_o.shape == (6,) and np.isnan(sig.f_o).all()
    with pytest.raises(AttributeError, match="no tick signal"):
        _ = sig.f_nope
    from haptic.bilateral import BilateralLoop, default_params
    from haptic.operator import SpiralPath

    loop = BilateralLoop(default_params("pd_sm"), SpiralPath(turns=1.0, ramp_s=0.3).sample(4e-4))
    rec = loop.run(500)
    # F_sys = F_in + F_comp (Eq. 30) and F_mot = F_sys - F_o, in the published signals
    np.testing.assert_allclose(rec.f_sys[:, :3], rec.f_in[:, :3] + rec.f_comp[:, :3], atol=1e-12)
    np.testing.assert_allclose(rec.f_mot[:, :3], rec.f_sys[:, :3] - rec.f_o[:, :3], atol=1e-12)
    np.testing.assert_allclose(rec.f_e, rec.f_o - rec.f_rm, atol=1e-15)
    np.testing.assert_array_equal(loop.signals.x_m, rec.x_m[-1])


def test_signals_read_after_a_tick_equal_what_the_record_packed():
    """The tick publishes references and packs lazily: a read between ticks, a full record and a
    gathered record of some axes must all hold sample k's values, every tick."""
    from haptic.bilateral import BilateralLoop, default_params
    from haptic.operator import SpiralPath

    traj = SpiralPath(turns=1.0, ramp_s=0.3).sample(4e-4)
    full = BilateralLoop(default_params("pd_sm"), traj)
    twin = BilateralLoop(default_params("pd_sm"), traj)
    some_axes = (0, 2, 4)  # a gather, not a slice
    some = ControlLoop(twin.master, twin.law, hand=twin.hand, slave=twin.slave, axes=some_axes)
    some.reset()
    some.record = RunRecord.allocate(300, some.dt_s)  # six columns for a three-axis loop
    for _ in range(2):  # refused every time, not only the first
        with pytest.raises(ValueError, match="record data"):
            some.tick()
    full.reset()
    some.reset()
    full.record = RunRecord.allocate(300, full.dt_s)
    some.record = RunRecord.allocate(300, some.dt_s, some_axes)
    for k in range(300):
        full.tick()
        some.tick()
        if k % 7 == 0:  # read only now and then: a read must not change what the next record holds
            np.testing.assert_array_equal(full.signals.array, full.record.data[k])
            np.testing.assert_array_equal(full.signals.flat, full.record.data[k].reshape(-1))
    np.testing.assert_array_equal(some.record.data, full.record.data[:, :, list(some_axes)])
    assert full.record.n_ticks == some.record.n_ticks == 300
    full.tick()  # a full record stops filling, the signals go on
    assert full.record.n_ticks == 300 and np.isfinite(full.signals.x_m).all()


def test_nothing_reads_another_modules_private_fields_through_noqa():
    hits = [str(p) for pkg in ("haptic", "viewer", "controllers") for p in (ROOT / pkg).rglob("*.py")
            if "noqa: SLF001" in p.read_text()]
    assert not hits, hits
