"""One signal vocabulary (issue 18): the record reads only ``haptic.loop.SIGNALS`` names; the record
type's earlier field names are gone from the code (an old rerun file still opens through
``haptic.recording.LEGACY_NAMES``, which maps old file names)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from haptic.loop import SIGNALS, RunRecord

ROOT = Path(__file__).resolve().parents[1]
#: The record type's field names before ``RunRecord`` (what ``_RECORD_ALIASES`` mapped to SIGNALS).
OLD_RECORD_NAMES = ("operator_force", "master_pos", "intended_pos", "motor_force", "slave_pos", "slave_ref",
                    "slave_force", "scaled_force")


def test_a_record_reads_only_the_signals_names():
    rec = RunRecord.allocate(3, 4e-4)
    for name in SIGNALS:
        assert rec.signal(name).shape == (0, 6)
    for old in OLD_RECORD_NAMES:
        with pytest.raises(AttributeError, match="no attribute or signal"):
            getattr(rec, old)


def test_no_code_reads_a_record_by_an_old_name():
    """``.operator_force`` etc. as an attribute read anywhere in the code (not a method call such
    as ``MasterSim.motor_force()``, not a metric key such as ``max_operator_force_n``)."""
    pat = re.compile(r"\.(" + "|".join(OLD_RECORD_NAMES) + r")\b(?!\s*\()")
    hits = []
    for folder in ("haptic", "viewer", "controllers", "tests"):
        for path in (ROOT / folder).rglob("*.py"):
            if path.name == Path(__file__).name:
                continue
            for i, line in enumerate(path.read_text().splitlines(), 1):
                if pat.search(line):
                    hits.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not hits, "old record names read:\n" + "\n".join(hits)


def test_every_ring_column_is_a_signal_or_a_documented_extra():
    """The live pages' rings (what the page plots and a live recording writes) name their columns by
    ``SIGNALS``; the few that are no tick signal are in ``viewer.session.RING_EXTRAS`` with what
    they hold and their unit."""
    from viewer.device_session import DEVICE_SIGNALS
    from viewer.session import RING_EXTRAS, SIGNALS_RING

    assert not set(RING_EXTRAS) & set(SIGNALS)
    assert all(doc.endswith("]") for doc in RING_EXTRAS.values())  # each says its unit
    for ring in (SIGNALS_RING, DEVICE_SIGNALS):
        assert set(ring) <= set(SIGNALS) | set(RING_EXTRAS), set(ring) - set(SIGNALS) - set(RING_EXTRAS)
