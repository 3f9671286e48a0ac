import pytest

from agent.planning.survey import survey_share

SIDE_M = 4.15  # a frame's side from 7 m with the default 33° camera
RATE_M2_S = SIDE_M**2 / (SIDE_M / 2.0 + 0.5)  # ground framed a second from 7 m at 2 m/s


def test_unseen_ground_the_battery_frames_from_low_gets_no_survey():
    # a paper-size field (60 x 40 m) and 900 s: the battery frames it more than twice over
    assert survey_share(2400.0, 900.0, SIDE_M, 2.0, 0.5) == 0.0
    assert survey_share(RATE_M2_S * 100.0, 100.0, SIDE_M, 2.0, 0.5) == pytest.approx(0.0)


def test_unseen_ground_far_beyond_the_battery_keeps_most_of_the_survey_weight():
    # 4 ha and 1200 s: the battery frames about a fifth of it from 7 m
    share = survey_share(40_000.0, 1200.0, SIDE_M, 2.0, 0.5)
    assert share == pytest.approx(1.0 - 1200.0 * RATE_M2_S / 40_000.0)
    assert 0.7 < share < 0.9
    assert survey_share(40_000.0, 600.0, SIDE_M, 2.0, 0.5) > share  # less battery, more to gain


def test_the_share_grows_with_the_unseen_ground_and_stays_in_0_to_1():
    shares = [survey_share(u, 300.0, SIDE_M, 2.0, 0.5) for u in (100.0, 2_000.0, 4_000.0, 20_000.0, 1e12)]
    assert shares == sorted(shares)
    assert all(0.0 <= s <= 1.0 for s in shares) and shares[-1] == pytest.approx(1.0)


def test_without_the_budget_left_the_weight_alone_decides_and_nothing_unseen_is_worth_nothing():
    assert survey_share(2400.0, None, SIDE_M, 2.0, 0.5) == 1.0
    assert survey_share(0.0, 900.0, SIDE_M, 2.0, 0.5) == 0.0
    assert survey_share(2400.0, -5.0, SIDE_M, 2.0, 0.5) == 1.0  # the budget spent: nothing frames it from low
