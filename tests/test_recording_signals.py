"""``haptic pulses --save`` stopped by SIGINT or SIGTERM at random moments keeps every completed run.

Each moment runs ``python -m haptic pulses --plant 1dof --amplitudes 0.1 0.01 --period-s 1
--periods 2 --compare-ts-s 0 --save X.rrd`` (four runs of 5,000 control steps, ~2 s with the
start-up; two commands at a time), waits for the
command's "recording to" line (the file is open and the signal handlers are installed), sleeps a
seeded random time drawn uniformly over the baseline's recording phase (first run to exit), sends
the signal and checks:

* the exit status: 130 after SIGINT, 143 (128 + 15) after SIGTERM, both set by the command; a
  signal that lands after the command has returned (interpreter exit, the files already final)
  kills the interpreter instead (``Popen.returncode`` -2 / -15, which a shell shows as 130 / 143),
  and then all four runs must be complete and reported;
* the file exists and ``rerun rrd verify`` accepts it (footer included);
* the runs in the file are exactly the runs the command reported on stderr ("haptic: recorded
  ..."), in the suite's order; each reported complete has all 5,000 samples on every entity with
  ``sim_time = k * 0.4 ms``; an interrupted run (at most one, the last) has the part that ran,
  contiguous from t = 0;
* the final message's "the N completed run(s) ... were written" matches.

Moments before the "recording to" line (interpreter start-up and imports, ~0.6 s) are outside the
command: no handler is installed yet, nothing has run and no file exists.
"""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")

from rerun.chunk import RrdReader  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
ARGS = ["pulses", "--plant", "1dof", "--amplitudes", "0.1", "0.01", "--period-s", "1", "--periods", "2",
        "--compare-ts-s", "0"]
DT_S = 4e-4
SAMPLES = 5_000  # 2 periods of 1 s at 0.4 ms
#: The eight pulse signals under each run's prefix (haptic.experiments.pulses.RRD_NAMES values).
NAMES = ("v", "v_hat", "f_in", "f_sys", "f_comp", "s", "x_m", "sliding_flag")
EXIT_STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143}
READY = "haptic: recording to "
RECORDED = re.compile(r"^haptic: recorded (\S+) \((complete run|interrupted run, the part that ran), (\d+) samples\) to (.+)$",
                      re.M)
SUMMARY = re.compile(r"^haptic: interrupted \((SIGINT|SIGTERM)\) after (\d+) completed run\(s\); the (\d+) completed run\(s\)",
                     re.M)


def _rerun_cli() -> str | None:
    """The ``rerun`` executable if it has ``rrd verify``, else None."""
    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if exe is None:
        return None
    ok = subprocess.run([exe, "rrd", "verify", "--help"], capture_output=True, timeout=60).returncode == 0
    return exe if ok else None


RERUN = _rerun_cli()


def _launch(path: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "haptic", *ARGS, "--save", str(path)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_ready(proc: subprocess.Popen) -> str:
    """Read stderr up to the "recording to" line; returns what was read."""
    seen = []
    while True:
        line = proc.stderr.readline()
        if not line:
            out, err = proc.communicate(timeout=60)
            pytest.fail(f"the command exited (status {proc.returncode}) before recording:\n{''.join(seen)}{err}{out}")
        seen.append(line)
        if line.startswith(READY):
            return "".join(seen)


def _file_runs(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """prefix -> name -> sorted sim_time [s] of every row of ``/plots/<view>/<prefix>/<name>``."""
    parts: dict[str, dict[str, list[np.ndarray]]] = {}
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            continue
        p = chunk.entity_path.split("/")
        if len(p) != 5 or p[1] != "plots":
            continue
        t = chunk.to_record_batch().column("sim_time").cast("int64").to_numpy() * 1e-9
        parts.setdefault(p[3], {}).setdefault(p[4], []).append(t)
    return {pre: {n: np.sort(np.concatenate(ts)) for n, ts in names.items()} for pre, names in parts.items()}


def _check_file(path: Path, err: str, order: list[str] | None) -> tuple[int, int]:
    """The checks of the module docstring on one output; returns (complete runs, partial samples)."""
    assert path.is_file(), f"no file after the signal:\n{err}"
    if RERUN is not None:
        v = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
        assert v.returncode == 0, f"rerun rrd verify rejects {path}:\n{v.stdout}{v.stderr}\n--- command stderr:\n{err}"
    reported = RECORDED.findall(err)
    in_file = _file_runs(path)
    complete = [pre for pre, state, _, _ in reported if state == "complete run"]
    partial = [(pre, int(n)) for pre, state, n, _ in reported if state != "complete run"]
    assert len(partial) <= 1 and (not partial or reported[-1][0] == partial[0][0]), err
    if order is not None:
        assert [r[0] for r in reported] == order[: len(reported)], f"runs out of order:\n{err}"
    for pre, state, n, file in reported:
        assert Path(file) == path, err
        n = int(n)
        assert n == SAMPLES if state == "complete run" else n < SAMPLES, err
        if n == 0:  # interrupted at its first step: nothing to send
            assert pre not in in_file
            continue
        assert pre in in_file, f"run {pre} reported but not in the file:\n{err}"
        expected = np.arange(n) * DT_S
        for name in NAMES:
            t = in_file[pre].get(name)
            assert t is not None, f"{pre}/{name} missing from {path}"
            assert t.shape == (n,), f"{pre}/{name}: {t.shape[0]} samples in the file, {n} reported:\n{err}"
            np.testing.assert_allclose(t, expected, atol=1e-9, err_msg=f"{pre}/{name}")
    unreported = set(in_file) - {r[0] for r in reported}
    assert not unreported, f"runs in the file that the command did not report: {unreported}\n{err}"
    return len(complete), (partial[0][1] if partial else -1)


@pytest.fixture(scope="module")
def baseline(tmp_path_factory) -> dict:
    """One undisturbed run: its exit status, output, the run order and the recording phase's length."""
    path = tmp_path_factory.mktemp("baseline") / "pulses.rrd"
    proc = _launch(path)
    try:
        _wait_ready(proc)
        t_ready = time.perf_counter()
        out, err = proc.communicate(timeout=120)
        duration = time.perf_counter() - t_ready
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    order = [r[0] for r in RECORDED.findall(err)]
    assert len(order) == 4, err
    assert _check_file(path, err, order) == (4, -1)
    return {"order": order, "duration_s": duration}


def _signal_at(tmp_path: Path, sig: signal.Signals, delay_s: float, order: list[str]) -> dict:
    path = tmp_path / "pulses.rrd"
    path.unlink(missing_ok=True)
    proc = _launch(path)
    try:
        err = _wait_ready(proc)
        time.sleep(delay_s)
        if proc.poll() is not None:
            proc.communicate(timeout=60)
            return {"delivered": False}
        proc.send_signal(sig)
        t_sent = time.perf_counter()
        out, rest = proc.communicate(timeout=120)
        exit_s = time.perf_counter() - t_sent
        err += rest
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    n_complete, partial = _check_file(path, err, order)
    m = SUMMARY.search(err)
    if proc.returncode == 0 and m is None and n_complete == len(order):
        # The command had already exited when the signal was sent (it can finish between poll() and
        # send_signal: CI saw it at 0.62 s of a 0.6 s command). No handler can swallow a signal any
        # more (InterruptGuard lets one after the command's last look take its default action), so a
        # clean 0 with every run complete means the signal came too late: draw another moment.
        return {"delivered": False}
    if proc.returncode == -sig:
        # Landed after the command had returned (interpreter exit): the files were already final.
        # A command that handled the signal (its summary printed) must have exited 130 / 143 itself.
        assert m is None and n_complete == len(order) and "wrote " in out, \
            f"{sig.name} at {delay_s:.3f} s: died by the signal (status {proc.returncode}) after handling it\n{err}"
        status = "killed"
    else:
        assert proc.returncode == EXIT_STATUS[sig], f"{sig.name} at {delay_s:.3f} s: status {proc.returncode}\n{err}"
        assert m is not None, err
        assert m.group(1) == sig.name and int(m.group(2)) == n_complete and int(m.group(3)) == n_complete, err
        status = str(proc.returncode)
    return {"delivered": True, "complete": n_complete, "partial": partial, "exit_s": exit_s, "status": status}


def _moment(baseline: dict, tmp_path: Path, sig: signal.Signals, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    span = baseline["duration_s"]
    for _ in range(4):  # a moment after this process had already finished: draw again, earlier
        delay = float(rng.uniform(0.0, span))
        r = _signal_at(tmp_path, sig, delay, baseline["order"])
        if r["delivered"]:
            return {"signal": sig.name, "delay_s": delay, **r}
        span *= 0.7
    pytest.fail(f"the command kept finishing before the {sig.name}")


def _moments(baseline: dict, tmp_path: Path, n: int, seed: int) -> list[dict]:
    """``n`` moments, half SIGINT and half SIGTERM in a seeded order, two commands at a time."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(seed)
    sigs = [signal.SIGINT, signal.SIGTERM] * (n // 2)
    rng.shuffle(sigs)
    dirs = [tmp_path / f"m{i:02d}" for i in range(n)]
    for d in dirs:
        d.mkdir()
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = [pool.submit(_moment, baseline, d, sig, seed * 1000 + i) for i, (d, sig) in enumerate(zip(dirs, sigs))]
        results = [f.result() for f in futures]
    for r in results:
        print(f"{r['signal']:7s} +{r['delay_s']:.3f} s after 'recording to': {r['complete']} complete run(s), "
              f"partial run {r['partial'] if r['partial'] >= 0 else '-'} samples, status {r['status']}, "
              f"exit {r['exit_s']:.2f} s after the signal")
    return results


def test_sigint_and_sigterm_at_two_moments_keep_every_completed_run(baseline, tmp_path):
    """The quick version (one of each); the 20-moment test below is the acceptance test."""
    res = _moments(baseline, tmp_path, 2, seed=7)
    assert {r["signal"] for r in res} == {"SIGINT", "SIGTERM"}


@pytest.mark.slow
def test_sigint_and_sigterm_at_20_random_moments_keep_every_completed_run(baseline, tmp_path):
    res = _moments(baseline, tmp_path, 20, seed=2024)
    assert len(res) == 20 and sum(r["signal"] == "SIGTERM" for r in res) == 10
    # The moments spread over the whole recording phase (a weak check that the draw is not degenerate).
    assert len({r["complete"] for r in res}) >= 3


def test_table1_sigterm_after_the_first_configuration_keeps_it(tmp_path):
    """``haptic table1 --save``: SIGTERM once the first configuration is recorded keeps it whole."""
    path = tmp_path / "t1.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "haptic", "table1", "--save", str(path)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        seen = []
        while not (seen and seen[-1].startswith("haptic: recorded none ")):
            line = proc.stderr.readline()
            assert line, "".join(seen)
            seen.append(line)
        proc.send_signal(signal.SIGTERM)
        out, rest = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = "".join(seen) + rest
    recorded = re.findall(r"^haptic: recorded (\S+) \((\d+) samples\) to ", err, re.M)
    if proc.returncode == -signal.SIGTERM:  # the whole command had finished first (a very fast machine)
        assert [m for m, _ in recorded] == ["none", "pd", "pd_sm"], err
    else:
        assert proc.returncode == 143, err
        m = re.search(r"^haptic: interrupted \(SIGTERM\) after (\d+) configuration\(s\); the (\d+) completed", err, re.M)
        assert m is not None and int(m.group(1)) == int(m.group(2)) == len(recorded), err
    if RERUN is not None:
        v = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
        assert v.returncode == 0, v.stdout + v.stderr
    in_file = _file_runs(path)
    assert set(in_file) == {m for m, _ in recorded}, err
    for mode, n in recorded:
        t = in_file[mode]["f_o"]
        assert int(n) > 9000 and t.shape == (int(n),), err  # the whole ~3.9 s spiral
        np.testing.assert_allclose(t, np.arange(int(n)) * DT_S, atol=1e-9)


def test_every_recording_names_its_signals_by_the_loops_vocabulary():
    """One vocabulary (``haptic.loop.SIGNALS``) in every recording: the views, table1's and the
    bilateral run's signals, the pulse runs', and both live pages' (their ring columns are named by
    the signals, the recorder writes them as they are). Before, ``f_mot_n`` was ``f_mot`` in a
    ``serve`` file and ``f_act`` in a ``table1`` one."""
    from haptic.experiments.pulses import RRD_NAMES
    from haptic.loop import SIGNALS
    from haptic.recording import LEGACY_NAMES, RECORD_SIGNALS, SIGNAL_VIEWS
    from viewer.device_session import DEVICE_SIGNALS
    from viewer.session import RING_EXTRAS, SIGNALS_RING

    assert set(SIGNAL_VIEWS) <= set(SIGNALS)
    assert set(RECORD_SIGNALS) <= set(SIGNALS) and "f_act" in RECORD_SIGNALS
    assert set(RRD_NAMES.values()) - {"sliding_flag"} <= set(SIGNALS)  # sliding_flag: flags' bit 1 as 0/1
    assert set(SIGNALS_RING) <= set(SIGNALS) and "f_mot" in SIGNALS_RING
    assert set(DEVICE_SIGNALS) - set(RING_EXTRAS) <= set(SIGNALS) and {"f_mot", "f_act"} <= set(DEVICE_SIGNALS)
    assert not set(LEGACY_NAMES) & set(SIGNALS)
