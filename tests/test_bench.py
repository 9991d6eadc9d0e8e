"""haptic bench reports the figures the issue names (values are printed, not asserted: timing is noisy)."""

import json

import pytest

from haptic.cli import main


def test_bench_json_has_the_keys(tmp_path):
    out = tmp_path / "b.json"
    assert main(["bench", "--steps", "300", "--rounds", "1", "--no-table1", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for key in ("physics_us_per_step", "controller_us_per_step", "loop_us_per_step", "loop_over_physics",
                "realtime_factor", "loop_recording_over_physics", "bilateral_us_per_step", "bilateral_over_physics"):
        assert data[key] > 0, key
    assert data["n_steps"] == 300


def test_bench_rejects_bad_arguments(capsys):
    assert main(["bench", "--steps", "5"]) == 2
    assert "--steps" in capsys.readouterr().err


def test_bench_batch_and_pacing_floor_keys(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert main(["bench", "--batch", "2", "--only-batch", "--threads", "2", "--steps", "300", "--rounds", "1",
                 "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for key in ("batch_us_per_env_step", "batch_physics_us_per_env_step", "batch_over_physics",
                "batch_threads_us_per_env_step", "batch_threads_over_physics", "batch_threads_speedup"):
        assert data[key] > 0, key
    assert data["batch_envs"] == 2 and data["batch_threads"] == 2 and "loop_over_physics" not in data
    from haptic import mj_native

    assert data["batch_native_physics"] is mj_native.available
    # every compiled block's first call is reported (compiled or loaded), none hidden in a figure
    fc = data["kernels_first_call"]
    assert {"limit_rows", "hand_rows", "actuate_rows", "stribeck_rows"} <= set(fc), fc
    assert ("physics_chunk" in fc) is mj_native.available
    assert data["kernels_first_call_s"] == pytest.approx(sum(v["s"] for v in fc.values()))
    printed = capsys.readouterr().out
    assert "compiled blocks:" in printed and "per env step" in printed
    if mj_native.available:  # the bindings' path timed in the same round, for comparison
        assert data["batch_bindings_us_per_env_step"] > 0 and data["batch_bindings_over_physics"] > 0
    assert main(["bench", "--pacing-floor", "0.2", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["pacing_floor_ticks"] >= 400 and 0.0 <= data["pacing_floor_miss_fraction"] <= 1.0
    assert "empty tick" in capsys.readouterr().out
    for argv, what in ((["--only-batch"], "--only-batch"), (["--batch", "-1"], "--batch"),
                       (["--batch", "2", "--threads", "0"], "--threads"), (["--pacing-floor", "0"], "--pacing-floor")):
        assert main(["bench", *argv]) == 2
        assert what in capsys.readouterr().err
