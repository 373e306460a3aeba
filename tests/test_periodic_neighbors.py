"""Periodic helpers and the Verlet neighbour list against a brute-force oracle."""

import numpy as np
import pytest

from hydrogel_dolfinx.neighbors import NeighborList, allocate, needs_rebuild, update
from hydrogel_dolfinx.periodic import minimum_image, validate_box, wrap

BOX = np.array([7.3, 4.1])  # non-square on purpose
CUTOFF, SKIN = 0.8, 0.3


def oracle_pairs(x, owner, box, r):
    """All i<j, owner differs, periodic distance < r: explicit images, no minimum_image()."""
    n = len(x)
    i, j = np.triu_indices(n, k=1)
    d = x[i] - x[j]
    shifts = np.array([(a, b) for a in range(-3, 4) for b in range(-3, 4)], float) * box
    dist = np.min(np.linalg.norm(d[:, None, :] + shifts[None], axis=-1), axis=1)
    keep = (dist < r) & (owner[i] != owner[j])
    return {(int(a), int(b)) for a, b in zip(i[keep], j[keep], strict=True)}


def as_set(pairs):
    return {(int(a), int(b)) for a, b in pairs}


@pytest.fixture
def cloud():
    rng = np.random.default_rng(7)
    n = 300
    # Unwrapped positions spanning several cells, as when particles cross the boundary.
    x = rng.uniform(-1.0, 2.0, size=(n, 2)) * BOX
    owner = rng.integers(0, 25, size=n)
    return x, owner


# ---------------------------------------------------------------- periodic.py


def test_minimum_image_range_and_congruence():
    rng = np.random.default_rng(0)
    dr = rng.uniform(-20, 20, size=(5, 7, 2))
    mi = minimum_image(dr, BOX)
    assert mi.shape == dr.shape
    assert np.all(mi >= -BOX / 2) and np.all(mi < BOX / 2)
    k = (dr - mi) / BOX
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)
    # +L/2 maps to -L/2 (half-open interval)
    np.testing.assert_allclose(minimum_image(BOX / 2, BOX), -BOX / 2)


def test_wrap_range_including_tiny_negative():
    rng = np.random.default_rng(1)
    x = rng.uniform(-30, 30, size=(100, 2))
    w = wrap(x, BOX)
    assert np.all(w >= 0) and np.all(w < BOX)
    np.testing.assert_allclose(minimum_image(w - x, BOX), 0.0, atol=1e-12)
    w = wrap(np.array([[-1e-18, -1e-17]]), BOX)
    assert np.all(w >= 0) and np.all(w < BOX)


@pytest.mark.parametrize(
    "bad", [[1.0, -1.0], [0.0, 1.0], [1.0, np.nan], [np.inf, 1.0], [1.0, 2.0, 3.0], "ab", 3.0]
)
def test_validate_box_rejects(bad):
    with pytest.raises(ValueError, match="box"):
        validate_box(bad)


def test_validate_box_accepts():
    b = validate_box([2, 3])
    assert b.dtype == np.float64 and b.shape == (2,)


# ---------------------------------------------------------------- neighbors.py


def test_allocate_matches_oracle(cloud):
    x, owner = cloud
    nl = allocate(x, owner, BOX, CUTOFF, SKIN)
    assert isinstance(nl, NeighborList)
    assert nl.pairs.dtype == np.int64 and nl.pairs.shape[1] == 2
    assert np.all(nl.pairs[:, 0] < nl.pairs[:, 1])
    assert len(as_set(nl.pairs)) == len(nl.pairs)  # no duplicates
    expected = oracle_pairs(x, owner, BOX, CUTOFF + SKIN)
    assert as_set(nl.pairs) == expected
    # owner exclusion actually removed something, and nothing same-owner slipped in
    assert len(oracle_pairs(x, np.arange(len(x)), BOX, CUTOFF + SKIN)) > len(expected)
    assert np.all(owner[nl.pairs[:, 0]] != owner[nl.pairs[:, 1]])
    # pairs across the boundary are present (raw separation differs from minimum image)
    raw = x[nl.pairs[:, 0]] - x[nl.pairs[:, 1]]
    assert np.any(np.abs(raw) > BOX / 2)
    # stored copies
    np.testing.assert_array_equal(nl.reference, x)
    assert nl.reference is not x
    assert nl.cutoff == CUTOFF and nl.skin == SKIN


def test_allocate_invariant_under_wrapping(cloud):
    x, owner = cloud
    a = allocate(x, owner, BOX, CUTOFF, SKIN)
    b = allocate(wrap(x, BOX), owner, BOX, CUTOFF, SKIN)
    np.testing.assert_array_equal(a.pairs, b.pairs)


def test_allocate_empty_and_single():
    nl = allocate(np.zeros((0, 2)), np.zeros(0, int), BOX, CUTOFF, SKIN)
    assert nl.pairs.shape == (0, 2) and nl.pairs.dtype == np.int64
    nl = allocate(np.zeros((1, 2)), np.zeros(1, int), BOX, CUTOFF, SKIN)
    assert nl.pairs.shape == (0, 2)
    assert not needs_rebuild(nl, np.zeros((1, 2)), BOX)


@pytest.mark.parametrize(
    "cutoff, skin, word",
    [(1.9, 0.2, "cutoff"), (2.05, 0.0, "cutoff"), (0.0, 0.1, "cutoff"), (0.5, -0.1, "skin")],
)
def test_allocate_rejects_bad_range(cutoff, skin, word):
    x = np.zeros((3, 2))
    with pytest.raises(ValueError, match=word):
        allocate(x, np.arange(3), BOX, cutoff, skin)  # min(box)/2 = 2.05


def test_needs_rebuild_threshold(cloud):
    x, owner = cloud
    nl = allocate(x, owner, BOX, CUTOFF, SKIN)
    assert not needs_rebuild(nl, x, BOX)
    direction = np.array([0.6, 0.8])
    y = x.copy()
    y[17] += 0.49 * SKIN * direction
    assert not needs_rebuild(nl, y, BOX)
    y[17] = x[17] + 0.51 * SKIN * direction
    assert needs_rebuild(nl, y, BOX)
    # re-wrapping into the cell is not a displacement
    assert not needs_rebuild(nl, wrap(x, BOX), BOX)
    assert not needs_rebuild(nl, x + 2 * BOX, BOX)
    # box change always triggers
    assert needs_rebuild(nl, x, BOX * 1.001)


def test_stale_list_complete_within_cutoff(cloud):
    x, owner = cloud
    nl = allocate(x, owner, BOX, CUTOFF, SKIN)
    rng = np.random.default_rng(3)
    for _ in range(5):
        theta = rng.uniform(0, 2 * np.pi, len(x))
        mag = rng.uniform(0, 0.499 * SKIN, len(x))
        y = x + mag[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
        assert not needs_rebuild(nl, y, BOX)
        assert update(nl, y, owner, BOX) is nl
        within = oracle_pairs(y, owner, BOX, CUTOFF)
        assert within <= as_set(nl.pairs)


def test_update_rebuilds_when_needed(cloud):
    x, owner = cloud
    nl = allocate(x, owner, BOX, CUTOFF, SKIN)
    rng = np.random.default_rng(4)
    y = x + rng.normal(scale=0.5, size=x.shape)
    assert needs_rebuild(nl, y, BOX)
    new = update(nl, y, owner, BOX)
    assert new is not nl
    assert new.cutoff == CUTOFF and new.skin == SKIN
    assert as_set(new.pairs) == oracle_pairs(y, owner, BOX, CUTOFF + SKIN)
    np.testing.assert_array_equal(new.reference, y)
