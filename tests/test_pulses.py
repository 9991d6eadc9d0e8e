"""Square-pulse experiment (Figs. 10-23) on the paper's 1-DOF model: the issue's must-show list."""

import json

import pytest

from haptic.plant import OneDofPlant

from haptic.cli import main
from haptic.experiments.pulses import make_plant, run_pulse, run_pulse_suite
from haptic.params import PAPER_COMPENSATOR


@pytest.fixture(scope="module")
def runs_1dof():
    return run_pulse_suite(["1dof"], [0.1, 0.01], n_periods=2, keep_signals=False)


def _get(runs, amp, comp):
    return next(r for r in runs if r.amplitude_n == amp and (r.compensator != "none") == comp
                and r.control_period_s == 4e-4)


@pytest.mark.parametrize("amp", [0.1, 0.01])
def test_compensated_1dof_tracks_reference(runs_1dof, amp):
    r = _get(runs_1dof, amp, True)
    assert r.reference_velocity_m_per_s == pytest.approx(2.5 * amp, rel=0.01)
    assert abs(r.steady_velocity_m_per_s - r.reference_velocity_m_per_s) <= 0.05 * r.reference_velocity_m_per_s
    assert r.moved and 0.0 < r.sliding_fraction <= 1.0


@pytest.mark.parametrize("amp", [0.1, 0.01])
def test_uncompensated_1dof_does_not_follow(runs_1dof, amp):
    r = _get(runs_1dof, amp, False)
    assert r.steady_velocity_m_per_s < 0.05 * r.reference_velocity_m_per_s
    assert "below breakaway" in r.note


def test_f_sys_is_an_order_of_magnitude_above_f_in(runs_1dof):
    assert _get(runs_1dof, 0.01, True).f_sys_over_f_in >= 10.0


def test_faster_sampling_improves_the_small_pulse():
    slow = run_pulse(make_plant("1dof", friction="smooth", dt_s=4e-4), 0.001, compensator=PAPER_COMPENSATOR,
                     n_periods=2, keep_signals=False)
    fast = run_pulse(make_plant("1dof", friction="smooth", dt_s=1e-4), 0.001, compensator=PAPER_COMPENSATOR,
                     n_periods=2, keep_signals=False)
    assert fast.tracking_error_rms_rel < 0.5 * slow.tracking_error_rms_rel


def test_cli_writes_json_and_plots(tmp_path, capsys):
    out = tmp_path / "p.json"
    rc = main(["pulses", "--plant", "1dof", "--amplitudes", "0.1", "--periods", "2", "--compare-ts-s", "0",
               "--json", str(out), "--plot-dir", str(tmp_path / "plots")])
    assert rc == 0
    data = json.loads(out.read_text())
    keys = {"plant", "compensator", "amplitude_n", "steady_velocity_m_per_s", "reference_velocity_m_per_s",
            "tracking_error_rms_rel", "f_sys_peak_n", "sliding_fraction", "moved"}
    assert len(data["runs"]) == 2 and keys <= set(data["runs"][0])
    assert list((tmp_path / "plots").glob("*.png"))


@pytest.mark.parametrize(
    "argv, needle",
    [(["pulses", "--amplitudes", "nan"], "amplitudes"),
     (["pulses", "--plant", "1dof", "--gamma-n", "nan"], "switching_gain_n"),
     (["pulses", "--plant", "1dof", "--variant", "bangbang"], "bangbang"),
     (["pulses", "--plant", "1dof", "--relay-tau-s", "-1"], "relay_filter_tau_s")],
)
def test_cli_bad_input_is_a_clear_error(argv, needle, capsys):
    assert main(argv) == 2
    assert needle in capsys.readouterr().err


@pytest.fixture(scope="module")
def runs_mujoco():
    return run_pulse_suite(["mujoco"], [0.1, 0.01], n_periods=2, compare_dt_s=0, keep_signals=False)


@pytest.mark.parametrize("amp", [0.1, 0.01])
def test_mujoco_master_x_axis_tracks_with_compensation_and_sticks_without(runs_mujoco, amp):
    comp, bare = _get(runs_mujoco, amp, True), _get(runs_mujoco, amp, False)
    assert comp.plant == "mujoco-x" and comp.friction == "stiction"
    assert abs(comp.steady_velocity_m_per_s - comp.reference_velocity_m_per_s) <= 0.05 * comp.reference_velocity_m_per_s
    assert bare.steady_velocity_m_per_s < 0.05 * bare.reference_velocity_m_per_s and not bare.moved
    if amp == 0.01:
        assert comp.f_sys_over_f_in >= 10.0


def test_mujoco_master_with_the_paper_law_matches_the_1dof_model():
    # Cross-check of the MJCF X axis (mass, damping, friction, offset) against the paper's own model.
    one = run_pulse(make_plant("1dof", friction="smooth"), 0.1, compensator=PAPER_COMPENSATOR, n_periods=2,
                    keep_signals=False)
    mj = run_pulse(make_plant("mujoco", friction="smooth"), 0.1, compensator=PAPER_COMPENSATOR, n_periods=2,
                   keep_signals=False)
    assert mj.steady_velocity_m_per_s == pytest.approx(one.steady_velocity_m_per_s, rel=2e-3)
    assert mj.f_sys_steady_pos_n == pytest.approx(one.f_sys_steady_pos_n, abs=0.03)
    assert mj.f_sys_steady_neg_n == pytest.approx(one.f_sys_steady_neg_n, abs=0.03)


class _InterruptingPlant(OneDofPlant):
    """A 1-DOF plant whose user presses Ctrl-C after ``after`` steps."""

    def __init__(self, after):
        super().__init__()
        self.after, self.count, self.name = after, 0, "interrupted"

    def advance(self):
        self.count += 1
        if self.count > self.after:
            raise KeyboardInterrupt
        super().advance()


def test_ctrl_c_keeps_the_completed_part_of_a_run():
    r = run_pulse(_InterruptingPlant(7000), 0.1, compensator=PAPER_COMPENSATOR, n_periods=3)
    assert r.interrupted and len(r.signals["time_s"]) == 7000
    assert r.steady_velocity_m_per_s == pytest.approx(0.2488, rel=0.01)  # metrics of the part that ran


def test_save_writes_rrd_files(tmp_path, capsys):
    out = tmp_path / "pulses.rrd"
    assert main(["pulses", "--plant", "1dof", "--amplitudes", "0.1", "0.001", "--periods", "2",
                 "--save", str(out)]) == 0
    assert out.stat().st_size > 10_000
    assert (tmp_path / "pulses_Ts0.1ms.rrd").is_file()


def test_unreachable_device_is_a_one_line_error(capsys):
    assert main(["pulses", "--device", "udp://127.0.0.1:9", "--amplitudes", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "device error" in err and "Traceback" not in err
