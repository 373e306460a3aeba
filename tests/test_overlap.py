"""Interpenetration test of surface nodes (``overlap``), across the periodic boundary too."""

import numpy as np
import pytest

from hydrogel_dolfinx import neighbors
from hydrogel_dolfinx.contact.overlap import penetrating_nodes, points_in_polygon
from hydrogel_dolfinx.contact.surface import surface_rings


def ring(center, radius, n, phase=0.0):
    t = phase + 2 * np.pi * np.arange(n) / n
    return np.column_stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)])


def test_points_in_polygon_square_and_concave():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    p = np.array([[0.5, 0.5], [1.5, 0.5], [-0.1, 0.2], [0.999, 0.001]])
    assert points_in_polygon(p, square).tolist() == [True, False, False, True]
    # an L shape: the notch is outside
    ell = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)
    assert points_in_polygon([[1.5, 1.5], [0.5, 1.5], [1.5, 0.5]], ell).tolist() == [
        False, True, True]


def test_rings_follow_the_boundary_in_any_node_order():
    rng = np.random.default_rng(0)
    X = np.vstack([ring((0, 0), 1.0, 40), ring((5, 0), 1.4, 56)])
    owner = np.repeat([0, 1], [40, 56])
    perm = rng.permutation(X.shape[0])
    rings = surface_rings(X[perm], owner[perm])
    for k, r in enumerate(rings):
        pts = X[perm][r]
        step = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
        # consecutive nodes are neighbours on the circle: all steps equal the chord
        assert np.allclose(step, step[0])
        assert np.all(owner[perm][r] == k)


@pytest.mark.parametrize("shift", [0.0, 4.2])  # 4.2: the pair straddles the boundary x = 0
def test_overlap_detected_only_when_a_node_is_inside(shift):
    box = np.array([10.0, 10.0])
    n = 48
    rc, skin = 0.6, 0.3
    for gap, expect in [(0.3, 0), (-0.2, 1)]:
        a = ring((3.0, 5.0), 1.0, n)
        b = ring((3.0 + 2.0 + gap, 5.0), 1.0, n, phase=np.pi / n)
        x = np.vstack([a, b])
        x[:, 0] = x[:, 0] - shift  # particle a partly at x < 0: its nodes just lie outside
        owner = np.repeat([0, 1], n)
        rings = surface_rings(x, owner)
        x_wrapped = x.copy()
        x_wrapped[n:, 0] += box[0]  # a whole particle moved by a cell vector: the same packing
        nl = neighbors.allocate(x_wrapped, owner, box, rc, skin)
        found = penetrating_nodes(x_wrapped, owner, rings, nl.pairs, box)
        if expect == 0:
            assert found.size == 0
        else:
            # the nodes of each disk within the other disk's polygon, and no others
            inside_b = points_in_polygon(a, b)
            inside_a = points_in_polygon(b, a)
            truth = np.concatenate([np.flatnonzero(inside_b), n + np.flatnonzero(inside_a)])
            assert truth.size > 0
            assert found.tolist() == sorted(truth.tolist())
