"""haptic bench reports the figures the issue names (values are printed, not asserted: timing is noisy)."""

import json

from haptic.cli import main


def test_bench_json_has_the_keys(tmp_path):
    out = tmp_path / "b.json"
    assert main(["bench", "--steps", "300", "--rounds", "1", "--no-table1", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for key in ("physics_us_per_step", "controller_us_per_step", "loop_us_per_step", "loop_over_physics",
                "realtime_factor", "bilateral_us_per_step", "bilateral_over_physics"):
        assert data[key] > 0, key
    assert data["n_steps"] == 300


def test_bench_rejects_bad_arguments(capsys):
    assert main(["bench", "--steps", "5"]) == 2
    assert "--steps" in capsys.readouterr().err
