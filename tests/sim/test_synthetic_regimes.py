"""Field regimes of the synthetic generator: each has the layout its name says, at any field size.

The layouts are measured on the generated labels. A *patch* here is a region where the weed is
dense: the weed fraction on 0.25 m cells, smoothed over 0.5 m (Gaussian σ), above 2 %, with an
area of at least 0.5 m². Isolated weeds and the thin tails of patches fall below the level, so
the count follows the patches the generator drew, not their fragments.
"""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import pytest

from sim.features import field_features
from sim.field import Field, FieldError
from sim.synthetic import REGIMES, mean_plant_area_m2, regime_settings

SMALL_M = (60.0, 40.0)
LARGE_M = (200.0, 200.0)


def weed_counts(field: Field, cell_m: float = 0.25) -> tuple[np.ndarray, float]:
    """Weed pixels per ``cell_m`` cell (the image cropped to whole cells) and the cell side, m."""
    f = max(1, round(cell_m / field.gsd_m))
    w = field.weed_mask.view(np.uint8)
    r, c = (w.shape[0] // f) * f, (w.shape[1] // f) * f
    return w[:r, :c].reshape(r // f, f, c // f, f).sum(axis=(1, 3), dtype=np.int64), f * field.gsd_m


def patch_weed_px(field: Field) -> tuple[np.ndarray, int]:
    """Weed pixels of each patch (module docstring) and of the whole field."""
    counts, cell_m = weed_counts(field)
    fraction = counts / (cell_m / field.gsd_m) ** 2
    smooth = cv2.GaussianBlur(fraction.astype(np.float32), (0, 0), 0.5 / cell_m)
    n, labels, stats, _ = cv2.connectedComponentsWithStats((smooth > 0.02).astype(np.uint8), connectivity=8)
    weed = np.bincount(labels.ravel(), weights=counts.ravel(), minlength=n)[1:]
    return weed[stats[1:, cv2.CC_STAT_AREA] * cell_m**2 >= 0.5], int(counts.sum())


def cover(field: Field) -> float:
    return field.n_weed_px / field.labels.size


def block_fractions(field: Field, k: int = 3) -> np.ndarray:
    """Weed fraction of each block of a ``k × k`` split of the field."""
    w = field.weed_mask
    r, c = w.shape
    return np.array([
        w[i * r // k : (i + 1) * r // k, j * c // k : (j + 1) * c // k].mean()
        for i in range(k) for j in range(k)
    ])  # fmt: skip


def check_regime(regime: str, field: Field, patchy_patches: int | None = None) -> str:
    """Assert ``field`` has the property ``regime`` names; returns what was measured."""
    patches, total = patch_weed_px(field)
    blocks = block_fractions(field)
    if regime == "patchy":
        assert 0.01 < cover(field) < 0.15
        assert 3 <= patches.size and patches.max() < 0.9 * total  # several patches, none holds it all
    elif regime == "dispersed":
        assert patchy_patches is not None and patches.size >= 3 * patchy_patches
        assert patches.max() < 0.2 * total  # no patch dominates
        assert blocks.min() > 0.1 * blocks.mean()  # spread over the whole field
    elif regime == "one_dominant":
        assert patches.max() > 0.5 * total
        assert patches.size >= 2  # and a few small ones
    elif regime == "sparse":
        assert 0.0 < cover(field) < 0.01
    elif regime == "uniform":
        assert np.all((blocks > blocks.mean() / 1.5) & (blocks < blocks.mean() * 1.5))
    return (
        f"cover {100 * cover(field):.3f} %, {patches.size} patches, largest "
        f"{100 * patches.max() / total if patches.size else 0:.0f} %, blocks/mean "
        f"{blocks.min() / blocks.mean():.2f}..{blocks.max() / blocks.mean():.2f}"
    )


@pytest.fixture(scope="module")
def small_fields() -> dict[tuple[str, int], Field]:
    return {(r, seed): Field.synthetic(seed=seed, size_m=SMALL_M, regime=r) for r in REGIMES for seed in (0, 1)}


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("regime", REGIMES)
def test_each_regime_has_its_layout_on_a_small_field(
    regime: str, seed: int, small_fields: dict[tuple[str, int], Field]
) -> None:
    field = small_fields[(regime, seed)]
    assert field.name == f"synthetic-{regime}-seed{seed}-60x40m" and field.field_mask.all()
    patchy = patch_weed_px(small_fields[("patchy", seed)])[0].size
    print(f"{regime} seed {seed}: {check_regime(regime, field, patchy)}")


def test_regimes_differ_where_their_names_say(small_fields: dict[tuple[str, int], Field]) -> None:
    # the project's own patch measure (sim.features) agrees on the dominant patch
    assert field_features(small_fields[("one_dominant", 0)]).largest_patch_pct > 50.0
    assert field_features(small_fields[("dispersed", 0)]).largest_patch_pct < 30.0
    # the uniform test does tell a patchy field: its blocks are far from even
    blocks = block_fractions(small_fields[("patchy", 0)])
    assert blocks.max() > 2.0 * blocks.mean()
    assert cover(small_fields[("sparse", 0)]) < 0.1 * cover(small_fields[("patchy", 0)])


def test_patchy_on_the_default_field_is_todays_default_field() -> None:
    plain = Field.synthetic(seed=4, size_m=(30.0, 20.0), gsd_m=0.02)
    assert regime_settings("patchy", SMALL_M) == regime_settings(None, SMALL_M)
    at_default = Field.synthetic(seed=4, size_m=(30.0, 20.0), gsd_m=0.02, regime=None)
    np.testing.assert_array_equal(plain.labels, at_default.labels)
    assert at_default.name == plain.name == "synthetic-seed4-30x20m"


def test_the_same_regime_on_a_4_ha_field_keeps_its_layout() -> None:
    fields, lines = {}, []
    for regime in REGIMES:
        t0 = time.perf_counter()
        fields[regime] = Field.synthetic(seed=0, size_m=LARGE_M, regime=regime)
        lines.append(f"{regime}: {time.perf_counter() - t0:.2f} s")
    f = fields["patchy"]
    print(f"200 x 200 m at {f.gsd_m} m/px, {f.labels.shape} px; generated in " + ", ".join(lines))
    patchy = patch_weed_px(fields["patchy"])[0].size
    for regime, field in fields.items():
        print(f"{regime}: {check_regime(regime, field, patchy)}")
    # the regimes scale with the field: the same weed cover as on the small field
    small = {r: Field.synthetic(seed=0, size_m=SMALL_M, gsd_m=0.05, regime=r) for r in ("dispersed", "uniform")}
    for regime, field in small.items():
        assert cover(fields[regime]) == pytest.approx(cover(field), rel=0.35)


def test_regime_settings_scale_with_the_field() -> None:
    for regime in REGIMES:
        a, b = regime_settings(regime, (50.0, 30.0)), regime_settings(regime, LARGE_M)
        assert a["weed_density"] == b["weed_density"]
        area_a, area_b = 50.0 * 30.0, LARGE_M[0] * LARGE_M[1]
        # patch area per field area: the same at both sizes (up to rounding the count)
        per_a = a["n_patches"] * a["patch_radius_m"] ** 2 / area_a
        per_b = b["n_patches"] * b["patch_radius_m"] ** 2 / area_b
        assert per_a == pytest.approx(per_b, rel=0.1)
        assert a["dominant_radius_m"] / math.sqrt(area_a) == pytest.approx(b["dominant_radius_m"] / math.sqrt(area_b))
    large = regime_settings("dispersed", LARGE_M)
    assert large["n_patches"] == round(80 * math.sqrt(40000 / 2400))


def test_given_values_replace_the_regimes() -> None:
    s = regime_settings("dispersed", SMALL_M, n_patches=5, weed_density=None)
    assert s["n_patches"] == 5 and s["patch_radius_m"] == 0.6 and s["weed_density"] == 0.5
    u = regime_settings("uniform", SMALL_M, weed_density=0.05)
    assert u["n_patches"] == 0
    assert u["isolated_weeds_per_m2"] == pytest.approx(0.05 / mean_plant_area_m2())
    few = Field.synthetic(seed=0, size_m=(30.0, 20.0), gsd_m=0.02, regime="dispersed", n_patches=2)
    many = Field.synthetic(seed=0, size_m=(30.0, 20.0), gsd_m=0.02, regime="dispersed")
    assert 2 * few.n_weed_px < many.n_weed_px


def test_an_unknown_regime_is_refused() -> None:
    with pytest.raises(FieldError, match="regime must be one of patchy, dispersed, one_dominant, sparse, uniform"):
        Field.synthetic(seed=0, size_m=(30.0, 20.0), regime="clumpy")
    with pytest.raises(FieldError, match="dominant_radius_m must be a finite number >= 0"):
        Field.synthetic(seed=0, size_m=(30.0, 20.0), dominant_radius_m=-1.0)
    with pytest.raises(FieldError, match="isolated_weeds_per_m2 must be a finite number >= 0"):
        Field.synthetic(seed=0, size_m=(30.0, 20.0), isolated_weeds_per_m2=float("nan"))


def test_a_mission_regime_and_the_keys_given_beside_it() -> None:
    from agent.config import parse_mission
    from sim.world import load_field

    base = {"seed": 3, "size_m": [20.0, 20.0], "gsd_m": 0.02}
    given = load_field(parse_mission({"field": {"synthetic": base | {"regime": "dispersed", "n_patches": 2}}}))
    want = Field.synthetic(seed=3, size_m=(20.0, 20.0), gsd_m=0.02, regime="dispersed", n_patches=2)
    np.testing.assert_array_equal(given.labels, want.labels)
    plain = load_field(parse_mission({"field": {"synthetic": base}}))  # no regime: today's field
    np.testing.assert_array_equal(plain.labels, Field.synthetic(seed=3, size_m=(20.0, 20.0), gsd_m=0.02).labels)
    assert plain.warnings == () and given.name.startswith("synthetic-dispersed-")
