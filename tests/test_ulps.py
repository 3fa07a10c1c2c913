"""hidyn.testing.ulps: the comparison of two code paths to a few units in the last place."""

import numpy as np
import pytest

from hidyn.testing.ulps import assert_ulp_close, ulp_distance


def test_distance_counts_spacings_of_the_larger_value_or_the_scale() -> None:
    x = np.array([1.0, 1e-300, -3.0, 0.0])
    y = x.copy()
    y[0] = np.nextafter(np.nextafter(1.0, 2.0), 2.0)  # 2 ulps above 1
    y[2] = np.nextafter(-3.0, 0.0)
    assert ulp_distance(x, y).tolist() == [2.0, 0.0, 1.0, 0.0]
    # a small difference of large numbers: counted in spacings of the scale
    assert ulp_distance(1e-3, 1e-3 + np.spacing(1.0), scale=1.0) == pytest.approx(1.0)
    assert ulp_distance(1e-3, 1e-3 + np.spacing(1.0)) == 1024.0  # in its own spacings
    assert ulp_distance(-0.0, 0.0) == 0.0


def test_non_finite_values_must_sit_at_the_same_places() -> None:
    assert_ulp_close([np.nan, np.inf, -np.inf, 1.0], [np.nan, np.inf, -np.inf, 1.0])
    for bad in ([np.nan, 1.0], [np.inf, 1.0], [-np.inf, 1.0]):
        with pytest.raises(AssertionError, match="ulps"):
            assert_ulp_close(bad, [1.0, 1.0])
    with pytest.raises(AssertionError, match="ulps"):
        assert_ulp_close([np.inf], [-np.inf])


def test_assert_names_the_worst_element_and_refuses_other_shapes() -> None:
    a = np.ones((2, 3))
    b = a.copy()
    b[1, 2] += 8 * np.spacing(1.0)
    b[0, 0] += 5 * np.spacing(1.0)
    assert_ulp_close(a, b, ulps=8)
    with pytest.raises(AssertionError, match=r"2 of 6 elements.*index \(1, 2\).*8 ulps"):
        assert_ulp_close(a, b, ulps=4)
    with pytest.raises(AssertionError, match="shapes differ"):
        assert_ulp_close(np.ones(3), np.ones(4))
    assert_ulp_close(np.zeros(3), 0.0)  # a scalar is broadcast
    assert_ulp_close([], [])
