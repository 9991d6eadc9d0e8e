"""``haptic sweep`` over the tele link: the ``tele-contact`` experiment and the ``tele-delay`` preset."""

from __future__ import annotations

import hashlib
import json

import pytest

from haptic.sweep.runner import run_batch, run_point
from haptic.sweep.spec import PARAMETERS, Criterion, _resolve, expand_points, parse_spec, point_id, preset_spec


def test_the_preset_spans_the_issues_grid():
    pts = expand_points(preset_spec("tele-delay"))
    assert len(pts) == 4 * 5 * 2 * 2
    assert {p["architecture"] for p in pts} == {"wave", "passivity", "position-position", "position-force"}
    assert sorted({p["round_trip_ms"] for p in pts}) == [0.0, 2.0, 10.0, 50.0, 200.0]
    assert {p["loss"] for p in pts} == {0.0, 0.05} and {p["environment"] for p in pts} == {"wall", "sample"}
    assert all(p["experiment"] == "tele-contact" for p in pts)


def test_a_spiral_point_keeps_the_id_it_had_before_the_tele_parameters():
    p = _resolve({"mass_scale": 1.1})
    old = {k: v for k, v in p.items() if k not in ("experiment", "architecture", "round_trip_ms", "loss",
                                                    "environment", "channel_seed")}
    text = json.dumps(old, sort_keys=True, separators=(",", ":"))
    assert point_id(p) == hashlib.sha256(text.encode()).hexdigest()[:16]
    assert point_id(_resolve({"experiment": "tele-contact"})) != point_id(_resolve({}))


def test_a_loss_beyond_one_is_refused_naming_it():
    with pytest.raises(ValueError, match="'loss'"):
        expand_points(parse_spec({"name": "x", "base": {"experiment": "tele-contact", "loss": 1.5}}))


def test_the_criterion_judges_what_a_point_has():
    crit = Criterion(felt_max_n=1000.0, saturation=False, limit_cycle=False, stable=True, passive=True)
    tele = {"metrics": {**dict.fromkeys(("felt_max_n", "motor_saturated", "limit_cycle")), "stable": True,
                        "passive": True}}
    assert not crit.failed(tele)
    assert crit.failed({"metrics": {**tele["metrics"], "stable": False}})
    assert crit.failed({"metrics": {**tele["metrics"], "passive": False}})
    # a spiral record (no tele metrics) under the default criterion is judged as before
    spiral = {"metrics": {"felt_max_n": 0.05, "motor_saturated": False, "limit_cycle": False,
                          "stable": None, "passive": None}}
    assert not Criterion().failed(spiral) and not crit.failed(spiral)


def test_a_tele_point_runs_the_tele_study_run_beside_a_spiral_point():
    """One batch holding a spiral point and a tele-contact point: each gets its own experiment's
    metrics, in order. The tele point is the default architecture at zero delay on the wall, whose
    felt stiffness the issue asks within 5 % of alpha_f alpha_p k_env (1000 N/m)."""
    spiral = _resolve({"compare_pd": False, "turns": 1.0})
    tele = _resolve({"experiment": "tele-contact", "compare_pd": False})
    recs = run_batch([spiral, tele])
    assert [r["params"]["experiment"] for r in recs] == ["spiral", "tele-contact"]
    assert all(r["error"] is None for r in recs), [r["error"] for r in recs]
    s, t = recs[0]["metrics"], recs[1]["metrics"]
    assert s["felt_max_n"] > 0 and s["k_ratio"] is None
    assert t["felt_max_n"] is None and abs(t["k_ratio"] - 1.0) < 0.05
    assert t["stable"] is True and t["passive"] is True and t["energy_generated_max_j"] <= 1e-9
    assert PARAMETERS["architecture"].default == tele["architecture"] == "wave"
    assert run_point(tele)["metrics"]["k_ratio"] == t["k_ratio"]  # the same run, same machine
