"""alas.scenes.convex against closed forms: a cube's hull, a square's 2D hull, degenerate inputs."""

from __future__ import annotations

import numpy as np
import pytest

from alas.scenes.convex import DegenerateMeshError, convex_hull, hull2d, hull_volume, valid_piece


def test_cube_hull_is_the_unit_cube():
    rng = np.random.default_rng(0)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    inside = rng.uniform(0.05, 0.95, (200, 3))
    v, f = convex_hull(np.vstack([inside, corners, corners[:3]]))  # duplicates too
    assert sorted(map(tuple, v)) == sorted(map(tuple, corners))  # only the corners are hull vertices
    assert hull_volume(v, f) == pytest.approx(1.0)  # outward winding: positive volume
    # every face's outward normal has every input point behind it
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert (np.einsum("fk,pk->fp", n, inside) - np.einsum("fk,fk->f", n, v[f[:, 0]])[:, None] < 0).all()


def test_square_2d_hull_is_its_corners_counter_clockwise():
    corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    pts = np.vstack([corners, [[0.5, 0.5], [0.5, 0.0], [1.0, 0.5]], corners[:2]])  # interior, collinear, duplicates
    poly = pts[hull2d(pts)]
    assert sorted(map(tuple, poly)) == sorted(map(tuple, corners))
    x, y = poly[:, 0], poly[:, 1]
    assert 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)) == pytest.approx(1.0)  # CCW: +area
    assert hull2d(corners[:2]).tolist() == [0, 1]


@pytest.mark.parametrize(
    "pts",
    [
        np.zeros((3, 3)),
        np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]]),
        np.array([[0, 0, 0], [1e-4, 0, 0], [0, 1e-4, 0], [0, 0, 1e-4]]),
    ],
)
def test_degenerate_pieces_raise(pts):
    with pytest.raises(DegenerateMeshError):
        valid_piece(pts)
