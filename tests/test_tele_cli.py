"""The tele options of ``haptic contact`` and ``haptic tele-study``: bad input is one line naming the
option, exit status 2, before any run (the patterns of tests/test_cli_errors.py)."""

from __future__ import annotations

import pytest

from haptic.cli import main

CASES = [
    (["contact", "--delay-ms", "-1"], "--delay-ms"),
    (["contact", "--delay-ms", "nan"], "--delay-ms"),
    (["contact", "--loss", "1.5"], "--loss"),
    (["contact", "--loss", "-0.1"], "--loss"),
    (["contact", "--loss", "five"], "--loss"),
    (["contact", "--jitter-ms", "-2"], "--jitter-ms"),
    (["contact", "--delay-variation-ms", "inf"], "--delay-variation-ms"),
    (["contact", "--delay-ms", "2", "--delay-variation-ms", "3"], "--delay-variation-ms"),
    (["contact", "--duplicate", "2"], "--duplicate"),
    (["contact", "--channel-seed", "-1"], "--channel-seed"),
    (["contact", "--architecture", "telepathy"], "--architecture"),
    (["tele-study", "--delays-ms", "-1"], "--delays-ms"),
    (["tele-study", "--losses", "1.1"], "--losses"),
    (["tele-study", "--architectures", "x"], "--architectures"),
    (["tele-study", "--jobs", "0"], "--jobs"),
    (["tele-study", "--seed", "-3"], "--seed"),
]


@pytest.mark.parametrize("argv,option", CASES, ids=[" ".join(c[0]) for c in CASES])
def test_bad_tele_option_is_one_line_naming_it(argv, option, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and option in err[0], err


def test_tele_study_refuses_unwritable_outputs(tmp_path, capsys):
    f = tmp_path / "plain.txt"
    f.write_text("x\n")
    assert main(["tele-study", "--plot", str(f)]) == 2
    assert "--plot" in capsys.readouterr().err
    assert main(["tele-study", "--json", str(f / "x.json")]) == 2
    assert "--json" in capsys.readouterr().err


def test_channel_options_alone_get_the_default_architecture():
    import argparse

    from controllers.teleop import DEFAULT_ARCHITECTURE
    from haptic.experiments.tele import channel_from_args

    ns = argparse.Namespace(architecture=None, delay_ms=10.0, loss=None, jitter_ms=None, delay_variation_ms=None,
                            duplicate=None, channel_seed=None)
    arch, (down, up), d = channel_from_args(ns)
    assert arch == DEFAULT_ARCHITECTURE and d == 10.0 and down.delay_s == up.delay_s == 0.005
    ns.delay_ms = None
    assert channel_from_args(ns) == (None, None, 0.0)
