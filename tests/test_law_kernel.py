"""controllers.law_kernel: the force law written once. Compiled (haptic.kernels) equals interpreted
bit for bit for every variant, mode, stage count, filter form, observer and PD branch; the named
state layout; the behaviours the float twins had (first sample, elapsed gap, align, applied,
sliding window), against oracles."""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controllers import COMPENSATOR_VARIANTS, SLIDING_WINDOW_STEPS, CompensatorParams, KernelLaw, PDParams
from controllers import law_kernel as lk
from controllers.filters import zoh_first_order
from controllers.reference_model import ReferenceModelParams, reference_model_coefficients
from controllers.velocity import velocity_filter_coefficients
from haptic import kernels

TS = 4e-4
REF = ReferenceModelParams()
_FF = dict(model_mass_kg=0.88, model_damping_n_s_per_m=2.5, model_coulomb_n=0.36, model_stribeck_n=1.3,
           model_offset_n=0.07)


def _rows(mode: int) -> np.ndarray:
    """Coefficient rows covering every variant x filter (stages, form) x observer x feed-forward x
    PD branch, one batch (the kernel's variant is per row)."""
    rows = []
    filters = [(1, "strictly_proper"), (3, "feedthrough"), (5, "tustin"), (2, "feedthrough")]
    pds = [PDParams(kp=2.0), PDParams(kp=3.0, kd_s=0.004, derivative_tau_s=2e-3),
           PDParams(kp=1.5, kd_s=0.002, proportional_filter_tau_s=5e-3)]
    for k, (variant, (stages, form), obs, ff) in enumerate(
            itertools.product(COMPENSATOR_VARIANTS, filters, (0.0, 300.0), (False, True))):
        if (variant == "dob" or obs > 0.0) and not ff:
            continue
        extra = dict(_FF) if ff else {}
        if variant == "adaptive":
            extra.update(adaptation_rate_n_per_m=2e3, adaptive_gain_min_n=0.1)
        if obs > 0.0:
            extra.update(velocity_observer_rad_s=obs, velocity_observer_delay_samples=(0.0, 1.5, 3.0)[k % 3])
        cp = CompensatorParams(variant=variant, switching_gain_n=0.7, relay_filter_tau_s=2e-3,
                               velocity_filter_stages=stages, velocity_filter_form=form,
                               velocity_filter_tau_s=4e-4, inertia_feedforward=k % 2 == 0, **extra)
        pd = pds[k % 3]
        rows.append(lk.coefficients(pd, cp, REF, TS, mode, kp_only=None if k % 5 else False))
    return np.array(rows)


def _run(coef: np.ndarray, mode: int, step, n: int = 400, seed: int = 7):
    """Drive ``coef``'s rows with random forces and a random-walk position, with elapsed gaps,
    aligns and applied commands sprinkled in; returns (outputs per step, final state)."""
    law = KernelLaw(coef, mode, step=step)
    rng = np.random.default_rng(seed)
    m = coef.shape[0]
    x = np.zeros(m)
    outs = []
    for k in range(n):
        x += rng.normal(scale=2e-5, size=m) + 1e-5 * math.sin(k / 30.0)
        law.step(rng.normal(scale=0.3, size=m), rng.normal(scale=0.1, size=m), rng.normal(scale=0.05, size=m), x)
        outs.append(law.out.copy())
        if k % 37 == 5:
            for i in range(0, m, 3):
                law.elapsed(2 + k % 3, i)
        if k % 53 == 11:
            for i in range(1, m, 4):
                law.align(i)
        if k % 29 == 3:
            for i in range(2, m, 5):
                law.applied(float(law.f_sys[i]) * 0.5, i)
    return np.array(outs), law.state.copy()


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.uint64)


@pytest.mark.parametrize("mode", [lk.MODE_NONE, lk.MODE_PD, lk.MODE_PD_SM])
def test_compiled_kernel_equals_interpreted_bit_for_bit(mode):
    coef = _rows(mode)
    assert len({int(c) for c in coef[:, lk.C_CODE]}) == (7 if mode == lk.MODE_PD_SM else 1)
    a_out, a_st = _run(coef, mode, lk.law_step)
    b_out, b_st = _run(coef, mode, kernels.law_step)
    assert np.isfinite(a_out).all()
    np.testing.assert_array_equal(_bits(a_out), _bits(b_out))  # bits: -0.0 and NaN payloads count too
    np.testing.assert_array_equal(_bits(a_st), _bits(b_st))
    if mode == lk.MODE_PD_SM:
        assert (a_out[:, lk.O_SLIDING] == 1.0).any() and (a_out[:, lk.O_SLIDING] == 0.0).any()


def test_one_axis_entry_equals_the_step_compiled_and_interpreted():
    coef = _rows(lk.MODE_PD_SM)[[0, 7, 40]]
    law = KernelLaw(coef, lk.MODE_PD_SM, step=kernels.law_step)
    state = lk.rest_state(coef)
    inp = np.zeros((lk.N_IN, 3))
    out = np.zeros((lk.N_OUT, 3))
    for k in range(200):
        f = (0.1 * math.sin(k / 9.0), 0.02, -0.01, 1e-5 * k)
        ref = law.step(*(np.full(3, v) for v in f))
        for i in range(3):
            ax = np.array([i], dtype=np.int64)
            st0 = state.copy()
            got = kernels.law_step_one(coef, state, ax, inp, lk.MODE_PD_SM, out, i, *f)
            assert _bits(np.array(got)).tolist() == _bits(ref[:, i].copy()).tolist()
            interp = lk.law_step_one(coef, st0, ax, inp.copy(), lk.MODE_PD_SM, out.copy(), i, *f)
            assert _bits(np.array(interp)).tolist() == _bits(np.array(got)).tolist()


# ------------------------------------------------------------------------------ named layout
def test_layouts_are_named_and_their_indices_match():
    for fields in (lk.COEF_FIELDS, lk.STATE_FIELDS, lk.IN_FIELDS, lk.OUT_FIELDS):
        assert len(set(fields)) == len(fields)
    assert lk.S_GAP == lk.STATE_FIELDS.index("gap") and lk.S_OH == lk.STATE_FIELDS.index("oh0")
    assert lk.S_VY + lk.MAX_STAGES - 1 == lk.STATE_FIELDS.index(f"vy{lk.MAX_STAGES - 1}")
    assert lk.C_OBS == lk.COEF_FIELDS.index("obs") and lk.O_U_PD == lk.OUT_FIELDS.index("u_pd")
    cp = CompensatorParams(variant="eqest", velocity_filter_stages=3, velocity_filter_form="tustin", **_FF)
    c = lk.coefficients(PDParams(kp=2.0, kd_s=0.01), cp, REF, TS, lk.MODE_PD_SM)
    assert (c[lk.C_RB], c[lk.C_RA]) == reference_model_coefficients(REF, TS)
    assert (c[lk.C_VA], c[lk.C_VB_NOW], c[lk.C_VB]) == velocity_filter_coefficients(1e-4, TS, "tustin")
    assert (c[lk.C_DB], c[lk.C_DA]) == zoh_first_order(1e-3, TS)
    assert c[lk.C_CODE] == COMPENSATOR_VARIANTS.index("eqest") and c[lk.C_STAGES] == 3 and c[lk.C_FF] == 1.0
    assert c[lk.C_KP_ONLY] == 0.0
    # outside pd_sm: a zero-gain relay, no proportional low-pass
    c1 = lk.coefficients(PDParams(kp=2.0, proportional_filter_tau_s=5e-3), cp, REF, TS, lk.MODE_PD)
    assert c1[lk.C_CODE] == 0 and c1[lk.C_GAMMA] == 0.0 and c1[lk.C_PA] == 0.0 and c1[lk.C_KP_ONLY] == 1.0


def test_state_fields_can_be_set_read_and_reset():
    law = KernelLaw.compensator(CompensatorParams(variant="adaptive", adaptation_rate_n_per_m=1e3), REF, TS, n_axes=2)
    rest = law.state.copy()
    np.testing.assert_array_equal(law.get("gam"), [0.5, 0.5])  # the adapted gain starts at Gamma
    np.testing.assert_array_equal(law.get("since"), [SLIDING_WINDOW_STEPS] * 2)
    np.testing.assert_array_equal(law.get("gap"), [1.0, 1.0])
    assert law.get("started").tolist() == [0.0, 0.0]
    law.set("v_ref", [0.2, -0.1])
    law.step_compensator(0.0, 0.0)
    vr = law.output("v_hat")
    ra = reference_model_coefficients(REF, TS)[1]
    assert vr.tolist() == [ra * 0.2, ra * -0.1]  # v_hat = a v_hat + b F_in(prev), no input yet
    assert law.get("started").tolist() == [1.0, 1.0] and law.get("v_ref").tolist() == vr.tolist()
    law.reset()
    np.testing.assert_array_equal(law.state, rest)
    np.testing.assert_array_equal(law.out, 0.0)


# ------------------------------------------------------------------------------ behaviours
def test_first_sample_seeds_the_pd_filters_and_the_position():
    """No derivative kick and no velocity from the first sample: the PD's filters start at the
    first error, the position history at the first position."""
    cp = CompensatorParams(velocity_filter_form="feedthrough")
    law = KernelLaw.from_params(PDParams(kp=3.0, kd_s=0.05), cp, REF, TS, lk.MODE_PD_SM, step=kernels.law_step)
    law.step(1.5, 0.0, 0.0, 0.3)  # a large error and a far position at once
    assert law.output("u")[0] == pytest.approx(3.0 * 1.5, abs=1e-9)
    assert law.v_meas[0] == 0.0
    law.step(1.5, 0.0, 0.0, 0.3 + 1e-4)
    assert law.v_meas[0] == pytest.approx(1e-4 / TS * zoh_first_order(1e-4, TS)[0], rel=1e-9)


def test_elapsed_differentiates_over_the_time_that_passed():
    """A 0.3 m/s ramp whose samples k = 40, 41 never arrive: told ``elapsed(3)``, the estimate stays
    at the slope; not told, it reads three periods' motion as one (the filtered difference). The
    observer's prediction over a gap: ``test_controllers``' observer-on-its-own-model test."""
    cp = CompensatorParams(velocity_filter_form="feedthrough")

    def run(tell: bool) -> float:
        law = KernelLaw.compensator(cp, REF, TS, step=kernels.law_step)
        for k in range(60):
            if k in (40, 41):
                continue
            if k == 42 and tell:
                law.elapsed(3)
            law.step_compensator(0.0, 0.3 * k * TS)
            if k == 42:
                assert law.get("gap")[0] == 1.0  # consumed by that one step
                return float(law.v_meas[0])
        raise AssertionError

    told, untold = run(True), run(False)
    assert told == pytest.approx(0.3, rel=1e-6) and untold > 0.8
    with pytest.raises(ValueError, match="periods"):
        KernelLaw.compensator(cp, REF, TS).elapsed(0)
    # a forged or broken device clock cannot make one tick a loop of millions of periods
    law = KernelLaw.compensator(cp, REF, TS, step=kernels.law_step)
    law.elapsed(10**9)
    assert law.get("gap")[0] == lk.MAX_GAP_PERIODS
    for bad in (True, 2.0, -3):
        with pytest.raises(ValueError, match="periods"):
            law.elapsed(bad)


def test_the_reference_model_moves_on_over_a_gap():
    """Samples k = 40, 41 never arrive under a constant F_in: told ``elapsed(3)``, the reference
    model's velocity at k = 42 is the model's over the three periods with its input held
    (``v = a^3 v + b (1 + a + a^2) F_in``: a law that sees every sample), not one period's. It
    stepped once before, and after a host's skip the compensator then pushed to catch the model up
    (the jolt of ``test_device_bursts``' skips on a free-running device; docs/realism.md, section 6)."""
    cp = CompensatorParams(velocity_filter_form="feedthrough")
    f_in = 0.7
    b, a = reference_model_coefficients(REF, TS)

    def run(skip: bool) -> float:
        law = KernelLaw.compensator(cp, REF, TS, step=kernels.law_step)
        for k in range(43):
            if skip and k in (40, 41):
                continue
            if skip and k == 42:
                law.elapsed(3)
            law.step_compensator(f_in, 0.0)
        return float(law.output("v_hat")[0])

    every, skipped = run(False), run(True)
    assert skipped == pytest.approx(every, rel=1e-12, abs=1e-15)
    v = 0.0
    for k in range(42):  # the model alone: v[k] = a v[k-1] + b F_in[k-1], F_in from the first sample on
        v = a * v + b * (f_in if k > 0 else 0.0)
    assert every == pytest.approx(a * v + b * f_in, rel=1e-9)


def test_align_restarts_the_law_from_the_present_motion():
    cp = CompensatorParams(variant="adaptive", adaptation_rate_n_per_m=5e3, adaptive_gain_min_n=0.1, **_FF,
                           velocity_filter_form="feedthrough")
    law = KernelLaw.compensator(cp, REF, TS)
    for k in range(300):
        law.step_compensator(0.05, 2e-5 * k + 1e-6 * math.sin(k))
    v, fin = float(law.v_meas[0]), float(law.get("fin_prev")[0])
    assert law.get("y")[0] != 0.0 and law.get("gam")[0] != 0.5
    law.align()
    assert law.get("v_ref")[0] == v
    for name in ("y", "w", "fsm", "d", "last_sign"):
        assert law.get(name)[0] == 0.0, name
    assert law.get("gam")[0] == 0.5 and law.get("since")[0] == SLIDING_WINDOW_STEPS
    law.step_compensator(0.05, 2e-5 * 300)
    rb, ra = reference_model_coefficients(REF, TS)
    assert law.v_ref[0] == ra * v + rb * fin  # the reference model goes on from the measured velocity


def test_applied_feeds_the_observer_only():
    obs = CompensatorParams(**_FF, velocity_observer_rad_s=300.0)
    plain = CompensatorParams(**_FF)
    for cp, expect in ((obs, True), (plain, False)):
        law = KernelLaw.compensator(cp, REF, TS)
        law.step_compensator(0.1, 0.0)
        before = law.state.copy()
        law.applied(-0.25)
        changed = np.flatnonzero(law.state[0] != before[0]).tolist()
        assert changed == ([lk.S_OH] if expect else [])
        if expect:
            assert law.get("oh0")[0] == -0.25


def _switching(cp: CompensatorParams, n: int = 1) -> KernelLaw:
    """The compensator with its velocity estimate held at zero and a pass-through reference model
    (``v_hat = fin_prev``), so that :func:`_drive` sets the sliding variable exactly."""
    law = KernelLaw.compensator(cp, REF, TS, n_axes=n)
    law.coef[:, [lk.C_VA, lk.C_VB, lk.C_VB_NOW, lk.C_RA]] = 0.0
    law.coef[:, lk.C_RB] = 1.0
    return law


def _drive(law: KernelLaw, s) -> np.ndarray:
    """One step with sliding variable ``s``: v = 0, v_hat = -s."""
    law.set("fin_prev", -np.asarray(s, dtype=np.float64))
    law.step_compensator(0.0, 0.0)
    np.testing.assert_array_equal(law.s, s)
    return law.f_comp.copy()


def test_sliding_flag_holds_for_the_window_after_a_switch():
    relay = _switching(CompensatorParams(variant="relay"))
    flags = []
    for s in [1e-3, -1e-3, 1e-3] + [1e-3] * 20:
        _drive(relay, s)
        flags.append(float(relay.sliding[0]))
    # the first sign after rest counts as a switch; the last switch is at step 2: flagged for
    # SLIDING_WINDOW_STEPS steps from it, then not
    assert flags == [1.0] * (2 + SLIDING_WINDOW_STEPS) + [0.0] * (21 - SLIDING_WINDOW_STEPS)
    boundary = _switching(CompensatorParams(variant="boundary", boundary_layer_m_per_s=5e-3))
    for _ in range(3 * SLIDING_WINDOW_STEPS):
        _drive(boundary, 4e-3)  # one sign, inside the layer: sliding all along
        assert boundary.sliding[0] == 1.0
    _drive(boundary, 6e-3)
    assert boundary.sliding[0] == 0.0


def test_relay_sign_convention_opposes_excess_velocity():
    law = _switching(CompensatorParams(variant="relay", switching_gain_n=0.5), n=2)
    np.testing.assert_allclose(_drive(law, [0.01, -0.01]), [-0.5, 0.5])  # too fast on 0, too slow on 1


def test_plain_relay_output_is_bounded_by_gamma():
    law = _switching(CompensatorParams(variant="plain", switching_gain_n=0.5))
    out = [abs(_drive(law, -1.0)[0]) for _ in range(2000)]
    assert max(out) <= 0.5 + 1e-12 and out[-1] == pytest.approx(0.5, rel=1e-6)


def test_eqest_integrates_beyond_gamma_like_a_pi_on_sign():
    law = _switching(CompensatorParams(variant="eqest", switching_gain_n=0.5, relay_filter_tau_s=1e-3))
    b, a = zoh_first_order(1e-3, TS)
    y = f = 0.0
    outs = []
    for _ in range(10):
        out = _drive(law, -1.0)[0]
        y = a * y + b * f  # oracle: the recursion written out
        f = y + 0.5
        assert out == pytest.approx(f, abs=1e-12)
        outs.append(out)
    assert np.all(np.diff(outs) > 0) and outs[-1] > 2 * 0.5  # unlike "plain", it is not bounded by Gamma


def test_super_twisting_has_no_relay_jump_at_the_surface():
    st = _switching(CompensatorParams(variant="super_twisting", switching_gain_n=0.5, super_twisting_gain=1e-9))
    outs = [_drive(st, s)[0] for s in np.linspace(1e-4, -1e-4, 201)]
    assert max(abs(np.diff(outs))) < 0.05  # a relay would jump by 2 Gamma = 1 N at s = 0
    relay = _switching(CompensatorParams(variant="relay", switching_gain_n=0.5))
    routs = [_drive(relay, s)[0] for s in np.linspace(1e-4, -1e-4, 201)]
    assert max(abs(np.diff(routs))) == pytest.approx(1.0)


# ------------------------------------------------------------------------------ the numba cache
_PROBE = """
import json, numpy as np
from haptic import kernels
from controllers import law_kernel as lk, KernelLaw, CompensatorParams, PDParams, ReferenceModelParams
kernels.warm_up()
c = lk.coefficients(PDParams(kp=2.0, kd_s=0.01), CompensatorParams(variant="boundary"), ReferenceModelParams(),
                    4e-4, lk.MODE_PD_SM)
law = KernelLaw(c[None], lk.MODE_PD_SM, step=kernels.law_step)
for k in range(50):
    law.step(0.1, 0.0, 0.0, 1e-5 * k)
print(json.dumps({"hits": sum(kernels.law_step.stats.cache_hits.values()),
                  "bits": law.out.view(np.uint64).ravel().tolist()}))
"""


def test_a_fresh_cache_compiles_and_the_next_process_loads_the_same_code(tmp_path):
    """No cache (a fresh clone) compiles; the next process loads it; both compute what the
    interpreted kernel computes. Runs on a cache of its own (NUMBA_CACHE_DIR), so neither this test
    nor the others depend on the cache's state."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    root = Path(__file__).resolve().parent.parent
    runs = [json.loads(subprocess.run([sys.executable, "-c", _PROBE], cwd=root, env=env, check=True,
                                      capture_output=True, text=True, timeout=300).stdout.splitlines()[-1])
            for _ in range(2)]
    assert runs[0]["hits"] == 0 and runs[1]["hits"] >= 1
    c = lk.coefficients(PDParams(kp=2.0, kd_s=0.01), CompensatorParams(variant="boundary"), REF, TS, lk.MODE_PD_SM)
    law = KernelLaw(c[None], lk.MODE_PD_SM)
    for k in range(50):
        law.step(0.1, 0.0, 0.0, 1e-5 * k)
    assert runs[0]["bits"] == runs[1]["bits"] == law.out.view(np.uint64).ravel().tolist()
