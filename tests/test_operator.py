"""Operator model: spiral geometry, reachability errors, hand impedance physics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from haptic.operator import FreehandSpiral, HandParams, Operator, SpiralPath, Trajectory, hold_still

DT = 4e-4


def test_default_spiral_matches_the_recipe():
    tr = SpiralPath().sample(DT)
    rng = np.ptp(tr.pos[:, :3], axis=0)
    assert np.all((rng > 0.29) & (rng < 0.35))  # notes: 323 / 305 / 331 mm
    assert 8.0 < np.abs(tr.acc[:, :3]).max() < 9.5  # ~9 m/s^2 gives ~10 N on X
    np.testing.assert_allclose(tr.pos[0], 0.0, atol=1e-15)
    assert np.abs(tr.vel[[0, -1]]).max() < 1e-6  # starts and ends at rest
    assert tr.duration_s == pytest.approx(4 / 1.2 + 0.5 + 0.1, abs=2 * DT)


def test_spiral_frequency_and_axis():
    fast = SpiralPath(frequency_hz=1.44).sample(DT)
    slow = SpiralPath(frequency_hz=0.96).sample(DT)
    assert np.abs(fast.acc).max() > np.abs(slow.acc).max() * 1.8
    z = SpiralPath(axis=(0, 0, 1), radius_start_m=0.02, radius_end_m=0.1, advance_m=0.2).sample(DT)
    assert np.ptp(z.pos[:, 2]) == pytest.approx(0.2, rel=1e-6)
    assert np.abs(z.vel[:, 2]).max() < 0.2


def test_freehand_is_reproducible_and_differs():
    a = FreehandSpiral(seed=3).sample(DT)
    b = FreehandSpiral(seed=3).sample(DT)
    c = FreehandSpiral(seed=4).sample(DT)
    np.testing.assert_array_equal(a.pos, b.pos)
    assert np.abs(a.pos - c.pos).max() > 1e-3
    assert 0 < np.degrees(np.abs(a.pos[:, 3:]).max()) <= 5.0 + 1e-9
    assert np.abs(a.vel[[0, -1]]).max() < 1e-6


@pytest.mark.parametrize(
    "path, match",
    [
        (SpiralPath(radius_end_m=0.5), "800 mm workspace"),
        (SpiralPath(advance_m=1.0), "800 mm workspace"),
        (FreehandSpiral(wrist_deg=80.0), "gimbal"),
    ],
)
def test_unreachable_paths_raise(path, match):
    with pytest.raises(ValueError, match=match):
        path.sample(DT)


def test_bad_path_parameters():
    with pytest.raises(ValueError):
        SpiralPath(frequency_hz=0.0)
    with pytest.raises(ValueError):
        SpiralPath(turns=math.nan)
    with pytest.raises(ValueError):
        SpiralPath(axis=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        FreehandSpiral(speed_variation=0.6)
    with pytest.raises(ValueError):
        HandParams(grip_stiffness_n_per_m=-1.0)
    pos = np.zeros((10, 6))
    pos[4, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        Trajectory.from_positions(pos, DT).check_reachable()


def test_hand_tracks_a_free_handle_and_feels_a_fixed_one():
    tr = SpiralPath(turns=1.0, frequency_hz=1.0, radius_start_m=0.05, radius_end_m=0.05, advance_m=0.0).sample(DT)
    # Free, massless handle that follows the hand exactly -> (almost) no force.
    op = Operator(tr)
    x = np.zeros(6)
    v = np.zeros(6)
    fmax_free = 0.0
    for k in range(tr.n_steps):
        x, v = op.x_h.copy(), op.v_h.copy()
        f = op.step(x, v)
        fmax_free = max(fmax_free, float(np.abs(f).max()))
    assert fmax_free < 1e-9
    # Handle clamped at home: the grip force balances the muscles, F = K_m k_g/(K_m + k_g) * x_d (static).
    op = Operator(hold_still(1.0, DT))
    op.set_hand(np.zeros(6))
    z = np.zeros(6)
    traj = Trajectory.from_positions(np.tile([0.01, 0, 0, 0, 0, 0], (3000, 1)), DT)
    op = Operator(traj)
    op.set_hand(np.zeros(6))  # hand starts at the handle, intent 1 cm away
    for _ in range(3000):
        f = op.step(z, z)
    h = HandParams()
    k_series = h.muscle_stiffness_n_per_m * h.grip_stiffness_n_per_m / (h.muscle_stiffness_n_per_m + h.grip_stiffness_n_per_m)
    assert f[0] == pytest.approx(k_series * 0.01, rel=1e-3)


def test_wrist_path_rotates_at_the_declared_amplitude_and_rate_and_rests_at_both_ends():
    import math

    from haptic.operator import WristPath

    w = WristPath()  # +-30 deg at 0.5 Hz, roll / pitch / yaw
    tr = w.sample(4e-4)
    assert tr.duration_s == pytest.approx(4.0, abs=1e-3)
    peak = np.degrees(np.abs(tr.pos[:, 3:]).max(axis=0))
    np.testing.assert_allclose(peak, 30.0, atol=0.05)
    assert np.abs(tr.pos[:, :3]).max() == 0.0  # the handle stays at home
    assert np.abs(tr.pos[[0, -1]]).max() < 1e-9 and np.abs(tr.vel[[0, -1]]).max() < 1e-3
    # the roll angle crosses zero every 1 s (0.5 Hz) in the flat part
    roll = tr.pos[:, 3]
    t = np.arange(tr.n_steps) * 4e-4
    flat = (t > 0.6) & (t < 3.4)
    crossings = np.sum(np.diff(np.sign(roll[flat])) != 0)
    assert crossings == 3
    # angular speed in the flat part: 30 deg x 2 pi 0.5 Hz
    assert np.abs(tr.vel[flat, 3]).max() == pytest.approx(math.radians(30.0) * math.pi, rel=0.01)


def test_wrist_path_composes_with_the_spiral():
    from haptic.operator import WristPath

    base = SpiralPath()
    comb = WristPath(base=base).sample(4e-4)
    alone = base.sample(4e-4)
    np.testing.assert_allclose(comb.pos[:, :3], alone.pos[:, :3], atol=1e-12)
    assert np.degrees(np.abs(comb.pos[:, 3:]).max()) == pytest.approx(30.0, abs=0.05)
    only_roll = WristPath(axes=(True, False, False)).sample(4e-4)
    assert np.abs(only_roll.pos[:, 4:]).max() == 0.0


@pytest.mark.parametrize("kwargs, needle", [(dict(amplitude_deg=70.0), "gimbal"), (dict(frequency_hz=0.0), "frequency_hz"),
                                            (dict(axes=(True, False)), "three")])
def test_wrist_path_rejects_bad_values(kwargs, needle):
    from haptic.operator import WristPath

    with pytest.raises(ValueError, match=needle):
        WristPath(**kwargs)
