"""``haptic flood-check``: the flood measurement of issue "no blind 100 ms" as a command.

The 20 ms bound itself is a property of the machine the check runs on (two cores shared with the
flooder and other work miss it without any flood), so the suite does not assert it: it checks that
the command measures what it says (the flood reached the device, the session's STATEs were timed,
both phases are in the record) and that bad input is refused before any datagram is sent.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _haptic(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "haptic", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def test_flood_check_times_the_session_during_a_flood(tmp_path):
    emu = subprocess.Popen([sys.executable, "-m", "haptic", "device-emulator", "--port", "0", "--duration-s", "8"],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        m = re.search(r"udp://127\.0\.0\.1:(\d+)", emu.stdout.readline())
        assert m
        out = tmp_path / "flood.json"
        r = _haptic("flood-check", f"udp://127.0.0.1:{m.group(1)}", "--rate", "5000", "--duration-s", "1.5",
                    "--baseline-s", "0.5", "--json", str(out))
    finally:
        emu_out, _ = emu.communicate(timeout=30)
    assert r.returncode in (0, 1), r.stderr  # the verdict depends on the machine, the measurement does not
    assert re.search(r"flood-check: (PASS|FAIL): largest device STATE gap during the flood", r.stdout), r.stdout
    rec = json.loads(out.read_text())
    assert rec["baseline"]["states"] > 50 and rec["flood"]["states"] > 100
    assert rec["flood"]["sent_per_s"] > 1000
    stats = json.loads(emu_out.split("emulator statistics:", 1)[1].strip().splitlines()[0])
    assert stats["foreign"] > 1000, "the flood reached the device"
    assert rec["passed"] == (rec["flood"]["device_gap_max_s"] < 0.020 and not rec["flood"]["fault"])


def test_flood_check_refuses_a_remote_device_and_bad_values_before_sending():
    r = _haptic("flood-check", "udp://10.255.255.1:7700", "--duration-s", "1")
    assert r.returncode == 2 and "--allow-remote" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = _haptic("flood-check", "udp://127.0.0.1:7700", "--baseline-s", "-1")
    assert r.returncode == 2 and "--baseline-s" in r.stderr
    r = _haptic("flood-check", "udp://127.0.0.1:7700", "--rate", "0")
    assert r.returncode == 2 and "--rate" in r.stderr
