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


def _finished_run(tmp_path: Path) -> Path:
    import yaml

    mission = {
        "budget_s": 30.0,
        "field": {"synthetic": {"seed": 1, "size_m": [20.0, 20.0], "n_patches": 2}},
        "gp": {"grid_cells": 32},
        "output_dir": str(tmp_path / "runs"),
    }
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(mission))
    assert main(["run", str(path), "--quiet"]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    return run


@pytest.mark.parametrize(
    ("linked", "command"),
    [
        ("log.jsonl", "resume"),
        ("mission-flight2.yaml", "resume"),
        ("weed_mean.tif", "export"),
        ("flight.kml", "export"),
    ],
)
def test_a_run_directory_with_a_link_in_it_is_refused_and_the_links_target_untouched(
    linked: str, command: str, tmp_path: Path, capsys
) -> None:
    run = _finished_run(tmp_path)
    target = tmp_path / "elsewhere.txt"
    target.write_text("the user's own file")
    (run / linked).unlink(missing_ok=True)
    (run / linked).symlink_to(target)
    capsys.readouterr()
    args = ["run", "--resume", str(run), "--quiet"] if command == "resume" else ["export", str(run)]
    assert main(args) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert f"holds symbolic links ({linked})" in err and "Traceback" not in err, err
    assert target.read_text() == "the user's own file"


def test_an_out_folder_with_a_link_in_it_is_refused(tmp_path: Path, capsys) -> None:
    out = tmp_path / "report"
    out.mkdir()
    target = tmp_path / "elsewhere.md"
    target.write_text("mine")
    (out / "report.md").symlink_to(target)
    sweep_dir = tmp_path / "sweep"
    sweep_dir.mkdir()
    (sweep_dir / "results.csv").write_text("run_id,status,error,method,field,start_x_m,start_y_m\n")
    assert main(["report", str(sweep_dir), "--out", str(out)]) == 2
    assert "holds symbolic links (report.md)" in " ".join(capsys.readouterr().err.split())
    assert target.read_text() == "mine"
