"""A study's journal: ``runs.jsonl`` in the output folder, one finished run per line, appended and
fsync'd at once (a killed study loses only its runs in flight; a restart skips every id there)."""

from __future__ import annotations

import json
import os
from pathlib import Path


JOURNAL = "runs.jsonl"
#: Version of a record's metrics: bumped when a metric's definition changes, so resume recomputes
#: records of an older version instead of mixing definitions (ids hash parameters only).
RECORD_VERSION: int = 2


def read_journal(out_dir: str | Path) -> dict[str, dict]:
    """Finished records of ``out_dir/runs.jsonl`` by id (a torn last line is ignored).

    Only records of this ``RECORD_VERSION`` count; for an id journalled twice the last one wins.
    """
    path = Path(out_dir) / JOURNAL
    done: dict[str, dict] = {}
    if not path.exists():
        return done
    with path.open() as fh:
        for line in fh:
            if not line.endswith("\n"):
                break  # torn write of a killed study
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if rec.get("version") == RECORD_VERSION:
                done[rec["id"]] = rec
    return done


class _Journal:
    """Append-only JSONL; every record flushed and fsync'd before the next one is accepted."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():  # cut a torn last line so the next record starts on its own line
            data = path.read_bytes()
            if data and not data.endswith(b"\n"):
                with path.open("r+b") as fh:
                    fh.truncate(data.rfind(b"\n") + 1)
        self._fh = path.open("a")

    def append(self, rec: dict) -> None:
        self._fh.write(json.dumps(rec, allow_nan=False) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()
