"""Properties over the mission schema (hypothesis): whatever ``validate`` accepts, ``run`` on the
simulator completes or stops with a clean message, and the fence of an accepted mission admits no
point farther than its margin outside its polygon.

Missions are drawn around a tiny field with a short budget, from values a careless or hostile
file might hold (non-finite, negative, huge, booleans); most are refused, and each one accepted
is flown."""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from shapely.geometry import Point, Polygon

from agent.app.ground import preflight
from agent.cli import main
from agent.config import ConfigError, parse_mission
from agent.failsafe import mission_fence
from agent.stop_reason import StopReason

odd = st.sampled_from([math.inf, -math.inf, math.nan, -1.0, 0.0, 1e9, True])


def number(lo: float, hi: float) -> st.SearchStrategy:
    """A value in the physical range nine times in ten, an odd one else."""
    return st.integers(0, 9).flatmap(lambda k: odd if k == 9 else st.floats(lo, hi, allow_nan=False))


@st.composite
def star_polygon(draw: st.DrawFn) -> list[list[float]]:
    """A simple polygon: vertices at increasing angles around a centre, or one odd vertex."""
    cx, cy = draw(st.floats(-10, 40)), draw(st.floats(-10, 30))
    n = draw(st.integers(3, 7))
    angles = sorted(draw(st.lists(st.floats(0, 2 * math.pi, exclude_max=True), min_size=n, max_size=n, unique=True)))
    radii = draw(st.lists(st.floats(0.0, 40.0), min_size=n, max_size=n))
    vertices = [[cx + r * math.cos(a), cy + r * math.sin(a)] for a, r in zip(angles, radii)]
    if draw(st.booleans()) and draw(st.booleans()):
        vertices[0] = [draw(odd), 0.0]
    return vertices


@st.composite
def missions(draw: st.DrawFn) -> dict:
    failsafe = {"geofence_margin_m": draw(number(0.0, 10.0))}
    if draw(st.booleans()):
        failsafe["fence_polygon_m"] = draw(star_polygon())
    vehicle = {"speed_m_s": draw(number(0.5, 10.0)), "alt_m": draw(number(4.0, 10.0))}
    if draw(st.booleans()):
        vehicle["start_m"] = [draw(number(-5.0, 35.0)), draw(number(-5.0, 25.0))]
    return {
        "name": "prop",
        "budget_s": draw(number(20.0, 40.0)),
        "field": {
            "synthetic": {
                "seed": draw(st.integers(0, 3)),
                "size_m": [draw(st.floats(10.0, 30.0)), draw(st.floats(10.0, 20.0))],
                "n_patches": draw(st.integers(0, 3)),
            }
        },
        "accounting": draw(st.sampled_from(["serial", "overlapped"])),
        "gp": {"grid_cells": 32, "refit_every": draw(st.integers(1, 10))},
        "vehicle": vehicle,
        "camera": {"fov_deg": draw(number(20.0, 60.0)), "cells_per_side": draw(st.sampled_from([None, 1, 2]))},
        "planner": {
            "kind": draw(st.sampled_from(["ipp", "lawnmower", "random"])),
            "objective": draw(st.sampled_from(["weed", "paper"])),
            "horizon": draw(st.integers(1, 4)),
            "lambda_cost": draw(number(0, 1)),
            "lawnmower": {"overlap": draw(number(0.0, 0.5))},
        },
        "failsafe": failsafe,
    }


def admitted_outside(mission, area, rng: np.random.Generator) -> list[tuple[float, float, float]]:
    """Points the fence admits that lie farther than its margin outside its polygon (by shapely)."""
    fence = mission_fence(mission, area)
    poly = Polygon(fence.polygon_xy_m)
    xs = [x for x, _ in fence.polygon_xy_m]
    ys = [y for _, y in fence.polygon_xy_m]
    reach = fence.margin_m + 20.0
    points = np.column_stack(
        [rng.uniform(min(xs) - reach, max(xs) + reach, 3000), rng.uniform(min(ys) - reach, max(ys) + reach, 3000)]
    )
    bad = []
    for x, y in points:
        if fence.violation(float(x), float(y), mission.vehicle.alt_m) is None:
            d = poly.distance(Point(x, y)) if poly.is_valid else poly.exterior.distance(Point(x, y))
            if d > fence.margin_m + 1e-6 and not poly.contains(Point(x, y)):
                bad.append((float(x), float(y), float(d)))
    return bad


@pytest.mark.slow
@settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(data=missions())
def test_what_validate_accepts_run_flies_and_its_fence_holds(data: dict) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        data = {**data, "output_dir": str(folder / "runs")}
        try:
            mission = parse_mission(data)
            area = preflight(mission, output_dir=mission.output_dir, create=False).area
        except ConfigError as exc:
            assert exc.problems and all(p.strip() and "\n" not in p for p in exc.problems)
            event("refused: " + exc.problems[0].split(":")[0][:40])
            return
        event("flown")
        assert not admitted_outside(mission, area, np.random.default_rng(0))
        path = folder / "m.yaml"
        path.write_text(yaml.safe_dump(data))
        rc = main(["validate", str(path)])
        assert rc == 0
        rc = main(["run", str(path), "--quiet"])
        assert rc == 0
        (run,) = (folder / "runs").iterdir()
        summary = yaml.safe_load((run / "summary.json").read_text())
        descent_s = max(mission.vehicle.levels_m) / mission.vehicle.climb_m_s
        assert summary["budget_used_s"] <= mission.budget_s + descent_s + 1.0
        # a baseline's route may end before the budget does: which comes first depends on the compute
        # time serial accounting charges, and so on the machine
        assert summary["stop_reason"] in (
            StopReason.BUDGET,
            StopReason.RETURN_RESERVE,
            StopReason.MAP_COMPLETE,
            StopReason.LAWNMOWER_COMPLETE,
            StopReason.RANDOM_COMPLETE,
        )


@settings(max_examples=200, deadline=None, derandomize=True)
@given(vertices=star_polygon(), margin=number(0.0, 10.0))
def test_no_accepted_fence_admits_a_point_outside_polygon_plus_margin(vertices, margin) -> None:
    # The fence section alone, over many more polygons than the missions above fly.
    from agent.geo import Geofence

    try:
        m = parse_mission({"failsafe": {"fence_polygon_m": vertices, "geofence_margin_m": margin}})
    except ConfigError:
        return
    f = m.failsafe
    assert f.fence_polygon_m is not None
    fence = Geofence(tuple((float(x), float(y)) for x, y in f.fence_polygon_m), margin_m=f.geofence_margin_m)
    poly = Polygon(fence.polygon_xy_m)
    rng = np.random.default_rng(1)
    xs, ys = zip(*fence.polygon_xy_m)
    for x, y in zip(rng.uniform(min(xs) - 30, max(xs) + 30, 400), rng.uniform(min(ys) - 30, max(ys) + 30, 400)):
        if fence.violation(float(x), float(y), 7.0) is None:
            assert poly.distance(Point(x, y)) <= fence.margin_m + 1e-6, (vertices, margin, x, y)
