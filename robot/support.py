"""Support polygons: convex hull of sole corners, point containment and projection (2-D)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from robot.model import RobotModel


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise hull vertices of 2-D points (N, 2), without collinear vertices
    (Andrew's monotone chain: for the handful of sole corners a control step has, ~10x
    cheaper than a Qhull call). Collinear points give the two extremes; one point itself."""
    pts = np.asarray(points, dtype=float)
    return np.array(_hull_rows(pts.tolist())) if len(pts) else pts


def _hull_rows(rows: list) -> list:
    """``convex_hull`` on a list of ``[x, y]`` rows, returning rows (sorted by x, then y)."""
    if len(rows) < 3:
        return rows
    rows = sorted(rows)

    def half(seq: list) -> list:
        chain: list = []
        for p in seq:
            while len(chain) >= 2:
                (ax, ay), (bx, by) = chain[-2], chain[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 1e-15:
                    break
                chain.pop()
            chain.append(p)
        return chain

    lower, upper = half(rows), half(rows[::-1])
    hull = lower[:-1] + upper[:-1]
    if len(hull) < 3:  # all points on one line
        return [rows[0], rows[-1]] if rows[0] != rows[-1] else [rows[0]]
    return hull


def _next(vertices: np.ndarray) -> np.ndarray:
    """Each vertex's successor around the polygon (``np.roll(v, -1, 0)``, several times
    cheaper for a handful of rows)."""
    return np.concatenate((vertices[1:], vertices[:1]))


def _previous(vertices: np.ndarray) -> np.ndarray:
    return np.concatenate((vertices[-1:], vertices[:-1]))


def shrink(hull: np.ndarray, margin: float) -> np.ndarray:
    """Move every vertex towards the centroid by ``margin`` (keeps at least the centroid)."""
    return np.array(_shrink_rows(hull.tolist(), margin)) if len(hull) else hull.copy()


def _shrink_rows(rows: list, margin: float) -> list:
    """``shrink`` on rows, in scalar arithmetic: the same operations in the same order as
    the array formula (centroid = sum / n, distances sqrt(dx^2 + dy^2)), so the same bits,
    at a fraction of the cost of numpy calls on a handful of vertices."""
    if not rows:
        return rows
    sx, sy = rows[0]
    for x, y in rows[1:]:
        sx += x
        sy += y
    cx, cy = sx / len(rows), sy / len(rows)
    shrunk = []
    for x, y in rows:
        dx, dy = x - cx, y - cy
        dist = math.sqrt(dx * dx + dy * dy)
        scale = min(max((dist - margin) / max(dist, 1e-12), 0.0), 1.0)
        shrunk.append([cx + dx * scale, cy + dy * scale])
    # vertices that reached the centroid coincide: drop repeats, so no edge has zero length
    distinct = []
    for (px, py), (x, y) in zip(shrunk[-1:] + shrunk[:-1], shrunk, strict=True):
        ex, ey = x - px, y - py
        if math.sqrt(ex * ex + ey * ey) > 1e-12:
            distinct.append([x, y])
    return distinct or shrunk[:1]


def _outward_normals(hull: np.ndarray) -> np.ndarray:
    """Per edge ``v_i -> v_i+1`` of a counter-clockwise polygon, its outward normal (edge
    length, not normalised)."""
    edges = _next(hull) - hull
    return np.stack([edges[:, 1], -edges[:, 0]], axis=1)


def signed_distance(point: np.ndarray, hull: np.ndarray) -> float:
    """Distance to the polygon boundary, negative inside (hull counter-clockwise)."""
    if len(hull) < 3:
        return float(np.linalg.norm(point - hull.mean(axis=0)))
    normals = _outward_normals(hull)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    outside = np.einsum("ij,ij->i", point - hull, normals)
    if outside.max() <= 0:
        return float(outside.max())
    return float(np.linalg.norm(point - project(point, hull)))


def halfplanes(hull: np.ndarray, unit: bool = False) -> tuple[np.ndarray, np.ndarray] | None:
    """``(normals, offsets)`` with ``normals @ p <= offsets`` exactly for points inside the
    counter-clockwise polygon (outward normals, of unit length with ``unit``, else of the
    edge's length); None below 3 vertices."""
    if len(hull) < 3:
        return None
    if unit:
        normals = _outward_normals(hull)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        return normals, np.einsum("ij,ij->i", normals, hull)
    normals, offsets = _halfplane_rows(hull.tolist())
    return np.array(normals), np.array(offsets)


def _halfplane_rows(rows: list) -> tuple[list, list]:
    """The edge-length normals and offsets of ``halfplanes`` in scalar arithmetic (the same
    bits as the array formula)."""
    normals, offsets = [], []
    for (x, y), (nx, ny) in zip(rows, rows[1:] + rows[:1], strict=True):
        ex, ey = nx - x, ny - y
        normals.append([ey, -ex])
        offsets.append(ey * x + -ex * y)
    return normals, offsets


def project(point: np.ndarray, hull: np.ndarray) -> np.ndarray:
    """The closest point of the polygon to ``point`` (itself when inside)."""
    if len(hull) == 1:
        return hull[0].copy()
    if len(hull) >= 3:
        if np.all(np.einsum("ij,ij->i", point - hull, _outward_normals(hull)) <= 0):
            return point.copy()
    a = hull  # the closest point of every edge a -> b at once; the first of the nearest wins
    ab = _next(hull) - a
    s = np.clip(
        np.einsum("ij,ij->i", point - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18), 0.0, 1.0
    )
    candidates = a + s[:, None] * ab
    return candidates[int(np.argmin(np.linalg.norm(point - candidates, axis=1)))]


def project_many(points: np.ndarray, hull: np.ndarray) -> np.ndarray:
    """``project`` for each of the points (M, 2) at once (the closest point of the polygon;
    the point itself when inside)."""
    points = np.asarray(points, dtype=float)
    if len(hull) == 1:
        return np.repeat(hull[:1], len(points), axis=0)
    ab = _next(hull) - hull  # edges a -> b, (E, 2)
    rel = points[:, None, :] - hull  # (M, E, 2)
    along = rel[..., 0] * ab[:, 0] + rel[..., 1] * ab[:, 1]
    s = np.clip(along / np.maximum(ab[:, 0] ** 2 + ab[:, 1] ** 2, 1e-18), 0.0, 1.0)
    gap = rel - s[..., None] * ab  # point minus the closest point of every edge
    nearest = np.argmin(gap[..., 0] ** 2 + gap[..., 1] ** 2, axis=1)
    rows = np.arange(len(points))
    out = points - gap[rows, nearest]
    if len(hull) >= 3:  # outward normal (ab_y, -ab_x): inside where no edge has the point outside
        inside = (rel[..., 0] * ab[:, 1] - rel[..., 1] * ab[:, 0] <= 0).all(axis=1)
        out[inside] = points[inside]
    return out


def world_corners(corners: np.ndarray, pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Sole corners (K, 3), given in a foot's frame, at that frame's world pose: ``pos``
    (..., 3) and ``rot`` (..., 3, 3), leading axes (time) allowed; returns (..., K, 3)."""
    if rot.ndim == 2:
        return corners @ rot.T + pos
    return np.einsum("...ij,cj->...ci", rot, corners) + pos[..., None, :]


def support_polygon(corner_sets: list[np.ndarray], margin: float = 0.0) -> np.ndarray:
    """The support polygon of the feet whose world sole corners are given ((K, 2 or 3)
    each): the convex hull of their horizontal parts, shrunk by ``margin`` [m]."""
    rows = [row[:2] for corners in corner_sets for row in np.asarray(corners).tolist()]
    hull = _hull_rows(rows)
    return np.array(_shrink_rows(hull, margin) if margin else hull)


def sole_points(robot: RobotModel | None = None, margin: float = 0.0) -> dict[str, np.ndarray]:
    """The 4 bottom corners of each foot box, in its ankle-roll frame, moved ``margin``
    inwards in x and y (a controller's safety margin on the support)."""
    if robot is None:
        from robot.model import default_robot

        robot = default_robot()
    out = {}
    for box in robot.config.collision_boxes:
        if box.body in robot.config.feet_bodies:
            hx, hy, hz = box.half_size[0] - margin, box.half_size[1] - margin, box.half_size[2]
            cx, cy, cz = box.pos
            out[box.body] = np.array(
                [[cx + sx * hx, cy + sy * hy, cz - hz] for sx in (1, -1) for sy in (1, -1)]
            )
    return out


def wrench_map(corners: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(6, 3K): the force and the moment about ``origin`` (3,) of forces at the world
    points ``corners`` (K, 3), stacked corner by corner as ``(f_x, f_y, f_z)``; world axes."""
    arms = np.asarray(corners, dtype=float) - origin
    out = np.zeros((6, 3 * len(arms)))
    for c, (x, y, z) in enumerate(arms):
        out[:3, 3 * c : 3 * c + 3] = np.eye(3)
        out[3:, 3 * c : 3 * c + 3] = ((0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0))  # r x f
    return out


def corner_wrench(corners: np.ndarray, origin: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """The (..., 6) force and moment about ``origin`` (..., 3) of the ``forces`` (..., K, 3)
    at world ``corners`` (..., K, 3), leading axes (time, feet) allowed: ``wrench_map``'s
    product, vectorised."""
    moment = np.cross(corners - origin[..., None, :], forces).sum(axis=-2)
    return np.concatenate([forces.sum(axis=-2), moment], axis=-1)
