"""The altitude noise models: 1 at the reference altitude, growing with height, bad input refused."""

from __future__ import annotations

import math

import pytest

from agent.camera.noise import NoiseModel


def test_linear_model_is_one_at_the_reference_and_grows_linearly() -> None:
    model = NoiseModel(kind="linear", ref_alt_m=7.0, slope=1.0)
    assert model.scale(7.0) == pytest.approx(1.0)
    assert model.scale(14.0) == pytest.approx(2.0)
    assert model.scale(21.0) == pytest.approx(3.0)
    assert NoiseModel(kind="linear", slope=0.5).scale(21.0) == pytest.approx(2.0)
    assert NoiseModel(kind="linear", slope=0.0).scale(21.0) == 1.0


def test_saturating_model_follows_popovic_and_levels_off() -> None:
    model = NoiseModel(kind="saturating", ref_alt_m=7.0, rate_per_m=0.05)
    assert model.scale(7.0) == pytest.approx(1.0)
    expected = (1 - math.exp(-0.05 * 21.0)) / (1 - math.exp(-0.05 * 7.0))
    assert model.scale(21.0) == pytest.approx(expected)
    steps = [model.scale(h) - model.scale(h - 7.0) for h in (14.0, 21.0, 28.0)]
    assert steps[0] > steps[1] > steps[2] > 0  # rising ever more slowly


def test_bad_altitudes_and_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="alt_m > 0"):
        NoiseModel().scale(0.0)
    with pytest.raises(ValueError, match="<= 0"):
        NoiseModel(kind="linear", slope=3.0).scale(1.0)  # 1 + 3·(1/7 − 1) < 0
    with pytest.raises(ValueError, match="kind"):
        NoiseModel(kind="cubic")  # type: ignore[arg-type]
