"""Table 1 machinery on short runs: bands logic, JSON layout, CLI, calibration and contact commands."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from haptic.cli import main
from haptic.experiments import table1
from haptic.experiments.table1 import CONFIGS, PAPER_TABLE1_N, evaluate_bands, spiral_trajectory


def _cfg(none, pd, sm):
    return {m: {"max": list(v) + [0.0] * 3, "motor_within_limits": True, "tracking_error_max_m": [0.001] * 3}
            for m, v in zip(CONFIGS, (none, pd, sm))}


def test_bands_hold_on_the_paper_numbers_and_fail_on_bad_ones():
    b = evaluate_bands(_cfg(*(PAPER_TABLE1_N[m] for m in CONFIGS)))
    assert all(v for k, v in b.items()), [k for k, v in b.items() if not v]
    bad = evaluate_bands(_cfg((10, 32, 14), (1.2, 1.9, 2.8), (0.07, 2.5, 0.09)))
    assert not bad["order_y"] and not bad["pdsm_le_0.2N_y"] and bad["order_x"]
    assert not evaluate_bands(_cfg((20, 32, 14), (1.2, 1.9, 2.8), (0.07, 0.14, 0.09)))["none_within_30pct_x"]


def test_bad_speed_and_gain_scales():
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError):
            spiral_trajectory(bad)
        with pytest.raises(ValueError):
            table1.default_compensator(bad)


def test_unreachable_spiral_is_an_error():
    from haptic.operator import SpiralPath

    with pytest.raises(ValueError, match="workspace"):
        SpiralPath(radius_start_m=0.3, radius_end_m=0.45).sample(4e-4)


SHORT = ["--spiral-turns", "1", "--spiral-radius-mm", "50", "100", "--spiral-advance-mm", "50", "--quiet"]


def _short_spec(**kw):
    # One fast spiral turn instead of four keeps the test short; the full table is `haptic table1`.
    return table1.HandPathSpec(turns=1.0, radius_start_m=0.05, radius_end_m=0.1, advance_m=0.05, **kw)


@pytest.fixture(scope="module")
def short_result():
    return table1.run_table1(path=_short_spec(), keep_logs=True)


def test_run_table1_layout_and_physics(short_result):
    r = short_result
    assert set(r["configs"]) == set(CONFIGS)
    for m in CONFIGS:
        c = r["configs"][m]
        assert set(table1.AXIS_NAMES) <= set(c)
        assert [c[ax] for ax in table1.AXIS_NAMES] == c["max"]
        assert all(np.isfinite(c["max"]))
        assert c["motor_within_limits"] and not c["motor_saturated"]
        assert len(c["chatter_felt_rms_n"]) == 6 and len(c["chatter_motor_rms_n"]) == 6
    assert "limit_cycle" in r["configs"]["pd_sm"] and "limit_cycle" not in r["configs"]["pd"]
    assert r["paper"]["none"] == {"x": 10.0, "y": 32.0, "z": 14.0}
    c = r["configs"]
    for i, ax in enumerate("xyz"):
        assert c["none"][ax] > c["pd"][ax]
        assert 4.0 <= c["none"][ax] / c["pd"][ax] <= 30.0  # PD divides by ~(1 + K_p)
        assert c["pd_sm"]["chatter_felt_rms_n"][i] <= 0.005
    assert c["pd_sm"]["x"] < 0.2 and c["pd_sm"]["z"] < 0.3
    assert set(r["bands"]) >= {"order_x", "pdsm_le_0.2N_y", "motor_within_limits"}
    assert set(r["targets"]) >= {"pdsm_felt_chatter_le_5mN_x", "pdsm_motor_chatter_le_0.5N_z", "pdsm_not_saturated"}
    assert "torque_order_roll" not in r["targets"]  # the grip does not turn on this path
    assert r["path"]["turns"] == 1.0 and "label" in r["path"]


def test_wrist_rotations_are_compensated():
    spec = table1.HandPathSpec(wrist_only=True, wrist_deg=30.0, wrist_freq_hz=1.0, wrist_duration_s=1.5)
    r = table1.run_table1(path=spec)
    c = r["configs"]
    for j, ax in enumerate(("roll", "pitch", "yaw")):
        assert c["none"][ax] > c["pd"][ax] > c["pd_sm"][ax] > 0.0, ax
        assert r["torques"]["pd_sm"][ax] == c["pd_sm"][ax]
        assert r["targets"][f"torque_order_{ax}"]
    assert r["bands"] == {} and "pdsm_felt_le_paper_x" not in r["targets"]  # the paper's X/Y/Z rows do not apply


def test_hand_path_spec_defaults_are_the_table1_spiral():
    from haptic.operator import SpiralPath

    a = table1.HandPathSpec().trajectory()
    b = SpiralPath().sample(4e-4)
    np.testing.assert_array_equal(a.pos, b.pos)
    assert table1.spiral_trajectory(1.5).n_steps == SpiralPath(frequency_hz=1.8).sample(4e-4).n_steps
    w = table1.HandPathSpec(wrist_deg=30.0).trajectory()
    assert abs(math.degrees(np.abs(w.pos[:, 3:]).max()) - 30.0) < 1.0
    np.testing.assert_allclose(w.pos[:, :3], b.pos[:, :3])


def test_fastest_frequency_at_250_mm_respects_the_acceleration_cap():
    f = table1.fastest_admitted_frequency_hz(0.25)
    cap = table1.DEFAULT_ENVELOPE.translation.max_acceleration_m_per_s2
    assert 0.6 <= f < 1.6
    assert np.abs(table1.HandPathSpec(radius_end_m=0.25, frequency_hz=f).trajectory().acc[:, :3]).max() <= cap
    over = table1.HandPathSpec(radius_end_m=0.25, frequency_hz=round(f + 0.1, 3)).trajectory()
    assert np.abs(over.acc[:, :3]).max() > cap


def test_design_for_every_compensator_choice():
    from haptic.design import default_design, legacy_design

    assert set(table1.COMPENSATOR_CHOICES) >= {"boundary", "dob", "legacy", "paper"}
    assert table1.design_for("boundary") == default_design()
    assert table1.design_for("legacy") == legacy_design()
    paper = table1.design_for("paper")
    assert {(c.variant, c.switching_gain_n, c.relay_filter_tau_s) for c in paper.compensator} == {("eqest", 0.5, 1e-3)}
    assert paper.pd == default_design().pd
    assert table1.design_for("relay").compensator[0].variant == "relay"
    with pytest.raises(ValueError, match="--compensator"):
        table1.design_for("nope")


def test_compare_reuses_one_none_and_pd_run():
    calls = []
    cmp = table1.run_compare(_short_spec(), names=("boundary", "paper"), on_progress=calls.append)
    assert calls == ["none", "pd", "boundary", "paper"]
    assert set(cmp["compensators"]) == {"boundary", "paper"}
    b = cmp["compensators"]["boundary"]
    assert b["error"] is None and len(b["chatter_motor_rms_n"]) == 6 and "limit_cycle" in b
    assert cmp["paper"] == {"x": 0.07, "y": 0.14, "z": 0.09}


def test_envelope_verdict():
    pd = {"max": [0.7, 2.1, 1.0, 0.003, 0.003, 0.003]}
    ok = {"max": [0.05, 0.05, 0.05, 0.0004, 0.0004, 0.0004], "motor_saturated": False, "limit_cycle": False}
    assert table1.envelope_verdict(pd, ok) == (True, [])
    bad = dict(ok, max=[0.25, 0.05, 0.05, 0.004, 0.0004, 0.0004], motor_saturated=True)
    passed, why = table1.envelope_verdict(pd, bad)
    assert not passed and any("0.2 N" in w for w in why) and "roll not below PD" in why and "saturated" in why
    # an axis PD does not load (both negligible) takes no part in "below PD"
    assert table1.envelope_verdict(dict(pd, max=[0.7, 2.1, 0.0, 0, 0, 0]), dict(ok, max=[0.05, 0.05, 0.0, 0, 0, 0]))[0]


def test_envelope_runs_and_lists_the_declared_paths():
    labels = [lab for lab, _ in table1.envelope_paths()]
    assert any("0.6 Hz" in s for s in labels) and any("1.6 Hz" in s for s in labels)
    assert any("250 mm" in s for s in labels) and any("freehand" in s for s in labels)
    assert any("wrist" in s and "alone" in s for s in labels) and any("spiral + wrist" in s for s in labels)
    env = table1.run_envelope(paths=(("short", _short_spec()),))
    (row,) = env["rows"]
    assert row["pass"], row["failed_because"]
    assert "translations" in env["envelope"] and env["all_pass"]


def test_cli_json_config_and_rerun(tmp_path, capsys):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["table1", *SHORT, "--wrist-deg", "20", "--json", str(a)]) == 0
    data = json.loads(a.read_text())
    assert set(data) >= {"configs", "p99", "paper", "bands", "targets", "config", "path"}
    assert set(data["configs"]["pd_sm"]) >= {"x", "y", "z", "roll", "pitch", "yaw", "chatter_felt_rms_n"}
    assert set(data["p99"]["none"]) == {"x", "y", "z"}
    assert all(isinstance(v, bool) for v in data["bands"].values())
    cfg = data["config"]
    assert cfg["command"] == "table1" and "versions" in cfg and "git_commit" in cfg
    assert cfg["params"]["spiral_turns"] == 1.0 and cfg["params"]["wrist_deg"] == 20.0
    assert main(["table1", "--config", str(a), "--quiet", "--json", str(b)]) == 0
    again = json.loads(b.read_text())
    assert again["config"]["params"] == cfg["params"]
    assert again["configs"] == data["configs"]


def test_cli_json_to_stdout_keeps_stdout_clean(capsys):
    assert main(["table1", *SHORT, "--json", "-"]) == 0
    cap = capsys.readouterr()
    data = json.loads(cap.out)
    assert "configs" in data and "PD with SM compensation" in cap.err


def test_cli_export(tmp_path, capsys):
    out = tmp_path / "ts"
    assert main(["table1", *SHORT, "--export", str(out)]) == 0
    for m in CONFIGS:
        z = np.load(out / f"{m}.npz")
        n = z["t_s"].shape[0]
        assert n > 1000
        for key in ("f_o", "f_act", "x_m", "x_d"):  # the haptic.loop.SIGNALS names
            assert z[key].shape == (n, 6)
        assert list(z["axis_names"]) == list(table1.AXIS_NAMES)
        header = (out / f"{m}.csv").read_text().splitlines()[0].split(",")
        assert header[0] == "t_s" and "f_o_x_N" in header and "x_m_yaw_rad" in header
        assert len(header) == 25
    np.testing.assert_allclose(np.diff(z["t_s"]), 4e-4)


@pytest.mark.parametrize("argv, option", [
    (["--spiral-freq-hz", "0"], "--spiral-freq-hz"),
    (["--spiral-freq-hz", "nan"], "--spiral-freq-hz"),
    (["--spiral-radius-mm", "50", "-1"], "--spiral-radius-mm"),
    (["--spiral-radius-mm", "50", "500"], "--spiral-radius-mm"),
    (["--spiral-turns", "0"], "--spiral-turns"),
    (["--spiral-axis", "0", "0", "0"], "--spiral-axis"),
    (["--spiral-axis", "1", "inf", "0"], "--spiral-axis"),
    (["--freehand-seed", "-3"], "--freehand-seed"),
    (["--wrist-deg", "75"], "--wrist-deg"),
    (["--wrist-freq-hz", "-1"], "--wrist-freq-hz"),
    (["--wrist-only"], "--wrist-only"),
    (["--wrist-only", "--wrist-deg", "30", "--freehand-seed", "1"], "--freehand-seed"),
    (["--wrist-duration-s", "0"], "--wrist-duration-s"),
    (["--speed-scale", "4", "--spiral-freq-hz", "1.5"], "--speed-scale"),
    (["--compensator", "magic"], "--compensator"),
    (["--kp", "-1"], "--kp"),
    (["--kp", "1", "2"], "--kp"),
    (["--kp", "nan"], "--kp"),
    (["--kp", "7", "--compare"], "--kp"),
    (["--kp", "7", "--compensator", "legacy"], "--kp"),
])
def test_cli_rejects_bad_path_options_before_any_work(argv, option, capsys, monkeypatch):
    monkeypatch.setattr(table1.cli, "run_table1", lambda **kw: pytest.fail("ran"))  # where the command looks it up
    assert main(["table1", *argv]) == 2
    err = capsys.readouterr().err
    assert option in err and err.count("\n") == 1


def test_cli_rejects_bad_output_paths(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(table1.cli, "run_table1", lambda **kw: pytest.fail("ran"))  # where the command looks it up
    f = tmp_path / "file"
    f.write_text("x")
    for opt, val in (("--plot-dir", f / "sub"), ("--export", f), ("--json", tmp_path / "no" / "x.json"),
                     ("--save", tmp_path)):
        assert main(["table1", opt, str(val)]) == 2
        err = capsys.readouterr().err
        assert opt in err and "Traceback" not in err


def test_help_describes_the_loop_and_the_path_options(capsys):
    try:
        main(["table1", "--help"])
    except SystemExit as exc:
        assert exc.code in (0, None)
    out = capsys.readouterr().out
    assert "haptic/loop.py" in out and "order" in out
    for opt in ("--spiral-freq-hz", "--spiral-radius-mm", "--spiral-turns", "--spiral-axis", "--freehand-seed",
                "--wrist-deg", "--export", "--compare", "--envelope", "--config", "--quiet"):
        assert opt in out


def test_plots_are_written(tmp_path, short_result):
    files = table1._plots(short_result, tmp_path / "plots")
    names = {f.name for f in files}
    assert {"fig24_trajectory_pd_sm.png", "fig25_force_none.png", "force_time_x.png", "force_time_z.png"} <= names
    assert len(files) == 3 * 2 + 3 and all(f.stat().st_size > 1000 for f in files)


def test_contact_rows_carry_chatter():
    from haptic.experiments.contact import run_contact

    r = run_contact("pd_sm", "wall")
    assert len(r["chatter_felt_rms_n"]) == 6 and len(r["chatter_motor_rms_n"]) == 6
    assert all(v >= 0 for v in r["chatter_felt_rms_n"] + r["chatter_motor_rms_n"])


def test_contact_command_short(capsys):
    from haptic.experiments.contact import contact_trajectory

    traj, ph = contact_trajectory(0, 0.3, 0.02, approach_s=1.0, palpate_s=0.2, hold_s=0.6, retract_s=0.2)
    assert ph["hold_end"] > ph["hold_start"]
    assert traj.pos[:, 0].max() == pytest.approx(0.33, abs=0.011)
    with pytest.raises(ValueError, match="workspace"):
        contact_trajectory(0, 0.3, 0.2)


@pytest.mark.parametrize("argv", [["table1", "--speed-scale", "0"], ["table1", "--gamma-scale", "nan"]])
def test_cli_rejects_bad_scales(argv, capsys):
    assert main(argv) == 2
    assert "error" in capsys.readouterr().err


def test_kp_override_reaches_the_pd_rows():
    """``--kp`` (evidence runs) changes K_p on X, Y, Z only; the rotations keep the rule."""
    kp = table1.kp_from_option([7.0])
    rule = table1.design_for().pd
    assert kp[:3] == (7.0, 7.0, 7.0) and kp[3:] == tuple(p.kp for p in rule[3:])
    d = table1.design_for(kp=table1.kp_from_option([11.5, 11.5, 7.0]))
    assert [p.kp for p in d.pd[:3]] == [11.5, 11.5, 7.0]
    assert table1.kp_from_option(None) is None
