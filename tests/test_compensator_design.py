"""Compensator design (issue 9): the pulses' measurement path, the gain rules, the chosen design."""

import pytest

from haptic.experiments.pulses import make_plant, run_pulse
from haptic.params import COMPENSATOR_PRESETS, PAPER_SIMULINK_COMPENSATOR


@pytest.mark.parametrize("amplitude_n, max_rel", [(0.1, 0.01), (0.01, 0.03)])
def test_paper_pulses_track_with_three_feedthrough_velocity_filters(amplitude_n, max_rel):
    # Paper settings (Gamma 0.5 N, T_f 1 ms, T_v 0.1 ms) on the 1-DOF smooth-friction model with the
    # three velocity filters of Sect. 4.2 in the feedthrough form (erratum 13).
    plant = make_plant("1dof", friction="smooth")
    cp = COMPENSATOR_PRESETS["paper_feedthrough"]
    assert cp is PAPER_SIMULINK_COMPENSATOR and cp.velocity_filter_stages == 3
    r = run_pulse(plant, amplitude_n, compensator=cp, keep_signals=False)
    assert r.tracking_error_rms_rel <= max_rel
    assert r.steady_velocity_m_per_s == pytest.approx(r.reference_velocity_m_per_s, rel=0.005)


def test_three_strictly_proper_velocity_filters_do_not_track():
    # The counter-example of erratum 13: the same law with one sample of delay per stage.
    plant = make_plant("1dof", friction="smooth")
    cp = COMPENSATOR_PRESETS["paper"].replace(velocity_filter_stages=3)
    r = run_pulse(plant, 0.1, compensator=cp, keep_signals=False)
    assert r.tracking_error_rms_rel > 0.2
