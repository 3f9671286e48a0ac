"""The run directory: the resolved mission, one log line per step, and the summary.

Each step is appended to ``log.jsonl`` and flushed to disk before the vehicle moves on, so a
mission that stops for any reason keeps everything it observed up to that point.
"""

from __future__ import annotations

import json
import os
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (np.floating, np.integer)):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


class Journal:
    """An append-only mission record in ``path`` (created; never overwritten)."""

    def __init__(self, path: Path) -> None:
        path.mkdir(parents=True, exist_ok=False)
        self.path = path
        self._log = open(path / "log.jsonl", "a", encoding="utf-8")

    @classmethod
    def create(cls, output_dir: Path, *, name: str) -> Journal:
        """A new run directory ``output_dir/<UTC timestamp>-<name>``, suffixed if it exists."""
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
        base = output_dir / f"{stamp}-{name}"
        candidate, n = base, 1
        while candidate.exists():
            n += 1
            candidate = base.with_name(f"{base.name}-{n}")
        return cls(candidate)

    def write_mission(self, mission_yaml: str) -> None:
        (self.path / "mission.yaml").write_text(mission_yaml, encoding="utf-8")

    def append(self, record: dict[str, Any]) -> None:
        """One line of ``log.jsonl``, flushed and synced to disk."""
        self._log.write(json.dumps(_plain(record), allow_nan=False) + "\n")
        self._log.flush()
        os.fsync(self._log.fileno())

    def write_summary(self, summary: dict[str, Any]) -> None:
        tmp = self.path / "summary.json.tmp"
        tmp.write_text(json.dumps(_plain(summary), indent=2, allow_nan=False), encoding="utf-8")
        tmp.replace(self.path / "summary.json")

    def save_arrays(self, name: str, **arrays: np.ndarray) -> None:
        named: dict[str, Any] = dict(arrays)  # array names, not savez's own keywords
        np.savez_compressed(self.path / f"{name}.npz", **named)

    def close(self) -> None:
        if not self._log.closed:
            self._log.close()


def read_log(path: Path) -> list[dict[str, Any]]:
    """The records of a ``log.jsonl``; a last line cut short by a crash is skipped."""
    records = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                break
    return records
