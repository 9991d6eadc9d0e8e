"""The tele link: channel model, message layout, and the zero-delay equivalence with the same-scene loop."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.teleop import DOWN_LEN, UP_LEN, PositionForce, block, new_down, new_up
from haptic.params import CONTROL_PERIOD_S
from haptic.tele.channel import Channel, ChannelParams, round_trip

DT = CONTROL_PERIOD_S


def _msg(k: int) -> np.ndarray:
    return np.array([float(k)])


def test_channel_constant_delay_rounds_up_to_the_next_poll():
    # 1 ms at 0.4 ms periods: due 2.5 periods after sending -> handed over at the 3rd poll
    ch = Channel(ChannelParams(delay_s=1e-3), DT)
    got = {}
    for k in range(20):
        ch.send(k, _msg(k))
        for m in ch.receive(k):
            got[int(m[0])] = k
    assert all(got[s] - s == 3 for s in got)
    assert ch.stats()["in_flight"] == 3


def test_channel_exact_multiple_of_the_period_is_not_a_period_late():
    # 2 ms = 5 periods exactly; float rounding of 2e-3 / 4e-4 must not add a sixth
    ch = Channel(ChannelParams(delay_s=2e-3), DT)
    arrivals = []
    for k in range(12):
        ch.send(k, _msg(k))
        arrivals += [(int(m[0]), k) for m in ch.receive(k)]
    assert arrivals and all(k - s == 5 for s, k in arrivals)


def test_channel_loss_rate_is_seeded_and_near_its_probability():
    def run(seed):
        ch = Channel(ChannelParams(loss=0.05, seed=seed), DT)
        for k in range(20000):
            ch.send(k, _msg(k))
            ch.receive(k)
        return ch.lost
    a, b = run(3), run(3)
    assert a == b  # same seed, same draws
    # binomial(20000, 0.05): sd 31; 6 sd either side
    assert abs(a - 1000) < 190


def test_channel_jitter_reorders_and_port_keeps_the_newest():
    ch = Channel(ChannelParams(delay_s=2e-3, jitter_s=4e-3, seed=1), DT)
    port = PositionForce.MasterPort(DT)
    order, taken = [], []
    for k in range(400):
        up = new_up(k)
        block(up, "f_rm")[:] = k
        ch.send(k, up)
        for m in ch.receive(k):
            order.append(int(m[0]))
            if port.receive(m):
                taken.append(int(m[0]))
    assert order != sorted(order)  # 4 ms of jitter at 0.4 ms periods reorders
    assert taken == sorted(taken) and len(set(taken)) == len(taken)
    assert port.force()[0] == taken[-1]


def test_channel_rejects_bad_parameters_naming_them():
    with pytest.raises(ValueError, match="loss"):
        ChannelParams(loss=1.5)
    with pytest.raises(ValueError, match="delay_s"):
        ChannelParams(delay_s=float("nan"))
    with pytest.raises(ValueError, match="delay_variation_s"):
        ChannelParams(delay_s=1e-3, delay_variation_s=2e-3)
    with pytest.raises(ValueError, match="round-trip"):
        round_trip(-1.0)


def test_message_layout():
    d, u = new_down(7), new_up(8)
    assert len(d) == DOWN_LEN and len(u) == UP_LEN and d[0] == 7 and u[0] == 8
    block(u, "f_rm")[:] = 1.0
    assert u[4:10].tolist() == [1.0] * 6
    with pytest.raises(KeyError, match="no block"):
        block(d, "f_rm")


@pytest.mark.parametrize("env", ["wall", "sample"])
def test_zero_delay_position_force_is_the_same_scene_loop(env):
    """Same machine, same run twice: the slave on its own scene behind an ideal channel gives the
    same-scene loop's figures bit for bit (the two slaves are decoupled in MuJoCo)."""
    from haptic.experiments.contact import run_contact

    a = run_contact("pd_sm", env)
    b = run_contact("pd_sm", env, architecture="position-force")
    for key in ("k_felt_n_per_m", "force_error_rms_n", "max_operator_force_n", "hold_force_p2p_n",
                "slave_tracking_rms_m"):
        assert a[key] == b[key], key
