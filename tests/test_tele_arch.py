"""Teleoperation architectures (issue 20): design rules, the wave transform, the passivity controller,
the channel's energy, the default architecture at zero delay, and the contact runs across a delay.

Tolerances come from the physics, never from a machine's bits: an architecture that is passive by
construction may let the channel generate at most its declared initial storage (``energy_tol_j`` per
port and axis, 12 of them) plus float rounding; the zero-delay default must stay within the issue's
5 % of alpha_f alpha_p k_env.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controllers.teleop import (
    ARCHITECTURES,
    DEFAULT_ARCHITECTURE,
    K_ENV_MASTER,
    Passivity,
    PositionPosition,
    WaveVariables,
    architecture,
    block,
    design,
    new_down,
    new_up,
)
from haptic.params import CONTROL_PERIOD_S
from haptic.tele.channel import Channel, ChannelParams

DT = CONTROL_PERIOD_S
ROUNDING_J = 1e-9


def _storage(params: dict) -> float:
    """The channel's declared initial storage: energy_tol_j per port (2) and axis (6)."""
    return 12.0 * params.get("energy_tol_j", 0.0)


@pytest.mark.parametrize("name", list(ARCHITECTURES))
@pytest.mark.parametrize("rt_s", [0.0, 0.002, 0.01, 0.05, 0.2])
def test_design_is_json_and_builds_both_ports(name, rt_s):
    p = design(name, rt_s, K_ENV_MASTER)
    assert json.loads(json.dumps(p)) == p
    a = architecture(name)
    a.MasterPort(DT, **p).reset()
    a.SlavePort(DT, **p).reset()


@pytest.mark.parametrize("rt_s", [0.002, 0.01, 0.05, 0.2, 1.0])
def test_position_position_design_meets_nuno_with_margin(rt_s):
    p = PositionPosition.design(rt_s)
    T = rt_s / 2
    # Nuno, Ortega, Barabanov, Basanez 2008: 4 B_m b_s > K^2 (T1^2 + T2^2); the rule keeps a factor 2
    assert 4 * p["b_m"] * p["b_s"] >= 2 * p["k_c"] ** 2 * (2 * T * T) * (1 - 1e-12)
    assert p["b_m"] <= PositionPosition.B_MAX * (1 + 1e-12)


def test_wave_design_stays_within_the_master_loop_and_the_mass_budget():
    for rt in (0.0, 0.002, 0.01, 0.05, 0.2, 2.0):
        for b, bm, mm in zip(WaveVariables.design(rt)["b"], WaveVariables.B_MAX, WaveVariables.M_MAX):
            assert 0 < b <= bm
            assert b * rt / 2 <= mm * (1 + 1e-12)


def test_bad_architecture_parameters_are_refused_by_name():
    with pytest.raises(ValueError, match="unknown architecture 'x'"):
        architecture("x")
    with pytest.raises(ValueError, match=r"\bb\b"):
        WaveVariables.MasterPort(DT, b=-1.0)
    with pytest.raises(ValueError, match="k_c"):
        PositionPosition.SlavePort(DT, k_c=float("nan"))
    with pytest.raises(ValueError, match="energy_tol_j"):
        Passivity.SlavePort(DT, energy_tol_j=-1.0)
    with pytest.raises(TypeError):
        Passivity.MasterPort(DT, no_such=1.0)


def test_wave_transform_is_exact_at_each_port():
    """Master: F v = (u^2 - w^2)/2 exactly; slave (impedance matched): F_s v_c <= (u^2 - w^2)/2, the
    difference being the virtual damper's b v^2."""
    rng = np.random.default_rng(0)
    b = 7.0
    m = WaveVariables.MasterPort(DT, b=b, energy_tol_j=1e9)
    s = WaveVariables.SlavePort(DT, b=b, energy_tol_j=1e9, drift_tau_s=1e9)
    for k in range(200):
        up = new_up(k)
        w_in = rng.normal(size=6)
        block(up, "wave")[:] = w_in
        block(up, "budget")[:] = 1e9
        m.receive(up)
        m.message(k, rng.normal(size=6) * 1e-3 * k)
        v = m.v.copy()
        f = m.force()
        assert np.allclose(f * v, 0.5 * (m.u**2 - w_in**2), rtol=1e-12, atol=1e-12)
        down = new_down(k)
        u_in = rng.normal(size=6)
        block(down, "wave")[:] = u_in
        block(down, "budget")[:] = 1e9
        block(down, "x_m")[:] = s.x_c  # no drift to correct
        s.receive(down)
        fs = rng.normal(size=6)
        x0 = s.x_c.copy()
        x1 = s.command(fs, x0)
        vc = (x1 - x0) / DT
        wave_power = 0.5 * (u_in**2 - s.w**2)
        assert np.allclose(wave_power - fs * vc, b * vc**2, rtol=1e-9, atol=1e-12)


def test_wave_round_trip_free_space_delivers_the_master_velocity():
    """An ideal channel and a free slave: after the transient the slave moves with the master, and
    the master feels the matched damper b (F = b v)."""
    b = 4.0
    m = WaveVariables.MasterPort(DT, b=b)
    s = WaveVariables.SlavePort(DT, b=b, drift_tau_s=1e9)
    v = np.array([0.1, 0, 0, 0, 0, 0])
    up = s.message(0, np.zeros(6), np.zeros(6), new_up(0))
    for k in range(200):
        m.receive(up)
        f = m.force()
        down = m.message(k, v * DT * k)
        s.receive(down)
        s.command(np.zeros(6), s.x_c)
        up = s.message(k + 1, np.zeros(6), s.x_c, new_up(k + 1))
    assert s.v_c[0] == pytest.approx(0.1, rel=1e-9)
    assert f[0] == pytest.approx(b * 0.1, rel=1e-9)


def _drive(arch, params, channel: ChannelParams, n: int = 6000, seed: int = 0):
    """Both ports of ``arch`` across ``channel`` (each direction) with random forces and motions: a
    hand that wanders and a slave force that follows it with a lag (a spring with a sensor), plus noise."""
    rng = np.random.default_rng(seed)
    A = architecture(arch)
    m, s = A.MasterPort(DT, **params), A.SlavePort(DT, **params)
    down_ch = Channel(channel, DT)
    up_ch = Channel(ChannelParams(**{**channel.summary(), "seed": channel.seed + 1}), DT)
    x = np.zeros(6)
    vel = np.zeros(6)
    f_s = np.zeros(6)
    energy = []
    betas_ok = scales_ok = True
    up_ch.send(0, s.message(0, f_s, s.x_c, new_up(0)))
    for k in range(n):
        for up in up_ch.receive(k):
            m.receive(up)
        fd = getattr(m, "_f_new", None)
        f = m.force()
        if fd is not None:  # passivity: never reverse nor exceed the received force
            betas_ok &= bool(np.all(f * fd >= -1e-15) and np.all(np.abs(f) <= np.abs(fd) + 1e-12))
        vel = 0.98 * vel + rng.normal(size=6) * 0.02
        x = x + vel * DT
        down_ch.send(k, m.message(k, x))
        for d in down_ch.receive(k):
            s.receive(d)
        s.command(f_s, s.x_c)
        if hasattr(s, "scale"):
            scales_ok &= bool(np.all((s.scale >= 0.0) & (s.scale <= 1.0)))
        f_s = 0.9 * f_s + 0.1 * (1000.0 * np.maximum(s.x_c, 0.0)) + rng.normal(size=6) * 0.05
        up_ch.send(k + 1, s.message(k + 1, f_s, s.x_c, new_up(k + 1)))
        energy.append(m.e_out.sum() + s.e_out.sum() - m.e_in.sum() - s.e_in.sum())
    return np.array(energy), m, s, betas_ok, scales_ok


CHANNELS = {
    "25 ms": ChannelParams(delay_s=0.025),
    "25 ms, 5 % loss, jitter, duplicates": ChannelParams(delay_s=0.025, jitter_s=0.004, loss=0.05, duplicate=0.02, seed=3),
    "time-varying 5-45 ms, 10 % loss": ChannelParams(delay_s=0.025, delay_variation_s=0.02, delay_variation_hz=2.0,
                                                     loss=0.1, seed=5),
}


@pytest.mark.parametrize("arch", ["wave", "passivity", "passivity+reservoir"])
@pytest.mark.parametrize("ch", list(CHANNELS))
def test_channel_energy_is_bounded_by_the_declared_storage(arch, ch):
    """Passive by construction: for any signals, the channel never generates more than its declared
    initial storage (plus rounding), whatever the delay, its variation, loss, jitter or duplicates."""
    extra = {}
    if arch == "passivity+reservoir":  # the master keeps half its input until it holds 10 mJ
        arch, extra = "passivity", {"reservoir_share": 0.5, "reservoir_j": 0.01}
    params = {**design(arch, 2 * CHANNELS[ch].delay_s), **extra}
    energy, m, s, betas_ok, scales_ok = _drive(arch, params, CHANNELS[ch])
    assert energy.max() <= _storage(params) + ROUNDING_J
    # the test is not vacuous: energy did flow through the channel
    assert m.e_in.sum() + s.e_in.sum() > 100 * _storage(params)


def test_position_force_channel_generates_energy_under_delay():
    """The same random signals through position-force generate energy (the metric can see activity)."""
    energy, *_ = _drive("position-force", {}, CHANNELS["25 ms"])
    assert energy.max() > 1e-3


def test_passivity_controller_only_dissipates():
    """Master PC: the force is the received one scaled by [0, 1] (a damper beta >= 0); slave PC: the
    commanded velocity scaled by [0, 1]; the energy they removed is >= 0 and they acted."""
    params = design("passivity", 0.05)
    energy, m, s, betas_ok, scales_ok = _drive("passivity", params, CHANNELS["25 ms, 5 % loss, jitter, duplicates"])
    assert betas_ok and scales_ok
    assert m.pc_ticks > 0 and s.pc_ticks > 0
    assert np.all(m.dissipated >= -ROUNDING_J) and np.all(s.dissipated >= -ROUNDING_J)


# ----------------------------------------------------------------------------- contact runs
@pytest.mark.parametrize("env", ["wall", "sample"])
def test_zero_delay_default_architecture_keeps_todays_contact(env):
    """Issue 20 must-show: zero delay, in process, the default architecture: felt stiffness within
    5 % of alpha_f alpha_p k_env and no limit cycle."""
    from haptic.experiments.contact import run_contact
    from haptic.tele.channel import round_trip

    r = run_contact("pd_sm", env, channel=round_trip(0.0))
    assert r["tele"]["architecture"] == DEFAULT_ARCHITECTURE
    assert abs(r["k_felt_n_per_m"] / r["k_ideal_n_per_m"] - 1.0) < 0.05
    assert r["limit_cycle_free"] and r["net_level_max"] == 0


@pytest.mark.parametrize("arch", ["wave", "passivity", "position-force"])
def test_contact_at_50_ms_channel_energy(arch):
    """The wall at 50 ms round trip: wave and passivity keep the channel passive (<= declared storage
    + rounding) and wave stays stable; position-force is beyond its stability limit and its channel
    generates energy (the metric sees it)."""
    from haptic.experiments.contact import run_contact
    from haptic.tele.channel import round_trip

    r = run_contact("pd_sm", "wall", architecture=arch, channel=round_trip(50.0))
    t = r["tele"]
    if arch == "position-force":
        assert t["channel_energy_generated_max_j"] > 0.01
        return
    assert t["channel_energy_generated_max_j"] <= _storage(t["arch_params"]) + ROUNDING_J
    if arch == "wave":
        assert r["limit_cycle_free"] and r["net_level_max"] == 0 and r["k_felt_n_per_m"] > 0
        # felt stiffness: the channel's spring b/T in series with the environment (within 20 %)
        b, T, k = t["arch_params"]["b"][0], 0.025, r["k_ideal_n_per_m"]
        assert r["k_felt_n_per_m"] == pytest.approx(k * (b / T) / (k + b / T), rel=0.2)
