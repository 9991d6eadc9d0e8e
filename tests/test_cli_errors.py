"""Bad input on the command line (issue 12): one line naming the option, exit status 2, before any work.

Most cases run in-process through ``haptic.cli.main`` (fast); a handful run ``python -m haptic``
as a real subprocess to prove there is no traceback and no leaked warning. Not covered here:
``table1``, ``bench`` and ``sweep`` (their own tests).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from haptic.cli import main

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture()
def afile(tmp_path) -> Path:
    """An existing regular file (a wrong parent directory for outputs)."""
    f = tmp_path / "plain.txt"
    f.write_text("not a directory\n")
    return f


def _cases(afile: Path, tmp: Path) -> list[tuple[list[str], str]]:
    """(argv, the option the error must name)."""
    bad_parent = str(afile / "x.out")
    missing = str(tmp / "no" / "such" / "dir" / "x.out")
    return [
        # pulses: numbers
        (["pulses", "--amplitudes", "nan"], "--amplitudes"),
        (["pulses", "--amplitudes", "0.1", "-1"], "--amplitudes"),
        (["pulses", "--period-s", "0"], "--period-s"),
        (["pulses", "--periods", "1"], "--periods"),
        (["pulses", "--periods", "two"], "--periods"),
        (["pulses", "--ts-s", "inf"], "--ts-s"),
        (["pulses", "--compare-ts-s", "-1"], "--compare-ts-s"),
        (["pulses", "--offset-n", "nan"], "--offset-n"),
        (["pulses", "--physics-dt-s", "0"], "--physics-dt-s"),
        (["pulses", "--velocity-stages", "0"], "--velocity-stages"),
        (["pulses", "--plant", "1dof", "--gamma-n", "nan"], "--gamma-n"),
        (["pulses", "--plant", "1dof", "--relay-tau-s", "-1"], "--relay-tau-s"),
        # pulses: paths
        (["pulses", "--save", str(afile / "x.rrd")], "--save"),
        (["pulses", "--json", bad_parent], "--json"),
        (["pulses", "--json", missing], "--json"),
        (["pulses", "--plot-dir", str(afile / "plots")], "--plot-dir"),
        (["pulses", "--export", str(afile)], "--export"),
        (["pulses", "--config", str(tmp / "missing.json")], "--config"),
        (["pulses", "--config", str(afile)], "--config"),
        # analyze
        (["analyze", "--f-in-max-n", "0"], "--f-in-max-n"),
        (["analyze", "--f-in-max-n", "nan"], "--f-in-max-n"),
        (["analyze", "--json", bad_parent], "--json"),
        # calibrate
        (["calibrate", "--tol", "-1"], "--tol"),
        (["calibrate", "--tol", "2"], "--tol"),
        (["calibrate", "--tol", "nan"], "--tol"),
        (["calibrate", "--max-iter", "0"], "--max-iter"),
        (["calibrate", "--write", bad_parent], "--write"),
        (["calibrate", "--json", missing], "--json"),
        # contact
        (["contact", "--depth-mm", "-1"], "--depth-mm"),
        (["contact", "--depth-mm", "nan"], "--depth-mm"),
        (["contact", "--depth-mm", "1e6"], "--depth-mm"),
        (["contact", "--json", bad_parent], "--json"),
        (["contact", "--export", str(afile)], "--export"),
        (["contact", "--config", str(afile)], "--config"),
        # bilateral
        (["bilateral", "--duration-s", "nan"], "--duration-s"),
        (["bilateral", "--spiral-freq-hz", "0"], "--spiral-freq-hz"),
        (["bilateral", "--start-delay-s", "-1"], "--start-delay-s"),
        (["bilateral", "--max-force-rate-n-per-s", "0"], "--max-force-rate-n-per-s"),
        (["bilateral", "--json", bad_parent], "--json"),
        (["bilateral", "--save", str(afile / "x.rrd")], "--save"),
        # device-emulator
        (["device-emulator", "--port", "99999"], "--port"),
        (["device-emulator", "--port", "-1"], "--port"),
        (["device-emulator", "--duration-s", "0"], "--duration-s"),
        (["device-emulator", "--batch-ticks", "0"], "--batch-ticks"),
        (["device-emulator", "--spin-ms", "-1"], "--spin-ms"),
        (["device-emulator", "--spiral-freq-hz", "nan"], "--spiral-freq-hz"),
        (["device-emulator", "--inject-delay-ms", "-1"], "--inject-delay-ms"),
        (["device-emulator", "--inject-loss", "nan"], "--inject-loss"),
        (["device-emulator", "--save", str(afile / "x.rrd")], "--save"),
        # run
        (["run", "--amplitude-n", "inf"], "--amplitude-n"),
        (["run", "--duration-s", "0"], "--duration-s"),
        (["run", "--spin-ms", "-1"], "--spin-ms"),
        (["run", "--spin-ms", "some"], "--spin-ms"),
        (["run", "--period-s", "nan"], "--period-s"),
        (["run", "--rate-hz", "-1"], "--rate-hz"),
        (["run", "--batch-ticks", "0"], "--batch-ticks"),
        (["run", "--rt-priority", "0"], "--rt-priority"),
        (["run", "--rt-priority", "100"], "--rt-priority"),
        (["bilateral", "--rt-priority", "0"], "--rt-priority"),
        (["bilateral", "--rt-priority", "100"], "--rt-priority"),
        (["run", "--inject-loss", "120"], "--inject-loss"),
        (["run", "--json", bad_parent], "--json"),
        (["run", "--record", bad_parent], "--record"),
        (["run", "--save", missing], "--save"),
        # serve
        (["serve", "--fps", "1000"], "--fps"),
        (["serve", "--fps", "0"], "--fps"),
        (["serve", "--port", "99999"], "--port"),
        (["serve", "--bench-s", "-1"], "--bench-s"),
        (["serve", "--deadline-ms", "0"], "--deadline-ms"),
        (["serve", "--save", str(afile / "x.rrd")], "--save"),
        # sweep (checked before Ray or a pool starts)
        (["sweep", "--out", str(tmp / "s"), "--workers", "0"], "--workers"),
        (["sweep", "--out", str(tmp / "s"), "--runs", "-1"], "--runs"),
        (["sweep", "--out", str(tmp / "s"), "--max-runs", "-1"], "--max-runs"),
        (["sweep", "--out", str(afile)], "--out"),
        (["sweep", "--out", str(afile / "sub")], "--out"),
        (["sweep", "--out", str(tmp / "s"), "--json", bad_parent], "--json"),
        # issue 19: numbers out of range are named with the range, before any work
        (["pulses", "--amplitudes", "1e308"], "--amplitudes"),
        (["pulses", "--amplitudes", "0.1", "61"], "--amplitudes"),
        (["pulses", "--ts-s", "10"], "--ts-s"),
        (["pulses", "--ts-s", "1e-9"], "--ts-s"),
        (["pulses", "--compare-ts-s", "10"], "--compare-ts-s"),
        (["pulses", "--periods", "100000"], "--periods"),
        (["pulses", "--physics-dt-s", "0.1"], "--physics-dt-s"),
        (["pulses", "--offset-n", "1e300"], "--offset-n"),
        (["pulses", "--variant", "dobb"], "--variant"),
        (["pulses", "--config", str(tmp)], "--config"),
        (["analyze", "--f-in-max-n", "1e300"], "--f-in-max-n"),
        (["bilateral", "--duration-s", "1e9"], "--duration-s"),
        (["serve", "--host", "999.1.1.1"], "--host"),
        (["serve", "--host", "999.1.1.1", "--port", "0"], "--host"),
    ]


#: A directory nobody can create a file in, root included (it exists: the check is the write).
UNWRITABLE = Path("/proc")


def _unwritable_cases() -> list[tuple[list[str], str]]:
    """Outputs into an existing directory that refuses new files: refused before the run (issue 19)."""
    d = str(UNWRITABLE)
    return [
        (["pulses", "--save", f"{d}/x.rrd"], "--save"),
        (["pulses", "--json", f"{d}/x.json"], "--json"),
        (["pulses", "--plot-dir", f"{d}/plots"], "--plot-dir"),
        (["pulses", "--export", f"{d}/exp"], "--export"),
        (["analyze", "--json", f"{d}/x.json"], "--json"),
        (["calibrate", "--write", f"{d}/c.json"], "--write"),
        (["calibrate", "--json", f"{d}/c.json"], "--json"),
        (["contact", "--export", f"{d}/exp"], "--export"),
        (["bilateral", "--save", f"{d}/x.rrd"], "--save"),
        (["serve", "--save", f"{d}/x.rrd"], "--save"),
        (["table1", "--json", f"{d}/t.json"], "--json"),
        (["table1", "--plot-dir", f"{d}/plots"], "--plot-dir"),
        (["bench", "--json", f"{d}/b.json"], "--json"),
        (["sweep", "--out", f"{d}/s"], "--out"),
    ]


def test_every_bad_input_is_one_line_naming_the_option(afile, tmp_path, capsys):
    failures = []
    cases = _cases(afile, tmp_path) + (_unwritable_cases() if (UNWRITABLE / "self").is_dir() else [])
    for argv, option in cases:
        t0 = time.perf_counter()
        rc = main(argv)
        dt = time.perf_counter() - t0
        cap = capsys.readouterr()
        lines = [ln for ln in cap.err.splitlines() if ln.strip()]
        problems = []
        if rc != 2:
            problems.append(f"exit {rc}")
        if len(lines) != 1:
            problems.append(f"{len(lines)} lines on stderr")
        if option not in cap.err:
            problems.append(f"{option} not named")
        if "Traceback" in cap.err:
            problems.append("traceback")
        if cap.out:  # before any work: not even a table header
            problems.append(f"stdout {cap.out[:60]!r}")
        if dt > 30.0:  # loose: a loaded 2-core machine; the empty stdout is the sharper check
            problems.append(f"took {dt:.1f} s (work before the check?)")
        if problems:
            failures.append(f"{' '.join(argv)}: {', '.join(problems)}: {cap.err.strip()[:200]}")
    assert not failures, "\n".join(failures)
    assert not (tmp_path / "no").exists(), "a missing parent directory was created"


def test_a_busy_serve_port_is_refused_not_moved(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        assert main(["serve", "--port", str(busy)]) == 2
    err = capsys.readouterr().err
    assert "--port" in err and str(busy) in err and "busy" in err and len(err.strip().splitlines()) == 1


def test_config_of_another_command_is_refused(tmp_path, capsys):
    rec = tmp_path / "contact.json"
    rec.write_text('{"config": {"command": "contact", "params": {"depth_mm": 30.0}}, "rows": []}')
    assert main(["pulses", "--config", str(rec)]) == 2
    err = capsys.readouterr().err
    assert "--config" in err and "'haptic contact'" in err


SUBPROCESS_CASES = [
    (["pulses", "--save", "{afile}/x.rrd"], "--save"),
    (["device-emulator", "--port", "99999"], "--port"),
    (["contact", "--depth-mm", "nan"], "--depth-mm"),
    (["run", "--amplitude-n", "inf"], "--amplitude-n"),
    (["calibrate", "--tol", "-1"], "--tol"),
]


@pytest.mark.parametrize("argv, option", SUBPROCESS_CASES, ids=[c[0][0] + c[0][1] for c in SUBPROCESS_CASES])
def test_bad_input_as_a_real_process(argv, option, afile):
    argv = [a.format(afile=afile) for a in argv]
    r = subprocess.run([sys.executable, "-W", "default", "-m", "haptic", *argv], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and option in lines[0], r.stderr
    assert "Traceback" not in r.stderr and "Warning" not in r.stderr
    assert r.stdout == ""


def test_out_of_range_numbers_name_the_allowed_range(tmp_path, capsys):
    """Issue 19: the error says what is allowed, not only that the value is bad."""
    for argv, allowed in ((["pulses", "--amplitudes", "1e308"], "(0, 60] N"),
                          (["pulses", "--ts-s", "10"], "[1e-05, 0.01] s"),
                          (["analyze", "--f-in-max-n", "1e300"], "(0, 60] N"),
                          (["bilateral", "--duration-s", "1e9"], "(0, 600] s")):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert allowed in err and repr(float(argv[-1])) in err, err  # the value as it was parsed
    assert main(["pulses", "--config", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "is a directory" in err and "no such file" not in err


def test_a_user_config_dir_under_a_file_is_refused_before_the_fit(tmp_path, monkeypatch, capsys):
    """``XDG_CONFIG_HOME`` naming a file: ``calibrate --write`` fails at once, not after the fit."""
    xdg = tmp_path / "xdg"
    xdg.write_text("a file, not a directory\n")
    monkeypatch.setenv("XDG_CONFIG_HOME", str(xdg))
    monkeypatch.delenv("HAPTIC_CALIBRATION", raising=False)
    assert main(["calibrate", "--write"]) == 2
    cap = capsys.readouterr()
    assert "--write" in cap.err and "XDG_CONFIG_HOME" in cap.err and "is a file" in cap.err
    assert len(cap.err.strip().splitlines()) == 1 and cap.out == ""  # no fit ran (its table goes to stdout)


@pytest.mark.parametrize("content", [None, "not json", '{"axis_mass_offsets_kg": [0, 1]}'])
def test_a_bad_calibration_file_is_one_line_for_any_command(content, tmp_path):
    """``HAPTIC_CALIBRATION`` missing or malformed: one line naming it (was an import-time traceback)."""
    cal = tmp_path / "cal.json"
    if content is not None:
        cal.write_text(content)
    env = {**os.environ, "HAPTIC_CALIBRATION": str(cal), "MPLBACKEND": "Agg"}
    for command in (["analyze"], ["serve", "--help"]):
        r = subprocess.run([sys.executable, "-m", "haptic", *command], cwd=ROOT, env=env, capture_output=True,
                           text=True, timeout=120)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert "HAPTIC_CALIBRATION" in lines[0] and "Traceback" not in r.stderr and r.stdout == ""
