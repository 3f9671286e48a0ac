import json
import math

import numpy as np
import pytest

from agent.journal import Journal, read_log


def test_lines_are_on_disk_as_soon_as_they_are_appended(tmp_path):
    j = Journal.create(tmp_path, name="t")
    j.append({"step": 0, "xy": np.array([1.5, 2.0]), "n": np.int64(3)})
    j.append({"step": 1, "bad": float("nan"), "inf": np.float64(math.inf)})
    # Read while the journal is still open: nothing waits in a buffer.
    records = read_log(j.path / "log.jsonl")
    assert records == [{"step": 0, "xy": [1.5, 2.0], "n": 3}, {"step": 1, "bad": None, "inf": None}]
    j.close()


def test_run_directories_are_never_reused(tmp_path):
    a = Journal.create(tmp_path, name="same")
    b = Journal.create(tmp_path, name="same")
    assert a.path != b.path and a.path.exists() and b.path.exists()
    with pytest.raises(FileExistsError):
        Journal(a.path)


def test_a_torn_last_line_is_skipped(tmp_path):
    j = Journal.create(tmp_path, name="t")
    j.append({"step": 0})
    j.close()
    with open(j.path / "log.jsonl", "a") as f:
        f.write('{"step": 1, "trunc')
    assert read_log(j.path / "log.jsonl") == [{"step": 0}]


def test_summary_is_written_whole(tmp_path):
    j = Journal.create(tmp_path, name="t")
    j.write_summary({"rmse": np.float32(0.25)})
    assert json.loads((j.path / "summary.json").read_text()) == {"rmse": 0.25}
    assert not (j.path / "summary.json.tmp").exists()
