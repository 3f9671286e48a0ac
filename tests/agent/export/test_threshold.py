import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from agent.export.threshold import treatment_threshold

fractions = arrays(np.float64, st.integers(1, 60), elements=st.floats(0.0, 1.0))


def test_without_a_share_the_threshold_is_treat_above():
    assert treatment_threshold(np.array([0.9, 0.01]), treat_above=0.05, treat_share=None) == 0.05


def test_the_threshold_drops_until_the_zones_hold_the_share():
    cells = np.array([0.5, 0.3, 0.1, 0.06, 0.04, 0.0])  # 1.0 of weed in all
    # above 0.05: 0.96 of it; 0.97 needs the 0.04 cell too
    t = treatment_threshold(cells, treat_above=0.05, treat_share=0.97)
    assert 0.0 < t < 0.04
    assert cells[cells > t].sum() >= 0.97
    # a share the threshold already holds keeps it
    assert treatment_threshold(cells, treat_above=0.05, treat_share=0.9) == 0.05


def test_a_map_with_no_weed_keeps_treat_above():
    assert treatment_threshold(np.zeros(5), treat_above=0.05, treat_share=0.95) == 0.05
    assert treatment_threshold(np.array([np.nan, -1.0]), treat_above=0.05, treat_share=0.95) == 0.05


@given(cells=fractions, share=st.floats(0.01, 1.0), above=st.floats(0.0, 0.99))
@example(cells=np.array([5e-324]), share=0.5, above=0.5)  # a subnormal fraction: half of it underflows to 0
@settings(max_examples=200, deadline=None)
def test_the_zones_hold_the_share_and_no_higher_threshold_would(cells, share, above):
    t = treatment_threshold(cells, treat_above=above, treat_share=share)
    assert 0.0 <= t <= above
    total = cells.sum()
    if total <= 0 or t == above:
        return
    assert cells[cells > t].sum() >= share * total * (1 - 1e-9)
    # the next value up would leave too little (the threshold is the largest that holds it)
    higher = np.unique(cells[cells > t])
    if higher.size:
        assert cells[cells > higher[0]].sum() < share * total


@pytest.mark.parametrize(("above", "share"), [(1.0, 0.5), (-0.1, 0.5), (0.05, 0.0), (0.05, 1.5)])
def test_bad_settings_are_refused(above, share):
    with pytest.raises(ValueError):
        treatment_threshold(np.ones(3), treat_above=above, treat_share=share)
