"""What a user gets from the commands (issue 12): JSON on stdout, config records that rerun, exports, help.

Not covered here: ``table1``, ``bench`` and ``sweep`` (their own tests).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from haptic.cli import build_parser, main

ROOT = Path(__file__).resolve().parent.parent
VOLATILE = {"wall_s"}  # the only field of a run that may differ between two identical runs


def _numbers(runs: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in VOLATILE} for r in runs]


@pytest.fixture(scope="module")
def pulses_record(tmp_path_factory) -> dict:
    """The issue's pipe: ``haptic pulses --plant 1dof --amplitudes 0.1 --json -`` as a real process."""
    cwd = tmp_path_factory.mktemp("pipe")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    r = subprocess.run([sys.executable, "-m", "haptic", "pulses", "--plant", "1dof", "--amplitudes", "0.1",
                        "--json", "-"], cwd=cwd, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rec = json.loads(r.stdout)  # stdout is the JSON document alone
    assert "v_ss m/s" in r.stderr  # the table went to stderr
    assert not (cwd / "-").exists()  # no file named '-'
    return rec


def test_json_dash_is_stdout_and_the_record_has_a_config(pulses_record):
    cfg = pulses_record["config"]
    assert cfg["command"] == "pulses"
    assert cfg["params"]["plant"] == "1dof" and cfg["params"]["amplitudes"] == [0.1]
    assert {"python", "numpy", "mujoco"} <= set(cfg["versions"])
    assert "git_commit" in cfg
    res = cfg["resolved"]["1dof"]
    assert res["friction"] == "smooth" and res["compensator"]["switching_gain_n"] > 0
    assert res["control_period_s"] == pytest.approx(4e-4) and res["physics_dt_s"] > 0
    assert len(pulses_record["runs"]) == 2


def test_config_reruns_a_pulses_record_to_the_same_numbers(pulses_record, tmp_path, capsys):
    rec = tmp_path / "run.json"
    rec.write_text(json.dumps(pulses_record))
    out = tmp_path / "again.json"
    assert main(["pulses", "--config", str(rec), "--json", str(out), "--quiet"]) == 0
    again = json.loads(out.read_text())
    assert again["config"]["params"] == pulses_record["config"]["params"]
    assert _numbers(again["runs"]) == _numbers(pulses_record["runs"])
    # The command line wins over the record: another amplitude gives other numbers.
    assert main(["pulses", "--config", str(rec), "--amplitudes", "0.01", "--json", str(out), "--quiet"]) == 0
    other = json.loads(out.read_text())
    assert other["config"]["params"]["amplitudes"] == [0.01]
    assert other["runs"][1]["steady_velocity_m_per_s"] != pulses_record["runs"][1]["steady_velocity_m_per_s"]


def test_contact_json_config_rerun_and_export(tmp_path, capsys):
    first, again = tmp_path / "c.json", tmp_path / "c2.json"
    exp = tmp_path / "exp"
    assert main(["contact", "--mode", "pd", "--env", "wall", "--json", str(first), "--export", str(exp)]) == 0
    out = capsys.readouterr().out
    assert "none: no controller" in out  # the legend says what the rows mean
    rec = json.loads(first.read_text())
    assert rec["config"]["command"] == "contact" and rec["config"]["params"]["mode"] == "pd"
    assert main(["contact", "--config", str(first), "--json", str(again), "--quiet"]) == 0
    assert json.loads(again.read_text())["rows"] == rec["rows"]
    data = np.load(exp / "contact_wall_pd.npz")
    csv = (exp / "contact_wall_pd.csv").read_text().splitlines()
    assert csv[0].startswith("time_s,x_m_m,x_s_m,f_o_n")  # haptic.loop.SIGNALS names, then the unit
    assert len(csv) - 1 == len(data["time_s"]) == data["x_m"].shape[0] > 1000


def test_pulses_export_progress_and_quiet(tmp_path, capsys):
    exp = tmp_path / "exp"
    argv = ["pulses", "--plant", "1dof", "--amplitudes", "0.1", "--periods", "2", "--compare-ts-s", "0"]
    assert main(argv + ["--export", str(exp)]) == 0
    err = capsys.readouterr().err
    assert "haptic pulses: runs: 2/2" in err  # progress on stderr
    files = sorted(p.name for p in exp.iterdir())
    assert files == ["pulses_1dof-x_0p1N_eqest_Ts0p4ms.csv", "pulses_1dof-x_0p1N_eqest_Ts0p4ms.npz",
                     "pulses_1dof-x_0p1N_none_Ts0p4ms.csv", "pulses_1dof-x_0p1N_none_Ts0p4ms.npz"]
    d = np.load(exp / "pulses_1dof-x_0p1N_eqest_Ts0p4ms.npz")
    rows = (exp / "pulses_1dof-x_0p1N_eqest_Ts0p4ms.csv").read_text().splitlines()
    assert rows[0].split(",")[:2] == ["time_s", "velocity_m_per_s"] and "f_comp_n" in rows[0]
    assert len(rows) - 1 == len(d["time_s"]) == 10000  # 2 periods of 2 s at 0.4 ms
    assert json.loads(str(d["metrics_json"]))["compensator"] != "none"
    assert main(argv + ["--quiet"]) == 0
    assert "runs:" not in capsys.readouterr().err


def test_analyze_and_run_json_to_stdout(capsys):
    assert main(["analyze", "--json", "-"]) == 0
    cap = capsys.readouterr()
    rec = json.loads(cap.out)
    assert rec["config"]["command"] == "analyze" and rec["envelopes"] and "Gamma_min" in cap.err
    assert main(["run", "--duration-s", "0.2", "--json", "-"]) == 0
    cap = capsys.readouterr()
    rec = json.loads(cap.out)
    assert rec["config"]["params"]["duration_s"] == 0.2 and "steady velocity" in cap.err


def test_bilateral_says_the_state_the_record_holds(capsys):
    assert main(["bilateral", "--duration-s", "0.2", "--json", "-"]) == 0
    cap = capsys.readouterr()
    rec = json.loads(cap.out)
    assert rec["device"]["state"] == "disabled" and rec["metrics"]["device_state"] == "enabled"
    assert "enabled through the last tick, then disabled by haptic on exit" in cap.err
    assert "device state at the end of the run enabled" not in cap.err


def test_pulses_table_keeps_notes_whole_and_columns_under_a_device_url():
    from haptic.experiments.pulses import PulseRun, format_table

    note = "degraded: limit-cycle chatter 1.23 mm/s RMS vs signal 2.50 mm/s at a reversal of the pulse train"
    base = dict(friction="stiction", compensator="robust", amplitude_n=0.1, control_period_s=4e-4,
                steady_velocity_m_per_s=0.25, reference_velocity_m_per_s=0.25, ideal_velocity_m_per_s=0.25,
                tracking_error_rms_rel=0.2, chatter_rms_m_per_s=1e-3, f_sys_peak_n=1.0, f_sys_hf_rms_n=0.01,
                f_sys_steady_pos_n=0.5,
                f_sys_steady_neg_n=-0.5, f_sys_over_f_in=5.0, sliding_fraction=0.9, moved=True, follows=True,
                travel_m=0.1, wall_s=1.0)
    runs = [PulseRun(plant="udp://127.0.0.1:7700?ttl_ms=200", note=note, **base),
            PulseRun(plant="1dof-x", note="", **base)]
    lines = format_table(runs).splitlines()
    col = lines[0].index("friction")
    assert lines[2][col:col + 8] == "stiction" and lines[3][col:col + 8] == "stiction"
    text = " ".join(ln.strip() for ln in lines[4:])
    assert text == f"[1] {note}" and lines[2].rstrip().endswith("[1]")


def test_calibration_goes_to_the_user_config_never_into_the_package(tmp_path, monkeypatch):
    import haptic
    from haptic.design import calibrated_mass_offsets
    from haptic.experiments.calibrate import _write_target, write_calibration

    pkg = Path(haptic.__file__).parent / "calibration_data.py"
    before = pkg.read_bytes()
    packaged = calibrated_mass_offsets()
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("HAPTIC_CALIBRATION", raising=False)
    assert calibrated_mass_offsets() == packaged  # no user file yet
    args = build_parser().parse_args(["calibrate", "--write"])
    target = _write_target(args)
    assert target == tmp_path / "xdg" / "haptic" / "calibration.json"
    target.parent.mkdir(parents=True)
    res = {"mass_offsets_kg": [0.0, -0.1, 0.02, 0.0, 0.0, 0.0]}
    write_calibration(res, target)
    assert calibrated_mass_offsets() == (0.0, -0.1, 0.02, 0.0, 0.0, 0.0)
    named = tmp_path / "mine.json"
    write_calibration({"mass_offsets_kg": [0.0, 0.3, 0.0, 0.0, 0.0, 0.0]}, named)
    monkeypatch.setenv("HAPTIC_CALIBRATION", str(named))
    assert calibrated_mass_offsets()[1] == 0.3
    monkeypatch.setenv("HAPTIC_CALIBRATION", str(tmp_path / "missing.json"))
    with pytest.raises(ValueError, match="missing.json"):
        calibrated_mass_offsets()
    assert pkg.read_bytes() == before
    assert _write_target(build_parser().parse_args(["calibrate", "--write", str(named)])) == named


MY_COMMANDS = ["pulses", "analyze", "calibrate", "contact", "bilateral", "device-emulator", "run", "serve"]


@pytest.mark.parametrize("command", MY_COMMANDS)
def test_help_has_no_rest_markup_documents_every_option_and_shows_defaults(command, capsys):
    assert main([command, "--help"]) == 0
    text = capsys.readouterr().out
    assert "``" not in text and "(registered from" not in text
    for action in build_parser().subcommands[command]._actions:
        if action.option_strings and action.dest != "help":
            assert action.help, f"{command} {action.option_strings[0]} has no help"
            if action.default not in (None, False) and action.option_strings:
                opt = action.option_strings[0]
                m = re.search(rf"\n  {re.escape(opt)}\b.*?(?=\n  -|\Z)", text, re.S)
                assert m and "default" in m.group(0), f"{command} {opt}: default not shown"


def test_device_emulator_and_run_have_their_own_descriptions(capsys):
    main(["device-emulator", "--help"])
    emu = capsys.readouterr().out
    main(["run", "--help"])
    run = capsys.readouterr().out
    assert "Serve the MuJoCo master over UDP" in emu and "Serve the MuJoCo master over UDP" not in run
    assert "Drive a device with the paper's loop" in run


def test_run_config_keeps_an_infinite_spin(tmp_path, capsys):
    """``--spin-ms all`` is inf, which JSON cannot hold: the record keeps "inf" and reruns it."""
    rec = tmp_path / "run.json"
    assert main(["run", "--realtime", "--duration-s", "0.05", "--json", str(rec)]) == 0
    data = json.loads(rec.read_text())
    assert data["config"]["params"]["spin_ms"] == "inf" and data["loop"]["spin_whole_wait"] is True
    capsys.readouterr()
    assert main(["run", "--config", str(rec)]) == 0
    assert "spinning the whole wait" in capsys.readouterr().out


# ----------------------------------------------------------------------------- issue 19: a new user's first day
def test_sweep_json_dash_is_standard_output_as_a_real_process(tmp_path):
    """``haptic sweep ... --json -`` through ``python -m haptic``: the document on stdout (it went to stderr)."""
    env = {**os.environ, "MPLBACKEND": "Agg", "RAY_USAGE_STATS_ENABLED": "0"}
    r = subprocess.run([sys.executable, "-m", "haptic", "sweep", "--preset", "default-envelope", "--runs", "2",
                        "--engine", "process", "--workers", "1", "--no-maps", "--out", str(tmp_path / "s"),
                        "--json", "-"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["study"] == "default-envelope" and doc["n_finished"] == 2
    assert "runs are counted when their whole task finishes" in r.stderr  # what the bar counts, said once


def test_bench_reports_progress_on_stderr_and_quiet_silences_it(tmp_path, capsys):
    argv = ["bench", "--steps", "300", "--rounds", "1", "--no-table1", "--no-bilateral", "--json", "-"]
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert "haptic bench: round 1/1:" in cap.err and json.loads(cap.out)["n_steps"] == 300
    assert main(argv + ["--quiet"]) == 0
    cap = capsys.readouterr()
    assert "haptic bench:" not in cap.err and json.loads(cap.out)["rounds"] == 1


def test_a_pulse_above_breakaway_is_not_called_below_it():
    """5 N on the MuJoCo X axis breaks away and hits the end of travel: the note says what was measured."""
    from haptic.experiments.pulses import _annotate, run_pulse_suite
    from haptic.params import X_AXIS_IDENTIFIED

    runs = run_pulse_suite(["mujoco"], [5.0], compare_dt_s=0.0, keep_signals=False)
    none = next(r for r in runs if r.compensator == "none")
    assert none.moved and 5.0 > X_AXIS_IDENTIFIED.breakaway_n
    assert "below breakaway" not in none.note
    if none.note:  # it does not follow the reference: the note names the measured travel, not friction
        assert "above breakaway" in none.note and f"{none.travel_m * 1e3:.0f} mm" in none.note
    weak = next(r for r in run_pulse_suite(["1dof"], [0.001], compare_dt_s=0.0, keep_signals=False)
                if r.compensator == "none")
    _annotate([weak])
    assert "below breakaway" in weak.note  # the true case keeps its note


def test_pulses_help_lists_every_variant_and_each_runs(capsys):
    from controllers import COMPENSATOR_VARIANTS

    assert main(["pulses", "--help"]) == 0
    text = re.sub(r"\s+", " ", capsys.readouterr().out)
    for v in COMPENSATOR_VARIANTS:
        assert v in text.split("--variant", 1)[1]
    assert "PULSE_PLANT_DEFAULTS" not in text and "paper_feedthrough on 1dof" in text
    for v in ("dob", "adaptive"):  # these two needed parameters no option sets
        assert main(["pulses", "--plant", "1dof", "--amplitudes", "0.1", "--periods", "2", "--compare-ts-s", "0",
                     "--variant", v, "--quiet"]) == 0, capsys.readouterr().err
        assert f" {v} " in capsys.readouterr().out


def test_sweep_help_shows_the_runs_and_seed_defaults(capsys):
    assert main(["sweep", "--help"]) == 0
    text = re.sub(r"\s+", " ", capsys.readouterr().out).replace("default- envelope", "default-envelope")
    from haptic.sweep import preset_spec

    d = preset_spec("default-envelope")
    assert f"default-envelope: {d.runs})" in text and f"default-envelope: {d.seed})" in text


def test_a_record_without_a_git_checkout_says_why(monkeypatch):
    from haptic import cliutil

    monkeypatch.setattr(cliutil, "git_commit", lambda: None)  # as after pip install .
    rec = cliutil.run_config_record("pulses", {})
    assert rec["git_commit"] is None and "not a git checkout" in rec["git_commit_note"]
    monkeypatch.setattr(cliutil, "git_commit", lambda: "abc123")
    assert "git_commit_note" not in cliutil.run_config_record("pulses", {})


def test_pulses_save_announces_the_second_file(tmp_path, capsys):
    rrd = tmp_path / "run.rrd"
    assert main(["pulses", "--plant", "1dof", "--amplitudes", "0.005", "--periods", "2", "--save", str(rrd)]) == 0
    err = capsys.readouterr().err
    side = tmp_path / "run_Ts0.1ms.rrd"
    first = err.splitlines()[0]
    assert str(rrd) in first and str(side) in first  # said before the runs, not found afterwards
    assert rrd.is_file() and side.is_file()


def test_ctrl_c_in_table1_keeps_the_completed_numbers_in_the_json(tmp_path, monkeypatch, capsys):
    """Ctrl-C during PD+SM: the .rrd had the finished configurations, the JSON had nothing (issue 19)."""
    from haptic.experiments import table1

    real = table1.run_config

    def run_config(mode, *a, **kw):
        if mode == "pd_sm":
            raise KeyboardInterrupt  # as a Ctrl-C inside the third configuration's run
        return real(mode, *a, **kw)

    monkeypatch.setattr(table1.run, "run_config", run_config)  # where run_table1 looks it up
    out, rrd = tmp_path / "t.json", tmp_path / "t.rrd"
    assert main(["table1", "--json", str(out), "--save", str(rrd), "--quiet"]) == 130
    err = capsys.readouterr().err
    rec = json.loads(out.read_text())
    assert rec["interrupted"] is True and sorted(rec["configs"]) == ["none", "pd"]
    assert rec["config"]["command"] == "table1" and rec["bands"] == {}  # no verdict on an incomplete table
    assert rrd.is_file() and str(out) in err


def test_ctrl_c_in_bilateral_still_writes_what_ran(tmp_path, monkeypatch, capsys):
    """Ctrl-C in ``haptic bilateral --save/--json``: the ticks that ran are reported and written (were lost)."""
    from haptic.experiments import bilateral_device

    real = bilateral_device.device_loop

    def device_loop(dev, params):
        loop = real(dev, params)
        inner = loop.tick

        def tick():
            if loop.k == 500:
                raise KeyboardInterrupt
            return inner()

        loop.tick = tick
        return loop

    monkeypatch.setattr(bilateral_device, "device_loop", device_loop)
    out, rrd = tmp_path / "b.json", tmp_path / "b.rrd"
    assert main(["bilateral", "--duration-s", "2", "--json", str(out), "--save", str(rrd), "--quiet"]) == 130
    rec = json.loads(out.read_text())
    assert rec["interrupted"] is True and rec["metrics"]["n_ticks"] == 500
    assert rrd.is_file() and rrd.stat().st_size > 0
    assert "interrupted after 500 ticks" in capsys.readouterr().err


# ----------------------------------------------------------------------------- README blocks against the commands
#: A README block preceded by ``<!-- checked: haptic ARGS -->`` is what ``haptic ARGS`` prints: its lines
#: appear in that order in the command's standard output (a block may leave lines out).
CHECKED_BLOCK = re.compile(r"<!-- checked: haptic (?P<argv>[^>]*?) -->\s*```[a-z]*\n(?P<body>.*?)```", re.S)
NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def _same_line(readme: str, printed: str) -> bool:
    """Same words; numbers equal within 2 % or 3 units of the README's last printed digit.

    The tolerance is for another CPU's floating point (libm, SIMD) in chattering sliding-mode runs,
    which moves a last digit (issue 18 measured 4e-5 relative on k_felt between two x86-64 CPUs,
    far inside 2 %); a changed column, note or number (0.099 -> 0.103, hold p-p 0.007 -> 0.031) is
    a drift.
    """
    if NUMBER.sub("#", readme).split() != NUMBER.sub("#", printed).split():
        return False
    for a, b in zip(NUMBER.findall(readme), NUMBER.findall(printed)):
        ulp = 10.0 ** -len(a.split(".")[1].split("e")[0]) if "." in a else 1.0
        if abs(float(a) - float(b)) > max(0.02 * abs(float(a)), 3 * ulp):
            return False
    return True


def _readme_blocks() -> list[tuple[str, str]]:
    return [(m["argv"], m["body"]) for m in CHECKED_BLOCK.finditer((ROOT / "README.md").read_text())]


def test_readme_has_checked_blocks():
    assert {argv.split()[0] for argv, _ in _readme_blocks()} >= {"pulses", "table1", "contact"}


@pytest.mark.parametrize("argv, body", _readme_blocks(), ids=[a for a, _ in _readme_blocks()])
def test_readme_block_is_what_the_command_prints(argv, body, capsys):
    assert main(argv.split() + ["--quiet"]) == 0
    printed = capsys.readouterr().out.splitlines()
    i = 0
    for line in body.rstrip("\n").splitlines():
        while i < len(printed) and not _same_line(line, printed[i]):
            i += 1
        assert i < len(printed), (f"README block of 'haptic {argv}' drifted from what it prints: no line like\n"
                                  f"{line}\nin order in\n" + "\n".join(printed))
        i += 1


# ----------------------------------------------------------------------------- pictures (issue 19)
def _saved_figures(monkeypatch) -> list:
    """Figures as they are saved (the commands close them after ``savefig``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.figure

    figs: list = []
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda self, *a, **k: figs.append(self))
    return figs


def _luminance(rgb) -> float:
    r, g, b = rgb[:3]
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


def test_sweep_heatmap_labels_are_readable(tmp_path, monkeypatch):
    """Cell values contrast with their cell, axes name quantity and unit, 147 is 147."""
    from matplotlib.colors import to_rgb

    from haptic import sweep

    figs = _saved_figures(monkeypatch)
    spec = sweep.preset_spec("paper-vs-default")
    rows = [{"path_frequency_hz": f, "friction_scale": k, "design": d, "felt_max_n": v, "ratio_max": 0.1,
             "failed": v > 0.2}
            for d, base in (("default", 0.02), ("paper", 3.0)) for f in (0.6, 1.2, 2.4) for k in (0.7, 1.0)
            for v in (147.3 if f == 2.4 else base * (1 + f),)]
    sweep._maps(tmp_path, spec, rows)
    heat = figs[0]
    axes = [ax for ax in heat.axes if ax.images]
    assert axes and {ax.get_xlabel() for ax in axes} == {"spiral frequency [Hz]"}
    assert {ax.get_ylabel() for ax in axes} == {"friction (x nominal)"}
    texts = [t for ax in axes for t in ax.texts]
    assert any(t.get_text() == "147!" for t in texts) and not any("e+" in t.get_text() for t in texts)
    for ax in axes:
        im = ax.images[0]
        for t in ax.texts:
            x, y = (round(v) for v in t.get_position())
            cell = im.cmap(im.norm(im.get_array()[y, x]))
            assert abs(_luminance(to_rgb(t.get_color())) - _luminance(cell)) > 0.4, (t.get_text(), t.get_color())
    outline = [ln for ax in axes for ln in ax.lines]
    white = [ln for ln in outline if ln.get_color() == "white"]
    black = [ln for ln in outline if ln.get_color() == "black"]
    assert white and len(white) == len(black) == len(outline) // 2  # a white line on a black halo
    assert min(ln.get_zorder() for ln in white) > max(ln.get_zorder() for ln in black)


def test_pulse_figure_shows_every_trace_and_the_force_ratio(tmp_path, monkeypatch):
    from matplotlib.colors import rgb_to_hsv, to_rgb

    from haptic.experiments.pulses import plot_runs, run_pulse_suite

    figs = _saved_figures(monkeypatch)
    runs = run_pulse_suite(["1dof"], [0.001], n_periods=2, compare_dt_s=0.0)
    plot_runs(runs, tmp_path)
    fig = figs[0]
    ax_v, ax_f = fig.axes[0], fig.axes[1]
    none = next(ln for ln in ax_v.lines if ln.get_label().startswith("v (no compensation"))
    zero = [ln for ln in ax_v.lines if ln.get_label().startswith("_") and np.allclose(ln.get_ydata(), 0.0)]
    assert rgb_to_hsv(to_rgb(none.get_color()))[1] > 0.5  # a colour, not the grey of the zero line
    assert all(none.get_zorder() > z.get_zorder() for z in zero)
    labels = [ln.get_label() for ln in ax_f.lines]
    assert any(lb.startswith("F_in") for lb in labels) and any(lb.startswith("F_sys") for lb in labels)
    assert len(fig.axes) == 5  # no twin axis that rescales F_in to F_sys's size
    comp = next(r for r in runs if r.compensator != "none")
    assert f"{comp.f_sys_over_f_in:.0f} x F_in" in ax_f.get_title()


def _blueprint_views(path) -> dict[str, dict]:
    """View entity -> its blueprint components (class, name, origin, legend ...) of an .rrd file."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    views: dict[str, dict] = {}
    for chunk in reader.stream(store=bp):
        if chunk.entity_path.startswith("/view/"):
            rb = chunk.to_record_batch()
            view = "/".join(chunk.entity_path.split("/")[:3])
            views.setdefault(view, {}).update({n: rb.column(n).to_pylist()[0] for n in rb.schema.names
                                               if ":" in n})  # components, not the time/row columns
    return views


def _static(path, entity: str) -> dict:
    from rerun.chunk import RrdReader

    out = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and chunk.is_static:
            rb = chunk.to_record_batch()
            out.update({n: rb.column(n).to_pylist()[0] for n in rb.schema.names if ":" in n})
    return out


def test_pulse_recording_has_no_empty_3d_views_and_tells_runs_apart(tmp_path, capsys):
    rrd = tmp_path / "p.rrd"
    assert main(["pulses", "--plant", "1dof", "--amplitudes", "0.1", "--periods", "2", "--compare-ts-s", "0",
                 "--save", str(rrd)]) == 0
    kinds = [v.get("ViewBlueprint:class_identifier") for v in _blueprint_views(rrd).values()]
    assert "TimeSeries" in [k[0] for k in kinds if k] and not any(k and k[0] == "Spatial3D" for k in kinds)
    none = _static(rrd, "/plots/velocity/1dof-x_0p1N_none/v")
    comp = _static(rrd, "/plots/velocity/1dof-x_0p1N_eqest/v")
    assert none["SeriesLines:colors"] != comp["SeriesLines:colors"]
    assert none["SeriesLines:names"] == ["1dof-x_0p1N_none v"]


def test_table1_recording_has_a_column_per_configuration_and_no_legend_over_the_plots(tmp_path, capsys):
    rrd = tmp_path / "t.rrd"
    assert main(["table1", "--save", str(rrd), "--quiet"]) == 0
    views = _blueprint_views(rrd).values()
    origins = {v["ViewBlueprint:space_origin"][0] for v in views if "ViewBlueprint:space_origin" in v}
    assert {"/plots/felt/none", "/plots/felt/pd", "/plots/felt/pd_sm", "/plots/motor/pd_sm"} <= origins
    series = [v for v in views if v.get("ViewBlueprint:class_identifier") == ["TimeSeries"]]
    assert series and all(v.get("PlotLegend:visible") == [False] for v in series)
    from viewer.recording import AXIS_COLOR_KEY

    assert AXIS_COLOR_KEY in str(_static(rrd, "/params"))  # the colour key the hidden legends leave out
