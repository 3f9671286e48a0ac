import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from agent.config import ConfigError
from agent.lab.sweepfile import check_key, load_sweep, parse_sweep, run_id, set_path

SHARED_000 = Path(__file__).resolve().parents[4] / "shared" / "data" / "weedmap" / "000_gt.png"
BASE = {
    "budget_s": 30.0,
    "field": {"synthetic": {"seed": 1, "size_m": [30.0, 30.0], "n_patches": 4}},
    "gp": {"grid_cells": 32},
}


def problems(data, tmp_path=Path(".")) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_sweep(data, base_dir=tmp_path)
    return info.value.problems


def test_axes_expand_to_their_cross_product_with_random_starts():
    plan = parse_sweep(
        {
            "base": BASE,
            "axes": {"planner.kind": ["ipp", "lawnmower"], "seed": [0, 1, 2]},
            "starts": {"random": 4, "seed": 3},
        },
        base_dir=Path("."),
    )
    assert len(plan.runs) == 2 * 3 * 4
    assert len({r.run_id for r in plan.runs}) == len(plan.runs)
    starts = {r.start_m for r in plan.runs}
    assert len(starts) == 4  # the same start points for every combination on one field
    assert all(0 <= x <= 30 and 0 <= y <= 30 for x, y in starts)
    assert {r.method for r in plan.runs} == {"ipp/quadtree", "lawnmower"}
    assert all(r.mission.budget_s == 30.0 and r.mission.gp.grid_cells == 32 for r in plan.runs)
    assert plan.axis_keys == ["planner.kind", "seed", "vehicle.start_m"]


def test_zip_groups_vary_together():
    plan = parse_sweep(
        {
            "base": BASE,
            "axes": {"planner.kind": ["ipp", "lawnmower"]},
            "zip": [{"budget_s": [20, 40, 60], "seed": [5, 6, 7]}],
        },
        base_dir=Path("."),
    )
    assert len(plan.runs) == 6
    assert {(r.mission.budget_s, r.mission.seed) for r in plan.runs} == {(20, 5), (40, 6), (60, 7)}


def test_a_section_axis_and_a_key_inside_it_combine():
    plan = parse_sweep(
        {
            "base": BASE,
            "axes": {
                "field": [{"synthetic": {"size_m": [40, 30]}}, {"synthetic": {"size_m": [50, 30]}}],
                "field.synthetic.seed": [1, 2],
            },
        },
        base_dir=Path("."),
    )
    fields = {(tuple(r.mission.field.synthetic.size_m), r.mission.field.synthetic.seed) for r in plan.runs}
    assert fields == {((40, 30), 1), ((40, 30), 2), ((50, 30), 1), ((50, 30), 2)}
    # synthetic seeds are replicates of one field family
    assert {r.field_label for r in plan.runs} == {"synthetic default 40x30 m", "synthetic default 50x30 m"}


def test_the_same_mission_twice_is_one_run_and_baselines_ignore_the_representation():
    plan = parse_sweep(
        {"base": BASE, "axes": {"planner.kind": ["ipp", "lawnmower"], "representation.kind": ["quadtree", "voronoi"]}},
        base_dir=Path("."),
    )
    assert sorted(r.method for r in plan.runs) == ["ipp/quadtree", "ipp/voronoi", "lawnmower"]


def test_run_ids_follow_the_resolved_mission_not_its_name():
    a = parse_sweep({"name": "a", "base": BASE, "axes": {"seed": [0]}}, base_dir=Path(".")).runs[0]
    b = parse_sweep({"name": "b", "base": BASE, "axes": {"seed": [0]}}, base_dir=Path(".")).runs[0]
    c = parse_sweep({"name": "a", "base": BASE, "axes": {"seed": [1]}}, base_dir=Path(".")).runs[0]
    assert a.run_id == b.run_id == run_id(a.mission)
    assert c.run_id != a.run_id
    assert a.mission.name == f"a-{a.run_id[:8]}"


@pytest.mark.parametrize(
    ("sweep", "expected"),
    [
        ({"axes": {"planer.kind": ["ipp"]}}, "axis 'planer.kind': unknown mission key 'planer'"),
        ({"axes": {"planner.knd": ["ipp"]}}, "unknown mission key 'knd' in 'planner'"),
        ({"axes": {"seed": []}}, "axis 'seed': an empty list of values"),
        ({"axes": {"seed": 3}}, "axes.seed: 3 is not allowed"),
        (
            {"axes": {"planner.kind": ["ipp", "jet"]}},
            "axis 'planner.kind', value 'jet': planner.kind: 'jet' is not allowed",
        ),
        ({"axes": {"budget_s": [100, -5]}}, "axis 'budget_s', value -5: budget_s: -5 is not allowed"),
        ({"axes": {"vehicle.alt_m.x": [1]}}, "'vehicle.alt_m' is a value, not a section"),
        ({"zip": [{"seed": [1, 2], "budget_s": [10]}]}, "zip group 1: axes of different lengths"),
        ({"axes": {"seed": [1]}, "zip": [{"seed": [2]}]}, "given twice"),
        ({"axes": {"vehicle.start_m": [[1, 1]]}, "starts": {"random": 2}}, "either this axis or 'starts'"),
        ({"axes": {"vehicle.start_m": [[100, 1]]}}, "vehicle.start_m [100.0, 1.0] is outside the field"),
        ({"starts": {"random": 0}}, "starts.random: 0 is not allowed"),
        ({"bogus": 1}, "unknown key 'bogus'"),
        ({"base": {"budget_s": "long"}}, "base mission: budget_s: 'long' is not allowed"),
        ({"base": "missing.yaml"}, "no such file"),
    ],
)
def test_bad_sweep_files_are_refused_naming_the_axis_and_the_value(sweep, expected, tmp_path):
    data = {"base": BASE, **sweep}
    found = problems(data, tmp_path)
    assert any(expected in p for p in found), found


def test_paths_in_axis_values_are_relative_to_the_sweep_file(tmp_path):
    (tmp_path / "missions").mkdir()
    (tmp_path / "missions" / "base.yaml").write_text(yaml.safe_dump({"budget_s": 30.0}))
    sweep = tmp_path / "study.yaml"
    sweep.write_text(yaml.safe_dump({"base": "missions/base.yaml", "axes": {"field.image": ["nowhere.png"]}}))
    with pytest.raises(ConfigError) as info:
        load_sweep(sweep)
    assert str(tmp_path / "nowhere.png") in str(info.value)


@pytest.mark.skipif(not SHARED_000.is_file(), reason="needs ../shared/data/weedmap/000_gt.png")
def test_random_starts_on_an_image_field_lie_in_the_field():
    from agent.config import parse_mission
    from sim.world import load_field

    base = {"field": {"image": str(SHARED_000)}, "budget_s": 60.0}
    plan = parse_sweep({"base": base, "starts": {"random": 5, "seed": 0}}, base_dir=Path("."))
    field = load_field(parse_mission(base))
    assert len(plan.runs) == 5
    assert field.contains([r.start_m for r in plan.runs]).all()
    assert {r.field_label for r in plan.runs} == {"000_gt"}


def test_keys_and_paths():
    assert check_key("planner.kind") is None
    assert check_key("representation.voronoi.n_cells") is None  # a free-form section
    assert "allowed keys" in check_key("nope")
    assert set_path({"a": {"b": 1}}, "a.c.d", 2) == {"a": {"b": 1, "c": {"d": 2}}}


def test_the_cli_lists_a_plan_and_refuses_a_bad_sweep_without_a_traceback(tmp_path):
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump({"base": BASE, "axes": {"seed": [0, 1, 2]}}))
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"base": BASE, "axes": {"planner.kind": ["ipp", "glider"]}}))
    cmd = [sys.executable, "-m", "agent.cli", "sweep"]
    ok = subprocess.run(
        [*cmd, str(good), "--plan", "--out", str(tmp_path / "out")], capture_output=True, text=True, check=False
    )
    assert ok.returncode == 0, ok.stderr
    assert "3 runs, 0 finished" in ok.stderr
    refused = subprocess.run([*cmd, str(bad), "--plan"], capture_output=True, text=True, check=False)
    assert refused.returncode == 2
    assert "axis 'planner.kind', value 'glider'" in refused.stderr
    assert "Traceback" not in refused.stderr


def test_a_budget_is_a_condition_of_the_field_not_a_method():
    plan = parse_sweep(
        {"base": BASE, "axes": {"planner.kind": ["ipp", "lawnmower"], "budget_s": [30, 60]}}, base_dir=Path(".")
    )
    assert {r.method for r in plan.runs} == {"ipp/quadtree", "lawnmower"}
    assert {r.field_label for r in plan.runs} == {"synthetic default 30x30 m, 30 s", "synthetic default 30x30 m, 60 s"}
    one = parse_sweep({"base": BASE, "axes": {"planner.kind": ["ipp"], "budget_s": [30]}}, base_dir=Path("."))
    assert {r.field_label for r in one.runs} == {"synthetic default 30x30 m"}


def test_the_objective_is_compared_for_the_ipp_and_ignored_by_the_baselines():
    plan = parse_sweep(
        {"base": BASE, "axes": {"planner.kind": ["ipp", "lawnmower"], "planner.objective": ["paper", "weed"]}},
        base_dir=Path("."),
    )
    assert sorted(r.method for r in plan.runs) == [
        "ipp/quadtree objective=paper",
        "ipp/quadtree objective=weed",
        "lawnmower",
    ]


SWEEPS = sorted((Path(__file__).resolve().parents[3] / "examples" / "sweeps").glob("*.yaml"))


@pytest.mark.parametrize("path", SWEEPS, ids=[p.stem for p in SWEEPS])
def test_every_example_sweep_plans(path):
    if "weedmap" in path.read_text() or "000_gt" in path.read_text():
        if not SHARED_000.is_file():
            pytest.skip("needs ../shared/data/weedmap/000_gt.png")
    plan = load_sweep(path)
    assert plan.name == path.stem and len(plan.runs) >= 20
    assert len({r.run_id for r in plan.runs}) == len(plan.runs)


AREA_BASE = {
    "budget_s": 60.0,
    "area": {"vertices_m": [[0, 0], [40, 0], [46, 24], [16, 30], [0, 18]]},
    "world": {"synthetic": {"seed": 2}},
    "gp": {"grid_cells": 32},
}
POND = {"vertices_m": [[17, 9], [24, 9], [24, 16], [17, 16]]}


def test_an_area_axis_draws_starts_in_each_area_and_labels_it_as_the_field(tmp_path):
    import shapely

    plan = parse_sweep(
        {
            "base": AREA_BASE,
            "axes": {
                "planner.kind": ["ipp", "lawnmower"],
                "area.exclusions": [[], [POND]],
            },
            "starts": {"random": 3, "seed": 0},
        },
        base_dir=tmp_path,
    )
    assert len(plan.runs) == 2 * 2 * 3
    assert {r.method for r in plan.runs} == {"ipp/quadtree", "lawnmower"}  # the area is the field, not the method
    assert len({r.field_label for r in plan.runs}) == 2
    pond = shapely.Polygon(POND["vertices_m"]).buffer(2.0)  # grown by the default margin
    outline = shapely.Polygon(AREA_BASE["area"]["vertices_m"])
    for r in plan.runs:
        start = shapely.Point(r.start_m)
        assert outline.covers(start)
        if r.mission.area is not None and r.mission.area.exclusions:
            assert not pond.contains(start)


def test_a_sweep_over_an_area_with_no_world_is_refused(tmp_path):
    base = {k: v for k, v in AREA_BASE.items() if k != "world"}
    found = problems({"base": base, "axes": {"planner.kind": ["lawnmower"]}}, tmp_path)
    assert any("no 'world:' under it" in p for p in found)


def test_an_area_run_flies_in_a_sweep_worker():
    from agent.lab.run import fly_run

    plan = parse_sweep({"base": {**AREA_BASE, "area": {**AREA_BASE["area"], "exclusions": [POND]}},
                        "axes": {"planner.kind": ["lawnmower"]}}, base_dir=Path("."))  # fmt: skip
    (run,) = plan.runs
    outcome = fly_run(run.mission.to_yaml(), 300.0)
    assert outcome["status"] == "ok", outcome["error"]
    figures = outcome["figures"]
    assert figures["steps"] > 5 and figures["weed_coverage_pct"] > 0  # measured against the world under the area


def test_a_sweep_of_a_hundred_million_runs_is_refused_before_it_is_built(tmp_path):
    axes = {
        "seed": list(range(100)),
        "budget_s": [100.0 + i for i in range(100)],
        "vehicle.speed_m_s": [1.0 + i / 100 for i in range(100)],
        "gp.jitter": [1e-6 * (i + 1) for i in range(100)],
    }
    # refused from the axes' lengths, before a value is checked (the 10^8 combinations would fill memory)
    found = problems({"base": BASE, "axes": axes}, tmp_path)
    assert found == ["the sweep expands to 100000000 runs; at most 100000 are allowed"]


@pytest.mark.parametrize(
    ("sweep", "needle"),
    [
        ({"axes": {"output_dir": ["a", "b"]}}, "axis 'output_dir': it cannot change a run"),
        ({"axes": {"name": ["a", "b"]}}, "axis 'name': it cannot change a run"),
        ({"starts": {"random": 2, "seed": -1}}, "starts.seed: -1 is not allowed"),
    ],
)
def test_an_axis_or_start_seed_that_cannot_make_runs_is_refused(sweep, needle, tmp_path):
    found = problems({"base": BASE, **sweep}, tmp_path)
    assert any(needle in p for p in found), found
