"""``--out`` given a file (or a folder under one) is refused in one line by every command that writes."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.cli import main

SHARED_000 = Path(__file__).resolve().parents[3] / "shared" / "data" / "weedmap" / "000_gt.png"
EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.parametrize("under", [False, True])
@pytest.mark.parametrize("command", ["sweep", "report", "represent"])
def test_an_out_that_is_a_file_is_refused(command: str, under: bool, tmp_path: Path, capsys) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    out = blocker / "inside" if under else blocker
    sweep_dir = tmp_path / "sweep"
    (sweep_dir / "runs").mkdir(parents=True)
    (sweep_dir / "results.csv").write_text("run_id,status\n")
    args = {
        "sweep": ["sweep", str(EXAMPLES / "sweeps" / "planners_000.yaml")],
        "report": ["report", str(sweep_dir)],
        "represent": ["represent", str(SHARED_000)],
    }[command]
    assert main([*args, "--out", str(out)]) == 2
    err = " ".join(capsys.readouterr().err.split())
    needle = "is a file, so no folder can be made under it" if under else "exists and is not a directory"
    assert needle in err and "Traceback" not in err, err
    assert blocker.read_text() == "not a folder"
