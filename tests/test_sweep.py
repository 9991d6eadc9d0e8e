"""haptic sweep: spec parsing and validation, point ids, engines (process pool, local Ray), resume."""

from __future__ import annotations

import json

import pytest

from haptic import sweep
from haptic.cli import main

#: A short study: a 1 s spiral (1.2 turns at 1.2 Hz), PD+SM only, two hands x two friction levels.
SHORT = {
    "name": "short",
    "seed": 5,
    "runs": 2,
    "base": {"turns": 1.2, "radius_end_m": 0.08, "compare_pd": False},
    "grid": {"friction_scale": [0.8, 1.2]},
    "monte_carlo": {"hand_mass_scale": {"uniform": [0.8, 1.2]}},
    "maps": [{"kind": "line", "x": "friction_scale", "metric": "failure_rate"}],
}


def _spec(**changes):
    return sweep.parse_spec({**SHORT, **changes}, "test")


def test_points_are_reproducible_and_ids_stable():
    a, b = sweep.expand_points(_spec()), sweep.expand_points(_spec())
    assert len(a) == 4 and a == b
    assert [sweep.point_id(p) for p in a] == [sweep.point_id(p) for p in b]
    assert len({sweep.point_id(p) for p in a}) == 4
    # Common random numbers: each grid cell gets the same Monte Carlo samples.
    assert [p["hand_mass_scale"] for p in a[:2]] == [p["hand_mass_scale"] for p in a[2:]]
    other = sweep.expand_points(_spec(seed=6))
    assert other[0]["hand_mass_scale"] != a[0]["hand_mass_scale"]
    # Every parameter is in every point; None = the design's own value.
    assert set(a[0]) == set(sweep.PARAMETERS)
    assert a[0]["design"] == "default" and a[0]["relay_filter_tau_s"] is None and a[0]["kp"] is None
    paper = sweep.expand_points(_spec(base={**SHORT["base"], "design": "paper"}))[0]
    comp = sweep.build_params(paper).compensator
    assert {c.variant for c in comp} == {"eqest"} and {c.relay_filter_tau_s for c in comp} == {0.001}
    tf = sweep.expand_points(_spec(grid={"relay_filter_tau_s": [0.005]}))[0]
    assert {c.relay_filter_tau_s for c in sweep.build_params(tf).compensator} == {0.005}


def test_presets_parse_and_runs_override():
    names = sweep.preset_names()
    assert {"default-envelope", "gamma-tf-map", "friction-drift", "paper-vs-default"} <= set(names)
    for n in names:
        assert sweep.expand_points(sweep.preset_spec(n))
    assert len(sweep.expand_points(sweep.preset_spec("default-envelope").with_runs(16))) == 16
    with pytest.raises(ValueError, match="no \\[monte_carlo\\]"):
        sweep.preset_spec("gamma-tf-map").with_runs(3)


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"gird": {}}, "unknown key 'gird'"),
        ({"grid": {"gama_scale": [1.0]}}, "unknown parameter 'gama_scale'"),
        ({"grid": {"gamma_scale": [1.0, -2.0]}}, "'gamma_scale' = -2.0 must be >= 0"),
        ({"grid": {"design": ["default", "best"]}}, "'design' = 'best' is not one of"),
        ({"base": {"freehand": "yes"}}, "'freehand' = 'yes' must be true or false"),
        ({"monte_carlo": {"mass_scale": {"uniform": [1.2, 0.8]}}}, "low < high"),
        ({"monte_carlo": {"mass_scale": {"gauss": [1, 0.1]}}}, "unknown distribution 'gauss'"),
        ({"monte_carlo": {"path_seed": {"uniform": [0, 9]}}}, "'path_seed'"),
        ({"runs": 0}, "'runs' >= 1"),
        ({"grid": {"hand_mass_scale": [1.0]}}, "both"),
        ({"maps": [{"kind": "pie", "x": "mass_scale"}]}, "kind must be"),
        ({"maps": [{"kind": "line", "x": "mass_scale", "metric": "felt"}]}, "metric 'felt'"),
        ({"criterion": {"felt_max_n": -1}}, "felt_max_n must be a number > 0"),
        ({"base": {"turns": 0.2, "compare_pd": False}}, "ramp_s"),
    ],
)
def test_spec_validation_names_the_bad_key_or_value(changes, match):
    with pytest.raises(ValueError, match=match):
        _spec(**changes)


def test_spec_files(tmp_path):
    (tmp_path / "s.json").write_text(json.dumps(SHORT))
    assert sweep.load_spec(tmp_path / "s.json") == _spec()
    (tmp_path / "s.toml").write_text('name = "t"\n[grid]\nmass_scale = [0.9, 1.1]\n')
    assert len(sweep.expand_points(sweep.load_spec(tmp_path / "s.toml"))) == 2
    (tmp_path / "bad.toml").write_text("name = \n")
    with pytest.raises(ValueError, match="not valid TOML"):
        sweep.load_spec(tmp_path / "bad.toml")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        sweep.load_spec(tmp_path / "missing.toml")


def test_process_pool_study_then_resume_computes_nothing_twice(tmp_path):
    spec = _spec()
    out = tmp_path / "study"
    # "Killed" after 2 runs (max_runs stops exactly as a kill would: the journal holds 2 records).
    r1 = sweep.run_study(spec, out, workers=2, engine="process", quiet=True, max_runs=2, maps=False)
    assert r1["n_computed"] == 2 and not r1["complete"]
    first = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    assert len(first) == 2
    # A torn last line (a kill in the middle of a write) is cut, not kept.
    with (out / "runs.jsonl").open("a") as fh:
        fh.write('{"id": "torn')
    r2 = sweep.run_study(spec, out, workers=2, engine="process", quiet=True)
    assert r2["complete"] and r2["n_skipped"] == 2 and r2["n_computed"] == 2
    lines = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    ids = [r["id"] for r in lines]
    assert len(ids) == 4 == len(set(ids))  # nothing recomputed, nothing lost
    assert lines[:2] == first
    r3 = sweep.run_study(spec, out, workers=2, engine="process", quiet=True)
    assert r3["n_computed"] == 0 and r3["n_skipped"] == 4 and r3["runs_per_s"] is None
    # Outputs
    summary = json.loads((out / "summary.json").read_text())
    assert summary["versions"]["mujoco"] and summary["versions"]["numpy"]
    assert summary["statistics"]["all"]["n"] == 4 and "felt max" in summary["criterion"]
    assert (out / "runs.csv").read_text().count("\n") == 5
    assert (out / "maps").is_dir()
    rec = r2["runs"][0]
    assert set(rec) >= {"id", "params", "metrics", "error", "wall_s"}
    m = rec["metrics"]
    assert set(sweep.METRIC_NAMES) <= set(m)
    assert 0 < m["felt_max_n"] < 1.0 and m["ratio_max"] is None and isinstance(m["limit_cycle"], bool)


def test_paper_settings_limit_cycle_and_default_does_not():
    short = {"turns": 2.4, "compare_pd": False}
    base = sweep.expand_points(sweep.parse_spec({"name": "lc", "base": short}, "t"))[0]
    paper = sweep.expand_points(sweep.parse_spec({"name": "lc", "base": {**short, "design": "paper"}}, "t"))[0]
    rd, rp = sweep.run_point(base), sweep.run_point(paper)
    assert not rd["metrics"]["limit_cycle"], rd["metrics"]
    assert rp["metrics"]["limit_cycle"] and 2.0 < rp["metrics"]["limit_cycle_freq_hz"] < 50.0, rp["metrics"]
    assert sweep.Criterion().failed(rp) and not sweep.Criterion().failed(rd)


def test_local_ray_study(tmp_path):
    pytest.importorskip("ray")
    spec = _spec(runs=1)
    res = sweep.run_study(spec, tmp_path / "ray", workers=2, engine="ray", quiet=True, maps=False)
    assert res["engine"] == "ray" and res["complete"] and res["n_computed"] == 2
    assert len({r["pid"] for r in res["runs"]}) >= 1


def test_cli_json_and_errors(tmp_path, capsys):
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps({**SHORT, "runs": 1, "grid": {"friction_scale": [1.0]}}))
    f = tmp_path / "r.json"
    assert main(["sweep", "--spec", str(spec), "--workers", "1", "--engine", "serial", "--out",
                 str(tmp_path / "o"), "--json", str(f), "--quiet", "--no-maps"]) == 0
    doc = json.loads(f.read_text())
    assert len(doc["runs"]) == 1 and doc["wall_s"] > 0 and doc["runs_per_s"] > 0
    assert main(["sweep", "--preset", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "unknown study preset 'nope'" in capsys.readouterr().err
    assert main(["sweep", "--list-presets"]) == 0
    assert "paper-vs-default" in capsys.readouterr().out


def test_nominal_point_is_the_table1_run():
    """The sweep's own loop builder (perturbed MasterSim axes) at nominal values = table1.run_config
    (the sweep runs without the safety net, which never acts on the nominal run)."""
    from haptic.experiments.table1 import default_params, run_config

    point = sweep.expand_points(_spec(grid={}, monte_carlo={}, runs=0))[0]
    assert sweep.build_params(point) == default_params("pd_sm").replace(net=None)
    rec = sweep.run_point(point)
    met, _ = run_config("pd_sm", sweep.build_trajectory(point), default_params("pd_sm"))
    for i, a in enumerate("xyz"):
        assert rec["metrics"][f"felt_max_{a}_n"] == pytest.approx(met["max"][i], rel=1e-9, abs=1e-12)
        assert rec["metrics"][f"motor_peak_{a}_n"] == pytest.approx(met["motor_peak"][i], rel=1e-9, abs=1e-12)


def test_records_of_an_older_metrics_version_are_recomputed(tmp_path):
    spec = _spec(runs=1, grid={"friction_scale": [1.0]})
    (point,) = sweep.expand_points(spec)
    stale = {"id": sweep.point_id(point), "version": sweep.RECORD_VERSION - 1, "params": point, "metrics": {},
             "error": None}
    (tmp_path / "runs.jsonl").write_text(json.dumps(stale) + "\n")
    assert sweep.read_journal(tmp_path) == {}
    res = sweep.run_study(spec, tmp_path, workers=1, engine="serial", quiet=True, maps=False)
    assert res["n_computed"] == 1 and res["runs"][0]["version"] == sweep.RECORD_VERSION


def test_text_map_is_the_median_per_cell_with_failing_cells_marked():
    """The table ``haptic sweep`` prints for a heatmap (same cells as the PNG), on made-up records."""
    spec = sweep.parse_spec({
        "name": "map", "runs": 2,
        "grid": {"friction_scale": [0.5, 1.5], "path_frequency_hz": [0.6, 1.2]},
        "monte_carlo": {"hand_mass_scale": {"uniform": [0.9, 1.1]}},
        "maps": [{"kind": "heatmap", "x": "path_frequency_hz", "y": "friction_scale", "metric": "felt_max_n"}],
    }, "t")
    points = sweep.expand_points(spec)
    assert len(points) == 8
    records = []
    for i, p in enumerate(points):
        felt = 0.01 * p["path_frequency_hz"] * p["friction_scale"] + 1e-4 * (i % 2)
        if p["path_frequency_hz"] == 1.2 and p["friction_scale"] == 1.5 and i % 2:
            felt = 0.5  # one failing run in that cell
        records.append({"id": str(i), "params": p, "error": "",
                        "metrics": {"felt_max_n": felt, "motor_saturated": False, "limit_cycle": False}})
    lines = sweep.text_maps(spec, records)
    assert lines[0].startswith("felt_max_n (median per cell")
    assert lines[1].split()[-2:] == ["0.6", "1.2"]
    row_lo, row_hi = lines[2].split(), lines[3].split()
    assert row_lo[0] == "0.5" and row_hi[0] == "1.5"
    cell = [r["metrics"]["felt_max_n"] for r in records
            if r["params"]["path_frequency_hz"] == 1.2 and r["params"]["friction_scale"] == 1.5]
    assert row_hi[2] == f"{sorted(cell)[0] * 0.5 + sorted(cell)[1] * 0.5:7.3g}".strip() + "!"
    assert not row_lo[1].endswith("!") and not row_hi[1].endswith("!")


def test_batched_tasks_give_the_records_of_one_loop_per_point(tmp_path):
    """run_study with tasks of 2 points (haptic.batch) journals the metrics of tasks of 1."""
    spec = _spec(runs=1)
    one = sweep.run_study(spec, tmp_path / "one", workers=1, engine="serial", quiet=True, maps=False, batch_size=1)
    two = sweep.run_study(spec, tmp_path / "two", workers=1, engine="serial", quiet=True, maps=False, batch_size=2)
    assert one["complete"] and two["complete"] and len(one["runs"]) == len(two["runs"]) == 2

    def strip(rec):
        return rec["id"], {k: v for k, v in rec["metrics"].items() if k != "sim_wall_s"}

    assert [strip(r) for r in one["runs"]] == [strip(r) for r in two["runs"]]
    with pytest.raises(ValueError, match="batch_size"):
        sweep.run_study(spec, tmp_path / "bad", workers=1, engine="serial", quiet=True, batch_size=0)
