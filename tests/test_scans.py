import numpy as np
import pytest

from gpmap3d import InputError
from gpmap3d.scans import Scan, training_data


def test_training_data_targets_and_geometry():
    pts = np.array([[1.0, 0, 0], [0, 2.0, 0]])
    X, y = training_data(Scan.from_arrays(pts, [0, 0, 0], gap=0.1), 0.1)
    np.testing.assert_allclose(X, [[1, 0, 0], [0, 2, 0], [0.9, 0, 0], [0, 1.9, 0]])
    np.testing.assert_allclose(y, [0, 0, -0.1, -0.1])


def test_per_point_origins():
    pts = np.array([[1.0, 1, 0], [0, 2.0, 0]])
    org = np.array([[1.0, 0, 0], [0, 0, 0]])
    X, _ = training_data(Scan.from_arrays(pts, org), 0.5)
    np.testing.assert_allclose(X[2:], [[1, 0.5, 0], [0, 1.5, 0]])


@pytest.mark.parametrize(
    ("points", "origin", "match"),
    [
        (np.zeros((0, 3)), [0, 0, 0], "empty"),
        (np.ones((4, 2)), [0, 0, 0], r"shape \(N, 3\)"),
        (np.ones(3), [0, 0, 0], r"shape \(N, 3\)"),
        ([[1, 2, np.nan]], [0, 0, 0], "NaN value at row 0"),
        ([[1, 2, 3], [1, np.inf, 3]], [0, 0, 0], "infinite value at row 1"),
        ([["a", "b", "c"]], [0, 0, 0], "real numbers"),
        (np.ones((2, 3), dtype=complex), [0, 0, 0], "real numbers"),
        (np.ones((2, 3), dtype=bool), [0, 0, 0], "real numbers"),
        ([[1, 1, 1]], [0, 0], r"shape \(3,\) or \(1, 3\)"),
        ([[1, 1, 1]], [0, np.nan, 0], "NaN"),
        ([[1, 1, 1], [2, 2, 2]], [2, 2, 2], "hit 1 .* lies 0 m from its sensor origin"),
    ],
)
def test_bad_scans(points, origin, match):
    with pytest.raises(InputError, match=match):
        Scan.from_arrays(points, origin, gap=0.001)


def test_hit_within_gap_of_origin():
    with pytest.raises(InputError, match="hit 0"):
        Scan.from_arrays([[0.0005, 0, 0]], [0, 0, 0], gap=0.001)
