"""The run directory: the resolved mission, one log line per step, and the summary.

Each step is appended to ``log.jsonl`` and synced to disk before the vehicle moves on, so a
mission that stops for any reason keeps everything it observed up to that point. The log opens
with a header line (schema version, mission hash, agent version); each flight into the same run
directory (a resumed or continued mission) starts with a ``flight`` line, and its steps carry
its number.

A write that fails (a full disk, a quota, an I/O error) cuts the log back to its last complete
line, and the journal stops writing: the records it could not keep are counted (``lost``), so
the mission can end safely and say what the run directory is missing.

Every line is checked as it is read back (``agent.journal_records``: each record's keys, types
and ranges, and the hash chain that makes a changed digit show), streamed a line at a time, and
a log over ``MAX_LOG_BYTES`` is refused before it is read.
"""

from __future__ import annotations

import errno
import json
import os
import threading
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from agent.journal_records import RecordError, chained_line, check_record, unchain

SCHEMA_VERSION = 3  # 1: no header line; 2: a header; 3: every line chained (agent.journal_records)
MAX_LOG_BYTES = 64_000_000  # a log of about a hundred batteries; larger is not one an agent wrote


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


class JournalError(ValueError):
    """A journal that cannot be read or continued; the message says why."""


def agent_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("weedmap-agent")
    except PackageNotFoundError:
        return "unknown"


@dataclass
class LostRecords:
    """What a journal could not write: the error, the log's complete lines kept, and the records
    left out after them, by kind."""

    error: str
    disk_full: bool
    lines_kept: int
    by_kind: dict[str, int] = field(default_factory=dict)

    @property
    def records(self) -> int:
        return sum(self.by_kind.values())

    def describe(self) -> str:
        kinds = ", ".join(f"{n} {kind}" for kind, n in sorted(self.by_kind.items()))
        return (
            f"log.jsonl could not be written ({self.error}): it keeps its first {self.lines_kept} complete "
            f"lines; {self.records} record(s) after them were not written ({kinds or 'none'})"
        )


class Journal:
    """An append-only mission record in ``path`` (created; never overwritten; ``reopen`` appends
    another flight to an existing one)."""

    def __init__(self, path: Path, *, exist_ok: bool = False) -> None:
        if not exist_ok:
            path.mkdir(parents=True, exist_ok=False)
        self.path = path
        self._fd: int | None = os.open(
            path / "log.jsonl", os.O_WRONLY | os.O_APPEND | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644
        )
        self._lines = _count_lines(path / "log.jsonl")
        self.lost: LostRecords | None = None  # set by the first write that fails
        self._chain: str | None = None  # the last line's chain, where this log chains its lines
        # steps are written from worker threads, events from the loop: one line at a time, so each
        # line's chain follows the line written before it
        self._lock = threading.Lock()

    @classmethod
    def reopen(cls, path: Path) -> Journal:
        """The run directory ``path`` (which must hold a log), to append a flight to."""
        log = path / "log.jsonl"
        if not log.is_file():
            raise JournalError(f"{path} is not a run directory: it has no log.jsonl")
        contents = read_journal(log)  # every line checked: a damaged one before the last is refused
        if contents.torn_at is not None:  # the line read_journal left out is set aside, whatever its ending
            with open(log, "rb") as f:
                f.seek(contents.torn_at)
                rest = f.read()
            with open(path / "log.jsonl.torn", "ab") as torn:
                torn.write(rest if rest.endswith(b"\n") else rest + b"\n")
            with open(log, "r+b") as f:
                f.truncate(contents.torn_at)
        journal = cls(path, exist_ok=True)
        journal._chain = contents.last_chain
        return journal

    def begin_flight(self, flight: int, *, mission_hash: str) -> None:
        """The header line (on an empty log) and the line that starts flight number ``flight``."""
        assert self._fd is not None
        if os.fstat(self._fd).st_size == 0 and self.lost is None:
            self._chain = ""  # a new log chains every line from its header on
            header = {
                "kind": "header",
                "schema": SCHEMA_VERSION,
                "mission_hash": mission_hash,
                "agent_version": agent_version(),
            }
            self.append(header)
        self.append({"kind": "flight", "flight": flight, "utc": datetime.now(UTC).isoformat(timespec="seconds")})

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
        """One line of ``log.jsonl``, written and synced to disk. A write that fails cuts the log
        back to its last complete line; that record and every later one are counted in ``lost``
        instead of written. Safe to call from several threads: the lines go in one at a time."""
        with self._lock:
            self._append(record)

    def _append(self, record: dict[str, Any]) -> None:
        if self._fd is None:
            raise ValueError(f"{self.path}: the journal is closed")
        kind = str(record.get("kind", "record"))
        if self.lost is not None:
            self._left_out(kind)
            return
        text = json.dumps(_plain(record), allow_nan=False)
        chain = None
        if self._chain is not None:
            text, chain = chained_line(self._chain, text)
        data = memoryview((text + "\n").encode("utf-8"))
        end = os.lseek(self._fd, 0, os.SEEK_END)
        try:
            while data:
                data = data[os.write(self._fd, data) :]
            os.fsync(self._fd)
        except OSError as exc:
            try:
                os.ftruncate(self._fd, end)  # the torn line goes: the log ends with a complete line
            except OSError:
                pass
            full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
            self.lost = LostRecords(exc.strerror or str(exc), full, self._lines)
            self._left_out(kind)
            return
        self._lines += 1
        if chain is not None:
            self._chain = chain

    def _left_out(self, kind: str) -> None:
        assert self.lost is not None
        self.lost.by_kind[kind] = self.lost.by_kind.get(kind, 0) + 1

    def write_summary(self, summary: dict[str, Any]) -> None:
        tmp = self.path / "summary.json.tmp"
        try:
            tmp.write_text(json.dumps(_plain(summary), indent=2, allow_nan=False), encoding="utf-8")
        except OSError:
            tmp.unlink(missing_ok=True)  # no half summary beside the log
            raise
        tmp.replace(self.path / "summary.json")

    def save_arrays(self, name: str, **arrays: np.ndarray) -> None:
        named: dict[str, Any] = dict(arrays)  # array names, not savez's own keywords
        np.savez_compressed(self.path / f"{name}.npz", **named)

    def close(self) -> None:
        with self._lock:
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None


def _count_lines(path: Path) -> int:
    with open(path, "rb") as f:
        return sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 20), b""))


@dataclass(frozen=True)
class JournalContents:
    """A log read back: its header (None before schema 2), its records (the header's included),
    whether its last line was cut short (a crash mid-write: that line is left out, and
    ``torn_at`` is where it starts in the file), the chain of its last line kept (None where the
    log does not chain its lines) and how many flights it holds."""

    header: dict[str, Any] | None
    records: list[dict[str, Any]]
    torn: bool
    torn_at: int | None = None
    last_chain: str | None = None

    @property
    def flights(self) -> int:
        n = sum(1 for r in self.records if r.get("kind") == "flight")
        return max(n, 1 if any(r.get("kind") == "step" for r in self.records) else 0)

    @property
    def steps(self) -> list[dict[str, Any]]:
        return [r for r in self.records if r.get("kind") == "step"]


def read_journal(path: Path) -> JournalContents:
    """Read a ``log.jsonl`` (or the run directory holding it), a line at a time, each checked
    (``agent.journal_records``). A last line that is not JSON (cut short by a crash mid-write)
    is left out and reported (``torn``); any other bad line (not JSON before the last, a record
    no agent writes, a broken chain: a changed digit), a schema newer than this agent reads, or a
    log over ``MAX_LOG_BYTES`` is a ``JournalError`` naming the file and the line."""
    if path.is_dir():
        path = path / "log.jsonl"
    try:
        size = path.stat().st_size
        if size > MAX_LOG_BYTES:
            raise JournalError(f"{path} is {size} bytes, more than the {MAX_LOG_BYTES} a journal may hold: not read")
        f = open(path, "rb")  # noqa: SIM115 (closed below, after the lines are read)
    except OSError as exc:
        raise JournalError(f"cannot read {path}: {exc.strerror or exc}") from None
    records: list[dict[str, Any]] = []
    torn_at = None
    schema, chain = 1, None
    with f:
        offset, pending = 0, None
        for number, raw in enumerate(f, start=1):
            if pending is not None:  # the line before was not JSON, and it was not the last
                raise JournalError(f"{path} line {number - 1} is not a JSON record ({pending}): the log is damaged")
            start, offset = offset, offset + len(raw)
            try:
                line = raw.decode("utf-8").rstrip("\n")
                record = json.loads(line)
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                pending, torn_at = getattr(exc, "msg", None) or str(exc), start
                continue
            if number == 1 and isinstance(record, dict) and record.get("kind") == "header":
                value = record.get("schema")
                schema = value if isinstance(value, int) and not isinstance(value, bool) else 0
                if schema > SCHEMA_VERSION:
                    raise JournalError(
                        f"{path} was written with journal schema {value} (weedmap-agent "
                        f"{record.get('agent_version', '?')}); this weedmap-agent ({agent_version()}) reads "
                        f"schema {SCHEMA_VERSION} and older"
                    )
                chain = "" if schema >= 3 else None
            elif number == 1:
                schema = 1
            try:
                check_record(record, schema)
                if chain is not None:
                    chain = unchain(chain, line)
            except RecordError as exc:
                raise JournalError(f"{path} line {number}: {exc}") from None
            if chain is None and isinstance(record, dict) and "chain" in record:
                raise JournalError(
                    f"{path} line {number}: a chained line with no schema-3 header before it: the log's first "
                    "lines are missing or changed"
                )
            records.append({k: v for k, v in record.items() if k != "chain"})
    header = records[0] if records and records[0].get("kind") == "header" else None
    torn = torn_at is not None
    return JournalContents(header, records, torn, torn_at, chain)


def read_log(path: Path) -> list[dict[str, Any]]:
    """The records of a ``log.jsonl``; a last line cut short by a crash is skipped."""
    return read_journal(path).records
