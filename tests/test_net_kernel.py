"""controllers.net_kernel: the safety net written once. Compiled (haptic.kernels) equals interpreted
bit for bit through every branch (trips of each cause, the motors-off hold, the back-off returns,
the re-alignment); the law and the net in one call equal the law followed by the net; the named
layout. The net's behaviours against their oracles are in tests/test_realism.py (they run the
interpreted step, through controllers.passivity.AxisNet)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import CompensatorParams, PDParams
from controllers import law_kernel as lk
from controllers import net_kernel as nk
from controllers.passivity import AxisNet, NetParams
from controllers.reference_model import ReferenceModelParams
from haptic import kernels

DT = 4e-4
#: Short times so that a few thousand ticks visit every branch: trips, holds, returns, back-off.
FAST = NetParams(saturation_s=2e-3, pd_saturation_s=8e-3, clear_s=0.02, rest_s=4e-3, settle_s=2e-3, ramp_s=2e-3,
                 max_backoff=2)


def _bits(a) -> list:
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64)).view(np.uint64).tolist()


def _rows():
    """Six axes: compensator and PD floors, translations and rotations, two motor limits."""
    return np.array([nk.net_coefficients(FAST, DT, lim, (0.05, 0.3, 2.8), rotation=rot, floor=floor,
                                         force_gain=1.0 + kp, flag_pd=2.0, flag_off=4.0)
                     for lim, rot, floor, kp in ((60.0, False, 0, 1.0), (20.0, False, 0, 0.0), (3.0, True, 0, 2.0),
                                                 (60.0, False, 1, 1.0), (5.0, True, 1, 0.5), (1.0, False, 0, 0.0))])


def _inputs(k: int, i: int, rng) -> tuple[float, float, float, float, float]:
    """Phases of 600 ticks: power out of the port (energy trips), the motors held at the limit
    (saturation), a 160 Hz motor swing and a 125 Hz felt swing (oscillation), then rest (returns)."""
    phase = (k // 600 + i) % 5
    t = k * DT
    if phase == 0:
        v = 0.3 + 0.01 * rng.standard_normal()
        return -4.0 * v, v, 1.0, 2.0, -0.5
    if phase == 1:
        return 0.0, 0.05, 70.0, 70.0, 0.0
    if phase == 2:
        return 0.0, 0.0, 25.0 * math.sin(2 * math.pi * 160.0 * t), 25.0 * math.sin(2 * math.pi * 150.0 * t), 0.0
    if phase == 3:
        return 0.3 * math.sin(2 * math.pi * 125.0 * t), 0.0, 0.1, 0.2, 0.0
    return 1e-4 * rng.standard_normal(), 1e-4 * rng.standard_normal(), 0.2, 0.1, 0.0


def test_compiled_net_equals_interpreted_through_every_branch():
    ncoef = _rows()
    a, b = nk.net_rest_state(ncoef), nk.net_rest_state(ncoef)
    rng = np.random.default_rng(5)
    seen_causes, realigns, returns = set(), 0, 0
    for k in range(6000):
        for i in range(6):
            args = _inputs(k, i, rng)
            fa = nk.net_step(ncoef[i], a[i], *args)
            fb = kernels.net_step(ncoef[i], b[i], *args)
            assert _bits([fa]) == _bits([fb]), (k, i)
            seen_causes.add(int(a[i, nk.NS_LAST_TRIP]))
            realigns += a[i, nk.NS_REALIGN] != 0.0
        assert _bits(a) == _bits(b), k
    returns = int((a[:, nk.NS_TRANSITIONS] - a[:, nk.NS_TRIPS]).sum())
    assert seen_causes == {0, 1, 2, 3}  # every cause tripped somewhere
    assert realigns > 0 and returns > 0 and (a[:, nk.NS_TRIPS] > 2).any()  # returns, back-off
    assert (a[:, nk.NS_LEVEL] == 2.0).any() or (a[:, nk.NS_TRIPS] >= 2).any()


def test_axis_net_reads_the_rows_it_steps():
    net = AxisNet(NetParams(), DT, 60.0, (0.05, 0.2, 2.8))
    assert net.target == net.level == 0 and net.trips == 0 and net.last_trip == "" and not net.realign
    assert net.e == pytest.approx(NetParams().energy_tolerance_j)
    while net.trips == 0:
        net.step(-5.0, 0.2, 0.0, 0.0, 0.0)
    assert net.state[nk.NS_LAST_TRIP] == nk.TRIP_CODES.index("energy") and net.last_trip == "energy"
    assert net.target == 1 and net.settle > 0 and net.mix == pytest.approx(DT / NetParams().ramp_s)  # ramp begun
    with pytest.raises(ValueError, match="floor must be 0"):
        AxisNet(NetParams(), DT, 60.0, (0.05, 0.2, 2.8), floor=2)


def test_law_and_net_in_one_call_equal_the_law_then_the_net():
    """law_net_step (compiled) = law_step then net_step per axis with ForceLaw's corrections, written
    out here by hand (interpreted): the reference of what the one call must do."""
    ref = ReferenceModelParams()
    cp = [CompensatorParams(switching_gain_n=g, velocity_observer_rad_s=obs, model_mass_kg=0.9 if obs else 0.0,
                            model_coulomb_n=0.3 if obs else 0.0)
          for g, obs in ((0.7, 0.0), (40.0, 0.0), (0.7, 300.0), (0.7, 0.0), (5.0, 300.0), (0.2, 0.0))]
    coef = np.array([lk.coefficients(PDParams(kp=2.0), c, ref, DT, lk.MODE_PD_SM, none_output=-0.3) for c in cp])
    ncoef = _rows()
    axes = np.arange(6, dtype=np.int64)
    st_a, st_b = lk.rest_state(coef), lk.rest_state(coef)
    ns_a, ns_b = nk.net_rest_state(ncoef), nk.net_rest_state(ncoef)
    inp = np.zeros((lk.N_IN, 6))
    out_a, out_b = np.zeros((lk.N_OUT, 6)), np.zeros((lk.N_OUT, 6))
    rng = np.random.default_rng(11)
    x = np.zeros(6)
    changed = 0
    for k in range(4000):
        x += 2e-5 * rng.standard_normal(6) + 3e-5 * math.sin(k / 40.0)
        inp[:] = (rng.normal(scale=0.5, size=6) * (1 + 20 * ((k // 500) % 2)), rng.normal(scale=0.1, size=6),
                  rng.normal(scale=0.05, size=6), x)
        kernels.law_net_step(coef, st_a, axes, inp, lk.MODE_PD_SM, out_a, ncoef, ns_a)
        lk.law_step(coef, st_b, axes, inp, lk.MODE_PD_SM, out_b)
        for i in range(6):
            fmot = out_b[lk.O_F_MOT, i]
            f_pd = out_b[lk.O_U_PD, i] - inp[lk.I_F_RM, i] + inp[lk.I_F_EXT, i]
            fm = nk.net_step(ncoef[i], ns_b[i], out_b[lk.O_F_E, i], out_b[lk.O_V_MEAS, i], fmot, f_pd, -0.3)
            if ns_b[i, nk.NS_REALIGN]:
                lk.align(coef[i], st_b[i])
            if fm != fmot:
                changed += 1
                out_b[lk.O_F_MOT, i] = fm
                out_b[lk.O_F_SYS, i] = inp[lk.I_F_O, i] + fm
                if coef[i, lk.C_OBS]:
                    st_b[i, lk.S_OH] = inp[lk.I_F_O, i] + fm
            lvl = ns_b[i, nk.NS_LEVEL]
            out_b[lk.O_FLAGS, i] = out_b[lk.O_SLIDING, i] + (4.0 if lvl == 2 else (2.0 if lvl == 1 else 0.0))
        assert _bits(out_a) == _bits(out_b), k
        assert _bits(st_a) == _bits(st_b) and _bits(ns_a) == _bits(ns_b), k
    assert changed > 100 and (ns_a[:, nk.NS_TRIPS] > 0).any()  # the net acted


def test_net_layouts_are_named():
    for fields in (nk.NET_COEF_FIELDS, nk.NET_STATE_FIELDS):
        assert len(set(fields)) == len(fields)
    assert nk.NS_SETTLE == nk.NET_STATE_FIELDS.index("settle") and nk.NC_FLAG_OFF == nk.NET_COEF_FIELDS.index("flag_off")
    row = nk.net_coefficients(NetParams(), DT, 60.0, (0.05, 0.2, 2.8), floor=1)
    st = nk.net_rest_state(row)
    assert st[nk.NS_LEVEL] == 1.0 and st[nk.NS_E] == row[nk.NC_ET0 + 1]
    assert row[nk.NC_SETTLE_TOTAL] == round(NetParams().settle_s / DT) + round(NetParams().ramp_s / DT)
