"""The tick in three named phases (read / update / write) and the loop's parts swapped only through
``ControlLoop.reconfigure`` (issue 18): the phases called one by one are the tick, bit for bit; a
period out of order is refused, never a stale command replayed; a swap is validated and resets
nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from haptic.bilateral import BilateralLoop, default_params, force_law
from haptic.loop import ControlLoop, RunRecord
from haptic.rig import RIG_PRESETS

_Z = [0.0] * 6


class _StubMaster:
    """A master with no physics: valid unless ``valid`` is False; ``simulated`` as given."""

    dt_s = 4e-4

    def __init__(self, simulated: bool = True) -> None:
        self.simulated = simulated
        self.valid = True
        self.pos_l = self.vel_l = self.wrench_l = _Z
        self.advanced = 0

    def sense(self) -> bool:
        return self.valid

    def actuate(self, effort, grip) -> None:
        self.effort = effort

    def advance(self) -> None:
        self.advanced += 1

    def applied(self) -> list:
        return _Z

    def reset(self) -> None:
        self.advanced = 0


def _law():
    return force_law(default_params("pd_sm"), 4e-4)


def test_the_phases_called_one_by_one_are_the_tick_bit_for_bit():
    params = default_params("pd_sm").replace(rig=RIG_PRESETS["paper-rig"])
    a, b = BilateralLoop(params), BilateralLoop(params)
    n = 600
    rec_a = a.run(n)
    b.reset()
    b.record = rec_b = RunRecord.allocate(n, b.dt_s, b.axes)
    for _ in range(n):
        assert b.read()
        b.update()
        b.write()
    b.record = None
    assert a.k == b.k == n
    np.testing.assert_array_equal(rec_a.data, rec_b.data)


def test_a_period_out_of_order_is_refused_and_no_command_replayed():
    loop = ControlLoop(_StubMaster(), _law())
    loop.reset()
    with pytest.raises(RuntimeError, match="without read"):
        loop.write()
    loop.read()
    with pytest.raises(RuntimeError, match="without update"):
        loop.write()
    with pytest.raises(RuntimeError, match="inside a period"):
        loop.reconfigure(law=_law())
    loop.update()
    loop.write()
    with pytest.raises(RuntimeError, match="without read"):
        loop.write()  # the last command was consumed: a second write does not replay it
    assert loop.k == 1
    loop.reconfigure(law=_law())  # between ticks: fine


def test_an_invalid_sample_through_the_phases_publishes_nan():
    m = _StubMaster()
    loop = ControlLoop(m, _law())
    loop.reset()
    m.valid = False
    assert loop.read() is False
    loop.update()
    loop.write()
    assert loop.invalid_samples == 1 and m.advanced == 1 and loop.k == 1
    assert np.isnan(loop.signals.f_o).all() and (loop.signals.flags == 8.0).all()


def test_the_parts_are_read_only_and_reconfigure_swaps_them_between_ticks():
    loop = BilateralLoop(default_params("pd_sm"))
    for name in ("master", "law", "hand", "input_force", "slave", "rig"):
        with pytest.raises(AttributeError):
            setattr(loop, name, None)
    for _ in range(5):
        loop.tick()
    x0, k, old_law = list(loop.x0), loop.k, loop.law
    new_law = force_law(default_params("pd"), loop.dt_s)
    loop.reconfigure(law=new_law)
    assert loop.law is new_law and loop.k == k and loop.x0 == x0  # nothing reset
    assert loop.slave is not None and loop.hand is not None  # the parts not named are kept
    loop.tick()
    assert new_law is not old_law and loop.k == k + 1
    loop.reconfigure(slave=None)
    loop.tick()
    assert np.isnan(loop.signals.x_s).all()  # no slave from this tick on
    loop.reconfigure(master=loop.master)
    assert loop.sim is loop.master  # BilateralLoop: the sim follows the master


def test_reconfigure_validates_as_the_constructor_does():
    device = _StubMaster(simulated=False)
    loop = ControlLoop(device, _law())
    with pytest.raises(ValueError, match="device's own hand"):
        loop.reconfigure(hand=object())
    sim_loop = ControlLoop(_StubMaster(), _law(), hand=object())
    with pytest.raises(ValueError, match="device's own hand"):
        sim_loop.reconfigure(master=device)  # the hand stays: refused on a device
    sim_loop.reconfigure(master=device, hand=None)
    assert sim_loop.master is device and sim_loop.hand is None
    slow = _StubMaster()
    slow.dt_s = 1e-3
    with pytest.raises(ValueError, match="period"):
        loop.reconfigure(master=slow)
    with pytest.raises(ValueError, match="period"):
        loop.reconfigure(law=force_law(default_params("pd_sm"), 1e-3))
    with pytest.raises(ValueError, match="force law"):
        loop.reconfigure(law=None)
    assert math.isclose(loop.dt_s, 4e-4)
