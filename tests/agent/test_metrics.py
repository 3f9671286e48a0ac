import numpy as np
import pytest

from agent.metrics import mean_variance


def test_mean_variance():
    var = np.array([[1.0, 3.0], [5.0, 100.0]])
    assert mean_variance(var, np.array([[True, True], [True, False]])) == pytest.approx(3.0)
