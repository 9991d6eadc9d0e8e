"""Table 1 machinery on short runs: bands logic, JSON layout, CLI, calibration and contact commands."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from haptic.cli import main
from haptic.experiments import table1
from haptic.experiments.table1 import CONFIGS, PAPER_TABLE1_N, evaluate_bands, run_config, spiral_trajectory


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


@pytest.fixture(scope="module")
def short_result():
    # One fast spiral turn instead of four keeps the test short; the full table is `haptic table1`.
    from haptic.operator import SpiralPath

    short = SpiralPath(turns=1.0, radius_start_m=0.05, radius_end_m=0.1, advance_m=0.05, ramp_s=0.3)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(table1, "spiral_trajectory", lambda speed_scale=1.0, freehand_seed=None: short.sample(4e-4))
        return table1.run_table1()


def test_run_table1_layout_and_physics(short_result):
    r = short_result
    assert set(r["configs"]) == set(CONFIGS)
    for m in CONFIGS:
        assert set("xyz") <= set(r["configs"][m])
        assert all(np.isfinite(r["configs"][m]["max"]))
        assert r["configs"][m]["motor_within_limits"]
    assert r["paper"]["none"] == {"x": 10.0, "y": 32.0, "z": 14.0}
    c = r["configs"]
    for i, ax in enumerate("xyz"):
        assert c["none"][ax] > c["pd"][ax]
        assert 4.0 <= c["none"][ax] / c["pd"][ax] <= 30.0  # PD divides by ~(1 + K_p)
    assert c["pd_sm"]["x"] < 0.2 and c["pd_sm"]["z"] < 0.3
    assert set(r["bands"]) >= {"order_x", "pdsm_le_0.2N_y", "motor_within_limits"}


def test_cli_json_and_plots(tmp_path, monkeypatch, short_result):
    monkeypatch.setattr(table1, "run_table1", lambda **kw: dict(short_result, _logs=short_result.get("_logs", {})))
    out = tmp_path / "t1.json"
    assert main(["table1", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert set(data) >= {"configs", "p99", "paper", "bands"}
    assert set(data["configs"]["pd_sm"]) >= {"x", "y", "z"}
    assert set(data["p99"]["none"]) == {"x", "y", "z"}
    assert all(isinstance(v, bool) for v in data["bands"].values())


def test_plots_are_written(tmp_path):
    from haptic.operator import SpiralPath

    traj = SpiralPath(turns=0.5, radius_start_m=0.05, radius_end_m=0.05, advance_m=0.0, ramp_s=0.2).sample(4e-4)
    logs = {m: run_config(m, traj)[1] for m in ("none", "pd_sm")}
    files = table1._plots({"_logs": logs}, tmp_path)
    assert len(files) == 4 and all(f.stat().st_size > 1000 for f in files)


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
