"""viewer.recording: .rrd files hold every full-rate sample and the paper-like blueprint."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("rerun")

from rerun.chunk import RrdReader  # noqa: E402

from viewer.recording import Recorder, entity_path, save_run  # noqa: E402
from viewer.ring import SignalRing, minmax_decimate  # noqa: E402

DT_S = 4e-4


def _scalars(path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """All (sim_time [s], scalars (n, k)) rows of one entity, in time order."""
    t_parts, y_parts = [], []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        if "Scalars:scalars" not in rb.schema.names:
            continue
        t = rb.column("sim_time").cast("int64").to_numpy() * 1e-9
        y = np.array(rb.column("Scalars:scalars").to_pylist(), dtype=float)
        t_parts.append(t)
        y_parts.append(y)
    t = np.concatenate(t_parts)
    y = np.concatenate(y_parts)
    order = np.argsort(t, kind="stable")
    return t[order], y[order]


def _blueprint_entities(path) -> set[str]:
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    return {c.entity_path for c in reader.stream(store=bp)}


def _static_components(path, entity: str) -> dict:
    out = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and chunk.is_static:
            rb = chunk.to_record_batch()
            for name in rb.schema.names:
                out[name] = rb.column(name).to_pylist()
    return out


def test_save_run_round_trip(tmp_path):
    n = 2500  # 1 s at 2.5 kHz
    t = np.arange(n) * DT_S
    chatter = 0.5 * np.sign(np.sin(2 * np.pi * 90 * t))
    signals = {
        "v": np.sin(t),
        "v_hat": np.cos(t),
        "f_in": np.full(n, 0.1),
        "f_sys": 1.7 + chatter,
        "f_o": np.c_[t, 2 * t, 3 * t],
        "x_m": np.c_[t, -t, t * t],
    }
    out = save_run(tmp_path / "run.rrd", signals, t, params={"mode": "PD+SM", "Gamma [N]": 0.5})
    assert out.is_file()
    tt, y = _scalars(out, entity_path("f_sys"))
    assert tt.shape == (n,)  # every full-rate sample, none decimated
    np.testing.assert_allclose(tt, t, atol=1e-9)
    np.testing.assert_allclose(y[:, 0], signals["f_sys"])
    tt, y = _scalars(out, entity_path("f_o"))
    assert y.shape == (n, 3)
    np.testing.assert_allclose(y, signals["f_o"])
    static = _static_components(out, entity_path("f_sys"))
    from rerun.components import AggregationPolicy

    assert static["SeriesLines:aggregation_policy"] == [[AggregationPolicy.MinMax.value]]
    # The blueprint is saved in the file: a container holding the 3-D and time-series views.
    bp = _blueprint_entities(out)
    assert "/viewport" in bp
    assert sum(p.startswith("/view/") for p in bp) >= 6
    summary = RrdReader(out).store().summary()
    assert "/world/handle" in summary and "/force_space/f_o" in summary


def test_save_run_prefixes_and_errors(tmp_path):
    t = np.arange(10) * DT_S
    out = save_run(tmp_path / "t1.rrd", {"none/f_o": np.ones((10, 3)), "pd_sm/f_o": np.zeros((10, 3))}, t)
    summary = RrdReader(out).store().summary()
    assert "/plots/felt/none/f_o" in summary and "/plots/felt/pd_sm/f_o" in summary
    with pytest.raises(ValueError, match="shape"):
        save_run(tmp_path / "bad.rrd", {"f_in": np.ones(9)}, t)
    with pytest.raises(ValueError):
        save_run(tmp_path / "bad.rrd", {}, t)


def test_recorder_flushes_everything_on_close(tmp_path):
    path = tmp_path / "live.rrd"
    rec = Recorder(path, {"v": 1, "v_hat": 1, "f_o": 3}, flush_hz=50.0)
    row = np.zeros(5)
    n = 3000
    for k in range(n):
        row[0] = k
        row[1] = -k
        row[2:] = (k, 2 * k, 3 * k)
        rec.append(k * DT_S, row)
    rec.close()  # what Ctrl-C triggers: the buffered tail is sent before the file closes
    rec.close()  # idempotent
    assert rec.samples_written == n and rec.samples_lost == 0
    t, y = _scalars(path, entity_path("v"))
    np.testing.assert_array_equal(y[:, 0], np.arange(n))
    t, y = _scalars(path, entity_path("f_o"))
    np.testing.assert_array_equal(y[:, 2], 3 * np.arange(n))
    assert "/viewport" in _blueprint_entities(path)


def test_ring_read_since_and_overflow():
    ring = SignalRing(2, 8)
    for k in range(5):
        ring.append(k, np.array([k, -k]))
    t, rows, nxt, lost = ring.read_since(0)
    assert list(t) == [0, 1, 2, 3, 4] and nxt == 5 and lost == 0
    for k in range(5, 20):
        ring.append(k, np.array([k, -k]))
    t, rows, nxt, lost = ring.read_since(nxt)
    assert lost == 7 and list(t) == list(range(12, 20)) and nxt == 20
    t, rows = ring.latest(3)
    assert list(rows[:, 1]) == [-17, -18, -19]


def test_minmax_decimate_keeps_chatter_band():
    t = np.arange(10_000) * DT_S
    y = (0.5 * np.sign(np.sin(2 * np.pi * 90 * t)))[:, None]
    td, yd = minmax_decimate(t, y, 600)
    assert yd.shape[0] <= 600 and td.shape[0] == yd.shape[0]
    assert yd.max() == 0.5 and yd.min() == -0.5  # a stride would alias; min/max keeps the band
    assert td[-1] == t[-1]


def test_bilateral_record_round_trip(tmp_path):
    """What ``haptic table1 --save`` writes: every control step of each configuration."""
    from haptic.bilateral import BilateralLoop
    from haptic.experiments.table1 import default_params, spiral_trajectory
    from viewer.recording import record_signals

    traj = spiral_trajectory()
    signals, times = {}, None
    for mode in ("none", "pd_sm"):
        log = BilateralLoop(default_params(mode), traj).run(500)
        sig, times = record_signals(log, mode)
        signals.update(sig)
    out = save_run(tmp_path / "table1.rrd", signals, times, params={"experiment": "Table 1 (spiral)"})
    t, y = _scalars(out, "/plots/felt/pd_sm/f_o")
    assert y.shape == (500, 6)
    np.testing.assert_allclose(y, signals["pd_sm/f_o"])
    assert "/viewport" in _blueprint_entities(out)


def test_table1_command_save_holds_every_step_and_the_layout(tmp_path, capsys):
    """``haptic table1 --save`` end to end: the three configurations at full rate plus the blueprint."""
    from haptic.cli import main

    out = tmp_path / "t1.rrd"
    assert main(["table1", "--save", str(out)]) == 0
    res_lines = capsys.readouterr().out
    assert "PD with SM compensation" in res_lines
    entities = {c.entity_path for c in RrdReader(out).stream() if not c.is_static}
    for mode in ("none", "pd", "pd_sm"):
        assert f"/plots/felt/{mode}/f_o" in entities
    t, y = _scalars(out, "/plots/felt/pd_sm/f_o")
    np.testing.assert_allclose(np.diff(t), DT_S, atol=1e-9)  # every 0.4 ms control step
    assert t.shape[0] > 8000 and y.shape[1] == 6  # the whole ~3.8 s spiral
    assert "/viewport" in _blueprint_entities(out)


def _rerun_verify(path) -> None:
    """``rerun rrd verify`` (footer included) when the CLI has it."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if exe is None or subprocess.run([exe, "rrd", "verify", "--help"], capture_output=True).returncode != 0:
        return
    res = subprocess.run([exe, "rrd", "verify", str(path)], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_run_file_writer_keeps_each_run_whole(tmp_path):
    """Runs of different lengths in one file, each with all its samples (no common time base)."""
    from viewer.recording import RunFileWriter

    path = tmp_path / "runs.rrd"
    lengths = {"a": 10, "b": 25, "c": 7}
    with RunFileWriter(path, params={"experiment": "test"}, views=("velocity", "felt")) as w:
        for pre, n in lengths.items():
            t = np.arange(n) * DT_S
            assert w.add_run(pre, {"v": t * 2, "f_o": np.c_[t, t, t]}, t, params={"n": n}) == n
        with pytest.raises(ValueError, match="'a' is already"):
            w.add_run("a", {"v": np.zeros(3)}, np.arange(3) * DT_S)
        with pytest.raises(ValueError, match="shape"):
            w.add_run("d", {"v": np.zeros(3)}, np.arange(4) * DT_S)
    assert w.runs == lengths
    _rerun_verify(path)
    for pre, n in lengths.items():
        t, y = _scalars(path, f"/plots/velocity/{pre}/v")
        np.testing.assert_allclose(t, np.arange(n) * DT_S, atol=1e-9)
        np.testing.assert_allclose(y[:, 0], 2 * t)
        assert _scalars(path, f"/plots/felt/{pre}/f_o")[1].shape == (n, 3)
    params = _static_components(path, "/params")["TextDocument:text"][0][0]
    assert "experiment" in params and "| b | 25 |" in params
    assert "/viewport" in _blueprint_entities(path)
    with pytest.raises(RuntimeError, match="closed"):
        w.add_run("e", {"v": np.zeros(2)}, np.arange(2) * DT_S)
    with pytest.raises(ValueError, match="'nope'"):
        RunFileWriter(tmp_path / "x.rrd", views=("nope",))


def test_signal_inside_a_run_is_raised_after_the_run_is_flushed(tmp_path, monkeypatch):
    """SIGTERM while a run is being sent: the run is written whole, then KeyboardInterrupt."""
    import os
    import signal

    import haptic.recording as recording  # RunFileWriter's module: the one whose _send it calls

    real_send = recording._send

    def send_and_signal(rec, channels, t, rows):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)  # the handler runs here (main thread) and must only defer
        real_send(rec, channels, t, rows)

    previous = signal.getsignal(signal.SIGTERM)
    path = tmp_path / "sig.rrd"
    n = 2000
    t = np.arange(n) * DT_S
    w = recording.RunFileWriter(path, views=("velocity",))
    assert signal.getsignal(signal.SIGTERM) != previous  # the writer's guard is installed
    w.add_run("first", {"v": t}, t)
    monkeypatch.setattr(recording, "_send", send_and_signal)
    with pytest.raises(KeyboardInterrupt):
        w.add_run("second", {"v": -t}, t)
    assert w.runs == {"first": n, "second": n} and w.guard.signum == signal.SIGTERM and w.guard.exit_code == 143
    w.close()
    assert signal.getsignal(signal.SIGTERM) == previous  # restored
    _rerun_verify(path)
    tt, y = _scalars(path, "/plots/velocity/second/v")
    assert tt.shape == (n,)
    np.testing.assert_allclose(y[:, 0], -t)


def test_interrupt_guard_raises_once_and_never_when_held():
    import os
    import signal

    from viewer.recording import InterruptGuard

    previous = signal.getsignal(signal.SIGINT)
    with InterruptGuard(reraise=False) as g:
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)
        os.kill(os.getpid(), signal.SIGINT)  # the second signal is only counted
        time.sleep(0.05)
        assert g.signum == signal.SIGTERM and g.count == 2 and g.raised
    assert signal.getsignal(signal.SIGINT) == previous
    with InterruptGuard(reraise=False) as g:
        g.hold()
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
        assert g.exit_code == 130 and not g.raised
    with InterruptGuard(reraise=True) as g:  # held back to the end, then raised for the caller
        with pytest.raises(KeyboardInterrupt):
            with g.deferred():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)
                assert g.signum == signal.SIGINT and not g.raised
    assert InterruptGuard(signals=()).__enter__().signals == ()


_GUARDED_COMMAND = """\
import os, signal, sys
from viewer.recording import InterruptGuard

def main():
    with InterruptGuard(reraise=False) as guard:
        try:
            # A dataclass or namedtuple built at this moment runs an exec of a string; the signal
            # lands inside it (the worst moment the pulses command met at a run's first tick).
            exec("os.kill(os.getpid(), signal.%s)\\nfor _ in range(100000): pass")
        except KeyboardInterrupt:
            pass
        return guard.exit_code

sys.exit(main())
"""


@pytest.mark.parametrize("sig,status", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_handled_signal_ends_the_process_with_the_commands_status(tmp_path, sig, status):
    """``python -m`` of a guarded command exits 130 / 143, never dies by SIGINT (status -2).

    CPython marks the process killed by Ctrl-C when a plain ``KeyboardInterrupt`` leaves an
    exec of a string, caught or not; the guard's :class:`SignalInterrupt` does not trip that.
    """
    import subprocess
    import sys
    from pathlib import Path

    (tmp_path / "guarded_command.py").write_text(_GUARDED_COMMAND % sig)
    root = Path(__file__).resolve().parent.parent
    env = {**__import__("os").environ, "PYTHONPATH": str(root)}
    p = subprocess.run([sys.executable, "-m", "guarded_command"], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == status, f"{sig}: status {p.returncode}\n{p.stderr}"


def test_a_signal_after_the_commands_last_look_takes_its_default_action():
    """The command reads the guard's signal after hold() to choose its status; a signal after that read
    used to be swallowed (exit 0). Now the guard lets it take its default action on exit."""
    import subprocess
    import sys

    code = ("import os, signal, time\n"
            "from viewer.recording import InterruptGuard\n"
            "g = InterruptGuard(reraise=False)\n"
            "with g:\n"
            "    g.hold()\n"
            "    status = g.exit_code or 0\n"
            "    os.kill(os.getpid(), signal.SIGTERM)\n"
            "    time.sleep(0.1)\n"
            "print('returned', status)\n")
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    r = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=60,
                       env={**__import__("os").environ, "PYTHONPATH": str(root)})
    assert r.returncode == -15 and "returned" not in r.stdout, (r.returncode, r.stdout, r.stderr)
