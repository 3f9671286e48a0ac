"""Fuzzing the readers of what the agent is given besides the mission file: the journal, a
sweep's results table, a sweep file, an image file from a camera's folder and the sim command's
numbers. Each must give a clear refusal (its own error type) or a correct result, never another
exception."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.camera.exif import read_image_file
from agent.camera.frame import FrameError
from agent.cli import _home, _speedup, main
from agent.config import ConfigError
from agent.journal import JournalError, read_journal
from agent.lab.results import ResultsError, read_table, write_table
from agent.lab.sweepfile import parse_sweep

FUZZ = settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))


@pytest.fixture(scope="module")
def a_log(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """The log of a short real run."""
    tmp = tmp_path_factory.mktemp("fuzz-run")
    mission = {
        "budget_s": 25.0,
        "field": {"synthetic": {"seed": 1, "size_m": [20.0, 20.0], "n_patches": 2}},
        "gp": {"grid_cells": 32},
        "output_dir": str(tmp / "runs"),
    }
    (tmp / "m.yaml").write_text(yaml.safe_dump(mission))
    assert main(["run", str(tmp / "m.yaml"), "--quiet"]) == 0
    (run,) = (tmp / "runs").iterdir()
    return (run / "log.jsonl").read_bytes()


@FUZZ
@given(data=st.data())
def test_the_journal_reader_refuses_or_reads_any_damage(a_log: bytes, data: st.DataObject, tmp_path_factory) -> None:
    damaged = bytearray(a_log)
    for _ in range(data.draw(st.integers(1, 4))):
        kind = data.draw(st.sampled_from(["flip", "cut", "insert", "swap"]))
        at = data.draw(st.integers(0, max(0, len(damaged) - 1)))
        if kind == "flip":
            damaged[at] = data.draw(st.integers(0, 255))
        elif kind == "cut":
            del damaged[at : at + data.draw(st.integers(1, 200))]
        elif kind == "insert":
            damaged[at:at] = data.draw(st.binary(min_size=1, max_size=40))
        else:
            lines = bytes(damaged).split(b"\n")
            i, j = data.draw(st.integers(0, len(lines) - 1)), data.draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
            damaged = bytearray(b"\n".join(lines))
    path = tmp_path_factory.mktemp("fuzz-log") / "log.jsonl"
    path.write_bytes(bytes(damaged))
    try:
        contents = read_journal(path)
    except JournalError as exc:
        assert "\n" not in str(exc)
        return
    # read: what it hands over is what the run wrote, line for line (a log cut at a line's end
    # reads as the lines before the cut); a changed record never reads as another
    original = [json.loads(line) for line in a_log.decode().splitlines()]
    original = [{k: v for k, v in r.items() if k != "chain"} for r in original]
    assert contents.records == original[: len(contents.records)]


@FUZZ
@given(
    cells=st.lists(
        st.lists(st.one_of(st.text(max_size=8), st.floats(allow_nan=True), st.integers()), max_size=9),
        max_size=6,
    ),
    header=st.lists(
        st.sampled_from(
            [
                "run_id",
                "status",
                "error",
                "method",
                "field",
                "start_x_m",
                "start_y_m",
                "t80_s",
                "weed_coverage_pct",
                "seed",
                "budget_s",
            ]
        ),
        max_size=11,
    ),  # fmt: skip
)
def test_the_results_table_reader_refuses_or_reads(cells, header, tmp_path_factory) -> None:
    import csv

    path = tmp_path_factory.mktemp("fuzz-table") / "results.csv"
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(cells)
    try:
        rows = read_table(path)
    except ResultsError as exc:
        assert "\n" not in str(exc)
        return
    for row in rows:
        assert row["status"] in ("ok", "failed", None)
        for key in ("t80_s", "weed_coverage_pct", "start_x_m"):
            value = row.get(key)
            assert value is None or (isinstance(value, (int, float)) and np.isfinite(value))
    write_table(path, rows)  # what was read writes back


SWEEP_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-5, 10**9), st.floats(allow_nan=True), st.text(max_size=12),
    st.lists(st.one_of(st.integers(-3, 300), st.text(max_size=5), st.floats()), max_size=4),
)  # fmt: skip


@FUZZ
@given(
    sweep=st.fixed_dictionaries(
        {},
        optional={
            "name": SWEEP_VALUES,
            "axes": st.dictionaries(
                st.sampled_from(["seed", "budget_s", "planner.kind", "gp.grid_cells", "output_dir", "nope.key", ""]),
                st.one_of(st.lists(SWEEP_VALUES, max_size=4), SWEEP_VALUES),
                max_size=3,
            ),
            "starts": st.one_of(SWEEP_VALUES, st.fixed_dictionaries({"random": SWEEP_VALUES, "seed": SWEEP_VALUES})),
            "run_timeout_s": SWEEP_VALUES,
            "zip": st.one_of(SWEEP_VALUES, st.lists(st.dictionaries(st.sampled_from(["seed", "budget_s"]),
                                                                  st.lists(SWEEP_VALUES, max_size=3)), max_size=2)),
        },
    )
)  # fmt: skip
def test_a_sweep_file_is_refused_or_planned(sweep) -> None:
    base = {"budget_s": 20.0, "field": {"synthetic": {"seed": 1, "size_m": [20.0, 20.0]}}, "gp": {"grid_cells": 32}}
    try:
        plan = parse_sweep({"base": base, **sweep}, base_dir=Path("."))
    except ConfigError as exc:
        assert exc.problems and all(p.strip() for p in exc.problems)
        return
    assert 1 <= len(plan.runs) <= 100_000


@FUZZ
@given(blob=st.binary(max_size=400), prefix=st.sampled_from([b"", b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"GIF89a"]))
def test_a_camera_file_is_a_frame_error_or_an_image(blob: bytes, prefix: bytes, tmp_path_factory) -> None:
    path = tmp_path_factory.mktemp("fuzz-image") / "IMG_0001.png"
    path.write_bytes(prefix + blob)
    try:
        image = read_image_file(path)
    except FrameError as exc:
        assert str(exc)
        return
    assert image.image.ndim == 3 and image.image.shape[2] == 3 and image.image.dtype == np.uint8


@FUZZ
@given(text=st.one_of(st.text(max_size=20), st.sampled_from(["1e9", "nan", "-0", "inf", "1e-300", "100", "0.5"])))
def test_the_sim_commands_numbers_are_refused_or_physical(text: str) -> None:
    for parse in (_speedup, _home):
        try:
            value = parse(text)
        except argparse.ArgumentTypeError as exc:
            assert str(exc)
            continue
        numbers = value if isinstance(value, tuple) else (value,)
        assert all(np.isfinite(v) for v in numbers)
        if parse is _speedup:
            assert 0 < value <= 100  # type: ignore[operator]


@FUZZ
@given(
    shape=st.tuples(st.integers(0, 6), st.integers(0, 6)),
    fill=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.just(0.1)),
    cell=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.just(0.5)),
    origin=st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=3),
    cut=st.one_of(st.none(), st.integers(0, 400)),
)
def test_a_run_directorys_maps_are_refused_or_read(shape, fill, cell, origin, cut, tmp_path_factory) -> None:
    from agent.export.run import ExportError, _maps

    run_dir = tmp_path_factory.mktemp("fuzz-maps")
    np.savez_compressed(
        run_dir / "maps.npz",
        posterior_mean=np.full(shape, fill),
        posterior_variance=np.full(shape, 0.01),
        field_mask=np.ones(shape, dtype=bool),
        grid_origin_m=np.asarray(origin, dtype=float),
        grid_cell_m=np.float64(cell),
    )
    if cut is not None:
        data = (run_dir / "maps.npz").read_bytes()
        (run_dir / "maps.npz").write_bytes(data[: min(cut, len(data))])
    try:
        grid, mean, var, mask, _ = _maps(run_dir)
    except ExportError as exc:
        assert "\n" not in str(exc)
        return
    assert mean.shape == grid.shape and mask.any() and np.isfinite(mean[mask]).all()
    assert 1e-3 <= grid.cell_m <= 100.0
