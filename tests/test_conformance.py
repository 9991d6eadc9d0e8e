"""The driver conformance suite on the simulated and the UDP device (docs/writing-a-driver.md)."""

from __future__ import annotations

import pytest

from haptic.drivers import DeviceEmulator, SimBackend, UdpBackend
from haptic.drivers.conformance import CHECKS, run_conformance


@pytest.fixture(scope="module")
def lockstep_emulator():
    em = DeviceEmulator(port=0, lockstep=True).start()
    yield em
    em.stop()


@pytest.mark.parametrize("kind", ["sim", "udp"])
def test_conformance(kind, request):
    if kind == "sim":
        factory, name = SimBackend, "sim://"
    else:
        em = request.getfixturevalue("lockstep_emulator")
        # generous link timeout: CI machines stall; the checks are about semantics, not timing
        factory, name = (lambda: UdpBackend("127.0.0.1", em.port, link_timeout_s=2.0)), em.url
    report = run_conformance(factory, name=name)
    print(report.format())
    assert {r.name for r in report.results} == set(CHECKS) | {"samples_valid_or_nan"}
    assert report.passed, report.format()


def test_a_broken_driver_fails_loudly_not_silently():
    class Broken(SimBackend):
        def write(self, effort):
            raise RuntimeError("amplifier on fire")

    report = run_conformance(Broken, name="broken", only=["zero_force_on_connect"])
    assert not report.passed
    assert "amplifier on fire" in report.format()
