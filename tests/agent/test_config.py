from pathlib import Path

import pytest
import yaml

from agent.config import ConfigError, MissionConfig, load_mission, parse_mission

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "missions"


def problems(data) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_mission(data)
    return info.value.problems


def test_defaults_are_the_papers():
    m = load_mission(None)
    assert m.vehicle.alt_m == 7.0 and m.vehicle.speed_m_s == 2.0
    assert m.camera.fov_deg == 33.0 and m.budget_s == 2400.0
    assert m.planner.horizon == 4 and m.planner.lambda_cost == 0.15 and m.planner.lambda_visit == 400.0
    assert m.gp.refit_every == 10 and m.gp.jitter == 1e-6
    assert m.representation.kind == "quadtree" and m.planner.kind == "ipp"
    assert m.accounting == "serial"
    assert m.field.synthetic is not None and m.field.image is None


def test_default_example_file_matches_the_embedded_default():
    from_file = load_mission(EXAMPLES / "default.yaml").model_dump(exclude={"output_dir"})
    assert from_file == MissionConfig().model_dump(exclude={"output_dir"})


@pytest.mark.parametrize(
    "data, key, hint",
    [
        ({"bogus": 1}, "bogus", "allowed keys"),
        ({"vehicle": {"sped_m_s": 2}}, "sped_m_s", "speed_m_s"),
        ({"vehicle": {"speed_m_s": -1}}, "vehicle.speed_m_s", "greater than 0"),
        ({"vehicle": {"speed_m_s": 0}}, "vehicle.speed_m_s", "greater than 0"),
        ({"budget_s": 0}, "budget_s", "greater than 0"),
        ({"budget_s": -5}, "budget_s", "greater than 0"),
        ({"camera": {"fov_deg": 180}}, "camera.fov_deg", "[1, 120]"),
        ({"camera": {"fov_deg": 0}}, "camera.fov_deg", "[1, 120]"),
        ({"vehicle": {"alt_m": "high"}}, "vehicle.alt_m", "valid number"),
        ({"planner": {"kind": "astar"}}, "planner.kind", "'ipp', 'lawnmower', 'oracle' or 'random'"),
        ({"accounting": "lazy"}, "accounting", "'serial' or 'overlapped'"),
        ({"field": {"image": "a.png", "synthetic": {}}}, "field", "not both"),
        ({"field": {"gsd_m": -0.01, "image": "a.png"}}, "field.gsd_m", "greater than or equal to 0.001"),
        ({"gp": {"grid_cells": 100}}, "gp.grid_cells", "32"),
        ({"planner": {"lawnmower": {"overlap": 1.0}}}, "planner.lawnmower.overlap", "less than 1"),
        (
            {"field": {"synthetic": {"regime": "clumpy"}}},
            "field.synthetic.regime",
            "'patchy', 'dispersed', 'one_dominant', 'sparse' or 'uniform'",
        ),
        ({"field": {"image": "a.png", "closing_m": 0}}, "field.closing_m", "greater than 0"),
        ({"vehicle": {"altitudes_m": []}}, "vehicle.altitudes_m", "at least one altitude"),
        ({"vehicle": {"altitudes_m": [7, 7]}}, "vehicle.altitudes_m", "distinct"),
        ({"vehicle": {"alt_m": 10, "altitudes_m": [7, 14]}}, "vehicle", "must be one of altitudes_m"),
        ({"vehicle": {"altitudes_m": [7, 40]}}, "vehicle.altitudes_m", "outside failsafe altitude limits"),
        (
            {"vehicle": {"altitudes_m": [7, 14]}, "planner": {"objective": "paper"}},
            "vehicle.altitudes_m",
            "plans at one altitude",
        ),
        ({"metrics": {"detect_alt_m": 5}}, "metrics.detect_alt_m", "below the lowest altitude"),
        ({"camera": {"noise_model": {"kind": "cubic"}}}, "camera.noise_model.kind", "'linear' or 'saturating'"),
        (
            {"vehicle": {"altitudes_m": [2, 7]}, "camera": {"noise_model": {"slope": 2.0}}},
            "camera.noise_model",
            "noise scale <= 0 at 2.0 m",
        ),
    ],
)
def test_bad_values_name_key_value_and_what_is_allowed(data, key, hint):
    found = problems(data)
    assert len(found) == 1, found
    assert key in found[0] and hint in found[0], found[0]


def test_several_problems_are_reported_together():
    found = problems({"budget_s": -1, "vehicle": {"speed_m_s": 0}})
    assert len(found) == 2


def test_not_a_mapping():
    assert "mapping" in problems([1, 2])[0]


def test_bad_yaml_names_the_line(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("budget_s: 10\nvehicle: [oops\n")
    with pytest.raises(ConfigError) as info:
        load_mission(p)
    assert "line" in str(info.value) and str(p) in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_mission(tmp_path / "nope.yaml")


def test_image_path_is_relative_to_the_mission_file(tmp_path):
    sub = tmp_path / "m"
    sub.mkdir()
    (sub / "m.yaml").write_text(yaml.safe_dump({"field": {"image": "../f.png", "gsd_m": 0.01}}))
    m = load_mission(sub / "m.yaml")
    assert m.field.image == (tmp_path / "f.png").resolve()


def test_resolved_yaml_round_trips(tmp_path):
    m = load_mission(EXAMPLES / "small_synthetic.yaml")
    p = tmp_path / "resolved.yaml"
    p.write_text(m.to_yaml())
    assert load_mission(p) == m


def test_synthetic_regime_keeps_only_the_weed_keys_given():
    plain = parse_mission({}).field
    assert plain.closing_m is None
    s = plain.synthetic
    assert s.regime is None and (s.n_patches, s.patch_radius_m, s.weed_density) == (12, 3.0, 0.3)
    assert s.weed_overrides() == {"n_patches": 12, "patch_radius_m": 3.0, "weed_density": 0.3}
    m = parse_mission({"field": {"synthetic": {"regime": "sparse", "n_patches": 7, "weed_density": None}}})
    s = m.field.synthetic
    assert s.regime == "sparse" and s.weed_overrides() == {"n_patches": 7}
    assert (s.patch_radius_m, s.weed_density) == (None, None)  # null: the regime's


def test_a_regime_mission_round_trips_through_its_resolved_yaml(tmp_path):
    m = parse_mission({"field": {"synthetic": {"regime": "one_dominant", "patch_radius_m": 0.8}}})
    dumped = yaml.safe_load(m.to_yaml())["field"]["synthetic"]
    assert dumped["n_patches"] is None and dumped["weed_density"] is None and dumped["patch_radius_m"] == 0.8
    p = tmp_path / "resolved.yaml"
    p.write_text(m.to_yaml())
    again = load_mission(p)
    assert again == m and again.field.synthetic.weed_overrides() == {"patch_radius_m": 0.8}
    # a regime set on a copy of a default section: the defaults it was filled with are not "given"
    copy = parse_mission({}).field.synthetic.model_copy(update={"regime": "uniform"})
    assert copy.weed_overrides() == {} and copy.model_dump()["n_patches"] is None


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_example_mission_validates(path):
    mission = load_mission(path)
    assert mission.name


def test_a_key_given_twice_is_refused_with_both_lines(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("budget_s: 30\nvehicle:\n  alt_m: 7\nbudget_s: 3000\n")
    with pytest.raises(ConfigError, match="key 'budget_s' is given twice in one mapping, at lines 1 and 4"):
        load_mission(p)


def test_anchors_within_bounds_and_merge_keys_still_work(tmp_path):
    # An anchor reused, and a merge key overridden by the mapping's own key: neither is a duplicate.
    p = tmp_path / "m.yaml"
    p.write_text(
        "budget_s: &b 60\nstop_when: {}\nfield:\n  synthetic: &s {seed: 1, size_m: [30, 20]}\n"
        "vehicle:\n  <<: {alt_m: 9, speed_m_s: 3}\n  alt_m: 7\n"
    )
    m = load_mission(p)
    assert m.budget_s == 60 and m.vehicle.alt_m == 7 and m.vehicle.speed_m_s == 3
    assert m.field.synthetic.size_m == (30.0, 20.0)


def test_an_alias_bomb_is_refused_before_it_is_built(tmp_path):
    from agent.config import MAX_YAML_NODES, parse_yaml

    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 9)]  # 10^9 nodes expanded
    with pytest.raises(yaml.YAMLError, match=f"more than {MAX_YAML_NODES} nodes"):
        parse_yaml("\n".join(lines))


@pytest.mark.parametrize(
    "data, key",
    [
        ({"seed": True}, "seed"),
        ({"vehicle": {"start_m": [1.0, False]}}, "vehicle.start_m"),
        ({"failsafe": {"fence_polygon_m": [[0, 0], [True, 0], [20, 20]]}}, "failsafe.fence_polygon_m"),
    ],
)
def test_a_boolean_is_not_a_number(data, key):
    (found,) = problems(data)
    assert found.startswith(f"{key}: ") and "not a boolean" in found


def test_booleans_where_booleans_belong_are_kept():
    assert parse_mission({"gp": {"hyper": {"background": True}}}).gp.hyper.background is True


def test_a_missions_identity_is_what_its_run_directories_were_journaled_under():
    # the default mission's hash as the first journals wrote it: a run directory of it continues
    assert parse_mission({}).identity_hash() == "d51a9bc32f31995d"
    # a MAP mission does not depend on the sampler's settings; a sampling one does
    assert parse_mission({"gp": {"hyper": {"nuts": {"num_samples": 50}}}}).identity_hash() == "d51a9bc32f31995d"
    nuts = parse_mission({"gp": {"hyper": {"method": "nuts"}}}).identity_hash()
    assert nuts != parse_mission({"gp": {"hyper": {"method": "nuts", "nuts": {"num_samples": 50}}}}).identity_hash()
    # a flight's own keys do not make it another mission
    assert parse_mission({"budget_s": 60.0, "autopilot": {"connect": "udpin:0.0.0.0:14550"}}).identity_hash() == (
        "d51a9bc32f31995d"
    )


def test_a_margin_is_none_or_at_least_a_millimetre():
    # geometry cannot grow a polygon by a denormal distance (it comes back empty): refused, not flown
    for key in ({"failsafe": {"geofence_margin_m": 2.2e-313}}, {"failsafe": {"geofence_margin_m": 1e-4}}):
        with pytest.raises(ConfigError, match="expected 0 \\(no margin\\) or at least 0.001 m"):
            parse_mission(key)
    assert parse_mission({"failsafe": {"geofence_margin_m": 0.0}}).failsafe.geofence_margin_m == 0.0
    assert parse_mission({"failsafe": {"geofence_margin_m": 0.001}}).failsafe.geofence_margin_m == 0.001


def test_the_memory_cap_is_no_part_of_the_missions_identity() -> None:
    """``gp.max_memory_mb`` is the companion computer's: each battery of one mission may have its own."""
    assert parse_mission({"gp": {"max_memory_mb": 900}}).identity_hash() == parse_mission({}).identity_hash()
    assert parse_mission({"gp": {"grid_cells": 64}}).identity_hash() != parse_mission({}).identity_hash()
