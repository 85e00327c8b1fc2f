"""Support polygon geometry."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.balance import SupportPolygon, convex_hull
from wbc.errors import WbcError


def test_square():
    poly = SupportPolygon.from_points(np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]]))
    assert len(poly.vertices) == 4
    np.testing.assert_allclose(poly.centre, [0.5, 0.5])
    assert poly.distance(np.array([0.5, 0.5])) == pytest.approx(0.5)
    assert poly.distance(np.array([0.1, 0.5])) == pytest.approx(0.1)
    assert poly.distance(np.array([2.0, 0.5])) == pytest.approx(-1.0)
    assert poly.distance(np.array([2.0, 2.0])) == pytest.approx(-np.sqrt(2))


def test_hull_is_counter_clockwise_and_convex():
    rng = np.random.default_rng(0)
    hull = convex_hull(rng.normal(size=(50, 2)))
    e = np.roll(hull, -1, axis=0) - hull
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    assert (cross > 0).all()


def test_degenerate_polygon_is_an_error():
    with pytest.raises(WbcError, match="needs 3 non-collinear points"):
        SupportPolygon.from_points(np.array([[0, 0], [1, 0], [0, 0]]))
