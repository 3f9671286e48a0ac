import json
import math

import numpy as np
import pytest

from agent.journal import Journal, read_log


def test_lines_are_on_disk_as_soon_as_they_are_appended(tmp_path):
    j = Journal.create(tmp_path, name="t")
    j.append({"kind": "note", "step": 0, "xy": np.array([1.5, 2.0]), "n": np.int64(3)})
    j.append({"kind": "note", "step": 1, "bad": float("nan"), "inf": np.float64(math.inf)})
    # Read while the journal is still open: nothing waits in a buffer.
    records = read_log(j.path / "log.jsonl")
    assert records == [
        {"kind": "note", "step": 0, "xy": [1.5, 2.0], "n": 3},
        {"kind": "note", "step": 1, "bad": None, "inf": None},
    ]
    j.close()


def test_run_directories_are_never_reused(tmp_path):
    a = Journal.create(tmp_path, name="same")
    b = Journal.create(tmp_path, name="same")
    assert a.path != b.path and a.path.exists() and b.path.exists()
    with pytest.raises(FileExistsError):
        Journal(a.path)


def test_a_torn_last_line_is_skipped(tmp_path):
    j = Journal.create(tmp_path, name="t")
    j.append({"kind": "note", "step": 0})
    j.close()
    with open(j.path / "log.jsonl", "a") as f:
        f.write('{"step": 1, "trunc')
    assert read_log(j.path / "log.jsonl") == [{"kind": "note", "step": 0}]


def test_summary_is_written_whole(tmp_path):
    j = Journal.create(tmp_path, name="t")
    j.write_summary({"rmse": np.float32(0.25)})
    assert json.loads((j.path / "summary.json").read_text()) == {"rmse": 0.25}
    assert not (j.path / "summary.json.tmp").exists()


def test_a_full_disk_keeps_the_last_complete_line_and_counts_what_was_lost(tmp_path):
    from tiny_disk import tiny_disk

    with tiny_disk(tmp_path / "disk", 64) as disk:
        j = Journal.create(disk, name="full")
        j.begin_flight(1, mission_hash="h")
        n = 0
        while j.lost is None:  # each record is 1 KiB: the 64 KiB disk refuses one within 64 of them
            j.append({"kind": "note", "n": n, "pad": "x" * 1000})
            n += 1
            assert n < 1000
        j.append({"kind": "event", "event": "disk full"})
        j.append({"kind": "end", "flight": 1})
        lost = j.lost
        j.close()
        data = (j.path / "log.jsonl").read_bytes()
        assert data.endswith(b"\n")
        records = read_log(j.path / "log.jsonl")
        assert [r["kind"] for r in records[:2]] == ["header", "flight"]
        kept = [r["n"] for r in records[2:]]
        assert kept == list(range(len(kept))) and len(kept) == n - 1  # every step up to the one refused
        assert lost.disk_full and lost.lines_kept == len(records)
        assert lost.by_kind == {"note": 1, "event": 1, "end": 1} and lost.records == 3
        assert "No space left on device" in lost.describe() and "3 record(s)" in lost.describe()


def test_a_write_cut_short_by_an_error_is_taken_back(tmp_path, monkeypatch):
    # Where no file system can be filled: the error injected at the write itself, after half a line.
    import errno
    import os

    j = Journal.create(tmp_path, name="t")
    j.append({"kind": "note", "n": 0})
    real_write = os.write

    def half_then_eio(fd, data):
        real_write(fd, bytes(data[: len(data) // 2]))
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(os, "write", half_then_eio)
    j.append({"kind": "note", "n": 1})
    monkeypatch.undo()
    j.append({"kind": "note", "n": 2})
    j.close()
    assert read_log(j.path / "log.jsonl") == [{"kind": "note", "n": 0}]
    assert (j.path / "log.jsonl").read_bytes().endswith(b"\n")
    assert not j.lost.disk_full and j.lost.by_kind == {"note": 2} and j.lost.lines_kept == 1


def test_lines_written_from_several_threads_keep_their_chain(tmp_path):
    # a mission writes its steps from worker threads and its events from the loop at the same time
    import threading

    from agent.journal import read_journal

    j = Journal.create(tmp_path, name="t")
    j.begin_flight(1, mission_hash="0" * 16)
    start = threading.Barrier(8)

    def writer(k: int) -> None:
        start.wait()
        for i in range(40):
            j.append({"kind": "event", "event": f"w{k}", "time_s": float(i), "message": "x" * (k + 1)})

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    j.close()
    contents = read_journal(j.path)  # refuses a line whose chain does not follow the line before it
    events = [r for r in contents.records if r.get("kind") == "event"]
    assert len(events) == 8 * 40
    for k in range(8):  # each writer's lines in its own order
        assert [r["time_s"] for r in events if r["event"] == f"w{k}"] == [float(i) for i in range(40)]
