"""Support geometry (``robot.support``): hulls, projections, shrinking, half-planes."""

import numpy as np
import pytest

from robot import support


def test_support_polygon_projection():
    square = support.convex_hull(np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], float))
    assert len(square) == 4
    np.testing.assert_allclose(support.project(np.array([0.5, 0.5]), square), [0.5, 0.5])
    np.testing.assert_allclose(support.project(np.array([2.0, 0.5]), square), [1.0, 0.5])
    assert support.signed_distance(np.array([0.5, 0.5]), square) == pytest.approx(-0.5)
    assert support.signed_distance(np.array([1.5, 0.5]), square) == pytest.approx(0.5)


def test_convex_hull_agrees_with_qhull():
    """The monotone-chain hull has Qhull's vertex set, counter-clockwise, on random point
    sets including duplicates and collinear runs (rounded coordinates)."""
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(1)
    for trial in range(300):
        points = rng.normal(size=(int(rng.integers(3, 17)), 2))
        if trial % 3 == 0:
            points = np.round(points, 1)
        ours = support.convex_hull(points)
        assert {tuple(p) for p in ours} == {tuple(p) for p in points[ConvexHull(points).vertices]}
        x, y = ours[:, 0], ours[:, 1]
        assert np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0  # counter-clockwise
    np.testing.assert_allclose(support.convex_hull(np.array([[0, 0], [1, 1], [2, 2.0]])), [[0, 0], [2, 2]])


def test_project_many_agrees_with_project():
    """The batched projection returns, point by point, what ``project`` returns: the
    point itself inside, the nearest boundary point outside (also for a segment)."""
    rng = np.random.default_rng(3)
    for hull in (support.convex_hull(rng.normal(size=(8, 2))), np.array([[0.0, 0.0], [1.0, 0.5]])):
        points = 2.0 * rng.normal(size=(200, 2))
        expected = np.array([support.project(p, hull) for p in points])
        np.testing.assert_allclose(support.project_many(points, hull), expected, atol=1e-12)


def test_shrink_past_the_centroid_keeps_a_valid_polygon():
    """Vertices nearer the centroid than the margin collapse onto it. Two neighbours doing so
    made a zero-length edge, whose NaN normal made ``signed_distance`` call inside points
    outside; now repeats are dropped."""
    pentagon = np.array([[-0.1, 0.0], [-0.002, -0.003], [0.002, -0.003], [0.1, 0.0], [0.0, 0.02]])
    shrunk = support.shrink(pentagon, 0.01)
    assert len(shrunk) == 4
    assert (np.linalg.norm(np.roll(shrunk, -1, axis=0) - shrunk, axis=1) > 1e-9).all()
    with np.errstate(all="raise"):
        assert support.signed_distance(np.array([0.0, 0.005]), shrunk) < 0.0
    tiny = np.array([[0.0, 0.0], [0.01, 0.0], [0.01, 0.01], [0.0, 0.01]])
    np.testing.assert_allclose(support.shrink(tiny, 0.05), [[0.005, 0.005]])


def test_scalar_support_geometry_is_the_array_formula_bit_for_bit():
    """The support helpers work on a handful of vertices in scalar Python for speed; they
    must give the same bits as the array formulas they replace (centroid = sum / n,
    distances sqrt(dx^2 + dy^2), offsets n . v), or the QP's rollouts would drift from
    the recorded probe figures."""
    rng = np.random.default_rng(7)
    for _ in range(500):
        points = rng.normal(size=(int(rng.integers(3, 13)), 2)) * rng.choice([0.01, 0.1, 1.0])
        hull = support.convex_hull(points)
        for margin in (0.0, 0.01, 0.06, 0.5):
            centre = hull.mean(axis=0)
            d = hull - centre
            dist = np.linalg.norm(d, axis=1, keepdims=True)
            shrunk = centre + d * np.clip((dist - margin) / np.maximum(dist, 1e-12), 0.0, 1.0)
            distinct = np.linalg.norm(shrunk - np.roll(shrunk, 1, axis=0), axis=1) > 1e-12
            expected = shrunk[distinct] if distinct.any() else shrunk[:1]
            np.testing.assert_array_equal(support.shrink(hull, margin), expected)
        if len(hull) >= 3:
            edges = np.roll(hull, -1, axis=0) - hull
            normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
            got_normals, got_offsets = support.halfplanes(hull)
            np.testing.assert_array_equal(got_normals, normals)
            np.testing.assert_array_equal(got_offsets, np.einsum("ij,ij->i", normals, hull))


def test_the_corner_forces_wrench_is_their_total_force_and_moment():
    """``wrench_map`` and its vectorised ``corner_wrench`` give the same wrench; equal
    normal forces at a square's corners act as their sum at its centre; a couple of
    opposite horizontal forces has no net force and the moment of the couple."""
    rng = np.random.default_rng(1)
    corners, origin, forces = rng.normal(size=(4, 3)), rng.normal(size=3), rng.normal(size=(4, 3))
    np.testing.assert_allclose(
        support.wrench_map(corners, origin) @ forces.ravel(), support.corner_wrench(corners, origin, forces)
    )
    square = np.array([[0.1, 0.05, 0.0], [0.1, -0.05, 0.0], [-0.1, 0.05, 0.0], [-0.1, -0.05, 0.0]])
    centre = np.array([0.0, 0.0, 0.04])  # a frame 4 cm above the sole
    down = np.tile([0.0, 0.0, 50.0], (4, 1))
    np.testing.assert_allclose(support.corner_wrench(square, centre, down), [0, 0, 200, 0, 0, 0], atol=1e-12)
    couple = np.zeros((4, 3))
    couple[0, 1], couple[2, 1] = 10.0, -10.0  # +y at the front, -y at the back: a yaw moment
    np.testing.assert_allclose(
        support.corner_wrench(square, centre, couple), [0, 0, 0, 0, 0, 2.0], atol=1e-12
    )
    stacked = support.corner_wrench(
        np.stack([square, corners]), np.stack([centre, origin]), np.stack([down, forces])
    )
    np.testing.assert_allclose(stacked[1], support.corner_wrench(corners, origin, forces))
