"""The slave limiter and the hand, each written once (haptic.scaling.limit_rows,
haptic.operator.hand_rows): compiled equals interpreted bit for bit, the single classes and the
batch classes run the one definition (a batch of N rows equals N single ones, bit for bit), and
each block against an oracle of its own."""

from __future__ import annotations

import math

import numpy as np
import pytest

from haptic.operator import BatchOperator, HandParams, Operator, SpiralPath, hand_rows, hand_rows_compiled
from haptic.scaling import BatchSafetyLimiter, SafetyLimiter, SafetyLimits, limit_rows, limit_rows_compiled

DT = 4e-4


def _bits(a) -> list:
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64)).view(np.uint64).tolist()


def _limiters():
    return [SafetyLimiter(SafetyLimits(max_translation=2e-5, max_rotation=0.02, max_translation_rate_per_s=r,
                                       max_rotation_rate_per_s=rr), DT)
            for r, rr in ((math.inf, math.inf), (0.02, math.inf), (math.inf, 5.0), (0.05, 1.0))]


def _requests(n: int, rows: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = np.cumsum(rng.normal(scale=4e-6, size=(n, rows, 6)), axis=0)
    u[:, :, 3:] *= 1e3  # rotations [rad] larger than translations [m]
    return u


def test_limiter_compiled_equals_interpreted_and_batch_equals_singles():
    lims = _limiters()
    batch = BatchSafetyLimiter(lims)
    b = [lim.bounds for lim in lims]
    lim_a = np.array([[x[0], x[1]] for x in b])
    stp = np.array([[x[2], x[3]] for x in b])
    rate = np.array([1.0 if x[4] else 0.0 for x in b])
    y_i = np.zeros((4, 6))
    hit_i = np.zeros((4, 2))
    hits = np.zeros(2)
    for u in _requests(3000, 4):
        limit_rows(lim_a, stp, rate, y_i, u, hit_i)  # interpreted
        yb, hb = batch.step(u)
        assert _bits(yb) == _bits(y_i)
        for i, lim in enumerate(lims):
            ys = lim.step(u[i])
            assert _bits(ys) == _bits(y_i[i]) and lim.y_l == y_i[i].tolist()
            assert lim.clamped == bool(hb[i]) == bool(hit_i[i].any())
        hits += hit_i.sum(axis=0)
    assert hits[0] > 100 and hits[1] > 100  # both limits acted
    assert batch.clamps.tolist() == [lim.rate_clamps + lim.magnitude_clamps for lim in lims]
    h = np.zeros((1, 2))
    y = np.zeros((1, 6))
    limit_rows_compiled(lim_a[:1], stp[:1], rate[:1], y, np.array([[4e-5, 0.0, 0.0, 0.0, 0.0, 0.0]]), h)
    assert y[0, 0] == 2e-5 and h.tolist() == [[0.0, 1.0]]  # oracle: shrunk onto the limit, magnitude hit


def test_limiter_keeps_direction_and_rate():
    lim = SafetyLimiter(SafetyLimits(max_translation=1.0, max_rotation=1.0, max_translation_rate_per_s=1.0,
                                     max_rotation_rate_per_s=math.inf), DT)
    y = lim.step([1.0, 2.0, 0.0, 0.0, 0.0, 0.0]).copy()  # rate: the larger entry moves 1 m/s x Ts
    assert y[1] == pytest.approx(DT) and y[0] == pytest.approx(DT / 2) and lim.rate_clamps == 1
    with pytest.raises(ValueError, match="finite"):
        lim.step([math.nan] + [0.0] * 5)
    with pytest.raises(ValueError, match="6 entries"):
        lim.step([0.0] * 5)


def _hands():
    p = HandParams()
    stiff = HandParams(grip_stiffness_n_per_m=2 * p.grip_stiffness_n_per_m)
    return [Operator(SpiralPath(turns=1.0, frequency_hz=f, ramp_s=0.1).sample(DT), hp, home=np.full(6, 0.01 * i))
            for i, (f, hp) in enumerate(((1.2, p), (2.0, stiff), (0.8, p)))]


def test_hand_compiled_equals_interpreted_and_batch_equals_singles():
    hands = _hands()
    batch = BatchOperator(_hands())
    n = len(hands)
    kg, bg, nkm, nbm, dtm, dt = batch._coef
    xh, vh = batch._xh.copy(), batch._vh.copy()
    rng = np.random.default_rng(1)
    pos = np.array([h.x_h for h in hands])
    vel = np.zeros((n, 6))
    f_i = np.zeros((n, 6))
    for k in range(int(batch.n_ticks.max()) + 50):  # past the shorter paths' ends: they hold
        pos = pos + 1e-5 * rng.standard_normal((n, 6))
        vel = 1e-3 * rng.standard_normal((n, 6))
        drive = batch._drive[min(k, batch._drive.shape[0] - 1)]
        hand_rows(kg, bg, nkm, nbm, dtm, dt, drive, xh, vh, pos, vel, f_i)  # interpreted
        fb = batch.step(k, pos, vel)
        assert _bits(fb) == _bits(f_i)
        for i, h in enumerate(hands):
            fs = h.step_l(pos[i].tolist(), vel[i].tolist())
            assert _bits(fs) == _bits(f_i[i])
    assert _bits(batch._xh) == _bits(xh) and _bits(hands[0].x_h) == _bits(xh[0])


def test_hand_oracle_one_step():
    """One step by hand: the grip spring-damper on the handle, the hand integrated semi-implicitly."""
    op = Operator(SpiralPath(turns=1.0).sample(DT))
    x0, v0 = op.x_h, op.v_h
    pos, vel = [1e-3] * 6, [0.01] * 6
    f = op.step_l(pos, vel)
    m, km, bm, kg, bg = op.hand.per_axis()
    f_ref = kg * (x0 - 1e-3) + (v0 - 0.01) * bg
    np.testing.assert_allclose(f, f_ref, rtol=1e-12)
    drive = km * (op.traj.pos[0] + op.home) + bm * op.traj.vel[0] + m * op.traj.acc[0]
    v1 = v0 + (-km * x0 - bm * v0 + drive - f_ref) * DT / m
    np.testing.assert_allclose(op.v_h, v1, rtol=1e-12)
    np.testing.assert_allclose(op.x_h, x0 + v1 * DT, rtol=1e-12, atol=1e-18)


def test_actuation_and_stribeck_compiled_equal_interpreted_and_their_oracles():
    from haptic.master import MasterSim, actuate_rows, actuate_rows_compiled, stribeck_rows, stribeck_rows_compiled

    rng = np.random.default_rng(4)
    n = 5
    off = rng.normal(scale=0.1, size=(n, 6))
    lim = rng.uniform(1.0, 60.0, size=(n, 6))
    ig = 1.0 / rng.uniform(5.0, 50.0, size=(n, 6))
    eff = rng.normal(scale=40.0, size=(n, 6))
    outs = [np.zeros((n, 6)) for _ in range(4)]
    actuate_rows(eff, off, lim, ig, outs[0], outs[1])
    actuate_rows_compiled(eff, off, lim, ig, outs[2], outs[3])
    assert _bits(outs[0]) == _bits(outs[2]) and _bits(outs[1]) == _bits(outs[3])
    np.testing.assert_array_equal(outs[0], np.clip(eff + off, -lim, lim))  # oracle: offset, then clip
    np.testing.assert_array_equal(outs[1], outs[0] * ig)
    assert (np.abs(eff + off) > lim).any() and (np.abs(eff + off) < lim).any()  # both branches ran
    v = rng.normal(scale=0.01, size=(n, 6))
    fc, fsv, vs2 = rng.uniform(0.1, 1.0, (n, 6)), rng.uniform(1e-6, 1e-5, (n, 6)), rng.uniform(1e-6, 1e-5, (n, 6))
    a, b = np.zeros((n, 6)), np.zeros((n, 6))
    stribeck_rows(v, fc, fsv, vs2, a)
    stribeck_rows_compiled(v, fc, fsv, vs2, b)
    assert _bits(a) == _bits(b)
    np.testing.assert_array_equal(a, fc + fsv / (v * v + vs2))  # Eq. 42 in numpy's order
    # MasterSim runs them: its frictionloss after a step from rest is F_C + F_S, its motor force clipped
    sim = MasterSim(friction="stiction")
    sim.reset()
    sim.set_motor_force(np.array([1e4, -1e4, 0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(sim.motor_force()[:2], [sim.motor_limit[0], -sim.motor_limit[1]])
    sim.step_axis(2, 0.5)
    assert sim.motor_force()[2] == 0.5 + sim.axes[2].offset_n and sim.motor_force()[0] == sim.motor_limit[0]
